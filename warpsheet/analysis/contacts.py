"""Contact of a settled sheet with itself, and the chatter it causes in the force dipole.

At r = s the truncated Lennard-Jones repulsion jumps from 24 phi0 / s to zero, so node pairs
held near its range make the force dipole chatter and can keep a settled fold from passing the
steady test. `touching_pairs` counts such pairs; `rms_about_line` is the steady test's measure
of a series' scatter (`warpsheet.runner.trend_and_scatter`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from warpsheet.core.mesh import SheetMesh
from warpsheet.runner import trend_and_scatter

CONTACT = 1.01  # pairs chatter across r = s, so count those within 1 % of it


def touching_pairs(positions: np.ndarray, mesh: SheetMesh, sigma: float, rings: int) -> int:
    """Node pairs within CONTACT * sigma that the repulsion does not exclude (those farther
    apart than `rings` in the mesh graph)."""
    pairs = cKDTree(positions).query_pairs(CONTACT * sigma, output_type="ndarray")
    if len(pairs) == 0:
        return 0
    near = [set(ring.tolist()) for ring in mesh.neighbours_within(rings)]
    return int(sum(1 for i, j in pairs if j not in near[i]))


def rms_about_line(values: np.ndarray) -> float:
    """Root mean square of `values` about their least-squares line in the sample index."""
    return float(trend_and_scatter(np.asarray(values, dtype=np.float64)[:, None])[1][0])
