"""kernels/gather.py: each node's fixed-order sum of its elements' corner forces equals a
direct NumPy sum (np.add.at), for several sheets, in both precisions."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

import warpsheet as ws
from kernels import gather
from kernels._types import types_for


@pytest.mark.parametrize("overwrite", [0, 1])
@pytest.mark.parametrize("precision, tol", [(wp.float64, 1e-14), (wp.float32, 2e-6)])
def test_corner_sums_equal_a_numpy_scatter(precision, tol, overwrite):
    """Added to what f holds, or (overwrite) in place of it."""
    mesh = ws.disc(5)
    n_sheets, elements = 3, mesh.hinges
    rng = np.random.default_rng(7)
    corners = rng.standard_normal((n_sheets, elements.size, 3))
    start = rng.standard_normal((n_sheets, mesh.n_nodes, 3))
    expected = np.zeros_like(start) if overwrite else start.copy()
    for s in range(n_sheets):
        np.add.at(expected[s], elements.ravel(), corners[s])
    nodes = elements.ravel()
    order = np.argsort(nodes, kind="stable").astype(np.int32)
    offsets = np.concatenate([[0], np.cumsum(np.bincount(nodes, minlength=mesh.n_nodes))]).astype(np.int32)
    vec3 = types_for(precision).vec3
    f = wp.array(start.reshape(-1, 3), dtype=vec3, device="cpu")
    wp.launch(
        gather.build(precision).add_corner_sums,
        dim=(n_sheets, mesh.n_nodes),
        inputs=[
            wp.array(corners.reshape(-1, 3), dtype=vec3, device="cpu"),
            wp.array(offsets, dtype=wp.int32),
            wp.array(order, dtype=wp.int32),
            mesh.n_nodes,
            elements.size,
            overwrite,
            f,
        ],
        device="cpu",
    )
    got = f.numpy().reshape(n_sheets, mesh.n_nodes, 3)
    np.testing.assert_allclose(got, expected, rtol=0, atol=tol * np.abs(expected).max())
    # every node has corners here, so a gather that skipped any would move it
    assert np.all(np.diff(offsets) > 0)
