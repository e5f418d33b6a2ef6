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
from .model import Model
from .observables import dipole_eigenvalues, force_dipole, half_length
from .scene import MeshSpec, Scene, SceneError

# Rough device-memory need per node of one sheet (positions, forces, 4 RK stages, ...)
BYTES_PER_NODE = 16 * 3 * 8
MAX_NODES_CPU = 2_000_000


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
    """Rest (or a frame of an earlier run) plus the scene's random perturbations."""
    source = scene.initial_source()
    if source is None:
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
    elif scene.perturb > 0:
        x[:, 1] += scene.perturb * rng.standard_normal(mesh.n_nodes)
    return x - x.mean(axis=0)


class Simulation:
    """One sheet advanced by RK4 with every stage on the device."""

    def __init__(self, scene: Scene, cpu_threads: int | None = None, log=None, mesh: meshes.SheetMesh | None = None):
        self.scene = scene
        self.log = log or (lambda msg: None)
        self.device = check_device(scene.device)
        self.mesh = mesh if mesh is not None else build_mesh(scene.mesh)
        self._check_memory()
        threads = default_cpu_threads() if cpu_threads is None else cpu_threads
        self.model = Model([scene], self.mesh, self.device, cpu_threads=threads)
        self.dt = scene.step_size(self.mesh.l_min)

        self.integrator = integrators.make(scene.integrator, self.model, self.dt)
        self.x = wp.array(initial_positions(scene, self.mesh), dtype=self.model.types.vec3, device=self.model.device)
        self.steps = 0
        self._graph = None
        self._reference_sign = np.sign(self.mesh.signed_areas(self.mesh.vertices))

    @property
    def strain(self) -> float:
        return self.steps * self.dt

    def _check_memory(self):
        need = self.mesh.n_nodes * BYTES_PER_NODE
        if self.device == "cpu":
            import psutil

            avail = psutil.virtual_memory().available
        else:
            avail = wp.get_device(self.device).free_memory
        if need > 0.8 * avail or (self.device == "cpu" and self.mesh.n_nodes > MAX_NODES_CPU):
            raise SceneError(
                f"scene.mesh: {self.mesh.n_nodes} nodes need about {need / 2**30:.1f} GiB, "
                f"more than the {avail / 2**30:.1f} GiB free on {self.device}"
            )

    # -- stepping -------------------------------------------------------------

    def step(self, count: int = 1) -> None:
        """Advance `count` RK4 steps (a captured CUDA graph is replayed on GPUs)."""
        for _ in range(count):
            if self._graph is None and wp.get_device(self.device).is_cuda and self.model.repulsion is None:
                with wp.ScopedCapture(device=self.device) as capture:
                    self.integrator.step(self.x)
                self._graph = capture.graph
            if self._graph is not None:
                wp.capture_launch(self._graph)
            else:
                self.integrator.step(self.x)
            self.steps += 1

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
            "dipole_eigenvalues": dipole_eigenvalues(d),
            "positions": x,
        }

    def check_health(self, x: np.ndarray, last_good: np.ndarray | None, last_good_strain: float) -> None:
        """Raise BlowUp on NaN/Inf, inverted or collapsed triangles, or a runaway size."""
        dt_hint = f"a smaller dt (now {self.dt:.3g} strain; e.g. --set dt={self.dt / 4:.3g})"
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

    # -- running --------------------------------------------------------------

    def run(self, out: str | Path | None = None, progress: bool = True, overwrite: bool = False,
            observers: list | tuple = ()) -> RunResult:
        """Run to the scene's total strain, a steady state, or unbounded stretching.

        Every saved frame goes to the run file `out` (if given) and to each observer's
        `append(obs)`; at the end each gets `finish(stop_reason, steps, wall_time, blowup=None)`."""
        from tqdm import tqdm

        from .io import RunWriter

        scene = self.scene
        self.log(self.model.describe())
        self.log(f"mesh: {self.mesh.n_nodes} nodes, {self.mesh.n_triangles} triangles, l_min = {self.mesh.l_min:.4g}; "
                 f"dt = {self.dt:.4g} strain; device {self.device}, {scene.precision}")
        sinks = list(observers)
        if out is not None:
            sinks.insert(0, RunWriter(out, scene, self.mesh, self.model, overwrite=overwrite))
        total_steps = max(1, math.ceil(scene.strain / self.dt - 1e-9))
        every = max(1, round(scene.output_every / self.dt))
        window = max(1, round(scene.steady_window / (every * self.dt)))
        history: list[tuple[float, float]] = []
        stop = "strain"
        t0 = time.perf_counter()
        obs = self.observe()
        last_good, last_good_strain = obs["positions"], 0.0
        for sink in sinks:
            sink.append(obs)
        bar = tqdm(total=round(scene.strain, 6), unit="strain", disable=not progress, leave=False,
                   bar_format="{l_bar}{bar}| {n:.3g}/{total:.3g} strain [{elapsed}<{remaining}{postfix}]")
        try:
            while self.steps < total_steps:
                n = min(every, total_steps - self.steps)
                self.step(n)
                obs = self.observe()
                self.check_health(obs["positions"], last_good, last_good_strain)
                last_good, last_good_strain = obs["positions"], self.strain
                for sink in sinks:
                    sink.append(obs)
                history.append((obs["half_length"], obs["dipole_eigenvalues"][-1]))
                rate = self.steps / (time.perf_counter() - t0)
                bar.set_postfix_str(f"l={obs['half_length']:.4f}, {rate:.0f} steps/s", refresh=False)
                bar.update(round(min(self.strain, scene.strain), 6) - bar.n)
                if obs["half_length"] > scene.max_half_length:
                    stop = "unbounded"
                    break
                if scene.steady_tol > 0 and len(history) > window and _settled(history, window, scene.steady_tol):
                    stop = "steady"
                    break
        except BlowUp as exc:
            for sink in sinks:
                sink.finish("blowup", self.steps, time.perf_counter() - t0, blowup=exc)
            raise
        finally:
            bar.close()
        wall = time.perf_counter() - t0
        for sink in sinks:
            sink.finish(stop, self.steps, wall)
        return RunResult(stop, self.strain, self.steps, obs["half_length"], obs["dipole_eigenvalues"], wall,
                         obs["positions"], None if out is None else Path(out))


def _settled(history, window, tol) -> bool:
    """Half-length and largest dipole eigenvalue changed by less than tol (relative) over the window."""
    l_now, d_now = history[-1]
    l_old, d_old = history[-1 - window]
    return abs(l_now - l_old) <= tol * abs(l_now) and abs(d_now - d_old) <= tol * max(abs(d_now), 1e-12)
