"""Helpers of the reproduction scripts that are not simulation: carrying a deformed sheet
from one mesh onto another (examples/reproduction/n20/gpu_ensemble.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import warpsheet as ws

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "reproduction" / "n20" / "gpu_ensemble.py"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("gpu_ensemble", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_mesh_n_inverts_the_node_count(script):
    for n in (4, 6, 20, 28, 40):
        assert script.mesh_n(ws.disc(n).n_nodes) == n
    with pytest.raises(SystemExit, match="no disc mesh"):
        script.mesh_n(842)


def test_carrying_onto_the_same_mesh_returns_the_positions(script):
    mesh = ws.disc(6)
    x = np.random.default_rng(1).standard_normal((mesh.n_nodes, 3))
    np.testing.assert_allclose(script.carried_positions(mesh, x, mesh), x, rtol=0, atol=1e-12)


def test_carrying_reproduces_an_affine_deformation_on_a_finer_mesh(script):
    """Barycentric weights sum to one, so an affine map of the reference is carried exactly,
    at interior nodes and at the rim nodes that lie outside the coarser polygon."""
    coarse, fine = ws.disc(4), ws.disc(7)
    rng = np.random.default_rng(2)
    matrix, shift = rng.standard_normal((3, 3)), rng.standard_normal(3)
    carried = script.carried_positions(coarse, coarse.vertices @ matrix.T + shift, fine)
    np.testing.assert_allclose(carried, fine.vertices @ matrix.T + shift, rtol=0, atol=1e-12)


def test_carrying_a_curved_sheet_converges_under_refinement(script):
    """A smooth bend z = 0.3 x^2 carried from coarser meshes onto n = 12: the error falls
    about fourfold per halving of the coarse spacing (linear interpolation, second order)."""
    fine = ws.disc(12)

    def bent(mesh):
        x = mesh.vertices.copy()
        x[:, 1] = 0.3 * x[:, 0] ** 2
        return x

    errors = [np.abs(script.carried_positions(ws.disc(n), bent(ws.disc(n)), fine) - bent(fine)).max() for n in (3, 6)]
    assert errors[1] < errors[0] / 3


@pytest.fixture(scope="module")
def settled():
    path = SCRIPT.parent / "settled_chains.py"
    spec = importlib.util.spec_from_file_location("settled_chains", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_contact_count_skips_the_excluded_neighbours(settled):
    """A disc folded flat onto itself along z = 0: every node of one half lies on a node of
    the other, 0.5 s apart. Those mirror pairs far apart in the mesh touch; mesh neighbours
    within the exclusion rings never count, however close."""
    mesh = ws.disc(6)
    sigma, rings = 0.06, 3
    x = mesh.vertices.copy()
    assert settled.touching_pairs(x, mesh, sigma, rings) == 0  # flat: only neighbours within s (spacing 1/6)
    folded = x.copy()
    upper = folded[:, 2] > 1e-9
    folded[upper, 2] *= -1.0  # mirror the upper half onto the lower one ...
    folded[upper, 1] = 0.5 * sigma  # ... half a range above it
    near = mesh.neighbours_within(rings)
    mirror = {i: int(np.argmin(np.linalg.norm(x - x[i] * [1, 1, -1], axis=1))) for i in np.flatnonzero(upper)}
    expected = sum(1 for i, j in mirror.items() if j != i and j not in set(near[i]))
    assert expected > 0
    assert settled.touching_pairs(folded, mesh, sigma, rings) == expected


def test_scatter_is_the_rms_about_numpys_least_squares_line(settled):
    rng = np.random.default_rng(5)
    t = np.arange(26.0)
    values = 0.78 + 2e-6 * t + 4e-5 * rng.standard_normal(26)
    line = np.polyval(np.polyfit(t, values, 1), t)
    assert settled.scatter(values) == pytest.approx(np.sqrt(np.mean((values - line) ** 2)), rel=1e-9)
    assert settled.scatter(0.5 + 1e-3 * t) == pytest.approx(0.0, abs=1e-12)
