"""Tests of kernels/elastic.py: Yeoh / neo-Hookean triangle forces and energy.

Forces are checked against finite differences of the energy kernel, the energy
against W = 1/2 (I1 - 3) + c (I1 - 3)^3 written here in NumPy, and both against
the symmetries of an internal, frame-indifferent term.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from warpsheet.core.model import Model
from warpsheet.core.scene import Scene

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick


def reference_area(mesh) -> float:
    """Area of the flat reference mesh (shoelace per triangle, in the x-z plane)."""
    p = mesh.vertices[:, [0, 2]]
    a = p[mesh.triangles[:, 1]] - p[mesh.triangles[:, 0]]
    b = p[mesh.triangles[:, 2]] - p[mesh.triangles[:, 0]]
    return float(np.sum(0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])))


def yeoh_density(l1, l2, c):
    """W of an incompressible sheet with in-plane principal stretches l1, l2."""
    i1 = l1**2 + l2**2 + 1.0 / (l1**2 * l2**2)
    return 0.5 * (i1 - 3.0) + c * (i1 - 3.0) ** 3


@pytest.mark.parametrize("c", [0.0, 0.3])
def test_force_is_minus_energy_gradient(kit, disc4, rng, c):
    model = kit.model(disc4, c=c)
    x = kit.deformed(disc4, rng)
    f = kit.forces(model, "elastic", x)
    grad = kit.fd_gradient(lambda y: kit.energy(model, "elastic", y)[0], x)
    assert np.abs(f).max() > 0.1  # a genuinely deformed state
    np.testing.assert_allclose(f, -grad, rtol=0, atol=1e-6 * np.abs(f).max())


@pytest.mark.parametrize("c", [0.0, 0.3])
def test_no_net_force_or_torque(kit, disc6, rng, c):
    model = kit.model(disc6, c=c)
    x = kit.deformed(disc6, rng, stretch=(1.6, 0.7))
    f = kit.forces(model, "elastic", x)
    scale = np.abs(f).max()
    assert scale > 0.1
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-12 * scale * len(f))
    torque = np.cross(x - x.mean(axis=0), f).sum(axis=0)
    np.testing.assert_allclose(torque, 0.0, atol=1e-12 * scale * len(f))


@pytest.mark.parametrize("c", [0.0, 0.3])
def test_rigidly_moved_reference_is_unstressed(kit, disc6, rng, c):
    model = kit.model(disc6, c=c)
    for _ in range(3):
        x = kit.rigid_motion(disc6.vertices, rng)
        np.testing.assert_allclose(kit.forces(model, "elastic", x), 0.0, atol=1e-12)
        assert abs(kit.energy(model, "elastic", x)[0]) < 1e-12


@pytest.mark.parametrize("c", [0.0, 0.3])
def test_energy_invariant_and_forces_covariant_under_rigid_motion(kit, disc6, rng, c):
    model = kit.model(disc6, c=c)
    x = kit.deformed(disc6, rng)
    rot = Rotation.random(random_state=7)
    moved = rot.apply(x) + np.array([0.3, -2.0, 1.1])
    e0, e1 = kit.energy(model, "elastic", x)[0], kit.energy(model, "elastic", moved)[0]
    assert e0 > 0.01
    assert e1 == pytest.approx(e0, rel=1e-12)
    f0, f1 = kit.forces(model, "elastic", x), kit.forces(model, "elastic", moved)
    np.testing.assert_allclose(f1, rot.apply(f0), atol=1e-12 * np.abs(f0).max())


@pytest.mark.parametrize("c", [0.0, 0.05, 0.5])
@pytest.mark.parametrize("l1, l2", [(1.5, 1.0), (1.5, 1 / np.sqrt(1.5)), (1.2, 1.2), (0.8, 1.3)])
def test_energy_of_homogeneous_stretch_matches_numpy(kit, disc6, c, l1, l2):
    model = kit.model(disc6, c=c)
    x = disc6.vertices * np.array([l1, 1.0, l2])  # stretch l1 along x, l2 along z
    expected = reference_area(disc6) * yeoh_density(l1, l2, c)
    assert kit.energy(model, "elastic", x)[0] == pytest.approx(expected, rel=1e-12)
    # A homogeneous state is in equilibrium in the interior: only boundary nodes feel a force.
    f = kit.forces(model, "elastic", x)
    interior = np.setdiff1d(np.arange(disc6.n_nodes), disc6.boundary_nodes)
    np.testing.assert_allclose(f[interior], 0.0, atol=1e-12 * np.abs(f).max())


def test_sheets_of_a_batch_are_independent(kit, disc4, rng):
    scenes = [Scene(c=0.0), Scene(c=0.4)]
    batch = Model(scenes, disc4, "cpu")
    xs = [kit.deformed(disc4, rng), kit.deformed(disc4, rng, stretch=(0.9, 1.4))]
    f_batch = kit.forces(batch, "elastic", np.concatenate(xs))
    e_batch = kit.energy(batch, "elastic", np.concatenate(xs))
    for b, (scene, x) in enumerate(zip(scenes, xs)):
        single = Model([scene], disc4, "cpu")
        np.testing.assert_array_equal(
            f_batch[b * disc4.n_nodes : (b + 1) * disc4.n_nodes], kit.forces(single, "elastic", x)
        )
        assert e_batch[b] == kit.energy(single, "elastic", x)[0]


@pytest.mark.parametrize("c", [0.0, 0.3])
def test_float32_matches_float64(kit, disc6, rng, c):
    x = kit.deformed(disc6, rng)
    f64 = kit.forces(kit.model(disc6, c=c), "elastic", x)
    f32 = kit.forces(kit.model(disc6, c=c, precision="float32"), "elastic", x)
    np.testing.assert_allclose(f32, f64, rtol=0, atol=1e-5 * np.abs(f64).max())
