"""Tests of kernels/bending.py: dihedral bending E = k_b (1 - n1 . n2) per interior edge.

Forces against finite differences of the energy kernel, the energy of one hinge
folded by a known angle against k_b (1 - cos theta) with k_b = (3 sqrt 3 / 2) KB,
and the symmetries of an internal, frame-indifferent term.
"""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from warpsheet.core.mesh import SheetMesh
from warpsheet.core.model import Model
from warpsheet.core.scene import Scene

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick

KB = 0.02


def flexible(kit, mesh, **fields):
    return kit.model(mesh, kb=fields.pop("kb", KB), phi0=0.0, **fields)


@pytest.fixture(scope="module")
def hinge_mesh() -> SheetMesh:
    """Two triangles sharing the edge (0, 1) along z, both positively oriented in x-z."""
    vertices = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.5], [-1.0, 0.0, 0.5]])
    return SheetMesh(vertices, np.array([[0, 2, 1], [0, 1, 3]], dtype=np.int32))


def folded(mesh: SheetMesh, angle: float) -> np.ndarray:
    """The hinge with vertex 3 rotated about the shared edge (the z axis) by `angle`."""
    x = mesh.vertices.copy()
    x[3] = [-math.cos(angle), math.sin(angle), 0.5]
    return x


@pytest.mark.parametrize("angle_deg", [0.0, 5.0, -30.0, 90.0, 150.0])
def test_single_hinge_energy_is_kb_one_minus_cos(kit, hinge_mesh, angle_deg):
    assert len(hinge_mesh.hinges) == 1
    model = flexible(kit, hinge_mesh)
    theta = math.radians(angle_deg)
    expected = 1.5 * math.sqrt(3.0) * KB * (1.0 - math.cos(theta))
    assert kit.energy(model, "bending", folded(hinge_mesh, theta))[0] == pytest.approx(expected, rel=1e-12, abs=1e-16)


@pytest.mark.parametrize("angle_deg", [5.0, 60.0, 150.0])
def test_single_hinge_force_is_minus_energy_gradient(kit, hinge_mesh, angle_deg):
    model = flexible(kit, hinge_mesh)
    x = folded(hinge_mesh, math.radians(angle_deg))
    f = kit.forces(model, "bending", x)
    grad = kit.fd_gradient(lambda y: kit.energy(model, "bending", y)[0], x)
    np.testing.assert_allclose(f, -grad, rtol=0, atol=1e-7 * np.abs(f).max())
    # The folded vertex is pushed back towards the flat state: against the direction of a larger fold.
    folding_further = np.array([math.sin(math.radians(angle_deg)), math.cos(math.radians(angle_deg)), 0.0])
    assert f[3] @ folding_further < 0


def test_force_is_minus_energy_gradient(kit, disc4, rng):
    model = flexible(kit, disc4)
    x = kit.deformed(disc4, rng, lift=0.4)
    f = kit.forces(model, "bending", x)
    grad = kit.fd_gradient(lambda y: kit.energy(model, "bending", y)[0], x)
    assert np.abs(f).max() > 1e-3
    np.testing.assert_allclose(f, -grad, rtol=0, atol=1e-6 * np.abs(f).max())


def test_no_net_force_or_torque(kit, disc6, rng):
    model = flexible(kit, disc6)
    x = kit.deformed(disc6, rng, lift=0.4)
    f = kit.forces(model, "bending", x)
    scale = np.abs(f).max()
    assert scale > 1e-3
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-12 * scale * len(f))
    np.testing.assert_allclose(np.cross(x - x.mean(axis=0), f).sum(axis=0), 0.0, atol=1e-12 * scale * len(f))


def test_rigidly_moved_reference_is_unbent(kit, disc6, rng):
    model = flexible(kit, disc6)
    for _ in range(3):
        x = kit.rigid_motion(disc6.vertices, rng)
        np.testing.assert_allclose(kit.forces(model, "bending", x), 0.0, atol=1e-13)
        assert abs(kit.energy(model, "bending", x)[0]) < 1e-13


def test_energy_invariant_and_forces_covariant_under_rigid_motion(kit, disc6, rng):
    model = flexible(kit, disc6)
    x = kit.deformed(disc6, rng, lift=0.4)
    rot = Rotation.random(random_state=11)
    moved = rot.apply(x) + np.array([-1.0, 0.5, 2.0])
    e0 = kit.energy(model, "bending", x)[0]
    assert e0 > 1e-3
    assert kit.energy(model, "bending", moved)[0] == pytest.approx(e0, rel=1e-12)
    f0 = kit.forces(model, "bending", x)
    np.testing.assert_allclose(kit.forces(model, "bending", moved), rot.apply(f0), atol=1e-12 * np.abs(f0).max())


def test_hinges_are_the_interior_edges(disc6):
    hinges = disc6.hinges
    n_boundary_edges = len(disc6.boundary_nodes)  # the boundary of a disc is one closed loop
    assert len(hinges) == len(disc6.edges) - n_boundary_edges
    tri_set = {tuple(np.roll(t, -np.argmin(t))) for t in disc6.triangles}

    def has(tri):
        tri = np.array(tri)
        return tuple(np.roll(tri, -np.argmin(tri))) in tri_set

    for i, j, k, l in hinges:  # (i, j, k) and (j, i, l) are triangles of the mesh, same orientation
        assert has((i, j, k)) and has((j, i, l))


def test_sheets_of_a_batch_are_independent(kit, disc4, rng):
    scenes = [Scene(kb=1e-3, phi0=0.0), Scene(kb=0.5, phi0=0.0)]
    batch = Model(scenes, disc4, "cpu")
    xs = [kit.deformed(disc4, rng, lift=0.3), kit.deformed(disc4, rng, lift=-0.5)]
    f_batch = kit.forces(batch, "bending", np.concatenate(xs))
    e_batch = kit.energy(batch, "bending", np.concatenate(xs))
    for b, (scene, x) in enumerate(zip(scenes, xs)):
        single = Model([scene], disc4, "cpu")
        np.testing.assert_array_equal(
            f_batch[b * disc4.n_nodes : (b + 1) * disc4.n_nodes], kit.forces(single, "bending", x)
        )
        assert e_batch[b] == kit.energy(single, "bending", x)[0]


def test_float32_matches_float64(kit, disc6, rng):
    x = kit.deformed(disc6, rng, lift=0.4)
    f64 = kit.forces(flexible(kit, disc6), "bending", x)
    f32 = kit.forces(flexible(kit, disc6, precision="float32"), "bending", x)
    np.testing.assert_allclose(f32, f64, rtol=0, atol=1e-5 * np.abs(f64).max())
