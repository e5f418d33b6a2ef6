"""Helpers of the reproduction scripts that are not simulation: carrying a deformed sheet
from one mesh onto another (examples/reproduction/n20/gpu_ensemble.py), the rim contacts of
settled_chains.py, reading and thinning the GPU map ensembles' OUT.json files
(gpu_ensemble.py and examples/stability.py's map_finals), and the mirror image of a steady
state (stretched_selection_check.py)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

import warpsheet as ws

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "reproduction" / "n20" / "gpu_ensemble.py"


def load_script(name: str):
    """The module of examples/reproduction/n20/NAME.py."""
    spec = importlib.util.spec_from_file_location(name, SCRIPT.with_name(f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def script():
    return load_script("gpu_ensemble")


def test_mesh_n_inverts_the_node_count(script):
    for n in (4, 6, 20, 28, 40):
        assert script.mesh_n(ws.disc(n).n_nodes) == n
    with pytest.raises(SystemExit, match="no disc mesh"):
        script.mesh_n(842)


def test_carrying_onto_the_same_mesh_returns_the_positions(script):
    mesh = ws.disc(6)
    x = np.random.default_rng(1).standard_normal((mesh.n_nodes, 3))
    np.testing.assert_allclose(script.carried_positions(mesh, x, mesh), x, rtol=0, atol=1e-12)


def test_carrying_reproduces_an_affine_deformation_on_a_finer_mesh(script):
    """Barycentric weights sum to one, so an affine map of the reference is carried exactly,
    at interior nodes and at the rim nodes that lie outside the coarser polygon."""
    coarse, fine = ws.disc(4), ws.disc(7)
    rng = np.random.default_rng(2)
    matrix, shift = rng.standard_normal((3, 3)), rng.standard_normal(3)
    carried = script.carried_positions(coarse, coarse.vertices @ matrix.T + shift, fine)
    np.testing.assert_allclose(carried, fine.vertices @ matrix.T + shift, rtol=0, atol=1e-12)


def test_carrying_a_curved_sheet_converges_under_refinement(script):
    """A smooth bend z = 0.3 x^2 carried from coarser meshes onto n = 12: the error falls
    about fourfold per halving of the coarse spacing (linear interpolation, second order)."""
    fine = ws.disc(12)

    def bent(mesh):
        x = mesh.vertices.copy()
        x[:, 1] = 0.3 * x[:, 0] ** 2
        return x

    errors = [np.abs(script.carried_positions(ws.disc(n), bent(ws.disc(n)), fine) - bent(fine)).max() for n in (3, 6)]
    assert errors[1] < errors[0] / 3


@pytest.fixture(scope="module")
def settled():
    return load_script("settled_chains")


def test_contact_count_skips_the_excluded_neighbours(settled):
    """A disc folded flat onto itself along z = 0: every node of one half lies on a node of
    the other, 0.5 s apart. Those mirror pairs far apart in the mesh touch; mesh neighbours
    within the exclusion rings never count, however close."""
    mesh = ws.disc(6)
    sigma, rings = 0.06, 3
    x = mesh.vertices.copy()
    assert settled.touching_pairs(x, mesh, sigma, rings) == 0  # flat: only neighbours within s (spacing 1/6)
    folded = x.copy()
    upper = folded[:, 2] > 1e-9
    folded[upper, 2] *= -1.0  # mirror the upper half onto the lower one ...
    folded[upper, 1] = 0.5 * sigma  # ... half a range above it
    near = mesh.neighbours_within(rings)
    mirror = {i: int(np.argmin(np.linalg.norm(x - x[i] * [1, 1, -1], axis=1))) for i in np.flatnonzero(upper)}
    expected = sum(1 for i, j in mirror.items() if j != i and j not in set(near[i]))
    assert expected > 0
    assert settled.touching_pairs(folded, mesh, sigma, rings) == expected


def test_scatter_is_the_rms_about_numpys_least_squares_line(settled):
    rng = np.random.default_rng(5)
    t = np.arange(26.0)
    values = 0.78 + 2e-6 * t + 4e-5 * rng.standard_normal(26)
    line = np.polyval(np.polyfit(t, values, 1), t)
    assert settled.scatter(values) == pytest.approx(np.sqrt(np.mean((values - line) ** 2)), rel=1e-9)
    assert settled.scatter(0.5 + 1e-3 * t) == pytest.approx(0.0, abs=1e-12)


def test_cells_are_parsed_and_bad_ones_named(script):
    import argparse

    assert script.map_cell("0.1,5e-3") == (0.1, 0.005)
    for bad in ("0.1", "0.1,x", "0.1,-1e-3"):
        with pytest.raises(argparse.ArgumentTypeError, match="--cells"):
            script.map_cell(bad)


def test_a_fixed_step_replaces_the_step_rule_and_a_bad_one_is_named(script, tmp_path, capsys):
    import argparse

    out = tmp_path / "ens"
    assert script.main(["--device", "cpu", "--n", "3", "--kb", "1e-3", "--seeds", "1", "--strain", "1e-3",
                        "--dt", "2.5e-4", "--save-every", "1e-3", "--out", str(out)]) == 0
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["dt"] == pytest.approx(2.5e-4, rel=1e-12)
    assert report["steps"] == 4
    for bad in ("0", "-1e-3", "x"):
        with pytest.raises(argparse.ArgumentTypeError):
            script.positive(bad)


def map_report(results, dt=1e-3, steps=100, wall=1.0, is_map="compact"):
    """A minimal gpu_ensemble.py --map OUT.json."""
    return {"map": is_map, "dt": dt, "steps": steps, "wall_seconds": wall, "meta": {"devices": {"cuda:0": "GPU"}},
            "results": results}


def sheet(ca, kb, seed, stop, strain, shape, at20=None):
    return {"ca": ca, "kb": kb, "seed": seed, "stop": stop, "strain": strain, "half_length": 1.0 + strain / 1e3,
            "shape": shape, "shape_at_strain_20": at20, "trajectory": [[strain, 1.0, 2.0, 0.1]]}


def test_map_finals_joins_the_legs_of_several_ensembles(script, tmp_path):
    """The last file with a sheet gives its end, the first its strain-20 shape, and the first
    steady stop where it settled: a later leg starts the sheet again and passes a window on."""

    import stability  # examples/: the `script` fixture put it on sys.path

    files = {
        "a.json": map_report([sheet(0.1, 1e-3, 1, "steady", 90.0, "taco", "S"), sheet(0.1, 1e-3, 2, "strain", 100.0, "S", "S")]),
        "a_more.json": map_report([sheet(0.1, 1e-3, 1, "steady", 105.0, "taco"), sheet(0.1, 1e-3, 2, "steady", 150.0, "taco")],
                                  dt=5e-4),
        "b.json": map_report([sheet(0.2, 2e-3, 1, "strain", 250.0, "taco", "S")]),
    }
    for name, report in files.items():
        (tmp_path / name).write_text(json.dumps(report))
    finals, reports = stability.map_finals([tmp_path / name for name in files])
    assert len(reports) == 3 and set(finals) == {(0.1, 1e-3, 1), (0.1, 1e-3, 2), (0.2, 2e-3, 1)}
    first = finals[(0.1, 1e-3, 1)]
    assert (first["first_steady"], first["strain"], first["file"], first["shape_at_strain_20"]) == (90.0, 105.0, "a_more.json", "S")
    second = finals[(0.1, 1e-3, 2)]
    assert (second["first_steady"], second["shape"], second["shape_at_strain_20"]) == (150.0, "taco", "S")
    assert finals[(0.2, 2e-3, 1)]["first_steady"] is None
    assert stability.step_text(reports) == "0.0005 to 0.001"
    assert stability.step_text(reports[:1]) == "0.001"
    (tmp_path / "c.json").write_text(json.dumps(map_report([], is_map=None)))
    with pytest.raises(SystemExit, match="not a --map run"):
        stability.map_finals([tmp_path / "c.json"])
    assert script.stems([Path("run.json"), Path("run_more.json")]) == "run{, _more}"
    assert script.stems([Path("a.json"), Path("b.json")]) == "a + b"


def test_thinning_keeps_every_result_and_each_last_point(script, tmp_path):

    rows = [sheet(0.1, 1e-3, 1, "steady", 20.0, "taco"), sheet(0.2, 1e-3, 1, "strain", 20.0, "S")]
    rows[0]["trajectory"] = [[0.2 * (i + 1), 1.0 + i, 2.0, 0.1] for i in range(100)]  # one point per 0.2 strain
    src, dst = tmp_path / "run.json", tmp_path / "thin.json"
    src.write_text(json.dumps(map_report(rows)))
    assert script.thin(2.5, src, dst) == 0
    thinned = json.loads(dst.read_text())
    kept = thinned["results"][0]["trajectory"]
    full = rows[0]["trajectory"]
    assert kept == full[:-1:12] + [full[-1]]  # 2.5 / 0.2 rounds to every 12th
    assert thinned["results"][1]["trajectory"] == rows[1]["trajectory"]
    assert thinned["trajectory_thinned_to_strain"] == 2.5
    for before, after in zip(rows, thinned["results"]):
        assert {k: v for k, v in before.items() if k != "trajectory"} == {k: v for k, v in after.items() if k != "trajectory"}


def test_a_trimmed_steady_file_holds_the_last_frame_of_the_run(script, tmp_path):
    """--trim-steady keeps what a map run starts from: the last frame, the mesh and the scene."""
    import h5py

    from warpsheet.io.runfile import read_frame, read_scene

    work = tmp_path / "work"
    work.mkdir()
    full = work / "steady-compact-ca0.2-c0-n3.h5"
    scene = ws.Scene(ca=0.2, perturb=0.0, strain=0.02, output_every=0.005, mesh=ws.MeshSpec(n=3), device="cpu")
    ws.Simulation(scene).run(out=full, progress=False)
    assert script.trim_steady(work, tmp_path / "trim") == 0
    trimmed = tmp_path / "trim" / full.name
    np.testing.assert_array_equal(read_frame(trimmed), read_frame(full))
    assert read_scene(trimmed) == read_scene(full)
    with h5py.File(full) as f, h5py.File(trimmed) as g:
        assert len(f["trajectory/strain"]) > 1 and len(g["trajectory/strain"]) == 1
        assert g["observables/half_length"][0] == f["observables/half_length"][-1]
    with pytest.raises(SystemExit, match="no steady"):
        script.trim_steady(tmp_path / "trim" / "none", tmp_path / "x")


@pytest.fixture(scope="module")
def selection():
    return load_script("stretched_selection_check")


def _run_file(path, reference, triangles, positions):
    with h5py.File(path, "w") as f:
        f["mesh/reference"], f["mesh/triangles"] = reference, triangles
        f["trajectory/positions"], f["checkpoint/positions"] = np.stack([reference, positions]), positions


def test_the_mirror_image_relabels_nodes_so_a_shear_changes_sign(selection, tmp_path):
    mesh = ws.disc(4)
    reference, triangles = np.asarray(mesh.vertices), np.asarray(mesh.triangles)

    def sheared(gamma):  # in the sheet's plane (x across, z along the stretching axis): <x z> != 0
        return reference + gamma * np.outer(reference[:, 2], [1.0, 0.0, 0.0]) + [0.0, 0.3, 0.0]

    _run_file(tmp_path / "steady.h5", reference, triangles, sheared(0.2))
    out = selection.mirror_image(tmp_path / "steady.h5", tmp_path / "mirrored.h5")
    with h5py.File(out) as f:
        # node i holds the mirror of its mirror node's position: the opposite shear at node i itself
        np.testing.assert_allclose(f["checkpoint/positions"][...], sheared(-0.2), rtol=0, atol=1e-12)
        np.testing.assert_allclose(f["trajectory/positions"][-1], sheared(-0.2), rtol=0, atol=1e-12)
        np.testing.assert_allclose(f["trajectory/positions"][0], reference, rtol=0, atol=1e-12)


def test_a_mesh_without_the_mirror_symmetry_is_refused(selection, tmp_path):
    mesh = ws.disc(4)
    reference = np.asarray(mesh.vertices).copy()
    reference[5, 0] += 1e-3
    _run_file(tmp_path / "steady.h5", reference, np.asarray(mesh.triangles), reference)
    with pytest.raises(SystemExit, match="not mirror-symmetric"):
        selection.mirror_image(tmp_path / "steady.h5", tmp_path / "mirrored.h5")
