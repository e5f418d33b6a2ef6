"""examples/reproduction/mesh_families.py: a traced case is one JSON line with its folds,
the report's orientation mean and seed mean, and its refusal to fit a sequence that is
not monotone."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "reproduction" / "mesh_families.py"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("mesh_families", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_traced_case_records_its_fold_and_resumes(script, tmp_path):
    out = tmp_path / "folds.jsonl"
    script.main(["trace", "--out", str(out), "--meshes", "diamond:0", "diamond:22.5", "--n", "4", "--c", "0"])
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["key"] for r in rows] == ["trace diamond:0 n=4 c=0", "trace diamond:22.5 n=4 c=0"]
    flat, turned = rows
    assert 0.3 < flat["ca_c"] < 0.45 and flat["omega_start"] == 0.0 and flat["symmetries"]
    assert turned["omega_start"] > 0 and not turned["symmetries"]  # off its mirrors: the frame turns
    assert flat["quality"]["nodes"] == 41
    script.main(["trace", "--out", str(out), "--meshes", "diamond:0", "--n", "4", "--c", "0"])
    assert len(out.read_text().splitlines()) == 2  # a case already in the file is skipped


def row(mesh: str, n: int, ca: float) -> dict:
    return {"key": f"trace {mesh} n={n} c=0", "mesh": mesh, "n": n, "c": 0.0, "ca_c": ca, "ca_s": None,
            "folds": [{"kind": "max", "ca": ca, "l": 3.0}], "omega_start": 0.0}


def test_the_report_averages_orientations_and_seeds(script, tmp_path):
    ns = (10, 14, 20, 28)
    rows = [row("diamond:0", n, 0.39 - 0.2 / n) for n in ns] + [row("diamond:45", n, 0.39 + 0.2 / n) for n in ns]
    rows += [row(f"delaunay:0@{s}/spacing", 20, 0.389 + 0.001 * s) for s in (1, 2, 3)]
    for r in rows:
        r["mesh"] = script.parse_mesh(r["mesh"])
    folds = tmp_path / "folds.jsonl"
    folds.write_text("".join(json.dumps(r) + "\n" for r in rows))
    table = tmp_path / "table.md"
    script.main(["report", "--folds", str(folds), "--table", str(table), "--n", *map(str, ns)])
    text = table.read_text()
    mean = next(line for line in text.splitlines() if line.startswith("| diamond, mean of 0 and 45 deg"))
    assert mean.count("0.3900") == len(ns)  # the cos 4 theta term cancels exactly here
    seeds = next(line for line in text.splitlines() if line.startswith("| delaunay (spacing), mean of 3 seeds"))
    assert "0.3910" in seeds
    fit = next(line for line in text.splitlines() if line.startswith("| diamond:0 |"))
    assert "0.3900 +-" in fit and "1.00 +-" in fit  # the 1/n law and its limit


def test_no_fit_for_a_sequence_that_turns(script):
    assert script.fit_or_none({14: 0.401, 20: 0.4004, 28: 0.3988, 40: 0.3968}, 14) is None
    assert script.fit_or_none({14: 0.38, 20: 0.383}, 14) is None  # too few meshes


def test_the_stretched_end_ignores_a_wiggle_of_the_stretched_branch(script):
    folds = [{"kind": "max", "ca": 0.3935, "l": 3.34}, {"kind": "min", "ca": 0.3702, "l": 6.86},
             {"kind": "max", "ca": 0.4429, "l": 10.27}, {"kind": "min", "ca": 0.44, "l": 10.11}]
    assert script.critical_values(folds) == (0.3935, 0.3702)
    assert script.critical_values([{"kind": "max", "ca": 0.38, "l": 3.0}]) == (0.38, None)
    assert script.critical_values([]) == (None, None)
