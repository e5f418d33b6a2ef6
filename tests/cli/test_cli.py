"""Tests of warpsheet/cli/: bad input gives exit code 2 and one line (no traceback,
no output file), and `warpsheet run` writes a run file with the layout documented
in the README, which `warpsheet info` describes."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import warp as wp

import warpsheet as ws
from warpsheet.cli import main
from warpsheet.core.model import Model

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick

REPO = Path(__file__).resolve().parents[2]
TINY = "strain = 0.01\noutput_every = 0.005\n[mesh]\nn = 4\n"

BAD_SCENES = {
    "ca": ("ca = -1\n", "scene.ca"),
    "kb": ("kb = 0\n", "scene.kb"),
    "c": ("c = 3.0\n", "scene.c"),
    "flow": ('flow = "swirl"\n', "scene.flow"),
    "traceless": ("flow = [[1, 0, 0], [0, 0, 0], [0, 0, 0]]\n", "scene.flow"),
    "mesh.n": ("[mesh]\nn = 0\n", "scene.mesh.n"),
    "precision": ('precision = "float16"\n', "scene.precision"),
    "unknown": ("cax = 0.2\n", "unknown key 'cax'"),
    "syntax": ("ca = = 1\n", "TOML syntax error"),
    "mesh.file": ('[mesh]\nfile = "missing.obj"\n', "mesh.file"),
}


def assert_one_error_line(err: str, names: str):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("warpsheet: error: ") and names in lines[0]
    assert "Traceback" not in err


@pytest.mark.parametrize("case", list(BAD_SCENES))
def test_bad_scene_exits_2_with_one_line(tmp_path, capsys, case):
    text, names = BAD_SCENES[case]
    scene = tmp_path / "bad.toml"
    scene.write_text(text)
    out = tmp_path / "bad.h5"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 2
    captured = capsys.readouterr()
    assert_one_error_line(captured.err, names)
    assert captured.out == ""
    assert not out.exists()


@pytest.mark.parametrize(
    "argv, names",
    [
        (["run", "--set", "c=5"], "scene.c"),
        (["run", "--set", "mesh.n=-1"], "scene.mesh.n"),
        (["run", "--set", "nonsense"], "expected key=value"),
        (["run", "no-such-scene.toml"], "no such file"),
        (["run", "--device", "tpu"], "scene.device"),
        (["info", "no-such-run.h5"], "no such file"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys, argv, names):
    out = tmp_path / "x.h5"
    full = argv + (["--out", str(out), "--quiet"] if argv[0] == "run" else [])
    assert main(full) == 2
    assert_one_error_line(capsys.readouterr().err, names)
    assert not out.exists()


def test_non_flat_mesh_file_exits_2(tmp_path, capsys):
    mesh = ws.disc(4)
    bumped = mesh.vertices.copy()
    bumped[:, 1] = 0.2 * bumped[:, 0] ** 2
    mesh.export(tmp_path / "bumped.obj", positions=bumped)
    (tmp_path / "scene.toml").write_text('[mesh]\nfile = "bumped.obj"\n')
    assert main(["run", str(tmp_path / "scene.toml"), "--out", str(tmp_path / "x.h5"), "--quiet"]) == 2
    assert_one_error_line(capsys.readouterr().err, "not flat")
    assert not (tmp_path / "x.h5").exists()


def test_missing_cuda_device_exits_2(tmp_path, capsys):
    wp.init()
    if wp.is_cuda_available():
        pytest.skip("this machine has a CUDA device")
    assert main(["run", "--set", "mesh.n=4", "--device", "cuda", "--out", str(tmp_path / "x.h5"), "--quiet"]) == 2
    err = capsys.readouterr().err
    # (Warp itself may warn once about the missing driver; our message is the one error line)
    errors = [line for line in err.splitlines() if line.startswith("warpsheet: error: ")]
    assert len(errors) == 1 and "scene.device = 'cuda'" in errors[0] and "Traceback" not in err
    assert not (tmp_path / "x.h5").exists()


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "taken.h5"
    out.write_bytes(b"precious")
    assert main(["run", "--set", "strain=0.01", "--out", str(out), "--quiet"]) == 2
    assert_one_error_line(capsys.readouterr().err, "exists")
    assert out.read_bytes() == b"precious"


def subprocess_env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    return env


def test_python_m_warpsheet_refuses_a_bad_scene(tmp_path):
    scene = tmp_path / "bad.toml"
    scene.write_text("ca = -1\n")
    out = tmp_path / "bad.h5"
    proc = subprocess.run(
        [sys.executable, "-m", "warpsheet", "run", str(scene), "--out", str(out)],
        capture_output=True,
        text=True,
        env=subprocess_env(),
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 2
    assert_one_error_line(proc.stderr, "scene.ca")
    assert not out.exists()


def check_run_file(path: Path, scene: ws.Scene, stiff: bool):
    """The layout of the README's 'Run files (HDF5)' table."""
    mesh = ws.disc(scene.mesh.n)
    n, m = mesh.n_nodes, mesh.n_triangles
    with h5py.File(path) as f:
        assert f["mesh/triangles"].shape == (m, 3) and f["mesh/triangles"].dtype == np.int32
        np.testing.assert_array_equal(f["mesh/triangles"][:], mesh.triangles)
        np.testing.assert_array_equal(f["mesh/reference"][:], mesh.vertices)
        strain = f["trajectory/strain"][:]
        t = len(strain)
        assert t == 3  # strain 0, 0.005, 0.01
        np.testing.assert_allclose(strain, [0.0, 0.005, 0.01])
        positions = f["trajectory/positions"][:]
        assert positions.shape == (t, n, 3)
        np.testing.assert_allclose(positions.mean(axis=1), 0.0, atol=1e-14)  # centroid at the origin
        np.testing.assert_array_equal(f["observables/strain"][:], strain)
        half = f["observables/half_length"][:]
        assert half.shape == (t,)
        np.testing.assert_allclose(half, 0.5 * np.ptp(positions[:, :, 2], axis=1))
        dipole = f["observables/dipole"][:]
        eig = f["observables/dipole_eigenvalues"][:]
        assert dipole.shape == (t, 3, 3) and eig.shape == (t, 3)
        np.testing.assert_allclose(eig, np.linalg.eigvalsh(0.5 * (dipole + dipole.transpose(0, 2, 1))), atol=1e-14)
        assert "last_good" not in f
        # D = -sum F_i X_i^T with F the elastic force of the saved state
        model = Model([scene], mesh, "cpu")
        x = wp.array(positions[-1], dtype=model.types.vec3, device="cpu")
        force = wp.zeros_like(x)
        model.forces(x, force)
        np.testing.assert_allclose(dipole[-1], -force.numpy().T @ positions[-1], atol=1e-12 * np.abs(dipole[-1]).max())
        assert dipole[-1][2, 2] > 0 and eig[-1][-1] > 0  # a stretched sheet pulls its tips inwards
        a = dict(f.attrs)
        assert ws.Scene.from_dict(ws.Scene.parse_toml_text(a["scene"])) == scene
        assert a["warpsheet_version"] == ws.__version__ and a["warp_version"] == wp.__version__
        assert a["device"] == "cpu" and a["precision"] == scene.precision
        assert a["status"] == "finished" and a["stop_reason"] == "strain"
        # fixed RK4: 0.01 / 5e-4 steps; adaptive: what the file's per-frame count says
        assert a["steps"] == (20 if scene.integrator == "rk4" else f["observables/steps"][-1]) > 0
        assert float(a["wall_time"]) > 0
        left_out = " ".join(a["left_out"])
        assert ("bending" in left_out) == stiff and ("repulsion" in left_out) == stiff
        assert any("elastic" in term for term in a["active_terms"])
    if stiff:
        assert np.all(positions[:, :, 1] == 0.0)
        assert half[0] == 1.0
    else:
        assert np.abs(positions[:, :, 1]).max() > 0  # the out-of-plane perturbation


def test_run_writes_a_well_formed_file_and_info_prints_it(tmp_path, capsys):
    # A tiny flexible sheet: the embedded default scene, cut down with --set.
    flexible = tmp_path / "flexible.h5"
    # (integrator=rk4: the file's step count below is that of fixed steps; the main job's is adaptive)
    argv = [
        "run",
        "--set",
        "strain=0.01",
        "--set",
        "output_every=0.005",
        "--set",
        "mesh.n=4",
        "--set",
        "integrator=rk4",
        "--out",
        str(flexible),
        "--device",
        "cpu",
        "--quiet",
    ]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "done: ran to the end strain" in err and "active terms" in err and "kernels ready in" in err
    # The main job leaves a movie and a picture beside its run file, and says where.
    for picture in (flexible.with_suffix(".usdc"), flexible.with_suffix(".png")):
        assert picture.is_file() and picture.stat().st_size > 0 and str(picture) in err
    with h5py.File(flexible) as f:
        scene = ws.Scene.from_dict(ws.Scene.parse_toml_text(f.attrs["scene"]))
    assert not scene.stiff and scene.mesh.n == 4
    check_run_file(flexible, scene, stiff=False)

    # A tiny stiff sheet from a scene file, at the scene defaults (adaptive steps).
    (tmp_path / "stiff.toml").write_text("ca = 0.3\nkb = inf\n" + TINY)
    stiff = tmp_path / "stiff.h5"
    assert main(["run", str(tmp_path / "stiff.toml"), "--out", str(stiff), "--quiet"]) == 0
    check_run_file(stiff, ws.Scene.from_toml(tmp_path / "stiff.toml"), stiff=True)
    # A scene-file run leaves its movie and picture too, of every frame of the run file.
    err = capsys.readouterr().err
    assert movie_frames(stiff.with_suffix(".usdc")) == run_frames(stiff) == 3
    assert stiff.with_suffix(".png").stat().st_size > 0 and str(stiff.with_suffix(".png")) in err

    assert main(["info", str(stiff)]) == 0
    text = capsys.readouterr().out
    assert "41 nodes, 64 triangles" in text and "stop reason: strain" in text and "frames: 3" in text
    assert "left out: bending" in text and "kb = inf" in text
    # Finished: its checkpoint (still the one at step 0) is nothing to resume; c = 0 is neo-Hookean.
    assert "checkpoint: none to resume (the run has finished)" in text and "step 0" not in text
    assert "elastic (neo-Hookean)" in text and "Yeoh" not in text

    proc = subprocess.run(
        [sys.executable, "-m", "warpsheet", "info", str(flexible)],
        capture_output=True,
        text=True,
        env=subprocess_env(),
        timeout=120,
    )
    assert proc.returncode == 0 and "41 nodes" in proc.stdout and f"kb = {scene.kb!r}" in proc.stdout


def movie_frames(path: Path) -> int:
    """Time samples of the points of /World/sheet_0 in a USD movie (0 if the file is empty)."""
    from pxr import Usd, UsdGeom

    assert path.is_file() and path.stat().st_size > 0, path
    stage = Usd.Stage.Open(str(path))
    return len(UsdGeom.Mesh(stage.GetPrimAtPath("/World/sheet_0")).GetPointsAttr().GetTimeSamples())


def run_frames(path: Path) -> int:
    with h5py.File(path) as f:
        return len(f["trajectory/strain"])


def test_no_pictures_writes_only_the_run_file(tmp_path, capsys):
    (tmp_path / "tiny.toml").write_text(TINY)
    out = tmp_path / "tiny.h5"
    assert main(["run", str(tmp_path / "tiny.toml"), "--out", str(out), "--no-pictures", "--quiet"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.h5", "tiny.toml"]
    assert "usdc" not in capsys.readouterr().err
    # --usd still names a movie to write, without the snapshot.
    assert (
        main(
            [
                "run",
                str(tmp_path / "tiny.toml"),
                "--out",
                str(out),
                "--no-pictures",
                "--overwrite",
                "--usd",
                str(tmp_path / "movie.usda"),
                "--quiet",
            ]
        )
        == 0
    )
    assert movie_frames(tmp_path / "movie.usda") == run_frames(out) and not out.with_suffix(".png").exists()


def test_an_interrupted_run_leaves_its_frames_in_the_movie_and_a_resume_rewrites_it(tmp_path, capsys, monkeypatch):
    """Ctrl-C after a few frames: the movie holds the frames the run file kept and the snapshot
    shows the last; `--resume` finishes the run and makes both again, with every frame."""
    from warpsheet.runner import Simulation

    scene = tmp_path / "long.toml"
    scene.write_text(
        'ca = 0.3\nkb = 1e-2\nstrain = 0.05\noutput_every = 0.005\nsteady_tol = 0\nintegrator = "rk4"\n[mesh]\nn = 4\n'
    )
    out = tmp_path / "long.h5"
    movie, png = out.with_suffix(".usdc"), out.with_suffix(".png")
    next_frame = Simulation._next_frame
    calls = []

    def stop_at_the_fourth(self, *args):  # stands in for Ctrl-C while the run steps to its 4th frame
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return next_frame(self, *args)

    monkeypatch.setattr(Simulation, "_next_frame", stop_at_the_fourth)
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err.strip().splitlines()[-1] and str(movie) in err
    with h5py.File(out) as f:
        assert f.attrs["status"] == "interrupted"
        kept = f["trajectory/positions"][-1]
    assert movie_frames(movie) == run_frames(out) == 4  # strain 0 and the three frames before the stop
    first_png = png.read_bytes()
    assert len(first_png) > 0

    monkeypatch.setattr(Simulation, "_next_frame", next_frame)
    assert main(["run", "--resume", str(out), "--quiet"]) == 0
    assert movie_frames(movie) == run_frames(out) == 11  # strain 0 to 0.05: the frames from before the stop too
    assert png.read_bytes() != first_png  # the snapshot of the new last frame
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(movie))
    points = UsdGeom.Mesh(stage.GetPrimAtPath("/World/sheet_0")).GetPointsAttr()
    np.testing.assert_array_equal(np.array(points.Get(points.GetTimeSamples()[3])), kept.astype(np.float32))


def test_info_refuses_a_file_that_is_not_a_run(tmp_path, capsys):
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1.0
    assert main(["info", str(other)]) == 2
    assert_one_error_line(capsys.readouterr().err, "not a warpsheet run")


def test_blow_up_exits_3_and_keeps_the_last_good_state(tmp_path, capsys):
    # A stiff sheet at a step 100 times too large inverts a triangle on its first output step.
    out = tmp_path / "blown.h5"
    argv = [
        "run",
        "--set",
        "kb=inf",
        "--set",
        "ca=0.02",
        "--set",
        "dt=0.5",
        "--set",
        "output_every=0.5",
        "--set",
        "integrator=rk4",
        "--set",
        "mesh.n=4",
        "--out",
        str(out),
        "--quiet",
    ]
    assert main(argv) == 3
    err = capsys.readouterr().err
    assert "blew up at strain 0.5" in err and "dt" in err and "Traceback" not in err
    with h5py.File(out) as f:
        assert f.attrs["status"] == "blew up" and f.attrs["stop_reason"] == "blowup"
        np.testing.assert_array_equal(f["last_good/positions"][:], f["trajectory/positions"][-1])
        assert f["last_good"].attrs["strain"] == 0.0


# -- output into a pipe whose reader goes away ----------------------------------------------


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # a background shell job starts with Ctrl-C ignored


def test_info_into_a_reader_that_closes_early_exits_141_quietly(tmp_path):
    """`warpsheet info RUN.h5 | head`: the reader is gone before the summary is written."""
    out = tmp_path / "tiny.h5"
    (tmp_path / "tiny.toml").write_text(TINY)
    assert main(["run", str(tmp_path / "tiny.toml"), "--out", str(out), "--quiet"]) == 0
    proc = subprocess.Popen(
        [sys.executable, "-m", "warpsheet", "info", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=subprocess_env(),
    )
    proc.stdout.close()  # before the child has written anything: its write meets a closed pipe
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert err == ""


def test_ctrl_c_under_tee_exits_130(tmp_path):
    """`warpsheet run 2>&1 | tee log` and Ctrl-C: tee gets the stop too and is gone when the
    command says where the frames are kept. Still exit 130, and the run file says interrupted."""
    out = tmp_path / "long.h5"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "warpsheet",
            "run",
            "--set",
            "mesh.n=4",
            "--set",
            "strain=1000",
            "--set",
            "integrator=rk4",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env=subprocess_env(),
        cwd=tmp_path,
        preexec_fn=_default_sigint,
    )
    seen = b""
    while b"kernels ready" not in seen:
        chunk = os.read(proc.stdout.fileno(), 4096)
        assert chunk, seen.decode(errors="replace")
        seen += chunk
    while b"steps/s" not in seen:  # the progress bar after a saved frame: the loop runs
        chunk = os.read(proc.stdout.fileno(), 4096)
        assert chunk, seen.decode(errors="replace")
        seen += chunk
    proc.stdout.close()
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=120) == 130
    with h5py.File(out) as f:
        assert f.attrs["status"] == "interrupted"
    # A real Ctrl-C leaves the movie of the frames so far (the log's reader had gone: no matter).
    assert movie_frames(out.with_suffix(".usdc")) == run_frames(out) >= 1
    assert out.with_suffix(".png").stat().st_size > 0


def test_the_progress_bar_stays_when_the_steady_test_stops_the_run(tmp_path, capsys):
    (tmp_path / "st.toml").write_text('ca = 0.2\ndt = 4e-3\nstrain = 20\nintegrator = "rk4"\n[mesh]\nn = 4\n')
    assert main(["run", str(tmp_path / "st.toml"), "--out", str(tmp_path / "st.h5")]) == 0
    err = capsys.readouterr().err
    assert "done: reached a steady state at strain 5.1" in err
    before_done = err.split("done:")[0]
    final_bar = before_done.rstrip("\n").split("\r")[-1]  # what the terminal shows once the bar has closed
    assert before_done.endswith("\n")
    assert "5.1/20 strain" in final_bar and "steady" in final_bar
