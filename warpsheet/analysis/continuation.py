"""Branches of steady states by pseudo-arclength continuation in one parameter,
with their folds, branch points and the branches that leave at them.

A branch is a curve of roots of F(z, p) = 0 (z the unknowns, p the parameter).
Stepping along its arclength instead of along p gets round folds (saddle-nodes),
where p turns back and the branch changes stability, so the unstable middle
branch of an S-shaped curve is traced like any other.

Each step:
- predictor: along the secant of the last two points, in the weighted norm
  ||(dz, dp)||^2 = |dz|^2 / n + (dp / p_scale)^2 (RMS state change against the
  parameter change relative to the requested range); where the branch bends
  enough that the secant's prediction fails to correct, the tangent of the
  parabola through the last three points (`three_point_tangent`, error O(h^2)
  instead of O(h)) is tried at the same step before the step is halved;
- corrector: `scipy.optimize.newton_krylov` on the bordered system
  [F(z, p); <t, (z, p) - (z_k, p_k)> - ds] = 0, which stays regular at folds;
- step control: the step grows after easy corrections, shrinks after hard or
  failed ones, and is rejected if the branch turns by more than `max_turn`;
  once it falls below `ds_min` one step of the starting size is tried (to step
  over a near-singular stretch) before the trace stops, and the stop reason
  names the eigenvalues nearest zero there.

Symmetry. A problem may declare `symmetry_operators` (name -> matrix on z;
commuting involutions S with F(S z) = S F(z), e.g. the mesh mirrors of a sheet).
A branch that starts at a state invariant under some of them is traced in their
fixed-point subspace (`keep_symmetry`): Newton then never sees an eigenvalue of
a mode that breaks them, however close to zero it is. The Jacobian at such a
state is block-diagonal in the symmetry sectors (`warpsheet.analysis.symmetry`),
and each sector's eigenvalues are kept apart.

Stability at each point: the eigenvalues of the linearised dynamics in each
sector (`problem.spectral_sectors` and `problem.sector_jacobian` when the problem
has them, else a dense central-difference Jacobian of F in z, F taken as dz/dt).

Bifurcations found along a branch:
- fold: a sign change of dp/ds; located by a parabola p(s) through the three
  points around the turn, refined twice by re-tracing that stretch with 4x
  shorter steps; the error estimate is the change of the vertex between the last
  two refinements;
- branch point: a sign change of the test function det(J_s) in a sector that is
  odd under some symmetry (a mirror breaks there), or of det(J) * sign(dp/ds) in
  the sector that holds the branch's own tangent (there det(J) alone also flips
  at folds; the product is the sign of the bordered determinant
  det [[F_z, F_p], [t_z, t_p]]). Located by the Illinois (regula falsi) method on
  the real eigenvalue of that sector nearest zero, as a function of arclength
  from the last point before the change; the error estimate is the parameter
  width of the final bracket.
`Tracer.switch` starts the branch that leaves a branch point along the null
vector (both ways: `direction` +-1), keeping the symmetries the null vector keeps.

Any object with `residual(z, param=(name, value))` and `measure(z)` can be
traced: `warpsheet.analysis.steady.SteadyProblem` for sheets, a few lines of
NumPy for a test function.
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

from warpsheet._version import __version__
from warpsheet.analysis.steady import DEFAULT_TOL, SteadyProblem, check_parameter, solve_steady
from warpsheet.analysis.symmetry import broken_by, fixed_subspace, is_invariant, isotypic_bases
from warpsheet.core.scene import SceneError
from warpsheet.io.runfile import check_writable
from warpsheet.io.safeopen import hdf5_output, save_figure
from warpsheet.io.safety import open_checked

SYMMETRY_TOL = 1e-7  # relative max-norm asymmetry below which a state counts as invariant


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


def branch_ends(folds: list[dict]) -> tuple[float | None, float | None]:
    """Ca_c, the compact branch's end, and Ca_s, the stretched branch's end, from the folds of a
    traced S-shaped branch (dicts with "kind" "max" or "min", "ca" and the half-length "l"):
    Ca_c is the max fold of smallest l; Ca_s the smallest Ca of a min fold beyond it (a wiggle of
    the branch at larger l, as a mesh off its mirrors can have, does not end the stretched
    branch). None where there is no such fold."""
    maxes = [f for f in folds if f["kind"] == "max"]
    if not maxes:
        return None, None
    compact = min(maxes, key=lambda f: f["l"])
    mins = [f for f in folds if f["kind"] == "min" and f["l"] > compact["l"]]
    return compact["ca"], (min(f["ca"] for f in mins) if mins else None)


@dataclasses.dataclass
class BranchPoint:
    """A point where a real eigenvalue crosses zero without a fold: another branch meets this one."""

    param: float  # located parameter
    error: float  # parameter width of the final bracket (bounds |param - true point| of the discrete problem)
    measure: float  # observable at the located point
    index: int  # last branch point before the crossing
    sector: str  # symmetry sector of the null vector ("odd in mirror x", ..., or "even"/"all")
    broken: list[str]  # symmetries the leaving branch breaks (empty: none declared or none broken)
    eigenvalue: float  # the tracked eigenvalue at the located point (about 0)
    bracket_eigenvalues: tuple[float, float]  # the tracked eigenvalue at the two branch points around it
    estimates: list[float]  # parameter estimate after each test-function evaluation
    state: np.ndarray  # z at the last evaluated point (the nearest steady state computed)
    state_param: float  # its parameter
    null_vector: np.ndarray  # direction in z of the zero mode, unit weighted norm
    evaluations: int  # test-function evaluations (corrector + sector Jacobian each)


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
    branch_points: list[BranchPoint] = dataclasses.field(default_factory=list)
    symmetries: list[str] = dataclasses.field(
        default_factory=list
    )  # symmetries every state keeps (traced in their subspace)
    sectors: list[str] = dataclasses.field(default_factory=list)  # sector labels of the columns below
    sector_unstable: np.ndarray | None = None  # (K, S) unstable eigenvalues per sector
    sector_det_sign: np.ndarray | None = None  # (K, S) determinant sign per sector
    sector_near_zero: np.ndarray | None = None  # (K, S) real eigenvalue nearest zero per sector (nan: none real)
    asymmetry: np.ndarray | None = None  # (K,) projection on the null vector it left along (switched branches)
    origin: str = "traced"  # "traced" or how it was started ("switched at ... +")
    stop_detail: str = ""  # for step_too_small: the eigenvalues nearest zero there
    steps_tried: int = 0  # corrector solves, accepted or not
    spectrum_computed: np.ndarray | None = None  # (K,) False where the spectrum was inferred (stability_stride)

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

    def __init__(
        self,
        problem,
        name: str,
        p_scale: float,
        tol: float = 1e-9,
        corrector_iter: int = 14,
        inner_maxiter: int = 60,
        fd_step: float | None = None,
        max_turn: float = 0.5,
        keep_symmetry: bool = True,
        log_points: bool = False,
        stability_stride: int = 1,
    ):
        self.problem, self.name = problem, name
        self.p_scale = float(p_scale)
        self.tol = tol
        self.corrector_iter = corrector_iter
        self.inner_maxiter = inner_maxiter
        self.fd_step = fd_step if fd_step is not None else getattr(problem, "fd_step", 1e-7)
        self.max_turn = max_turn  # largest angle (rad) between successive secants
        self.keep_symmetry = keep_symmetry
        self.rejected = {"corrector": 0, "turn": 0}  # rejected steps, by reason
        self.three_point_steps = 0  # steps saved by the three-point tangent after the secant failed
        self.ops = dict(getattr(problem, "symmetry_operators", None) or {})
        self.kept: list[str] = []  # symmetries of the current chart
        self.basis = None  # orthonormal basis of their fixed-point subspace in z (None: all of z)
        self.solves = 0
        self.log_points = log_points  # log every accepted point (long runs)
        self.stability_stride = stability_stride  # spectra at every s-th point, then where something changed
        self.spectra_computed: list[bool] = []
        self._switched_origin = False  # while finishing a switched branch, whose first point is its branch point

    # -- geometry in the weighted norm ----------------------------------------

    def inner(self, a: np.ndarray, b: np.ndarray) -> float:
        n = len(a) - 1
        return float(a[:-1] @ b[:-1]) / n + float(a[-1] * b[-1]) / self.p_scale**2

    def norm(self, a: np.ndarray) -> float:
        return math.sqrt(self.inner(a, a))

    def residual(self, z: np.ndarray, p: float) -> np.ndarray:
        return self.problem.residual(z, param=(self.name, p))

    # -- symmetry ----------------------------------------------------------------

    def symmetries_of(self, z: np.ndarray) -> list[str]:
        """Names of the declared symmetries that leave z unchanged."""
        return [name for name, op in self.ops.items() if is_invariant(op, z, SYMMETRY_TOL)]

    def use_chart(self, names: list[str]) -> None:
        """Trace in the fixed-point subspace of these symmetries from now on ([]: all of z)."""
        self.kept = list(names)
        self.basis = None
        if names:
            dim = next(iter(self.ops.values())).shape[0]
            self.basis = fixed_subspace([self.ops[n] for n in names], dim)

    def _reduce(self, z):
        return z if self.basis is None else self.basis.T @ z

    def _embed(self, w):
        return w if self.basis is None else self.basis @ w

    def symmetrise(self, z: np.ndarray) -> np.ndarray:
        return self._embed(self._reduce(z))

    # -- Newton solves ----------------------------------------------------------

    def _newton(self, func, x0: np.ndarray, maxiter: int) -> tuple[np.ndarray | None, int]:
        steps = [0]
        self.solves += 1

        def count(x, f):
            steps[0] += 1

        if np.abs(func(x0)).max() <= self.tol:
            return x0.copy(), 0
        try:
            with np.errstate(all="raise"):
                x = newton_krylov(
                    func,
                    x0,
                    f_tol=self.tol,
                    maxiter=maxiter,
                    method="lgmres",
                    rdiff=self.fd_step,
                    inner_maxiter=self.inner_maxiter,
                    line_search="armijo",
                    callback=count,
                )
        except (NoConvergence, ValueError, FloatingPointError, np.linalg.LinAlgError, SceneError):
            return None, steps[0]
        return x, steps[0]

    def solve_at(self, z0: np.ndarray, p: float, maxiter: int = 40) -> _Point | None:
        """A steady state at fixed p (natural parameter), from z0, in the current chart."""
        w, steps = self._newton(lambda w: self._reduce(self.residual(self._embed(w), p)), self._reduce(z0), maxiter)
        return None if w is None else _Point(self._embed(w), float(p), steps)

    def correct(self, last: _Point, tangent: np.ndarray, ds: float) -> _Point | None:
        """Predict ds along `tangent` from `last`, then correct on the arclength plane (current chart)."""
        n = len(last.z)
        w_last = np.append(self._reduce(last.z), last.p)
        w_tangent = np.append(self._reduce(tangent[:-1]) / n, tangent[-1] / self.p_scale**2)
        t_reduced = np.append(self._reduce(tangent[:-1]), tangent[-1])

        def bordered(y):
            r = self._reduce(self.residual(self._embed(y[:-1]), y[-1]))
            return np.append(r, float(w_tangent @ (y - w_last)) - ds)

        y, steps = self._newton(bordered, w_last + ds * t_reduced, self.corrector_iter)
        return None if y is None else _Point(self._embed(y[:-1]), float(y[-1]), steps)

    # -- linearisation by symmetry sector ------------------------------------------

    def sectors(self, z: np.ndarray) -> dict[str, np.ndarray]:
        """Bases of the symmetry sectors at z (in the problem's mode space), for the chart's symmetries."""
        if hasattr(self.problem, "spectral_sectors"):
            return self.problem.spectral_sectors(z, self.kept)
        return isotypic_bases([self.ops[n] for n in self.kept], self.kept, len(z))

    def sector_matrix(self, point: _Point, basis: np.ndarray) -> np.ndarray:
        """basis^T J basis, J the Jacobian of the dynamics at the point."""
        self.residual(point.z, point.p)  # leave the problem at this parameter value
        if hasattr(self.problem, "sector_jacobian"):
            return self.problem.sector_jacobian(point.z, basis)
        h = self.fd_step * max(1.0, np.abs(point.z).max())
        cols = [
            (self.residual(point.z + h * b, point.p) - self.residual(point.z - h * b, point.p)) / (2 * h)
            for b in basis.T
        ]
        return basis.T @ np.array(cols).T

    def mode_to_z(self, mode: np.ndarray) -> np.ndarray:
        return self.problem.mode_to_z(mode) if hasattr(self.problem, "mode_to_z") else mode

    def spectrum(self, point: _Point) -> dict[str, np.ndarray]:
        """Eigenvalues of each sector at a point, largest real part first."""
        out = {}
        for label, basis in self.sectors(point.z).items():
            lam = np.linalg.eigvals(self.sector_matrix(point, basis))
            out[label] = lam[np.argsort(-lam.real)]
        return out

    def near_zero(self, point: _Point, label: str) -> tuple[float, np.ndarray, float]:
        """(real eigenvalue of sector `label` nearest zero, its eigenvector mapped into z,
        the round-off level of the finite-difference eigenvalues there)."""
        basis = self.sectors(point.z)[label]
        lam, vecs = np.linalg.eig(self.sector_matrix(point, basis))
        noise = np.finfo(float).eps / self.fd_step * max(1.0, float(np.abs(lam).max()))
        real = np.abs(lam.imag) <= 1e-10 * max(1.0, np.abs(lam).max())
        if not real.any():
            return float("nan"), np.zeros_like(point.z), noise
        j = np.flatnonzero(real)[np.argmin(np.abs(lam.real[real]))]
        return float(lam[j].real), self.mode_to_z(basis @ vecs[:, j].real), noise

    # -- tracing ----------------------------------------------------------------

    def trace(
        self,
        z0: np.ndarray,
        start: float,
        stop: float,
        ds: float = 0.02,
        ds_min: float = 1e-5,
        ds_max: float = 0.1,
        max_points: int = 400,
        stability: bool = True,
        max_measure: float | None = None,
        refine_folds: bool = True,
        branch_points: bool = True,
        progress: bool = True,
        log=None,
    ) -> Branch:
        log = log or (lambda msg: None)
        direction = 1.0 if stop > start else -1.0
        t0 = time.perf_counter()
        evals0 = getattr(self.problem, "evaluations", 0)
        solves0 = self.solves

        self.use_chart([])
        first = self.solve_at(z0, start)
        if first is None:
            raise ContinuationError(
                f"--from {start:g}: no steady state found at {self.name} = {start:g} from the initial guess "
                f"(Newton-Krylov did not converge); start where the guess is close to steady"
            )
        if self.keep_symmetry and self.ops:
            kept = self.symmetries_of(first.z)
            if kept:
                self.use_chart(kept)
                first = self.solve_at(self.symmetrise(first.z), start) or first
                log(f"continuation: the start keeps {', '.join(kept)}; traced in that symmetric subspace")
        # A natural-parameter step gives the first secant (and the direction along p).
        second, dp = None, direction * ds * self.p_scale
        while second is None and abs(dp) >= ds_min * self.p_scale:
            second = self.solve_at(first.z, start + dp, maxiter=20)
            if second is None:
                dp *= 0.5
        if second is None:
            raise ContinuationError(f"--from {start:g}: could not take a first step from {self.name} = {start:g}")
        points, stop_reason, detail = self._march(
            [first, second], start, stop, ds, ds_min, ds_max, max_points, max_measure, progress, log
        )
        return self._finish(
            points,
            stop_reason,
            detail,
            stability,
            refine_folds,
            branch_points,
            ds_min,
            progress,
            log,
            t0,
            evals0,
            solves0,
        )

    def switch(
        self,
        bp: BranchPoint,
        direction: int,
        start: float,
        stop: float,
        ds: float = 0.02,
        ds_min: float = 1e-5,
        ds_max: float = 0.1,
        max_points: int = 400,
        stability: bool = True,
        max_measure: float | None = None,
        refine_folds: bool = True,
        branch_points: bool = True,
        progress: bool = True,
        log=None,
    ) -> Branch:
        """The branch that leaves `bp` along its null vector (direction +1 or -1), traced until it
        leaves [start, stop], rejoins the branch it left (the null-vector component changes sign),
        or runs out of points. It keeps the symmetries both the point and the null vector keep."""
        log = log or (lambda msg: None)
        t0 = time.perf_counter()
        evals0 = getattr(self.problem, "evaluations", 0)
        solves0 = self.solves
        phi = bp.null_vector / self.norm(np.append(bp.null_vector, 0.0))
        keep = self._kept_by(bp.state, phi)
        self.use_chart(keep)
        origin = _Point(self.symmetrise(bp.state), bp.state_param, 0)
        tangent = np.append(phi, 0.0)  # a symmetry-breaking branch leaves with dp/ds = 0
        first, h = None, ds
        while first is None and h >= ds_min:
            first = self.correct(origin, direction * tangent, h)
            if first is not None and abs(self._asym(first.z, phi, origin.z)) < 0.25 * h:
                first = None  # fell back onto the branch it left
            if first is None:
                h *= 0.5
        if first is None:
            raise ContinuationError(
                f"branch switching at {self.name} = {bp.param:.6g}: no point found off the branch "
                f"along the null vector ({bp.sector})"
            )
        log(
            f"switched at {self.name} = {bp.param:.7g} ({bp.sector}), direction {direction:+d}; "
            f"keeps {', '.join(keep) or 'no symmetry'}"
        )
        lo, hi = min(start, stop), max(start, stop)
        sign0 = math.copysign(1.0, self._asym(first.z, phi, origin.z))

        def rejoined(pt):
            return self._asym(pt.z, phi, origin.z) * sign0 < 0

        points, stop_reason, detail = self._march(
            [origin, first],
            lo,
            hi,
            h,
            ds_min,
            ds_max,
            max_points,
            max_measure,
            progress,
            log,
            extra_stop=(rejoined, "rejoined_branch"),
            any_end=True,
        )
        asym = np.abs([self._asym(pt.z, phi, origin.z) for pt in points])
        if stop_reason == "step_too_small" and asym[-1] < 0.05 * asym.max():
            # Stuck where it meets the branch it left again: that crossing is itself a branch
            # point, singular for the bordered corrector.
            stop_reason = "rejoined_branch"
            detail = (
                f"stuck {asym[-1] / asym.max():.2g} of its largest asymmetry away from the branch it left; " + detail
            )
        self._switched_origin = True
        try:
            branch = self._finish(
                points,
                stop_reason,
                detail,
                stability,
                refine_folds,
                branch_points,
                ds_min,
                progress,
                log,
                t0,
                evals0,
                solves0,
            )
        finally:
            self._switched_origin = False
        branch.asymmetry = np.array([self._asym(z, phi, origin.z) for z in branch.states])
        branch.origin = f"switched at {self.name} = {bp.param:.7g} ({bp.sector}), direction {direction:+d}"
        return branch

    def _kept_by(self, state: np.ndarray, phi: np.ndarray) -> list[str]:
        """Independent generators of the symmetries of `state` that `phi` is even under. A mode odd
        under two mirrors is even under their product (for a sheet's x and z mirrors: the half-turn
        about the normal), which is then declared as a symmetry "A*B" of its own."""
        have = self.symmetries_of(state)
        keep = [n for n in have if is_invariant(self.ops[n], phi, 1e-6)]
        # Products of the declared mirrors only: a product made at an earlier switch is itself
        # in `have`, and pairing it with a mirror would declare that mirror again under another
        # name (x * (x*z) = z).
        odd = [n for n in have if n not in keep and "*" not in n]
        for i, a in enumerate(odd):
            for b in odd[i + 1 :]:
                if any(a in k.split("*") or b in k.split("*") for k in keep):
                    continue  # already generated
                label = f"{a}*{b}"
                product = self.ops.get(label)
                if product is None:
                    product = self.ops[a] @ self.ops[b]
                if is_invariant(product, phi, 1e-6):
                    self.ops[label] = product
                    keep.append(label)
        return keep

    @staticmethod
    def _asym(z: np.ndarray, phi: np.ndarray, origin: np.ndarray) -> float:
        """RMS component of z - origin along phi: zero on a branch that phi breaks a symmetry of."""
        return float(phi @ (z - origin)) / len(z)

    def _march(
        self,
        points,
        start,
        stop,
        ds,
        ds_min,
        ds_max,
        max_points,
        max_measure,
        progress,
        log,
        extra_stop=None,
        any_end=False,
    ):
        """Extend `points` along the branch; returns (points, stop reason, detail)."""
        lo, hi = min(start, stop), max(start, stop)
        direction = 1.0 if stop > start else -1.0
        bar = tqdm(
            total=max_points,
            disable=not progress,
            leave=False,
            unit="pt",
            bar_format="{l_bar}{bar}| {n}/{total} points [{elapsed}{postfix}]",
        )
        stop_reason, detail = "max_points", ""
        ds0 = ds = min(max(ds, ds_min), ds_max)
        jumped_at = None
        try:
            while len(points) < max_points:
                last, prev = points[-1], points[-2]
                secant = np.append(last.z - prev.z, last.p - prev.p)
                tangent = secant / self.norm(secant)
                new = self._accept(last, tangent, ds)
                if new is None and len(points) >= 3:
                    first = points[-3]
                    curved = three_point_tangent(
                        np.append(first.z, first.p), np.append(prev.z, prev.p), np.append(last.z, last.p), self.norm
                    )
                    new = self._accept(last, curved, ds)
                    if new is not None:
                        self.three_point_steps += 1
                        log(
                            f"continuation: the secant's prediction did not correct at {self.name} = {last.p:.6g}; "
                            f"the three-point tangent did (ds {ds:.3g})"
                        )
                if new is None and ds * 0.5 < ds_min and jumped_at is not len(points):
                    # A near-singular stretch (two eigenvalues near zero) can defeat short steps:
                    # try once to step over it with a step of the starting size.
                    jumped_at = len(points)
                    new = self._accept(last, tangent, ds0)
                    if new is not None:
                        log(f"continuation: stepped over a hard stretch at {self.name} = {last.p:.6g} (ds {ds0:g})")
                        ds = ds0
                if new is None:
                    ds *= 0.5
                    if ds < ds_min:
                        stop_reason = "step_too_small"
                        detail = self._stuck_detail(last)
                        log(f"continuation: step fell below {ds_min:g} at {self.name} = {last.p:.6g}; {detail}")
                        break
                    continue
                points.append(new)
                bar.update(1)
                m = self.problem.measure(new.z)
                bar.set_postfix_str(f"{self.name}={new.p:.5g}, l={m:.4f}, ds={ds:.3g}", refresh=False)
                if self.log_points:
                    log(
                        f"point {len(points) - 1}: {self.name} = {new.p:.7g}, measure {m:.5f}, ds {ds:.3g}, "
                        f"{new.steps} Newton steps"
                    )
                # Inexact Newton (Eisenstat-Walker forcing) takes 5-8 steps almost whatever ds is,
                # so only a corrector that nearly ran out of steps asks for a shorter step.
                if new.steps <= self.corrector_iter - 4:
                    ds = min(1.4 * ds, ds_max)
                elif new.steps >= self.corrector_iter - 1:
                    ds = max(0.6 * ds, ds_min)
                if not lo <= new.p <= hi:
                    if any_end:
                        stop_reason = "left_range"
                    else:
                        stop_reason = "reached_end" if (new.p - stop) * direction >= 0 else "left_range_at_start"
                    break
                if max_measure is not None and m > max_measure:
                    stop_reason = "unbounded"
                    break
                if extra_stop is not None and extra_stop[0](new):
                    stop_reason = extra_stop[1]
                    break
        finally:
            bar.close()
        return points, stop_reason, detail

    def _accept(self, last: _Point, tangent: np.ndarray, ds: float) -> _Point | None:
        """The corrected point ds along `tangent` from `last`, or None (corrector failed or turned)."""
        new = self.correct(last, tangent, ds)
        if new is None:
            self.rejected["corrector"] += 1
            return None
        step = np.append(new.z - last.z, new.p - last.p)
        cos = self.inner(step, tangent) / max(self.norm(step), 1e-300)
        if cos < math.cos(self.max_turn):
            self.rejected["turn"] += 1
            return None  # turned too sharply: likely jumped to another branch
        return new

    def _stuck_detail(self, point: _Point) -> str:
        """The eigenvalues nearest zero, per sector, where the trace got stuck."""
        try:
            spec = self.spectrum(point)
        except (ValueError, np.linalg.LinAlgError, FloatingPointError):
            return "no spectrum there"
        parts = []
        for label, lam in spec.items():
            near = lam[np.argsort(np.abs(lam))[:2]]
            parts.append(
                f"{label}: "
                + ", ".join(f"{v.real:+.4g}" + (f"{v.imag:+.2g}j" if abs(v.imag) > 1e-10 else "") for v in near)
            )
        kept = f" (traced keeping {', '.join(self.kept)})" if self.kept else ""
        return f"eigenvalues nearest zero at {self.name} = {point.p:.6g}{kept}: " + "; ".join(parts)

    def _finish(
        self, points, stop_reason, detail, stability, refine_folds, find_bps, ds_min, progress, log, t0, evals0, solves0
    ) -> Branch:
        params = np.array([pt.p for pt in points])
        states = np.array([pt.z for pt in points])
        steps = np.array([pt.steps for pt in points])
        arclength = np.concatenate(
            [[0.0], np.cumsum([self.norm(np.append(b.z - a.z, b.p - a.p)) for a, b in zip(points[:-1], points[1:])])]
        )
        measures = np.array([self.problem.measure(pt.z) for pt in points])

        folds = []
        for k in range(1, len(points) - 1):
            if (params[k + 1] - params[k]) * (params[k] - params[k - 1]) < 0:
                folds.append(self._locate_fold(points, arclength, measures, k, refine_folds, ds_min))
                log(
                    f"fold at {self.name} = {folds[-1].param:.7g} +- {folds[-1].error:.2g} "
                    f"(l = {folds[-1].measure:.4f})"
                )

        K = len(points)
        n_unstable = np.full(K, -1)
        n_unstable_sym = np.full(K, -1)
        leading = np.full(K, np.nan)
        det_sign = np.zeros(K, dtype=int)
        labels, sec_unst, sec_det, sec_near = [], None, None, None
        bps = []
        if stability:
            spectra = self._spectra(points, folds, progress, log)
            labels = list(spectra[0])
            sec_unst = np.full((K, len(labels)), -1)
            sec_det = np.zeros((K, len(labels)), dtype=int)
            sec_near = np.full((K, len(labels)), np.nan)
            for k, spec in enumerate(spectra):
                lam = np.concatenate(list(spec.values()))
                # Eigenvalues within round-off of zero are neutral, not unstable.
                neutral = 1e-8 * max(1.0, np.abs(lam).max())
                n_unstable[k] = int(np.sum(lam.real > neutral))
                if "even" in spec:
                    n_unstable_sym[k] = int(np.sum(spec["even"].real > neutral))
                leading[k] = float(lam.real.max())
                for j, label in enumerate(labels):
                    ls = spec[label]
                    sec_unst[k, j] = int(np.sum(ls.real > neutral))
                    # sign(det) = product of the signs of the real parts (a complex pair counts +).
                    sec_det[k, j] = int(np.prod(np.sign(ls.real)))
                    real = ls[np.abs(ls.imag) <= 1e-10 * max(1.0, np.abs(ls).max())].real
                    if real.size:
                        sec_near[k, j] = real[np.argmin(np.abs(real))]
                det_sign[k] = int(np.prod(sec_det[k]))
            if find_bps:
                for k, label in self._branch_point_candidates(params, labels, sec_det, folds):
                    if k == 1 and points[0].steps == 0 and self._switched_origin:
                        continue  # the first point of a switched branch is the branch point it left
                    bp = self._locate_branch_point(
                        points,
                        arclength,
                        k,
                        label,
                        sec_near[k - 1, labels.index(label)],
                        sec_near[k, labels.index(label)],
                    )
                    bps.append(bp)
                    log(
                        f"branch point at {self.name} = {bp.param:.7g} +- {bp.error:.2g} (l = {bp.measure:.4f}), "
                        f"{bp.sector}, tracked eigenvalue {bp.bracket_eigenvalues[0]:+.3g} -> "
                        f"{bp.bracket_eigenvalues[1]:+.3g}"
                    )

        return Branch(
            self.name,
            params,
            measures,
            arclength,
            states,
            n_unstable,
            n_unstable_sym,
            leading,
            det_sign,
            steps,
            folds,
            stop_reason,
            time.perf_counter() - t0,
            getattr(self.problem, "evaluations", 0) - evals0,
            branch_points=bps,
            symmetries=list(self.kept),
            sectors=labels,
            sector_unstable=sec_unst,
            sector_det_sign=sec_det,
            sector_near_zero=sec_near,
            stop_detail=detail,
            steps_tried=self.solves - solves0,
            spectrum_computed=np.array(self.spectra_computed) if stability else None,
        )

    def _spectra(self, points, folds, progress, log) -> list[dict]:
        """The spectrum at every point; with `stability_stride` s > 1 at every s-th point first, then
        between two such points wherever the sector signature (unstable count and determinant sign
        per sector) differs or a fold lies, by bisection, down to neighbours. Points left out lie
        between two with the same signature and no fold, and get the nearer one's spectrum (a pair
        of crossings within s steps would be missed: that is the price of the stride)."""
        spectra: list[dict | None] = [None] * len(points)
        bar = tqdm(total=len(points), disable=not progress, leave=False, desc="stability")

        def at(k):
            if spectra[k] is None:
                spectra[k] = self.spectrum(points[k])
                bar.update(1)
                if self.log_points:
                    lead = {lab: f"{v[0].real:+.4f}" for lab, v in spectra[k].items()}
                    log(f"spectrum at point {k}/{len(points) - 1}: leading by sector {lead}")
            return spectra[k]

        def signature(spec):
            neutral = 1e-8 * max(1.0, max(np.abs(v).max() for v in spec.values()))
            return tuple((int(np.sum(v.real > neutral)), int(np.prod(np.sign(v.real)))) for v in spec.values())

        fold_at = {f.index for f in folds}

        def fill(i, j):
            if j - i <= 1:
                return
            if signature(at(i)) == signature(at(j)) and not any(i - 1 <= f <= j + 1 for f in fold_at):
                return
            m = (i + j) // 2
            at(m)
            fill(i, m)
            fill(m, j)

        stride = max(1, int(self.stability_stride))
        marks = sorted(set(range(0, len(points), stride)) | {len(points) - 1})
        try:
            for k in marks:
                at(k)
            for i, j in zip(marks[:-1], marks[1:]):
                fill(i, j)
        finally:
            bar.close()
        self.spectra_computed = [s is not None for s in spectra]
        for k in range(len(points)):
            if spectra[k] is None:
                prev = max(i for i in range(k) if self.spectra_computed[i])
                spectra[k] = spectra[prev]
        return spectra

    @staticmethod
    def _branch_point_candidates(params, labels, sec_det, folds) -> list[tuple[int, str]]:
        """(k, sector) for each interval (k-1, k) where a branch-point test function changes sign.

        In a sector that cannot hold the tangent (odd under a kept symmetry) the test is det(J_s);
        in the tangent sector det(J) also flips at each fold, so a flip next to a fold is the fold's."""
        out = []
        fold_at = {f.index for f in folds}
        for j, label in enumerate(labels):
            flips = [k for k in range(1, len(params)) if sec_det[k, j] * sec_det[k - 1, j] < 0]
            if label in ("even", "all"):
                unexplained = []
                for k in flips:
                    owner = next((f for f in (k - 1, k) if f in fold_at), None)
                    if owner is None:
                        unexplained.append(k)
                    else:
                        fold_at.discard(owner)
                flips = unexplained
            out += [(k, label) for k in flips]
        return sorted(out)

    def _locate_branch_point(self, points, arclength, k, label, g_a, g_b, max_evals: int = 12) -> BranchPoint:
        """Illinois iteration on h -> (eigenvalue of sector `label` nearest zero) at the point a
        distance h along the secant from point k-1 towards point k."""
        a, b = points[k - 1], points[k]
        tangent = self._unit(b, a)
        h_hi = self.norm(np.append(b.z - a.z, b.p - a.p))
        lo = (0.0, g_a, a)
        hi = (h_hi, g_b, b)
        estimates, evals = [], 0
        best = None
        test, on_determinant = self.near_zero, False
        if not (np.isfinite(g_a) and np.isfinite(g_b) and g_a * g_b < 0):
            # The determinant flipped but the real eigenvalue nearest zero did not (another one crossed
            # fast while it stayed put): iterate on the determinant itself, relative to its value at a.
            _, log_a = np.linalg.slogdet(self.sector_matrix(a, self.sectors(a.z)[label]))

            def determinant_test(pt, label):
                basis = self.sectors(pt.z)[label]
                sign, logdet = np.linalg.slogdet(self.sector_matrix(pt, basis))
                phi = self.near_zero(pt, label)[1]  # a second Jacobian: only this fallback pays for it
                return float(sign * math.exp(logdet - log_a)), phi, 0.0

            test, on_determinant = determinant_test, True
            sign_b, log_b = np.linalg.slogdet(self.sector_matrix(b, self.sectors(b.z)[label]))
            lo, hi = (0.0, 1.0, a), (h_hi, float(sign_b * math.exp(log_b - log_a)), b)
            if lo[1] * hi[1] > 0:  # no flip after all (round-off at a sign decision): report the interval
                phi = self.near_zero(a, label)[1]
                return self._bp(a, label, float("nan"), abs(b.p - a.p), k - 1, (g_a, g_b), [], phi, 0)
        side = 0
        while evals < max_evals:
            h_lo, gl, _ = lo
            h_hi_, gh, _ = hi
            h = (h_lo * gh - h_hi_ * gl) / (gh - gl)
            if not h_lo < h < h_hi_:
                h = 0.5 * (h_lo + h_hi_)
            pt = self.correct(a, tangent, h) if h > 0 else a
            if pt is None:
                h = 0.5 * (h_lo + h_hi_)
                pt = self.correct(a, tangent, h)
                if pt is None:
                    break
            g, phi, noise = test(pt, label)
            evals += 1
            best = (pt, g, phi)
            if g * gl > 0:
                lo = (h, g, pt)
                if side == -1:
                    hi = (hi[0], 0.5 * hi[1], hi[2])  # Illinois: halve the stale end
                side = -1
            else:
                hi = (h, g, pt)
                if side == 1:
                    lo = (lo[0], 0.5 * lo[1], lo[2])
                side = 1
            # The parameter where the tracked eigenvalue vanishes, by linear interpolation in the bracket.
            p_lo, p_hi = lo[2].p, hi[2].p
            glo, ghi = lo[1], hi[1]
            estimates.append(float(p_lo + (p_hi - p_lo) * glo / (glo - ghi)))
            if (
                abs(p_hi - p_lo) <= 1e-9 * self.p_scale
                or abs(g) <= 1e-11
                or (len(estimates) > 2 and abs(estimates[-1] - estimates[-2]) <= 1e-10 * self.p_scale)
            ):
                break
        if best is None:
            pt, g, phi, noise = a, g_a, self.near_zero(a, label)[1], 0.0
        else:
            pt, g, phi = best
        if on_determinant:  # the error from the bracket alone
            width = abs(hi[2].p - lo[2].p)
            lam = self.near_zero(pt, label)[0]
            p_est = estimates[-1] if estimates else pt.p
            return self._bp(
                pt, label, lam, max(width, abs(p_est - pt.p)), k - 1, (g_a, g_b), estimates, phi, evals, p_est
            )
        width = abs(hi[2].p - lo[2].p)
        p_est = estimates[-1] if estimates else pt.p
        # The bracket bounds the crossing; inside it, the linearised distance to the root, the last
        # change of the estimate and the eigenvalues' own round-off say how close the estimate is.
        slope = abs((hi[1] - lo[1]) / (hi[2].p - lo[2].p)) if hi[2].p != lo[2].p else float("inf")
        change = abs(estimates[-1] - estimates[-2]) if len(estimates) > 1 else 0.0
        error = min(width, max((abs(g) + noise) / slope, change)) if slope > 0 else width
        return self._bp(pt, label, g, error, k - 1, (g_a, g_b), estimates, phi, evals, p_est)

    def _bp(self, pt, label, g, error, index, bracket, estimates, phi, evals, param=None) -> BranchPoint:
        phi = phi / max(self.norm(np.append(phi, 0.0)), 1e-300)
        broken = broken_by(label) if label not in ("even", "all") else []
        return BranchPoint(
            float(pt.p if param is None else param),
            float(error),
            float(self.problem.measure(pt.z)),
            int(index),
            label,
            broken,
            float(g),
            (float(bracket[0]), float(bracket[1])),
            [float(e) for e in estimates],
            pt.z.copy(),
            float(pt.p),
            phi,
            int(evals),
        )

    def _locate_fold(self, points, arclength, measures, k, refine: bool, ds_min: float) -> Fold:
        """Vertex of p(s) around point k; then re-trace that stretch with 4x, then 16x shorter steps."""
        s3 = arclength[k - 1 : k + 2]
        trio = points[k - 1 : k + 2]
        s_star, p_star = _parabola_vertex(s3, np.array([q.p for q in trio]))
        estimates = [p_star]
        measure = float(np.polyval(np.polyfit(s3, measures[k - 1 : k + 2], 2), s_star))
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


def three_point_tangent(first: np.ndarray, prev: np.ndarray, last: np.ndarray, norm) -> np.ndarray:
    """Unit tangent at `last` of the parabola through three successive branch points, with the
    chord lengths in `norm` as arclength steps: d1 + h1 (d1 - d0) / (h0 + h1) for the chord
    slopes d0 = (prev - first) / h0, d1 = (last - prev) / h1 (a second-order one-sided
    derivative; the secant d1 alone is first order)."""
    h0, h1 = norm(prev - first), norm(last - prev)
    d0, d1 = (prev - first) / h0, (last - prev) / h1
    t = d1 + h1 / (h0 + h1) * (d1 - d0)
    return t / norm(t)


def _parabola_vertex(s: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Vertex (s*, p*) of the parabola through three points (s_i, p_i)."""
    a, b, c = np.polyfit(s - s[1], p, 2)
    if a == 0:
        return float(s[1]), float(p[1])
    s_star = -b / (2 * a)
    return float(s_star + s[1]), float(c - b * b / (4 * a))


def check_range(start, stop) -> None:
    """Refuse a range with equal or non-numeric ends."""
    if (
        not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in (start, stop))
        or start == stop
    ):
        raise ContinuationError(f"--from {start!r} --to {stop!r}: the range needs two different finite ends")


TRACER_OPTIONS = (
    "corrector_iter",
    "inner_maxiter",
    "fd_step",
    "max_turn",
    "keep_symmetry",
    "log_points",
    "stability_stride",
)


def make_tracer(problem, name: str, start: float, stop: float, tol: float, kwargs: dict) -> Tracer:
    """A Tracer for the range [start, stop]; pops its own options out of kwargs."""
    return Tracer(
        problem, name, p_scale=abs(stop - start), tol=tol, **{k: kwargs.pop(k) for k in TRACER_OPTIONS if k in kwargs}
    )


def trace(
    problem,
    name: str,
    start: float,
    stop: float,
    z0: np.ndarray,
    ds: float = 0.02,
    tol: float = 1e-9,
    require_folds: bool = False,
    switch: bool = False,
    on_branch=None,
    **kwargs,
) -> Branch | list[Branch]:
    """Trace the branch of `problem` from (z0 near steady at `start`) towards `stop`.

    ds, ds_min, ds_max are arclength steps in the weighted norm, where the whole
    requested parameter range has length 1. With `require_folds`, a branch that
    crosses the range without a fold raises `NoFoldError`. `on_branch(branches)`, if
    given, is called with the list of branches finished so far after each one (so a long
    trace with switch=True can save as it goes)."""
    check_range(start, stop)
    tracer = make_tracer(problem, name, start, stop, tol, kwargs)
    directions = kwargs.pop("directions", (1, -1))
    branch = tracer.trace(np.asarray(z0, dtype=np.float64), float(start), float(stop), ds=ds, **kwargs)
    if on_branch is not None:
        on_branch([branch])
    if require_folds and not branch.folds:
        raise NoFoldError(
            f"--from {start:g} --to {stop:g}: no fold in this range; {name} moved monotonically along the branch "
            f"from {branch.params[0]:.6g} to {branch.params[-1]:.6g} ({branch.stop_reason}), "
            f"half-length {branch.measures[0]:.4f} to {branch.measures[-1]:.4f}"
        )
    if not switch:
        return branch
    on_switched = None if on_branch is None else (lambda switched: on_branch([branch] + switched))
    return [branch] + switch_all(
        tracer, branch, start, stop, directions=directions, ds=ds, on_branch=on_switched, **kwargs
    )


def switch_all(
    tracer: Tracer, branch: Branch, start: float, stop: float, directions=(1, -1), on_branch=None, **kwargs
) -> list[Branch]:
    """The branches leaving every branch point of `branch` that breaks a symmetry (or, without
    declared symmetries, every branch point), both ways, in the range [start, stop];
    `on_branch(switched so far)` after each."""
    out = []
    for bp in branch.branch_points:
        if not np.isfinite(bp.eigenvalue):
            continue  # not located (no single real eigenvalue crossed): no null vector to leave along
        for d in directions:
            try:
                out.append(tracer.switch(bp, d, start, stop, **kwargs))
            except ContinuationError as exc:
                log = kwargs.get("log") or (lambda msg: None)
                log(f"continuation: {exc}")
                continue
            if on_branch is not None:
                on_branch(list(out))
    return out


def check_sheet_request(scene, name: str, start: float, stop: float) -> None:
    """Refuse an unknown parameter, a value it cannot take, or an empty range, before any work."""
    check_parameter(name, None, scene)
    check_range(start, stop)
    check_parameter(name, start, scene, flag="--from")
    check_parameter(name, stop, scene, flag="--to")


def trace_sheet(
    scene,
    name: str,
    start: float,
    stop: float,
    guess: np.ndarray | None = None,
    cpu_threads: int = 1,
    log=None,
    jacobian_differences: str = "central",
    on_branch=None,
    frame_rotation: bool | str = "auto",
    **kwargs,
):
    """Trace l_s of a sheet scene in `name` (ca, c or kb); returns (branch, problem), or with
    switch=True (list of branches: the traced one, then those switched to, problem).
    `jacobian_differences` ("central" or "forward", half the cost) is the scheme of the dense
    stability Jacobians; `on_branch(branches so far, problem)` is called after each branch;
    `frame_rotation` (True, False, "auto") adds the in-plane rotation rate as an unknown (`SteadyProblem`)."""
    check_sheet_request(scene, name, start, stop)
    if jacobian_differences not in ("central", "forward"):
        raise ContinuationError(f"jacobian_differences = {jacobian_differences!r}: choose 'central' or 'forward'")
    problem = SteadyProblem(
        scene.replace(**{name: float(start)}),
        cpu_threads=cpu_threads,
        log=log,
        guess=guess,
        frame_rotation=frame_rotation,
    )
    problem.jacobian_differences = jacobian_differences
    x0 = problem.sim.positions() if guess is None else np.asarray(guess, dtype=np.float64)
    x0 = x0 - x0.mean(axis=0)  # centroid at the origin, so that the mesh mirrors map z to z
    problem.set_reference(x0)
    z0 = problem.pack(x0)
    z_start, converged, _, _ = problem.solve(z0, tol=kwargs.get("tol", DEFAULT_TOL[scene.precision]), max_iter=40)
    if converged:
        z0 = z_start
    else:
        # Newton from the guess failed: time-step it closer (up to the scene's strain), then trace from there.
        start_state = solve_steady(problem.scene, guess=x0, problem=problem, log=log)
        if not start_state.converged:
            raise ContinuationError(
                f"--from {start:g}: no steady state found at {name} = {start:g}, not even after "
                f"{start_state.rk4_strain:.3g} strain of time-stepping ({start_state.message})"
            )
        x0 = start_state.positions - start_state.positions.mean(axis=0)
        problem.set_reference(x0)
        z0 = problem.pack(x0, start_state.frame_velocity, start_state.rotation_rate)
        if log:
            log(
                f"continuation: Newton from the guess failed; started from the state {start_state.rk4_strain:.3g} "
                f"strain of time-stepping later"
            )
    kwargs.setdefault("tol", DEFAULT_TOL[scene.precision])
    kwargs.setdefault("max_measure", scene.max_half_length)
    if on_branch is not None:
        kwargs["on_branch"] = lambda branches: on_branch(branches, problem)
    return trace(problem, name, start, stop, z0, log=log, **kwargs), problem


# -- output ----------------------------------------------------------------------


def save_branch(path, branch: Branch | list[Branch], problem=None, scene=None, overwrite: bool = False) -> None:
    """Write the branch (and its folds and branch points) to HDF5; given a list, the first is
    written to /branch and the others (switched branches) to /switched/0, /switched/1, ..."""
    path = Path(path)
    check_writable(path, overwrite)
    branches = branch if isinstance(branch, list) else [branch]
    with hdf5_output(path, "branch file") as f:
        f.attrs.update(
            param=branches[0].param_name,
            stop_reason=branches[0].stop_reason,
            wall_time=sum(b.wall_time for b in branches),
            evaluations=sum(b.evaluations for b in branches),
            warpsheet_version=__version__,
            method="pseudo-arclength continuation, scipy.optimize.newton_krylov corrector",
        )
        if scene is not None:
            f.attrs["scene"] = scene.to_toml()
        if problem is not None and hasattr(problem, "model"):
            f.attrs.update(device=str(problem.model.device), precision=problem.scene.precision)
            f["mesh/triangles"] = problem.mesh.triangles.astype(np.int32)
            f["mesh/reference"] = problem.mesh.vertices
        _write_branch(f.create_group("branch"), branches[0], problem)
        for k, b in enumerate(branches[1:]):
            _write_branch(f.create_group(f"switched/{k}"), b, problem)
        # Folds of the first branch at the top level, as before switched branches existed.
        f.copy(f["branch/folds"], "folds")


def _write_branch(g, branch: Branch, problem) -> None:
    g["param"] = branch.params
    g["half_length"] = branch.measures
    g["arclength"] = branch.arclength
    g["n_unstable"] = branch.n_unstable
    g["n_unstable_symmetric"] = branch.n_unstable_symmetric
    g["stable"] = branch.stable
    g["leading_growth_rate"] = branch.leading_growth
    g["det_sign"] = branch.det_sign
    g["newton_steps"] = branch.newton_steps
    g.attrs.update(
        param_name=branch.param_name,
        stop_reason=branch.stop_reason,
        stop_detail=branch.stop_detail,
        origin=branch.origin,
        symmetries=",".join(branch.symmetries),
        sectors="|".join(branch.sectors),
        wall_time=branch.wall_time,
        evaluations=branch.evaluations,
        steps_tried=branch.steps_tried,
    )
    if branch.sector_unstable is not None:
        g["sector_unstable"] = branch.sector_unstable
        g["sector_det_sign"] = branch.sector_det_sign
        g["sector_near_zero"] = branch.sector_near_zero
    if branch.asymmetry is not None:
        g["asymmetry"] = branch.asymmetry
    if branch.spectrum_computed is not None:
        g["spectrum_computed"] = branch.spectrum_computed
    if getattr(problem, "frame_axis", None) is not None:
        g["frame_rotation_rate"] = np.array([problem.frame_rotation_rate(z) for z in branch.states])
    if problem is not None and hasattr(problem, "positions"):
        g["positions"] = np.array([problem.positions(z) for z in branch.states])
    else:
        g["states"] = branch.states
    fg = g.create_group("folds")
    fg["param"] = np.array([fo.param for fo in branch.folds], dtype=np.float64)
    fg["error"] = np.array([fo.error for fo in branch.folds], dtype=np.float64)
    fg["half_length"] = np.array([fo.measure for fo in branch.folds], dtype=np.float64)
    fg["index"] = np.array([fo.index for fo in branch.folds], dtype=np.int64)
    fg["kind"] = np.array([fo.kind for fo in branch.folds], dtype="S3")
    bg = g.create_group("branch_points")
    bps = branch.branch_points
    bg["param"] = np.array([b.param for b in bps], dtype=np.float64)
    bg["error"] = np.array([b.error for b in bps], dtype=np.float64)
    bg["half_length"] = np.array([b.measure for b in bps], dtype=np.float64)
    bg["index"] = np.array([b.index for b in bps], dtype=np.int64)
    bg["eigenvalue"] = np.array([b.eigenvalue for b in bps], dtype=np.float64)
    bg["sector"] = np.array([b.sector for b in bps], dtype=h5py.string_dtype())
    if bps:
        bg["null_vector"] = np.array([b.null_vector for b in bps])
        bg["state"] = np.array([b.state for b in bps])


def _read_branch(g) -> dict:
    skip = ("positions", "states", "folds", "branch_points")
    out = {k: g[k][()] for k in g if k not in skip}
    out["folds"] = {k: g["folds"][k][()] for k in g["folds"]}
    if "branch_points" in g:
        bp = {k: g["branch_points"][k][()] for k in g["branch_points"] if k not in ("null_vector", "state")}
        bp["sector"] = [s.decode() if isinstance(s, bytes) else str(s) for s in bp.get("sector", [])]
        out["branch_points"] = bp
    out.update({k: (v.decode() if isinstance(v, bytes) else v) for k, v in g.attrs.items()})
    return out


def load_branch(path) -> dict:
    """The arrays of a saved branch, as a dict (for overlays and reports)."""
    with open_checked(path, "r") as f:
        out = _read_branch(f["branch"])
        out["param_name"] = str(f.attrs["param"])
    return out


def load_branches(path) -> list[dict]:
    """Every branch of a saved file: the traced one first, then the switched ones."""
    with open_checked(path, "r") as f:
        out = [_read_branch(f["branch"])]
        if "switched" in f:
            out += [_read_branch(f["switched"][k]) for k in sorted(f["switched"], key=int)]
        for d in out:
            d["param_name"] = str(f.attrs["param"])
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

        looks = {
            0: ("-", "tab:blue", "stable"),
            1: ("--", "tab:red", "unstable"),
            2: (":", "tab:orange", "unstable to mirror-breaking modes only"),
        }
        seen = set()
        for k in range(len(p) - 1):
            if not (known[k] and known[k + 1]):
                continue
            st = max(style(k), style(k + 1), key=lambda v: (v > 0, v == 1))  # either end unstable -> unstable look
            ls, color, label = looks[st]
            ax.plot(p[k : k + 2], m[k : k + 2], ls, color=color, lw=2, label=None if st in seen else label)
            seen.add(st)
    else:
        ax.plot(p, m, "-", color="tab:blue", lw=2, label="branch (stability not computed)")
    ax.plot(p, m, ".", color="k", ms=3, alpha=0.5)
    markers = {"run": "o", "ramp up": "^", "ramp down": "v", "branch": "s"}
    for ov in overlays:
        (line,) = ax.plot(
            ov["param"], ov["half_length"], markers.get(ov["kind"], "o"), mfc="none", ms=7, label=ov["label"]
        )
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
    save_figure(fig, path, dpi=130)
    plt.close(fig)


def _as_dict(b) -> dict:
    """A Branch or a loaded branch dict, as the dict `load_branches` gives."""
    if isinstance(b, dict):
        return b
    return {
        "param": b.params,
        "half_length": b.measures,
        "n_unstable": b.n_unstable,
        "n_unstable_symmetric": b.n_unstable_symmetric,
        "origin": b.origin,
        "asymmetry": b.asymmetry,
        "symmetries": ",".join(b.symmetries),
        "folds": {
            "param": np.array([f.param for f in b.folds]),
            "half_length": np.array([f.measure for f in b.folds]),
            "error": np.array([f.error for f in b.folds]),
        },
        "branch_points": {
            "param": np.array([p.param for p in b.branch_points]),
            "half_length": np.array([p.measure for p in b.branch_points]),
            "error": np.array([p.error for p in b.branch_points]),
            "sector": [p.sector for p in b.branch_points],
        },
        "param_name": b.param_name,
    }


def style_runs(styles: list[str]) -> list[tuple[int, int, str]]:
    """Maximal runs of equal line style over the segments k -> k+1 of a curve, as (first point,
    last point, style): each drawn as one line, so that short dashed segments do not look solid
    (a dash pattern restarts with every plotted line)."""
    runs = []
    for k, st in enumerate(styles):
        if runs and runs[-1][2] == st and runs[-1][1] == k:
            runs[-1] = (runs[-1][0], k + 1, st)
        else:
            runs.append((k, k + 1, st))
    return runs


def plot_branches(
    path,
    branches,
    overlays: list[dict] = (),
    title: str | None = None,
    zoom: tuple[float, float, float, float] | None = None,
) -> None:
    """Every branch: l_s against the parameter (left) and the asymmetry of switched branches
    (right; the traced branch keeps its symmetry, so it lies on 0). Stable solid, unstable
    dashed, one colour per branch; x folds, squares branch points, with their parameter.
    `zoom` = (p0, p1, l0, l1) adds a third panel: the left one within that box, where
    folds and branch points crowd together."""
    import matplotlib  # optional and slow to load: only for pictures

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # optional and slow to load: only for pictures

    data = [_as_dict(b) for b in branches]
    ratios = [1.5, 1.1, 1] if zoom else [1.5, 1]
    fig, axes = plt.subplots(1, len(ratios), figsize=(5.2 * sum(ratios), 5.6), gridspec_kw={"width_ratios": ratios})
    ax, ax2 = axes[0], axes[-1]
    panels = [ax] + ([axes[1]] if zoom else [])
    colours = ["tab:blue", "tab:green", "tab:purple", "tab:brown", "tab:olive", "tab:cyan", "tab:pink"]
    marked = []  # (param, l, text, kind) of every fold and branch point, labelled after the curves
    for i, d in enumerate(data):
        p, m = np.asarray(d["param"]), np.asarray(d["half_length"])
        a = d.get("asymmetry")
        a = np.zeros_like(p) if a is None or np.ndim(a) == 0 else np.asarray(a)
        colour = colours[i % len(colours)]
        nu = np.asarray(d.get("n_unstable", np.full(len(p), -1)))
        label = "traced branch" if i == 0 else f"switched: {d.get('origin', '')}".replace("switched at ", "from ")
        keeps = d.get("symmetries") or "no mirror"
        label += f" (keeps {keeps})"
        styles = [
            "-" if nu[k] == 0 and nu[k + 1] == 0 else ("--" if min(nu[k], nu[k + 1]) >= 0 else "-.")
            for k in range(len(p) - 1)
        ]
        for j, (k0, k1, ls) in enumerate(style_runs(styles)):
            part = slice(k0, k1 + 1)
            for a_ in panels:
                kw = {"label": label} if j == 0 and a_ is ax else {}
                a_.plot(p[part], m[part], ls, color=colour, lw=1.8, **kw)
            ax2.plot(p[part], a[part], ls, color=colour, lw=1.8)
            if i > 0:  # the other half: the mirror image, same l_s and spectrum
                ax2.plot(p[part], -a[part], ls, color=colour, lw=1.0, alpha=0.5)
        f = d["folds"]
        bp = d.get("branch_points", {})
        points = [(fp, fm, f"{fp:.5f}", "x") for fp, fm in zip(f["param"], f["half_length"])]
        points += [
            (bpp, bpm, f"BP {bpp:.5f}\n{sec}", "s")
            for bpp, bpm, sec in zip(bp.get("param", []), bp.get("half_length", []), bp.get("sector", []))
        ]
        marked += points
    # Labels cycle through three places in order of the parameter: folds and branch points of
    # different branches come in close groups.
    places = (((6, 4), "left"), ((-8, -22), "right"), ((6, -24), "left"))
    for j, (q, mq, text, kind) in enumerate(sorted(marked)):
        offset, ha = places[j % len(places)]
        for a_ in panels:
            if kind == "x":
                a_.plot([q], [mq], "kx", ms=9)
            else:
                a_.plot([q], [mq], "s", mfc="none", mec="k", ms=8)
            a_.annotate(text, (q, mq), textcoords="offset points", xytext=offset, ha=ha, fontsize=7, clip_on=True)
        if kind == "s":
            ax2.plot([q], [0.0], "s", mfc="none", mec="k", ms=8)
    markers = {"run": "o", "ramp up": "^", "ramp down": "v", "branch": "s"}
    for ov in overlays:
        for a_ in panels:
            kw = {"label": ov["label"]} if a_ is ax else {}
            a_.plot(ov["param"], ov["half_length"], markers.get(ov["kind"], "o"), mfc="none", ms=7, **kw)
    ax.plot([], [], "k-", label="stable")
    ax.plot([], [], "k--", label="unstable")
    for a_ in panels:
        a_.set_xlabel(data[0].get("param_name", "ca"))
        a_.set_ylabel("steady half-length $l_s / a$")
    if zoom:
        axes[1].set_xlim(zoom[0], zoom[1])
        axes[1].set_ylim(zoom[2], zoom[3])
        axes[1].set_title("zoom", fontsize=8)
        ax.add_patch(
            plt.Rectangle(
                (zoom[0], zoom[2]), zoom[1] - zoom[0], zoom[3] - zoom[2], fill=False, ec="0.4", lw=0.8, ls=":"
            )
        )
    ax2.set_xlabel(data[0].get("param_name", "ca"))
    ax2.set_ylabel("component along the branch point's null vector (RMS)")
    ax2.set_title("asymmetry (faint: the mirror-image half)", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    # Below the panels: inside, no corner is free of data on every diagram.
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="lower center", ncol=2, frameon=False)
    for a_ in axes:
        a_.grid(alpha=0.3)
    rows = (len(labels) + 1) // 2
    fig.tight_layout(rect=(0, min(0.45, 0.035 * rows + 0.02), 1, 1))
    save_figure(fig, path, dpi=130)
    plt.close(fig)
