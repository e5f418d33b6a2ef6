"""Bad input is refused up front: one table row per case, each run through the
`warpsheet` command line and checked for exit code 2, a single stderr line that
names the field (no traceback), and no output file left behind (or an existing
one left exactly as it was)."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

import warpsheet as ws
import warpsheet.core.engine
from warpsheet import cli
from run_observers import StopAfter


class Killed(BaseException):
    pass


RESUMABLE_SCENE = ws.Scene(ca=0.3, kb=1e-2, strain=0.02, output_every=0.005, steady_tol=0.0,
                           checkpoint_every=5, mesh=ws.MeshSpec(n=4))


@pytest.fixture(scope="module")
def stopped_run(tmp_path_factory) -> Path:
    """A run file of a run that was killed mid-way (status running, with a checkpoint)."""
    path = tmp_path_factory.mktemp("stopped") / "stopped.h5"
    with pytest.raises(Killed):
        ws.Simulation(RESUMABLE_SCENE).run(out=path, progress=False, observers=[StopAfter(3, Killed)])
    return path


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def obj(path: Path, vertices, faces) -> Path:
    """An OBJ mesh file (faces 0-based here)."""
    lines = [f"v {x} {y} {z}" for x, y, z in vertices] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return write(path, "\n".join(lines) + "\n")


FAN = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (-1, 0, 0), (0, -1, 0)]
FAN_FACES = [(0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 1)]


def mesh_scene(tmp: Path, vertices, faces) -> list[str]:
    mesh = obj(tmp / "sheet.obj", vertices, faces)
    return [str(write(tmp / "scene.toml", f'ca = 0.2\n[mesh]\nfile = "{mesh}"\n'))]


def unwritable_dir(tmp: Path) -> Path:
    locked = tmp / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        probe = locked / "probe"
        probe.write_text("")  # root ignores the mode bits: use a directory nobody may write
        probe.unlink()
        return Path("/sys")
    except OSError:
        return locked


def truncated_copy(run: Path, tmp: Path) -> Path:
    data = run.read_bytes()
    return Path(tmp / "truncated.h5").write_bytes(data[: len(data) // 2]) and tmp / "truncated.h5"


def copy(run: Path, tmp: Path, name: str = "run.h5") -> Path:
    (tmp / name).write_bytes(run.read_bytes())
    return tmp / name


def tiny_memory(monkeypatch):
    """1 MiB of free memory, and a disc builder that fails if it is ever called."""
    import collections

    import psutil

    memory = collections.namedtuple("svmem", "available total")(2**20, 2**20)
    monkeypatch.setattr(psutil, "virtual_memory", lambda: memory)

    def no_disc(n):
        raise AssertionError("the mesh was built before the memory estimate refused it")

    monkeypatch.setattr(warpsheet.core.engine.meshes, "disc", no_disc)


def _blown_up(tmp: Path) -> Path:
    """A run file of a run that blew up (a step far too large for the flexible sheet)."""
    path = tmp / "blown.h5"
    with pytest.raises(ws.BlowUp):
        ws.Simulation(RESUMABLE_SCENE.replace(dt=0.5, strain=1.0)).run(out=path, progress=False)
    return path


def _garbage(tmp: Path) -> Path:
    p = tmp / "garbage.h5"
    p.write_bytes(os.urandom(4096))
    return p


def _foreign(tmp: Path) -> Path:
    p = tmp / "foreign.h5"
    with h5py.File(p, "w") as f:
        f["data"] = [1, 2, 3]
    return p


# (id, build(tmp, out, run, monkeypatch) -> argv after `run`, text the message must contain)
# `out` is the output path the case must not create; `run` a stopped run file to resume.
CASES = [
    ("toml-syntax", lambda t, o, r, m: [str(write(t / "s.toml", "ca = = 0.2\n"))], "TOML syntax error"),
    ("unknown-key", lambda t, o, r, m: [str(write(t / "s.toml", "speed = 1\n"))], "unknown key 'speed'"),
    ("wrong-type", lambda t, o, r, m: [str(write(t / "s.toml", 'ca = "fast"\n'))], "scene.ca = 'fast'"),
    ("unknown-mesh-key", lambda t, o, r, m: [str(write(t / "s.toml", "[mesh]\nsize = 3\n"))], "mesh: unknown key 'size'"),
    ("ca-negative", lambda t, o, r, m: ["--set", "ca=-0.1"], "scene.ca = -0.1"),
    ("ca-zero", lambda t, o, r, m: ["--set", "ca=0"], "scene.ca = 0"),
    ("ca-nan", lambda t, o, r, m: ["--set", "ca=nan"], "scene.ca = nan"),
    ("ca-inf", lambda t, o, r, m: ["--set", "ca=inf"], "scene.ca = inf"),
    ("kb-negative", lambda t, o, r, m: ["--set", "kb=-1e-3"], "scene.kb = -0.001"),
    ("c-negative", lambda t, o, r, m: ["--set", "c=-0.5"], "scene.c = -0.5"),
    ("sigma-out-of-range", lambda t, o, r, m: ["--set", "sigma=0.9"], "scene.sigma = 0.9"),
    ("phi0-out-of-range", lambda t, o, r, m: ["--set", "phi0=0.5"], "scene.phi0 = 0.5"),
    ("phi0-negative", lambda t, o, r, m: ["--set", "phi0=-1e-6"], "scene.phi0 = -1e-06"),
    ("mesh-n-too-fine", lambda t, o, r, m: ["--set", "mesh.n=401"], "scene.mesh.n = 401"),
    ("checkpoint-every-negative", lambda t, o, r, m: ["--set", "checkpoint_every=-5"], "scene.checkpoint_every = -5"),
    ("set-without-value", lambda t, o, r, m: ["--set", "ca"], "--set 'ca': expected key=value"),
    ("mesh-not-flat", lambda t, o, r, m: mesh_scene(t, [(0, 0, 0.3)] + FAN[1:], FAN_FACES), "not flat"),
    ("mesh-not-manifold", lambda t, o, r, m: mesh_scene(
        t, [(0, 0, 0), (1, 0, 0), (0.5, 1, 0), (0.5, -1, 0), (0.5, 0.5, 0)], [(0, 1, 2), (0, 1, 3), (0, 1, 4)]),
        "not manifold"),
    ("mesh-degenerate-triangle", lambda t, o, r, m: mesh_scene(
        t, [(0, 0, 0), (1, 0, 0), (2, 0, 0), (1, 1, 0)], [(0, 1, 3), (1, 2, 3), (0, 1, 2)]), "degenerate"),
    ("mesh-duplicate-vertices", lambda t, o, r, m: mesh_scene(
        t, [(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 0, 0)], [(0, 1, 2), (0, 2, 3)]), "duplicate vertices"),
    ("mesh-several-pieces", lambda t, o, r, m: mesh_scene(
        t, [(0, 0, 0), (1, 0, 0), (0, 1, 0), (5, 0, 0), (6, 0, 0), (5, 1, 0)], [(0, 1, 2), (3, 4, 5)]),
        "2 separate pieces"),
    ("mesh-file-missing", lambda t, o, r, m: [str(write(t / "s.toml", '[mesh]\nfile = "nowhere.obj"\n'))],
     "nowhere.obj': no such file"),
    ("scene-file-missing", lambda t, o, r, m: [str(t / "nowhere.toml")], "nowhere.toml': no such file"),
    ("initial-file-missing", lambda t, o, r, m: ["--set", 'initial="nowhere.h5"'], "scene.initial"),
    ("initial-file-truncated", lambda t, o, r, m: ["--set", f'initial="{truncated_copy(r, t)}"'],
     "not a readable HDF5 file"),
    ("output-dir-missing", lambda t, o, r, m: ["--out", str(t / "no" / "run.h5")], "does not exist"),
    ("output-dir-unwritable", lambda t, o, r, m: ["--out", str(unwritable_dir(t) / "run.h5")], "is not writable"),
    ("output-exists", lambda t, o, r, m: ["--out", str(copy(r, t, "out.h5"))], "exists; pass --overwrite"),
    ("device-missing", lambda t, o, r, m: ["--device", "cuda:3"], "scene.device = 'cuda:3': not available"),
    ("device-unknown", lambda t, o, r, m: ["--device", "tpu"], "scene.device = 'tpu'"),
    ("mesh-too-large-for-memory", lambda t, o, r, m: tiny_memory(m) or ["--set", "mesh.n=100"],
     "20201 nodes"),
    ("resume-changed-scene", lambda t, o, r, m: ["--resume", str(copy(r, t)), "--set", "ca=0.25"],
     "ca: stored 0.3, given 0.25"),
    ("resume-changed-scene-file", lambda t, o, r, m: ["--resume", str(copy(r, t)),
                                                      str(write(t / "s.toml", "ca = 0.3\nkb = 0.1\n"))], "kb: stored"),
    ("resume-other-output", lambda t, o, r, m: ["--resume", str(copy(r, t)), "--out", str(o)], "--out"),
    ("resume-blown-up", lambda t, o, r, m: ["--resume", str(_blown_up(t))], "blew up (a resume would repeat it)"),
    ("resume-truncated", lambda t, o, r, m: ["--resume", str(truncated_copy(r, t))], "not a readable HDF5 file"),
    ("resume-garbage", lambda t, o, r, m: ["--resume", str(_garbage(t))], "not a readable HDF5 file"),
    ("resume-not-a-run", lambda t, o, r, m: ["--resume", str(_foreign(t))], "not a warpsheet run"),
    ("resume-missing", lambda t, o, r, m: ["--resume", str(t / "nowhere.h5")], "nowhere.h5': no such file"),
]


def snapshot(directory: Path) -> dict[str, str]:
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("build,expected", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_refused_before_any_output(tmp_path, monkeypatch, capsys, stopped_run, build, expected):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out.h5"
    argv = build(tmp_path, out, stopped_run, monkeypatch)
    if "--out" not in argv and "--resume" not in argv:
        argv = [*argv, "--out", str(out)]
    before = snapshot(tmp_path)
    code = cli.main(["run", "--quiet", *argv])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("warpsheet: error: "), err
    assert expected in lines[0]
    assert snapshot(tmp_path) == before  # nothing created, nothing changed


def test_corrupt_run_file_for_info(tmp_path, capsys, stopped_run):
    code = cli.main(["info", str(truncated_copy(stopped_run, tmp_path))])
    err = capsys.readouterr().err
    assert code == 2 and "not a readable HDF5 file" in err and "Traceback" not in err


def test_the_real_command_exits_2_without_traceback(tmp_path):
    out = tmp_path / "out.h5"
    proc = subprocess.run([sys.executable, "-m", "warpsheet", "run", "--set", "ca=-1", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == "warpsheet: error: scene.ca = -1: must be a finite number > 0 and <= 1000"
    assert not out.exists()


def test_resume_of_a_finished_run_does_nothing(tmp_path, capsys, stopped_run):
    run = copy(stopped_run, tmp_path)
    assert cli.main(["run", "--quiet", "--resume", str(run)]) == 0
    before = snapshot(tmp_path)
    assert cli.main(["run", "--quiet", "--resume", str(run)]) == 0
    assert "already finished" in capsys.readouterr().err
    assert snapshot(tmp_path) == before
