"""Checkpoints: everything a run needs to continue exactly, kept in its run file.

Each commit of the run file (`warpsheet/io/atomic.py`: copy, write, fsync, rename)
carries the frames saved since the last commit and the new `/checkpoint`. Frames
between commits stay in memory: a killed run loses them, and the resume
computes them again, bit for bit. A commit costs a copy of the file and two
fsyncs (about 20 ms for a small run file on this project's 2-core machine, see
docs/faults.md), so commits come at a cadence (`Cadence`), not per frame.

Layout (in the run file, beside /trajectory and /observables):

    /checkpoint                 attrs: step, strain, frames, wall_time, integrator,
                                scene (TOML), rng, written (unix time)
    /checkpoint/positions       (N,3) node positions in the run's precision
    /checkpoint/integrator      attrs: the integrator's scalar state (dt, ...);
                                datasets: its array state, if any
    /checkpoint/driver          attrs: the run loop's counters (last_step, step_min, ...)

`frames` is the number of saved frames that belong to the checkpointed state
(all at or before `step`); a resume drops any frame after them.

Random numbers: the perturbations of the initial state are drawn once from
`scene.seed` before the first step; nothing random happens after the start, so
there is no generator state to keep (the `rng` attribute says so).
"""

from __future__ import annotations

import dataclasses
import time

import h5py
import numpy as np

from warpsheet.core.scene import Scene, SceneError
from warpsheet.io.runfile import open_run

GROUP = "checkpoint"
RNG_NOTE = "none used after the start (initial perturbations come from scene.seed)"
# Scene fields that may differ on a resume: they change how often state is saved, not the trajectory.
RESUME_MAY_CHANGE = ("checkpoint_every", "checkpoint_seconds")


class CheckpointError(ValueError):
    """A run file whose checkpoint is missing, unreadable or does not fit the run."""


@dataclasses.dataclass
class Checkpoint:
    """The state of a run at a step boundary."""

    step: int
    strain: float
    frames: int
    wall_time: float
    positions: np.ndarray
    integrator: dict
    integrator_name: str
    scene: str  # the scene as TOML
    driver: dict = dataclasses.field(default_factory=dict)  # the run loop's own counters (last step, ...)
    status: str = "running"  # the run file's status when read

    def write(self, f: h5py.File) -> None:
        """Write (or overwrite in place) /checkpoint in an open run file."""
        g = f.require_group(GROUP)
        _put(g, "positions", self.positions)
        g.attrs.update(step=int(self.step), strain=float(self.strain), frames=int(self.frames),
                       wall_time=float(self.wall_time), integrator=self.integrator_name, scene=self.scene,
                       rng=RNG_NOTE, written=time.time())
        state = g.require_group("integrator")
        arrays = {k: np.asarray(v.numpy() if hasattr(v, "numpy") else v)
                  for k, v in self.integrator.items() if _is_array(v)}
        scalars = {k: v for k, v in self.integrator.items() if k not in arrays}
        for key in set(state.attrs) - set(scalars):
            del state.attrs[key]
        for key in set(state) - set(arrays):
            del state[key]
        state.attrs.update(scalars)
        for key, value in arrays.items():
            _put(state, key, value)
        g.require_group("driver").attrs.update(self.driver)

    @classmethod
    def from_file(cls, f: h5py.File, source: str) -> "Checkpoint":
        if GROUP not in f:
            raise CheckpointError(f"run file '{source}': has no checkpoint (not written by a resumable warpsheet run)")
        g = f[GROUP]
        try:
            a = g.attrs
            state = g["integrator"]
            integrator = {k: _plain(v) for k, v in state.attrs.items()}
            integrator.update({k: state[k][()] for k in state})
            driver = {k: _plain(v) for k, v in g["driver"].attrs.items()} if "driver" in g else {}
            ckpt = cls(step=int(a["step"]), strain=float(a["strain"]), frames=int(a["frames"]),
                       wall_time=float(a["wall_time"]), positions=g["positions"][()], integrator=integrator,
                       integrator_name=str(a["integrator"]), scene=str(a["scene"]), driver=driver,
                       status=str(f.attrs.get("status", "running")))
        except (KeyError, OSError, ValueError) as exc:
            raise CheckpointError(f"run file '{source}': the checkpoint is incomplete or corrupt ({exc})") from None
        frames_on_file = f["trajectory/strain"].shape[0] if "trajectory/strain" in f else 0
        if ckpt.frames > frames_on_file:
            raise CheckpointError(f"run file '{source}': the checkpoint needs {ckpt.frames} frames, the file has {frames_on_file}")
        return ckpt


def read(path) -> Checkpoint:
    """The checkpoint of a run file, with a clear error for a missing, corrupt or foreign file."""
    with open_run(path) as f:
        try:
            return Checkpoint.from_file(f, str(path))
        except OSError as exc:  # a file that opens but whose contents are damaged
            raise CheckpointError(f"run file '{path}': unreadable ({exc})") from None


def scene_differences(stored, given) -> list[str]:
    """Fields in which `given` differs from the `stored` scene ("ca: stored 0.25, given 0.3")."""
    a, b = stored.to_dict(), given.to_dict()
    return [f"{key}: stored {a.get(key)!r}, given {b.get(key)!r}"
            for key in a if key not in RESUME_MAY_CHANGE and a.get(key) != b.get(key)]


class Cadence:
    """When to commit a checkpoint: every `every_steps` steps and every `seconds` of wall time
    (0 turns either off)."""

    def __init__(self, every_steps: int, seconds: float, step: int = 0, clock=time.monotonic):
        self.every_steps, self.seconds, self.clock = int(every_steps), float(seconds), clock
        self.mark(step)

    def mark(self, step: int) -> None:
        """A checkpoint was just written at `step`."""
        self.last_step, self.last_time = step, self.clock()

    def due(self, step: int) -> bool:
        by_steps = self.every_steps > 0 and step - self.last_step >= self.every_steps
        by_time = self.seconds > 0 and self.clock() - self.last_time >= self.seconds
        return by_steps or by_time


# -- helpers ---------------------------------------------------------------------


def _is_array(value) -> bool:
    return hasattr(value, "numpy") or (isinstance(value, np.ndarray) and value.ndim > 0)


def _put(group: h5py.Group, name: str, value: np.ndarray) -> None:
    """Write a dataset, in place when its shape and type are unchanged (no space leaks)."""
    value = np.asarray(value)
    if name in group and group[name].shape == value.shape and group[name].dtype == value.dtype:
        group[name][...] = value
    else:
        if name in group:
            del group[name]
        group.create_dataset(name, data=value)


def _plain(value):
    """An HDF5 attribute as a plain Python value (np.float64 -> float, bytes -> str)."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def resume_point(path, scene, ckpt: Checkpoint | None = None) -> Checkpoint:
    """The checkpoint to continue run file `path` from (`ckpt`, if already read from it),
    checked against `scene`: a changed scene, or a run that finished or blew up, is refused
    with a SceneError."""
    ckpt = read(path) if ckpt is None else ckpt
    stored = Scene.from_dict(Scene.parse_toml_text(ckpt.scene, source=f"{path}:/checkpoint"))
    changed = scene_differences(stored, scene)
    if changed:
        raise SceneError(f"resume '{path}': the scene differs from the one the run was started with "
                         f"({'; '.join(changed)}); a resume continues the stored scene unchanged "
                         f"(start a new run with initial = \"{path}\" to change it)")
    if ckpt.status in ("finished", "blew up"):
        done = "has finished" if ckpt.status == "finished" else "blew up (a resume would repeat it)"
        raise SceneError(f"resume '{path}': the run {done}; there is nothing to continue")
    return ckpt
