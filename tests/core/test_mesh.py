"""Tests of warpsheet/core/mesh.py: the reference disc, its connectivity, trimesh round
trips, and the loader's refusal of sheets that cannot be simulated."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import warpsheet as ws
from warpsheet.core.mesh import MeshError, SheetMesh, from_arrays

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick


def interior_and_boundary_edges(mesh):
    t = mesh.triangles
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts == 2).sum()), int((counts == 1).sum())


def test_reference_disc_n20():
    mesh = ws.disc(20)
    assert (mesh.n_nodes, mesh.n_triangles, len(mesh.boundary_nodes)) == (841, 1600, 80)
    assert mesh.vertices.shape == (841, 3) and mesh.vertices.dtype == np.float64
    assert mesh.triangles.shape == (1600, 3) and np.issubdtype(mesh.triangles.dtype, np.integer)
    assert mesh.l_min == pytest.approx(0.05, rel=1e-12)
    assert np.all(mesh.vertices[:, 1] == 0.0)  # the x-z plane
    radius = np.linalg.norm(mesh.vertices, axis=1)
    np.testing.assert_allclose(radius[mesh.boundary_nodes], 1.0, rtol=1e-14)  # the rim is the unit circle
    assert radius.max() == pytest.approx(1.0, rel=1e-14)
    np.testing.assert_allclose(mesh.vertices.mean(axis=0), 0.0, atol=1e-15)
    interior, boundary = interior_and_boundary_edges(mesh)
    assert (interior, boundary) == (2360, 80)
    assert len(mesh.hinges) == interior
    assert mesh.n_nodes - (interior + boundary) + mesh.n_triangles == 1  # Euler characteristic of a disc


@pytest.mark.parametrize("n", [1, 2, 5, 7])
def test_disc_counts_follow_the_construction(n):
    mesh = ws.disc(n)
    assert mesh.n_nodes == 2 * n * n + 2 * n + 1
    assert mesh.n_triangles == 4 * n * n
    assert len(mesh.boundary_nodes) == 4 * n
    assert len(mesh.hinges) == interior_and_boundary_edges(mesh)[0]


def test_disc_is_consistently_oriented():
    mesh = ws.disc(8)
    assert np.all(mesh.signed_areas(mesh.vertices) > 0)
    # Consistent orientation: every directed edge is used by at most one triangle.
    t = mesh.triangles
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)
    # and the reference areas add up to the polygon inscribed in the unit circle, < pi
    _, area0 = mesh.reference_frames
    assert np.all(area0 > 0) and 0.95 * np.pi < area0.sum() < np.pi


@pytest.mark.parametrize("bad", [0, -3, 2.5, "20"])
def test_disc_refuses_bad_n(bad):
    with pytest.raises(MeshError, match="mesh.n"):
        ws.disc(bad)


@pytest.mark.parametrize("ext, precision", [("obj", 0.0), ("off", 0.0), ("ply", 1e-7)])
def test_trimesh_round_trip_keeps_the_nodes(tmp_path, ext, precision):
    """Export through trimesh and load back: the same nodes and triangles. OBJ and OFF are
    written with 17 digits (exact); binary PLY stores float32."""
    mesh = ws.disc(20)
    path = tmp_path / f"disc.{ext}"
    mesh.export(path)
    loaded = ws.load(path)
    assert np.array_equal(loaded.triangles, mesh.triangles)
    np.testing.assert_allclose(loaded.vertices, mesh.vertices, rtol=0, atol=precision + 1e-16)
    np.testing.assert_array_equal(loaded.rotation, np.eye(3))  # already in the x-z plane: translated only
    assert loaded.l_min == pytest.approx(mesh.l_min, rel=10 * precision + 1e-14)


def test_a_turned_disc_keeps_its_angle(tmp_path):
    turned = ws.build_disc("diamond", 10, angle=30.0)
    path = tmp_path / "turned.obj"
    turned.export(path)
    loaded = ws.load(path)
    np.testing.assert_allclose(loaded.vertices, turned.vertices, rtol=0, atol=1e-15)
    from warpsheet.core.observables import material_rotation

    assert material_rotation(ws.disc(10).vertices, loaded.vertices) == pytest.approx(30.0, abs=1e-12)


@pytest.mark.parametrize("plane", ["xy", "yz"])
def test_a_sheet_in_a_coordinate_plane_keeps_its_axes(plane):
    """(x, y) and (y, z) sheets come into x-z by a signed permutation: no round-off at all."""
    mesh = ws.disc(6)
    x, z = mesh.vertices[:, 0], mesh.vertices[:, 2]
    zero = np.zeros_like(x)
    given = np.stack([x, z, zero] if plane == "xy" else [zero, x, z], axis=1)
    loaded = from_arrays(given + [0.0, 0.0, 0.0], mesh.triangles)
    np.testing.assert_array_equal(loaded.vertices, mesh.vertices - mesh.vertices.mean(axis=0))


def test_tilted_sheet_is_moved_into_the_xz_plane_by_the_smallest_rotation():
    mesh = ws.disc(5)
    tilt = Rotation.from_rotvec([0.3, 0.0, -0.2])  # about an in-plane axis: no turn within the plane
    tilted = tilt.apply(mesh.vertices) + [1.0, 2.0, -3.0]
    loaded = from_arrays(tilted, mesh.triangles)
    assert np.all(loaded.vertices[:, 1] == 0.0)
    np.testing.assert_allclose(loaded.vertices, mesh.vertices, atol=1e-14)  # the tilt undone, nothing else
    np.testing.assert_allclose(loaded.rotation @ tilt.as_matrix(), np.eye(3), atol=1e-14)
    np.testing.assert_allclose(loaded.translation, tilted.mean(axis=0), atol=1e-14)
    # The rule does not depend on the order of the nodes (round-off in an SVD would).
    order = np.random.default_rng(1).permutation(mesh.n_nodes)
    inverse = np.argsort(order)
    reordered = from_arrays(tilted[order], inverse[mesh.triangles])
    np.testing.assert_allclose(reordered.vertices[inverse], loaded.vertices, atol=1e-14)
    assert np.all(loaded.signed_areas(loaded.vertices) > 0)


def square_strip():
    """Two unit squares side by side in the x-z plane (6 vertices, 4 triangles)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, 1], [1, 0, 1], [2, 0, 1]], dtype=float)
    t = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]])
    return v, t


def bad_meshes():
    disc = ws.disc(4)
    v, t = disc.vertices, disc.triangles
    bumped = v.copy()
    bumped[:, 1] = 0.1 * v[:, 0] ** 2
    # An extra triangle on an interior edge: that edge is then shared by three triangles.
    i, j = disc.hinges[0][:2]
    fin_v = np.vstack([v, [[0.13, 0.0, 0.07]]])
    fin_t = np.vstack([t, [[i, j, len(v)]]])
    sv, st = square_strip()
    degenerate_v = np.vstack([sv, [[3, 0, 1]]])  # (4, 5, 6) lie on the line z = 1
    degenerate_t = np.vstack([st, [[4, 5, 6]]])
    dup_v = np.vstack([v, v[t[0, 0]]])
    dup_t = t.copy()
    dup_t[0, 0] = len(v)
    two_v = np.vstack([v, v + [3.0, 0.0, 0.0]])
    two_t = np.vstack([t, t + len(v)])
    return {
        "not flat": (bumped, t),
        "not manifold": (fin_v, fin_t),
        "degenerate": (degenerate_v, degenerate_t),
        "duplicate vertices": (dup_v, dup_t),
        "2 separate pieces": (two_v, two_t),
    }


@pytest.mark.parametrize("problem", list(bad_meshes()))
def test_loader_refuses_bad_sheets(tmp_path, problem):
    vertices, triangles = bad_meshes()[problem]
    path = tmp_path / "bad.obj"
    SheetMesh(vertices, np.asarray(triangles)).export(path)
    with pytest.raises(MeshError, match=problem) as info:
        ws.load(path)
    assert "mesh.file" in str(info.value)


def test_loader_refuses_unused_vertices():
    # (trimesh drops unreferenced vertices when it writes a file, so check the arrays directly)
    disc = ws.disc(4)
    with pytest.raises(MeshError, match="belong to no triangle"):
        from_arrays(np.vstack([disc.vertices, [[5.0, 0.0, 5.0]]]), disc.triangles)


def test_loader_accepts_the_square_strip():
    v, t = square_strip()
    mesh = from_arrays(v, t)
    assert mesh.n_triangles == 4 and len(mesh.hinges) == 3


def test_loader_refuses_missing_and_unreadable_files(tmp_path):
    with pytest.raises(MeshError, match="no such file"):
        ws.load(tmp_path / "nothing.obj")
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"ply\nthis is not a mesh\n\x00\x01")
    with pytest.raises(MeshError, match="mesh.file"):
        ws.load(garbage)
