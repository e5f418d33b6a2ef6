"""Self-contact of a settled sheet (warpsheet.analysis.contacts): mesh neighbours within the
repulsion's exclusion rings never count, mirror pairs of a sheet folded onto itself do; and the
scatter of a series is its root mean square about the least-squares line."""

from __future__ import annotations

import numpy as np
import pytest

import warpsheet as ws
from warpsheet.analysis.contacts import rms_about_line, touching_pairs


def test_contact_count_skips_the_excluded_neighbours():
    """A disc folded flat onto itself along z = 0: every node of one half lies on a node of
    the other, 0.5 s apart. Those mirror pairs far apart in the mesh touch; mesh neighbours
    within the exclusion rings never count, however close."""
    mesh = ws.disc(6)
    sigma, rings = 0.06, 3
    x = mesh.vertices.copy()
    assert touching_pairs(x, mesh, sigma, rings) == 0  # flat: only neighbours within s (spacing 1/6)
    folded = x.copy()
    upper = folded[:, 2] > 1e-9
    folded[upper, 2] *= -1.0  # mirror the upper half onto the lower one ...
    folded[upper, 1] = 0.5 * sigma  # ... half a range above it
    near = mesh.neighbours_within(rings)
    mirror = {i: int(np.argmin(np.linalg.norm(x - x[i] * [1, 1, -1], axis=1))) for i in np.flatnonzero(upper)}
    expected = sum(1 for i, j in mirror.items() if j != i and j not in set(near[i]))
    assert expected > 0
    assert touching_pairs(folded, mesh, sigma, rings) == expected


def test_scatter_is_the_rms_about_numpys_least_squares_line():
    rng = np.random.default_rng(5)
    t = np.arange(26.0)
    values = 0.78 + 2e-6 * t + 4e-5 * rng.standard_normal(26)
    line = np.polyval(np.polyfit(t, values, 1), t)
    assert rms_about_line(values) == pytest.approx(np.sqrt(np.mean((values - line) ** 2)), rel=1e-9)
    assert rms_about_line(0.5 + 1e-3 * t) == pytest.approx(0.0, abs=1e-12)
