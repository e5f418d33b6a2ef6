"""Tests of the fast Stokeslet paths (warpsheet/core/stokeslet_sum.py, kernels/stokeslet.py
`build_blocked`, kernels/stokeslet_tiled.py) against the plain kernel.

The reference is the plain one-thread-per-target kernel with the far-pair shortcut
off (far_cut = 1e30) on one CPU thread. Every lever must reproduce it to round-off:
the SIMD blocks (with their near/far split and the block-sphere test), their
symmetric pair-triangle variant (G(d) = G(-d), lanes rotated through each other), the CUDA
tile and split kernels (run here on the CPU, with real multi-thread blocks through
Warp's CPU fibers), the far-pair shortcut and the two-thread target split.
"""

import numpy as np
import pytest
import warp as wp

import warpsheet as ws
from kernels import flow
from kernels._types import types_for
from warpsheet.core.model import Model
from warpsheet.core.stokeslet_sum import StokesletSum, block_order, padded_slots

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick

UNIAXIAL = np.diag([-0.5, -0.5, 1.0])
TOL = {"float64": 1e-13, "float32": 3e-5}
SCALAR = {"float64": wp.float64, "float32": wp.float32}


def velocities(summer, xs, fs, rates, in_plane=0, **kwargs) -> np.ndarray:
    """Node velocities of a batch of sheets: one StokesletSum path, then the background
    flow (as Model.node_velocity does); returns (B*N, 3) float64."""
    t = types_for(summer.scalar)
    x = wp.array(np.concatenate(xs), dtype=t.vec3, device="cpu")
    f = wp.array(np.concatenate(fs), dtype=t.vec3, device="cpu")
    v = wp.array(np.full((len(x), 3), np.nan), dtype=t.vec3, device="cpu")  # poisoned: every node must be written
    rate = wp.array(rates, dtype=summer.scalar, device="cpu")
    summer(x, f, v, **kwargs)
    wp.launch(
        flow.build(summer.scalar).add_background_flow,
        dim=(summer.n_sheets, summer.n_nodes),
        inputs=[x, t.mat33(*UNIAXIAL.flatten()), rate, in_plane, summer.n_nodes, v],
        device="cpu",
    )
    return v.numpy().astype(np.float64)


def folded_disc(mesh, rng) -> np.ndarray:
    """The disc folded in two about z, the halves 0.4 l_min apart: nodes far apart in the
    mesh (and in different SIMD blocks) end up closer than the near-pair radius."""
    x = mesh.vertices.copy()
    right = x[:, 0] > 0
    x[right, 0] *= -1.0
    x[right, 1] += 0.4 * mesh.l_min
    return x + 0.05 * mesh.l_min * rng.standard_normal(x.shape)


@pytest.fixture(scope="module")
def sheets():
    """Two sheets of the n = 5 disc (61 nodes, not a whole number of blocks): one
    deformed out of plane, one folded onto itself, with random forces."""
    rng = np.random.default_rng(7)
    mesh = ws.disc(5)
    a = mesh.vertices * [1.3, 1.0, 0.8]
    a[:, 1] = 0.3 * np.cos(1.7 * a[:, 0]) * np.sin(1.1 * a[:, 2])
    xs = [a + 0.2 * mesh.l_min * rng.standard_normal(a.shape), folded_disc(mesh, rng)]
    fs = [rng.standard_normal(a.shape) for _ in xs]
    return mesh, xs, fs


def summer_for(mesh, precision, n_sheets=2, threads=1, method="auto"):
    return StokesletSum(
        SCALAR[precision], n_sheets, mesh.vertices, 2.1842 / mesh.l_min, "cpu", cpu_threads=threads, method=method
    )


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("method", ["blocked", "pairs", "tiled", "split"])
def test_fast_paths_match_the_plain_kernel(cpu, sheets, precision, method):
    mesh, xs, fs = sheets
    reference = velocities(summer_for(mesh, precision, method="plain"), xs, fs, [0.3, 0.7], far_cut=1e30)
    fast = velocities(summer_for(mesh, precision, method=method), xs, fs, [0.3, 0.7])
    scale = np.abs(reference).max()
    np.testing.assert_allclose(fast, reference, rtol=0, atol=TOL[precision] * scale)
    # The shortcut-free version of the same path agrees too (every pair through the near branch).
    exact = velocities(summer_for(mesh, precision, method=method), xs, fs, [0.3, 0.7], far_cut=1e30)
    np.testing.assert_allclose(exact, reference, rtol=0, atol=TOL[precision] * scale)


def test_folded_sheet_has_near_pairs_from_distant_blocks(cpu, sheets):
    """The fold test is only a test if the blocks it stresses exist: pairs closer than the
    near radius whose nodes sit in different, non-adjacent SIMD blocks."""
    mesh, xs, _ = sheets
    lanes = 8
    slots = padded_slots(mesh.vertices, lanes)
    block_of = np.empty(mesh.n_nodes, dtype=int)
    block_of[slots[: mesh.n_nodes]] = np.arange(mesh.n_nodes) // lanes
    x = xs[1]
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    near = (d < 6.0 / (2.1842 / mesh.l_min)) & (d > 0)
    i, j = np.nonzero(near)
    far_in_reference = np.linalg.norm(mesh.vertices[i] - mesh.vertices[j], axis=1) > 4 * mesh.l_min
    assert far_in_reference.sum() > 20
    assert np.any(np.abs(block_of[i] - block_of[j])[far_in_reference] > 1)


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_in_plane_sheets_have_no_normal_velocity(cpu, sheets, precision):
    mesh, xs, fs = sheets
    flat = [np.column_stack([x[:, 0], np.zeros(len(x)), x[:, 2]]) for x in xs[:1]]
    reference = velocities(
        summer_for(mesh, precision, 1, method="plain"), flat, fs[:1], [0.5], in_plane=1, far_cut=1e30
    )
    fast = velocities(summer_for(mesh, precision, 1), flat, fs[:1], [0.5], in_plane=1)
    assert np.all(fast[:, 1] == 0.0)
    np.testing.assert_allclose(fast, reference, rtol=0, atol=TOL[precision] * np.abs(reference).max())


@pytest.mark.parametrize("method", ["plain", "blocked", "pairs"])
def test_two_cpu_threads_are_bit_identical_to_one(cpu, sheets, method):
    """plain, blocked: each target is summed by one launch thread whatever the split of targets
    over CPU threads. pairs: the pair triangle is always cut into the same two parts, summed
    into separate buffers and added in a fixed order, whether one thread runs both or two
    threads one each. So the split cannot change a bit; and nothing varies between runs."""
    mesh, xs, fs = sheets
    one = velocities(summer_for(mesh, "float64", threads=1, method=method), xs, fs, [0.3, 0.7])
    two = summer_for(mesh, "float64", threads=2, method=method)
    first, again = velocities(two, xs, fs, [0.3, 0.7]), velocities(two, xs, fs, [0.3, 0.7])
    assert np.array_equal(first, one)
    assert np.array_equal(again, first)


@pytest.mark.parametrize("threads", [4, 32])
def test_split_and_tiled_blocks_with_many_threads(cpu, sheets, monkeypatch, threads):
    """The CUDA kernels with real thread blocks (Warp's CPU fibers): the split path's lanes
    share each source loop and reduce with tile_sum; the tiled path stages 64-source tiles."""
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    mesh, xs, fs = sheets
    reference = velocities(summer_for(mesh, "float64", method="plain"), xs, fs, [0.3, 0.7], far_cut=1e30)
    split = summer_for(mesh, "float64", method="split")
    split.set_split_threads(threads)
    tol = TOL["float64"] * np.abs(reference).max()
    np.testing.assert_allclose(velocities(split, xs, fs, [0.3, 0.7]), reference, rtol=0, atol=tol)
    np.testing.assert_allclose(
        velocities(summer_for(mesh, "float64", method="tiled"), xs, fs, [0.3, 0.7]), reference, rtol=0, atol=tol
    )


def test_model_uses_the_pairs_path_and_matches_the_plain_one(cpu, sheets):
    """Model.node_velocity (what the integrators call) goes through the symmetric SIMD blocks on the CPU."""
    mesh, xs, fs = sheets
    model = Model([ws.Scene(ca=0.3, kb=1e-2), ws.Scene(ca=0.7, kb=1e-2)], mesh, "cpu")
    assert model.stokeslet_sum.method == "pairs"
    x = wp.array(np.concatenate(xs), dtype=model.types.vec3, device="cpu")
    f = wp.array(np.concatenate(fs), dtype=model.types.vec3, device="cpu")
    fast, plain = wp.zeros_like(x), wp.zeros_like(x)
    model.node_velocity(x, f, fast)
    model.node_velocity(x, f, plain, far_cut=1e30, method="plain")
    np.testing.assert_allclose(fast.numpy(), plain.numpy(), rtol=0, atol=1e-13 * np.abs(plain.numpy()).max())


def test_block_order_is_a_compact_permutation():
    points = ws.disc(12).vertices
    for size in (8, 64):
        order = block_order(points, size)
        assert np.array_equal(np.sort(order), np.arange(len(points)))
        slots = padded_slots(points, size)
        assert len(slots) % size == 0 and np.array_equal(slots[: len(points)], order)
        assert np.all(slots[len(points) :] == order[-1])  # pads repeat a real node of the last block

        # Compact: the mean block radius is well under that of blocks of the mesh's own order.
        def mean_radius(idx):
            groups = [idx[i : i + size] for i in range(0, len(idx), size)]
            return np.mean([np.linalg.norm(points[g] - points[g].mean(0), axis=1).max() for g in groups])

        assert mean_radius(order) < 0.7 * mean_radius(np.arange(len(points)))


def test_unknown_method_is_refused(cpu):
    with pytest.raises(ValueError, match="method"):
        StokesletSum(wp.float64, 1, ws.disc(2).vertices, 10.0, "cpu", method="fastest")


def test_pair_triangle_parts_cover_every_row_once_with_equal_work():
    from warpsheet.core.stokeslet_sum import balanced_rows

    for n_blocks, parts in [(106, 2), (13, 2), (50, 3), (1, 2)]:
        rows = balanced_rows(n_blocks, parts)
        assert len(rows) == parts
        assert np.array_equal(np.sort(np.concatenate(rows)), np.arange(n_blocks))
        work = [int(sum(n_blocks - r for r in part)) for part in rows]
        assert max(work) - min(work) <= n_blocks  # within one row of each other
