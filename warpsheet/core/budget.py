"""What a run will cost, estimated before anything is built: steps, pair evaluations of the
all-pairs Stokeslet sum, memory, and the size of the run file. A run that cannot end in
any sensible time or space (`dt_max = 1e-300`, a 2-million-node mesh, a frame per step for
a million steps) is refused with the estimate (`check`), unless the caller allows it
(`warpsheet run --allow-costly`, `Simulation(..., allow_costly=True)`). The estimate
holds for adaptive steps (their tolerances) too, and a run that still takes far more steps
than estimated is stopped while it runs (`step_limit`).

Light on purpose (math only): the command line calls it before Warp loads.
"""

from __future__ import annotations

import dataclasses
import math

from warpsheet.core.scene import Scene, SceneError

# Rough memory need per node of one sheet (positions, forces, integrator stages, ...), bytes.
BYTES_PER_NODE = 16 * 3 * 8
# Refused unless allowed: more steps than this (1e8 steps of even a 5-node sheet is hours of
# launch overhead; of the 841-node disc on 2 CPU cores, months) ...
MAX_STEPS = 10**8
# ... or more Stokeslet pair evaluations than this (1e15: about 12 days at 1e9 pairs/s, a CPU's
# order; hours on a GPU; the 841-node disc to strain 10 with RK4 needs 6e10).
MAX_PAIR_EVALUATIONS = 1e15
# Velocity evaluations per step (dopri5: 6 new stages per accepted step, first-same-as-last).
STAGES = {"rk4": 4, "dopri5": 6, "bs32": 3}
# Adaptive steps are limited by stability (about the elastic time ca * l_min and 0.22 ca l_min^3 / kb
# for bending, docs/accuracy.md) or by rtol and atol (ACCURACY_STEP), whichever is smaller: the
# main job takes 1894 steps, estimated 6327.
ADAPTIVE_BENDING_LIMIT = 0.22
# Error-controlled steps: a pair of order p keeps its local error (order p+1) at the tolerance
# with steps of about ACCURACY_STEP * tol^(1/(p+1)) strain, tol that of a node near the centre
# (|x| about 0.1): atol + 0.1 rtol. Calibrated on real runs of the 41- and 85-node discs
# (flexible and stiff, rtol 1e-6 to 1e-14, atol 1e-8 to 0): the constant came out 0.6 to 2.7
# (bs32) and 0.27 to 1.0 (dopri5); the smallest, rounded down, keeps the estimate above the
# steps taken (bs32 at rtol = atol = 1e-14: 16400 steps per strain, estimated 90000). Not
# covered: a stiff sheet with atol = 0, whose centre node stays at the origin with no
# tolerance at all (100x more steps); the step limit below stops it.
ORDER = {"bs32": 2, "dopri5": 4}
ACCURACY_STEP = {"bs32": 0.5, "dopri5": 0.25}
CENTRE_RADIUS = 0.1
# Machine epsilon of each precision: the integrators floor rtol at 100 eps.
EPSILON = {"float64": 2.220446049250313e-16, "float32": 1.1920929e-07}
# A run stops once it has taken this many times its estimated steps (`step_limit`): the
# estimate is rough, a run far past it is not doing what the estimate assumed.
STEP_LIMIT_FACTOR = 20
# Checkpoints more often than every MIN_CHECKPOINT_EVERY steps cost a commit each (a copy of the
# file's changed blocks, several KiB of space): refused once a run would write more than
# MAX_CHECKPOINTS of them.
MIN_CHECKPOINT_EVERY = 100
MAX_CHECKPOINTS = 1000
# Saved per frame besides the positions: strains (2), half-length, dipole (9), eigenvalues (3).
FRAME_SCALARS = 15


@dataclasses.dataclass(frozen=True)
class Estimate:
    nodes: int
    steps: float  # math.inf when the step underflows
    pair_evaluations: float
    frames: float
    file_bytes: float  # the run file at the end
    memory_bytes: float

    def describe(self) -> str:
        return (
            f"{count_text(self.steps)} steps, {self.pair_evaluations:.3g} Stokeslet pair evaluations, "
            f"{count_text(self.frames)} frames ({_bytes(self.file_bytes)} run file), {_bytes(self.memory_bytes)} memory"
        )


def steps(scene: Scene, l_min: float) -> float:
    """Steps to run the scene's strain: strain/dt for fixed steps; for the adaptive pairs,
    strain over the smaller of their stability-limited and tolerance-limited steps."""
    if scene.integrator == "rk4":
        dt = scene.step_size(l_min)
    else:
        dt = min(scene.ca * l_min, accuracy_step(scene))
        if not scene.stiff:
            dt = min(dt, ADAPTIVE_BENDING_LIMIT * scene.ca * l_min**3 / scene.kb)
    if not dt > 0 or not math.isfinite(scene.strain / dt):
        return math.inf
    return float(math.ceil(scene.strain / dt - 1e-9))


def accuracy_step(scene: Scene) -> float:
    """The adaptive step (strain) its tolerances allow (ACCURACY_STEP)."""
    rtol = max(scene.rtol, 100 * EPSILON.get(scene.precision, EPSILON["float32"]))
    return ACCURACY_STEP[scene.integrator] * (scene.atol + CENTRE_RADIUS * rtol) ** (
        1.0 / (ORDER[scene.integrator] + 1)
    )


def step_limit(scene: Scene, nodes: int, l_min: float, allow_costly: bool = False) -> float:
    """Steps after which a run is stopped: STEP_LIMIT_FACTOR times the estimate (never fewer
    than 1000); infinite when `allow_costly`."""
    if allow_costly:
        return math.inf
    return max(1000.0, STEP_LIMIT_FACTOR * estimate(scene, nodes, l_min).steps)


def estimate(scene: Scene, nodes: int, l_min: float) -> Estimate:
    n_steps = steps(scene, l_min)
    if scene.integrator != "rk4":
        n_steps = max(n_steps, math.ceil(scene.strain / scene.output_every))  # adaptive steps land on every frame
    pairs = n_steps * STAGES[scene.integrator] * float(nodes) ** 2
    if scene.integrator == "rk4" and math.isfinite(n_steps):
        dt = scene.step_size(l_min)
        frames = math.ceil(n_steps / max(1, round(scene.output_every / dt))) + 1
    else:
        frames = scene.strain / scene.output_every + 1
    per_frame = (3 * nodes + FRAME_SCALARS) * 8
    # Besides the frames: the mesh (reference and triangles), and the checkpoint (positions,
    # integrator stages, the last good state).
    fixed = nodes * 3 * 8 * 2 + nodes * 3 * 8 * (STAGES[scene.integrator] + 3)
    return Estimate(
        nodes=nodes,
        steps=n_steps,
        pair_evaluations=pairs,
        frames=float(frames),
        file_bytes=frames * per_frame + fixed,
        memory_bytes=float(nodes) * BYTES_PER_NODE,
    )


def check(
    scene: Scene,
    nodes: int,
    l_min: float,
    allow_costly: bool = False,
    free_disk: float | None = None,
    free_memory: float | None = None,
    resume: tuple[float, float] | None = None,
) -> Estimate:
    """The estimate, or a SceneError naming it when the run is beyond MAX_STEPS,
    MAX_PAIR_EVALUATIONS, 80% of `free_memory` or (twice the file: a commit copies it)
    `free_disk` bytes. `resume` = (bytes of the run file now, strain it has run): a commit
    writes the whole file again, so a resume needs the file as it is plus twice what it
    still adds. `allow_costly` lifts the step and pair limits, never the memory or disk."""
    est = estimate(scene, nodes, l_min)
    need_disk = 2 * est.file_bytes
    if resume is not None:
        on_disk, done = resume
        rest = est.file_bytes * max(0.0, 1.0 - done / scene.strain)
        need_disk = on_disk + 2 * rest
    why = None
    if not math.isfinite(est.steps):
        why = f"the step size underflows (dt = {scene.step_size(l_min):.3g} strain for strain {scene.strain:g})"
    elif not allow_costly and est.steps > MAX_STEPS:
        why = f"{count_text(est.steps)} steps is more than {MAX_STEPS:.0e}"
    elif not allow_costly and est.pair_evaluations > MAX_PAIR_EVALUATIONS:
        why = f"{est.pair_evaluations:.3g} Stokeslet pair evaluations is more than {MAX_PAIR_EVALUATIONS:.0e}"
    elif not allow_costly and checkpoints(scene, est) > MAX_CHECKPOINTS:
        why = (
            f"checkpoint_every = {scene.checkpoint_every} would write {count_text(checkpoints(scene, est))} "
            f"checkpoints (at most {MAX_CHECKPOINTS} more often than every {MIN_CHECKPOINT_EVERY} steps; "
            f"raise checkpoint_every, or 0 for none)"
        )
    elif free_memory is not None and est.memory_bytes > 0.8 * free_memory:
        why = f"{_bytes(est.memory_bytes)} of memory is more than 80% of the {_bytes(free_memory)} free"
    elif free_disk is not None and need_disk > free_disk and resume is not None:
        why = (
            f"a resume of this run file ({_bytes(resume[0])} now) needs {_bytes(need_disk)} of disk (a commit "
            f"writes the whole file again, with {_bytes(need_disk - resume[0])} still to add, twice), more than "
            f"the {_bytes(free_disk)} free where it goes"
        )
    elif free_disk is not None and need_disk > free_disk:
        why = (
            f"the run file would reach {_bytes(est.file_bytes)} (twice that while a commit copies it), "
            f"more than the {_bytes(free_disk)} free where it goes (raise output_every)"
        )
    if why is None:
        return est
    allow = "" if not math.isfinite(est.steps) or "free" in why else "; pass --allow-costly to run it anyway"
    raise SceneError(
        f"scene: refused before start, {why}: {nodes} nodes, l_min = {l_min:.3g}, "
        f"{scene.integrator}, strain {scene.strain:g} -> {est.describe()} "
        f"(docs/reports/faults.md, 'Cost refused up front'){allow}"
    )


def checkpoints(scene: Scene, est: Estimate) -> float:
    """Checkpoints the run writes by step count, when that is more often than every
    MIN_CHECKPOINT_EVERY steps (else 0: a checkpoint that rare costs nothing worth refusing)."""
    every = scene.checkpoint_every
    if not 0 < every < MIN_CHECKPOINT_EVERY or not math.isfinite(est.steps):
        return 0.0
    return est.steps // every


def count_text(value: float) -> str:
    """A step or frame count as the refusals print it."""
    return "infinitely many" if not math.isfinite(value) else (f"{value:.3g}" if value >= 1e6 else f"{int(value)}")


def _bytes(value: float) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if value >= size:
            return f"{value / size:.3g} {unit}"
    return f"{int(value)} bytes"
