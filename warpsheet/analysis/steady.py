"""Steady shapes as roots of the nodal velocity, solved by Newton-Krylov.

A steady sheet is one whose nodes do not move in the frame that follows it:

    r_i(X) = v(X_i) / ca - u - omega x (X_i - Xbar) = 0      (strain units)

with the frame velocity `u` and, where the flow allows it, a rigid rotation rate
`omega` as extra unknowns. Each is paired with a constraint that pins the gauge
mode it stands for:

- translation: the centroid stays where the guess had it (always; the frame is
  centred, so a translated steady state is still steady);
- rotation about an axis `a`: only where the flow is invariant under that
  rotation (its generator commutes with the velocity gradient), e.g. about the
  stretching axis for a flexible sheet in uniaxial extension (a steady shape
  that turns slowly there is "steady up to a rigid rotation"), or about the
  normal for a stiff sheet in biaxial extension. The pin is the linearised
  orientation `sum_i (X0_i x X_i) . a = 0` against the guess X0.
  A stiff sheet in uniaxial or planar extension has no such rotation: the
  extension turns a tilted sheet back, so tilt is a real (stable) mode, not a
  gauge, and pinning it would admit spurious rigidly-turning "solutions".
- `frame_rotation=True` adds a rotation about the normal y anyway. A continuum
  disc has no in-plane torque, but a mesh without the mirrors x -> -x and
  z -> -z turns slowly in its plane (the lattice torque), so it has no steady
  state, only one steady up to that slow rotation; its rate `omega` (per unit
  strain) is then part of the answer and measures the lattice torque.

The unknowns are the free position components (x and z for a stiff sheet, which
stays in its plane; x, y, z otherwise), then `u`, then `omega`. The square system
goes to `scipy.optimize.newton_krylov` (finite-difference Jacobian-vector
products of the residual, LGMRES inner solves). `SteadyProblem` is also the
problem that `warpsheet.analysis.continuation` traces in a scene parameter.

    result = solve_steady(Scene(ca=0.2, c=5e-5, mesh=MeshSpec(n=8)))
    print(result.half_length, result.residual_history)
"""

from __future__ import annotations

import dataclasses
import math
import time
from functools import cached_property

import numpy as np
import scipy.sparse as sp
import warp as wp
from scipy.optimize import NoConvergence, newton_krylov
from scipy.sparse.linalg import LinearOperator, eigs

from warpsheet.analysis.symmetry import isotypic_bases
from warpsheet.core.model import Model
from warpsheet.core.observables import dipole_eigenvalues, force_dipole, half_length
from warpsheet.core.scene import Scene, SceneError
from warpsheet.io.runfile import RunWriter
from warpsheet.runner import Simulation

# Parameters that continuation (and `set_param`) can change on a built model,
# with the check of the value each takes.
PARAMETERS = {
    "ca": "capillary number (strain rate), > 0",
    "c": "Yeoh hardening coefficient, 0 to 1",
    "kb": "bending parameter, > 0 (flexible sheets only)",
}
# Default tolerance on the max-norm of the residual (node velocity per unit strain).
DEFAULT_TOL = {"float64": 1e-9, "float32": 1e-4}
# Relative finite-difference step of the Jacobian-vector products.
FD_STEP = {"float64": 1e-7, "float32": 3e-3}
# Largest reduced Jacobian that is built densely for its eigenvalues; above it ARPACK is used.
DENSE_JACOBIAN_LIMIT = 2500


def check_parameter(name: str, value: float | None = None, scene: Scene | None = None, flag: str = "--param") -> None:
    """Refuse a parameter that continuation cannot vary, or a value it cannot take."""
    if name not in PARAMETERS:
        raise SceneError(
            f"{flag} {name!r}: not a continuation parameter; choose one of "
            + ", ".join(f"{k} ({v})" for k, v in PARAMETERS.items())
        )
    if name == "kb" and scene is not None and scene.stiff:
        raise SceneError(f"{flag} kb: the scene's sheet is stiff (kb = inf), so it has no bending to vary")
    if value is None:
        return
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise SceneError(f"{flag} {name} = {value!r}: must be a finite number")
    if name == "ca" and value <= 0:
        raise SceneError(f"{flag} ca = {value!r}: must be > 0")
    if name == "c" and not 0 <= value <= 1:
        raise SceneError(f"{flag} c = {value!r}: must be from 0 to 1")
    if name == "kb" and value <= 0:
        raise SceneError(f"{flag} kb = {value!r}: must be > 0")


def gauge_rotation_axes(scene: Scene, tol: float = 1e-12) -> list[np.ndarray]:
    """Unit axes about which a rigid rotation maps steady states to steady states.

    Candidates are the coordinate axes (only the normal, y, for a stiff sheet);
    an axis counts when its rotation generator commutes with the velocity gradient."""
    grad = scene.velocity_gradient
    candidates = [np.array([0.0, 1.0, 0.0])] if scene.stiff else list(np.eye(3))
    axes = []
    for a in candidates:
        w = np.cross(np.eye(3), a)  # rows e_i x a, so that w @ x == np.cross(a, x)
        if np.abs(w @ grad - grad @ w).max() <= tol * max(1.0, np.abs(grad).max()):
            axes.append(a)
    return axes


@dataclasses.dataclass
class SteadyResult:
    """What a Newton-Krylov solve found."""

    converged: bool
    positions: np.ndarray  # (N,3), centroid where the guess had it
    half_length: float
    dipole_eigenvalues: np.ndarray
    residual: float  # max |r| at the end (velocity per unit strain)
    residual_history: list[float]  # max |r| of the guess, then after each Newton step
    evaluations: int  # residual evaluations (each one Stokeslet sum)
    wall_time: float
    frame_velocity: np.ndarray  # u, per unit strain
    rotation_rate: np.ndarray  # omega about each gauge axis, per unit strain
    message: str
    rk4_strain: float = 0.0  # strain time-stepped (scene's integrator) bringing the guess close enough


class SteadyProblem:
    """The steady-state residual of one sheet, with its gauge constraints.

    Holds a `Simulation` (model, mesh, initial guess, RK4 for comparisons) and
    maps between node positions (N,3) and the unknown vector z."""

    def __init__(
        self,
        scene: Scene,
        cpu_threads: int | None = 1,
        log=None,
        guess: np.ndarray | None = None,
        frame_rotation: bool | str = "auto",
    ):
        """`frame_rotation`: True, False or "auto" (on for a stiff sheet whose mesh lacks a
        mirror x -> -x or z -> -z, which turns slowly in its plane: see the module docstring)."""
        self.scene = scene
        self.sim = Simulation(scene, cpu_threads=cpu_threads, log=log)
        self.model = self.sim.model
        self.mesh = self.sim.mesh
        self.n_nodes = self.mesh.n_nodes
        self.free = [0, 2] if scene.stiff else [0, 1, 2]
        self.axes = gauge_rotation_axes(scene)
        normal = np.array([0.0, 1.0, 0.0])
        # The in-plane rotation as an unknown (module docstring): a frame that turns with the lattice.
        self.frame_axis = None
        if frame_rotation == "auto":
            frame_rotation = scene.stiff and len(self._flow_mirrors) == 2 and len(self._mirror_maps) < 2
            if frame_rotation and log:
                log(
                    "steady: the mesh lacks a mirror x -> -x or z -> -z, so it turns slowly in its plane (lattice "
                    "torque); solving in a frame that turns with it (its rate is reported)"
                )
        if frame_rotation and not any(np.allclose(a, normal) for a in self.axes):
            self.axes.append(normal)
            self.frame_axis = len(self.axes) - 1
        self.params = {"ca": float(scene.ca), "c": float(scene.c), "kb": float(scene.kb)}
        self.fd_step = FD_STEP[scene.precision]
        self.jacobian_differences = "central"  # or "forward", for the dense stability Jacobian
        self.evaluations = 0
        self._x = wp.zeros(self.n_nodes, dtype=self.model.types.vec3, device=self.model.device)
        self._f = wp.zeros_like(self._x)
        self._v = wp.zeros_like(self._x)
        self.set_reference(self.sim.positions() if guess is None else np.asarray(guess, dtype=np.float64))

    # -- layout of the unknowns ------------------------------------------------

    @property
    def n_unknowns(self) -> int:
        nf = len(self.free)
        return self.n_nodes * nf + nf + len(self.axes)

    def set_reference(self, positions: np.ndarray) -> None:
        """The state whose centroid and orientation the gauge constraints hold fixed."""
        x0 = np.array(positions, dtype=np.float64)
        if x0.shape != (self.n_nodes, 3):
            raise SceneError(f"guess: has shape {x0.shape}, the mesh needs ({self.n_nodes}, 3)")
        self.centre0 = x0.mean(axis=0)
        self.x0_centred = x0 - self.centre0
        self.fixed = x0.copy()  # components that are not unknowns (y of a stiff sheet)
        if self.scene.stiff:
            self.fixed[:, 1] = 0.0

    def pack(self, positions: np.ndarray, frame_velocity=None, rotation_rate=None) -> np.ndarray:
        nf = len(self.free)
        u = np.zeros(nf) if frame_velocity is None else np.asarray(frame_velocity, dtype=np.float64)
        w = np.zeros(len(self.axes)) if rotation_rate is None else np.asarray(rotation_rate, dtype=np.float64)
        return np.concatenate([np.asarray(positions, dtype=np.float64)[:, self.free].ravel(), u, w])

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions (N,3), frame velocity (free comps), rotation rates) from z."""
        nf = len(self.free)
        k = self.n_nodes * nf
        x = self.fixed.copy()
        x[:, self.free] = z[:k].reshape(self.n_nodes, nf)
        return x, z[k : k + nf], z[k + nf :]

    def positions(self, z: np.ndarray) -> np.ndarray:
        return self.unpack(z)[0]

    # -- parameters ------------------------------------------------------------

    def dipole(self, positions: np.ndarray) -> np.ndarray:
        """The force dipole D = -sum_i F_i X_i^T of the elastic forces at `positions` (N,3)."""
        x = np.asarray(positions, dtype=np.float64)
        self._x.assign(x)
        self.model.forces(self._x, self._f)
        return force_dipole(x, self._f.numpy().astype(np.float64))

    def set_param(self, name: str, value: float) -> None:
        """Change ca, c or kb on the built model (no rebuild, no recompile)."""
        check_parameter(name, value, self.scene)
        value = float(value)
        if self.params[name] == value:
            return
        self.params[name] = value
        self.model.set_parameters(**{name: value})

    # -- residual --------------------------------------------------------------

    def velocity(self, positions: np.ndarray) -> np.ndarray:
        """Node velocities per unit strain, v / ca, at `positions` (N,3)."""
        self._x.assign(positions.astype(np.float64))
        self.model.strain_velocity(self._x, self._f, self._v)
        self.evaluations += 1
        return self._v.numpy().astype(np.float64)

    def residual(self, z: np.ndarray, param: tuple[str, float] | None = None) -> np.ndarray:
        """r(z): node velocity in the rigidly moving frame, then the gauge constraints."""
        if param is not None:
            self.set_param(*param)
        x, u, w = self.unpack(z)
        xc = x - x.mean(axis=0)
        rigid = np.zeros_like(x)
        rigid[:, self.free] += u
        for a, wa in zip(self.axes, w):
            rigid += wa * np.cross(a, xc)
        r_nodes = (self.velocity(x) - rigid)[:, self.free].ravel()
        r_trans = x.mean(axis=0)[self.free] - self.centre0[self.free]
        r_rot = [float(np.sum(np.cross(self.x0_centred, xc) @ a)) for a in self.axes]
        return np.concatenate([r_nodes, r_trans, r_rot])

    def frame_rotation_rate(self, z: np.ndarray) -> float:
        """The in-plane rotation rate (per unit strain) of a frame-rotation solve; nan without one."""
        return float(self.unpack(z)[2][self.frame_axis]) if self.frame_axis is not None else math.nan

    def measure(self, z: np.ndarray) -> float:
        """Half-length along the stretching axis, the quantity branches are drawn in."""
        return half_length(self.positions(z), self.scene.stretching_axis)

    # -- linear stability ------------------------------------------------------

    def _gauge_basis(self, x: np.ndarray) -> np.ndarray:
        """Orthonormal basis of the free-component space with translations and
        gauge rotations removed (those modes are neutral by symmetry)."""
        modes = self._gauge_modes(x)
        q, _ = np.linalg.qr(modes, mode="complete")
        return q[:, modes.shape[1] :]

    def _gauge_modes(self, x: np.ndarray) -> np.ndarray:
        """Translations and gauge rotations as columns (free-component displacements)."""
        nf = len(self.free)
        modes = []
        for c in range(nf):
            t = np.zeros((self.n_nodes, nf))
            t[:, c] = 1.0
            modes.append(t.ravel())
        xc = x - x.mean(axis=0)
        for a in self.axes:
            modes.append(np.cross(a, xc)[:, self.free].ravel())
        return np.array(modes).T

    @property
    def mirrors(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Mirror planes x = 0 and z = 0 that map the mesh onto itself and the flow onto
        itself, as (node permutation, sign per free component) pairs."""
        return [(perm, sign[self.free]) for _, perm, sign in self._mirror_maps]

    @cached_property
    def _mirror_maps(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """(name, node permutation, sign of each of x, y, z) of every mirror of mesh and flow."""
        out = []
        v = self.mesh.vertices - self.mesh.vertices.mean(axis=0)
        scale = np.abs(v).max()
        key = {tuple(np.round(p / scale, 8) + 0.0): i for i, p in enumerate(v)}
        tri_set = {tuple(sorted(t)) for t in self.mesh.triangles.tolist()}
        for axis, sign in self._flow_mirrors:
            perm = [key.get(tuple(np.round(p * sign / scale, 8) + 0.0), -1) for p in v]
            if min(perm) < 0:
                continue
            perm = np.array(perm)
            if {tuple(sorted(perm[t])) for t in self.mesh.triangles.tolist()} != tri_set:
                continue
            out.append((f"mirror {'xyz'[axis]}", perm, sign))
        return out

    @cached_property
    def _flow_mirrors(self) -> list[tuple[int, np.ndarray]]:
        """(axis, sign of each of x, y, z) of the mirrors x -> -x and z -> -z that map the flow onto
        itself (both for uniaxial, planar and biaxial extension)."""
        grad = self.scene.velocity_gradient
        out = []
        for axis in (0, 2):
            sign = np.ones(3)
            sign[axis] = -1.0
            if np.abs(sign[:, None] * grad * sign[None, :] - grad).max() <= 1e-12 * np.abs(grad).max():
                out.append((axis, sign))
        return out

    def _signed_permutation(self, perm: np.ndarray, sign: np.ndarray, with_frame: bool):
        """The mirror as a sparse matrix on the free node components (and, with_frame, on u and omega too)."""
        nf = len(self.free)
        rows = np.arange(self.n_nodes * nf)
        cols = (perm[:, None] * nf + np.arange(nf)[None, :]).ravel()
        vals = np.tile(sign[self.free], self.n_nodes)
        if with_frame:
            k = self.n_nodes * nf
            extra = np.arange(k, k + nf + len(self.axes))
            # u is a vector; each rotation rate about a coordinate axis a pseudo-vector component.
            pseudo = [-float(sign[int(np.argmax(np.abs(a)))]) for a in self.axes]
            rows, cols = np.concatenate([rows, extra]), np.concatenate([cols, extra])
            vals = np.concatenate([vals, sign[self.free], pseudo])
        n = len(rows)
        return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))

    @cached_property
    def symmetry_operators(self) -> dict:
        """Mirrors acting on the unknown vector z, by name ("mirror x": x -> -x, ...); the residual
        is equivariant under them when the guess's centroid is at the origin (as `trace_sheet` puts it)."""
        return {name: self._signed_permutation(perm, sign, True) for name, perm, sign in self._mirror_maps}

    @cached_property
    def _mode_operators(self) -> dict:
        return {name: self._signed_permutation(perm, sign, False) for name, perm, sign in self._mirror_maps}

    def spectral_sectors(self, z: np.ndarray, names: list[str]) -> dict[str, np.ndarray]:
        """Orthonormal bases of the symmetry sectors (for the mirrors `names`) of the free-component
        displacements, translations and gauge rotations removed. Used by continuation."""
        key = tuple(names)
        cache = self.__dict__.setdefault("_sector_cache", {})
        if key not in cache:
            ops = []
            for n in names:  # "A*B": the product of two mirrors (a half-turn), kept by a mode odd under both
                op = None
                for part in n.split("*"):
                    op = self._mode_operators[part] if op is None else op @ self._mode_operators[part]
                ops.append(op)
            cache[key] = isotypic_bases(ops, list(names), self.n_nodes * len(self.free))
        x = self.positions(z)
        gauge = self._gauge_modes(x)
        out = {}
        for label, e in cache[key].items():
            c = e.T @ gauge
            u, sv, _ = np.linalg.svd(c, full_matrices=True)
            rank = int(np.sum(sv > 1e-10 * max(1.0, np.sqrt(self.n_nodes))))
            out[label] = e @ u[:, rank:] if rank else e
        return out

    def sector_jacobian(self, z: np.ndarray, basis: np.ndarray) -> np.ndarray:
        """basis^T J basis at the state z (J: the centred free-component velocity Jacobian)."""
        return self.jacobian(self.positions(z), basis)

    def mode_to_z(self, mode: np.ndarray) -> np.ndarray:
        """A displacement of the free node components as a change of z (frame unknowns unchanged)."""
        return np.concatenate([mode, np.zeros(len(self.free) + len(self.axes))])

    def is_symmetric(self, x: np.ndarray, tol: float = 1e-7) -> bool:
        """Whether the state has every mirror symmetry of the mesh and flow."""
        xc = (x - x.mean(axis=0))[:, self.free]
        return all(
            np.abs(xc[perm] * sign - xc).max() <= tol * max(1.0, np.abs(xc).max()) for perm, sign in self.mirrors
        )

    def _symmetric_basis(self, q: np.ndarray) -> np.ndarray | None:
        """Orthonormal basis (in the coordinates of q) of the displacement fields
        that keep every mirror symmetry; None if there are none to keep."""
        if not self.mirrors:
            return None
        nf = len(self.free)
        proj = np.eye(q.shape[0])
        for perm, sign in self.mirrors:
            m = np.zeros((self.n_nodes, nf, self.n_nodes, nf))
            for c in range(nf):
                m[np.arange(self.n_nodes), c, perm, c] = sign[c]
            m = m.reshape(q.shape[0], q.shape[0])
            proj = 0.5 * (np.eye(q.shape[0]) + m) @ proj  # the mirrors commute
        w, vecs = np.linalg.eigh(q.T @ proj @ q)
        return vecs[:, w > 0.5]

    def _batch_velocity(self, states: np.ndarray) -> np.ndarray:
        """Velocities per unit strain of many states (B,N,3) in batched launches."""
        size = 64
        if getattr(self, "_batch", None) is None:
            self._batch = Model([self.scene] * size, self.mesh, self.model.device)
            self._batch_params = None
            t = self.model.types.vec3
            self._bx = wp.zeros(size * self.n_nodes, dtype=t, device=self.model.device)
            self._bf, self._bv = wp.zeros_like(self._bx), wp.zeros_like(self._bx)
        b = self._batch
        if self._batch_params != self.params:
            b.set_parameters(**self.params)
            self._batch_params = dict(self.params)
        out = np.empty_like(states)
        buf = np.repeat(states[:1], size, axis=0)
        for start in range(0, len(states), size):
            chunk = states[start : start + size]
            buf[: len(chunk)] = chunk
            self._bx.assign(buf.reshape(-1, 3))
            b.strain_velocity(self._bx, self._bf, self._bv)
            out[start : start + size] = self._bv.numpy().astype(np.float64).reshape(size, self.n_nodes, 3)[: len(chunk)]
        self.evaluations += len(states)
        return out

    def jacobian(self, x: np.ndarray, basis: np.ndarray) -> np.ndarray:
        """basis^T J basis, J the Jacobian of the centred free-component velocity at x,
        by central differences (columns batched)."""
        nf = len(self.free)
        h = self.fd_step * max(1.0, np.abs(x).max())
        d = np.zeros((basis.shape[1], self.n_nodes, 3))
        d[:, :, self.free] = basis.T.reshape(-1, self.n_nodes, nf)
        if self.jacobian_differences == "forward":  # half the cost, error O(h) instead of O(h^2)
            v = self._batch_velocity(np.concatenate([x[None], x + h * d]))[:, :, self.free]
            jv = (v[1:] - v[:1]) / h
        else:
            v = self._batch_velocity(np.concatenate([x + h * d, x - h * d]))[:, :, self.free]
            jv = (v[: len(d)] - v[len(d) :]) / (2 * h)
        jv -= jv.mean(axis=1, keepdims=True)
        return basis.T @ jv.reshape(len(d), -1).T

    def jacobian_action(self, x: np.ndarray):
        """Central-difference product with the Jacobian of the centred velocity at x."""
        nf = len(self.free)
        h = self.fd_step * max(1.0, np.abs(x).max())

        def apply(dx_free: np.ndarray) -> np.ndarray:
            d = np.zeros_like(x)
            d[:, self.free] = dx_free.reshape(self.n_nodes, nf)
            jv = (self.velocity(x + h * d)[:, self.free] - self.velocity(x - h * d)[:, self.free]) / (2 * h)
            return (jv - jv.mean(axis=0)).ravel()

        return apply

    def stability(self, z_or_positions: np.ndarray, count: int = 6) -> tuple[np.ndarray, np.ndarray | None]:
        """Eigenvalues (per unit strain) of the linearised dynamics in the frame that
        follows the sheet, gauge modes removed, sorted by decreasing real part:
        (all of them, those of the mirror-symmetric modes or None).

        Dense for small meshes; above DENSE_JACOBIAN_LIMIT the `count` of largest
        real part from ARPACK, and no symmetric split."""
        x = self.positions(z_or_positions) if z_or_positions.ndim == 1 else z_or_positions
        q = self._gauge_basis(x)
        if q.shape[1] > DENSE_JACOBIAN_LIMIT:
            apply = self.jacobian_action(x)
            op = LinearOperator((q.shape[1],) * 2, matvec=lambda y: q.T @ apply(q @ y), dtype=np.float64)
            lam = eigs(op, k=count, which="LR", return_eigenvectors=False)
            return lam[np.argsort(-lam.real)], None
        a = self.jacobian(x, q)
        lam = np.linalg.eigvals(a)
        lam_sym = None
        sym = self._symmetric_basis(q) if self.is_symmetric(x) else None
        if sym is not None:
            # The symmetric subspace is invariant at a symmetric state, so this block holds its eigenvalues.
            lam_sym = np.linalg.eigvals(sym.T @ a @ sym)
            lam_sym = lam_sym[np.argsort(-lam_sym.real)]
        return lam[np.argsort(-lam.real)], lam_sym

    def growth_rates(self, z_or_positions: np.ndarray, count: int = 6) -> np.ndarray:
        """All eigenvalues of `stability` (largest real part first)."""
        return self.stability(z_or_positions, count)[0]

    # -- solving ---------------------------------------------------------------

    def solve(
        self,
        z0: np.ndarray,
        tol: float | None = None,
        max_iter: int = 40,
        param: tuple[str, float] | None = None,
        inner_maxiter: int = 60,
    ) -> tuple[np.ndarray, bool, list[float], str]:
        """Newton-Krylov from z0; returns (z, converged, residual history, message)."""
        if param is not None:
            self.set_param(*param)
        tol = DEFAULT_TOL[self.scene.precision] if tol is None else tol
        history = [float(np.abs(self.residual(z0)).max())]
        if history[0] <= tol:
            return z0.copy(), True, history, "the guess is already steady"

        def record(z, r):
            history.append(float(np.abs(r).max()))

        try:
            z = newton_krylov(
                self.residual,
                z0,
                f_tol=tol,
                maxiter=max_iter,
                method="lgmres",
                rdiff=self.fd_step,
                inner_maxiter=inner_maxiter,
                line_search="armijo",
                callback=record,
            )
            return z, True, history, f"converged in {len(history) - 1} Newton steps"
        except NoConvergence as exc:
            z = np.asarray(exc.args[0])
            return z, False, history, f"no convergence in {max_iter} Newton steps (max |r| = {history[-1]:.3g})"
        except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
            return z0.copy(), False, history, f"Newton-Krylov failed: {exc}"

    def result(self, z, converged, history, message, wall, evaluations) -> SteadyResult:
        x, u, w = self.unpack(z)
        d = self.dipole(x)
        return SteadyResult(
            converged,
            x,
            half_length(x, self.scene.stretching_axis),
            dipole_eigenvalues(d),
            history[-1],
            history,
            evaluations,
            wall,
            u.copy(),
            w.copy(),
            message,
        )


def solve_steady(
    scene: Scene,
    guess: np.ndarray | None = None,
    tol: float | None = None,
    max_iter: int = 40,
    warmup: float = 0.0,
    retry_strain: float = 1.0,
    cpu_threads: int | None = 1,
    log=None,
    problem: SteadyProblem | None = None,
) -> SteadyResult:
    """Steady shape of `scene` by Newton-Krylov, from `guess` (N,3) or the scene's initial state.

    Newton converges only from close enough. If it fails, the scene's own integrator
    advances the guess by `retry_strain` and Newton tries again, until the strain
    time-stepped reaches `scene.strain`; `warmup` time-steps before the first try.
    The result says how much strain was time-stepped (`rk4_strain`, its name in
    result files whatever the integrator)."""
    log = log or (lambda msg: None)
    if guess is not None and not np.isfinite(np.asarray(guess, dtype=np.float64)).all():
        # Else ARPACK or LAPACK fails deep inside Newton-Krylov ("Eigenvalues did not converge").
        raise SceneError(
            "steady: the guess has positions that are not finite (NaN or inf: a run that blew up?); "
            "nothing to solve from"
        )
    problem = problem or SteadyProblem(scene, cpu_threads=cpu_threads, guess=guess)
    x = problem.sim.positions() if guess is None else np.asarray(guess, dtype=np.float64)
    sim = problem.sim
    start_evals = problem.evaluations
    t0 = time.perf_counter()
    rk4_strain, history = 0.0, []
    advance = warmup
    while True:
        if advance > 0:
            sim.x.assign(x)
            before = sim.strain
            sim.advance_to(before + advance)
            x = sim.positions()
            sim.check_health(x, None, before)
            rk4_strain += sim.strain - before
            log(
                f"steady: {scene.integrator} advanced the guess to strain {rk4_strain:.4g} "
                f"(l = {half_length(x, scene.stretching_axis):.5f})"
            )
        problem.set_reference(x)
        # After a failure, try briefly: from close enough Newton needs well under 15 steps.
        iters = max_iter if not history else min(max_iter, 15)
        z, converged, tries, message = problem.solve(problem.pack(x), tol=tol, max_iter=iters)
        history += tries
        if converged and scene.stiff and not problem.mesh.signed_areas(problem.positions(z)).min() > 0:
            converged, message = False, "Newton-Krylov reached a state with inverted triangles (not physical)"
        if converged or rk4_strain + retry_strain > scene.strain + 1e-9 or retry_strain <= 0:
            break
        log(f"steady: {message}; advancing the guess by time-stepping ({scene.integrator})")
        advance = retry_strain
    wall = time.perf_counter() - t0
    result = problem.result(z, converged, history, message, wall, problem.evaluations - start_evals)
    result.rk4_strain = rk4_strain
    if rk4_strain > 0:
        result.message += f" (after {rk4_strain:.4g} strain of time-stepping, {scene.integrator})"
    return result


def compare_with_rk4(scene: Scene, result: SteadyResult, cpu_threads: int | None = 1, progress: bool = False) -> dict:
    """Run RK4 from the same initial state until the scene's steady test stops it;
    report its wall time, final half-length and how far it is from steady."""
    if scene.steady_tol <= 0:
        raise SceneError("scene.steady_tol = 0: the RK4 comparison needs a steady test to stop it (e.g. 1e-4)")
    sim = Simulation(scene.replace(integrator="rk4"), cpu_threads=cpu_threads)  # the study's rule, whatever the scene's
    run = sim.run(out=None, progress=progress)
    problem_velocity = sim.strain_velocities()
    drift = problem_velocity - problem_velocity.mean(axis=0)
    return {
        "stop_reason": run.stop_reason,
        "strain": run.strain,
        "steps": run.steps,
        "wall_time": run.wall_time,
        "half_length": run.half_length,
        "residual": float(np.abs(drift).max()),
        "half_length_difference": abs(run.half_length - result.half_length),
        "speedup": run.wall_time / max(result.wall_time, 1e-12),
    }


def write_steady(
    path, scene: Scene, problem: SteadyProblem, result: SteadyResult, overwrite: bool = False, rk4: dict | None = None
) -> None:
    """A run file with the steady state as its one frame (so `initial = "STEADY.h5"`
    and `warpsheet info` work), plus /steady with the Newton history."""
    d = problem.dipole(result.positions)

    def steady_group(f):  # in the last commit, under the writer's lock (no in-place edit after it)
        g = f.create_group("steady")
        g["residual_history"] = np.array(result.residual_history)
        g["frame_velocity"] = result.frame_velocity
        g["rotation_rate"] = result.rotation_rate
        g.attrs.update(
            method="scipy.optimize.newton_krylov (lgmres)",
            converged=result.converged,
            rk4_strain=result.rk4_strain,
            residual=result.residual,
            evaluations=result.evaluations,
            wall_time=result.wall_time,
            message=result.message,
            gauge_axes=np.array(problem.axes).reshape(-1, 3),
        )
        if rk4 is not None:
            r = g.create_group("rk4")
            r.attrs.update(**rk4)

    writer = RunWriter(path, scene, problem.mesh, problem.model, overwrite=overwrite)
    try:
        writer.append(
            {
                "strain": 0.0,
                "positions": result.positions,
                "half_length": result.half_length,
                "dipole": d,
                "dipole_eigenvalues": dipole_eigenvalues(d),
            }
        )
        writer.finish("steady" if result.converged else "not converged", 0, result.wall_time, extra=steady_group)
    finally:
        writer.close()
