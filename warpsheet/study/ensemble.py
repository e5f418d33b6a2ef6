"""Batched ensembles: B independent sheets on one mesh, each with its own ca, kb,
c, phi0 and seed, advanced together by RK4 so that every kernel launch covers the
whole batch (`Model` keeps the sheets in flat arrays, node i of sheet b at
b * n_nodes + i). This is what fills a GPU at n = 20 and what sweeps use.

    scenes = [Scene(ca=ca, kb=1e-3, seed=s, mesh=MeshSpec(n=12)) for ca in (0.1, 0.2) for s in (0, 1)]
    result = Ensemble(scenes).run()
    result.half_length  # one per sheet

All sheets take the same strain step, the smallest that any scene's step rule
asks for, so each sheet is integrated at least as finely as it would be alone.
Sheets do not interact: each sees only its own Stokeslet sum and forces. On CUDA
one RK4 step of the whole batch is captured in a graph and replayed.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import warp as wp
from tqdm import tqdm

from warpsheet.core import integrators
from warpsheet.core.batch import check_shared
from warpsheet.core.device import check_device, default_cpu_threads
from warpsheet.core.engine import build_mesh
from warpsheet.core.model import Model
from warpsheet.core.observables import dipole_eigenvalues, force_dipole, half_length
from warpsheet.core.scene import Scene, SceneError
from warpsheet.runner import SteadyState, initial_positions

@dataclasses.dataclass
class EnsembleResult:
    strain: float
    steps: int
    wall_time: float
    stop_reasons: list[str]  # per sheet: strain | steady | unbounded | blowup
    half_length: np.ndarray  # (B,)
    dipole_eigenvalues: np.ndarray  # (B, 3)
    positions: np.ndarray  # (B, N, 3)

    @property
    def sheet_steps_per_second(self) -> float:
        return len(self.stop_reasons) * self.steps / max(self.wall_time, 1e-12)


def check_scenes(scenes) -> list[Scene]:
    """The batch as a list, refusing scenes that cannot share one model (naming the field)."""
    scenes = list(scenes)
    if not scenes:
        raise SceneError("ensemble: give at least one scene")
    for i, sc in enumerate(scenes):
        if not isinstance(sc, Scene):
            raise SceneError(f"ensemble: scenes[{i}] is a {type(sc).__name__}, not a Scene")
    check_shared(scenes, "ensemble")
    first = scenes[0]
    if first.integrator != "rk4":
        raise SceneError(f"ensemble: integrator = {first.integrator!r}: ensembles take fixed RK4 steps (integrator = \"rk4\")")
    return scenes


class Ensemble:
    """B sheets of one mesh advanced together by RK4, every stage on the device."""

    def __init__(self, scenes, cpu_threads: int | None = None, mesh=None, stokeslet_method: str = "auto"):
        self.scenes = check_scenes(scenes)
        first = self.scenes[0]
        self.device = check_device(first.device)
        self.mesh = mesh if mesh is not None else build_mesh(first.mesh)
        threads = default_cpu_threads() if cpu_threads is None else cpu_threads
        self.model = Model(self.scenes, self.mesh, self.device, cpu_threads=threads, stokeslet_method=stokeslet_method)
        self.dt = min(sc.step_size(self.mesh.l_min) for sc in self.scenes)
        self.integrator = integrators.make("rk4", self.model, self.dt)
        x0 = np.concatenate([initial_positions(sc, self.mesh) for sc in self.scenes])
        self.x = wp.array(x0, dtype=self.model.types.vec3, device=self.model.device)
        self.steps = 0
        self._step = integrators.GraphStep(self.integrator, self.x)

    @property
    def _graph(self):
        return self._step.graph

    @property
    def n_sheets(self) -> int:
        return len(self.scenes)

    @property
    def strain(self) -> float:
        return self.steps * self.dt

    def step(self, count: int = 1) -> None:
        """Advance every sheet by `count` RK4 steps (a captured CUDA graph is replayed on GPUs)."""
        for _ in range(count):
            self._step()
            self.steps += 1

    def positions(self) -> np.ndarray:
        """(B, N, 3) node positions, each sheet centred on its centroid."""
        return self.x.numpy().astype(np.float64).reshape(self.n_sheets, self.mesh.n_nodes, 3)

    def forces(self) -> np.ndarray:
        """(B, N, 3) elastic (fluid-borne) forces at the current state."""
        f = self.integrator.f
        self.model.forces(self.x, f)
        return f.numpy().astype(np.float64).reshape(self.n_sheets, self.mesh.n_nodes, 3)

    def observe(self) -> dict:
        """Per-sheet half-length (B,), dipole (B,3,3) and its eigenvalues (B,3), and positions."""
        x, f = self.positions(), self.forces()
        dipoles = np.array([force_dipole(xb, fb) for xb, fb in zip(x, f)])
        eig = np.array([dipole_eigenvalues(d) if np.all(np.isfinite(d)) else np.full(3, np.nan) for d in dipoles])
        hl = np.array([half_length(xb, sc.stretching_axis) for xb, sc in zip(x, self.scenes)])
        return {"strain": self.strain, "half_length": hl, "dipole": dipoles, "dipole_eigenvalues": eig, "positions": x}

    def run(self, strain: float | None = None, progress: bool = True, on_frame=None) -> EnsembleResult:
        """Run to `strain` (default: the largest scene strain). Every output interval (the
        smallest scene output_every) each sheet is checked: NaN positions stop it as
        `blowup`, a half-length past its max_half_length as `unbounded`, a settled half-length
        and dipole as `steady`. Stopped sheets are left to drift (they cannot disturb the
        others); the run ends at `strain` or when every sheet has stopped.

        `on_frame(obs, reasons)`, if given, is called after every such check with the
        observables of `observe()` and each sheet's stop reason so far ("" while it runs);
        a true return ends the run there (the sheets still running end as "strain")."""
        total = max(sc.strain for sc in self.scenes) if strain is None else float(strain)
        total_steps = max(1, math.ceil(total / self.dt - 1e-9))
        every = max(1, round(min(sc.output_every for sc in self.scenes) / self.dt))
        steadies = [SteadyState(sc.steady_tol, max(1, round(sc.steady_window / (every * self.dt)))) for sc in self.scenes]
        reasons = [""] * self.n_sheets
        frozen: dict[int, dict] = {}  # sheet -> its observables when it stopped
        t0 = time.perf_counter()
        obs = self.observe()
        bar = tqdm(total=round(total, 6), unit="strain", disable=not progress, leave=False,
                   bar_format="{l_bar}{bar}| {n:.3g}/{total:.3g} strain [{elapsed}<{remaining}{postfix}]")
        try:
            while self.steps < total_steps and not all(reasons):
                self.step(min(every, total_steps - self.steps))
                obs = self.observe()
                for b, sc in enumerate(self.scenes):
                    if reasons[b]:
                        continue
                    if not np.all(np.isfinite(obs["positions"][b])):
                        reasons[b] = "blowup"
                    elif obs["half_length"][b] > sc.max_half_length:
                        reasons[b] = "unbounded"
                    elif steadies[b].update(obs["half_length"][b], obs["dipole_eigenvalues"][b], obs["positions"][b]):
                        reasons[b] = "steady"
                    if reasons[b]:
                        frozen[b] = {k: obs[k][b] for k in ("half_length", "dipole_eigenvalues", "positions")}
                bar.set_postfix_str(f"{sum(map(bool, reasons))}/{self.n_sheets} stopped", refresh=False)
                bar.update(round(min(self.strain, total), 6) - bar.n)
                if on_frame is not None and on_frame(obs, list(reasons)):
                    break
        finally:
            bar.close()
        wall = time.perf_counter() - t0
        for b in frozen:
            for k, value in frozen[b].items():
                obs[k][b] = value
        return EnsembleResult(self.strain, self.steps, wall, [r or "strain" for r in reasons],
                              obs["half_length"], obs["dipole_eigenvalues"], obs["positions"])
