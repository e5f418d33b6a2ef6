"""Tests of kernels/repulsion.py: truncated Lennard-Jones and WCA (scene.repulsion) between
nodes more than `exclusion_rings` edges apart, found through a hash grid or every pair.

The test state is the disc folded over onto itself (a U-shaped fold with a gap
smaller than sigma), so that many non-excluded node pairs are within range while
pairs across the hinge are excluded. The kernel is checked against a brute-force
NumPy sum over all pairs, with the exclusion computed here from graph distances.
"""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import shortest_path
from scipy.spatial.transform import Rotation

from warpsheet.core.model import Model
from warpsheet.core.scene import Scene

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick

SIGMA = 0.3
GAP = 0.2
PHI0 = 1e-3


def folded(mesh, rng, gap=GAP, noise=0.01) -> np.ndarray:
    """The disc folded about the line x = -0.1: a half-cylinder hinge of diameter `gap`,
    the far part lying flat at height `gap`, plus random node noise."""
    x = mesh.vertices.copy()
    r = gap / 2
    s = x[:, 0] + 0.1  # arc length past the fold line
    arc, top = (s > 0) & (s < np.pi * r), s >= np.pi * r
    x[arc, 0] = -0.1 + r * np.sin(s[arc] / r)
    x[arc, 1] = r - r * np.cos(s[arc] / r)
    x[top, 0] = -0.1 - (s[top] - np.pi * r)
    x[top, 1] = gap
    return x + noise * rng.standard_normal(x.shape)


def graph_distance(mesh) -> np.ndarray:
    e = mesh.edges
    graph = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(mesh.n_nodes,) * 2)
    return shortest_path(graph, directed=False, unweighted=True)


def numpy_lj(x, hops, rings, sigma, phi0):
    """Energy and forces of the truncated LJ over all pairs more than `rings` hops apart."""
    d = x[:, None, :] - x[None, :, :]
    r = np.linalg.norm(d, axis=2)
    active = (hops > rings) & (r < sigma)
    rr = np.where(active, r, 1.0)
    s6 = (sigma / rr) ** 6
    energy = 0.5 * np.sum(np.where(active, 4 * phi0 * (s6 * s6 - s6), 0.0))
    f_over_r = np.where(active, 24 * phi0 * (2 * s6 * s6 - s6) / rr**2, 0.0)
    return energy, np.einsum("ij,ijk->ik", f_over_r, d), int(active.sum() // 2)


def numpy_wca(x, hops, rings, sigma, phi0):
    """Energy and forces of WCA, phi0 ((s/r)^6 - 1)^2 within s, over all pairs more than `rings` hops apart."""
    d = x[:, None, :] - x[None, :, :]
    r = np.linalg.norm(d, axis=2)
    active = (hops > rings) & (r < sigma)
    rr = np.where(active, r, 1.0)
    q = (sigma / rr) ** 6
    energy = 0.5 * np.sum(np.where(active, phi0 * (q - 1) ** 2, 0.0))
    f_over_r = np.where(active, 12 * phi0 * q * (q - 1) / rr**2, 0.0)
    return energy, np.einsum("ij,ijk->ik", f_over_r, d), int(active.sum() // 2)


NUMPY_LAWS = {"lj": numpy_lj, "wca": numpy_wca}


def repelling(kit, mesh, rings=3, **fields):
    return kit.model(mesh, kb=1e-3, phi0=fields.pop("phi0", PHI0), sigma=SIGMA, exclusion_rings=rings, **fields)


@pytest.fixture(scope="module")
def hops(disc6):
    return graph_distance(disc6)


@pytest.mark.parametrize("law", list(NUMPY_LAWS))
@pytest.mark.parametrize("search", ["repulsion", "repulsion-all-pairs"])
@pytest.mark.parametrize("rings", [0, 1, 3])
def test_energy_and_forces_match_brute_force_numpy(kit, disc6, rng, hops, rings, search, law):
    """Both candidate searches (hash grid; every pair, as on CUDA for small sheets), both laws."""
    model = repelling(kit, disc6, rings=rings, repulsion=law)
    x = folded(disc6, rng)
    energy, forces, pairs = NUMPY_LAWS[law](x, hops, rings, SIGMA, PHI0)
    assert pairs >= 20  # the fold really brings non-excluded nodes within range
    assert kit.energy(model, "repulsion", x)[0] == pytest.approx(energy, rel=1e-12)
    np.testing.assert_allclose(kit.forces(model, search, x), forces, rtol=0, atol=1e-12 * np.abs(forces).max())


def test_exclusion_removes_pairs_across_the_hinge(kit, disc6, rng, hops):
    x = folded(disc6, rng)
    _, _, with_exclusion = numpy_lj(x, hops, 3, SIGMA, PHI0)
    _, _, without = numpy_lj(x, hops, 0, SIGMA, PHI0)
    assert without > with_exclusion  # neighbours near the hinge are within sigma but do not repel
    e3 = kit.energy(repelling(kit, disc6, rings=3), "repulsion", x)[0]
    e0 = kit.energy(repelling(kit, disc6, rings=0), "repulsion", x)[0]
    assert e0 > e3 > 0


@pytest.mark.parametrize("law", list(NUMPY_LAWS))
def test_force_is_minus_energy_gradient(kit, disc6, rng, law):
    model = repelling(kit, disc6, repulsion=law)
    x = folded(disc6, rng)
    r = np.linalg.norm(x[:, None] - x[None], axis=2)
    assert np.abs(r - SIGMA).min() > 1e-4  # no pair sits on the cut-off, where the force jumps
    f = kit.forces(model, "repulsion", x)
    grad = kit.fd_gradient(lambda y: kit.energy(model, "repulsion", y)[0], x, eps=1e-7)
    assert np.abs(f).max() > 1e-3
    np.testing.assert_allclose(f, -grad, rtol=0, atol=1e-6 * np.abs(f).max())


def test_no_net_force_or_torque(kit, disc6, rng):
    x = folded(disc6, rng)
    f = kit.forces(repelling(kit, disc6), "repulsion", x)
    scale = np.abs(f).max()
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-12 * scale * len(f))
    np.testing.assert_allclose(np.cross(x - x.mean(axis=0), f).sum(axis=0), 0.0, atol=1e-12 * scale * len(f))


def test_energy_invariant_and_forces_covariant_under_rigid_motion(kit, disc6, rng):
    model = repelling(kit, disc6)
    x = folded(disc6, rng)
    rot = Rotation.random(random_state=5)
    moved = rot.apply(x) + np.array([3.3, -7.1, 0.4])  # also moves the sheet across hash-grid cells
    e0 = kit.energy(model, "repulsion", x)[0]
    assert kit.energy(model, "repulsion", moved)[0] == pytest.approx(e0, rel=1e-10)
    f0 = kit.forces(model, "repulsion", x)
    np.testing.assert_allclose(kit.forces(model, "repulsion", moved), rot.apply(f0), atol=1e-10 * np.abs(f0).max())


@pytest.mark.parametrize("search", ["repulsion", "repulsion-all-pairs"])
def test_sheets_of_a_batch_do_not_repel_each_other(kit, disc6, rng, search):
    """Two sheets of a batch at the very same place: each feels only itself."""
    scenes = [Scene(kb=1e-3, phi0=PHI0, sigma=SIGMA), Scene(kb=1e-3, phi0=PHI0 / 4, sigma=SIGMA)]
    batch = Model(scenes, disc6, "cpu")
    x = folded(disc6, rng)
    f_batch = kit.forces(batch, search, np.concatenate([x, x]))
    e_batch = kit.energy(batch, "repulsion", np.concatenate([x, x]))
    n = disc6.n_nodes
    for b, scene in enumerate(scenes):
        single = Model([scene], disc6, "cpu")
        np.testing.assert_array_equal(f_batch[b * n : (b + 1) * n], kit.forces(single, search, x))
        assert e_batch[b] == pytest.approx(kit.energy(single, "repulsion", x)[0], rel=1e-14)
    np.testing.assert_allclose(f_batch[n:], f_batch[:n] / 4, rtol=1e-14, atol=0)


@pytest.mark.parametrize("law", list(NUMPY_LAWS))
def test_float32_matches_float64(kit, disc6, rng, law):
    x = folded(disc6, rng)
    f64 = kit.forces(repelling(kit, disc6, repulsion=law), "repulsion", x)
    f32 = kit.forces(repelling(kit, disc6, precision="float32", repulsion=law), "repulsion", x)
    np.testing.assert_allclose(f32, f64, rtol=0, atol=1e-5 * np.abs(f64).max())


def test_wca_goes_to_zero_smoothly_at_sigma_and_lj_does_not(kit, disc6):
    """Two non-excluded nodes moved apart through r = sigma: the WCA force and energy fall
    continuously to 0; the truncated LJ force jumps from 24 phi0 / sigma."""

    def pair_at(model, r):
        x = disc6.vertices.copy()
        far = int(np.argmax(np.linalg.norm(x - x[0], axis=1)))  # the node farthest from node 0
        x[far] = x[0] + [0.0, r, 0.0]  # above node 0: every other node is farther than r
        return kit.forces(model, "repulsion", x)[far, 1], kit.energy(model, "repulsion", x)[0]

    wca, lj = repelling(kit, disc6, repulsion="wca"), repelling(kit, disc6)
    inside = [pair_at(wca, SIGMA * (1 - h)) for h in (1e-2, 1e-3, 1e-4)]
    assert all(f > 0 and e > 0 for f, e in inside)
    forces = [f for f, _ in inside]
    assert forces[0] > 5 * forces[1] > 25 * forces[2]  # linear in sigma - r
    assert pair_at(wca, SIGMA * (1 + 1e-4)) == (0.0, 0.0)
    assert pair_at(lj, SIGMA * (1 - 1e-6))[0] == pytest.approx(24 * PHI0 / SIGMA, rel=1e-4)


def test_the_law_is_the_scenes_and_named_in_describe(kit, disc6, rng, hops):
    """scene.repulsion picks the law: WCA forces are not LJ's, and describe() says which."""
    x = folded(disc6, rng)
    wca, lj = repelling(kit, disc6, repulsion="wca"), repelling(kit, disc6)
    assert "repulsion (WCA, 3-ring exclusion" in wca.describe()
    assert "repulsion (truncated LJ, 3-ring exclusion" in lj.describe()
    f_wca, f_lj = kit.forces(wca, "repulsion", x), kit.forces(lj, "repulsion", x)
    assert np.abs(f_wca - f_lj).max() > 0.1 * np.abs(f_lj).max()
    with pytest.raises(ValueError, match="a batch shares repulsion"):
        Model([Scene(kb=1e-3), Scene(kb=1e-3, repulsion="wca")], disc6, "cpu")


def test_scene_repulsion_is_checked_and_written_only_when_not_the_default():
    from warpsheet.core.scene import SceneError

    with pytest.raises(SceneError, match=r"scene\.repulsion = 'morse': must be lj or wca"):
        Scene(repulsion="morse")
    assert "repulsion" not in Scene().to_toml()  # scenes written before the field read the same
    wca = Scene(kb=1e-3, repulsion="wca")
    assert 'repulsion = "wca"' in wca.to_toml()
    assert Scene.from_dict(Scene.parse_toml_text(wca.to_toml())) == wca
