"""Security: run files are data, never pointers; checkpoints are read by a
fixed schema and verified by checksums; the sweep's LocalCluster listens on loopback
only; names from a sweep file cannot leave --out; one writer per run file; a resumed
mesh file must be the same mesh. See docs/security.md."""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import urllib.error
import urllib.request
import warnings

import h5py
import numpy as np
import pytest
from run_observers import StopAfter

import warpsheet as ws
from warpsheet.cli import main
from warpsheet.core.scene import SceneError
from warpsheet.io import atomic, checkpoint
from warpsheet.io.lock import RunFileLocked, RunLock
from warpsheet.io.modes import MODE_FILE_KIND, seeded_state
from warpsheet.io.runfile import RunFileError, load_run, read_frame, read_scene
from warpsheet.study.ramp import RampSpec

SCENE = ws.Scene(
    ca=0.3,
    kb=1e-2,
    strain=0.1,
    output_every=0.02,
    steady_tol=0.0,
    seed=1,
    integrator="rk4",
    checkpoint_every=10,
    checkpoint_seconds=0.0,
    mesh=ws.MeshSpec(n=4),
)


def interrupted_run(path, scene=SCENE, frames=3):
    with pytest.raises(KeyboardInterrupt):
        ws.Simulation(scene).run(out=path, progress=False, observers=[StopAfter(frames, KeyboardInterrupt)])
    return path


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    """A run interrupted at frame 3: status interrupted, a checkpoint to resume from."""
    return interrupted_run(tmp_path_factory.mktemp("stopped") / "run.h5")


@pytest.fixture
def run_file(stopped, tmp_path):
    path = tmp_path / "run.h5"
    shutil.copyfile(stopped, path)
    return path


def scene_file(tmp_path, scene=SCENE):
    path = tmp_path / "scene.toml"
    path.write_text(scene.to_toml())
    return path


# -- 1. run files are data, never pointers -----------------------------------------


def add_pointer(f: h5py.File, kind: str, root) -> None:
    """Give an open file one of the things warpsheet never writes."""
    if kind == "external link":
        f["observables/extra"] = h5py.ExternalLink(str(root / "elsewhere.h5"), "/x")
    elif kind == "soft link":
        f["observables/alias"] = h5py.SoftLink("/mesh/reference")
    elif kind == "external storage":
        f.create_dataset("observables/raw", (4,), "f8", external=[(str(root / "raw.bin"), 0, 32)])
    elif kind == "virtual dataset":
        layout = h5py.VirtualLayout((3,), "f8")
        layout[:] = h5py.VirtualSource(str(root / "elsewhere.h5"), "x", shape=(3,))
        f.create_virtual_dataset("observables/virtual", layout)
    elif kind == "plugin filter":
        f.create_dataset("observables/packed", data=np.ones(16), compression="lzf")


POINTERS = ("external link", "soft link", "external storage", "virtual dataset", "plugin filter")


@pytest.mark.parametrize("kind", POINTERS)
def test_every_reader_refuses_a_file_that_points_elsewhere(run_file, tmp_path, kind):
    with h5py.File(tmp_path / "elsewhere.h5", "w") as g:
        g["x"] = np.arange(3.0)
    with h5py.File(run_file, "a") as f:
        add_pointer(f, kind, tmp_path)
    from warpsheet.analysis.continuation import load_branch
    from warpsheet.study.overlays import load_overlay
    from warpsheet.study.runs import ResultsTable, is_finished, read_table

    for reader in (
        load_run,
        read_scene,
        checkpoint.read,
        load_branch,
        read_table,
        ResultsTable,
        lambda p: load_overlay(p, "ca"),
    ):
        with pytest.raises(RunFileError, match="refused"):
            reader(run_file)
    with pytest.raises(SceneError, match="refused"):
        read_frame(run_file)
    assert not is_finished(run_file)
    with pytest.raises(RunFileError, match="refused"):  # a commit checks its copy before writing
        with atomic.atomic_update(run_file):
            pass
    # Stability files (initial = "mode:FILE#K" and `StabilityResult.load`) too.
    modes = tmp_path / "modes.h5"
    with h5py.File(modes, "w") as f:
        f.attrs["kind"] = MODE_FILE_KIND
        f["stability/modes"] = np.zeros((1, 41))
        f["steady/positions"] = np.zeros((41, 3))
        f["steady"].attrs["normal"] = np.array([0.0, 0.0, 1.0])
        add_pointer(f, kind, tmp_path)
    from warpsheet.analysis.stability import StabilityResult

    with pytest.raises(SceneError, match="refused"):
        seeded_state(modes, 0, 0.01, 41)
    with pytest.raises(SceneError, match="refused"):
        StabilityResult.load(modes)


def test_resume_never_writes_through_external_storage(run_file, tmp_path, capsys):
    """Today's bug: /checkpoint/positions with external storage made --resume write into the file it names."""
    victim = tmp_path / "victim.bin"
    with h5py.File(run_file, "a") as f:
        data = f["checkpoint/positions"][()]
        victim.write_bytes(b"\0" * data.nbytes)
        del f["checkpoint/positions"]
        f.create_dataset(
            "checkpoint/positions", data.shape, data.dtype, data=data, external=[(str(victim), 0, data.nbytes)]
        )
    before = victim.read_bytes()
    assert main(["run", "--resume", str(run_file), "--quiet"]) == 2
    assert "external file" in capsys.readouterr().err
    with pytest.raises(RunFileError, match="external file"):
        ws.Simulation(SCENE).run(out=run_file, progress=False, resume=True)
    assert victim.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5", "victim.bin"]  # no commit copy left


def test_initial_run_file_with_an_external_link_is_a_scene_error(run_file, tmp_path, capsys):
    with h5py.File(run_file, "a") as f:
        f["trajectory/more"] = h5py.ExternalLink(str(tmp_path / "elsewhere.h5"), "/x")
    scene = scene_file(tmp_path, SCENE.replace(initial=str(run_file)))
    assert main(["run", str(scene), "--out", str(tmp_path / "new.h5"), "--quiet"]) == 2
    assert "scene.initial" in capsys.readouterr().err


def test_deeply_nested_groups_are_refused_fast(tmp_path, monkeypatch):
    """HDF5's recursive visitors crashed (SIGSEGV) on 20000 levels and took minutes on thousands:
    the check opens no object below MAX_DEPTH, however deep the file goes."""
    from warpsheet.io import safety
    from warpsheet.io.safety import MAX_DEPTH, check_plain_hdf5

    path = tmp_path / "deep.h5"
    with h5py.File(path, "w") as f:
        g = f
        for _ in range(200):
            g = g.create_group("g")
    opened = []
    real_open = safety.h5o.open
    with h5py.File(path, "r") as f, pytest.raises(RunFileError, match=f"nested more than {MAX_DEPTH} groups deep"):
        monkeypatch.setattr(safety.h5o, "open", lambda *a, **k: opened.append(a[1]) or real_open(*a, **k))
        check_plain_hdf5(f, str(path))
    monkeypatch.undo()
    # The root, then the chain down to the first group past the bound, and no further.
    assert len(opened) == MAX_DEPTH + 2 and opened[0] == b"/"
    with pytest.raises(RunFileError, match="nested more than"):
        load_run(path)
    with h5py.File(path, "w") as f:  # within the bound, with a hard-link cycle: walked once, accepted
        g = f.create_group("a/b/c")
        g["up"] = f["a"]
    with h5py.File(path, "r") as f:
        check_plain_hdf5(f, str(path))


def test_a_file_of_too_many_objects_is_refused(tmp_path, monkeypatch):
    from warpsheet.io import safety

    monkeypatch.setattr(safety, "MAX_OBJECTS", 50)
    path = tmp_path / "wide.h5"
    with h5py.File(path, "w") as f:
        for i in range(40):
            f.create_group(f"g{i}")
    with h5py.File(path, "r") as f:
        safety.check_plain_hdf5(f, str(path))
    with h5py.File(path, "a") as f:
        for i in range(20):
            f["g0"].attrs[f"a{i}"] = i
    with h5py.File(path, "r") as f, pytest.raises(RunFileError, match="more than 50 objects and attributes"):
        safety.check_plain_hdf5(f, str(path))


# -- 2. checkpoints are read by a fixed schema ----------------------------------------


CRAFTED = [
    ("step", -1, "step"),
    ("step", "ten", "step"),
    ("step", 1.5, "step"),
    ("strain", np.nan, "strain"),
    ("strain", -1.0, "strain"),
    ("frames", -3, "frames"),
    ("wall_time", np.inf, "wall_time"),
    ("integrator", "os.system", "integrator"),
    ("integrator", 7, "integrator"),
    ("integrator/dt", np.nan, "dt"),
    ("integrator/dt", 0.0, "dt"),
    ("integrator/dt", "fast", "dt"),
    ("integrator/__class__", 1.0, "__class__"),
    ("driver/__dict__", 1.0, "__dict__"),
    ("driver/step_max", "big", "step_max"),
    ("positions", "nan", "/checkpoint/positions"),
    ("positions", "shape", "/checkpoint/positions"),
    ("integrator/fsal_velocity", "dataset", "fsal"),
    ("integrator/evil", "dataset", "evil"),
]


@pytest.mark.parametrize("target,value,named", CRAFTED, ids=[f"{t}={v!r}" for t, v, _ in CRAFTED])
def test_a_crafted_checkpoint_gets_a_checkpoint_error_naming_the_attribute(run_file, target, value, named):
    with h5py.File(run_file, "a") as f:
        g = f["checkpoint"]
        group, _, key = target.rpartition("/")
        where = g[group] if group else g
        if value == "dataset":
            where[key] = np.zeros((3, 3))
        elif target == "positions":
            x = g["positions"][()]
            del g["positions"]
            g["positions"] = np.where(np.arange(len(x))[:, None] == 2, np.nan, x) if value == "nan" else x[:, :2]
        else:
            where.attrs[key] = value
    with pytest.raises(checkpoint.CheckpointError, match=re.escape(named)) as info:
        checkpoint.read(run_file)
    assert "run file" in str(info.value)


def test_crafted_checkpoint_exits_2_on_resume(run_file, capsys):
    with h5py.File(run_file, "a") as f:
        f["checkpoint"].attrs["step"] = -7
    assert main(["run", "--resume", str(run_file), "--quiet"]) == 2
    assert "attribute step = -7" in capsys.readouterr().err


def test_a_fixed_step_that_is_not_the_scenes_is_refused(run_file):
    """An unverified (pre-checksum) file may not make a fixed-step run crawl: dt must be the scene's."""
    with h5py.File(run_file, "a") as f:
        del f["checkpoint"].attrs["checksums"]
        f["checkpoint/integrator"].attrs["dt"] = 1e-300
    with pytest.warns(checkpoint.UnverifiedCheckpointWarning):
        ckpt = checkpoint.read(run_file)
    with pytest.raises(SceneError, match="fixed step"):
        ws.Simulation(SCENE).restore(ckpt)


# -- 3. the sweep listens on loopback only ------------------------------------------------


def test_sweep_local_cluster_binds_loopback_and_has_no_dashboard_by_default():
    from distributed.comm.utils import get_tcp_server_addresses

    from warpsheet.cli import build_parser
    from warpsheet.study.sweep import _connect

    def status_page(cluster) -> int:
        """HTTP status of the dashboard's /status page on the scheduler's HTTP server."""
        host, port = get_tcp_server_addresses(cluster.scheduler.http_server)[0]
        try:
            return urllib.request.urlopen(f"http://{host}:{port}/status", timeout=10).status
        except urllib.error.HTTPError as exc:
            return exc.code

    # The dashboard case last: once served, Bokeh's routes stay registered in this process.
    for processes, dashboard, page in ((True, None, 404), (False, None, 404), (True, "127.0.0.1:0", 200)):
        client, cluster = _connect(None, 0, processes, lambda msg: None, dashboard=dashboard)
        try:
            assert cluster.scheduler_address.startswith("tcp://127.0.0.1:" if processes else "inproc://")
            # Dask's scheduler always serves /health and /info; that server must face loopback only too.
            assert {host for host, _ in get_tcp_server_addresses(cluster.scheduler.http_server)} == {"127.0.0.1"}
            assert status_page(cluster) == page
        finally:
            client.close()
            cluster.close()
    assert build_parser().parse_args(["sweep", "s.toml", "--out", "o"]).dashboard is None
    assert build_parser().parse_args(["sweep", "s.toml", "--out", "o", "--dashboard"]).dashboard == "127.0.0.1:8787"


def test_the_log_names_the_address_the_dashboard_really_listens_on():
    from distributed.comm.utils import get_tcp_server_addresses

    from warpsheet.study.sweep import _connect

    for asked, says in (
        ("127.0.0.1:0", "(this machine only)"),
        ("0.0.0.0:0", "every host that can reach this machine"),
    ):
        lines = []
        client, cluster = _connect(None, 1, False, lines.append, dashboard=asked)
        try:
            ((host, port),) = get_tcp_server_addresses(cluster.scheduler.http_server)
            assert f"dashboard listening on {host}:{port}" in lines[-1] and says in lines[-1], lines
            assert host == asked.split(":")[0]
        finally:
            client.close()
            cluster.close()


# -- 4. no path escapes --out ---------------------------------------------------------------


BAD_NAMES = ["../../x", "/tmp/elsewhere", "a/b", "nul\\u0000byte", ".hidden", ".."]


@pytest.mark.parametrize("name", BAD_NAMES)
def test_ramp_names_from_a_sweep_file_cannot_leave_out(tmp_path, capsys, name):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'ca = 0.2\n[mesh]\nn = 4\n[[ramp]]\nname = "{name}"\nca = [0.1, 0.2]\n')
    out = tmp_path / "deep" / "out"
    assert main(["sweep", str(sweep), "--out", str(out), "--quiet"]) == 2
    assert "ramp[0].name" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.toml"]  # nothing created, inside or out
    with pytest.raises(SceneError, match="ramp name"):
        RampSpec(parameter="ca", values=(0.1,), name=name.replace("\\u0000", "\0"))


def test_ramp_command_name_cannot_leave_out(tmp_path, capsys):
    assert main(["ramp", "--values", "0.1,0.2", "--name", "../up", "--out", str(tmp_path / "r"), "--quiet"]) == 2
    assert "ramp name" in capsys.readouterr().err


# -- 5. checkpoint integrity ------------------------------------------------------------------


def test_a_flipped_bit_in_checkpoint_positions_is_refused(run_file, capsys):
    with h5py.File(run_file, "r") as f:
        ds = f["checkpoint/positions"]
        offset = ds.id.get_offset()  # contiguous: its bytes lie at this offset in the file
        assert offset is not None
    with open(run_file, "r+b") as raw:
        raw.seek(offset + 8 * 7 + 1)  # a low mantissa bit of one coordinate: still a finite number
        byte = raw.read(1)[0]
        raw.seek(offset + 8 * 7 + 1)
        raw.write(bytes([byte ^ 0x01]))
    with pytest.raises(checkpoint.CheckpointError, match="/checkpoint/positions does not match its checksum"):
        checkpoint.read(run_file)
    assert main(["run", "--resume", str(run_file), "--quiet"]) == 2
    assert "/checkpoint/positions" in capsys.readouterr().err


def test_an_edited_step_is_refused_and_an_old_file_is_accepted_with_a_warning(run_file):
    with h5py.File(run_file, "a") as f:
        f["checkpoint"].attrs["step"] = int(f["checkpoint"].attrs["step"]) + 10
    with pytest.raises(checkpoint.CheckpointError, match="/checkpoint attributes does not match"):
        checkpoint.read(run_file)
    with h5py.File(run_file, "a") as f:  # a file from before checksums: read with a warning
        f["checkpoint"].attrs["step"] = int(f["checkpoint"].attrs["step"]) - 10
        del f["checkpoint"].attrs["checksums"]
    with pytest.warns(checkpoint.UnverifiedCheckpointWarning, match="predates checksums"):
        assert checkpoint.read(run_file).step > 0


def test_a_resumed_run_keeps_verifiable_checksums(run_file):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "unverified" warning on our own files
        result = ws.Simulation(SCENE).run(out=run_file, progress=False, resume=True)
        assert result.stop_reason == "strain"
        checkpoint.read(run_file)


# -- 6. one writer per run file ----------------------------------------------------------------


def test_a_second_writer_is_refused_naming_the_pid(run_file, tmp_path):
    scene = scene_file(tmp_path)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (os.environ.get("PYTHONPATH"), os.getcwd()) if p)}
    with RunLock(run_file):
        for args in (["run", str(scene), "--out", str(run_file), "--overwrite"], ["run", "--resume", str(run_file)]):
            proc = subprocess.run(
                [sys.executable, "-m", "warpsheet", *args, "--quiet"],
                capture_output=True,
                text=True,
                env=env,
                timeout=120,
            )
            assert proc.returncode == 2, proc.stderr
            assert f"pid {os.getpid()} is writing it" in proc.stderr
        with pytest.raises(RunFileLocked, match=f"pid {os.getpid()}"):
            ws.Simulation(SCENE).run(out=run_file, progress=False, overwrite=True)
    # Released: the run goes, and its lock goes with it, however the run ends.
    run_file.unlink()
    interrupted_run(run_file)
    ws.Simulation(SCENE).run(out=run_file, progress=False, resume=True)
    assert not RunLock(run_file).path.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5", "scene.toml"]


# -- 7. a resumed mesh file must be the same mesh ----------------------------------------------


def test_resume_refuses_an_edited_mesh_file_with_the_same_node_count(tmp_path, capsys):
    mesh_path = tmp_path / "sheet.obj"
    disc = ws.disc(4)
    disc.export(mesh_path)
    scene = SCENE.replace(mesh=ws.MeshSpec(file=str(mesh_path)))
    path = interrupted_run(tmp_path / "run.h5", scene)
    with h5py.File(path, "r") as f:
        assert len(f.attrs["mesh_sha256"]) == 64
    moved = disc.vertices.copy()
    moved[5, :2] *= 1.01  # in-plane, same node count and triangles
    ws.SheetMesh(moved, disc.triangles).export(mesh_path)
    with pytest.raises(RunFileError, match="mesh_sha256"):
        ws.Simulation(scene).run(out=path, progress=False, resume=True)
    assert main(["run", "--resume", str(path), "--quiet"]) == 2
    assert "differs from the mesh the run started with" in capsys.readouterr().err


# -- 8. outputs on a shared machine: never through a planted link, only over regular files -----


VICTIM = b"someone's precious file\n"


@pytest.fixture
def victim(tmp_path):
    path = tmp_path / "victim"
    path.write_bytes(VICTIM)
    return path


def known_token(monkeypatch):
    """Make the random part of temporary names known: what an attacker planting links would need."""
    from warpsheet.io import safeopen

    monkeypatch.setattr(safeopen.secrets, "token_hex", lambda n: "0" * (2 * n))


@pytest.mark.parametrize("in_memory", [True, False], ids=["in-memory", "on-disk"])
def test_a_link_planted_at_a_commit_temporary_is_never_written(run_file, tmp_path, monkeypatch, victim, in_memory):
    from warpsheet.io.errors import StorageError

    if not in_memory:
        monkeypatch.setattr(atomic, "IN_MEMORY_BYTES", 0)
    (tmp_path / f".run.h5.commit-{os.getpid()}.h5").symlink_to(victim)  # the name a pid would give
    names = {atomic._temporary(run_file).name for _ in range(3)}
    assert len(names) == 3 and f".run.h5.commit-{os.getpid()}.h5" not in names
    with atomic.atomic_update(run_file) as f:
        f.attrs["x"] = 1
    assert victim.read_bytes() == VICTIM
    known_token(monkeypatch)  # even a name that was guessed is not followed (O_EXCL | O_NOFOLLOW)
    planted = atomic._temporary(run_file)
    planted.symlink_to(victim)
    with pytest.raises(StorageError, match="a commit failed"):
        with atomic.atomic_update(run_file) as f:
            f.attrs["y"] = 2
    assert victim.read_bytes() == VICTIM
    assert planted.is_symlink()  # not ours: left alone
    with h5py.File(run_file, "r") as f:
        assert f.attrs["x"] == 1 and "y" not in f.attrs


def test_the_results_table_is_never_written_through_a_link(tmp_path, monkeypatch, victim):
    from warpsheet.io.errors import StorageError
    from warpsheet.io.safeopen import temporary_name
    from warpsheet.study.runs import ResultsTable, read_table

    path = tmp_path / "results.h5"
    (tmp_path / "results.h5.tmp").symlink_to(victim)  # the fixed name a sweep used
    table = ResultsTable(path)
    table.upsert({"runs": [{"run_id": "a", "job_id": "a", "half_length": 1.5}]})
    table.save()
    assert victim.read_bytes() == VICTIM
    assert list(read_table(path, "runs")["half_length"]) == [1.5]
    known_token(monkeypatch)
    temporary_name(path).symlink_to(victim)
    with pytest.raises(StorageError, match="results table"):
        table.save()
    assert victim.read_bytes() == VICTIM


def test_an_output_is_on_disk_before_its_name_points_at_it(tmp_path, monkeypatch):
    from warpsheet.io import safeopen
    from warpsheet.study.runs import ResultsTable

    calls = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(safeopen.os, "fsync", lambda fd: (calls.append("fsync"), real_fsync(fd))[1])
    monkeypatch.setattr(safeopen.os, "replace", lambda a, b: (calls.append("rename"), real_replace(a, b))[1])
    ResultsTable(tmp_path / "results.h5").save()
    assert calls == ["fsync", "rename", "fsync"]  # the file, its new name, the directory


@pytest.mark.parametrize("command", ["plot", "snapshot"])
def test_pictures_are_never_written_through_a_link(run_file, tmp_path, capsys, victim, command):
    out = tmp_path / "out.png"
    out.symlink_to(tmp_path / "missing.png")  # dangling: following it would create its target
    for extra in ([], ["--overwrite"]):
        assert main([command, str(run_file), "--out", str(out), *extra]) == 2
        err = capsys.readouterr().err
        assert "is a symbolic link to nothing" in err and str(out) in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "missing.png").exists()
    out.unlink()
    out.symlink_to(victim)
    assert main([command, str(run_file), "--out", str(out)]) == 2
    assert "exists (a symbolic link)" in capsys.readouterr().err
    assert main([command, str(run_file), "--out", str(out), "--overwrite"]) == 0
    assert victim.read_bytes() == VICTIM
    assert not out.is_symlink() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # the link itself was replaced


def test_usd_is_never_written_through_a_link(run_file, tmp_path, capsys, victim):
    from warpsheet.io.usd import UsdWriter

    out = tmp_path / "movie.usda"
    out.symlink_to(victim)
    assert main(["export", str(run_file), "--usd", str(out), "--quiet", "--overwrite"]) == 0
    assert victim.read_bytes() == VICTIM
    assert not out.is_symlink() and out.read_text().startswith("#usda")
    # A link planted while a run writes its movie (USD itself saves through links).
    run = load_run(run_file)
    writer = UsdWriter(out, run.triangles, overwrite=True, save_interval_s=0.0)
    writer.append({"strain": 0.0, "positions": run.positions[0]})
    out.unlink()
    out.symlink_to(victim)
    writer.append({"strain": 0.1, "positions": run.positions[1]})
    writer.finish()
    assert victim.read_bytes() == VICTIM
    assert not out.is_symlink() and "sheet_0" in out.read_text()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left


@pytest.mark.parametrize("kind", ["fifo", "directory", "link to a device", "link to a directory"])
def test_only_a_regular_file_or_nothing_may_be_replaced(tmp_path, capsys, kind):
    from warpsheet.io.runfile import check_writable

    out = tmp_path / "out.h5"
    if kind == "fifo":
        os.mkfifo(out)
    elif kind == "directory":
        out.mkdir()
    elif kind == "link to a device":
        out.symlink_to("/dev/null")
    else:
        out.symlink_to(tmp_path)
    before = os.lstat(out).st_mode
    expected = {
        "fifo": "is a FIFO",
        "directory": "is a directory",
        "link to a device": "link to a character device",
        "link to a directory": "link to a directory",
    }[kind]
    scene = scene_file(tmp_path)
    assert main(["run", str(scene), "--out", str(out), "--overwrite", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert expected in err and f"'{out}'" in err and "only a regular file" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SceneError, match=expected):
        check_writable(out, overwrite=True)
    assert os.lstat(out).st_mode == before  # still what it was


# -- 9. inputs that would never end: FIFOs, devices, archives, huge files ------------------


def warpsheet_cli(args, timeout=60):
    """The real command in a subprocess, so that a hang fails the test instead of stalling it."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (os.environ.get("PYTHONPATH"), os.getcwd()) if p)}
    return subprocess.run(
        [sys.executable, "-m", "warpsheet", *args], capture_output=True, text=True, env=env, timeout=timeout
    )


@pytest.mark.parametrize("case", ["scene fifo", "scene /dev/zero", "sweep fifo", "mesh fifo", "mesh /dev/zero"])
def test_a_fifo_or_device_input_is_refused_without_reading(tmp_path, case):
    what, source = case.split()
    path = tmp_path / ("in.toml" if what != "mesh" else "sheet.obj")
    if source == "fifo":
        os.mkfifo(path)  # no writer: a blocking open or read would wait forever
    else:
        path.symlink_to("/dev/zero")  # a read would never end
    if what == "mesh":
        scene = tmp_path / "scene.toml"
        scene.write_text(f'ca = 0.2\n[mesh]\nfile = "{path.name}"\n')
        args = ["run", str(scene), "--out", str(tmp_path / "out.h5"), "--quiet"]
    elif what == "sweep":
        args = ["sweep", str(path), "--out", str(tmp_path / "out"), "--quiet"]
    else:
        args = ["run", str(path), "--out", str(tmp_path / "out.h5"), "--quiet"]
    proc = warpsheet_cli(args)
    assert proc.returncode == 2, proc.stderr
    kind = "a FIFO (named pipe)" if source == "fifo" else "a character device"
    # A scene's mesh.file is resolved: the link is /dev/zero by name, refused by its extension.
    expected = "'/dev/zero': the extension must be" if case == "mesh /dev/zero" else f"is {kind}, not a regular file"
    assert expected in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out.h5").exists() and not (tmp_path / "out").exists()


def test_archives_and_oversized_mesh_files_are_refused_unread(tmp_path, monkeypatch):
    import zipfile

    from warpsheet.core import mesh as meshes

    obj = tmp_path / "sheet.obj"
    ws.disc(4).export(obj)
    archive = tmp_path / "sheet.zip"
    with zipfile.ZipFile(archive, "w") as z:
        z.write(obj, "sheet.obj")
    with pytest.raises(meshes.MeshError, match=r"the extension must be one of \.obj, \.off, \.ply, \.stl"):
        meshes.load(archive)
    assert meshes.load(obj).n_nodes == 41
    (tmp_path / "zero.obj").symlink_to("/dev/zero")
    with pytest.raises(meshes.MeshError, match="is a character device, not a regular file"):
        meshes.load(tmp_path / "zero.obj")
    monkeypatch.setattr(meshes, "MAX_MESH_BYTES", obj.stat().st_size - 1)
    with pytest.raises(meshes.MeshError, match="more than the .* allowed"):
        meshes.load(obj)


# -- 10. a commit keeps the run file's mode -------------------------------------------------


@pytest.mark.parametrize("in_memory", [True, False], ids=["in-memory", "on-disk"])
def test_a_resume_keeps_the_run_files_mode(run_file, monkeypatch, in_memory):
    import stat

    if not in_memory:
        monkeypatch.setattr(atomic, "IN_MEMORY_BYTES", 0)
    os.chmod(run_file, 0o600)
    assert main(["run", "--resume", str(run_file), "--quiet"]) == 0
    assert stat.S_IMODE(os.stat(run_file).st_mode) == 0o600
    os.chmod(run_file, 0o640)
    with atomic.atomic_update(run_file) as f:
        f.attrs["x"] = 1
    assert stat.S_IMODE(os.stat(run_file).st_mode) == 0o640


def test_a_new_output_gets_the_umasks_mode(tmp_path):
    import stat

    from warpsheet.io.safeopen import write_bytes

    old = os.umask(0o027)
    try:
        write_bytes(tmp_path / "new.txt", b"x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "new.txt").st_mode) == 0o640


# -- 11. one line, never a traceback: ramp values, odd names ----------------------------------


def one_line(capsys) -> str:
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("warpsheet: error: "), lines
    return lines[0]


RAMP_VALUES = [
    ("nan:1:0.1", "start = nan: must be a finite number"),
    ("0:inf:0.1", "stop = inf: must be a finite number"),
    ("0:1:nan", "step = nan: must be a finite number"),
    ("0.1:0.2:1e-300", "gives 1e+299 values"),
    ("0:1:1e-9", "gives 1e+09 values; a ramp has at most 10000"),
    ("0.1,nan", "list of finite numbers"),
    ("0.1,inf", "list of finite numbers"),
]


@pytest.mark.parametrize("values,expected", RAMP_VALUES, ids=[v for v, _ in RAMP_VALUES])
def test_ramp_values_that_cannot_run_are_one_line(tmp_path, capsys, values, expected):
    out = tmp_path / "ramp"
    assert main(["ramp", "--values", values, "--out", str(out), "--quiet"]) == 2
    assert expected in one_line(capsys)
    assert not out.exists()
    with pytest.raises(SceneError, match="finite|values"):
        RampSpec.from_dict(
            {
                "ca": dict(zip(("start", "stop", "step"), map(float, values.split(":"))))
                if ":" in values
                else [float(v) for v in values.split(",")]
            }
        )


@pytest.mark.parametrize("name", ["bytes", "long"])
@pytest.mark.parametrize("command", ["run", "sweep", "ramp", "snapshot", "resume"])
def test_output_names_that_are_not_utf8_or_too_long_are_one_line(
    run_file, tmp_path, monkeypatch, capsys, name, command
):
    monkeypatch.chdir(tmp_path)
    out = os.fsdecode(b"out\xff.h5") if name == "bytes" else "a" * 300 + ".h5"
    scene = scene_file(tmp_path)
    argv = {
        "run": ["run", str(scene), "--out", out, "--quiet"],
        "sweep": ["sweep", str(scene), "--out", out, "--quiet"],
        "ramp": ["ramp", str(scene), "--values", "0.1,0.2", "--out", out, "--quiet"],
        "snapshot": ["snapshot", str(run_file), "--out", out[:-3] + ".png"],
        "resume": ["run", "--resume", out, "--quiet"],
    }[command]
    before = sorted(os.listdir(tmp_path))
    assert main(argv) == 2
    line = one_line(capsys)
    if command == "resume":  # an input: it cannot exist
        expected = "no such file" if name == "bytes" else re.escape("cannot be read (File name too long)")
    else:
        expected = "is not valid UTF-8" if name == "bytes" else r"has a name of 30\d bytes; at most 255"
    assert re.search(expected, line), line
    assert sorted(os.listdir(tmp_path)) == before


# -- 6. the cost guard: tolerances, ramps, checkpoints, workers, and a bound while it runs ------


def test_an_adaptive_estimate_follows_the_tolerances():
    from warpsheet.core import budget

    scene = SCENE.replace(integrator="bs32", rtol=1e-14, atol=1e-14, strain=0.05, output_every=0.05, checkpoint_every=0)
    sim = ws.Simulation(scene)
    sim.advance_to(scene.strain)
    est = budget.estimate(scene, sim.mesh.n_nodes, sim.mesh.l_min).steps
    loose = budget.estimate(scene.replace(rtol=1e-6, atol=1e-8), sim.mesh.n_nodes, sim.mesh.l_min).steps
    assert sim.steps <= est <= 10 * sim.steps, (sim.steps, est)
    assert est > 20 * loose  # tighter tolerances, more steps: the estimate sees it


def test_a_run_far_past_its_estimate_stops_with_one_line_and_resumes(tmp_path, monkeypatch, capsys):
    from warpsheet.core import budget

    monkeypatch.setattr(
        budget, "step_limit", lambda scene, nodes, l_min, allow_costly=False: math.inf if allow_costly else 30.0
    )
    scene = scene_file(tmp_path, SCENE.replace(integrator="bs32", rtol=1e-12, atol=1e-12))
    out = tmp_path / "run.h5"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err  # the run's log, then one line: no traceback
    line = err.strip().splitlines()[-1]
    assert "Traceback" not in err and line.startswith("warpsheet: error: ")
    assert "stopped at step 30" in line and "--allow-costly" in line, line
    assert checkpoint.read(out).status == "interrupted"  # the frames so far are kept
    assert main(["run", "--resume", str(out), "--quiet", "--allow-costly"]) == 0
    assert checkpoint.read(out).status == "finished"


def test_a_ramp_is_estimated_as_a_whole_before_its_first_step(tmp_path, monkeypatch, capsys):
    from warpsheet.study import ramp

    def ran(*args, **kwargs):
        raise AssertionError("a step ran")

    monkeypatch.setattr(ramp, "run_scene", ran)
    # 2e5 steps each (allowed alone), 1001 values: 2e8 steps in all.
    scene = scene_file(tmp_path, SCENE.replace(strain=100.0, output_every=1.0, checkpoint_every=10000))
    out = tmp_path / "ramp"
    assert main(["ramp", str(scene), "--values", "0.2:0.3:0.0001", "--out", str(out), "--quiet"]) == 2
    line = one_line(capsys)
    assert "ramp 'ramp': refused before start" in line and "steps in all" in line, line
    assert not out.exists()
    sweep_file = tmp_path / "sweep.toml"
    sweep_file.write_text(
        SCENE.replace(strain=100.0, output_every=1.0, checkpoint_every=10000).to_toml()
        + '\n[[ramp]]\nname = "up"\nca = {start = 0.2, stop = 0.3, step = 0.0001}\n'
    )
    assert main(["sweep", str(sweep_file), "--out", str(out), "--quiet", "--in-process"]) == 2
    assert "steps in all" in one_line(capsys)
    assert not out.exists()


def test_checkpoints_every_few_steps_are_refused_unless_allowed():
    from warpsheet.core import budget

    long = SCENE.replace(strain=5.0, output_every=0.5, checkpoint_every=1)
    with pytest.raises(SceneError, match=r"checkpoint_every = 1 would write 10000 checkpoints"):
        budget.check(long, 41, 0.25)
    budget.check(long, 41, 0.25, allow_costly=True)
    budget.check(long.replace(checkpoint_every=100), 41, 0.25)  # every 100 steps: any number
    budget.check(SCENE, 41, 0.25)  # every 10 steps of a 200-step run: a few checkpoints


@pytest.mark.parametrize("where", ["file", "option", "threads"])
def test_more_workers_than_cores_can_carry_are_refused_naming_the_field(tmp_path, capsys, where):
    sweep_file = tmp_path / "sweep.toml"
    options = {"file": "workers = 1024", "option": "workers = 2", "threads": "threads_per_run = 1024"}[where]
    sweep_file.write_text(SCENE.to_toml() + f"\n[sweep]\n{options}\n")
    out = tmp_path / "out"
    extra = ["--workers", "1000"] if where == "option" else []
    assert main(["sweep", str(sweep_file), "--out", str(out), "--quiet", "--in-process", *extra]) == 2
    field = {"file": "sweep.workers = 1024", "option": "--workers = 1000", "threads": "sweep.threads_per_run = 1024"}[
        where
    ]
    assert f"{field}: more than 4 per core" in one_line(capsys)
    assert not out.exists()


# -- 7. a lock directory shared by several users -------------------------------------------------


def other_user():
    """A second user to run a child as: `nobody`, when these tests run as root."""
    import pwd

    if os.getuid() != 0:
        pytest.skip("needs root, to run a child as a second user")
    try:
        return pwd.getpwnam("nobody")
    except KeyError:
        pytest.skip("no user 'nobody'")


LOCKER = """
import os, sys, time
from warpsheet.io.lock import RunLock
if sys.argv[3] != "-":  # the interpreter may be private to us: become the user after it started
    os.setegid(int(sys.argv[4]))
    os.seteuid(int(sys.argv[3]))
lock = RunLock(sys.argv[1]).acquire()
print("held", flush=True)
if sys.argv[2] == "die":
    os.kill(os.getpid(), 9)  # killed while it holds the lock: its file stays behind
time.sleep(60)
"""


def lock_as(user, run_file, lock_dir, then="sleep", **kwargs):
    """A child that takes `run_file`'s lock as `user` (None: as us)."""
    env = {
        **os.environ,
        "WARPSHEET_LOCK_DIR": str(lock_dir),
        "PYTHONPATH": os.pathsep.join(p for p in (os.environ.get("PYTHONPATH"), os.getcwd()) if p),
    }
    ids = ["-", "-"] if user is None else [str(user.pw_uid), str(user.pw_gid)]
    return subprocess.Popen(
        [sys.executable, "-c", LOCKER, str(run_file), then, *ids],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


@pytest.fixture
def shared(monkeypatch):
    """A world-writable lock directory (the documented multi-user set-up) and a run file name,
    where the second user can reach them (pytest's own temporary directory is private)."""
    import pathlib
    import tempfile

    root = pathlib.Path(tempfile.mkdtemp(prefix="warpsheet-shared-"))
    os.chmod(root, 0o755)
    lock_dir = root / "locks"
    lock_dir.mkdir()
    os.chmod(lock_dir, 0o777)
    monkeypatch.setenv("WARPSHEET_LOCK_DIR", str(lock_dir))
    yield lock_dir, root / "run.h5"
    shutil.rmtree(root)


@pytest.mark.parametrize("mode", [0o666, 0o644], ids=["0666", "0644"])
@pytest.mark.parametrize("sticky", [False, True], ids=["plain", "sticky"])
def test_a_killed_writers_lock_is_taken_over_by_another_user(shared, sticky, mode):
    user = other_user()
    lock_dir, run_file = shared
    if sticky:
        os.chmod(lock_dir, 0o1777)
    proc = lock_as(None, run_file, lock_dir, then="die")
    assert proc.wait(timeout=60) == -9
    assert RunLock(run_file).path.exists()  # the dead writer's lock file, ours (root's)
    os.chmod(RunLock(run_file).path, mode)  # 0644: one the other user cannot write
    child = lock_as(user, run_file, lock_dir)
    try:
        assert child.stdout.readline().strip() == "held", child.stderr.read()
        who = (
            rf"another process \(the lock names pid {proc.pid}, which has ended\)"
            if sticky and mode == 0o644
            else rf"pid {child.pid} of user nobody"
        )  # kept their name, could not record itself
        with pytest.raises(RunFileLocked, match=rf"{who} is writing it"):
            RunLock(run_file).acquire()
    finally:
        child.kill()
        child.wait()
    with RunLock(run_file):  # and back: nobody's writer died too
        pass


def test_another_users_lock_is_one_line_naming_its_owner(shared, tmp_path):
    user = other_user()
    lock_dir, run_file = shared
    holder = lock_as(None, run_file, lock_dir)
    try:
        assert holder.stdout.readline().strip() == "held"
        child = lock_as(user, run_file, lock_dir)
        _, err = child.communicate(timeout=60)
    finally:
        holder.kill()
        holder.wait()
    assert child.returncode == 1 and "Traceback" in err  # the child does not catch: see what it raised
    last = err.strip().splitlines()[-1]
    assert (
        last.startswith("warpsheet.io.errors.RunFileLocked:") and f"pid {holder.pid} of user root is writing it" in last
    )


@pytest.mark.parametrize("case", ["read-only directory", "unreadable lock"])
def test_a_lock_another_user_cannot_use_is_one_line(shared, case):
    user = other_user()
    lock_dir, run_file = shared
    if case == "read-only directory":
        os.chmod(lock_dir, 0o755)
        expected = "lock directory '.*': this user may not write it; set WARPSHEET_LOCK_DIR"
    else:
        lock = RunLock(run_file).path
        lock.write_text("1\n")
        os.chmod(lock, 0o600)  # an older version's lock
        expected = r"its lock .* belongs to user root and cannot be read \(Permission denied\)"
    child = lock_as(user, run_file, lock_dir)
    _, err = child.communicate(timeout=60)
    last = err.strip().splitlines()[-1]
    assert last.startswith("warpsheet.io.errors.RunFileError:") and re.search(expected, last), err


# -- 11. --scheduler addresses, and a listener that never answers --------------------------------


SCHEDULERS = [
    ("foo://", "unknown scheme 'foo'"),
    ("tcp://[::1", "'[::1' is not HOST:PORT"),
    ("tcp://host:70000", "is not HOST:PORT"),
    ("tls://127.0.0.1:8786", "tls:// needs Dask's TLS settings"),
    ("inproc://", "reaches only a scheduler in this same process"),
    ("inproc://10.0.0.1/1/1", "reaches only a scheduler in this same process"),
    ("ucx://127.0.0.1:8786", "ucx:// is not supported"),
    ("", "unknown scheme"),
]


@pytest.mark.parametrize("address,expected", SCHEDULERS, ids=[a or "empty" for a, _ in SCHEDULERS])
def test_a_malformed_scheduler_address_is_one_line(tmp_path, capsys, address, expected):
    sweep_file = scene_file(tmp_path)
    out = tmp_path / "out"
    assert main(["sweep", str(sweep_file), "--out", str(out), "--scheduler", address or "://", "--quiet"]) == 2
    assert expected in one_line(capsys)
    assert not out.exists()


@pytest.mark.parametrize("service", ["silent", "http"])
def test_a_scheduler_that_never_answers_times_out_in_time(tmp_path, capsys, monkeypatch, service):
    import http.server
    import socket
    import threading
    import time

    from warpsheet.study import sweep

    monkeypatch.setattr(sweep, "CONNECT_SECONDS", 2.0)
    if service == "silent":  # accepts the connection (the kernel does), never says a word
        listener = socket.socket()
        listener.bind(("127.0.0.1", 0))
        listener.listen(4)
        port, stop = listener.getsockname()[1], listener.close
    else:  # another service: answers Dask's handshake with an HTTP error

        class Quiet(http.server.BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

        server = http.server.HTTPServer(("127.0.0.1", 0), Quiet)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        port, stop = server.server_address[1], server.shutdown
    out = tmp_path / "out"
    start = time.monotonic()
    try:
        assert (
            main(
                [
                    "sweep",
                    str(scene_file(tmp_path)),
                    "--out",
                    str(out),
                    "--scheduler",
                    f"tcp://127.0.0.1:{port}",
                    "--quiet",
                ]
            )
            == 2
        )
    finally:
        stop()
    assert time.monotonic() - start < 2.0 + 3.0
    assert re.search(r"cannot connect \(no answer within 2 s|cannot connect|not as a Dask scheduler", one_line(capsys))
    assert not out.exists()


# -- 11. crafted run-file attributes: one line, never a traceback --------------------------------

DEEP = "[" * 100000 + "]" * 100000
ATTRIBUTES = [  # (group, attribute, value, what a resume says, what info says: None = describes the file)
    (
        "/",
        "scene",
        b"ca = \xff\xfe\n",
        "attribute scene is not UTF-8 text (byte 0xff at character 5)",
        "attribute scene is not UTF-8 text",
    ),
    ("checkpoint", "scene", b"ca = \xff\n", "attribute scene is not UTF-8 text", None),
    ("checkpoint", "checksums", DEEP, "checksums is unreadable (nested more than 32 levels deep)", None),
    ("/", "resumes", DEEP, None, None),  # rebuilt by the resume; info shows none
    ("/", "mesh_quality", DEEP, None, None),
    ("/", "resumed", "ten", "attribute resumed = 'ten': must be an integer >= 0", "attribute resumed = 'ten'"),
    ("/", "steps", "80", "attribute steps = '80': must be an integer >= 0", "attribute steps = '80'"),
    ("checkpoint", "step", "ten", "attribute step = 'ten': must be an integer >= 0", None),
    ("/", "wall_time", "ten", "attribute wall_time = 'ten': must be a number", "attribute wall_time = 'ten'"),
    ("/", "device_name", "x" * 100, None, None),  # any text: info prints it
]


@pytest.mark.parametrize("command", ["info", "resume"])
@pytest.mark.parametrize(
    "group,key,value,on_resume,on_info",
    ATTRIBUTES,
    ids=[f"{g.strip('/') or 'root'}.{k}={'deep' if v is DEEP else 'text'}" for g, k, v, *_ in ATTRIBUTES],
)
def test_crafted_attributes_are_one_line_never_a_traceback(
    run_file, capsys, command, group, key, value, on_resume, on_info
):
    with h5py.File(run_file, "a") as f:
        f[group].attrs[key] = value
    expected = on_info if command == "info" else on_resume
    argv = ["info", str(run_file)] if command == "info" else ["run", "--resume", str(run_file), "--quiet"]
    code = main(argv)
    if expected is None:
        assert code == 0
        assert "Traceback" not in capsys.readouterr().err
    else:
        assert code == 2
        assert expected in one_line(capsys)


# -- 12. two sweeps on one --out; the disk a resume still needs ----------------------------------


def test_a_run_another_sweep_is_writing_is_left_to_it_not_failed(tmp_path, capsys):
    from warpsheet.study import sweep
    from warpsheet.study.runs import read_table

    sweep_file = tmp_path / "sweep.toml"
    sweep_file.write_text(SCENE.to_toml() + "\n[grid]\nca = [0.3, 0.35]\n")
    out = tmp_path / "out"
    jobs = sweep.plan(sweep.load_sweep(sweep_file), out.resolve())
    (out / "runs").mkdir(parents=True)
    with RunLock(jobs[0]["path"]):  # the other sweep, writing the first run
        assert main(["sweep", str(sweep_file), "--out", str(out), "--quiet", "--in-process", "--workers", "1"]) == 0
    err = capsys.readouterr().err
    assert "failed" not in err.replace("(0 failed)", "") and "left to that process" in err, err
    table = read_table(out / "results.h5")
    assert list(table["status"]) == ["finished"] and list(table["ca"]) == [0.35]


def test_the_disk_check_of_a_resume_counts_the_file_it_continues(run_file, monkeypatch, capsys):
    import collections

    size = run_file.stat().st_size
    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10 * size, 9 * size, size))
    assert main(["run", "--resume", str(run_file), "--quiet"]) == 2
    line = one_line(capsys)
    assert "refused before start" in line and "free where it goes" in line and "resume" in line, line
    assert checkpoint.read(run_file).status == "interrupted"
