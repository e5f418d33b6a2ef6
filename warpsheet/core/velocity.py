"""The regularized Stokeslet sum for scripts, NumPy in and out. At the points themselves it
takes the engine's own fast path (`StokesletSum`: pair-symmetric SIMD blocks on two CPU
threads, split or tiled kernels on CUDA); at other target points the plain kernel.

    v = stokeslet_velocity(points, forces, kappa)      # one evaluation
    op = StokesletOperator(len(points), kappa)        # many: the fast path is built once
    v = op(points, forces)
"""

from __future__ import annotations

import numpy as np
import warp as wp

from kernels import stokeslet, stokeslet_pair
from kernels._types import types_for
from warpsheet.core.device import check_device, default_cpu_threads
from warpsheet.core.stokeslet_sum import StokesletSum

# Below this many points one CPU thread is faster than two (the hand-off costs more than it saves).
THREADED_FROM = 500


def stokeslet_velocity(
    points,
    forces,
    kappa: float,
    targets=None,
    device: str = "cpu",
    precision: str = "float64",
    far_cut: float | None = None,
    method: str = "auto",
    cpu_threads: int | None = None,
) -> np.ndarray:
    """Regularized Stokeslet velocity (eta = 1, no background flow) of point `forces`
    at `points`, evaluated at `targets` (default: the points themselves).
    far_cut: k r beyond which the plain Stokeslet is used (default: exact for the precision);
    method and cpu_threads (node targets only): a `StokesletSum` path and its CPU threads
    (default: the fastest path for the device, every core from THREADED_FROM points).
    Each call builds that path; for many calls at the points build it once: `StokesletOperator`."""
    points = np.asarray(points, dtype=np.float64)
    forces = np.asarray(forces, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or forces.shape != points.shape:
        raise ValueError("points and forces must both be (N,3) arrays")
    if not kappa > 0:
        raise ValueError(f"kappa = {kappa!r}: must be > 0")
    scalar = {"float64": wp.float64, "float32": wp.float32}[precision]
    t = types_for(scalar)
    k = stokeslet.build(scalar)
    _, near_r2 = stokeslet_pair.near_radius(k.far_cut if far_cut is None else float(far_cut), float(kappa))
    device = check_device(device)
    if targets is None:
        op = StokesletOperator(
            len(points),
            kappa,
            device=device,
            precision=precision,
            far_cut=far_cut,
            method=method,
            cpu_threads=cpu_threads,
            reference=points,
        )
        return op(points, forces)
    tgt = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    x = wp.array(points, dtype=t.vec3, device=device)
    f = wp.array(forces, dtype=t.vec3, device=device)
    xt = wp.array(tgt, dtype=t.vec3, device=device)
    v = wp.zeros(len(tgt), dtype=t.vec3, device=device)
    wp.launch(
        k.target_velocity,
        dim=(1, len(tgt)),
        inputs=[xt, len(tgt), x, f, len(points), scalar(kappa), scalar(near_r2), v],
        device=device,
    )
    return v.numpy().astype(np.float64)


class StokesletOperator:
    """The regularized Stokeslet sum at the points themselves (eta = 1, no background flow),
    built once for many calls: `op(positions, forces)` gives what
    `stokeslet_velocity(positions, forces, kappa)` gives, without rebuilding the fast path
    (its node ordering, buffers, kernels and threads) each time.

        op = ws.StokesletOperator(n_nodes, kappa, device="cpu")
        for x, f in states:
            v = op(x, f)                  # (n_nodes, 3) NumPy array, float64

    n_nodes: the number of points of every call. kappa: the regularization (1 / length).
    device, precision ("float64" or "float32"), far_cut, method and cpu_threads: as for
    `stokeslet_velocity` (default: the device's fastest path; every CPU core from
    THREADED_FROM points). reference: (n_nodes, 3) points whose layout orders the
    fast path's blocks (a sheet's rest positions, as the engine uses); default: the
    first call's positions. A call with the reference itself gives exactly
    `stokeslet_velocity`'s numbers; other positions agree with it to round-off."""

    def __init__(
        self,
        n_nodes: int,
        kappa: float,
        device: str = "cpu",
        precision: str = "float64",
        far_cut: float | None = None,
        method: str = "auto",
        cpu_threads: int | None = None,
        reference=None,
    ):
        if isinstance(n_nodes, bool) or not isinstance(n_nodes, (int, np.integer)) or n_nodes < 1:
            raise ValueError(f"n_nodes = {n_nodes!r}: must be an integer >= 1")
        if not kappa > 0:
            raise ValueError(f"kappa = {kappa!r}: must be > 0")
        if precision not in ("float64", "float32"):
            raise ValueError(f"precision = {precision!r}: must be 'float64' or 'float32'")
        self.n_nodes, self.kappa, self.precision = int(n_nodes), float(kappa), precision
        self.far_cut, self.method = far_cut, method
        self.device = check_device(device)
        if cpu_threads is None:
            cpu_threads = default_cpu_threads() if self.n_nodes >= THREADED_FROM else 1
        self.cpu_threads = cpu_threads
        self._scalar = {"float64": wp.float64, "float32": wp.float32}[precision]
        self._vec3 = types_for(self._scalar).vec3
        self._sum = None
        if reference is not None:
            self._build(self._check(reference, "reference"))

    def _check(self, a, name: str) -> np.ndarray:
        a = np.asarray(a, dtype=np.float64)
        if a.shape != (self.n_nodes, 3):
            raise ValueError(f"{name} must be an ({self.n_nodes}, 3) array, not {a.shape}")
        return a

    def _build(self, reference: np.ndarray) -> None:
        self._sum = StokesletSum(
            self._scalar, 1, reference, self.kappa, self.device, cpu_threads=self.cpu_threads, method=self.method
        )
        self._x = wp.zeros(self.n_nodes, dtype=self._vec3, device=self.device)
        self._f = wp.zeros_like(self._x)
        self._v = wp.zeros_like(self._x)

    def __call__(self, positions, forces) -> np.ndarray:
        """The velocity (n_nodes, 3), float64, at each point of `positions` due to the point
        `forces` there (both (n_nodes, 3))."""
        x = self._check(positions, "positions")
        f = self._check(forces, "forces")
        if self._sum is None:
            self._build(x)
        # converted as wp.array converts (float32: rounded once), then copied into the kept buffers
        self._x.assign(wp.array(x, dtype=self._vec3, device=self.device))
        self._f.assign(wp.array(f, dtype=self._vec3, device=self.device))
        self._sum(self._x, self._f, self._v, far_cut=self.far_cut)
        return self._v.numpy().astype(np.float64)  # a copy: the buffer is reused by the next call
