"""Tests of kernels/stokeslet.py: the regularized Stokeslet sum, through
`warpsheet.stokeslet_velocity` (target kernel) and `Model.node_velocity` (node kernel).

Reference: a direct NumPy evaluation of
    G_k(d) = erf(k r)/(8 pi r) (I + d d^T/r^2) + k exp(-k^2 r^2)/(4 pi^1.5) (I - d d^T/r^2),
    G_k(0) = k/(2 pi^1.5) I.
"""

import math

import numpy as np
import pytest
import warp as wp
from scipy.special import erf

import warpsheet as ws
from warpsheet.core.model import Model
from warpsheet.core.scene import Scene

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick

KAPPA = 2.1842 / 0.05  # the n = 20 disc


def numpy_g(d: np.ndarray, k: float) -> np.ndarray:
    """G_k for an array of separations d (..., 3) -> (..., 3, 3)."""
    r = np.linalg.norm(d, axis=-1)[..., None, None]
    eye = np.eye(3)
    safe_r = np.where(r > 0, r, 1.0)
    dd = d[..., :, None] * d[..., None, :] / safe_r**2
    g = erf(k * safe_r) / (8 * np.pi * safe_r) * (eye + dd) + k * np.exp(-((k * safe_r) ** 2)) / (4 * np.pi**1.5) * (
        eye - dd
    )
    return np.where(r > 0, g, k / (2 * np.pi**1.5) * eye)


def numpy_velocity(points, forces, k, targets) -> np.ndarray:
    return np.einsum("tnij,nj->ti", numpy_g(targets[:, None, :] - points[None, :, :], k), forces)


@pytest.fixture
def cloud(rng):
    """80 source points in a unit box with random forces; many pairs near, many far (k r > 6)."""
    return rng.uniform(-0.5, 0.5, (80, 3)), rng.normal(size=(80, 3))


def test_target_kernel_matches_numpy(cpu, cloud, rng):
    points, forces = cloud
    targets = np.concatenate([rng.uniform(-0.6, 0.6, (50, 3)), points[:5] + 1e-3 * rng.normal(size=(5, 3))])
    v = ws.stokeslet_velocity(points, forces, KAPPA, targets=targets, device=cpu)
    expected = numpy_velocity(points, forces, KAPPA, targets)
    np.testing.assert_allclose(v, expected, rtol=0, atol=1e-13 * np.abs(expected).max())


def test_coincident_points_use_the_self_term(cpu, cloud):
    points, forces = cloud
    v = ws.stokeslet_velocity(points, forces, KAPPA, device=cpu)  # targets = the points themselves
    expected = numpy_velocity(points, forces, KAPPA, points)
    np.testing.assert_allclose(v, expected, rtol=0, atol=1e-13 * np.abs(expected).max())
    single = ws.stokeslet_velocity(np.zeros((1, 3)), np.array([[0.3, -1.0, 2.0]]), KAPPA, device=cpu)
    np.testing.assert_allclose(single[0], KAPPA / (2 * math.pi**1.5) * np.array([0.3, -1.0, 2.0]), rtol=1e-14)


def test_self_term_is_the_limit_of_close_pairs(cpu):
    """G_k is continuous at r = 0: a target 1e-7/k away sees (almost) the self term."""
    force = np.array([[1.0, 0.5, -0.2]])
    at = ws.stokeslet_velocity(np.zeros((1, 3)), force, KAPPA, targets=np.zeros((1, 3)), device=cpu)
    near = ws.stokeslet_velocity(
        np.zeros((1, 3)), force, KAPPA, targets=np.array([[1e-7, 2e-7, -1e-7]]) / KAPPA, device=cpu
    )
    np.testing.assert_allclose(near, at, rtol=1e-12)


def test_far_pair_shortcut_is_exact(cpu, cloud):
    points, forces = cloud
    kr = KAPPA * np.linalg.norm(points[:, None] - points[None], axis=2)
    assert (kr > 6).mean() > 0.5  # most pairs take the shortcut
    cut = ws.stokeslet_velocity(points, forces, KAPPA, device=cpu)
    plain = ws.stokeslet_velocity(points, forces, KAPPA, device=cpu, far_cut=1e30)
    np.testing.assert_allclose(cut, plain, rtol=0, atol=1e-15 * np.abs(plain).max())
    cut32 = ws.stokeslet_velocity(points, forces, KAPPA, device=cpu, precision="float32")
    plain32 = ws.stokeslet_velocity(points, forces, KAPPA, device=cpu, precision="float32", far_cut=1e30)
    np.testing.assert_allclose(cut32, plain32, rtol=0, atol=1e-6 * np.abs(plain).max())


def test_float32_matches_float64(cpu, cloud):
    points, forces = cloud
    v64 = ws.stokeslet_velocity(points, forces, KAPPA, device=cpu)
    v32 = ws.stokeslet_velocity(points, forces, KAPPA, device=cpu, precision="float32")
    np.testing.assert_allclose(v32, v64, rtol=0, atol=1e-5 * np.abs(v64).max())


def test_kernel_is_symmetric_and_even(cpu, rng):
    """G_k(d) = G_k(d)^T = G_k(-d), read off the kernel column by column."""
    for d in [np.array([0.01, 0.02, -0.015]), rng.normal(size=3) * 0.3, np.array([0.0, 0.0, 2.0])]:
        cols = [
            ws.stokeslet_velocity(np.zeros((1, 3)), e[None], KAPPA, targets=d[None], device=cpu)[0] for e in np.eye(3)
        ]
        colsm = [
            ws.stokeslet_velocity(np.zeros((1, 3)), e[None], KAPPA, targets=-d[None], device=cpu)[0] for e in np.eye(3)
        ]
        g, gm = np.array(cols).T, np.array(colsm).T
        np.testing.assert_allclose(g, g.T, rtol=0, atol=1e-15 * np.abs(g).max())
        np.testing.assert_allclose(g, gm, rtol=0, atol=1e-15 * np.abs(g).max())
        np.testing.assert_allclose(g, numpy_g(d, KAPPA), rtol=1e-13)


def test_mobility_matrix_is_positive_definite(cpu, cloud):
    """The grand mobility matrix is symmetric positive definite (the dissipation
    sum_i F_i . v_i of any force set is positive): G_k is the divergence-free flow of a
    blob whose Fourier transform, (1 + q^2/4k^2) exp(-q^2/4k^2), is positive."""
    points, _ = cloud
    n = len(points)
    mobility = np.zeros((3 * n, 3 * n))
    for col in range(3 * n):
        unit = np.zeros((n, 3))
        unit.flat[col] = 1.0
        mobility[:, col] = ws.stokeslet_velocity(points, unit, KAPPA, device=cpu).ravel()
    np.testing.assert_allclose(mobility, mobility.T, rtol=0, atol=1e-14 * np.abs(mobility).max())
    assert np.linalg.eigvalsh(mobility).min() > 0


@pytest.mark.parametrize("precision, tol", [("float64", 1e-13), ("float32", 1e-5)])
def test_node_kernel_matches_numpy(cpu, disc4, rng, precision, tol):
    """Model.node_velocity: background flow plus the Stokeslet sum of the nodal forces,
    self term included, for every sheet of a batch (sheets do not see each other)."""
    scenes = [Scene(ca=0.3, kb=1e-2, precision=precision), Scene(ca=0.7, kb=1e-2, precision=precision)]
    model = Model(scenes, disc4, cpu)
    xs = [disc4.vertices + 0.05 * rng.normal(size=disc4.vertices.shape) for _ in scenes]
    fs = [rng.normal(size=disc4.vertices.shape) for _ in scenes]
    x = wp.array(np.concatenate(xs), dtype=model.types.vec3, device=cpu)
    f = wp.array(np.concatenate(fs), dtype=model.types.vec3, device=cpu)
    uniaxial = np.diag([-0.5, -0.5, 1.0])
    for far_cut in (None, 1e30):
        v = wp.zeros_like(x)
        model.node_velocity(x, f, v, far_cut=far_cut)
        v = v.numpy().astype(np.float64).reshape(2, disc4.n_nodes, 3)
        for b, scene in enumerate(scenes):
            expected = numpy_velocity(xs[b], fs[b], model.kappa, xs[b]) + scene.ca * xs[b] @ uniaxial.T
            np.testing.assert_allclose(v[b], expected, rtol=0, atol=tol * np.abs(expected).max())
    assert model.kappa == pytest.approx(2.1842 / disc4.l_min)


def test_stokeslet_velocity_refuses_bad_input(cpu):
    with pytest.raises(ValueError, match="kappa"):
        ws.stokeslet_velocity(np.zeros((2, 3)), np.zeros((2, 3)), kappa=0.0, device=cpu)
    with pytest.raises(ValueError, match="points and forces"):
        ws.stokeslet_velocity(np.zeros((2, 3)), np.zeros((3, 3)), kappa=1.0, device=cpu)


# -- the reusable operator -------------------------------------------------------------------


@pytest.mark.parametrize("precision, tol", [("float64", 1e-13), ("float32", 3e-5)])
def test_the_operator_gives_stokeslet_velocity_and_numpy(cpu, cloud, rng, precision, tol):
    """Built once, called many times: at its reference the numbers of `stokeslet_velocity`
    exactly, at other points those to round-off, and the NumPy sum either way."""
    points, forces = cloud
    op = ws.StokesletOperator(len(points), KAPPA, device=cpu, precision=precision)
    first = op(points, forces)  # the first call's points order the blocks
    np.testing.assert_array_equal(first, ws.stokeslet_velocity(points, forces, KAPPA, device=cpu, precision=precision))
    expected = numpy_velocity(points, forces, KAPPA, points)
    np.testing.assert_allclose(first, expected, rtol=0, atol=tol * np.abs(expected).max())
    moved, pushed = points + 0.05 * rng.normal(size=points.shape), rng.normal(size=forces.shape)
    second = op(moved, pushed)
    expected = numpy_velocity(moved, pushed, KAPPA, moved)
    np.testing.assert_allclose(second, expected, rtol=0, atol=tol * np.abs(expected).max())
    np.testing.assert_allclose(
        second,
        ws.stokeslet_velocity(moved, pushed, KAPPA, device=cpu, precision=precision),
        rtol=0,
        atol=tol * np.abs(expected).max(),
    )
    # Each call's result is its own array; the kept buffers carry nothing over.
    np.testing.assert_array_equal(op(points, forces), first)
    assert first.dtype == np.float64 and not np.shares_memory(first, second)


def test_the_operator_builds_the_fast_path_once(cpu, monkeypatch):
    """A disc of 545 nodes: every CPU core on the pair-symmetric path, as the engine runs."""
    from warpsheet.core import velocity

    built = []
    real = velocity.StokesletSum
    monkeypatch.setattr(velocity, "StokesletSum", lambda *a, **k: built.append(1) or real(*a, **k))
    mesh = ws.disc(16)
    kappa = 2.1842 / mesh.l_min
    op = ws.StokesletOperator(mesh.n_nodes, kappa, device=cpu, reference=mesh.vertices)
    assert len(built) == 1 and op.cpu_threads == velocity.default_cpu_threads()
    rng = np.random.default_rng(3)
    for _ in range(3):
        x = mesh.vertices + 0.1 * mesh.l_min * rng.normal(size=mesh.vertices.shape)
        f = rng.normal(size=x.shape)
        expected = numpy_velocity(x, f, kappa, x)
        np.testing.assert_allclose(op(x, f), expected, rtol=0, atol=1e-13 * np.abs(expected).max())
    assert len(built) == 1
    np.testing.assert_array_equal(op(mesh.vertices, f), ws.stokeslet_velocity(mesh.vertices, f, kappa, device=cpu))


def test_the_operator_refuses_bad_input(cpu):
    with pytest.raises(ValueError, match="kappa"):
        ws.StokesletOperator(4, 0.0, device=cpu)
    with pytest.raises(ValueError, match="n_nodes"):
        ws.StokesletOperator(0, 1.0, device=cpu)
    op = ws.StokesletOperator(2, 1.0, device=cpu)
    with pytest.raises(ValueError, match=r"forces must be an \(2, 3\) array"):
        op(np.zeros((2, 3)), np.zeros((3, 3)))
    assert "stokeslet_velocity" in ws.StokesletOperator.__doc__
