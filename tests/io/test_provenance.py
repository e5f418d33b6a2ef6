"""Provenance in every run file (warpsheet/io/provenance.py) and the observables as CSV
(`warpsheet info RUN.h5 --csv`)."""

from __future__ import annotations

import csv
import datetime
import io
import json
import shlex
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import warp as wp
from run_observers import StopAfter

import warpsheet as ws
from warpsheet.cli import main
from warpsheet.io import provenance

REPO = Path(__file__).resolve().parents[2]
SCENE = ws.Scene(
    ca=0.3,
    kb=1e-2,
    strain=0.06,
    output_every=0.02,
    steady_tol=0.0,
    seed=3,
    checkpoint_every=20,
    checkpoint_seconds=0.0,
    mesh=ws.MeshSpec(n=4),
)


def git_head() -> str | None:
    try:
        top = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--show-toplevel"], capture_output=True, text=True, timeout=10
        )
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
    except OSError:
        return None
    if top.returncode or Path(top.stdout.strip()).resolve() != REPO:
        return None
    return head.stdout.strip()


def test_a_run_file_says_when_how_and_on_what_it_was_made(tmp_path, capsys):
    (tmp_path / "tiny.toml").write_text("strain = 0.01\noutput_every = 0.005\n[mesh]\nn = 4\n")
    out = tmp_path / "tiny.h5"
    before = datetime.datetime.now(datetime.UTC).replace(microsecond=0)
    assert main(["run", str(tmp_path / "tiny.toml"), "--out", str(out), "--quiet"]) == 0
    after = datetime.datetime.now(datetime.UTC)
    with h5py.File(out) as f:
        a = dict(f.attrs)
    started = datetime.datetime.strptime(a["started_utc"], "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=datetime.UTC)
    assert before <= started <= after
    assert a["command_line"] == shlex.join(sys.argv)  # in-process: this test runner's own command line
    assert a["warpsheet_version"] == ws.__version__ and a["warp_version"] == wp.__version__
    assert a["device"] == "cpu" and a["device_name"] == provenance.cpu_model() != ""
    assert a["python_version"] == provenance.platform.python_version()
    head = git_head()
    if head is None:
        assert "git_commit" not in a
    else:
        assert a["git_commit"].split(" ")[0] == head
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"started: {a['started_utc']} (UTC) by: {a['command_line']}" in text
    assert f"device cpu ({a['device_name']})" in text and f"warp {wp.__version__}, Python" in text
    assert (head is None) or f"(git {head}" in text


def test_the_command_line_of_python_m_warpsheet_is_written_as_typed(tmp_path):
    out = tmp_path / "tiny.h5"
    argv = [
        "-m",
        "warpsheet",
        "run",
        "--set",
        "strain=0.005",
        "--set",
        "output_every=0.005",
        "--set",
        "kb=inf",
        "--set",
        "mesh.n=4",
        "--out",
        str(out),
        "--quiet",
    ]
    env = {**__import__("os").environ, "PYTHONPATH": str(REPO)}
    subprocess.run([sys.executable, *argv], check=True, capture_output=True, env=env, cwd=tmp_path, timeout=120)
    with h5py.File(out) as f:
        assert f.attrs["command_line"] == shlex.join([sys.executable, *argv])


def test_each_resume_is_recorded(tmp_path, capsys):
    path = tmp_path / "run.h5"
    with pytest.raises(KeyboardInterrupt):
        ws.Simulation(SCENE).run(out=path, progress=False, observers=[StopAfter(3, KeyboardInterrupt)])
    with h5py.File(path) as f:
        started = f.attrs["started_utc"]
        assert "resumes" not in f.attrs
    ws.Simulation(SCENE).run(out=path, progress=False, resume=True)
    with h5py.File(path) as f:
        assert f.attrs["started_utc"] == started  # the run's start stays
        resumes = json.loads(f.attrs["resumes"])
    assert len(resumes) == 1
    assert set(resumes[0]) >= {"started_utc", "command_line", "device_name", "warpsheet_version", "warp_version"}
    assert main(["info", str(path)]) == 0
    assert f"resume 1: {resumes[0]['started_utc']} (UTC) by: " in capsys.readouterr().out


def test_git_is_asked_only_in_a_checkout_of_warpsheet_and_failures_are_ignored(tmp_path, monkeypatch):
    provenance.git_commit.cache_clear()
    monkeypatch.setattr(provenance, "PACKAGE_ROOT", tmp_path)  # not a git checkout
    assert provenance.git_commit() is None
    provenance.git_commit.cache_clear()
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True, timeout=30)
    inner = tmp_path / "venv" / "site-packages"
    inner.mkdir(parents=True)
    monkeypatch.setattr(provenance, "PACKAGE_ROOT", inner)  # installed inside some other project's checkout
    assert provenance.git_commit() is None
    provenance.git_commit.cache_clear()

    def hung(*args, **kwargs):
        raise subprocess.TimeoutExpired(args[0], kwargs.get("timeout"))

    monkeypatch.setattr(provenance, "PACKAGE_ROOT", REPO)
    monkeypatch.setattr(provenance.subprocess, "run", hung)
    assert provenance.git_commit() is None
    assert "git_commit" not in provenance.record("cpu")
    provenance.git_commit.cache_clear()


def read_csv(text: str) -> list[dict]:
    return list(csv.DictReader(io.StringIO(text)))


def test_info_csv_is_the_observables_of_every_frame(tmp_path, capsys):
    path = tmp_path / "run.h5"
    result = ws.Simulation(SCENE.replace(integrator="rk4")).run(out=path, progress=False)
    capsys.readouterr()
    assert main(["info", str(path), "--csv"]) == 0
    rows = read_csv(capsys.readouterr().out)
    with h5py.File(path) as f:
        strain = f["observables/strain"][:]
        hl = f["observables/half_length"][:]
        eig = f["observables/dipole_eigenvalues"][:]
        steps = f["observables/steps"][:]
    assert len(rows) == len(strain) == 4
    assert [int(r["frame"]) for r in rows] == [0, 1, 2, 3]
    np.testing.assert_array_equal([float(r["strain"]) for r in rows], strain)  # written in full: exact
    np.testing.assert_array_equal([float(r["half_length"]) for r in rows], hl)
    np.testing.assert_array_equal([[float(r[f"dipole_eigenvalue_{i}"]) for i in (1, 2, 3)] for r in rows], eig)
    assert [int(r["steps"]) for r in rows] == list(steps) and steps[0] == 0 and steps[-1] == result.steps
    assert rows[0]["mean_step"] == ""
    sim_dt = ws.Simulation(SCENE.replace(integrator="rk4")).dt
    for r in rows[1:]:
        assert float(r["mean_step"]) == pytest.approx(sim_dt, rel=1e-9)  # fixed steps: dt
    # The energy of each active term, recomputed from the frame: the elastic one against the
    # neo-Hookean formula in NumPy (W = (I1 - 3) / 2, I1 = tr C + 1 / det C, times the rest area).
    assert list(rows[0])[-3:] == ["energy_elastic", "energy_bending", "energy_repulsion"]
    with h5py.File(path) as f:
        positions, reference, triangles = f["trajectory/positions"][:], f["mesh/reference"][:], f["mesh/triangles"][:]
    for r, x in zip(rows, positions):
        assert float(r["energy_elastic"]) == pytest.approx(neo_hookean_energy(x, reference, triangles), rel=1e-10)
        assert float(r["energy_bending"]) > 0 and float(r["energy_repulsion"]) >= 0
    assert float(rows[-1]["energy_elastic"]) > 10 * float(rows[0]["energy_elastic"])  # the flow stretches it


def neo_hookean_energy(x, reference, triangles) -> float:
    t = triangles
    ref = reference[:, [0, 2]]  # the rest sheet lies in the x-z plane
    dm = np.stack([ref[t[:, 1]] - ref[t[:, 0]], ref[t[:, 2]] - ref[t[:, 0]]], axis=2)
    ds = np.stack([x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]]], axis=2)
    F = ds @ np.linalg.inv(dm)
    C = np.swapaxes(F, 1, 2) @ F
    i1 = np.trace(C, axis1=1, axis2=2) + 1.0 / np.linalg.det(C)
    return float(np.sum(0.5 * (i1 - 3.0) * 0.5 * np.abs(np.linalg.det(dm))))


def test_info_csv_of_a_file_from_before_the_step_count(tmp_path, capsys):
    path = tmp_path / "old.h5"
    ws.Simulation(SCENE).run(out=path, progress=False)
    with h5py.File(path, "a") as f:
        del f["observables/steps"]
    assert main(["info", str(path), "--csv"]) == 0
    text = capsys.readouterr().out
    assert text.splitlines()[0] == (
        "frame,strain,half_length,dipole_eigenvalue_1,dipole_eigenvalue_2,dipole_eigenvalue_3,"
        "energy_elastic,energy_bending,energy_repulsion"
    )
    assert len(read_csv(text)) == 4
    assert ws.load_run(path).steps is None


def test_a_damaged_step_count_is_refused_with_one_line(tmp_path, capsys):
    path = tmp_path / "bad.h5"
    ws.Simulation(SCENE).run(out=path, progress=False)
    with h5py.File(path, "a") as f:
        del f["observables/steps"]
        f["observables/steps"] = np.zeros(2)  # floats, and too few
    assert main(["info", str(path), "--csv"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "observables/steps" in err and "Traceback" not in err
