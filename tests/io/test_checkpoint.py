"""Checkpoints and exact restart: a run stopped at any point and resumed from its
run file continues bit for bit as if never stopped (CPU), a kill during a
checkpoint write leaves a readable file with the previous checkpoint, and the
commit never changes the run file partially."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest
from run_observers import StopAfter

import warpsheet as ws
from warpsheet.core.scene import SceneError
from warpsheet.io import atomic, checkpoint

# A flexible sheet (bending and repulsion active, random perturbation from the seed) on a
# tiny disc: 600 fixed RK4 steps, a frame every 100 steps, checkpoints every 25 steps, so most
# checkpoints fall between frames.
SCENE = ws.Scene(
    ca=0.3,
    kb=1e-2,
    strain=0.3,
    output_every=0.05,
    steady_tol=0.0,
    seed=3,
    integrator="rk4",
    perturb_inplane=1e-3,
    checkpoint_every=25,
    checkpoint_seconds=0.0,
    mesh=ws.MeshSpec(n=4),
)
DATASETS = (
    "trajectory/strain",
    "trajectory/positions",
    "observables/strain",
    "observables/half_length",
    "observables/dipole",
    "observables/dipole_eigenvalues",
    "observables/steps",
)


class Killed(BaseException):
    """Stands in for SIGKILL in-process: nothing in the run loop handles it, so no commit follows."""


def arrays(path) -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as f:
        return {key: f[key][()] for key in DATASETS}


def assert_identical(path, reference: dict[str, np.ndarray]) -> None:
    got = arrays(path)
    for key in DATASETS:
        assert got[key].shape == reference[key].shape, key
        assert np.array_equal(got[key], reference[key]), f"{key} differs from the uninterrupted run"


def file_digest(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def variant(precision: str = "float64", integrator: str = "rk4") -> ws.Scene:
    # The adaptive integrator takes ~20 steps here: checkpoint every other one.
    return SCENE.replace(
        precision=precision,
        integrator=integrator,
        checkpoint_every=SCENE.checkpoint_every if integrator == "rk4" else 2,
    )


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Uninterrupted runs: float64 and float32 RK4, float64 Dormand-Prince (adaptive, FSAL)."""
    out = {}
    for key in ("float64", "float32", "dopri5"):
        scene = variant(integrator="dopri5") if key == "dopri5" else variant(precision=key)
        path = tmp_path_factory.mktemp("ref") / f"ref-{key}.h5"
        ws.Simulation(scene).run(out=path, progress=False)
        out[key] = (path, arrays(path))
    return out


@pytest.mark.parametrize(
    "precision,integrator,stop_at_frame",
    [("float64", "rk4", 2), ("float64", "rk4", 5), ("float32", "rk4", 3), ("float64", "dopri5", 4)],
)
def test_resume_after_a_kill_equals_the_uninterrupted_run(tmp_path, reference, precision, integrator, stop_at_frame):
    scene = variant(precision, integrator)
    path = tmp_path / "run.h5"
    with pytest.raises(Killed):
        ws.Simulation(scene).run(out=path, progress=False, observers=[StopAfter(stop_at_frame, Killed)])
    ckpt = checkpoint.read(path)
    # The file holds the last commit: frames up to the checkpoint, none after.
    assert ckpt.status == "running" and ckpt.step > 0
    assert 0 < ckpt.frames == h5py.File(path, "r")["trajectory/strain"].shape[0] < stop_at_frame
    if integrator == "rk4":  # fixed steps: checkpoints every 25 steps, mostly between frames (every 100)
        assert ckpt.step % 25 == 0 and ckpt.frames == ckpt.step // 100 + 1
    result = ws.Simulation(scene).run(out=path, progress=False, resume=True)
    assert result.stop_reason == "strain" and (integrator != "rk4" or result.steps == 600)
    assert_identical(path, reference[precision if integrator == "rk4" else integrator][1])
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "finished" and f.attrs["resumed"] == 1


def test_resume_after_an_interrupt_drops_the_frames_past_the_checkpoint(tmp_path, reference):
    path = tmp_path / "run.h5"
    with pytest.raises(KeyboardInterrupt):
        ws.Simulation(SCENE).run(out=path, progress=False, observers=[StopAfter(4, KeyboardInterrupt)])
    ckpt = checkpoint.read(path)
    with h5py.File(path, "r") as f:
        saved = f["trajectory/strain"].shape[0]
        assert f.attrs["status"] == "interrupted"
    # Ctrl-C keeps every frame; the checkpoint is the state after the last frame that was complete
    # (frame 3 was being handed to the observers), at step 200 rather than the cadence's last (175).
    assert saved == 4 and (ckpt.step, ckpt.frames) == (200, 3)
    ws.Simulation(SCENE).run(out=path, progress=False, resume=True)
    assert_identical(path, reference["float64"][1])


def test_resume_twice_in_a_row(tmp_path, reference):
    """Stopped, resumed, stopped again later, resumed again: still the same trajectory."""
    path = tmp_path / "run.h5"
    with pytest.raises(Killed):
        ws.Simulation(SCENE).run(out=path, progress=False, observers=[StopAfter(2, Killed)])
    with pytest.raises(Killed):
        ws.Simulation(SCENE).run(out=path, progress=False, resume=True, observers=[StopAfter(3, Killed)])
    assert checkpoint.read(path).step > 100
    ws.Simulation(SCENE).run(out=path, progress=False, resume=True)
    assert_identical(path, reference["float64"][1])


def test_checkpoint_holds_the_state_of_its_step(reference):
    path, ref = reference["float64"]
    ckpt = checkpoint.read(path)
    # The last checkpoint is taken at the last frame (step 600 is a multiple of 25).
    assert ckpt.step == 600 and ckpt.frames == 7
    assert ckpt.strain == ref["trajectory/strain"][-1]
    assert np.array_equal(ckpt.positions, ref["trajectory/positions"][-1])
    assert ckpt.positions.dtype == np.float64
    assert ckpt.integrator_name == "rk4" and ckpt.integrator["dt"] == 5e-4
    assert ckpt.driver["last_step"] == 5e-4
    assert ws.Scene.from_dict(ws.Scene.parse_toml_text(ckpt.scene)) == SCENE
    with h5py.File(path, "r") as f:
        assert "none used after the start" in f["checkpoint"].attrs["rng"]
    assert checkpoint.read(reference["float32"][0]).positions.dtype == np.float32


def test_resume_refuses_a_changed_scene_and_a_finished_run(tmp_path, reference):
    path = tmp_path / "run.h5"
    with pytest.raises(Killed):
        ws.Simulation(SCENE).run(out=path, progress=False, observers=[StopAfter(2, Killed)])
    before = file_digest(path)
    with pytest.raises(SceneError, match=r"ca: stored 0\.3, given 0\.35"):
        ws.Simulation(SCENE.replace(ca=0.35)).run(out=path, progress=False, resume=True)
    assert file_digest(path) == before
    with pytest.raises(SceneError, match="has finished; there is nothing to continue"):
        ws.Simulation(SCENE).run(out=reference["float64"][0], progress=False, resume=True)


def test_checkpoint_cadence_changes_nothing_but_how_often(tmp_path, reference):
    """Checkpoint cadence may change on a resume (and checkpoints at all may be off)."""
    path = tmp_path / "run.h5"
    with pytest.raises(Killed):
        ws.Simulation(SCENE).run(out=path, progress=False, observers=[StopAfter(3, Killed)])
    ws.Simulation(SCENE.replace(checkpoint_every=0)).run(out=path, progress=False, resume=True)
    assert_identical(path, reference["float64"][1])


def test_cadence_by_steps_and_by_wall_time():
    now = [0.0]
    by_steps = checkpoint.Cadence(every_steps=10, seconds=0, clock=lambda: now[0])
    assert not by_steps.due(9) and by_steps.due(10)
    by_steps.mark(10)
    assert not by_steps.due(19) and by_steps.due(20)
    by_time = checkpoint.Cadence(every_steps=0, seconds=60, clock=lambda: now[0])
    now[0] = 59.0
    assert not by_time.due(10**6)
    now[0] = 60.0
    assert by_time.due(1)
    by_time.mark(1)
    assert not by_time.due(2)
    assert not checkpoint.Cadence(0, 0).due(10**9)


def test_a_failed_commit_leaves_the_run_file_untouched(reference, tmp_path):
    path = tmp_path / "run.h5"
    path.write_bytes(reference["float64"][0].read_bytes())
    before = file_digest(path)
    with pytest.raises(RuntimeError):
        with atomic.atomic_update(path) as f:
            f["trajectory/strain"][0] = 99.0
            f.attrs["status"] = "garbage"
            raise RuntimeError("killed mid-commit")
    assert file_digest(path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]


# A real SIGKILL in the middle of a checkpoint commit: the run sends it to itself at
# the 5th commit, either while writing the checkpoint into the temporary copy (the
# frames are already there) or just before the rename.
KILL_SCRIPT = textwrap.dedent("""
    import os, signal, sys
    import warpsheet as ws
    from warpsheet.io import atomic, checkpoint
    point, path = sys.argv[1], sys.argv[2]
    commits = [0]
    if point == "mid-write":
        write = checkpoint.Checkpoint.write
        def dying_write(self, f):
            commits[0] += 1
            if commits[0] == 5:
                f["checkpoint/positions"][...] = 0.0  # half-written state in the temporary copy
                f.flush()
                os.kill(os.getpid(), signal.SIGKILL)
            write(self, f)
        checkpoint.Checkpoint.write = dying_write
    else:
        replace = os.replace
        def dying_replace(src, dst):
            commits[0] += 1
            if commits[0] == 5:
                os.kill(os.getpid(), signal.SIGKILL)
            replace(src, dst)
        atomic.os.replace = dying_replace
    scene = ws.Scene.from_dict(ws.Scene.parse_toml_text(sys.argv[3]))
    ws.Simulation(scene).run(out=path, progress=False)
""")


@pytest.mark.parametrize("point", ["mid-write", "before-rename"])
def test_a_kill_during_a_checkpoint_write_keeps_the_previous_checkpoint(tmp_path, reference, point):
    path = tmp_path / "run.h5"
    proc = subprocess.run(
        [sys.executable, "-c", KILL_SCRIPT, point, str(path), SCENE.to_toml()],
        capture_output=True,
        text=True,
        env=os.environ.copy(),
        timeout=120,
    )
    assert proc.returncode == -9, proc.stderr
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != "run.h5"]
    # A commit edits its copy in memory (io/atomic.py): killed mid-write it leaves nothing on disk;
    # killed before the rename, its written-out temporary.
    assert len(leftovers) == (1 if point == "before-rename" else 0)
    assert all(name.startswith(".run.h5.commit-") for name in leftovers)
    # Commit 1 creates the file (checkpoint at step 0), commits 2..4 are at steps 25, 50, 75 and
    # the killed 5th would have added frame 1 (step 100): the file still ends at step 75, frame 0.
    ckpt = checkpoint.read(path)
    assert ckpt.step == 75 and ckpt.frames == 1
    with h5py.File(path, "r") as f:
        assert f["trajectory/strain"].shape[0] == 1 and f.attrs["status"] == "running"
    ws.Simulation(SCENE).run(out=path, progress=False, resume=True)
    assert_identical(path, reference["float64"][1])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]  # the resume removed the stale temporary
