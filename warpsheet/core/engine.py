"""The engine: a batch of B >= 1 sheets' state on the device and the steps that advance it.

    engine = Engine(Scene(ca=0.25, kb=1e-3, mesh=MeshSpec(n=12)))
    engine.advance_to(1.0)          # strain
    obs = engine.observe()          # half-length, force dipole, positions

`Engine(scene)` is a batch of one; `Engine([scene, ...])` advances several sheets of one
mesh together (core/batch.py: what they share), every kernel launch covering all of
them, positions flat (B * N, 3) with node i of sheet b at b * N + i. The sheets do not
interact; they take one step, the smallest any scene's step rule asks for.

It knows no files: the run loop with output, checkpoints, the steady test and
progress is `warpsheet.runner.Simulation`, a subclass; `warpsheet.Ensemble` runs a
batch through the same stop tests. The blow-up guard (`check_health`, per sheet
`health_problems`) lives here because it needs the state and the integrator.
"""

from __future__ import annotations

import math
import time

import numpy as np
import psutil
import warp as wp

from warpsheet.core import budget, integrators, interrupts, kernel_loading
from warpsheet.core import mesh as meshes
from warpsheet.core.batch import check_shared
from warpsheet.core.device import check_device, default_cpu_threads
from warpsheet.core.model import Model
from warpsheet.core.observables import dipole_eigenvalues, force_dipole, half_length
from warpsheet.core.scene import MeshSpec, Scene, SceneError
from warpsheet.core.snapshot import DRIVER_COUNTERS

BYTES_PER_NODE = budget.BYTES_PER_NODE
MAX_NODES_CPU = 2_000_000
# Blow-up guard: largest relative edge change the velocity field may cause in one step.
RUNAWAY_EDGE_STRAIN_PER_STEP = 0.5
# Blow-up guard of fixed steps: largest gap (in l_min) between one step and two half steps.
UNRESOLVED_STEP_GAP = 1e-3


class BlowUp(RuntimeError):
    """The run became unphysical; carries the strain, cause and the knob to turn."""

    def __init__(self, strain: float, cause: str, knob: str, last_good: np.ndarray | None, last_good_strain: float):
        super().__init__(f"run blew up at strain {strain:.4g}: {cause}. Try: {knob}")
        self.strain, self.cause, self.knob = strain, cause, knob
        self.last_good, self.last_good_strain = last_good, last_good_strain


def build_mesh(spec: MeshSpec, allow_costly: bool = False) -> meshes.SheetMesh:
    return meshes.from_spec(spec, max_nodes=None if allow_costly else meshes.MAX_NODES)


def perturbed(scene: Scene, x: np.ndarray) -> np.ndarray:
    """`x` (a copy is changed) plus the scene's random perturbations, centred: in-plane noise of
    `perturb_inplane`, then out-of-plane noise of `perturb` (flexible sheets) or y = 0 (stiff ones).
    `out_of_plane = False` skips the out-of-plane noise (a stability mode already perturbs)."""
    x = np.array(x, dtype=np.float64)
    rng = np.random.default_rng(scene.seed)
    if scene.perturb_inplane > 0:
        x[:, [0, 2]] += scene.perturb_inplane * rng.standard_normal((len(x), 2))
    if scene.stiff:
        x[:, 1] = 0.0
    elif scene.perturb > 0 and scene.initial_mode() is None:
        x[:, 1] += scene.perturb * rng.standard_normal(len(x))
    return x - x.mean(axis=0)


def stacked(states: list[np.ndarray]) -> np.ndarray:
    """The sheets' (N, 3) states as one flat (B * N, 3) array (one sheet's as it is)."""
    return states[0] if len(states) == 1 else np.concatenate(states)


class StepLimit(SceneError):
    """A run that passed budget.step_limit: stopped between two steps, its state intact."""


class Engine:
    """A batch of sheets (one: `Engine(scene)`) advanced by its integrator with every stage on
    the device; no files.

    `snapshot()` / `restore()` carry the exact state across a stop (the runner stores it)."""

    def __init__(
        self,
        scene: Scene | list[Scene],
        cpu_threads: int | None = None,
        log=None,
        mesh: meshes.SheetMesh | None = None,
        positions: np.ndarray | None = None,
        allow_costly: bool = False,
        stokeslet_method: str = "auto",
    ):
        """`scene`: one scene, or a list of scenes that share SHARED_FIELDS (core/batch.py);
        `self.scene` is the first. `positions`: the starting state, (B * N, 3) (default:
        `initial_positions()`). A run whose cost estimate is absurd (core/budget.py, each
        sheet's) is refused unless `allow_costly`."""
        self.scenes = [scene] if isinstance(scene, Scene) else list(scene)
        if not self.scenes:
            raise SceneError("engine: give at least one scene")
        check_shared(self.scenes, "engine")
        self.scene = scene = self.scenes[0]
        if len(self.scenes) > 1 and scene.integrator != "rk4":
            raise SceneError(f"engine: integrator = {scene.integrator!r}: a batch of sheets takes fixed RK4 steps")
        self.log = log or (lambda msg: None)
        self.device = check_device(scene.device)
        if mesh is None and scene.mesh.estimated_nodes() is not None:
            self._check_memory(scene.mesh.estimated_nodes())  # refuse before building anything
            for sc in self.scenes:
                budget.check(sc, scene.mesh.estimated_nodes(), scene.mesh.estimated_l_min(), allow_costly)
        self.mesh = mesh if mesh is not None else build_mesh(scene.mesh, allow_costly)
        self._check_memory()
        for sc in self.scenes:
            budget.check(sc, self.mesh.n_nodes, self.mesh.l_min, allow_costly)
        # The estimate is checked again while a run goes (the runner sets `_step_bound` to this):
        # one far past it is stopped. Stepping by hand (`step`, `advance_to`) is not bounded.
        self.step_limit = max(
            budget.step_limit(sc, self.mesh.n_nodes, self.mesh.l_min, allow_costly) for sc in self.scenes
        )
        self._step_bound = math.inf
        threads = default_cpu_threads() if cpu_threads is None else cpu_threads
        # The starting state before the kernels: a bad initial file is refused without compiling anything.
        x0 = self.initial_positions() if positions is None else np.asarray(positions, dtype=np.float64)
        start = time.perf_counter()
        self.model = Model(
            self.scenes, self.mesh, self.device, cpu_threads=threads, load=False, stokeslet_method=stokeslet_method
        )
        # One step for every sheet: each is integrated at least as finely as it would be alone.
        self.dt = min(sc.step_size(self.mesh.l_min) for sc in self.scenes)
        self.integrator = integrators.make(scene.integrator, self.model, self.dt, rtol=scene.rtol, atol=scene.atol)
        # Every module a step launches, compiled in one parallel batch (only the scene's terms).
        modules = kernel_loading.modules_of(self.model.kernels() + self.integrator.kernels_used())
        to_compile = kernel_loading.uncached(modules, self.device)
        self.compiled_modules = len(to_compile) if to_compile is not None else None
        if to_compile is None:  # CUDA: Warp compiles what its cache lacks
            self.log(
                f"loading {len(modules)} kernel modules (a first run compiles them; cached in "
                f"{kernel_loading.cache_dir()}) ..."
            )
        elif to_compile:
            self.log(
                f"compiling {len(to_compile)} of {len(modules)} kernel modules (first run on this machine only, "
                f"about 20 s of CPU time for the main job; then cached in {kernel_loading.cache_dir()}) ..."
            )
        kernel_loading.load(modules, self.device)
        interrupts.check_pending()  # a stop lost during the (many-threaded) kernel load
        self.setup_seconds = time.perf_counter() - start  # mostly the compile, on a first run
        self.x = wp.array(x0, dtype=self.model.types.vec3, device=self.model.device)
        self.steps = 0
        self.strain = 0.0  # accumulated from the steps taken (adaptive steps vary)
        self.step_min, self.step_max, self.last_step = math.inf, 0.0, math.nan
        self._step = integrators.GraphStep(self.integrator, self.x)
        self._before_step = None  # set by run(): writes a checkpoint when one is due between frames
        self._reference_sign = np.sign(self.mesh.signed_areas(self.mesh.vertices))

    @property
    def n_sheets(self) -> int:
        return len(self.scenes)

    def _check_memory(self, n_nodes: int | None = None):
        n_nodes = len(self.scenes) * (self.mesh.n_nodes if n_nodes is None else n_nodes)
        need = n_nodes * BYTES_PER_NODE
        if self.device == "cpu":
            avail = psutil.virtual_memory().available
        else:
            avail = wp.get_device(self.device).free_memory
        if need > 0.8 * avail or (self.device == "cpu" and n_nodes > MAX_NODES_CPU):
            raise SceneError(
                f"scene.mesh: {n_nodes} nodes need about {need / 2**20:.1f} MiB, "
                f"more than 80% of the {avail / 2**20:.1f} MiB free on {self.device} (use a coarser mesh)"
            )

    # -- stepping -------------------------------------------------------------

    @property
    def use_graph(self) -> bool:
        """Whether fixed steps on CUDA replay a captured graph (default True)."""
        return self._step.enabled

    @use_graph.setter
    def use_graph(self, value: bool) -> None:
        self._step = integrators.GraphStep(self.integrator, self.x, enabled=value)

    @property
    def _graph(self):
        return self._step.graph

    def step(self, count: int = 1) -> None:
        """Advance `count` integrator steps (a captured CUDA graph of a fixed step is replayed on GPUs)."""
        for _ in range(count):
            if self._before_step is not None:
                self._before_step()
            self._count_step(self._step())

    def advance_to(self, target: float) -> None:
        """Step until the strain reaches `target`; adaptive steps are clipped to land on it."""
        if not self.integrator.adaptive:
            self.step(max(0, math.ceil((target - self.strain) / self.dt - 1e-9)))
            return
        while self.strain < target - 1e-12 * max(1.0, abs(target)):
            if self._before_step is not None:
                self._before_step()
            self._count_step(self.integrator.step(self.x, max_step=target - self.strain))

    def _count_step(self, h: float) -> None:
        if self.steps >= self._step_bound:
            raise StepLimit(
                f"scene: stopped at step {self.steps} (strain {self.strain:.4g} of {self.scene.strain:g}): "
                f"{budget.count_text(self.step_limit)} steps is {budget.STEP_LIMIT_FACTOR}x the estimate "
                f"({self.scene.integrator}, rtol = {self.scene.rtol:g}, atol = {self.scene.atol:g}); "
                "loosen the tolerances, or pass --allow-costly (allow_costly=True) to let it go on "
                "(docs/reports/faults.md, 'Cost refused up front')"
            )
        self.steps += 1
        self.strain += h
        self.last_step = h
        self.step_min, self.step_max = min(self.step_min, h), max(self.step_max, h)

    # -- checkpoints ----------------------------------------------------------

    def initial_positions(self) -> np.ndarray:
        """The rest shape plus each scene's perturbations, (B * N, 3). States from files
        (scene.initial a run or a stability file) are read by the runner (warpsheet.runner.Simulation)."""
        for sc in self.scenes:
            if sc.initial != "rest":
                raise SceneError(
                    f"scene.initial = {sc.initial!r}: the engine starts from rest or from given "
                    "positions; warpsheet.Simulation reads initial states from files"
                )
        return stacked([perturbed(sc, self.mesh.vertices) for sc in self.scenes])

    def snapshot(self) -> dict:
        """Everything needed to continue exactly from this step boundary."""
        return dict(
            step=self.steps,
            strain=self.strain,
            positions=self.x.numpy().copy(),
            integrator=self.integrator.state(),
            integrator_name=self.integrator.name,
            driver={"last_step": self.last_step, "step_min": self.step_min, "step_max": self.step_max},
        )

    def restore(self, state) -> None:
        """Continue from a snapshot of this scene (anything with snapshot()'s fields as attributes:
        a checkpoint read from a run file). The driver counters are read by name and type, never
        set by whatever names a file holds."""
        nodes = self.n_sheets * self.mesh.n_nodes
        if state.positions.shape != (nodes, 3) or state.integrator_name != self.integrator.name:
            raise SceneError(
                f"checkpoint of {state.positions.shape[0]} nodes, {state.integrator_name} does not fit "
                f"this run ({nodes} nodes, {self.integrator.name})"
            )
        dt = float(state.integrator.get("dt", math.nan))
        if not self.integrator.adaptive and not abs(dt - self.dt) <= 1e-12 * self.dt:
            # A fixed step other than the scene's would change the run (or, tiny, make it endless).
            raise SceneError(f"checkpoint integrator dt = {dt!r} is not this scene's fixed step {self.dt!r}")
        self.x.assign(np.asarray(state.positions, dtype=self.x.numpy().dtype))
        self.steps, self.strain = int(state.step), float(state.strain)
        for key in DRIVER_COUNTERS:
            if key in state.driver:
                setattr(self, key, float(state.driver[key]))
        self.integrator.load_state(state.integrator)

    def positions(self) -> np.ndarray:
        """Node positions, (B * N, 3): (N, 3) for one sheet."""
        return self.x.numpy().astype(np.float64)

    def forces(self) -> np.ndarray:
        """Elastic (fluid-borne) forces at the current state, (B * N, 3)."""
        f = self.integrator.f
        self.model.forces(self.x, f)
        return f.numpy().astype(np.float64)

    def velocities(self) -> np.ndarray:
        """Node velocities (time units) at the current state, (B * N, 3)."""
        v = wp.zeros_like(self.x)
        self.model.velocity(self.x, self.integrator.f, v)
        return v.numpy().astype(np.float64)

    def strain_velocities(self) -> np.ndarray:
        """Node velocities per unit strain (what the integrator steps) at the current state, (B * N, 3)."""
        v = wp.zeros_like(self.x)
        self.model.strain_velocity(self.x, self.integrator.f, v)
        return v.numpy().astype(np.float64)

    def observe(self) -> dict:
        """The one sheet's observables: strain, half-length, force dipole and its eigenvalues,
        positions (N, 3), steps. A batch has `observe_sheets()`."""
        if self.n_sheets != 1:
            raise ValueError(f"observe() is one sheet's; this batch has {self.n_sheets} (observe_sheets())")
        return self.observe_sheets()[0]

    def observe_sheets(self) -> list[dict]:
        """`observe()`'s dictionary for each sheet of the batch, in order."""
        n = self.mesh.n_nodes
        x, f = self.positions(), self.forces()
        out = []
        for b, sc in enumerate(self.scenes):
            xb = x if self.n_sheets == 1 else x[b * n : (b + 1) * n]
            d = force_dipole(xb, f[b * n : (b + 1) * n])
            out.append(
                {
                    "strain": self.strain,
                    "half_length": half_length(xb, sc.stretching_axis),
                    "dipole": d,
                    # NaN positions must reach check_health, not crash the eigenvalue solver first.
                    "dipole_eigenvalues": dipole_eigenvalues(d) if np.all(np.isfinite(d)) else np.full(3, np.nan),
                    "positions": xb,
                    "steps": self.steps,
                }
            )
        return out

    def step_hint(self) -> str:
        """The knob to turn when a run blows up, for the integrator and step rule in use."""
        sc = self.scene
        if self.integrator.adaptive:
            return f"a tighter tolerance (now rtol = {sc.rtol:g}; e.g. --set rtol={sc.rtol / 100:g}), or a coarser mesh"
        if sc.dt != "auto":
            return f'a smaller dt (now {self.dt:.3g} strain; e.g. --set dt={self.dt / 4:.3g}), or dt = "auto"'
        return (
            f"a smaller step (now {self.dt:.3g} strain from the auto rule; e.g. --set dt={self.dt / 4:.3g}), "
            f"or an adaptive integrator (--set integrator=dopri5)"
        )

    def check_health(self, x: np.ndarray, last_good: np.ndarray | None, last_good_strain: float) -> None:
        """Raise BlowUp on NaN/Inf, inverted or collapsed triangles, a runaway size or speed, or a
        fixed step that does not resolve the motion (step doubling); in a batch, of the first
        sheet with any (`health_problems`)."""
        for b, cause in enumerate(self.health_problems(x)):
            if cause is not None:
                where = f"sheet {b}: " if self.n_sheets > 1 else ""
                raise BlowUp(self.strain, where + cause, self.step_hint(), last_good, last_good_strain)

    def health_problems(self, x: np.ndarray | None = None, sheets=None) -> list[str | None]:
        """For each sheet, why it is unphysical (the first of check_health's tests it fails),
        or None. `x`: positions (B * N, 3), default the current ones; `sheets`: the sheets to
        test (default all; the others get None). The tests that cost evaluations (speed, step
        doubling) run once for the batch, and only while a tested sheet has passed the others."""
        x = self.positions() if x is None else np.asarray(x)
        n = self.mesh.n_nodes
        tested = range(self.n_sheets) if sheets is None else list(sheets)
        causes: list[str | None] = [None] * self.n_sheets
        for b in tested:
            causes[b] = self._shape_problem(x[b * n : (b + 1) * n], self.scenes[b])
        healthy = [b for b in tested if causes[b] is None]
        if healthy and math.isfinite(self.last_step):
            # Edge deformation in one step: |v_i - v_j| / |x_i - x_j| * step (strain units). A step that
            # changes an edge by more than half its length does not resolve the motion: an explicit
            # instability growing, long before positions overflow.
            e = self.mesh.edges
            v = self.strain_velocities()
            for b in healthy:
                xb, vb = x[b * n : (b + 1) * n], v[b * n : (b + 1) * n]
                rate = np.linalg.norm(vb[e[:, 0]] - vb[e[:, 1]], axis=1) / np.linalg.norm(
                    xb[e[:, 0]] - xb[e[:, 1]], axis=1
                )
                per_step = float(np.nan_to_num(rate, nan=np.inf).max()) * self.last_step
                if per_step > RUNAWAY_EDGE_STRAIN_PER_STEP:
                    causes[b] = (
                        f"runaway speed (an edge would change by {per_step:.3g} of its length "
                        f"in one step of {self.last_step:.3g} strain)"
                    )
            healthy = [b for b in healthy if causes[b] is None]
        if healthy and not self.integrator.adaptive and math.isfinite(self.last_step):
            # Past its stability limit a fixed step may not explode: bending forces saturate, and the
            # run settles into a bounded mesh-scale oscillation that no other test sees.
            gaps = self.step_doubling_gaps()
            for b in healthy:
                if gaps[b] > UNRESOLVED_STEP_GAP:
                    causes[b] = (
                        f"the step does not resolve the motion (one step and two half steps differ "
                        f"by {gaps[b]:.2g} l_min: an explicit-integration instability)"
                    )
        return causes

    def _shape_problem(self, x: np.ndarray, scene: Scene) -> str | None:
        """One sheet's positions (N, 3): NaN, collapsed or inverted triangles, or runaway size."""
        if not np.all(np.isfinite(x)):
            return "positions became NaN or infinite"
        _, area0 = self.mesh.reference_frames
        t = self.mesh.triangles
        area = 0.5 * np.linalg.norm(np.cross(x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]]), axis=1)
        if np.any(area < 1e-3 * area0):
            return f"{int((area < 1e-3 * area0).sum())} triangles collapsed"
        if scene.stiff and np.any(np.sign(self.mesh.signed_areas(x)) != self._reference_sign):
            return "a triangle inverted in the sheet's plane"
        if np.abs(x).max() > 1e3:
            return "runaway node positions (|x| > 1000)"
        return None

    def load_kernels(self) -> float:
        """Load every kernel a step launches (Warp compiles a module on its first use and caches
        it), by one step on a scratch copy of the state; returns the seconds it took. The state,
        the step counters and the integrator's state are left as they were."""
        start = time.perf_counter()
        saved = self.integrator.state()
        scratch = wp.clone(self.x)
        try:
            self.integrator.step(scratch)
        except integrators.StepSizeError:
            pass  # every kernel has run by then; the run meets (and reports) the failing step itself
        finally:
            self.integrator.load_state(saved)
        self.forces()  # observe() also evaluates the forces on their own
        wp.synchronize_device(self.device)
        return time.perf_counter() - start

    def step_doubling_gap(self) -> float:
        """Largest node distance, in units of l_min, between one fixed step and two half steps
        taken from the current state on scratch copies (the run does not advance). It is of
        order h^5 while the step resolves the motion, and of the order of the fast modes'
        amplitude past the stability limit: 1e-8 against 1e-2 in docs/accuracy.md. In a
        batch, the largest of `step_doubling_gaps()`."""
        return float(self.step_doubling_gaps().max())

    def step_doubling_gaps(self) -> np.ndarray:
        """`step_doubling_gap()` of each sheet, (B,)."""
        integ = self.integrator
        saved = integ.state()
        one, two = wp.clone(self.x), wp.clone(self.x)
        try:
            integ.step(one)
            integ.load_state({**saved, "dt": saved["dt"] / 2})
            integ.step(two)
            integ.step(two)
        finally:
            integ.load_state(saved)
        gap = np.linalg.norm(one.numpy().astype(np.float64) - two.numpy(), axis=1).reshape(self.n_sheets, -1)
        return np.nan_to_num(gap, nan=np.inf).max(axis=1) / self.mesh.l_min
