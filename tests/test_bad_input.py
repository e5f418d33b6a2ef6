"""Bad input is refused up front: one table row per case, each run through the
`warpsheet` command line and checked for exit code 2, a single stderr line that
names the field (no traceback), and no output file left behind (or an existing
one left exactly as it was)."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from run_observers import StopAfter

import warpsheet as ws
import warpsheet.core.engine
from warpsheet import cli

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick


class Killed(BaseException):
    pass


# Fixed RK4 steps: checkpoint_every counts steps, and the tests below rely on where they fall.
RESUMABLE_SCENE = ws.Scene(
    ca=0.3,
    kb=1e-2,
    strain=0.02,
    output_every=0.005,
    steady_tol=0.0,
    checkpoint_every=5,
    integrator="rk4",
    mesh=ws.MeshSpec(n=4),
)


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
    (
        "unknown-mesh-key",
        lambda t, o, r, m: [str(write(t / "s.toml", "[mesh]\nsize = 3\n"))],
        "mesh: unknown key 'size'",
    ),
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
    (
        "mesh-not-manifold",
        lambda t, o, r, m: mesh_scene(
            t, [(0, 0, 0), (1, 0, 0), (0.5, 1, 0), (0.5, -1, 0), (0.5, 0.5, 0)], [(0, 1, 2), (0, 1, 3), (0, 1, 4)]
        ),
        "not manifold",
    ),
    (
        "mesh-degenerate-triangle",
        lambda t, o, r, m: mesh_scene(
            t, [(0, 0, 0), (1, 0, 0), (2, 0, 0), (1, 1, 0)], [(0, 1, 3), (1, 2, 3), (0, 1, 2)]
        ),
        "degenerate",
    ),
    (
        "mesh-duplicate-vertices",
        lambda t, o, r, m: mesh_scene(t, [(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 0, 0)], [(0, 1, 2), (0, 2, 3)]),
        "duplicate vertices",
    ),
    (
        "mesh-several-pieces",
        lambda t, o, r, m: mesh_scene(
            t, [(0, 0, 0), (1, 0, 0), (0, 1, 0), (5, 0, 0), (6, 0, 0), (5, 1, 0)], [(0, 1, 2), (3, 4, 5)]
        ),
        "2 separate pieces",
    ),
    (
        "mesh-file-missing",
        lambda t, o, r, m: [str(write(t / "s.toml", '[mesh]\nfile = "nowhere.obj"\n'))],
        "nowhere.obj': no such file",
    ),
    ("scene-file-missing", lambda t, o, r, m: [str(t / "nowhere.toml")], "nowhere.toml': no such file"),
    ("initial-file-missing", lambda t, o, r, m: ["--set", 'initial="nowhere.h5"'], "scene.initial"),
    (
        "initial-file-truncated",
        lambda t, o, r, m: ["--set", f'initial="{truncated_copy(r, t)}"'],
        "not a readable HDF5 file",
    ),
    ("output-dir-missing", lambda t, o, r, m: ["--out", str(t / "no" / "run.h5")], "does not exist"),
    ("output-dir-unwritable", lambda t, o, r, m: ["--out", str(unwritable_dir(t) / "run.h5")], "is not writable"),
    ("output-exists", lambda t, o, r, m: ["--out", str(copy(r, t, "out.h5"))], "exists; pass --overwrite"),
    ("device-missing", lambda t, o, r, m: ["--device", "cuda:3"], "scene.device = 'cuda:3': not available"),
    ("device-unknown", lambda t, o, r, m: ["--device", "tpu"], "scene.device = 'tpu'"),
    ("mesh-too-large-for-memory", lambda t, o, r, m: tiny_memory(m) or ["--set", "mesh.n=100"], "20201 nodes"),
    (
        "resume-changed-scene",
        lambda t, o, r, m: ["--resume", str(copy(r, t)), "--set", "ca=0.25"],
        "ca: stored 0.3, given 0.25",
    ),
    (
        "resume-changed-scene-file",
        lambda t, o, r, m: ["--resume", str(copy(r, t)), str(write(t / "s.toml", "ca = 0.3\nkb = 0.1\n"))],
        "kb: stored",
    ),
    ("resume-other-output", lambda t, o, r, m: ["--resume", str(copy(r, t)), "--out", str(o)], "--out"),
    ("resume-blown-up", lambda t, o, r, m: ["--resume", str(_blown_up(t))], "blew up (a resume would repeat it)"),
    ("resume-truncated", lambda t, o, r, m: ["--resume", str(truncated_copy(r, t))], "not a readable HDF5 file"),
    ("resume-garbage", lambda t, o, r, m: ["--resume", str(_garbage(t))], "not a readable HDF5 file"),
    ("resume-not-a-run", lambda t, o, r, m: ["--resume", str(_foreign(t))], "not a warpsheet run"),
    ("resume-missing", lambda t, o, r, m: ["--resume", str(t / "nowhere.h5")], "nowhere.h5': no such file"),
]


def snapshot(directory: Path) -> dict[str, str]:
    return {
        str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(directory.rglob("*"))
        if p.is_file()
    }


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
    proc = subprocess.run(
        [sys.executable, "-m", "warpsheet", "run", "--set", "ca=-1", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert (
        proc.stderr.strip().splitlines()[-1]
        == "warpsheet: error: scene.ca = -1: must be a finite number > 0 and <= 1000"
    )
    assert not out.exists()


def test_resume_of_a_finished_run_does_nothing(tmp_path, capsys, stopped_run):
    run = copy(stopped_run, tmp_path)
    assert cli.main(["run", "--quiet", "--resume", str(run)]) == 0
    before = snapshot(tmp_path)
    assert cli.main(["run", "--quiet", "--resume", str(run)]) == 0
    assert "already finished" in capsys.readouterr().err
    assert snapshot(tmp_path) == before


# == The whole table: every class of bad input, in-process ==================================
#
# Each row is refused with exit 2, one `warpsheet: error:` line naming the field, dataset or
# flag, and nothing created or changed in the working directory. Rows are built from small
# tables of fields and values, so that each class is covered field by field.


class Reached(BaseException):
    """Raised in place of building the engine: the input passed every up-front check."""


@pytest.fixture
def no_engine(monkeypatch):
    """Accepted input stops where the engine would be built (no kernels, no compute)."""
    import warpsheet.runner

    def stop(self, *args, **kwargs):
        raise Reached

    monkeypatch.setattr(warpsheet.runner.Simulation, "__init__", stop)


def refused(tmp_path, capsys, argv, expected, command="run"):
    """Run `warpsheet COMMAND ARGV` in tmp_path; assert the refusal and that nothing changed."""
    before = snapshot(tmp_path)
    code = cli.main([command, *argv])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("warpsheet: error: "), err
    assert expected in lines[0], lines[0]
    assert snapshot(tmp_path) == before
    return lines[0]


def parser_refused(tmp_path, capsys, argv, flag):
    """A flag value the parser refuses: exit 2 with usage and the flag named, nothing created."""
    before = snapshot(tmp_path)
    with pytest.raises(SystemExit) as stop:
        cli.main(argv)
    err = capsys.readouterr().err
    assert stop.value.code == 2
    assert f"error: argument {flag}" in err.splitlines()[-1], err
    assert "Traceback" not in err
    assert snapshot(tmp_path) == before


# -- numbers: every scene field against values that parse but cannot run -----------------

# Float fields with a finite range (each refuses all of BAD_FLOATS).
FLOAT_FIELDS = (
    "ca",
    "c",
    "phi0",
    "sigma",
    "kappa_lmin",
    "dt",
    "dt_factor",
    "dt_max",
    "dt_bending_factor",
    "strain",
    "rtol",
    "atol",
    "perturb",
    "perturb_inplane",
    "output_every",
    "checkpoint_seconds",
    "steady_tol",
    "steady_window",
    "max_half_length",
)
BAD_FLOATS = {
    "nan": "nan",
    "inf": "inf",
    "-inf": "-inf",
    "near-overflow": "1e308",
    "-near-overflow": "-1.7e308",
    "subnormal": "5e-324",
    "-subnormal": "-4e-320",
    "text": '"fast"',
    "bool": "true",
    "list": "[0.1]",
    "table": "{x = 1}",
}
INT_FIELDS = ("exclusion_rings", "seed", "checkpoint_every")
BAD_INTS = {
    "negative": "-1",
    "fraction": "1.5",
    "float-huge": "1e308",
    "nan": "nan",
    "text": '"3"',
    "bool": "false",
    "beyond-int64": "9223372036854775808",
}
OTHER_BAD = [
    ("kb", "nan"),
    ("kb", "-inf"),
    ("kb", "-1"),
    ("kb", "0"),
    ("kb", "5e-324"),
    ("kb", '"stiff"'),
    ("kb", "true"),
    ("mesh.n", "0"),
    ("mesh.n", "-3"),
    ("mesh.n", "401"),
    ("mesh.n", "2.5"),
    ("mesh.n", '"8"'),
    ("mesh.n", "true"),
    ("mesh.n", "nan"),
    ("mesh.file", '""'),
    ("mesh.file", "3"),
    ("integrator", '"euler"'),
    ("integrator", "4"),
    ("integrator", '""'),
    ("precision", '"float16"'),
    ("precision", "64"),
    ("device", '"tpu"'),
    ("device", '"cuda:x"'),
    ("device", "0"),
    ("device", '""'),
    ("deterministic", "1"),
    ("deterministic", '"yes"'),
    ("initial", '"nowhere"'),
    ("initial", '"x.h5@abc"'),
    ("initial", '"x.h5@nan"'),
    ("initial", '"x.h5@1e999"'),
    ("initial", '"mode:x.h5#-1"'),
    ("initial", '"mode:x.h5#k"'),
    ("initial", "1"),
    ("initial", '""'),
    ("flow", '"vortex"'),
    ("flow", "[[1, 0], [0, -1]]"),
    ("flow", "[[1, 0, 0], [0, 1, 0], [0, 0, 1]]"),
    ("flow", "[[0, 0, 0], [0, 0, 0], [0, 0, 0]]"),
    ("flow", "[[1e308, 0, 0], [0, -1e308, 0], [0, 0, 0]]"),
    ("flow", "[[1, 0, 0], [0, -1, 5e-324], [0, 0, 0]]"),
    ("flow", '[["a", 0, 0], [0, 0, 0], [0, 0, 0]]'),
    ("flow", "[[1e-13, 0, 0], [0, 1e-13, 0], [0, 0, 0]]"),  # tiny but compressible: the trace check is relative
    ("flow", "3"),
]
NUMBER_CASES = (
    [(f, v) for f in FLOAT_FIELDS for v in BAD_FLOATS.values()]
    + [(f, v) for f in INT_FIELDS for v in BAD_INTS.values()]
    + OTHER_BAD
)


@pytest.mark.parametrize("field,value", NUMBER_CASES, ids=[f"{f}={v}" for f, v in NUMBER_CASES])
def test_every_field_refuses_values_that_cannot_run(tmp_path, monkeypatch, capsys, no_engine, field, value):
    monkeypatch.chdir(tmp_path)
    line = refused(tmp_path, capsys, ["--quiet", "--set", f"{field}={value}", "--out", "out.h5"], "scene.")
    named = f"scene.{field}" if field != "mesh.file" else "scene.mesh.file"
    assert named in line or (field.startswith("mesh.") and "scene.mesh" in line), line


def test_the_subnormal_message_says_what_is_wrong():
    with pytest.raises(ws.SceneError, match=r"scene.dt_max = 5e-324: a subnormal number"):
        ws.Scene(dt_max=5e-324)


def test_a_traceless_tensor_of_any_size_is_accepted():
    for size in (1e-12, 1.0, 1e3):
        assert ws.Scene(flow=[[size, 0, 0], [0, -size, 0], [0, 0, 0]]).velocity_gradient[0, 0] == size


# -- cost: steps, pair evaluations, memory and disk estimated and refused up front -------

COST_CASES = [
    ("dt_max-1e-300", ["--set", "integrator=rk4", "--set", "dt_max=1e-300"], "1e+302 steps is more than 1e+08"),
    ("dt-1e-300", ["--set", "integrator=rk4", "--set", "dt=1e-300"], "1e+302 steps is more than 1e+08"),
    ("dt_max-1e-12", ["--set", "integrator=rk4", "--set", "dt_max=1e-12"], "1e+14 steps is more than 1e+08"),
    ("ca-tiny-rk4", ["--set", "integrator=rk4", "--set", "ca=1e-300"], "steps is more than 1e+08"),
    ("ca-tiny-dopri5", ["--set", "ca=1e-300"], "steps is more than 1e+08"),
    ("ca-underflow", ["--set", "integrator=rk4", "--set", "ca=1e-307"], "the step size underflows"),
    ("kb-near-overflow", ["--set", "kb=1e300"], "steps is more than 1e+08"),
    ("kb-huge-rk4", ["--set", "integrator=rk4", "--set", "kb=1e12"], "steps is more than 1e+08"),
    ("output-every-tiny", ["--set", "output_every=1e-300"], "steps is more than 1e+08"),
    ("strain-1e6-rk4", ["--set", "integrator=rk4", "--set", "strain=1e6"], "2e+09 steps is more than 1e+08"),
    (
        "pairs",
        ["--set", "kb=inf", "--set", "mesh.n=100", "--set", "strain=2000"],
        "Stokeslet pair evaluations is more than 1e+15",
    ),
    ("dt_factor-tiny", ["--set", "integrator=rk4", "--set", "dt_factor=1e-200"], "steps is more than 1e+08"),
    (
        "bending-factor-tiny",
        ["--set", "integrator=rk4", "--set", "dt_bending_factor=1e-200"],
        "steps is more than 1e+08",
    ),
]


@pytest.mark.parametrize("argv,expected", [c[1:] for c in COST_CASES], ids=[c[0] for c in COST_CASES])
def test_an_absurd_cost_is_refused_with_the_estimate(tmp_path, monkeypatch, capsys, no_engine, argv, expected):
    monkeypatch.chdir(tmp_path)
    line = refused(tmp_path, capsys, ["--quiet", *argv, "--out", "out.h5"], expected)
    assert "refused before start" in line and "steps" in line and "nodes" in line


def test_allow_costly_lifts_the_step_and_pair_limits_only(tmp_path, monkeypatch, capsys, no_engine):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(Reached):  # passes every check; the engine would be built next
        cli.main(
            [
                "run",
                "--quiet",
                "--allow-costly",
                "--set",
                "kb=inf",
                "--set",
                "mesh.n=100",
                "--set",
                "strain=2000",
                "--out",
                "o.h5",
            ]
        )
    refused(
        tmp_path,
        capsys,
        ["--quiet", "--allow-costly", "--set", "integrator=rk4", "--set", "ca=1e-307", "--out", "o.h5"],
        "the step size underflows",
    )


def test_the_step_estimate_of_fixed_steps_is_the_step_count_of_a_run():
    from warpsheet.core import budget

    scene = ws.Scene(integrator="rk4", strain=0.013, output_every=0.005, steady_tol=0.0, mesh=ws.MeshSpec(n=2))
    result = ws.Simulation(scene).run(progress=False)
    mesh = ws.disc(2)
    est = budget.estimate(scene, mesh.n_nodes, mesh.l_min)
    assert est.steps == result.steps
    assert est.pair_evaluations == result.steps * 4 * mesh.n_nodes**2


@pytest.mark.parametrize("n", [1, 2, 3, 7, 20, 33])
def test_the_disc_estimates_are_its_real_size(n):
    mesh = ws.disc(n)
    spec = ws.MeshSpec(n=n)
    assert spec.estimated_nodes() == mesh.n_nodes
    assert spec.estimated_l_min() == pytest.approx(mesh.l_min, rel=1e-12)


def test_a_run_file_larger_than_the_free_disk_is_refused(tmp_path, monkeypatch, capsys, no_engine):
    import collections
    import shutil

    usage = collections.namedtuple("usage", "total used free")(2**20, 0, 2**20)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage)
    monkeypatch.chdir(tmp_path)
    refused(
        tmp_path,
        capsys,
        ["--quiet", "--set", "output_every=1e-4", "--out", "o.h5"],
        "more than the 1 MiB free where it goes (raise output_every)",
    )


# -- encodings ------------------------------------------------------------------------

ENCODING_CASES = [
    ("latin-1-comment", b"ca = 0.2\n# caf\xe9\n", "not UTF-8 text (byte 0xe9 on line 2)"),
    ("latin-1-value", b'ca = 0.2\ninitial = "r\xe9sum\xe9.h5"\n', "not UTF-8 text (byte 0xe9 on line 2)"),
    ("cp1252-quotes", b"integrator = \x93rk4\x94\n", "not UTF-8 text (byte 0x93 on line 1)"),
    ("utf-16", "ca = 0.2\n".encode("utf-16"), "not UTF-8 text (byte 0xff on line 1)"),
    ("truncated-utf-8", b"# \xe2\x82\nca = 0.2\n", "not UTF-8 text"),
    ("nul-bytes", b"ca = 0.2\x00\n", "TOML syntax error"),
    ("binary", bytes(range(256)), "not UTF-8 text"),
    ("deep-nesting", b"ca = " + b"[" * 100000 + b"]" * 100000 + b"\n", "nested too deeply"),
]


@pytest.mark.parametrize("data,expected", [c[1:] for c in ENCODING_CASES], ids=[c[0] for c in ENCODING_CASES])
def test_scene_files_that_are_not_utf8_toml(tmp_path, monkeypatch, capsys, no_engine, data, expected):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_bytes(data)
    refused(tmp_path, capsys, ["--quiet", "s.toml", "--out", "out.h5"], expected)


@pytest.mark.parametrize("data,expected", [c[1:] for c in ENCODING_CASES[:4]], ids=[c[0] for c in ENCODING_CASES[:4]])
def test_sweep_files_that_are_not_utf8(tmp_path, monkeypatch, capsys, data, expected):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sweep.toml").write_bytes(data)
    line = refused(tmp_path, capsys, ["sweep.toml", "--out", "out"], expected, command="sweep")
    assert "sweep file" in line


def test_a_utf8_byte_order_mark_is_accepted(tmp_path, capsys):
    (tmp_path / "s.toml").write_bytes(b"\xef\xbb\xbfca = 0.25\n")
    assert cli.main(["run", "--show-scene", str(tmp_path / "s.toml")]) == 0
    assert "ca = 0.25" in capsys.readouterr().out


def test_a_huge_scene_file_is_refused_unread(tmp_path, monkeypatch, capsys, no_engine):
    monkeypatch.chdir(tmp_path)
    with open(tmp_path / "s.toml", "wb") as f:
        f.truncate(5 * 2**20)  # sparse: 5 MiB of NULs
    refused(tmp_path, capsys, ["--quiet", "s.toml", "--out", "out.h5"], "more than the 4 MiB")


@pytest.mark.parametrize("comment", [b"# caf\xe9 cr\xe8me", b"# \x93quoted\x94", b"o sheet_\xe9t\xe9", b"# \xff\xfe"])
def test_an_obj_with_8_bit_comments_loads(tmp_path, comment):
    from warpsheet.core import mesh as meshes

    text = (
        "\n".join(f"v {x} {y} {z}" for x, y, z in FAN).encode()
        + b"\n"
        + comment
        + b"\n"
        + "\n".join(f"f {a + 1} {b + 1} {c + 1}" for a, b, c in FAN_FACES).encode()
        + b"\n"
    )
    (tmp_path / "m.obj").write_bytes(text)
    mesh = meshes.load(tmp_path / "m.obj")
    assert mesh.n_nodes == 5 and mesh.n_triangles == 4


# -- meshes ---------------------------------------------------------------------------

SQUARE = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
GRID = [(x, y, 0) for y in range(3) for x in range(3)]
GRID_FACES = [(0, 1, 4), (0, 4, 3), (1, 2, 5), (1, 5, 4), (3, 4, 7), (3, 7, 6), (4, 5, 8), (4, 8, 7)]


def scaled(vertices, factor):
    return [(x * factor, y * factor, z * factor) for x, y, z in vertices]


MESH_CASES = [
    (
        "sliver-area-1e-9",
        [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0.5, 0.5 + 1e-9, 0)],
        [(0, 1, 3), (0, 3, 2), (1, 2, 3)],
        "sliver triangles",
    ),
    (
        "sliver-quality-0.005",
        [(0, 0, 0), (1, 0, 0), (0.5, 0.003, 0), (0.5, -1, 0)],
        [(0, 2, 1), (0, 1, 3)],
        "sliver triangles",
    ),
    ("duplicate-face", SQUARE, [(0, 1, 2), (0, 2, 3), (0, 1, 2)], "duplicate triangles"),
    ("duplicate-face-reversed", SQUARE, [(0, 1, 2), (0, 2, 3), (2, 1, 0)], "duplicate triangles"),
    ("duplicate-face-in-grid", GRID, GRID_FACES + [GRID_FACES[3]], "duplicate triangles"),
    ("vertex-twice-in-a-triangle", SQUARE, [(0, 1, 2), (0, 2, 2), (0, 2, 3)], "use one vertex twice"),
    ("scale-1e-6", scaled(FAN, 1e-6), FAN_FACES, "lengths are in units of the disc radius a"),
    ("scale-1e6", scaled(FAN, 1e6), FAN_FACES, "lengths are in units of the disc radius a"),
    ("scale-1e300", scaled(FAN, 1e300), FAN_FACES, "lengths are in units of the disc radius a"),
    ("bowtie", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (-1, 0, 0), (-1, -1, 0)], [(0, 1, 2), (0, 3, 4)], "2 separate pieces"),
    (
        "two-fans-at-a-point",
        FAN + [(2, 0, 0), (1, 1, 0), (2, 1, 0)],
        FAN_FACES + [(1, 5, 7), (1, 7, 6)],
        "2 separate pieces",
    ),
    ("folded", [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)], [(0, 1, 2), (0, 1, 3)], "not flat"),
    ("nan-vertex", [(0, 0, 0), (1, 0, 0), (0, float("nan"), 0)], [(0, 1, 2)], "NaN or infinity"),
]


@pytest.mark.parametrize("vertices,faces,expected", [c[1:] for c in MESH_CASES], ids=[c[0] for c in MESH_CASES])
def test_meshes_that_cannot_be_simulated(tmp_path, monkeypatch, capsys, no_engine, vertices, faces, expected):
    monkeypatch.chdir(tmp_path)
    argv = mesh_scene(tmp_path, vertices, faces)
    line = refused(tmp_path, capsys, ["--quiet", *argv, "--out", "out.h5"], expected)
    assert "mesh.file = " in line


MESH_TEXT_CASES = [
    ("empty.obj", b"", "mesh.file"),
    ("no-faces.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "mesh.file"),
    ("index-out-of-range.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n", "mesh.file"),
    ("garbage.obj", bytes(range(256)) * 8, "mesh.file"),
    ("garbage.stl", b"\x00" * 80 + (10**6).to_bytes(4, "little") + b"\x00" * 100, "mesh.file"),
    ("garbage.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n", "mesh.file"),
    ("huge-header.off", b"OFF\n10000000 1 0\n0 0 0\n", "10000000 vertices, more than the 320801"),
    (
        "huge-header.ply",
        b"ply\nformat ascii 1.0\nelement vertex 99999999\nproperty float x\nend_header\n",
        "99999999 vertices, more than the 320801",
    ),
    ("huge-binary.stl", b"\x00" * 80 + (10**7).to_bytes(4, "little"), "30000000 vertices, more than the 320801"),
    ("unknown.xyz", b"0 0 0\n", "mesh.file"),
]


@pytest.mark.parametrize("name,data,expected", MESH_TEXT_CASES, ids=[c[0] for c in MESH_TEXT_CASES])
def test_mesh_files_that_do_not_hold_a_sheet(tmp_path, monkeypatch, capsys, no_engine, name, data, expected):
    monkeypatch.chdir(tmp_path)
    (tmp_path / name).write_bytes(data)
    write(tmp_path / "scene.toml", f'ca = 0.2\n[mesh]\nfile = "{name}"\n')
    refused(tmp_path, capsys, ["--quiet", "scene.toml", "--out", "out.h5"], expected)


def test_a_mesh_file_over_the_node_limit_is_refused_before_it_is_parsed(tmp_path, monkeypatch, capsys):
    import trimesh

    monkeypatch.chdir(tmp_path)
    (tmp_path / "big.obj").write_bytes(b"v 0 0 0\n" * 400_000 + b"f 1 2 3\n")
    write(tmp_path / "scene.toml", 'ca = 0.2\n[mesh]\nfile = "big.obj"\n')

    def never(*args, **kwargs):
        raise AssertionError("trimesh parsed a file the vertex count refuses")

    monkeypatch.setattr(trimesh, "load", never)  # the refusal comes from the header count, not a parse
    refused(tmp_path, capsys, ["--quiet", "scene.toml", "--out", "out.h5"], "400000 vertices, more than the 320801")


# -- damaged but openable run files ---------------------------------------------------


def _edit(run: Path, tmp: Path, change) -> Path:
    path = copy(run, tmp, "damaged.h5")
    with h5py.File(path, "r+") as f:
        change(f)
    return path


def _replace(name, data):
    def change(f):
        del f[name]
        f[name] = data

    return change


def _resize(name, rows):
    return lambda f: f[name].resize(rows, axis=0)


def _set_value(name, index, value):
    def change(f):
        data = f[name][()]
        data[index] = value
        f[name][...] = data

    return change


def _del_attr(name):
    def change(f):
        del f.attrs[name]

    return change


DAMAGES = [
    *[
        (
            f"deleted-{name.replace('/', '-')}",
            (lambda n: lambda f: f.__delitem__(n))(name),
            f"dataset /{name} is missing",
        )
        for name in (
            "mesh/reference",
            "mesh/triangles",
            "trajectory/strain",
            "observables/strain",
            "observables/half_length",
            "observables/dipole",
            "observables/dipole_eigenvalues",
        )
    ],
    (
        "positions-resized-1e13",
        _resize("trajectory/positions", 10**13),
        "dataset /trajectory/positions has shape (10000000000000",
    ),
    (
        "strain-resized-1e13",
        _resize("trajectory/strain", 10**13),
        "dataset /trajectory/strain has shape (10000000000000,)",
    ),
    (
        "all-frames-resized-1e13",
        lambda f: [
            f[k].resize(10**13, axis=0)
            for k in (
                "trajectory/strain",
                "trajectory/positions",
                "observables/strain",
                "observables/half_length",
                "observables/dipole",
                "observables/dipole_eigenvalues",
            )
        ],
        "bytes are stored (the file is damaged)",
    ),
    ("triangle-index-too-large", _set_value("mesh/triangles", (0, 0), 10**6), "/mesh/triangles indexes node 1000000"),
    ("triangle-index-negative", _set_value("mesh/triangles", (0, 1), -5), "/mesh/triangles indexes node -5"),
    (
        "triangles-as-floats",
        lambda f: _replace("mesh/triangles", f["mesh/triangles"][()].astype("f8"))(f),
        "/mesh/triangles holds float64, not integers",
    ),
    ("reference-nan", _set_value("mesh/reference", (2, 0), np.nan), "/mesh/reference holds NaN or infinity"),
    ("reference-wrong-shape", _replace("mesh/reference", np.zeros((4, 2))), "/mesh/reference must have shape (N, 3)"),
    ("strain-inf", _set_value("trajectory/strain", 0, np.inf), "/trajectory/strain holds NaN or infinity"),
    (
        "dipole-wrong-shape",
        lambda f: _replace("observables/dipole", np.zeros((f["trajectory/strain"].shape[0], 2, 2)))(f),
        "dataset /observables/dipole has shape",
    ),
    ("scene-attribute-deleted", _del_attr("scene"), "not a warpsheet run"),
    ("scene-attribute-a-number", lambda f: f.attrs.__setitem__("scene", 3), "attribute scene must be TOML text"),
    (
        "trajectory-a-group",
        lambda f: (f.__delitem__("trajectory/strain"), f.create_group("trajectory/strain")),
        "dataset /trajectory/strain is missing",
    ),
]
DAMAGE_COMMANDS = {
    "initial": lambda p: ["run", "--quiet", "--set", f'initial="{p}"', "--out", "out.h5"],
    "resume": lambda p: ["run", "--quiet", "--resume", str(p)],
    "info": lambda p: ["info", str(p)],
}
DAMAGE_CASES = [(cmd, *d) for cmd in DAMAGE_COMMANDS for d in DAMAGES]


@pytest.mark.parametrize(
    "command,damage,expected", [c[:1] + c[2:] for c in DAMAGE_CASES], ids=[f"{c[0]}-{c[1]}" for c in DAMAGE_CASES]
)
def test_damaged_run_files_name_the_dataset(
    tmp_path, monkeypatch, capsys, stopped_run, no_engine, command, damage, expected
):
    monkeypatch.chdir(tmp_path)
    path = _edit(stopped_run, tmp_path, damage)
    argv = DAMAGE_COMMANDS[command](path.name)
    refused(tmp_path, capsys, argv[1:], expected, command=argv[0])


FRAME_CASES = [
    ("below-range", "@-1", "no frame at strain -1; its frames cover strain 0 to"),
    ("above-range", "@1000", "no frame at strain 1000; its frames cover strain 0 to"),
    ("just-above", "@0.0051", "no frame at strain 0.0051"),
]


@pytest.mark.parametrize("suffix,expected", [c[1:] for c in FRAME_CASES], ids=[c[0] for c in FRAME_CASES])
def test_an_initial_strain_outside_the_run_is_refused(
    tmp_path, monkeypatch, capsys, no_engine, stopped_run, suffix, expected
):
    monkeypatch.chdir(tmp_path)
    run = copy(stopped_run, tmp_path)
    line = refused(tmp_path, capsys, ["--quiet", "--set", f'initial="{run.name}{suffix}"', "--out", "o.h5"], expected)
    assert line.startswith("warpsheet: error: scene.initial")


def test_an_initial_strain_inside_the_run_reads_the_nearest_frame(stopped_run):
    from warpsheet.io.runfile import read_frame

    with h5py.File(stopped_run, "r") as f:
        strains, positions = f["trajectory/strain"][()], f["trajectory/positions"][()]
    assert strains[-1] == pytest.approx(0.005)  # the table above relies on this range
    np.testing.assert_array_equal(read_frame(stopped_run, strains[1] - 1e-3), positions[1])
    np.testing.assert_array_equal(read_frame(stopped_run, strains[-1]), positions[-1])


NAN_STATES = [("nan", np.nan), ("inf", np.inf), ("-inf", -np.inf)]


@pytest.mark.parametrize("value", [v for _, v in NAN_STATES], ids=[k for k, _ in NAN_STATES])
@pytest.mark.parametrize("frame", [0, -1], ids=["first-frame", "last-frame"])
def test_non_finite_positions_in_a_state_read_are_refused(
    tmp_path, monkeypatch, capsys, no_engine, stopped_run, value, frame
):
    monkeypatch.chdir(tmp_path)
    path = _edit(stopped_run, tmp_path, _set_value("trajectory/positions", (frame, 3, 1), value))
    strain = "@0" if frame == 0 else ""
    refused(
        tmp_path,
        capsys,
        ["--quiet", "--set", f'initial="{path.name}{strain}"', "--out", "o.h5"],
        "of /trajectory/positions holds NaN or infinity",
    )


def test_a_stability_file_with_a_deleted_dataset_names_it(tmp_path):
    from warpsheet.io.modes import MODE_FILE_KIND, seeded_state

    path = tmp_path / "modes.h5"
    with h5py.File(path, "w") as f:
        f.attrs["kind"] = MODE_FILE_KIND
        f["stability/modes"] = np.ones((2, 5))
    with pytest.raises(ws.SceneError, match=r"dataset /steady/positions is missing"):
        seeded_state(path, 0, 1e-3, 5)
    with h5py.File(path, "r+") as f:
        f.create_dataset("steady/positions", (5, 3), dtype="f8", maxshape=(None, 3), chunks=True)
        f["steady"].attrs["normal"] = [0.0, 1.0, 0.0]
        f["steady/positions"].resize(10**12, axis=0)
    with pytest.raises(ws.SceneError, match=r"dataset /steady/positions has shape \(1000000000000, 3\)"):
        seeded_state(path, 0, 1e-3, 5)


# -- disk full -------------------------------------------------------------------------


@pytest.mark.parametrize("errno_name", ["ENOSPC", "EDQUOT", "EFBIG", "EIO"])
def test_a_refused_commit_leaves_the_file_at_its_last_commit(tmp_path, monkeypatch, stopped_run, errno_name):
    import errno
    import os as _os

    from warpsheet.io import atomic
    from warpsheet.io.errors import StorageError

    run = copy(stopped_run, tmp_path)
    before = run.read_bytes()
    code = getattr(errno, errno_name)

    def full(fd, data, mode):
        _os.write(fd, bytes(data)[:100])  # a part was written, then the file system said no
        raise OSError(code, _os.strerror(code))

    monkeypatch.setattr(atomic, "_write_file", full)
    with pytest.raises(StorageError, match=rf"a commit failed \({_os.strerror(code)}\); the file is intact"):
        with atomic.atomic_update(run) as f:
            f.attrs["x"] = 1
    assert run.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]  # no temporary left


# -- refused commands create nothing; flags ---------------------------------------------


def test_usd_onto_the_run_file_creates_nothing(tmp_path, monkeypatch, capsys, no_engine):
    monkeypatch.chdir(tmp_path)
    refused(tmp_path, capsys, ["--quiet", "--usd", "x.usda", "--out", "x.usda"], "--usd 'x.usda' is also the run file")
    refused(tmp_path, capsys, ["--quiet", "--usd", "./x.usda", "--out", "x.usda"], "is also the run file")
    refused(
        tmp_path, capsys, ["--quiet", "--out", "run.h5", "--usd", "run.png"], "the snapshot 'run.png' is also --usd"
    )


def test_sweep_out_onto_a_file_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    write(tmp_path / "sweep.toml", "ca = 0.2\nstrain = 0.01\n[mesh]\nn = 2\n")
    write(tmp_path / "taken", "a file\n")
    refused(tmp_path, capsys, ["sweep.toml", "--out", "taken"], "is a file, not a directory", command="sweep")
    refused(tmp_path, capsys, ["sweep.toml", "--out", "taken/sub"], "is a file, not a directory", command="sweep")


SWEEP_OPTION_CASES = ["workers = 0", "workers = -2", 'workers = "4"', "threads_per_run = 1.5", "threads_per_run = true"]


@pytest.mark.parametrize("option", SWEEP_OPTION_CASES)
def test_sweep_options_are_checked(tmp_path, monkeypatch, capsys, option):
    monkeypatch.chdir(tmp_path)
    write(tmp_path / "sweep.toml", f"ca = 0.2\n[mesh]\nn = 2\n[sweep]\n{option}\n")
    refused(tmp_path, capsys, ["sweep.toml", "--out", "out"], f"sweep.{option.split()[0]} = ", command="sweep")


def test_an_unreachable_scheduler_creates_nothing(tmp_path, monkeypatch, capsys):
    from warpsheet.study import sweep

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sweep, "CONNECT_SECONDS", 1.0)
    write(tmp_path / "sweep.toml", "ca = 0.2\nstrain = 0.01\n[mesh]\nn = 2\n")
    refused(
        tmp_path,
        capsys,
        ["sweep.toml", "--out", "out", "--scheduler", "tcp://127.0.0.1:9"],
        "--scheduler tcp://127.0.0.1:9: cannot connect",
        command="sweep",
    )


FLAG_CASES = [
    (["run", "--threads", "0"], "--threads"),
    (["run", "--threads", "-2"], "--threads"),
    (["run", "--threads", "two"], "--threads"),
    (["run", "--out", ""], "--out"),
    (["run", "--out", " "], "--out"),
    (["run", "--out", "a\nb.h5"], "--out"),
    (["run", "--usd", ""], "--usd"),
    (["run", "--resume", ""], "--resume"),
    (["run", ""], "scene"),
    (["sweep", "s.toml", "--out", "o", "--workers", "0"], "--workers"),
    (["sweep", "s.toml", "--out", ""], "--out"),
    (["ramp", "--values", "0.1,0.2", "--out", "o", "--threads", "0"], "--threads"),
    (["ramp", "--values", "0.1,0.2", "--out", "o", "--refine", "-1"], "--refine"),
    (["ramp", "--values", "0.1,0.2", "--out", "o", "--jump", "nan"], "--jump"),
    (["ramp", "--values", "0.1,0.2", "--out", "o", "--stretch-to", "-1"], "--stretch-to"),
    (["stability", "r.h5", "--k", "0"], "--k"),
    (["stability", "r.h5", "--tau", "0"], "--tau"),
    (["stability", "r.h5", "--tau", "inf"], "--tau"),
    (["stability", "r.h5", "--eps", "nan"], "--eps"),
    (["stability", "r.h5", "--ncv", "-1"], "--ncv"),
    (["stability", "r.h5", "--tol", "-1e-7"], "--tol"),
    (["stability", "r.h5", "--threads", "0"], "--threads"),
    (["stability", "r.h5", "--out", ""], "--out"),
    (["field", "r.h5", "--resolution", "1"], "--resolution"),
    (["field", "r.h5", "--resolution", "100000"], "--resolution"),
    (["field", "r.h5", "--extent", "-1"], "--extent"),
    (["field", "r.h5", "--strain", "nan"], "--strain"),
    (["permeation", "r.h5", "--relax", "-0.1"], "--relax"),
    (["permeation", "r.h5", "--strain", "inf"], "--strain"),
    (["steady", "s.toml", "--max-iter", "0"], "--max-iter"),
    (["steady", "s.toml", "--warmup", "-1"], "--warmup"),
    (["continue", "s.toml", "--param", "ca", "--from", "nan", "--to", "0.3"], "--from"),
    (["continue", "s.toml", "--param", "ca", "--from", "0.2", "--to", "0.3", "--ds", "0"], "--ds"),
    (["continue", "s.toml", "--param", "ca", "--from", "0.2", "--to", "0.3", "--max-points", "0"], "--max-points"),
    (["movie", "r.h5", "--every", "0"], "--every"),
    (["movie", "r.h5", "--fps", "0"], "--fps"),
    (["export", "r.h5", "--usd", "o.usda", "--fps", "-24"], "--fps"),
    (["export", "r.h5", "--usd", "o.usda", "--meters-per-unit", "0"], "--meters-per-unit"),
]


@pytest.mark.parametrize("argv,flag", FLAG_CASES, ids=[" ".join(a[:1] + a[-2:]) for a, _ in FLAG_CASES])
def test_flag_values_the_parser_refuses(tmp_path, monkeypatch, capsys, argv, flag):
    monkeypatch.chdir(tmp_path)
    parser_refused(tmp_path, capsys, argv, flag)


SET_SYNTAX_CASES = [
    ("ca=0.2\nkb=1", "contains a control character"),
    ("ca=0.2\rkb=1", "contains a control character"),
    ("ca\t=0.2", "contains a control character"),
    ("ca=\x00", "contains a control character"),
    ("=0.2", "is not a field name"),
    ("1ca=0.2", "is not a field name"),
    ("c a=0.2", "is not a field name"),
    ("ca-x=1", "is not a field name"),
    ("mesh..n=2", "is not a field name"),
    ("mesh.n.x=2", "is not a field name"),
    ("flow.x=1", "only the mesh table has sub-keys"),
    ("mesh.size=2", "mesh: unknown key 'size'"),
    ("speed=1", "unknown key 'speed'"),
    ("Ca=0.2", "unknown key 'Ca'"),
    ("ca", "expected key=value"),
    ("ca=" + "[" * 5000, "scene.ca = "),
]


@pytest.mark.parametrize("item,expected", SET_SYNTAX_CASES, ids=[repr(c[0])[:30] for c in SET_SYNTAX_CASES])
def test_set_items_that_are_not_one_field(tmp_path, monkeypatch, capsys, no_engine, item, expected):
    monkeypatch.chdir(tmp_path)
    refused(tmp_path, capsys, ["--quiet", "--set", item, "--out", "o.h5"], expected)


# -- one rule for relative paths ---------------------------------------------------------


def test_initial_and_mesh_file_are_relative_to_the_scene_file(tmp_path, monkeypatch):
    (tmp_path / "scenes").mkdir()
    (tmp_path / "elsewhere").mkdir()
    write(tmp_path / "scenes" / "s.toml", 'initial = "runs/a.h5@0.5"\n[mesh]\nfile = "sheet.obj"\n')
    monkeypatch.chdir(tmp_path / "elsewhere")
    scene = ws.Scene.from_toml(Path("../scenes/s.toml"))
    assert scene.initial == f"{(tmp_path / 'scenes' / 'runs' / 'a.h5').resolve()}@0.5"
    assert scene.mesh.file == str((tmp_path / "scenes" / "sheet.obj").resolve())
    # --set values are typed here: relative to the working directory.
    scene = ws.Scene.from_toml(tmp_path / "scenes" / "s.toml", ['initial="b.h5"', 'mesh.file="m.obj"'])
    assert scene.initial == str((tmp_path / "elsewhere" / "b.h5").resolve())
    assert scene.mesh.file == str((tmp_path / "elsewhere" / "m.obj").resolve())
    mode = ws.Scene.from_toml(tmp_path / "scenes" / "s.toml", ['initial="mode:st.h5#2"', "kb=1e-3"])
    assert mode.initial == f"mode:{(tmp_path / 'elsewhere' / 'st.h5').resolve()}#2"


def test_sweeps_resolve_paths_by_the_same_rule(tmp_path, monkeypatch):
    from warpsheet.study.sweep import load_sweep, scene_for

    (tmp_path / "sweeps").mkdir()
    write(tmp_path / "sweeps" / "sw.toml", 'initial = "runs/a.h5"\n[mesh]\nfile = "sheet.obj"\n[grid]\nca = [0.2]\n')
    monkeypatch.chdir(tmp_path)
    spec = load_sweep(tmp_path / "sweeps" / "sw.toml")
    from_sweep = scene_for(spec, spec.points()[0])
    write(tmp_path / "sweeps" / "s.toml", 'initial = "runs/a.h5"\n[mesh]\nfile = "sheet.obj"\n')
    from_scene = ws.Scene.from_toml(tmp_path / "sweeps" / "s.toml")
    assert (from_sweep.initial, from_sweep.mesh.file) == (from_scene.initial, from_scene.mesh.file)


# -- signals during start-up ---------------------------------------------------------------


def _in_our_code(pid: int) -> bool:
    """NumPy is mapped: the process is importing the command line (past `python -m`'s own start-up,
    whose first ~50 ms keep Python's default handlers, and past __main__'s handler)."""
    try:
        return "_multiarray_umath" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def _default_sigint():
    # A shell starts background jobs (`pytest ... &`, some CI runners) with SIGINT ignored, and
    # Python then installs no KeyboardInterrupt for it: give the child Ctrl-C's usual meaning.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _launcher(kind: str) -> list[str]:
    if kind == "module":
        return [sys.executable, "-m", "warpsheet"]
    script = Path(sys.executable).parent / "warpsheet"  # the installed console script
    if not script.exists():
        pytest.skip("no installed `warpsheet` script beside this Python")
    return [str(script)]


@pytest.mark.parametrize("delay", [0.0, 0.3, 0.6, 1.0, 2.5])
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
@pytest.mark.parametrize("launcher", ["module", "script"])
def test_a_signal_during_start_up_exits_130_without_a_traceback(tmp_path, launcher, sig, delay):
    """Imports, input checks, Warp loading, kernels: a stop at any of these moments is exit 130, one line.
    (Before warpsheet held stops during extension-module loads, one that landed in SciPy's or
    h5py's initialisation was swallowed there, and the run went on to the end: exit 0.)"""
    proc = subprocess.Popen(
        _launcher(launcher)
        + [
            "run",
            "--quiet",
            "--set",
            "mesh.n=2",
            "--set",
            "strain=1000",
            "--set",
            "integrator=rk4",
            "--set",
            "kb=inf",
            "--out",
            "out.h5",
        ],
        cwd=tmp_path,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
    )
    t0 = time.monotonic()
    while not _in_our_code(proc.pid) and proc.poll() is None and time.monotonic() - t0 < 60:
        time.sleep(0.001)
    time.sleep(delay)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert "interrupted" in err.strip().splitlines()[-1]
    # No commit temporary. The run file, if created, is a complete commit; a signal that comes
    # once the loop runs (on a fast machine 2.5 s is past start-up) also leaves its pictures.
    leftovers = [p.name for p in tmp_path.iterdir() if p.name not in ("out.h5", "out.usdc", "out.png")]
    assert leftovers == []
