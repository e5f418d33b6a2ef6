"""Observers the tests hand to `Simulation.run` to stop a run part-way, as a kill or Ctrl-C would."""


class StopAfter:
    """Raises `error` when the run saves frame number `frames` (counting from 1)."""

    def __init__(self, frames: int, error: type[BaseException]):
        self.frames, self.error, self.seen = frames, error, 0

    def append(self, obs):
        self.seen += 1
        if self.seen == self.frames:
            raise self.error()

    def finish(self, *args, **kwargs):
        pass
