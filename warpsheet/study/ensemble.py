"""Batched ensembles: B independent sheets on one mesh, each with its own ca, kb,
c, phi0 and seed, advanced together by fixed RK4 steps (each scene sets integrator = "rk4")
so that every kernel launch covers the whole batch. This is what fills a GPU at n = 20.

    scenes = [Scene(ca=ca, kb=1e-3, seed=s, integrator="rk4", mesh=MeshSpec(n=12))
              for ca in (0.1, 0.2) for s in (0, 1)]
    result = Ensemble(scenes).run()
    result.half_length  # one per sheet

A thin layer over the engine: the batch is one `Simulation` of B sheets (core/engine.py;
initial states read as a run reads them), and each sheet goes through the run's checks,
the blow-up guard (`health_problems`) and `StopTests`, on its own. All sheets take the
same strain step, the smallest that any scene's step rule asks for. On CUDA one RK4 step
of the whole batch is captured in a graph and replayed.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from tqdm import tqdm

from warpsheet.core.batch import check_shared
from warpsheet.core.scene import Scene, SceneError
from warpsheet.runner import Simulation, StopTests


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
        raise SceneError(
            f'ensemble: integrator = {first.integrator!r}: ensembles take fixed RK4 steps (integrator = "rk4")'
        )
    return scenes


class Ensemble:
    """B sheets of one mesh advanced together by RK4, every stage on the device."""

    def __init__(
        self,
        scenes,
        cpu_threads: int | None = None,
        mesh=None,
        stokeslet_method: str = "auto",
        allow_costly: bool = False,
    ):
        self.scenes = check_scenes(scenes)
        self.engine = Simulation(
            self.scenes,
            cpu_threads=cpu_threads,
            mesh=mesh,
            stokeslet_method=stokeslet_method,
            allow_costly=allow_costly,
        )
        self.device, self.mesh, self.model = self.engine.device, self.engine.mesh, self.engine.model
        self.dt, self.integrator = self.engine.dt, self.engine.integrator

    @property
    def x(self):
        return self.engine.x

    @property
    def _graph(self):
        return self.engine._graph

    @property
    def n_sheets(self) -> int:
        return len(self.scenes)

    @property
    def steps(self) -> int:
        return self.engine.steps

    @property
    def strain(self) -> float:
        return self.engine.strain

    def step(self, count: int = 1) -> None:
        """Advance every sheet by `count` RK4 steps (a captured CUDA graph is replayed on GPUs)."""
        self.engine.step(count)

    def positions(self) -> np.ndarray:
        """(B, N, 3) node positions, each sheet centred on its centroid."""
        return self.engine.positions().reshape(self.n_sheets, self.mesh.n_nodes, 3)

    def forces(self) -> np.ndarray:
        """(B, N, 3) elastic (fluid-borne) forces at the current state."""
        return self.engine.forces().reshape(self.n_sheets, self.mesh.n_nodes, 3)

    def observe(self) -> dict:
        """Per-sheet half-length (B,), dipole (B,3,3) and its eigenvalues (B,3), and positions (B,N,3)."""
        return stack_sheets(self.engine.observe_sheets(), self.strain)

    def run(self, strain: float | None = None, progress: bool = True, on_frame=None) -> EnsembleResult:
        """Run to `strain` (default: the largest scene strain). Every output interval (the
        smallest scene output_every) each sheet is checked as a run checks its frames: the
        blow-up guard stops it as `blowup`, a half-length past its max_half_length as
        `unbounded`, a settled half-length and dipole as `steady` (runner.StopTests). Stopped
        sheets are left to drift (they cannot disturb the others); the run ends at `strain`
        or when every sheet has stopped.

        `on_frame(obs, reasons)`, if given, is called after every such check with the
        observables of `observe()` and each sheet's stop reason so far ("" while it runs);
        a true return ends the run there (the sheets still running end as "strain")."""
        engine = self.engine
        total = max(sc.strain for sc in self.scenes) if strain is None else float(strain)
        total_steps = max(1, math.ceil(total / self.dt - 1e-9))
        every = max(1, round(min(sc.output_every for sc in self.scenes) / self.dt))
        stop_tests = [StopTests(sc, every * self.dt) for sc in self.scenes]
        reasons = [""] * self.n_sheets
        frozen: dict[int, dict] = {}  # sheet -> its observables when it stopped
        t0 = time.perf_counter()
        sheets = engine.observe_sheets()
        bar = tqdm(
            total=round(total, 6),
            unit="strain",
            disable=not progress,
            leave=False,
            bar_format="{l_bar}{bar}| {n:.3g}/{total:.3g} strain [{elapsed}<{remaining}{postfix}]",
        )
        try:
            while engine.steps < total_steps and not all(reasons):
                engine.step(min(every, total_steps - engine.steps))
                sheets = engine.observe_sheets()
                running = [b for b in range(self.n_sheets) if not reasons[b]]
                causes = engine.health_problems(sheets=running)
                for b in running:
                    reasons[b] = "blowup" if causes[b] is not None else stop_tests[b](sheets[b])
                    if reasons[b]:
                        frozen[b] = sheets[b]
                bar.set_postfix_str(f"{sum(map(bool, reasons))}/{self.n_sheets} stopped", refresh=False)
                bar.update(round(min(self.strain, total), 6) - bar.n)
                if on_frame is not None and on_frame(stack_sheets(sheets, self.strain), list(reasons)):
                    break
        finally:
            bar.close()
        wall = time.perf_counter() - t0
        obs = stack_sheets([frozen.get(b, sheet) for b, sheet in enumerate(sheets)], self.strain)
        return EnsembleResult(
            self.strain,
            self.steps,
            wall,
            [r or "strain" for r in reasons],
            obs["half_length"],
            obs["dipole_eigenvalues"],
            obs["positions"],
        )


def stack_sheets(sheets: list[dict], strain: float) -> dict:
    """The engine's per-sheet observables as arrays with the sheet first."""
    return {
        "strain": strain,
        **{
            key: np.array([sheet[key] for sheet in sheets])
            for key in ("half_length", "dipole", "dipole_eigenvalues", "positions")
        },
    }
