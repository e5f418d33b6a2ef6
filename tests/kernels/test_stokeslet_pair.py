"""Tests of kernels/stokeslet_pair.py, the pair formula every Stokeslet path shares,
against G_k written out here in NumPy from the design brief:

    G_k(d) = erf(k r)/(8 pi r) (I + d d^T/r^2) + k exp(-k^2 r^2)/(4 pi^1.5) (I - d d^T/r^2),
    G_k(0) = k/(2 pi^1.5) I.

Each summation path (plain, blocked, pairs, tiled, split) is checked pair by pair: a
batch of sheets, each with one forced node at the origin and unforced nodes around it
at distances from deep inside the regularisation to far past the far-pair cut, so the
velocity of every unforced node is one G_k(d) f and that of the forced node G_k(0) f.
"""

import numpy as np
import pytest
import warp as wp
from scipy.special import erf

from kernels import stokeslet_pair
from warpsheet.core.stokeslet_sum import METHODS, StokesletSum, padded_slots

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick

SCALAR = {"float64": wp.float64, "float32": wp.float32}
KAPPA = 2.1842 / 0.05  # the n = 20 disc's regularisation
# One pair, relative to |G f|: a few ulps of rounding (and erf) in either precision.
PAIR_TOL = {"float64": 2e-15, "float32": 1e-6}
NODES = 16  # two SIMD blocks: pairs within a block and across blocks


def numpy_g(d: np.ndarray, k: float) -> np.ndarray:
    """G_k(d) for each row of d, (M, 3, 3)."""
    r = np.linalg.norm(d, axis=1)
    safe = np.where(r > 0, r, 1.0)
    a = erf(k * safe) / (8 * np.pi * safe)
    b = k * np.exp(-((k * safe) ** 2)) / (4 * np.pi**1.5)
    dd = d[:, :, None] * d[:, None, :] / safe[:, None, None] ** 2
    g = (a + b)[:, None, None] * np.eye(3) + (a - b)[:, None, None] * dd
    g[r == 0] = k / (2 * np.pi**1.5) * np.eye(3)
    return g


def assert_pairs_close(v: np.ndarray, expected: np.ndarray, precision: str) -> None:
    err = np.linalg.norm(v - expected, axis=1) / np.linalg.norm(expected, axis=1)
    assert err.max() <= PAIR_TOL[precision], f"worst pair off by {err.max():.2e} relative"


@pytest.fixture(scope="module")
def star():
    """Sheets of NODES nodes: node `source` at the origin carries a force, the others sit at
    k r from 1e-3 to 30 (log-spaced over the batch, random directions) with zero force.
    The forced node is in the first block in even sheets, in the second in odd ones."""
    rng = np.random.default_rng(3)
    n_sheets = 24
    kr = np.geomspace(1e-3, 30.0, n_sheets * (NODES - 1))
    rng.shuffle(kr)
    dirs = rng.standard_normal((len(kr), 3))
    offsets = (dirs / np.linalg.norm(dirs, axis=1)[:, None]) * (kr / KAPPA)[:, None]
    x = np.zeros((n_sheets, NODES, 3))
    f = np.zeros((n_sheets, NODES, 3))
    sources = np.where(np.arange(n_sheets) % 2 == 0, 0, NODES - 1)
    others = offsets.reshape(n_sheets, NODES - 1, 3)
    for s, src in enumerate(sources):
        keep = np.arange(NODES) != src
        x[s, keep] = others[s]
        f[s, src] = rng.standard_normal(3)
    # Block order comes from the reference: on a line, nodes 0-7 form the first block, 8-15 the second.
    reference = np.column_stack([np.arange(NODES), np.zeros(NODES), np.zeros(NODES)]).astype(np.float64)
    assert sorted(padded_slots(reference, 8)[:8]) == list(range(8))
    return x, f, sources, reference


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("far_cut", [None, 1e30], ids=["cut", "nocut"])
@pytest.mark.parametrize("method", [m for m in METHODS if m != "auto"])
def test_every_path_sums_numpy_pairs(cpu, star, precision, far_cut, method):
    x, f, sources, reference = star
    n_sheets = len(x)
    scalar = SCALAR[precision]
    vec3 = wp.types.vector(3, scalar)
    summer = StokesletSum(scalar, n_sheets, reference, KAPPA, cpu, method=method)
    v = wp.array(np.full((n_sheets * NODES, 3), np.nan), dtype=vec3, device=cpu)
    summer(
        wp.array(x.reshape(-1, 3), dtype=vec3, device=cpu),
        wp.array(f.reshape(-1, 3), dtype=vec3, device=cpu),
        v,
        far_cut=far_cut,
    )
    v = v.numpy().astype(np.float64).reshape(n_sheets, NODES, 3)
    rows = np.arange(n_sheets)
    force = f[rows, sources]
    targets = np.ones((n_sheets, NODES), dtype=bool)
    targets[rows, sources] = False
    d = x[targets]  # source at the origin: d = x_target
    expected = np.einsum("mab,mb->ma", numpy_g(d, KAPPA), np.repeat(force, NODES - 1, axis=0))
    assert_pairs_close(v[targets], expected, precision)
    self_expected = KAPPA / (2 * np.pi**1.5) * force
    assert_pairs_close(v[rows, sources], self_expected, precision)


def coefficient_kernel(scalar):
    """Each shared function at squared distances r2: rows (a + b, (a - b)/r^2) of
    regularized_coefficients, the same from regularized_terms, and stokeslet_coefficients."""
    pair = stokeslet_pair.build(scalar)
    vec2 = pair.vec2

    @wp.kernel(enable_backward=False, module="unique")
    def coefficients(r2: wp.array(dtype=scalar), kappa: scalar, out: wp.array2d(dtype=vec2)):
        i = wp.tid()
        out[0, i] = pair.regularized_coefficients(r2[i], kappa)
        t = pair.regularized_terms(r2[i], kappa)
        out[1, i] = vec2(t[0], t[1] * t[2] * t[2])
        if r2[i] > scalar(0.0):
            out[2, i] = pair.stokeslet_coefficients(scalar(1.0) / wp.sqrt(r2[i]))

    return coefficients


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_coefficients_match_numpy(cpu, precision):
    """G_k(d) f = c0 f + c1 (d . f) d with (c0, c1) = (a + b, (a - b)/r^2), (k/(2 pi^1.5), 0)
    at r = 0; the plain Stokeslet's (1/(8 pi r), 1/(8 pi r^3)) is G_k's limit far away."""
    scalar = SCALAR[precision]
    r = np.concatenate([[0.0], np.geomspace(1e-3, 30.0, 200) / KAPPA])
    r = r.astype(np.float32 if precision == "float32" else np.float64).astype(np.float64)
    out = wp.zeros((3, len(r)), dtype=stokeslet_pair.build(scalar).vec2, device=cpu)
    wp.launch(
        coefficient_kernel(scalar),
        dim=len(r),
        inputs=[wp.array(r * r, dtype=scalar, device=cpu), scalar(KAPPA), out],
        device=cpu,
    )
    out = out.numpy().astype(np.float64)
    # Along x: G_yy = c0, G_xx = c0 + c1 r^2.
    g = numpy_g(np.column_stack([r, np.zeros_like(r), np.zeros_like(r)]), KAPPA)
    tol = PAIR_TOL[precision]
    far = KAPPA * r > 6.0
    for c, where in ((out[0], r >= 0), (out[1], r >= 0), (out[2], far)):
        np.testing.assert_allclose(c[where, 0], g[where, 1, 1], rtol=tol, atol=0)
        np.testing.assert_allclose(c[where, 0] + c[where, 1] * r[where] ** 2, g[where, 0, 0], rtol=tol, atol=0)
    assert out[0, 0, 1] == 0.0 and out[1, 0, 1] == 0.0  # the self term is isotropic
