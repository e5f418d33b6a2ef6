"""Pieces of the reproduction pipeline (examples/reproduction/) run as a user runs them: the
GPU ensemble script on the CPU with a fixed step, its refusal of bad arguments, and the mesh
families script tracing folds and writing its report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPRODUCTION = Path(__file__).resolve().parents[1] / "examples" / "reproduction"


def run_script(script: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, env=env, timeout=600)
    if check and done.returncode != 0:
        raise AssertionError(f"{script.name} {' '.join(args)}: exit {done.returncode}\n{done.stdout}\n{done.stderr}")
    return done


def test_a_fixed_step_replaces_the_step_rule(tmp_path):
    out = tmp_path / "ens"
    run_script(
        REPRODUCTION / "n20" / "gpu_ensemble.py",
        "--device",
        "cpu",
        "--n",
        "3",
        "--kb",
        "1e-3",
        "--seeds",
        "1",
        "--strain",
        "1e-3",
        "--dt",
        "2.5e-4",
        "--save-every",
        "1e-3",
        "--out",
        str(out),
    )
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["dt"] == pytest.approx(2.5e-4, rel=1e-12)
    assert report["steps"] == 4
    assert set(report["meta"]["devices"]) == {"cpu"}


@pytest.mark.parametrize(
    "args, message",
    [
        (["--dt", "0"], "must be positive"),
        (["--dt", "x"], "is not a number"),
        (["--map", "compact", "--cells", "0.1,x"], "--cells"),
        (["--map", "compact", "--cells", "0.1,-1e-3"], "must be positive"),
    ],
)
def test_bad_arguments_are_named(args, message):
    done = run_script(REPRODUCTION / "n20" / "gpu_ensemble.py", *args, check=False)
    assert done.returncode == 2 and message in done.stderr


def test_a_traced_case_records_its_fold_and_resumes(tmp_path):
    out = tmp_path / "folds.jsonl"
    script = REPRODUCTION / "mesh_families.py"
    run_script(script, "trace", "--out", str(out), "--meshes", "diamond:0", "diamond:22.5", "--n", "4", "--c", "0")
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["key"] for r in rows] == ["trace diamond:0 n=4 c=0", "trace diamond:22.5 n=4 c=0"]
    flat, turned = rows
    assert 0.3 < flat["ca_c"] < 0.45 and flat["omega_start"] == 0.0 and flat["symmetries"]
    assert turned["omega_start"] > 0 and not turned["symmetries"]  # off its mirrors: the frame turns
    assert flat["quality"]["nodes"] == 41
    run_script(script, "trace", "--out", str(out), "--meshes", "diamond:0", "--n", "4", "--c", "0")
    assert len(out.read_text().splitlines()) == 2  # a case already in the file is skipped


def test_a_regularisation_suffix_reaches_the_scene(tmp_path):
    out = tmp_path / "folds.jsonl"
    script = REPRODUCTION / "mesh_families.py"
    run_script(script, "trace", "--out", str(out), "--meshes", "diamond:0", "diamond:0~3", "--n", "4", "--c", "0")
    plain, wide = (json.loads(line) for line in out.read_text().splitlines())
    assert wide["key"] == "trace diamond:0~3 n=4 c=0" and wide["mesh"]["kappa_lmin"] == 3.0
    assert "kappa_lmin" not in plain["mesh"]
    # A smaller blob (larger kappa) moves the fold: the Stokeslet self term grows with kappa.
    assert wide["ca_c"] > plain["ca_c"] + 0.01
    for fold in plain["folds"] + wide["folds"]:
        assert fold["max_stretch"] >= fold["median_stretch"] > 1.0 and fold["max_edge_kappa"] > 1.0


def row(mesh: dict, n: int, ca: float) -> dict:
    key = f"{mesh['family']}:{mesh['angle']:g}" + (f"@{mesh['seed']}" if mesh["family"] == "delaunay" else "")
    key += "/spacing" if mesh["kappa_rule"] == "spacing" else ""
    key += f"~{mesh['kappa_lmin']:g}" if "kappa_lmin" in mesh else ""
    return {
        "key": f"trace {key} n={n} c=0",
        "mesh": mesh,
        "n": n,
        "c": 0.0,
        "ca_c": ca,
        "ca_s": None,
        "folds": [{"kind": "max", "ca": ca, "l": 3.0}],
        "omega_start": 0.0,
    }


def test_the_report_averages_orientations_and_seeds(tmp_path):
    ns = (10, 14, 20, 28, 40)  # four meshes from n = 14: a fit with one degree of freedom left

    def mesh(family, angle, seed=0, rule="l_min"):
        return {"family": family, "angle": angle, "seed": seed, "kappa_rule": rule}

    rows = [row(mesh("diamond", 0.0), n, 0.39 - 0.2 / n) for n in ns]
    rows += [row(mesh("diamond", 45.0), n, 0.39 + 0.2 / n) for n in ns]
    rows += [row(mesh("delaunay", 0.0, s, "spacing"), 20, 0.389 + 0.001 * s) for s in (1, 2, 3)]
    wide = [row({**mesh("diamond", a), "kappa_lmin": 3.0}, n, 0.40 + 0.1 / n) for a in (0.0, 45.0) for n in ns]
    folds = tmp_path / "folds.jsonl"
    folds.write_text("".join(json.dumps(r) + "\n" for r in rows))
    (tmp_path / "wide.jsonl").write_text("".join(json.dumps(r) + "\n" for r in wide))
    table = tmp_path / "table.md"
    run_script(
        REPRODUCTION / "mesh_families.py", "report", "--folds", str(folds), "--table", str(table), "--n", *map(str, ns)
    )
    text = table.read_text()
    mean = next(line for line in text.splitlines() if line.startswith("| diamond, mean of 0 and 45 deg"))
    assert mean.count("0.3900") == len(ns)  # the cos 4 theta term cancels exactly here
    seeds = next(line for line in text.splitlines() if line.startswith("| delaunay (spacing), mean of 3 seeds"))
    assert "0.3910" in seeds
    fit = next(line for line in text.splitlines() if line.startswith("| diamond:0 |"))
    assert "0.3900 +-" in fit and "1.00 +-" in fit  # the 1/n law and its limit
    # 0 deg rises to the limit, 45 deg falls to it: their finest values bound it (the seeds have one mesh).
    bounds = next(line for line in text.splitlines() if line.startswith("Bounds"))
    assert "at least 0.3850 (diamond:0, n = 40); at most 0.3950 (diamond:45, n = 40)." in bounds
    # Two files, and the diamond mean for each regularisation; --only keeps the named meshes.
    run_script(
        REPRODUCTION / "mesh_families.py",
        "report",
        "--folds",
        str(folds),
        str(tmp_path / "wide.jsonl"),
        "--only",
        "diamond:0",
        "diamond:45",
        "--table",
        str(table),
        "--n",
        *map(str, ns),
    )
    text = table.read_text()
    assert "delaunay" not in text and "| diamond:0~3 |" in text
    wide_mean = next(line for line in text.splitlines() if line.startswith("| diamond, mean of 0 and 45 deg, kappa"))
    assert "kappa l_min = 3" in wide_mean and f"{0.40 + 0.1 / 20:.4f}" in wide_mean


def test_the_disc_drag_converges_to_the_exact_value(tmp_path):
    out = tmp_path / "drag.jsonl"
    script = REPRODUCTION / "disc_drag.py"
    run_script(
        script, "run", "--out", str(out), "--meshes", "diamond:0", "--n", "4", "6", "8", "--shapes", "1,1", "2,0.5"
    )
    rows = {(r["n"], tuple(r["shape"])): r for r in map(json.loads, out.read_text().splitlines())}
    circle = [rows[(n, (1.0, 1.0))] for n in (4, 6, 8)]
    assert circle[0]["exact"][0] == pytest.approx(32.0 / 3.0, rel=1e-12)  # a circular disc edgewise: 32/3 eta a U
    errors = [abs(r["error"][0]) for r in circle]
    assert errors[0] > errors[1] > errors[2] and errors[2] < 0.05
    assert circle[2]["error"][0] == pytest.approx(circle[2]["error"][1], abs=1e-9)  # the diamond disc: x and z alike
    ellipse = rows[(8, (2.0, 0.5))]
    assert ellipse["exact"][1] > ellipse["exact"][0]  # as for a rod: across the long axis drags more than along it
    assert abs(ellipse["error"][0]) < 0.1 and abs(ellipse["error"][1]) < 0.2
    table = tmp_path / "drag.md"
    run_script(script, "report", "--drag", str(out), "--table", str(table))
    assert "**Ellipse 2 x 0.5**" in table.read_text()
