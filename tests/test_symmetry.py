"""Symmetry sectors (warpsheet/analysis/symmetry.py) of two commuting mirrors of a grid of
points with two components each: the mirror that flips x negates the x component."""

import numpy as np
import scipy.sparse as sp

from warpsheet.analysis.symmetry import fixed_subspace, isotypic_bases


def grid_mirrors(k: int = 5):
    """Signed permutations of a k x k grid's (x, z) components: x -> -x, z -> -z."""
    idx = np.arange(k * k).reshape(k, k)
    ops = []
    for axis, component in ((0, 0), (1, 1)):
        image = np.flip(idx, axis=axis).ravel()
        rows, cols, vals = [], [], []
        for i, j in enumerate(image):
            for c in (0, 1):
                rows.append(2 * i + c)
                cols.append(2 * j + c)
                vals.append(-1.0 if c == component else 1.0)
        ops.append(sp.csr_matrix((vals, (rows, cols)), shape=(2 * k * k, 2 * k * k)))
    return ops


def test_sparse_fixed_subspace_is_the_dense_one_and_orthonormal():
    ops = grid_mirrors()
    dim = ops[0].shape[0]
    basis = fixed_subspace(ops, dim)
    assert sp.issparse(basis)
    dense = isotypic_bases(ops, ["a", "b"], dim)["even"]
    np.testing.assert_allclose(basis.toarray(), dense, atol=1e-15)
    gram = (basis.T @ basis).toarray()
    np.testing.assert_allclose(gram, np.eye(basis.shape[1]), atol=1e-14)
    for op in ops:  # every column is a fixed point of every mirror
        np.testing.assert_allclose((op @ basis - basis).toarray(), 0.0, atol=1e-15)


def test_sectors_split_the_space_and_project_as_the_dense_projector():
    ops = grid_mirrors()
    dim = ops[0].shape[0]
    sectors = isotypic_bases(ops, ["a", "b"], dim, sparse=True)
    assert sum(b.shape[1] for b in sectors.values()) == dim
    z = np.random.default_rng(0).standard_normal(dim)
    eye = np.eye(dim)
    projector = 0.25 * (eye + ops[0].toarray()) @ (eye + ops[1].toarray())
    b = sectors["even"]
    np.testing.assert_allclose(b @ (b.T @ z), projector @ z, atol=1e-14)
