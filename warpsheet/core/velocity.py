"""NumPy-in, NumPy-out entry points for scripts."""

from __future__ import annotations

import numpy as np
import warp as wp

from kernels import stokeslet, stokeslet_pair
from kernels._types import types_for


def stokeslet_velocity(points, forces, kappa: float, targets=None, device: str = "cpu", precision: str = "float64",
                       far_cut: float | None = None) -> np.ndarray:
    """Regularized Stokeslet velocity (eta = 1, no background flow) of point `forces`
    at `points`, evaluated at `targets` (default: the points themselves).
    far_cut: k r beyond which the plain Stokeslet is used (default: exact for the precision)."""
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
    tgt = points if targets is None else np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    x = wp.array(points, dtype=t.vec3, device=device)
    f = wp.array(forces, dtype=t.vec3, device=device)
    xt = wp.array(tgt, dtype=t.vec3, device=device)
    v = wp.zeros(len(tgt), dtype=t.vec3, device=device)
    wp.launch(k.target_velocity, dim=(1, len(tgt)), inputs=[xt, len(tgt), x, f, len(points), scalar(kappa), scalar(near_r2), v],
              device=device)
    return v.numpy().astype(np.float64)
