"""The disc families (diamond, hex, delaunay), in-plane rotation, mesh quality, the kappa
rules, the material-rotation observable and the extrapolation fit."""

import math

import numpy as np
import pytest

import warpsheet as ws
from warpsheet.analysis.convergence import richardson
from warpsheet.core.mesh import MeshError, in_plane_rotation
from warpsheet.core.observables import material_rotation
from warpsheet.core.scene import MeshSpec, Scene, SceneError

pytestmark = pytest.mark.quick


def mirror_maps_onto_itself(mesh, axis: int) -> bool:
    """True when x -> -x (axis 0) or z -> -z (axis 2) maps nodes and triangles onto themselves."""
    v = mesh.vertices - mesh.vertices.mean(axis=0)
    key = {tuple(np.round(p, 9) + 0.0): i for i, p in enumerate(v)}
    sign = np.ones(3)
    sign[axis] = -1
    perm = [key.get(tuple(np.round(p * sign, 9) + 0.0), -1) for p in v]
    if min(perm) < 0:
        return False
    perm = np.array(perm)
    return {tuple(sorted(t)) for t in perm[mesh.triangles].tolist()} == {
        tuple(sorted(t)) for t in mesh.triangles.tolist()
    }


@pytest.mark.parametrize("n", [10, 14, 20])
@pytest.mark.parametrize("family", ["hex", "delaunay"])
def test_families_match_the_diamond_disc_in_resolution(family, n):
    diamond = ws.disc(n)
    mesh = ws.build_disc(family, n)
    assert len(mesh.boundary_nodes) == len(diamond.boundary_nodes) == 4 * n
    if family == "delaunay":
        assert mesh.n_nodes == diamond.n_nodes
    else:
        assert abs(mesh.n_nodes - diamond.n_nodes) <= 0.03 * diamond.n_nodes
    radius = np.linalg.norm(mesh.vertices, axis=1)
    np.testing.assert_allclose(radius[mesh.boundary_nodes], 1.0, rtol=1e-14)
    assert radius.max() <= 1.0 + 1e-14
    assert np.all(mesh.signed_areas(mesh.vertices) > 0)
    # A disc: Euler characteristic 1, one boundary loop of 4n edges.
    e = np.sort(
        np.concatenate([mesh.triangles[:, [0, 1]], mesh.triangles[:, [1, 2]], mesh.triangles[:, [2, 0]]]), axis=1
    )
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert int((counts == 1).sum()) == 4 * n and counts.max() == 2
    assert mesh.n_nodes - len(counts) + mesh.n_triangles == 1
    q = mesh.quality
    assert q["min_angle"] > 20.0 and q["max_angle"] < 130.0  # quality meshes: no slivers


def test_hex_disc_is_equilateral_inside_and_keeps_both_mirrors():
    mesh = ws.build_disc("hex", 20)
    assert mirror_maps_onto_itself(mesh, 0) and mirror_maps_onto_itself(mesh, 2)
    # Away from the rim every edge has the lattice spacing.
    mid = 0.5 * (mesh.vertices[mesh.edges[:, 0]] + mesh.vertices[mesh.edges[:, 1]])
    inner = np.linalg.norm(mid, axis=1) < 0.6
    lengths = mesh.edge_lengths[inner]
    np.testing.assert_allclose(lengths, lengths[0], rtol=1e-12)


def test_delaunay_disc_is_reproducible_by_seed_and_has_no_mirror():
    a, b, c = (
        ws.build_disc("delaunay", 8, seed=1),
        ws.build_disc("delaunay", 8, seed=1),
        ws.build_disc("delaunay", 8, seed=2),
    )
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.triangles, b.triangles)
    assert not np.allclose(a.vertices, c.vertices)
    assert not mirror_maps_onto_itself(a, 0) and not mirror_maps_onto_itself(a, 2)


def test_diamond_disc_keeps_its_mirrors_at_45_degrees_and_loses_them_at_15():
    assert mirror_maps_onto_itself(ws.build_disc("diamond", 6, angle=45.0), 0)
    assert mirror_maps_onto_itself(ws.build_disc("diamond", 6, angle=45.0), 2)
    assert not mirror_maps_onto_itself(ws.build_disc("diamond", 6, angle=15.0), 0)


def test_rotation_turns_the_nodes_and_records_it():
    base, turned = ws.disc(6), ws.build_disc("diamond", 6, angle=30.0)
    np.testing.assert_allclose(turned.vertices, base.vertices @ in_plane_rotation(30.0).T, atol=1e-15)
    np.testing.assert_allclose(turned.rotation, in_plane_rotation(30.0))
    assert np.array_equal(turned.triangles, base.triangles)
    np.testing.assert_allclose(np.sort(turned.edge_lengths), np.sort(base.edge_lengths), rtol=1e-13)
    # x towards z: the node at (1, 0, 0) goes to (cos 30, 0, sin 30).
    i = int(np.argmax(base.vertices[:, 0]))
    np.testing.assert_allclose(turned.vertices[i], [math.cos(math.pi / 6), 0.0, math.sin(math.pi / 6)], atol=1e-15)


def test_spacing_is_the_diamond_discs_l_min_and_steadier_than_l_min():
    for n in (5, 12, 20):
        mesh = ws.disc(n)
        assert mesh.spacing == pytest.approx(1.0 / n, rel=1e-13)
        assert mesh.regularisation_length("spacing") == pytest.approx(mesh.regularisation_length("l_min"), rel=1e-13)
    # On an unstructured mesh l_min follows one short edge; the spacing stays near 1/n.
    spread = [ws.build_disc("delaunay", 14, seed=s) for s in (1, 2, 3)]
    assert max(abs(m.spacing * 14 - 1) for m in spread) < 0.05
    assert min(m.l_min for m in spread) < 0.7 / 14
    with pytest.raises(MeshError, match="kappa_rule"):
        ws.disc(4).regularisation_length("median")


def test_kappa_rule_sets_the_regularisation_from_the_mesh():
    mesh = ws.build_disc("delaunay", 10, seed=1)
    assert Scene(kappa_rule="l_min").kappa_for(mesh) == pytest.approx(2.1842 / mesh.l_min)
    assert Scene(kappa_rule="spacing").kappa_for(mesh) == pytest.approx(2.1842 / mesh.spacing)
    with pytest.raises(SceneError, match="scene.kappa_rule"):
        Scene(kappa_rule="median")


def test_mesh_table_fields_are_checked_and_round_trip():
    scene = Scene(mesh=MeshSpec(n=12, family="delaunay", angle=15.0, seed=3))
    again = Scene.from_dict(Scene.parse_toml_text(scene.to_toml()))
    assert again.mesh == scene.mesh
    assert "family" not in Scene().to_toml()  # defaults are not written: older scene files read the same
    with pytest.raises(SceneError, match="scene.mesh.family"):
        MeshSpec(family="square")
    with pytest.raises(SceneError, match="scene.mesh.angle"):
        MeshSpec(angle=float("nan"))
    with pytest.raises(SceneError, match="scene.mesh.seed"):
        MeshSpec(seed=-1)
    with pytest.raises(SceneError, match="unknown key"):
        Scene.from_dict({"mesh": {"n": 4, "spin": 1}})
    with pytest.raises(SceneError, match="a mesh file takes only angle"):
        MeshSpec(file="disc.obj", family="hex")


def test_material_rotation_sees_the_lattice_not_the_stretch():
    ref = ws.disc(6).vertices
    stretch = np.diag([0.6, 1.0, 1.8])  # a compact sheet stretched along z
    for angle in (-20.0, 0.0, 12.5):
        x = (ref @ in_plane_rotation(angle).T) @ stretch.T + [0.3, 0.0, -0.1]
        assert material_rotation(ref, x) == pytest.approx(angle, abs=1e-10)


def test_richardson_recovers_a_known_limit_and_order():
    h = 1.0 / np.array([10, 14, 20, 28, 40])
    fit = richardson(h, 0.38 + 0.5 * h**1.5)
    assert fit["ca0"] == pytest.approx(0.38, abs=1e-10) and fit["p"] == pytest.approx(1.5, abs=1e-8)
    noisy = 0.38 + 0.5 * h**1.5 + 1e-4 * np.array([1, -1, 1, -1, 1])
    assert richardson(h, noisy)["ca0_err"] > 1e-5  # noise shows in the uncertainty


def test_a_limit_is_fitted_only_to_a_monotone_sequence_of_three_or_more_meshes():
    from warpsheet.analysis.convergence import monotone_limit

    ns = (10, 14, 20, 28)
    fit = monotone_limit({n: 0.39 - 0.2 / n for n in ns}, 10)
    assert fit["ca0"] == pytest.approx(0.39, abs=1e-6) and fit["p"] == pytest.approx(1.0, abs=1e-3)
    assert monotone_limit({n: 0.39 - 0.2 / n for n in ns}, 20) is None  # too few meshes from n = 20 on
    assert monotone_limit({14: 0.401, 20: 0.4004, 28: 0.3988, 40: 0.3968}, 14) is None  # the changes grow: p < 0.2
    assert monotone_limit({10: 0.38, 14: 0.383, 20: 0.381}, 10) is None  # turns
    # Flat within noise: whatever limit fits, its uncertainty is larger than the data's range.
    assert monotone_limit({14: 0.3915, 20: 0.3905, 28: 0.39039, 40: 0.39038, 56: 0.3897}, 14) is None


def test_rising_and_falling_sequences_bracket_their_limit():
    from warpsheet.analysis.convergence import bracket

    ns = (10, 14, 20, 28, 40)
    sequences = {
        "below": {n: 0.39 - 0.2 / n for n in ns},
        "above": {n: 0.39 + 0.1 / n**0.7 for n in ns},
        "far above": {n: 0.39 + 0.5 / n for n in ns},
        "turns": {10: 0.38, 14: 0.395, 20: 0.392, 28: 0.3905},  # falls over its last three: used
        "short": {10: 0.30, 14: 0.31},
        "wobbles": {20: 0.389, 28: 0.3895, 40: 0.3893},
    }
    b = bracket(sequences)
    assert b["lower"] == (pytest.approx(0.39 - 0.2 / 40), "below", 40)
    assert b["upper"] == (pytest.approx(0.3905), "turns", 28)
    assert b["consistent"] and sorted(b["unused"]) == ["short", "wobbles"]
    assert b["lower"][0] < 0.39 < b["upper"][0]
    crossed = bracket({"a": {n: 0.40 - 0.1 / n for n in ns}, "b": {n: 0.38 + 0.1 / n for n in ns}})
    assert not crossed["consistent"]  # a limit cannot lie above 0.3975 and below 0.3825 at once


def test_principal_stretches_of_affine_and_rigid_maps():
    from warpsheet.core.observables import principal_stretches

    sheet = ws.disc(6)
    x = sheet.vertices * np.array([3.0, 1.0, 0.5])  # stretch 3 along x, 0.5 along z
    stretches = principal_stretches(sheet.vertices, sheet.triangles, x)
    np.testing.assert_allclose(stretches, np.tile([3.0, 0.5], (sheet.n_triangles, 1)), rtol=1e-12)
    turn = np.radians(37.0)
    rot = np.array([[np.cos(turn), 0.0, -np.sin(turn)], [0.0, 1.0, 0.0], [np.sin(turn), 0.0, np.cos(turn)]])
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(0.4), -np.sin(0.4)], [0.0, np.sin(0.4), np.cos(0.4)]])
    moved = sheet.vertices @ (tilt @ rot).T + np.array([0.2, -1.0, 5.0])  # any rigid motion, out of plane too
    np.testing.assert_allclose(principal_stretches(sheet.vertices, sheet.triangles, moved), 1.0, rtol=1e-12)
