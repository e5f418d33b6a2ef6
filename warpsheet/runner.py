"""A run: the engine plus what watches it. Every saved frame goes to the run file
(HDF5, with atomic checkpoints), to any observers (a USD movie, ...) and through the
blow-up guard and the stop tests (`StopTests`: unbounded, steady); a progress bar shows
the strain.

    sim = Simulation(Scene(ca=0.25, kb=1e-3, mesh=MeshSpec(n=12)))
    result = sim.run(out="run.h5")

`warpsheet.Ensemble` runs a batch of sheets through the same engine, guard and stop tests.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from warpsheet.core import integrators, interrupts
from warpsheet.core.engine import BlowUp, Engine, StepLimit, perturbed, stacked
from warpsheet.core.mesh import SheetMesh
from warpsheet.core.scene import Scene, SceneError
from warpsheet.io.checkpoint import Cadence, Checkpoint, resume_point
from warpsheet.io.modes import seeded_state
from warpsheet.io.runfile import RunWriter, read_frame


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


def initial_positions(scene: Scene, mesh: SheetMesh) -> np.ndarray:
    """Rest (or a frame of an earlier run) plus the scene's random perturbations; or a saved
    stability mode of amplitude `perturb` added to its steady state (`mode:FILE.h5#K`)."""
    source = scene.initial_source()
    mode = scene.initial_mode()
    if mode is not None:
        x = seeded_state(mode[0], mode[1], scene.perturb, mesh.n_nodes)
    elif source is None:
        x = mesh.vertices.copy()
    else:
        x = read_frame(source[0], source[1], field="initial")
        if x.shape != mesh.vertices.shape:
            raise SceneError(f"scene.initial = {scene.initial!r}: has {len(x)} nodes but the mesh has {mesh.n_nodes}")
    return perturbed(scene, x)


BAR_STOP = {"steady": "steady", "strain": "end strain", "unbounded": "unbounded"}  # the final bar's last word

# Where the cache cannot be inspected (CUDA): loading cached kernels takes well under a second.
COMPILED_AFTER = 1.0


class Simulation(Engine):
    """One sheet's run: the engine, its initial state from the scene (files included), and
    `run()`, the loop that saves, checks and stops. Given a list of scenes it is a batch
    whose initial states come from the scenes too (warpsheet.Ensemble runs those)."""

    def initial_positions(self) -> np.ndarray:
        return stacked([initial_positions(sc, self.mesh) for sc in self.scenes])

    def checkpoint(self, frames: int = 0, wall_time: float = 0.0) -> Checkpoint:
        """The engine's snapshot with what the run file adds: `frames` saved frames belong to it."""
        return Checkpoint(**self.snapshot(), frames=frames, wall_time=wall_time, scene=self.scene.to_toml())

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
            raise BlowUp(
                self.strain, f"the adaptive step collapsed: {exc}", self.step_hint(), last_good, last_good_strain
            ) from None
        return True

    def run(
        self,
        out: str | Path | None = None,
        progress: bool = True,
        overwrite: bool = False,
        observers: list | tuple = (),
        resume: bool | Checkpoint = False,
    ) -> RunResult:
        """Run to the scene's total strain, a steady state, or unbounded stretching.

        Every saved frame goes to the run file `out` (if given) and to each observer's
        `append(obs)`; at the end each gets `finish(stop_reason, steps, wall_time, blowup=None)`.
        The run file gets a checkpoint every `scene.checkpoint_every` steps and every
        `scene.checkpoint_seconds`; `resume=True` continues `out` from its checkpoint
        (the scene must be the one stored there) exactly as if it had never stopped;
        `resume=checkpoint` does the same with a checkpoint already read from `out`."""
        scene = self.scene
        if self.n_sheets != 1:
            raise SceneError(
                f"run: a run file holds one sheet, this batch has {self.n_sheets} (warpsheet.Ensemble runs batches)"
            )
        self.log(self.model.describe())
        stepping = (
            f"{scene.integrator}, first dt = {self.dt:.4g} strain, rtol = {self.integrator.rtol:g}, "
            f"atol = {self.integrator.atol:g}"
            if self.integrator.adaptive
            else f"dt = {self.dt:.4g} strain"
        )
        self.log(self.mesh.describe())
        self.log(f"{stepping}; device {self.device}, {scene.precision}")
        sinks = list(observers)
        writer, ckpt = None, None
        if resume:
            if out is None:
                raise SceneError("resume: give the run file to continue (out=...)")
            ckpt = resume_point(out, scene, resume if isinstance(resume, Checkpoint) else None)
            self.restore(ckpt)
            writer = RunWriter(out, scene, self.mesh, self.model, resume=ckpt)
            self.log(f"resuming {out} at strain {self.strain:.4g} (step {self.steps}, {writer.frames} frames kept)")
        elif out is not None:
            writer = RunWriter(out, scene, self.mesh, self.model, overwrite=overwrite, checkpoint=self.checkpoint())
        try:
            return self._run_frames(out, writer, ckpt, sinks, progress)
        finally:
            if writer is not None:
                writer.close()  # the run file's lock goes with the run, however it ends

    def _run_frames(self, out, writer, ckpt, sinks, progress) -> RunResult:
        scene = self.scene
        if writer is not None:
            sinks.insert(0, writer)
        total_steps = max(1, math.ceil(scene.strain / self.dt - 1e-9))
        every = max(1, round(scene.output_every / self.dt))
        frame_strain = scene.output_every if self.integrator.adaptive else every * self.dt
        stop_tests = StopTests(scene, frame_strain)
        stop = "strain"
        seconds = self.setup_seconds + self.load_kernels()
        compiled = self.compiled_modules if self.compiled_modules is not None else seconds > COMPILED_AFTER
        self.log(
            f"kernels ready in {seconds:.1f} s"
            + (" (compiled now; cached for later runs)" if compiled else "")
            + "; the run's time and ms/step below leave this out"
        )
        t0 = time.perf_counter() - (ckpt.wall_time if ckpt is not None else 0.0)
        obs = self.observe()
        if ckpt is not None and writer.frames > 0:
            # Carry on from the saved frames: the steady-state history and the last good state.
            saved = writer.saved
            for hl, eig, pos in zip(
                saved["observables/half_length"][1:],
                saved["observables/dipole_eigenvalues"][1:],
                saved["trajectory/positions"][1:],
            ):
                stop_tests.record({"half_length": hl, "dipole_eigenvalues": eig, "positions": pos})
            last_good, last_good_strain = saved["trajectory/positions"][-1], float(saved["trajectory/strain"][-1])
        else:
            last_good, last_good_strain = obs["positions"], 0.0
            for sink in sinks:
                sink.append(obs)
        cadence = Cadence(scene.checkpoint_every, scene.checkpoint_seconds, step=self.steps)

        def checkpoint_if_due():
            if cadence.due(self.steps):
                writer.commit(checkpoint=self.checkpoint(writer.frames, time.perf_counter() - t0))
                cadence.mark(self.steps)

        interrupt_point = None  # the state at the last frame that passed the stop tests, for Ctrl-C
        if writer is not None:
            self._before_step = checkpoint_if_due
        self._step_bound = self.step_limit  # a run far past its cost estimate stops (core/budget.py)
        # leave=True: the final bar stays on screen, with where and why the run stopped
        bar = tqdm(
            total=round(scene.strain, 6),
            unit="strain",
            disable=not progress,
            leave=True,
            bar_format="{l_bar}{bar}| {n:.3g}/{total:.3g} strain [{elapsed}<{remaining}{postfix}]",
        )
        try:
            while self._next_frame(total_steps, every, last_good, last_good_strain):
                interrupts.check_pending()  # a Ctrl-C that landed where Python discards exceptions
                obs = self.observe()
                self.check_health(obs["positions"], last_good, last_good_strain)
                last_good, last_good_strain = obs["positions"], self.strain
                for sink in sinks:
                    sink.append(obs)
                verdict = stop_tests(obs)
                rate = self.steps / (time.perf_counter() - t0)
                bar.set_postfix_str(f"l={obs['half_length']:.4f}, {rate:.0f} steps/s", refresh=False)
                bar.update(round(min(self.strain, scene.strain), 6) - bar.n)
                if verdict:
                    stop = verdict
                    break
                if writer is not None:
                    checkpoint_if_due()  # after the stop tests, so a resume never skips one
                    interrupt_point = self.checkpoint(writer.frames, time.perf_counter() - t0)
            bar.set_postfix_str(f"l={obs['half_length']:.4f}, {BAR_STOP.get(stop, stop)}", refresh=False)
        except BlowUp as exc:
            for sink in sinks:
                sink.finish("blowup", self.steps, time.perf_counter() - t0, blowup=exc)
            raise
        except (KeyboardInterrupt, StepLimit):
            if writer is not None:  # keep the frames, and resume from the last frame (a step may be half done)
                writer.commit(
                    checkpoint=interrupt_point,
                    status="interrupted",
                    stop_reason="interrupted",
                    steps=self.steps,
                    wall_time=time.perf_counter() - t0,
                )
            raise
        finally:
            self._before_step = None
            self._step_bound = math.inf
            bar.close()
        wall = time.perf_counter() - t0
        for sink in sinks:
            sink.finish(stop, self.steps, wall)
        if self.integrator.adaptive:
            self.log(
                f"{self.integrator.name}: {self.integrator.accepted} steps accepted, {self.integrator.rejected} rejected; "
                f"step {self.step_min:.3g} to {self.step_max:.3g} strain"
            )
        return RunResult(
            stop,
            self.strain,
            self.steps,
            obs["half_length"],
            obs["dipole_eigenvalues"],
            wall,
            obs["positions"],
            None if out is None else Path(out),
            step_min=self.step_min,
            step_max=self.step_max,
        )


class StopTests:
    """The stop tests of one sheet at each saved frame, after the blow-up guard: unbounded
    stretching (the half-length past scene.max_half_length), then the steady test
    (`SteadyState` over scene.steady_window). The run loop and each sheet of an ensemble use it."""

    def __init__(self, scene: Scene, frame_strain: float):
        """frame_strain: the strain between two saved frames (the steady window counts frames)."""
        self.max_half_length = scene.max_half_length
        self.steady = SteadyState(scene.steady_tol, max(1, round(scene.steady_window / frame_strain)))

    def record(self, obs: dict) -> bool:
        """Add a frame (half_length, dipole_eigenvalues, positions) to the steady test's history;
        True once it is steady."""
        return self.steady.update(obs["half_length"], obs["dipole_eigenvalues"], obs["positions"])

    def __call__(self, obs: dict) -> str:
        """Record the frame `obs`; "" while the sheet goes on, else "unbounded" or "steady"."""
        settled = self.record(obs)
        if obs["half_length"] > self.max_half_length:
            return "unbounded"
        return "steady" if settled else ""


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
    on a stable flat state, which would take long to settle in relative terms.

    The dipole sums node forces, and those jump wherever the truncated repulsion
    switches on (its force is 24 phi0 / s at r = s, zero beyond). A fold whose rims
    touch keeps node pairs at r = s, and its dipole chatters from frame to frame
    while l and the positions stay put. So a dipole eigenvalue also counts as
    settled when, over the window, its least-squares line moves by at most the
    same bound and its scatter about that line (root mean square) is within it: no
    trend, and noise below the tolerance."""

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
            and (
                spread[1] <= self.tol * max(h[-1, 1], self.THICKNESS_FLOOR)
                or (h[-1, 1] <= self.FLAT_THICKNESS and h[-1, 1] < h[0, 1])
            )
            and np.all((spread[2:] <= self.tol * eig_scale) | settled_with_noise(h[:, 2:], self.tol * eig_scale))
        )


def trend_and_scatter(series: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per column of `series` (frames x quantities): how far its least-squares line over the
    frames moves from the first frame to the last, and the scatter (root mean square) about it."""
    t = np.arange(len(series)) - (len(series) - 1) / 2.0
    centred = series - series.mean(axis=0)
    slope = (t @ centred) / max(float(t @ t), 1e-300)
    scatter = np.sqrt(np.mean((centred - np.outer(t, slope)) ** 2, axis=0))
    return np.abs(slope) * (len(series) - 1), scatter


def settled_with_noise(series: np.ndarray, bound: float) -> np.ndarray:
    """Per column of `series` (frames x quantities): True where its least-squares line
    over the frames changes by at most `bound` and the scatter about it is at most `bound`."""
    change, scatter = trend_and_scatter(series)
    return (change <= bound) & (scatter <= bound)


def sheet_thickness(positions) -> float:
    """Square root of the smallest eigenvalue of the gyration tensor: 0 for a flat sheet."""
    x = np.asarray(positions, dtype=np.float64)
    centred = x - x.mean(axis=0)
    return float(np.sqrt(max(np.linalg.eigvalsh(centred.T @ centred / len(x))[0], 0.0)))
