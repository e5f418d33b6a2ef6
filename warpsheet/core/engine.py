"""The engine: one sheet's state on the device and the steps that advance it.

    engine = Engine(Scene(ca=0.25, kb=1e-3, mesh=MeshSpec(n=12)))
    engine.advance_to(1.0)          # strain
    obs = engine.observe()          # half-length, force dipole, positions

It knows no files: the run loop with output, checkpoints, the steady test and
progress is `warpsheet.runner.Simulation`, a subclass. The blow-up guard
(`check_health`) lives here because it needs the state and the integrator.
"""

from __future__ import annotations

import math
import time

import numpy as np
import psutil
import warp as wp

from warpsheet.core import budget, integrators, interrupts, kernel_loading
from warpsheet.core import mesh as meshes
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


class StepLimit(SceneError):
    """A run that passed budget.step_limit: stopped between two steps, its state intact."""


class Engine:
    """One sheet advanced by its integrator with every stage on the device; no files.

    `snapshot()` / `restore()` carry the exact state across a stop (the runner stores it)."""

    def __init__(self, scene: Scene, cpu_threads: int | None = None, log=None, mesh: meshes.SheetMesh | None = None,
                 positions: np.ndarray | None = None, allow_costly: bool = False):
        """`positions`: the starting state (default: `initial_positions()`). A run whose cost
        estimate is absurd (core/budget.py) is refused unless `allow_costly`."""
        self.scene = scene
        self.log = log or (lambda msg: None)
        self.device = check_device(scene.device)
        if mesh is None and scene.mesh.estimated_nodes() is not None:
            self._check_memory(scene.mesh.estimated_nodes())  # refuse before building anything
            budget.check(scene, scene.mesh.estimated_nodes(), scene.mesh.estimated_l_min(), allow_costly)
        self.mesh = mesh if mesh is not None else build_mesh(scene.mesh, allow_costly)
        self._check_memory()
        budget.check(scene, self.mesh.n_nodes, self.mesh.l_min, allow_costly)
        # The estimate is checked again while a run goes (the runner sets `_step_bound` to this):
        # one far past it is stopped. Stepping by hand (`step`, `advance_to`) is not bounded.
        self.step_limit = budget.step_limit(scene, self.mesh.n_nodes, self.mesh.l_min, allow_costly)
        self._step_bound = math.inf
        threads = default_cpu_threads() if cpu_threads is None else cpu_threads
        # The starting state before the kernels: a bad initial file is refused without compiling anything.
        x0 = self.initial_positions() if positions is None else np.asarray(positions, dtype=np.float64)
        start = time.perf_counter()
        self.model = Model([scene], self.mesh, self.device, cpu_threads=threads, load=False)
        self.dt = scene.step_size(self.mesh.l_min)
        self.integrator = integrators.make(scene.integrator, self.model, self.dt, rtol=scene.rtol, atol=scene.atol)
        # Every module a step launches, compiled in one parallel batch (only the scene's terms).
        modules = kernel_loading.modules_of(self.model.kernels() + self.integrator.kernels_used())
        to_compile = kernel_loading.uncached(modules, self.device)
        self.compiled_modules = len(to_compile) if to_compile is not None else None
        if to_compile is None:  # CUDA: Warp compiles what its cache lacks
            self.log(f"loading {len(modules)} kernel modules (a first run compiles them; cached in "
                     f"{kernel_loading.cache_dir()}) ...")
        elif to_compile:
            self.log(f"compiling {len(to_compile)} of {len(modules)} kernel modules (first run on this machine only, "
                     f"about 20 s of CPU time for the main job; then cached in {kernel_loading.cache_dir()}) ...")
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

    def _check_memory(self, n_nodes: int | None = None):
        n_nodes = self.mesh.n_nodes if n_nodes is None else n_nodes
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
                "(docs/reports/faults.md, 'Cost refused up front')")
        self.steps += 1
        self.strain += h
        self.last_step = h
        self.step_min, self.step_max = min(self.step_min, h), max(self.step_max, h)

    # -- checkpoints ----------------------------------------------------------

    def initial_positions(self) -> np.ndarray:
        """The rest shape plus the scene's perturbations. States from files (scene.initial a run
        or a stability file) are read by the runner (warpsheet.runner.Simulation)."""
        if self.scene.initial != "rest":
            raise SceneError(f"scene.initial = {self.scene.initial!r}: the engine starts from rest or from given "
                             "positions; warpsheet.Simulation reads initial states from files")
        return perturbed(self.scene, self.mesh.vertices)

    def snapshot(self) -> dict:
        """Everything needed to continue exactly from this step boundary."""
        return dict(step=self.steps, strain=self.strain, positions=self.x.numpy().copy(),
                    integrator=self.integrator.state(), integrator_name=self.integrator.name,
                    driver={"last_step": self.last_step, "step_min": self.step_min, "step_max": self.step_max})

    def restore(self, state) -> None:
        """Continue from a snapshot of this scene (anything with snapshot()'s fields as attributes:
        a checkpoint read from a run file). The driver counters are read by name and type, never
        set by whatever names a file holds."""
        if state.positions.shape != (self.mesh.n_nodes, 3) or state.integrator_name != self.integrator.name:
            raise SceneError(f"checkpoint of {state.positions.shape[0]} nodes, {state.integrator_name} does not fit "
                             f"this run ({self.mesh.n_nodes} nodes, {self.integrator.name})")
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
        return self.x.numpy().astype(np.float64)

    def forces(self) -> np.ndarray:
        """Elastic (fluid-borne) forces at the current state."""
        f = self.integrator.f
        self.model.forces(self.x, f)
        return f.numpy().astype(np.float64)

    def velocities(self) -> np.ndarray:
        """Node velocities (time units) at the current state."""
        v = wp.zeros_like(self.x)
        self.model.velocity(self.x, self.integrator.f, v)
        return v.numpy().astype(np.float64)

    def observe(self) -> dict:
        x = self.positions()
        d = force_dipole(x, self.forces())
        return {
            "strain": self.strain,
            "half_length": half_length(x, self.scene.stretching_axis),
            "dipole": d,
            # NaN positions must reach check_health, not crash the eigenvalue solver first.
            "dipole_eigenvalues": dipole_eigenvalues(d) if np.all(np.isfinite(d)) else np.full(3, np.nan),
            "positions": x,
            "steps": self.steps,
        }

    def step_hint(self) -> str:
        """The knob to turn when a run blows up, for the integrator and step rule in use."""
        sc = self.scene
        if self.integrator.adaptive:
            return f"a tighter tolerance (now rtol = {sc.rtol:g}; e.g. --set rtol={sc.rtol / 100:g}), or a coarser mesh"
        if sc.dt != "auto":
            return f"a smaller dt (now {self.dt:.3g} strain; e.g. --set dt={self.dt / 4:.3g}), or dt = \"auto\""
        return (f"a smaller step (now {self.dt:.3g} strain from the auto rule; e.g. --set dt={self.dt / 4:.3g}), "
                f"or an adaptive integrator (--set integrator=dopri5)")

    def check_health(self, x: np.ndarray, last_good: np.ndarray | None, last_good_strain: float) -> None:
        """Raise BlowUp on NaN/Inf, inverted or collapsed triangles, a runaway size or speed, or a
        fixed step that does not resolve the motion (step doubling)."""
        dt_hint = self.step_hint()
        if not np.all(np.isfinite(x)):
            raise BlowUp(self.strain, "positions became NaN or infinite", dt_hint, last_good, last_good_strain)
        _, area0 = self.mesh.reference_frames
        t = self.mesh.triangles
        area = 0.5 * np.linalg.norm(np.cross(x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]]), axis=1)
        if np.any(area < 1e-3 * area0):
            raise BlowUp(self.strain, f"{int((area < 1e-3 * area0).sum())} triangles collapsed", dt_hint, last_good, last_good_strain)
        if self.scene.stiff and np.any(np.sign(self.mesh.signed_areas(x)) != self._reference_sign):
            raise BlowUp(self.strain, "a triangle inverted in the sheet's plane", dt_hint, last_good, last_good_strain)
        if np.abs(x).max() > 1e3:
            raise BlowUp(self.strain, "runaway node positions (|x| > 1000)", dt_hint, last_good, last_good_strain)
        if math.isfinite(self.last_step):
            # Edge deformation in one step: |v_i - v_j| / |x_i - x_j| * step (time units). A step that
            # changes an edge by more than half its length does not resolve the motion: an explicit
            # instability growing, long before positions overflow.
            e = self.mesh.edges
            v = self.velocities()
            rate = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1) / np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
            per_step = float(np.nan_to_num(rate, nan=np.inf).max()) * self.last_step / self.scene.ca
            if per_step > RUNAWAY_EDGE_STRAIN_PER_STEP:
                raise BlowUp(self.strain, f"runaway speed (an edge would change by {per_step:.3g} of its length "
                             f"in one step of {self.last_step:.3g} strain)", dt_hint, last_good, last_good_strain)
        if not self.integrator.adaptive and math.isfinite(self.last_step):
            # Past its stability limit a fixed step may not explode: bending forces saturate, and the
            # run settles into a bounded mesh-scale oscillation that no other test sees.
            gap = self.step_doubling_gap()
            if gap > UNRESOLVED_STEP_GAP:
                raise BlowUp(self.strain, f"the step does not resolve the motion (one step and two half steps differ "
                             f"by {gap:.2g} l_min: an explicit-integration instability)", dt_hint, last_good, last_good_strain)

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
        amplitude past the stability limit: 1e-8 against 1e-2 in docs/accuracy.md."""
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
        gap = np.linalg.norm(one.numpy().astype(np.float64) - two.numpy(), axis=1)
        return float(np.nan_to_num(gap, nan=np.inf).max()) / self.mesh.l_min
