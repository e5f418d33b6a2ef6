"""The mirror image of a run file's state (warpsheet.analysis.symmetry.mirror_image): node
labels are mirrored with the positions, so an in-plane shear changes sign at every node, and a
mesh without the mirror is refused."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

import warpsheet as ws
from warpsheet.analysis.symmetry import mesh_mirror, mirror_image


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
