"""Branches of steady states by pseudo-arclength continuation in one parameter.

A branch is a curve of roots of F(z, p) = 0 (z the unknowns, p the parameter).
Stepping along its arclength instead of along p gets round folds (saddle-nodes),
where p turns back and the branch changes stability, so the unstable middle
branch of an S-shaped curve is traced like any other.

Each step:
- predictor: along the secant of the last two points, in the weighted norm
  ||(dz, dp)||^2 = |dz|^2 / n + (dp / p_scale)^2 (RMS state change against the
  parameter change relative to the requested range);
- corrector: `scipy.optimize.newton_krylov` on the bordered system
  [F(z, p); <t, (z, p) - (z_k, p_k)> - ds] = 0, which stays regular at folds;
- step control: the step grows after easy corrections, shrinks after hard or
  failed ones, and is rejected if the branch turns by more than `max_turn`.

Stability at each point comes from the eigenvalues of the linearised dynamics
(`problem.stability(z)` when the problem has it, else a dense
finite-difference Jacobian of F in z, F taken as dz/dt), and the sign of their
product (the Jacobian determinant) is kept too. A fold shows as a sign change
of dp/ds; it is located by a parabola p(s) through the three points around the
turn, refined twice by re-tracing that stretch with 4x shorter steps; the error
estimate is the change of the vertex between the last two refinements.

Any object with `residual(z, param=(name, value))` and `measure(z)` can be
traced: `warpsheet.analysis.steady.SteadyProblem` for sheets, a few lines of NumPy for
a test function.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import h5py
import numpy as np
from scipy.optimize import NoConvergence, newton_krylov
from tqdm import tqdm

from warpsheet import __version__
from warpsheet.analysis.steady import DEFAULT_TOL, SteadyProblem, check_parameter
from warpsheet.core.scene import SceneError
from warpsheet.io.runfile import check_writable
from warpsheet.io.safety import open_checked


class ContinuationError(SceneError):
    """A continuation request that cannot be carried out; the message says why."""


class NoFoldError(ContinuationError):
    """The traced range holds no fold although one was required."""


@dataclasses.dataclass
class Fold:
    """A turning point of the branch in the parameter."""

    param: float  # located fold parameter
    error: float  # estimate of |param - true fold of the discrete problem|
    measure: float  # observable (half-length) at the fold
    index: int  # branch point nearest the fold
    kind: str  # "max" (branch turns back to lower p) or "min"
    estimates: list[float]  # vertex from the coarse points, then each refinement


@dataclasses.dataclass
class Branch:
    """A traced branch: one row per accepted point."""

    param_name: str
    params: np.ndarray
    measures: np.ndarray
    arclength: np.ndarray
    states: np.ndarray  # (K, n) unknown vectors
    n_unstable: np.ndarray  # count of eigenvalues with positive real part (-1: not computed)
    n_unstable_symmetric: np.ndarray  # of those, modes that keep the state's mirror symmetry (-1: unknown)
    leading_growth: np.ndarray  # largest real part of the eigenvalues (nan: not computed)
    det_sign: np.ndarray  # sign of the Jacobian determinant (0: not computed)
    newton_steps: np.ndarray
    folds: list[Fold]
    stop_reason: str
    wall_time: float
    evaluations: int

    @property
    def stable(self) -> np.ndarray:
        return self.n_unstable == 0


@dataclasses.dataclass
class _Point:
    z: np.ndarray
    p: float
    steps: int


class Tracer:
    """Pseudo-arclength continuation of `problem` in parameter `name`."""

    def __init__(self, problem, name: str, p_scale: float, tol: float = 1e-9, corrector_iter: int = 14,
                 inner_maxiter: int = 60, fd_step: float | None = None, max_turn: float = 0.5):
        self.problem, self.name = problem, name
        self.p_scale = float(p_scale)
        self.tol = tol
        self.corrector_iter = corrector_iter
        self.inner_maxiter = inner_maxiter
        self.fd_step = fd_step if fd_step is not None else getattr(problem, "fd_step", 1e-7)
        self.max_turn = max_turn  # largest angle (rad) between successive secants
        self.rejected = {"corrector": 0, "turn": 0}  # rejected steps, by reason

    # -- geometry in the weighted norm ----------------------------------------

    def inner(self, a: np.ndarray, b: np.ndarray) -> float:
        n = len(a) - 1
        return float(a[:-1] @ b[:-1]) / n + float(a[-1] * b[-1]) / self.p_scale**2

    def norm(self, a: np.ndarray) -> float:
        return math.sqrt(self.inner(a, a))

    def residual(self, z: np.ndarray, p: float) -> np.ndarray:
        return self.problem.residual(z, param=(self.name, p))

    # -- Newton solves ----------------------------------------------------------

    def _newton(self, func, x0: np.ndarray, maxiter: int) -> tuple[np.ndarray | None, int]:
        steps = [0]

        def count(x, f):
            steps[0] += 1

        if np.abs(func(x0)).max() <= self.tol:
            return x0.copy(), 0
        try:
            with np.errstate(all="raise"):
                x = newton_krylov(func, x0, f_tol=self.tol, maxiter=maxiter, method="lgmres", rdiff=self.fd_step,
                                  inner_maxiter=self.inner_maxiter, line_search="armijo", callback=count)
        except (NoConvergence, ValueError, FloatingPointError, np.linalg.LinAlgError, SceneError):
            return None, steps[0]
        return x, steps[0]

    def solve_at(self, z0: np.ndarray, p: float, maxiter: int = 40) -> _Point | None:
        """A steady state at fixed p (natural parameter), from z0."""
        z, steps = self._newton(lambda z: self.residual(z, p), z0, maxiter)
        return None if z is None else _Point(z, float(p), steps)

    def correct(self, last: _Point, tangent: np.ndarray, ds: float) -> _Point | None:
        """Predict ds along `tangent` from `last`, then correct on the arclength plane."""
        y_last = np.append(last.z, last.p)
        w_tangent = tangent.copy()
        w_tangent[:-1] /= len(last.z)
        w_tangent[-1] /= self.p_scale**2

        def bordered(y):
            r = self.residual(y[:-1], y[-1])
            return np.append(r, float(w_tangent @ (y - y_last)) - ds)

        y, steps = self._newton(bordered, y_last + ds * tangent, self.corrector_iter)
        return None if y is None else _Point(y[:-1], float(y[-1]), steps)

    # -- stability --------------------------------------------------------------

    def stability(self, point: _Point) -> tuple[np.ndarray, np.ndarray | None]:
        """(eigenvalues, eigenvalues of the mirror-symmetric modes or None) at a point."""
        self.residual(point.z, point.p)  # leave the problem at this parameter value
        if hasattr(self.problem, "stability"):
            return self.problem.stability(point.z)
        n = len(point.z)
        h = self.fd_step * max(1.0, np.abs(point.z).max())
        jac = np.empty((n, n))
        for k in range(n):
            e = np.zeros(n)
            e[k] = h
            jac[:, k] = (self.residual(point.z + e, point.p) - self.residual(point.z - e, point.p)) / (2 * h)
        lam = np.linalg.eigvals(jac)
        return lam[np.argsort(-lam.real)], None

    # -- tracing ----------------------------------------------------------------

    def trace(self, z0: np.ndarray, start: float, stop: float, ds: float = 0.02, ds_min: float = 1e-5,
              ds_max: float = 0.1, max_points: int = 400, stability: bool = True, max_measure: float | None = None,
              refine_folds: bool = True, progress: bool = True, log=None) -> Branch:
        log = log or (lambda msg: None)
        lo, hi = min(start, stop), max(start, stop)
        direction = 1.0 if stop > start else -1.0
        t0 = time.perf_counter()
        evals0 = getattr(self.problem, "evaluations", 0)

        first = self.solve_at(z0, start)
        if first is None:
            raise ContinuationError(
                f"--from {start:g}: no steady state found at {self.name} = {start:g} from the initial guess "
                f"(Newton-Krylov did not converge); start where the guess is close to steady")
        # A natural-parameter step gives the first secant (and the direction along p).
        second, dp = None, direction * ds * self.p_scale
        while second is None and abs(dp) >= ds_min * self.p_scale:
            second = self.solve_at(first.z, start + dp, maxiter=20)
            if second is None:
                dp *= 0.5
        if second is None:
            raise ContinuationError(f"--from {start:g}: could not take a first step from {self.name} = {start:g}")
        points = [first, second]


        bar = tqdm(total=max_points, disable=not progress, leave=False, unit="pt",
                   bar_format="{l_bar}{bar}| {n}/{total} points [{elapsed}{postfix}]")
        stop_reason = "max_points"
        ds = min(max(ds, ds_min), ds_max)
        try:
            while len(points) < max_points:
                last, prev = points[-1], points[-2]
                secant = np.append(last.z - prev.z, last.p - prev.p)
                tangent = secant / self.norm(secant)
                new = self.correct(last, tangent, ds)
                if new is None:
                    self.rejected["corrector"] += 1
                else:
                    step = np.append(new.z - last.z, new.p - last.p)
                    cos = self.inner(step, tangent) / max(self.norm(step), 1e-300)
                    if cos < math.cos(self.max_turn):
                        self.rejected["turn"] += 1
                        new = None  # turned too sharply: likely jumped to another branch
                if new is None:
                    ds *= 0.5
                    if ds < ds_min:
                        stop_reason = "step_too_small"
                        log(f"continuation: step fell below {ds_min:g} at {self.name} = {last.p:.6g}")
                        break
                    continue
                points.append(new)
                bar.update(1)
                m = self.problem.measure(new.z)
                bar.set_postfix_str(f"{self.name}={new.p:.5g}, l={m:.4f}, ds={ds:.3g}", refresh=False)
                # Inexact Newton (Eisenstat-Walker forcing) takes 5-8 steps almost whatever ds is,
                # so only a corrector that nearly ran out of steps asks for a shorter step.
                if new.steps <= self.corrector_iter - 4:
                    ds = min(1.4 * ds, ds_max)
                elif new.steps >= self.corrector_iter - 1:
                    ds = max(0.6 * ds, ds_min)
                if not lo <= new.p <= hi:
                    stop_reason = "reached_end" if (new.p - stop) * direction >= 0 else "left_range_at_start"
                    break
                if max_measure is not None and m > max_measure:
                    stop_reason = "unbounded"
                    break
        finally:
            bar.close()

        params = np.array([pt.p for pt in points])
        states = np.array([pt.z for pt in points])
        steps = np.array([pt.steps for pt in points])
        arclength = np.concatenate([[0.0], np.cumsum([self.norm(np.append(b.z - a.z, b.p - a.p))
                                                      for a, b in zip(points[:-1], points[1:])])])
        measures = np.array([self.problem.measure(pt.z) for pt in points])

        folds = []
        for k in range(1, len(points) - 1):
            if (params[k + 1] - params[k]) * (params[k] - params[k - 1]) < 0:
                folds.append(self._locate_fold(points, arclength, measures, k, refine_folds, ds_min))
                log(f"fold at {self.name} = {folds[-1].param:.6g} +- {folds[-1].error:.2g} "
                    f"(l = {folds[-1].measure:.4f})")

        n_unstable = np.full(len(points), -1)
        n_unstable_sym = np.full(len(points), -1)
        leading = np.full(len(points), np.nan)
        det_sign = np.zeros(len(points), dtype=int)
        if stability:
            for k, pt in enumerate(tqdm(points, disable=not progress, leave=False, desc="stability")):
                lam, lam_sym = self.stability(pt)
                # Eigenvalues within round-off of zero are neutral, not unstable.
                neutral = 1e-8 * max(1.0, np.abs(lam).max())
                n_unstable[k] = int(np.sum(lam.real > neutral))
                if lam_sym is not None:
                    n_unstable_sym[k] = int(np.sum(lam_sym.real > neutral))
                leading[k] = float(lam.real.max())
                # sign(det) = product of the signs of the real parts (a complex pair counts +).
                det_sign[k] = int(np.prod(np.sign(lam.real)))

        return Branch(self.name, params, measures, arclength, states, n_unstable, n_unstable_sym, leading, det_sign, steps, folds,
                      stop_reason, time.perf_counter() - t0, getattr(self.problem, "evaluations", 0) - evals0)

    def _locate_fold(self, points, arclength, measures, k, refine: bool, ds_min: float) -> Fold:
        """Vertex of p(s) around point k; then re-trace that stretch with 4x, then 16x shorter steps."""
        s3 = arclength[k - 1:k + 2]
        trio = points[k - 1:k + 2]
        s_star, p_star = _parabola_vertex(s3, np.array([q.p for q in trio]))
        estimates = [p_star]
        measure = float(np.polyval(np.polyfit(s3, measures[k - 1:k + 2], 2), s_star))
        kind = "max" if trio[1].p > trio[0].p else "min"
        if refine:
            h = (s3[2] - s3[0]) / 2
            # Each level starts at the first point of the previous level's trio, heading the way the branch ran.
            start, tangent = trio[0], self._unit(trio[1], trio[0])
            for _level in (1, 2):
                h /= 4
                if h < ds_min:
                    break
                fine = self._fine_trio(start, tangent, h)
                if fine is None:
                    break
                s_f, trio, tangent = fine
                start = trio[0]
                s_star, p_star = _parabola_vertex(s_f, np.array([q.p for q in trio]))
                m_f = [self.problem.measure(q.z) for q in trio]
                measure = float(np.polyval(np.polyfit(s_f, m_f, 2), s_star))
                estimates.append(p_star)
        error = abs(estimates[-1] - estimates[-2]) if len(estimates) > 1 else abs(trio[2].p - trio[0].p)
        return Fold(float(estimates[-1]), float(error), measure, k, kind, [float(e) for e in estimates])

    def _unit(self, to: _Point, frm: _Point) -> np.ndarray:
        d = np.append(to.z - frm.z, to.p - frm.p)
        return d / self.norm(d)

    def _fine_trio(self, start: _Point, tangent: np.ndarray, h: float, max_steps: int = 64):
        """Steps of h along the branch from `start` until p turns: (arclengths, the three
        points around the turn, the unit secant into the first of them)."""
        pts, s = [start], [0.0]
        for _ in range(max_steps):
            new = self.correct(pts[-1], tangent, h)
            if new is None:
                return None
            tangent = self._unit(new, pts[-1])
            s.append(s[-1] + self.norm(np.append(new.z - pts[-1].z, new.p - pts[-1].p)))
            pts.append(new)
            if len(pts) >= 3 and (pts[-1].p - pts[-2].p) * (pts[-2].p - pts[-3].p) < 0:
                into_first = self._unit(pts[-3], pts[-4]) if len(pts) >= 4 else self._unit(pts[-2], pts[-3])
                return np.array(s[-3:]), pts[-3:], into_first
        return None


def _parabola_vertex(s: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Vertex (s*, p*) of the parabola through three points (s_i, p_i)."""
    a, b, c = np.polyfit(s - s[1], p, 2)
    if a == 0:
        return float(s[1]), float(p[1])
    s_star = -b / (2 * a)
    return float(s_star + s[1]), float(c - b * b / (4 * a))


def check_range(start, stop) -> None:
    """Refuse a range with equal or non-numeric ends."""
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in (start, stop)) \
            or start == stop:
        raise ContinuationError(f"--from {start!r} --to {stop!r}: the range needs two different finite ends")


def trace(problem, name: str, start: float, stop: float, z0: np.ndarray, ds: float = 0.02, tol: float = 1e-9,
          require_folds: bool = False, **kwargs) -> Branch:
    """Trace the branch of `problem` from (z0 near steady at `start`) towards `stop`.

    ds, ds_min, ds_max are arclength steps in the weighted norm, where the whole
    requested parameter range has length 1. With `require_folds`, a branch that
    crosses the range without a fold raises `NoFoldError`."""
    check_range(start, stop)
    tracer = Tracer(problem, name, p_scale=abs(stop - start), tol=tol,
                    **{k: kwargs.pop(k) for k in ("corrector_iter", "inner_maxiter", "fd_step", "max_turn")
                       if k in kwargs})
    branch = tracer.trace(np.asarray(z0, dtype=np.float64), float(start), float(stop), ds=ds, **kwargs)
    if require_folds and not branch.folds:
        raise NoFoldError(
            f"--from {start:g} --to {stop:g}: no fold in this range; {name} moved monotonically along the branch "
            f"from {branch.params[0]:.6g} to {branch.params[-1]:.6g} ({branch.stop_reason}), "
            f"half-length {branch.measures[0]:.4f} to {branch.measures[-1]:.4f}")
    return branch


def check_sheet_request(scene, name: str, start: float, stop: float) -> None:
    """Refuse an unknown parameter, a value it cannot take, or an empty range, before any work."""
    check_parameter(name, None, scene)
    check_range(start, stop)
    check_parameter(name, start, scene, flag="--from")
    check_parameter(name, stop, scene, flag="--to")


def trace_sheet(scene, name: str, start: float, stop: float, guess: np.ndarray | None = None, cpu_threads: int = 1,
                log=None, **kwargs):
    """Trace l_s of a sheet scene in `name` (ca, c or kb); returns (branch, problem)."""
    check_sheet_request(scene, name, start, stop)
    problem = SteadyProblem(scene.replace(**{name: float(start)}), cpu_threads=cpu_threads, log=log, guess=guess)
    z0 = problem.pack(problem.sim.positions() if guess is None else guess)
    kwargs.setdefault("tol", DEFAULT_TOL[scene.precision])
    kwargs.setdefault("max_measure", scene.max_half_length)
    return trace(problem, name, start, stop, z0, log=log, **kwargs), problem


# -- output ----------------------------------------------------------------------


def save_branch(path, branch: Branch, problem=None, scene=None, overwrite: bool = False) -> None:
    """Write the branch (and its folds) to HDF5."""
    path = Path(path)
    check_writable(path, overwrite)
    with h5py.File(path, "w") as f:
        f.attrs.update(param=branch.param_name, stop_reason=branch.stop_reason, wall_time=branch.wall_time,
                       evaluations=branch.evaluations, warpsheet_version=__version__,
                       method="pseudo-arclength continuation, scipy.optimize.newton_krylov corrector")
        if scene is not None:
            f.attrs["scene"] = scene.to_toml()
        if problem is not None and hasattr(problem, "model"):
            f.attrs.update(device=str(problem.model.device), precision=problem.scene.precision)
            f["mesh/triangles"] = problem.mesh.triangles.astype(np.int32)
            f["mesh/reference"] = problem.mesh.vertices
        g = f.create_group("branch")
        g["param"] = branch.params
        g["half_length"] = branch.measures
        g["arclength"] = branch.arclength
        g["n_unstable"] = branch.n_unstable
        g["n_unstable_symmetric"] = branch.n_unstable_symmetric
        g["stable"] = branch.stable
        g["leading_growth_rate"] = branch.leading_growth
        g["det_sign"] = branch.det_sign
        g["newton_steps"] = branch.newton_steps
        g.attrs["param_name"] = branch.param_name
        if problem is not None and hasattr(problem, "positions"):
            g["positions"] = np.array([problem.positions(z) for z in branch.states])
        else:
            g["states"] = branch.states
        fg = f.create_group("folds")
        fg["param"] = np.array([fo.param for fo in branch.folds], dtype=np.float64)
        fg["error"] = np.array([fo.error for fo in branch.folds], dtype=np.float64)
        fg["half_length"] = np.array([fo.measure for fo in branch.folds], dtype=np.float64)
        fg["index"] = np.array([fo.index for fo in branch.folds], dtype=np.int64)
        fg["kind"] = np.array([fo.kind for fo in branch.folds], dtype="S3")


def load_branch(path) -> dict:
    """The arrays of a saved branch, as a dict (for overlays and reports)."""
    with open_checked(path, "r") as f:
        out = {k: f["branch"][k][()] for k in f["branch"] if k not in ("positions", "states")}
        out["folds"] = {k: f["folds"][k][()] for k in f["folds"]}
        out["param_name"] = str(f.attrs["param"])
    return out


def plot_branch(path, branch: Branch, overlays: list[dict] = (), title: str | None = None) -> None:
    """l_s against the parameter: stable solid, unstable dashed, folds with error bars,
    time-stepping results as markers."""
    import matplotlib  # optional and slow to load: only for pictures

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # optional and slow to load: only for pictures

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    p, m = branch.params, branch.measures
    known = branch.n_unstable >= 0
    if known.any():
        sym = np.where(branch.n_unstable_symmetric >= 0, branch.n_unstable_symmetric, branch.n_unstable)

        def style(k):  # 0 stable, 1 unstable to symmetric modes, 2 unstable only to mirror-breaking ones
            return 0 if branch.n_unstable[k] == 0 else 1 if sym[k] > 0 else 2

        looks = {0: ("-", "tab:blue", "stable"), 1: ("--", "tab:red", "unstable"),
                 2: (":", "tab:orange", "unstable to mirror-breaking modes only")}
        seen = set()
        for k in range(len(p) - 1):
            if not (known[k] and known[k + 1]):
                continue
            st = max(style(k), style(k + 1), key=lambda v: (v > 0, v == 1))  # either end unstable -> unstable look
            ls, color, label = looks[st]
            ax.plot(p[k:k + 2], m[k:k + 2], ls, color=color, lw=2, label=None if st in seen else label)
            seen.add(st)
    else:
        ax.plot(p, m, "-", color="tab:blue", lw=2, label="branch (stability not computed)")
    ax.plot(p, m, ".", color="k", ms=3, alpha=0.5)
    markers = {"run": "o", "ramp up": "^", "ramp down": "v", "branch": "s"}
    for ov in overlays:
        line, = ax.plot(ov["param"], ov["half_length"], markers.get(ov["kind"], "o"), mfc="none", ms=7, label=ov["label"])
        for lo, hi in ov.get("brackets", ()):
            ax.axvspan(lo, hi, color=line.get_color(), alpha=0.15, lw=0)
    for fo in branch.folds:
        ax.errorbar([fo.param], [fo.measure], xerr=[[fo.error], [fo.error]], fmt="kx", ms=9, capsize=4)
        ax.annotate(f"{fo.param:.5g}", (fo.param, fo.measure), textcoords="offset points", xytext=(6, -12), fontsize=8)
    ax.set_xlabel(branch.param_name)
    ax.set_ylabel("steady half-length $l_s / a$")
    if title:
        ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
