"""The regularized Stokeslet sum for scripts, NumPy in and out. At the points themselves it
takes the engine's own fast path (`StokesletSum`: pair-symmetric SIMD blocks on two CPU
threads, split or tiled kernels on CUDA); at other target points the plain kernel."""

from __future__ import annotations

import numpy as np
import warp as wp

from kernels import stokeslet, stokeslet_pair
from kernels._types import types_for
from warpsheet.core.device import check_device, default_cpu_threads
from warpsheet.core.stokeslet_sum import StokesletSum

# Below this many points one CPU thread is faster than two (the hand-off costs more than it saves).
THREADED_FROM = 500


def stokeslet_velocity(points, forces, kappa: float, targets=None, device: str = "cpu", precision: str = "float64",
                       far_cut: float | None = None, method: str = "auto", cpu_threads: int | None = None) -> np.ndarray:
    """Regularized Stokeslet velocity (eta = 1, no background flow) of point `forces`
    at `points`, evaluated at `targets` (default: the points themselves).
    far_cut: k r beyond which the plain Stokeslet is used (default: exact for the precision);
    method and cpu_threads (node targets only): a `StokesletSum` path and its CPU threads
    (default: the fastest path for the device, every core from THREADED_FROM points)."""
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
        threads = (default_cpu_threads() if len(points) >= THREADED_FROM else 1) if cpu_threads is None else cpu_threads
        summer = StokesletSum(scalar, 1, points, float(kappa), device, cpu_threads=threads, method=method)
        x = wp.array(points, dtype=t.vec3, device=device)
        v = wp.zeros_like(x)
        summer(x, wp.array(forces, dtype=t.vec3, device=device), v, far_cut=far_cut)
        return v.numpy().astype(np.float64)
    tgt = points if targets is None else np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    x = wp.array(points, dtype=t.vec3, device=device)
    f = wp.array(forces, dtype=t.vec3, device=device)
    xt = wp.array(tgt, dtype=t.vec3, device=device)
    v = wp.zeros(len(tgt), dtype=t.vec3, device=device)
    wp.launch(k.target_velocity, dim=(1, len(tgt)), inputs=[xt, len(tgt), x, f, len(points), scalar(kappa), scalar(near_r2), v],
              device=device)
    return v.numpy().astype(np.float64)
