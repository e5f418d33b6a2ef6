"""The simulation driver: initial state, RK4 steps on the device, output cadence,
steady-state and blow-up checks, progress.

    sim = Simulation(Scene(ca=0.25, kb=1e-3, mesh=MeshSpec(n=12)))
    result = sim.run(out="run.h5")
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path

import numpy as np
import warp as wp

from . import integrators
from . import mesh as meshes
from .checkpoint import Cadence, Checkpoint, CheckpointError, resume_point
from .model import Model
from .observables import dipole_eigenvalues, force_dipole, half_length
from .scene import MeshSpec, Scene, SceneError

# Rough device-memory need per node of one sheet (positions, forces, 4 RK stages, ...)
BYTES_PER_NODE = 16 * 3 * 8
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


@dataclasses.dataclass
class RunResult:
    stop_reason: str  # steady | strain | unbounded | blowup
    strain: float
    steps: int
    half_length: float
    dipole_eigenvalues: np.ndarray
    wall_time: float
    positions: np.ndarray
    path: Path | None = None
    step_min: float = math.nan  # smallest and largest strain step taken (they differ for adaptive integrators)
    step_max: float = math.nan

    @property
    def seconds_per_step(self) -> float:
        return self.wall_time / max(self.steps, 1)


def build_mesh(spec: MeshSpec) -> meshes.SheetMesh:
    return meshes.disc(spec.n) if spec.file is None else meshes.load(spec.file)


def check_device(name: str) -> str:
    """Refuse a device Warp does not have, naming what is there."""
    wp.init()
    available = [d.alias for d in wp.get_devices()]
    alias = "cuda:0" if name == "cuda" else name
    if alias not in available:
        raise SceneError(f"scene.device = {name!r}: not available here; available devices: {', '.join(available)}")
    return alias


def default_cpu_threads() -> int:
    return max(1, min(os.cpu_count() or 1, 8))


def initial_positions(scene: Scene, mesh: meshes.SheetMesh) -> np.ndarray:
    """Rest (or a frame of an earlier run) plus the scene's random perturbations; or a saved
    stability mode of amplitude `perturb` added to its steady state (`mode:FILE.h5#K`)."""
    source = scene.initial_source()
    mode = scene.initial_mode()
    if mode is not None:
        from .stability import seeded_state

        x = seeded_state(mode[0], mode[1], scene.perturb, mesh.n_nodes)
    elif source is None:
        x = mesh.vertices.copy()
    else:
        from .io import read_frame

        x = read_frame(source[0], source[1], field="initial")
        if x.shape != mesh.vertices.shape:
            raise SceneError(
                f"scene.initial = {scene.initial!r}: has {len(x)} nodes but the mesh has {mesh.n_nodes}"
            )
    rng = np.random.default_rng(scene.seed)
    if scene.perturb_inplane > 0:
        x[:, [0, 2]] += scene.perturb_inplane * rng.standard_normal((mesh.n_nodes, 2))
    if scene.stiff:
        x[:, 1] = 0.0
    elif scene.perturb > 0 and mode is None:
        x[:, 1] += scene.perturb * rng.standard_normal(mesh.n_nodes)
    return x - x.mean(axis=0)


class Simulation:
    """One sheet advanced by RK4 with every stage on the device."""

    def __init__(self, scene: Scene, cpu_threads: int | None = None, log=None, mesh: meshes.SheetMesh | None = None,
                 positions: np.ndarray | None = None):
        """`positions`: the starting state (default: the scene's initial state)."""
        self.scene = scene
        self.log = log or (lambda msg: None)
        self.device = check_device(scene.device)
        if mesh is None and scene.mesh.estimated_nodes() is not None:
            self._check_memory(scene.mesh.estimated_nodes())  # refuse before building anything
        self.mesh = mesh if mesh is not None else build_mesh(scene.mesh)
        self._check_memory()
        threads = default_cpu_threads() if cpu_threads is None else cpu_threads
        self.model = Model([scene], self.mesh, self.device, cpu_threads=threads)
        self.dt = scene.step_size(self.mesh.l_min)

        self.integrator = integrators.make(scene.integrator, self.model, self.dt, rtol=scene.rtol, atol=scene.atol)
        x0 = initial_positions(scene, self.mesh) if positions is None else np.asarray(positions, dtype=np.float64)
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
            import psutil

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
        self.steps += 1
        self.strain += h
        self.last_step = h
        self.step_min, self.step_max = min(self.step_min, h), max(self.step_max, h)

    # -- checkpoints ----------------------------------------------------------

    def snapshot(self, frames: int = 0, wall_time: float = 0.0) -> Checkpoint:
        """Everything needed to continue exactly from this step boundary (see checkpoint.py);
        `frames` saved frames belong to it."""
        return Checkpoint(step=self.steps, strain=self.strain, frames=frames, wall_time=wall_time,
                          positions=self.x.numpy().copy(), integrator=self.integrator.state(),
                          integrator_name=self.integrator.name, scene=self.scene.to_toml(),
                          driver={"last_step": self.last_step, "step_min": self.step_min, "step_max": self.step_max})

    def restore(self, ckpt: Checkpoint) -> None:
        """Continue from a checkpoint of this scene: positions, step, strain, integrator state."""
        if ckpt.positions.shape != (self.mesh.n_nodes, 3) or ckpt.integrator_name != self.integrator.name:
            raise CheckpointError(f"checkpoint of {ckpt.positions.shape[0]} nodes, {ckpt.integrator_name} does not fit "
                                  f"this run ({self.mesh.n_nodes} nodes, {self.integrator.name})")
        self.x.assign(np.asarray(ckpt.positions, dtype=self.x.numpy().dtype))
        self.steps, self.strain = int(ckpt.step), float(ckpt.strain)
        for key, value in ckpt.driver.items():
            setattr(self, key, value)
        self.integrator.load_state(ckpt.integrator)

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

    # -- running --------------------------------------------------------------

    def _next_frame(self, total_steps: int, every: int, last_good, last_good_strain: float) -> bool:
        """Advance to the next saved frame; False once the run has reached its total strain.
        Fixed steps: `every` steps per frame. Adaptive steps: land on multiples of output_every."""
        if not self.integrator.adaptive:
            if self.steps >= total_steps:
                return False
            self.step(min(every - self.steps % every, total_steps - self.steps))  # a resume may start mid-frame
            return True
        end, every_strain = self.scene.strain, self.scene.output_every
        if self.strain >= end - 1e-12 * max(1.0, end):
            return False
        frame = math.floor(self.strain / every_strain + 1e-9) + 1
        try:
            self.advance_to(min(frame * every_strain, end))
        except integrators.StepSizeError as exc:
            raise BlowUp(self.strain, f"the adaptive step collapsed: {exc}", self.step_hint(), last_good, last_good_strain) from None
        return True

    def run(self, out: str | Path | None = None, progress: bool = True, overwrite: bool = False,
            observers: list | tuple = (), resume: bool = False) -> RunResult:
        """Run to the scene's total strain, a steady state, or unbounded stretching.

        Every saved frame goes to the run file `out` (if given) and to each observer's
        `append(obs)`; at the end each gets `finish(stop_reason, steps, wall_time, blowup=None)`.
        The run file gets a checkpoint every `scene.checkpoint_every` steps and every
        `scene.checkpoint_seconds`; `resume=True` continues `out` from its checkpoint
        (the scene must be the one stored there) exactly as if it had never stopped."""
        from tqdm import tqdm

        from .io import RunWriter

        scene = self.scene
        self.log(self.model.describe())
        stepping = (f"{scene.integrator}, first dt = {self.dt:.4g} strain, rtol = {self.integrator.rtol:g}, "
                    f"atol = {self.integrator.atol:g}" if self.integrator.adaptive else f"dt = {self.dt:.4g} strain")
        self.log(f"mesh: {self.mesh.n_nodes} nodes, {self.mesh.n_triangles} triangles, l_min = {self.mesh.l_min:.4g}; "
                 f"{stepping}; device {self.device}, {scene.precision}")
        sinks = list(observers)
        writer, ckpt = None, None
        if resume:
            if out is None:
                raise SceneError("resume: give the run file to continue (out=...)")
            ckpt = resume_point(out, scene)
            self.restore(ckpt)
            writer = RunWriter(out, scene, self.mesh, self.model, resume=ckpt)
            self.log(f"resuming {out} at strain {self.strain:.4g} (step {self.steps}, {writer.frames} frames kept)")
        elif out is not None:
            writer = RunWriter(out, scene, self.mesh, self.model, overwrite=overwrite, checkpoint=self.snapshot())
        if writer is not None:
            sinks.insert(0, writer)
        total_steps = max(1, math.ceil(scene.strain / self.dt - 1e-9))
        every = max(1, round(scene.output_every / self.dt))
        frame_strain = scene.output_every if self.integrator.adaptive else every * self.dt
        window = max(1, round(scene.steady_window / frame_strain))
        steady = SteadyState(scene.steady_tol, window)
        stop = "strain"
        t0 = time.perf_counter() - (ckpt.wall_time if ckpt is not None else 0.0)
        obs = self.observe()
        if ckpt is not None and writer.frames > 0:
            # Carry on from the saved frames: the steady-state history and the last good state.
            saved = writer.saved
            for hl, eig, pos in zip(saved["observables/half_length"][1:], saved["observables/dipole_eigenvalues"][1:],
                                    saved["trajectory/positions"][1:]):
                steady.update(hl, eig, pos)
            last_good, last_good_strain = saved["trajectory/positions"][-1], float(saved["trajectory/strain"][-1])
        else:
            last_good, last_good_strain = obs["positions"], 0.0
            for sink in sinks:
                sink.append(obs)
        cadence = Cadence(scene.checkpoint_every, scene.checkpoint_seconds, step=self.steps)

        def checkpoint_if_due():
            if cadence.due(self.steps):
                writer.commit(checkpoint=self.snapshot(writer.frames, time.perf_counter() - t0))
                cadence.mark(self.steps)

        interrupt_point = None  # the state at the last frame that passed the stop tests, for Ctrl-C
        if writer is not None:
            self._before_step = checkpoint_if_due
        bar = tqdm(total=round(scene.strain, 6), unit="strain", disable=not progress, leave=False,
                   bar_format="{l_bar}{bar}| {n:.3g}/{total:.3g} strain [{elapsed}<{remaining}{postfix}]")
        try:
            while self._next_frame(total_steps, every, last_good, last_good_strain):
                obs = self.observe()
                self.check_health(obs["positions"], last_good, last_good_strain)
                last_good, last_good_strain = obs["positions"], self.strain
                for sink in sinks:
                    sink.append(obs)
                settled = steady.update(obs["half_length"], obs["dipole_eigenvalues"], obs["positions"])
                rate = self.steps / (time.perf_counter() - t0)
                bar.set_postfix_str(f"l={obs['half_length']:.4f}, {rate:.0f} steps/s", refresh=False)
                bar.update(round(min(self.strain, scene.strain), 6) - bar.n)
                if obs["half_length"] > scene.max_half_length:
                    stop = "unbounded"
                    break
                if settled:
                    stop = "steady"
                    break
                if writer is not None:
                    checkpoint_if_due()  # after the stop tests, so a resume never skips one
                    interrupt_point = self.snapshot(writer.frames, time.perf_counter() - t0)
        except BlowUp as exc:
            for sink in sinks:
                sink.finish("blowup", self.steps, time.perf_counter() - t0, blowup=exc)
            raise
        except KeyboardInterrupt:
            if writer is not None:  # keep the frames, and resume from the last frame (a step may be half done)
                writer.commit(checkpoint=interrupt_point, status="interrupted")
            raise
        finally:
            self._before_step = None
            bar.close()
        wall = time.perf_counter() - t0
        for sink in sinks:
            sink.finish(stop, self.steps, wall)
        if self.integrator.adaptive:
            self.log(f"{self.integrator.name}: {self.integrator.accepted} steps accepted, {self.integrator.rejected} rejected; "
                     f"step {self.step_min:.3g} to {self.step_max:.3g} strain")
        return RunResult(stop, self.strain, self.steps, obs["half_length"], obs["dipole_eigenvalues"], wall,
                         obs["positions"], None if out is None else Path(out), step_min=self.step_min, step_max=self.step_max)


class SteadyState:
    """Steady-state test on quantities a rotation about the stretching axis leaves alone.

    The half-length along the axis and the eigenvalues of the force dipole do not
    change when the sheet turns rigidly about the stretching axis, so a shape that
    settles while slowly rotating (an S, a roll) counts as steady although its node
    positions never stop moving. Steady means: over the last `window` saved frames,
    the half-length spread by at most `tol * l` and every dipole eigenvalue by at most
    `tol` times the largest eigenvalue magnitude. tol = 0 turns the test off.

    l and the dipole change only at second order in a wrinkle's amplitude, so a
    flat state with a growing (or still decaying) wrinkle would pass that test. When
    positions are given, the sheet's thickness (the smallest principal extent, also
    rotation-invariant, first order in the amplitude) must settle too: its spread at
    most `tol * max(thickness, THICKNESS_FLOOR)`, or, for a nearly flat sheet
    (thickness below FLAT_THICKNESS), shrinking over the window: a decaying wrinkle
    on a stable flat state, which would take long to settle in relative terms."""

    THICKNESS_FLOOR = 1e-5  # lengths in a; below this a wrinkle counts as absent
    FLAT_THICKNESS = 1e-3  # lengths in a: the size of the default out-of-plane noise

    def __init__(self, tol: float, window: int):
        self.tol, self.window = float(tol), max(1, int(window))
        self.history: list[np.ndarray] = []

    def update(self, half_length: float, dipole_eigenvalues, positions=None) -> bool:
        """Record one saved frame; True once the last `window` frames agree within tol."""
        width = 0.0 if positions is None else sheet_thickness(positions)
        self.history.append(np.concatenate([[half_length, width], np.asarray(dipole_eigenvalues, dtype=np.float64)]))
        del self.history[: -self.window - 1]
        if self.tol <= 0 or len(self.history) <= self.window:
            return False
        h = np.array(self.history)
        spread = h.max(axis=0) - h.min(axis=0)
        eig_scale = max(float(np.abs(h[:, 2:]).max()), 1e-12)
        return bool(
            spread[0] <= self.tol * abs(h[-1, 0])
            and (spread[1] <= self.tol * max(h[-1, 1], self.THICKNESS_FLOOR)
                 or (h[-1, 1] <= self.FLAT_THICKNESS and h[-1, 1] < h[0, 1]))
            and np.all(spread[2:] <= self.tol * eig_scale)
        )


def sheet_thickness(positions) -> float:
    """Square root of the smallest eigenvalue of the gyration tensor: 0 for a flat sheet."""
    x = np.asarray(positions, dtype=np.float64)
    centred = x - x.mean(axis=0)
    return float(np.sqrt(max(np.linalg.eigvalsh(centred.T @ centred / len(x))[0], 0.0)))
