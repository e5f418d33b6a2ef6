"""The map ensembles' OUT.json files (warpsheet.study.map_ensembles): the legs of several
ensembles joined per sheet, their step and names described, trajectories thinned and steady
run files trimmed without changing a result."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

import warpsheet as ws
from warpsheet.io.runfile import read_frame, read_scene
from warpsheet.study.map_ensembles import map_finals, stems, step_text, thin_trajectories, trim_steady


def map_report(results, dt=1e-3, steps=100, wall=1.0, is_map="compact"):
    """A minimal gpu_ensemble.py --map OUT.json."""
    return {
        "map": is_map,
        "dt": dt,
        "steps": steps,
        "wall_seconds": wall,
        "meta": {"devices": {"cuda:0": "GPU"}},
        "results": results,
    }


def sheet(ca, kb, seed, stop, strain, shape, at20=None):
    return {
        "ca": ca,
        "kb": kb,
        "seed": seed,
        "stop": stop,
        "strain": strain,
        "half_length": 1.0 + strain / 1e3,
        "shape": shape,
        "shape_at_strain_20": at20,
        "trajectory": [[strain, 1.0, 2.0, 0.1]],
    }


def test_map_finals_joins_the_legs_of_several_ensembles(tmp_path):
    """The last file with a sheet gives its end, the first its strain-20 shape, and the first
    steady stop where it settled: a later leg starts the sheet again and passes a window on."""
    files = {
        "a.json": map_report(
            [sheet(0.1, 1e-3, 1, "steady", 90.0, "taco", "S"), sheet(0.1, 1e-3, 2, "strain", 100.0, "S", "S")]
        ),
        "a_more.json": map_report(
            [sheet(0.1, 1e-3, 1, "steady", 105.0, "taco"), sheet(0.1, 1e-3, 2, "steady", 150.0, "taco")], dt=5e-4
        ),
        "b.json": map_report([sheet(0.2, 2e-3, 1, "strain", 250.0, "taco", "S")]),
    }
    for name, report in files.items():
        (tmp_path / name).write_text(json.dumps(report))
    finals, reports = map_finals([tmp_path / name for name in files])
    assert len(reports) == 3 and set(finals) == {(0.1, 1e-3, 1), (0.1, 1e-3, 2), (0.2, 2e-3, 1)}
    first = finals[(0.1, 1e-3, 1)]
    assert (first["first_steady"], first["strain"], first["file"], first["shape_at_strain_20"]) == (
        90.0,
        105.0,
        "a_more.json",
        "S",
    )
    second = finals[(0.1, 1e-3, 2)]
    assert (second["first_steady"], second["shape"], second["shape_at_strain_20"]) == (150.0, "taco", "S")
    assert finals[(0.2, 2e-3, 1)]["first_steady"] is None
    assert step_text(reports) == "0.0005 to 0.001"
    assert step_text(reports[:1]) == "0.001"
    (tmp_path / "c.json").write_text(json.dumps(map_report([], is_map=None)))
    with pytest.raises(ValueError, match="not a --map run"):
        map_finals([tmp_path / "c.json"])


def test_stems_write_a_common_start_once():
    assert stems([Path("run.json"), Path("run_more.json")]) == "run{, _more}"
    assert stems([Path("a.json"), Path("b.json")]) == "a + b"
    assert stems([Path("a.json")]) == "a"


def test_thinning_keeps_every_result_and_each_last_point(tmp_path):
    rows = [sheet(0.1, 1e-3, 1, "steady", 20.0, "taco"), sheet(0.2, 1e-3, 1, "strain", 20.0, "S")]
    rows[0]["trajectory"] = [[0.2 * (i + 1), 1.0 + i, 2.0, 0.1] for i in range(100)]  # one point per 0.2 strain
    src, dst = tmp_path / "run.json", tmp_path / "thin.json"
    src.write_text(json.dumps(map_report(rows)))
    assert thin_trajectories(2.5, src, dst) == dst
    thinned = json.loads(dst.read_text())
    kept = thinned["results"][0]["trajectory"]
    full = rows[0]["trajectory"]
    assert kept == full[:-1:12] + [full[-1]]  # 2.5 / 0.2 rounds to every 12th
    assert thinned["results"][1]["trajectory"] == rows[1]["trajectory"]
    assert thinned["trajectory_thinned_to_strain"] == 2.5
    for before, after in zip(rows, thinned["results"]):
        assert {k: v for k, v in before.items() if k != "trajectory"} == {
            k: v for k, v in after.items() if k != "trajectory"
        }


def test_a_trimmed_steady_file_holds_the_last_frame_of_the_run(tmp_path):
    """trim_steady keeps what a map run starts from: the last frame, the mesh and the scene."""
    work = tmp_path / "work"
    work.mkdir()
    full = work / "steady-compact-ca0.2-c0-n3.h5"
    scene = ws.Scene(ca=0.2, perturb=0.0, strain=0.02, output_every=0.005, mesh=ws.MeshSpec(n=3), device="cpu")
    ws.Simulation(scene).run(out=full, progress=False)
    assert trim_steady(work, tmp_path / "trim") == [tmp_path / "trim" / full.name]
    trimmed = tmp_path / "trim" / full.name
    np.testing.assert_array_equal(read_frame(trimmed), read_frame(full))
    assert read_scene(trimmed) == read_scene(full)
    with h5py.File(full) as f, h5py.File(trimmed) as g:
        assert len(f["trajectory/strain"]) > 1 and len(g["trajectory/strain"]) == 1
        assert g["observables/half_length"][0] == f["observables/half_length"][-1]
    with pytest.raises(FileNotFoundError, match="no steady"):
        trim_steady(tmp_path / "trim" / "none", tmp_path / "x")
