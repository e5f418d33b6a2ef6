"""Carrying a deformed sheet from one mesh onto another.

Both meshes discretise the same flat reference disc (the x-z plane), so a state on one is a
map reference -> positions that can be evaluated at the other's reference nodes. Two ways:

- `carry_shape`: the displacement field interpolated with a thin-plate spline over the
  reference disc (smooth: every mesh discretises the same surface; the permeation trend).
- `carried_positions`: each target node written in barycentric coordinates of the source
  triangle that holds it (piecewise linear: exact for an affine deformation, and it keeps
  folds and contacts local; the GPU ensembles carried from one mesh size to another).

`disc_n` finds which diamond disc (`warpsheet.core.mesh.disc`) a saved state was made on.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import RBFInterpolator

from warpsheet.core.mesh import MeshError, SheetMesh


def carry_shape(reference: np.ndarray, positions: np.ndarray, target_reference: np.ndarray) -> np.ndarray:
    """The displacement field of (reference -> positions), interpolated with a thin-plate
    spline over the reference disc, applied to another mesh's reference nodes."""
    uv = reference[:, [0, 2]]
    spline = RBFInterpolator(uv, positions - reference, kernel="thin_plate_spline")
    return target_reference + spline(target_reference[:, [0, 2]])


def carried_positions(source: SheetMesh, x_source: np.ndarray, target: SheetMesh) -> np.ndarray:
    """Positions of `target`'s nodes on the deformed `source` sheet: each node's place in the
    flat reference (x, z) is written in barycentric coordinates of the source triangle that
    holds it (or, for a rim node just outside the coarser polygon, the nearest one, slightly
    extrapolated), and those weights applied to the triangle's deformed corners."""
    corners = source.vertices[source.triangles][:, :, [0, 2]]  # (T, 3, 2) flat reference
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    p = target.vertices[:, None, [0, 2]]  # (N, 1, 2)
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    w1 = ((p[..., 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (p[..., 1] - a[:, 1])) / det
    w2 = ((b[:, 0] - a[:, 0]) * (p[..., 1] - a[:, 1]) - (p[..., 0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
    w = np.stack([1.0 - w1 - w2, w1, w2], axis=-1)  # (N, T, 3)
    best = np.argmax(w.min(axis=-1), axis=1)  # inside: all weights >= 0
    weights = w[np.arange(len(best)), best]
    return np.einsum("nk,nkd->nd", weights, x_source[source.triangles[best]])


def disc_n(n_nodes: int) -> int:
    """The n of the diamond disc with `n_nodes` nodes (2 n^2 + 2 n + 1); MeshError if none has."""
    n = round((math.sqrt(2 * n_nodes - 1) - 1) / 2)
    if 2 * n * n + 2 * n + 1 != n_nodes:
        raise MeshError(f"{n_nodes} nodes is no diamond disc (2 n^2 + 2 n + 1 nodes)")
    return n
