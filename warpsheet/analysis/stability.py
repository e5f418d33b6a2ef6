"""Linear stability of flat steady states: Arnoldi (ARPACK) on the time-stepper.

For a flat steady state X_s with unit normal n, an out-of-plane perturbation is
one amplitude per node, x (N,). The operator

    A x = |x| * [Phi_tau(X_s + eps n x/|x|) - Phi_tau(X_s)] . n / eps

is the linearised map of the full nonlinear simulation run for tau strain
(`Phi_tau`: RK4 at the scene's fixed step, recentred every step), restricted to
out-of-plane motion. Scaling x to unit length keeps every finite difference at
the same amplitude eps, so A is exactly linear under scaling; subtracting
Phi_tau(X_s) rather than X_s cancels the drift of a state that is not exactly
steady. By the mirror symmetry of a flat state the out-of-plane response is odd
in eps, so the one-sided difference is already second order.

ARPACK (`scipy.sparse.linalg.eigs`, largest magnitude) gives the dominant
multipliers lambda_A; growth rates are lambda_L = ln(lambda_A)/tau per unit
strain, and Re(lambda_L) > 0 is an unstable mode. The rotation about the
stretching axis is neutral (lambda_L = 0); a uniform translation along n is
removed by recentring (lambda_A = 0).

    result = analyse_scene(Scene(ca=0.2, kb=1e-3, mesh=MeshSpec(n=8)), k=8)
    result.save("stability.h5"); result.plot("modes.png")

The saved file seeds runs: `initial = "mode:stability.h5#k"` adds mode k, scaled
to a largest out-of-plane displacement of `perturb`, to the saved steady state.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import h5py
import numpy as np
import warp as wp
from scipy.sparse.linalg import ArpackNoConvergence, LinearOperator, eigs
from tqdm import tqdm

from warpsheet._version import __version__
from warpsheet.core.engine import build_mesh
from warpsheet.core.scene import Scene, SceneError, apply_overrides
from warpsheet.io.modes import MODE_FILE_KIND, real_shape
from warpsheet.io.runfile import check_writable, read_frame, read_scene
from warpsheet.io.safeopen import hdf5_output, save_figure
from warpsheet.io.safety import open_plain
from warpsheet.io.usd import UsdWriter
from warpsheet.runner import Simulation

DEFAULT_TAU = 0.0125  # strain per application of Phi_tau; the tau study in docs/reports/stability.md
DEFAULT_EPS = {"float64": 1e-5, "float32": 1e-3}  # from the eps study in docs/reports/stability.md
DEFAULT_K = 8
STEADY_LIMIT = 1e-3  # largest node speed (a per unit strain) of a state accepted as steady
TIGHTER_STEADY = 3  # times steady_from_scene tightens a steady test that left the nodes moving
FLAT_LIMIT = 1e-4  # largest distance (a) from the plane of a state accepted as flat
UNSTABLE_MIN = 1e-3  # Re(lambda_L) above this counts as unstable; keeps the neutral rotation out
NEUTRAL_MAX = 1e-2  # |lambda_L| below this is called neutral
ROTATION = "rotation about the stretching axis"  # name_mode's name of the rigid rotation's shape


class NotSteadyError(SceneError):
    """The state given for the analysis is not a flat steady state."""


# -- the steady state ---------------------------------------------------------------------


@dataclasses.dataclass
class FlatState:
    """A flat steady state in its own frame: positions, normal n, in-plane axes u (across) and s (stretching)."""

    positions: np.ndarray
    normal: np.ndarray
    across: np.ndarray
    along: np.ndarray
    flatness: float  # largest distance from the plane before projection

    def coordinates(self) -> tuple[np.ndarray, np.ndarray]:
        """In-plane coordinates (u across, s along the stretching axis) of every node."""
        return self.positions @ self.across, self.positions @ self.along


def flat_frame(positions: np.ndarray, stretching_axis: np.ndarray, field: str = "state") -> FlatState:
    """Fit the plane of a (nearly) flat state and project the state onto it; refuse a wrinkled one."""
    x = np.asarray(positions, dtype=np.float64)
    centred = x - x.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    normal = vt[2] * np.sign(vt[2][np.argmax(np.abs(vt[2]))])
    distance = centred @ normal
    flatness = float(np.abs(distance).max())
    if flatness > FLAT_LIMIT:
        raise NotSteadyError(
            f"{field}: is not flat (out-of-plane extent {flatness:.3g} a, limit {FLAT_LIMIT:g} a); "
            "the stability analysis is for flat steady states"
        )
    along = stretching_axis - (stretching_axis @ normal) * normal
    if np.linalg.norm(along) < 0.5:
        raise NotSteadyError(f"{field}: the stretching axis is not in the sheet's plane")
    along /= np.linalg.norm(along)
    across = np.cross(normal, along)
    return FlatState(centred - np.outer(distance, normal), normal, across, along, flatness)


def check_flexible(scene: Scene) -> None:
    """A stiff sheet is held in its plane: it has no out-of-plane modes to analyse."""
    if scene.stiff:
        raise SceneError(
            "scene.kb = inf: a stiff sheet (kb = inf) is held in its plane and has no out-of-plane modes; "
            "give a finite bending parameter, e.g. --set kb=1e-3 (a stiff run's final state then serves "
            "as the flat steady state of the flexible sheet)"
        )


def stepper_scene(scene: Scene) -> Scene:
    """The scene Phi_tau runs: positions are assigned, so no initial file or random seed is read;
    fixed-step RK4 whatever the scene's integrator, because an adaptive step choice would
    differ between X_s and X_s + eps x and swamp the finite difference."""
    return scene.replace(initial="rest", perturb=0.0, perturb_inplane=0.0, integrator="rk4")


def steady_from_scene(
    scene: Scene, progress: bool = False, log=None, steady_limit: float = STEADY_LIMIT, out=None
) -> np.ndarray:
    """Flat steady state of a flexible scene: its stiff twin (same in-plane physics, kept flat) run to steady.

    The run's steady test watches l, the dipole and the thickness. These can settle while a slow
    in-plane mode still moves the nodes faster than `steady_limit` (Ca = 0.1 on n = 20, over the
    default 1-strain window). Then the test is tightened tenfold, over at least 5 strain, and the
    run is made again, up to TIGHTER_STEADY times. A run whose nodes end slower than `steady_limit`
    is accepted even if its own test did not pass by its strain limit (at Ca = 0.25 on n = 20 the
    dipole still flickers at 1e-6 when the nodes have slowed to 1.5e-6 a per strain). `out`: the
    run file of the last run, if given."""
    tol = scene.steady_tol if scene.steady_tol > 0 else 1e-5
    window = scene.steady_window
    initial = "rest" if scene.initial_mode() is not None else scene.initial  # a mode needs a flexible sheet
    for attempt in range(TIGHTER_STEADY + 1):
        stiff = scene.replace(kb=math.inf, perturb=0.0, steady_tol=tol, steady_window=window, initial=initial)
        sim = Simulation(stiff, log=log)
        result = sim.run(out=out, progress=progress, overwrite=True)
        speed = node_speed(sim, result.positions) if result.stop_reason != "unbounded" else math.inf
        if speed <= steady_limit:
            return result.positions
        if result.stop_reason != "steady":
            raise NotSteadyError(
                f"scene: the flat (stiff) run reached no steady state ({result.stop_reason} at strain "
                f"{result.strain:.3g}, half-length {result.half_length:.3g}, node speed {speed:.2g} a per strain, "
                f"steady_tol {tol:g} over {window:g} strain); raise scene.strain, or pick a ca with a bounded "
                "steady state"
            )
        if attempt == TIGHTER_STEADY:
            return result.positions  # (analyse refuses it, naming its speed)
        tol, window = tol / 10, max(window, 5.0)
        if log:
            log(
                f"the flat run passed its steady test at strain {result.strain:.3g}, but its nodes still move at "
                f"{speed:.2g} a per strain (limit {steady_limit:g}); running it again to steady_tol {tol:g} over "
                f"{window:g} strain"
            )


def node_speed(sim: Simulation, positions: np.ndarray) -> float:
    """Largest node speed relative to the sheet's centroid, in a per unit strain, at `positions`
    (left in `sim`)."""
    dtype = np.float32 if sim.scene.precision == "float32" else np.float64
    sim.x.assign(np.ascontiguousarray(positions, dtype=dtype))
    v = sim.strain_velocities()
    return float(np.abs(v - v.mean(axis=0)).max())


def steady_from_run(path, overrides: list[str] | None = None) -> tuple[Scene, np.ndarray]:
    """Scene (with `key=value` overrides) and last frame of a run file."""
    scene = read_scene(path)
    if overrides:
        scene = Scene.from_dict(apply_overrides(scene.to_dict(), overrides))
    return scene, read_frame(path, None, field="initial")


# -- Phi_tau and the operator --------------------------------------------------------------


class TimeStepper:
    """Phi_tau: the full nonlinear simulation run for tau strain from a given state.

    One `Simulation` is reused: positions are assigned on the device, the step
    counter reset, and `tau/dt` RK4 steps taken (on CUDA a captured graph where
    the scene has no repulsion: Simulation.step decides).

    With `state` (the steady state) and the scene's automatic step, dt is the step rule
    at the state's shortest edge when that is shorter than the rest mesh's: a stretched
    sheet's elements are squeezed across the flow (3x at l = 10), and the elastic and
    bending limits shrink with them (the rest mesh's rule then gives NaN)."""

    def __init__(
        self,
        scene: Scene,
        tau: float = DEFAULT_TAU,
        mesh=None,
        cpu_threads: int | None = None,
        state: np.ndarray | None = None,
    ):
        if not (isinstance(tau, (int, float)) and math.isfinite(tau) and tau > 0):
            raise SceneError(f"--tau = {tau!r}: must be a strain > 0")
        run_scene = stepper_scene(scene)
        if state is not None and scene.dt == "auto":
            mesh = mesh if mesh is not None else build_mesh(scene.mesh)
            if np.shape(state) == (mesh.n_nodes, 3):
                e = mesh.edges
                shortest = float(np.linalg.norm(state[e[:, 0]] - state[e[:, 1]], axis=1).min())
                if shortest < mesh.l_min:
                    run_scene = run_scene.replace(dt=run_scene.step_size(shortest))
        self.sim = Simulation(run_scene, cpu_threads=cpu_threads, mesh=mesh)
        self.n_steps = max(1, round(tau / self.sim.dt))
        self.tau = self.n_steps * self.sim.dt  # what is actually integrated
        self.calls = 0
        self._dtype = np.float32 if scene.precision == "float32" else np.float64

    def __call__(self, positions: np.ndarray) -> np.ndarray:
        sim = self.sim
        sim.x.assign(np.ascontiguousarray(positions, dtype=self._dtype))
        sim.steps, sim.strain = 0, 0.0
        sim.step(self.n_steps)
        self.calls += 1
        out = sim.positions()
        if not np.all(np.isfinite(out)):
            raise FloatingPointError(f"Phi_tau gave NaN/Inf; lower eps or dt (dt = {sim.dt:.3g} strain)")
        return out

    def residual(self, positions: np.ndarray) -> float:
        """Largest node speed relative to the sheet's centroid, in a per unit strain."""
        return node_speed(self.sim, positions)


class OutOfPlaneOperator(LinearOperator):
    """A x = |x| (Phi(X_s + eps n x/|x|) - Phi(X_s)) . n / eps, for any map Phi of (N,3) states.

    `applications` counts the evaluations of Phi made for products (the one
    reference evaluation Phi(X_s) is not counted)."""

    def __init__(self, stepper, base: np.ndarray, normal: np.ndarray, eps: float, progress=None):
        if not (isinstance(eps, (int, float)) and math.isfinite(eps) and eps > 0):
            raise SceneError(f"--eps = {eps!r}: must be a number > 0")
        n = len(base)
        super().__init__(dtype=np.dtype(np.float64), shape=(n, n))
        self.stepper, self.base, self.normal, self.eps = (
            stepper,
            np.asarray(base, float),
            np.asarray(normal, float),
            eps,
        )
        self.reference = np.asarray(stepper(self.base), dtype=np.float64)
        self.applications = 0
        self._progress = progress

    def _matvec(self, x):
        x = np.asarray(x).reshape(-1)
        if np.iscomplexobj(x):
            # A is real: apply it to the real and imaginary parts.
            return self._apply(x.real) + 1j * self._apply(x.imag)
        return self._apply(x)

    def _apply(self, x: np.ndarray) -> np.ndarray:
        norm = float(np.linalg.norm(x))
        if norm == 0.0:
            return np.zeros(self.shape[0])
        moved = self.stepper(self.base + np.outer(x * (self.eps / norm), self.normal))
        self.applications += 1
        if self._progress is not None:
            self._progress.update(1)
        return ((np.asarray(moved, dtype=np.float64) - self.reference) @ self.normal) * (norm / self.eps)


def growth_rates(multipliers, tau: float) -> np.ndarray:
    """lambda_L = ln(lambda_A) / tau (complex, principal branch), per unit strain."""
    with np.errstate(divide="ignore"):
        logs = np.log(np.asarray(multipliers, dtype=np.complex128))
    # Real and imaginary parts apart: a zero multiplier gives -inf, not a NaN from complex division.
    return logs.real / tau + 1j * (logs.imag / tau)


def check_k(k, n_nodes: int) -> None:
    """ARPACK finds at most N - 2 eigenpairs of an N x N operator."""
    if not (isinstance(k, (int, np.integer)) and 1 <= k <= n_nodes - 2):
        raise SceneError(f"--k = {k!r}: must be an integer from 1 to {n_nodes - 2} (the number of nodes minus 2)")


def dominant_eigenpairs(
    operator: LinearOperator,
    k: int,
    ncv: int | None = None,
    tol: float = 1e-7,
    maxiter: int | None = None,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """The k largest-magnitude eigenpairs by ARPACK, sorted by decreasing |lambda|.

    Returns (values, vectors (N,k), converged); an unconverged run returns what converged."""
    n = operator.shape[0]
    check_k(k, n)
    if ncv is None:
        ncv = min(n, max(2 * k + 1, 20))
    v0 = np.random.default_rng(seed).standard_normal(n)  # fixed start vector: runs repeat
    converged = True
    try:
        values, vectors = eigs(operator, k=k, which="LM", v0=v0, ncv=ncv, tol=tol, maxiter=maxiter)
    except ArpackNoConvergence as exc:
        values, vectors, converged = exc.eigenvalues, exc.eigenvectors, False
    order = np.argsort(-np.abs(values), kind="stable")
    return values[order], vectors[:, order], converged


def eigen_residuals(operator: OutOfPlaneOperator, values, vectors) -> np.ndarray:
    """|A v - lambda v| / |v| for each pair; a conjugate partner reuses its twin's product (A is real)."""
    out = np.empty(len(values))
    for i, (lam, v) in enumerate(zip(values, vectors.T)):
        twin = [j for j in range(i) if lam.imag != 0 and abs(values[j] - np.conj(lam)) <= 1e-12 * abs(lam)]
        if twin:
            out[i] = out[twin[0]]
        else:
            out[i] = float(np.linalg.norm(operator.matvec(v).reshape(-1) - lam * v) / np.linalg.norm(v))
    return out


# -- naming a mode -------------------------------------------------------------------------

# Sign changes on the cut across the stretching axis of a curved (not straight) mode.
_CUT_NAMES = {1: "S", 2: "taco", 3: "S", 4: "M", 5: "double S"}
LINEAR_FIT = 0.98  # share of a line's variance a straight line must explain to count as rigid


def sign_changes(values: np.ndarray, floor: float = 0.05) -> int:
    """Sign changes along a sampled line, ignoring samples below `floor` times the largest |value|."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0 or np.abs(v).max() == 0:
        return 0
    signs = np.sign(v[np.abs(v) > floor * np.abs(v).max()])
    return int(np.count_nonzero(np.diff(signs)))


def line_shape(t: np.ndarray, w: np.ndarray) -> tuple[str, int]:
    """A mode along one sampled line: ('uniform' | 'linear' | 'curved', sign changes)."""
    ok = np.isfinite(w)
    t, w = t[ok], w[ok]
    spread = float(np.std(w)) if len(w) > 2 else 0.0
    if spread <= 0.05 * abs(float(np.mean(w))) or spread == 0.0:
        return "uniform", 0
    residual = w - np.polyval(np.polyfit(t, w, 1), t)
    if 1.0 - np.var(residual) / np.var(w) >= LINEAR_FIT:
        return "linear", sign_changes(w)
    return "curved", sign_changes(w)


def _strongest_line(interp, fixed: np.ndarray, span: tuple[float, float], across: bool, samples: int = 241):
    """(coordinate, values) of the mode on the line (among `fixed` positions) where it is largest."""
    grid = np.linspace(*span, samples)
    best, best_rms = (grid, np.full_like(grid, np.nan)), -1.0
    for c in fixed:
        pts = (grid, np.full_like(grid, c)) if across else (np.full_like(grid, c), grid)
        line = np.ma.filled(interp(*pts).astype(float), np.nan)
        rms = float(np.sqrt(np.nanmean(line**2))) if np.isfinite(line).sum() > 2 else -1.0
        if rms > best_rms:
            best, best_rms = (grid, line), rms
    return best


def mode_pattern(w: np.ndarray, u: np.ndarray, s: np.ndarray, triangles: np.ndarray):
    """`line_shape` across (on the cut perpendicular to the stretching axis where the mode is
    largest) and along (on the line parallel to the axis where it is largest)."""
    from matplotlib.tri import LinearTriInterpolator, Triangulation  # optional and slow to load: only for pictures

    interp = LinearTriInterpolator(Triangulation(u, s, triangles), np.real(w))
    half_u, half_s = np.abs(u).max(), np.abs(s).max()
    cuts = np.linspace(-0.6, 0.6, 7)
    across = line_shape(*_strongest_line(interp, cuts * half_s, (-half_u, half_u), across=True))
    along = line_shape(*_strongest_line(interp, cuts * half_u, (-half_s, half_s), across=False))
    return across, along


def name_mode(w: np.ndarray, u: np.ndarray, s: np.ndarray, triangles: np.ndarray) -> str:
    """Name of an out-of-plane mode w on a flat sheet (u across, s along the stretching axis).

    The cut perpendicular to the stretching axis names it, as for nonlinear
    shapes: straight, it is the rotation about the stretching axis (a twist if
    it turns along the axis); curved, its sign changes say 2 a taco (one C
    fold), 1 or 3 an S, 4 an M, 5 a double S; uniform, the tilt about the cross
    axis, a bow or a bend along the axis. Sign changes along the axis are added
    as nodal lines across it."""
    (kind, changes), (along_kind, nodal) = mode_pattern(w, u, s, triangles)
    if kind == "uniform" or (kind == "curved" and changes == 0):
        if along_kind == "uniform":
            return "translation"
        if along_kind == "linear":
            return "tilt (rotation about the cross axis)"
        if nodal == 2:
            return "bow (bent along the stretching axis)"
        name, extra = "bend along the stretching axis", nodal
    elif kind == "linear":
        if along_kind == "uniform":
            return ROTATION
        name, extra = "twist", max(nodal - 1, 0)
    else:
        name, extra = _CUT_NAMES.get(changes, f"short-wave ({changes} sign changes across)"), nodal
    if extra > 0:
        name += f", {extra} nodal line{'s' if extra > 1 else ''} across the stretching axis"
    return name


# -- the analysis -------------------------------------------------------------------------


@dataclasses.dataclass
class StabilityResult:
    scene: Scene
    state: FlatState
    triangles: np.ndarray
    reference: np.ndarray
    multipliers: np.ndarray  # lambda_A, sorted by decreasing |lambda_A|
    growth: np.ndarray  # lambda_L = ln(lambda_A)/tau per unit strain
    modes: np.ndarray  # (k, N) complex out-of-plane amplitudes, unit 2-norm
    residuals: np.ndarray  # |A v - lambda v|
    names: list[str]
    tau: float
    eps: float
    n_steps: int
    dt: float
    applications: int  # operator applications ARPACK asked for
    residual_applications: int  # extra applications for the residual checks
    converged: bool
    steady_residual: float
    wall_time: float
    device: str
    source: str = ""

    @property
    def n_unstable(self) -> int:
        return int(np.sum(self.growth.real > UNSTABLE_MIN))

    @property
    def leading(self) -> int:
        """Index of the mode of largest growth that is not the rigid rotation about the stretching
        axis (|lambda_L| ~ 1e-7, it can come first): a neutral mode of that name. A mode of
        another shape is kept however small its rate (a taco on the neutral curve has
        |lambda_L| ~ 1e-5). -1 if every mode is that rotation."""
        names = self.names if len(self.names) == len(self.growth) else [ROTATION] * len(self.growth)
        return next(
            (i for i, (g, name) in enumerate(zip(self.growth, names)) if abs(g) >= NEUTRAL_MAX or name != ROTATION), -1
        )

    @property
    def all_unstable(self) -> bool:
        """Every computed mode is unstable: there may be more than k."""
        return self.n_unstable == len(self.growth)

    def table(self) -> str:
        lines = [f"{'#':>3} {'lambda_A':>26} {'lambda_L (per strain)':>28} {'residual':>9}  name"]
        for i, (lam, g, r, name) in enumerate(zip(self.multipliers, self.growth, self.residuals, self.names)):
            tag = " unstable" if g.real > UNSTABLE_MIN else (" neutral" if abs(g) < NEUTRAL_MAX else "")
            lines.append(
                f"{i:>3} {lam.real:+.6f}{lam.imag:+.6f}j {g.real:+12.5f}{g.imag:+11.5f}j {r:9.1e}  {name}{tag}"
            )
        return "\n".join(lines)

    def summary(self) -> str:
        more = " (all computed modes are unstable: there may be more; raise --k)" if self.all_unstable else ""
        conv = "" if self.converged else "; ARPACK did NOT converge for every pair (raise --k or lower --tol)"
        return (
            f"{self.n_unstable} unstable mode(s){more}; {self.applications} operator applications "
            f"(+{self.residual_applications} for residuals) of {self.n_steps} RK4 steps (tau = {self.tau:.4g} strain, "
            f"eps = {self.eps:g}); steady-state residual {self.steady_residual:.2e} a/strain; "
            f"{self.wall_time:.1f} s on {self.device}{conv}"
        )

    def seeded(self, k: int, amplitude: float) -> np.ndarray:
        """Steady state plus mode k scaled to a largest out-of-plane displacement `amplitude`."""
        return self.state.positions + amplitude * np.outer(real_shape(self.modes[k]), self.state.normal)

    # -- output -------------------------------------------------------------------

    def save(self, path, overwrite: bool = False) -> Path:
        """Eigenvalues, modes and the steady state into an HDF5 file (layout in docs/reports/stability.md)."""

        path = Path(path)
        check_writable(path, overwrite)
        with hdf5_output(path, "stability file") as f:
            f.attrs.update(
                kind=MODE_FILE_KIND,
                scene=self.scene.to_toml(),
                source=self.source,
                tau=self.tau,
                eps=self.eps,
                n_steps=self.n_steps,
                dt=self.dt,
                applications=self.applications,
                residual_applications=self.residual_applications,
                n_unstable=self.n_unstable,
                converged=self.converged,
                steady_residual=self.steady_residual,
                wall_time=self.wall_time,
                device=self.device,
                precision=self.scene.precision,
                warpsheet_version=__version__,
                warp_version=wp.__version__,
                unstable_min=UNSTABLE_MIN,
            )
            f["mesh/triangles"] = self.triangles.astype(np.int32)
            f["mesh/reference"] = self.reference
            g = f.create_group("steady")
            g["positions"] = self.state.positions
            g.attrs.update(
                normal=self.state.normal, across=self.state.across, along=self.state.along, flatness=self.state.flatness
            )
            g = f.create_group("stability")
            g["multipliers"] = self.multipliers
            g["growth_rates"] = self.growth
            g["residuals"] = self.residuals
            g["modes"] = self.modes
            g["names"] = np.array(self.names, dtype=h5py.string_dtype())
        return path

    @classmethod
    def load(cls, path) -> StabilityResult:
        """Read back a file written by `save`."""
        path = Path(path)
        with open_plain(path, f"stability file '{path}'", SceneError) as f:  # plain data before anything is read
            if f.attrs.get("kind") != MODE_FILE_KIND:
                raise SceneError(f"stability file '{path}': not written by `warpsheet stability`")
            a, g, st = f.attrs, f["steady"].attrs, f["stability"]
            state = FlatState(f["steady/positions"][:], g["normal"], g["across"], g["along"], float(g["flatness"]))
            return cls(
                scene=Scene.from_dict(Scene.parse_toml_text(a["scene"], str(path))),
                state=state,
                triangles=f["mesh/triangles"][:],
                reference=f["mesh/reference"][:],
                multipliers=st["multipliers"][:],
                growth=st["growth_rates"][:],
                modes=st["modes"][:],
                residuals=st["residuals"][:],
                names=[n.decode() if isinstance(n, bytes) else str(n) for n in st["names"][:]],
                tau=float(a["tau"]),
                eps=float(a["eps"]),
                n_steps=int(a["n_steps"]),
                dt=float(a["dt"]),
                applications=int(a["applications"]),
                residual_applications=int(a["residual_applications"]),
                converged=bool(a["converged"]),
                steady_residual=float(a["steady_residual"]),
                wall_time=float(a["wall_time"]),
                device=str(a["device"]),
                source=str(a["source"]),
            )

    def plot(self, path, title: str | None = None, columns: int = 4) -> Path:
        """Top views (looking along the normal) of the modes' out-of-plane shapes, one panel each."""
        import matplotlib  # optional and slow to load: only for pictures

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # optional and slow to load: only for pictures
        from matplotlib.colors import TwoSlopeNorm  # optional and slow to load: only for pictures
        from matplotlib.tri import Triangulation  # optional and slow to load: only for pictures

        u, s = self.state.coordinates()
        tri = Triangulation(u, s, self.triangles)
        k = len(self.multipliers)
        cols = min(columns, k)
        rows = math.ceil(k / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 3.3 * rows + 0.4), squeeze=False)
        for i, ax in enumerate(axes.flat):
            ax.set_axis_off()
            if i >= k:
                continue
            w = real_shape(self.modes[i])
            ax.tripcolor(tri, w, shading="gouraud", cmap="RdBu_r", norm=TwoSlopeNorm(0.0, -1.0, 1.0))
            if np.ptp(w) > 0:
                ax.tricontour(tri, w, levels=[0.0], colors="k", linewidths=0.6)
            ax.set_aspect("equal")
            g = self.growth[i]
            im = f"{g.imag:+.2f}i" if abs(g.imag) > 1e-6 else ""
            ax.set_title(f"#{i} {self.names[i]}\n$\\lambda_L$ = {g.real:+.3f}{im}", fontsize=7.5)
        sc = self.scene
        fig.suptitle(
            title
            or f"Ca = {sc.ca:g}, KB = {sc.kb:g}, c = {sc.c:g}, {self.state.positions.shape[0]} nodes; "
            f"{self.n_unstable} unstable (stretching axis vertical)",
            fontsize=9,
        )
        fig.tight_layout()
        path = save_figure(fig, path, dpi=130)
        plt.close(fig)
        return path

    def write_usd(self, path, amplitude: float = 0.15, spacing: float = 0.6, overwrite: bool = True) -> Path:
        """The modes (steady state + amplitude * mode, largest displacement `amplitude`) as one USD
        frame, one mesh prim per mode (/World/sheet_k), side by side across the stretching axis,
        coloured by the out-of-plane displacement (warpsheet.io.usd)."""
        u, _ = self.state.coordinates()
        width = float(np.ptp(u)) + spacing
        sheets = [self.seeded(i, amplitude) + i * width * self.state.across for i in range(len(self.multipliers))]
        writer = UsdWriter(
            path, self.triangles, scene=self.scene, reference=self.reference, color="displacement", overwrite=overwrite
        )
        writer.append({"strain": 0.0, "positions": np.concatenate(sheets)})
        for i, mesh in enumerate(writer.meshes):
            prim = mesh.GetPrim()
            prim.SetCustomDataByKey("warpsheet:mode", i)
            prim.SetCustomDataByKey("warpsheet:mode_name", self.names[i])
            prim.SetCustomDataByKey("warpsheet:growth_rate", f"{self.growth[i].real:+.6g}{self.growth[i].imag:+.6g}j")
        writer.finish("stability")
        return Path(path)


def analyse(
    scene: Scene,
    positions: np.ndarray,
    k: int = DEFAULT_K,
    tau: float = DEFAULT_TAU,
    eps: float | None = None,
    ncv: int | None = None,
    tol: float = 1e-7,
    maxiter: int | None = None,
    steady_limit: float = STEADY_LIMIT,
    progress: bool = False,
    cpu_threads: int | None = None,
    source: str = "",
    mesh=None,
) -> StabilityResult:
    """Dominant out-of-plane eigenpairs of Phi_tau about the flat steady state `positions` of `scene`."""
    check_flexible(scene)
    eps = DEFAULT_EPS[scene.precision] if eps is None else eps
    t0 = time.perf_counter()
    stepper = TimeStepper(scene, tau, mesh=mesh, cpu_threads=cpu_threads, state=np.asarray(positions, dtype=np.float64))
    where = source or "the given state"
    if positions.shape != (stepper.sim.mesh.n_nodes, 3):
        raise SceneError(f"{where}: has {len(positions)} nodes but the scene's mesh has {stepper.sim.mesh.n_nodes}")
    state = flat_frame(positions, scene.stretching_axis, field=where)
    residual = stepper.residual(state.positions)
    if not residual <= steady_limit:
        raise NotSteadyError(
            f"{where}: is not steady (node speed {residual:.3g} a per unit strain, limit {steady_limit:g}); "
            "run it to a steady state first (steady_tol > 0 and enough strain)"
        )
    bar = tqdm(desc="Arnoldi", unit="sim", disable=not progress, leave=False)
    try:
        operator = OutOfPlaneOperator(stepper, state.positions, state.normal, eps, progress=bar)
        values, vectors, converged = dominant_eigenpairs(operator, k, ncv=ncv, tol=tol, maxiter=maxiter)
        applications = operator.applications
        residuals = eigen_residuals(operator, values, vectors)
    finally:
        bar.close()
    u, s = state.coordinates()
    mesh = stepper.sim.mesh
    names = [name_mode(real_shape(v), u, s, mesh.triangles) for v in vectors.T]
    return StabilityResult(
        scene=scene,
        state=state,
        triangles=mesh.triangles,
        reference=mesh.vertices,
        multipliers=values,
        growth=growth_rates(values, stepper.tau),
        modes=vectors.T.copy(),
        residuals=residuals,
        names=names,
        tau=stepper.tau,
        eps=eps,
        n_steps=stepper.n_steps,
        dt=stepper.sim.dt,
        applications=applications,
        residual_applications=operator.applications - applications,
        converged=converged,
        steady_residual=residual,
        wall_time=time.perf_counter() - t0,
        device=stepper.sim.device,
        source=source,
    )


def analyse_scene(scene: Scene, progress: bool = False, log=None, **options) -> StabilityResult:
    """Stability of the flat steady state of a flexible scene (found by running its stiff twin)."""
    check_flexible(scene)
    check_k(options.get("k", DEFAULT_K), build_mesh(scene.mesh).n_nodes)
    steady = steady_from_scene(
        scene, progress=progress, log=log, steady_limit=options.get("steady_limit", STEADY_LIMIT)
    )
    return analyse(scene, steady, progress=progress, source="scene (flat steady state of its stiff twin)", **options)


def analyse_run(path, overrides: list[str] | None = None, progress: bool = False, **options) -> StabilityResult:
    """Stability of the last frame of a run file, with the run's scene (and `key=value` overrides)."""
    scene, positions = steady_from_run(path, overrides)
    check_flexible(scene)
    return analyse(scene, positions, progress=progress, source=f"run file '{path}' (last frame)", **options)
