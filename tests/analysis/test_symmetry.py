"""warpsheet/analysis/symmetry.py: the symmetry sectors of commuting mirrors (sparse and dense
bases agree), and the mirror image of a run file's state: node labels are mirrored with the
positions, so an in-plane shear changes sign at every node, and a mesh without the mirror is
refused."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import scipy.sparse as sp

import warpsheet as ws
from warpsheet.analysis.symmetry import fixed_subspace, isotypic_bases, mesh_mirror, mirror_image


def _run_file(path, reference, triangles, positions):
    with h5py.File(path, "w") as f:
        f["mesh/reference"], f["mesh/triangles"] = reference, triangles
        f["trajectory/positions"], f["checkpoint/positions"] = np.stack([reference, positions]), positions


def test_the_mesh_mirror_is_an_involution_onto_the_mirror_points():
    mesh = ws.disc(4)
    for axis in (0, 2):
        perm = mesh_mirror(mesh.vertices, mesh.triangles, axis)
        sign = np.ones(3)
        sign[axis] = -1.0
        np.testing.assert_allclose(mesh.vertices[perm], mesh.vertices * sign, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(perm[perm], np.arange(mesh.n_nodes))


def test_the_mirror_image_relabels_nodes_so_a_shear_changes_sign(tmp_path):
    mesh = ws.disc(4)
    reference, triangles = np.asarray(mesh.vertices), np.asarray(mesh.triangles)

    def sheared(gamma):  # in the sheet's plane (x across, z along the stretching axis): <x z> != 0
        return reference + gamma * np.outer(reference[:, 2], [1.0, 0.0, 0.0]) + [0.0, 0.3, 0.0]

    _run_file(tmp_path / "steady.h5", reference, triangles, sheared(0.2))
    out = mirror_image(tmp_path / "steady.h5", tmp_path / "mirrored.h5")
    with h5py.File(out) as f:
        # node i holds the mirror of its mirror node's position: the opposite shear at node i itself
        np.testing.assert_allclose(f["checkpoint/positions"][...], sheared(-0.2), rtol=0, atol=1e-12)
        np.testing.assert_allclose(f["trajectory/positions"][-1], sheared(-0.2), rtol=0, atol=1e-12)
        np.testing.assert_allclose(f["trajectory/positions"][0], reference, rtol=0, atol=1e-12)


def test_a_mesh_without_the_mirror_symmetry_is_refused(tmp_path):
    mesh = ws.disc(4)
    reference = np.asarray(mesh.vertices).copy()
    reference[5, 0] += 1e-3
    _run_file(tmp_path / "steady.h5", reference, np.asarray(mesh.triangles), reference)
    with pytest.raises(ValueError, match="not mirror-symmetric"):
        mirror_image(tmp_path / "steady.h5", tmp_path / "mirrored.h5")
    assert not (tmp_path / "mirrored.h5").exists()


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
