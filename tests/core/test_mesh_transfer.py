"""Carrying a deformed sheet from one mesh onto another (warpsheet.core.mesh_transfer): the
barycentric carry is exact for affine maps and second order for smooth ones, the spline carry
interpolates its nodes, and a node count names its diamond disc."""

from __future__ import annotations

import numpy as np
import pytest

import warpsheet as ws
from warpsheet.core.mesh import MeshError
from warpsheet.core.mesh_transfer import carried_positions, carry_shape, disc_n


def test_disc_n_inverts_the_node_count():
    for n in (1, 4, 6, 20, 28, 40):
        assert disc_n(ws.disc(n).n_nodes) == n
    with pytest.raises(MeshError, match="no diamond disc"):
        disc_n(842)


def test_carrying_onto_the_same_mesh_returns_the_positions():
    mesh = ws.disc(6)
    x = np.random.default_rng(1).standard_normal((mesh.n_nodes, 3))
    np.testing.assert_allclose(carried_positions(mesh, x, mesh), x, rtol=0, atol=1e-12)


def test_carrying_reproduces_an_affine_deformation_on_a_finer_mesh():
    """Barycentric weights sum to one, so an affine map of the reference is carried exactly,
    at interior nodes and at the rim nodes that lie outside the coarser polygon."""
    coarse, fine = ws.disc(4), ws.disc(7)
    rng = np.random.default_rng(2)
    matrix, shift = rng.standard_normal((3, 3)), rng.standard_normal(3)
    carried = carried_positions(coarse, coarse.vertices @ matrix.T + shift, fine)
    np.testing.assert_allclose(carried, fine.vertices @ matrix.T + shift, rtol=0, atol=1e-12)


def bent(mesh):
    x = mesh.vertices.copy()
    x[:, 1] = 0.3 * x[:, 0] ** 2
    return x


def test_carrying_a_curved_sheet_converges_under_refinement():
    """A smooth bend y = 0.3 x^2 carried from coarser meshes onto n = 12: the error falls
    about fourfold per halving of the coarse spacing (linear interpolation, second order)."""
    fine = ws.disc(12)
    errors = [np.abs(carried_positions(ws.disc(n), bent(ws.disc(n)), fine) - bent(fine)).max() for n in (3, 6)]
    assert errors[1] < errors[0] / 3


def test_the_spline_carry_interpolates_its_nodes_and_follows_the_surface():
    src = ws.disc(6)
    x = src.vertices * [0.8, 1.0, 1.35]
    x[:, 2] += 0.1 * x[:, 0] ** 2  # an uneven in-plane distortion
    x[:, 1] = 0.3 * x[:, 0] ** 2
    np.testing.assert_allclose(carry_shape(src.vertices, x, src.vertices), x, atol=1e-9)
    fine = ws.disc(12)
    y = carry_shape(src.vertices, x, fine.vertices)
    # The map is smooth: new nodes follow the same quadratic surface and stretch.
    np.testing.assert_allclose(y[:, 1], 0.3 * y[:, 0] ** 2, atol=0.02)
    np.testing.assert_allclose(y[:, 2].max() / fine.vertices[:, 2].max(), 1.35, rtol=0.02)
