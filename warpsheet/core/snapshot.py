"""What an engine snapshot carries beyond positions and the integrator's state: the run
loop's counters, read back by name and as floats. Kept apart from the engine so that io
can check a checkpoint's schema without loading Warp."""

DRIVER_COUNTERS = ("last_step", "step_min", "step_max")
