"""`warpsheet info results.h5`: a results table (written by the library's own ResultsTable)
printed as text, one row per run, and as CSV whose numbers read back exactly."""

from __future__ import annotations

import csv
import io
import math

import h5py
import numpy as np
import pytest

from warpsheet.cli import main
from warpsheet.core.scene import Scene
from warpsheet.io.table import is_results_table
from warpsheet.study.runs import ResultsTable, failed_row, read_table


def finished(ca, n, l_s, shape):
    return dict(
        status="finished",
        stop_reason="steady",
        error="",
        wall_time=1.25 * ca,
        steps=100,
        ca=ca,
        kb=1e-3,
        c=0.0,
        seed=1,
        **{"mesh.n": n},
        perturb=1e-2,
        initial="rest",
        half_length=l_s,
        strain=20.0 + ca,
        dipole_eigenvalues=np.array([-0.1, 0.02, 0.3 + ca]),
        intrinsic_viscosity=3.1 + ca,
        l_spread=1e-5,
        steady_tol=1e-4,
        run_file=f"/runs/{ca}_{n}.h5",
        shape=shape,
        shape_features="{}",
    )


@pytest.fixture
def table(tmp_path):
    rows = [finished(0.3, 8, 1.58075, "taco"), finished(0.1, 8, 1.1, "flat"), finished(0.3, 6, 1.57, "taco")]
    failed = failed_row(
        Scene(ca=0.2, kb=1e-3, perturb=1e-2, seed=1, initial="missing.h5"),
        "scene.initial: no such file\nsecond line",
        "/runs/x.h5",
        0.5,
    )
    rows.append({**failed, "mesh.n": 8})
    path = tmp_path / "results.h5"
    t = ResultsTable(path)
    t.upsert(
        {
            "runs": [
                {**r, "job_id": f"j{k}", "run_id": f"r{k}", "label": f"p{k}", "kind": "run", "ramp": "", "step": -1}
                for k, r in enumerate(rows)
            ]
        }
    )
    t.save({"sweep": "[grid]\n"})
    return path


def test_info_prints_one_row_per_run(table, capsys):
    assert is_results_table(table)
    assert main(["info", str(table)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[1] == "runs: 4 (3 finished, 1 failed)"
    assert "in every row:" in out[2] and "kb = 0.001" in out[2] and "seed = 1" in out[2]
    heading, *rows = out[3:8]
    assert (
        heading.split()[:4] == ["ca", "mesh.n", "initial", "status"] and "shape" in heading and "l" in heading.split()
    )
    assert [r.split()[:2] for r in rows] == [["0.1", "8"], ["0.2", "8"], ["0.3", "6"], ["0.3", "8"]]  # sorted
    assert "1.58075" in rows[3] and "taco" in rows[3] and "failed" in rows[1] and " - " in rows[1]  # NaN l: "-"
    assert out[8] == "error (ca = 0.2, mesh.n = 8, initial = missing.h5): scene.initial: no such file second line"


def test_info_csv_has_every_column_and_reads_back_exactly(table, capsys):
    assert main(["info", str(table), "--csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    columns = read_table(table)
    assert len(rows) == 4 and list(rows[0])[:3] == ["ca", "kb", "c"]
    assert {"dipole_eigenvalue_1", "dipole_eigenvalue_3", "run_file", "shape_features", "error"} <= set(rows[0])
    for row in rows:
        k = list(columns["run_id"]).index(row["run_id"])
        assert float(row["half_length"] or "nan") == columns["half_length"][k] or math.isnan(columns["half_length"][k])
        assert float(row["dipole_eigenvalue_3"] or "nan") == columns["dipole_eigenvalues"][k, 2] or math.isnan(
            columns["dipole_eigenvalues"][k, 2]
        )
        assert int(row["mesh.n"]) == columns["mesh.n"][k] and row["status"] == columns["status"][k]
    assert rows[-1]["half_length"] == repr(1.58075)


def test_a_ramps_branch_ends_are_printed_too(table, capsys):
    t = ResultsTable(table)
    t.upsert(
        {
            "brackets": [
                dict(
                    job_id="ramp",
                    ramp="up",
                    parameter="ca",
                    below=0.2,
                    above=0.25,
                    from_value=0.2,
                    to_value=0.25,
                    from_outcome="flat",
                    to_outcome="taco",
                    bisections=2,
                    unsettled=0,
                )
            ]
        }
    )
    t.save()
    assert main(["info", str(table)]) == 0
    out = capsys.readouterr().out
    assert "branch ends: 1" in out and out.rstrip().splitlines()[-1].split()[:4] == ["up", "ca", "0.2", "0.25"]


def test_a_damaged_table_is_one_line_and_other_files_are_still_run_files(table, tmp_path, capsys):
    with h5py.File(table, "r+") as f:
        del f["runs/status"]
        f["runs/status"] = ["finished"]  # one row where the others have four
    assert main(["info", str(table)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "different lengths" in err
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1.0
    assert not is_results_table(other) and not is_results_table(tmp_path / "missing.h5")
    assert main(["info", str(other)]) == 2 and "not a warpsheet run" in capsys.readouterr().err
