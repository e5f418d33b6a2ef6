"""Sweeps on a Dask LocalCluster (in-process workers): the results table, resumption
without rerunning finished runs, rebuilding a lost table, failures recorded."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from warpsheet.cli import main
from warpsheet.core.scene import SceneError
from warpsheet.study.runs import read_table
from warpsheet.study.sweep import load_sweep

SWEEP = """\
kb = inf
strain = 0.3
output_every = 0.1
steady_tol = 0.0
[mesh]
n = 3
[grid]
ca = [0.15, 0.3]
"mesh.n" = [3, 4]
"""


def sweep(path, out, capsys, *extra):
    code = main(["sweep", str(path), "--out", str(out), "--workers", "1", "--in-process", "--quiet", *extra])
    return code, capsys.readouterr().err


def pictures(out: Path) -> dict:
    """mtimes of the grid points' movies and snapshots (OUT/runs/RUN.usdc, RUN.png)."""
    return {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir() if p.suffix in (".usdc", ".png")}


def mtimes(out: Path) -> dict:
    return {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.h5")}


def swept(tmp_path, capsys) -> tuple[Path, Path]:
    """The SWEEP file run once into tmp_path/out: (its TOML, the output directory)."""
    toml = tmp_path / "sweep.toml"
    toml.write_text(SWEEP)
    out = tmp_path / "out"
    code, err = sweep(toml, out, capsys)
    assert code == 0, err
    return toml, out


def test_grid_sweep_writes_table_and_resumes(tmp_path, capsys):
    toml, out = swept(tmp_path, capsys)
    t = read_table(out / "results.h5")
    assert len(t["run_id"]) == 4
    combos = sorted(zip(t["ca"].tolist(), t["mesh.n"].tolist()))
    assert combos == [(0.15, 3), (0.15, 4), (0.3, 3), (0.3, 4)]
    assert set(t["status"]) == {"finished"} and set(t["stop_reason"]) == {"strain"}
    assert t["dipole_eigenvalues"].shape == (4, 3) and np.all(t["wall_time"] > 0)
    assert np.all(t["strain"] == pytest.approx(0.3))
    # Physics sanity: the stiff sheet stretches along the flow, more at the larger Ca.
    for n in (3, 4):
        l_low, l_high = (t["half_length"][(t["mesh.n"] == n) & (t["ca"] == ca)][0] for ca in (0.15, 0.3))
        assert 1.0 < l_low < l_high
    for path, l_s in zip(t["run_file"], t["half_length"]):
        with h5py.File(path) as f:
            assert f.attrs["status"] == "finished" and f["observables/half_length"][-1] == l_s
    assert set(t["shape"]) <= {"flat", "unclassified"}
    # `warpsheet info` prints the table: one row per point, sorted by the parameters that vary.
    assert main(["info", str(out / "results.h5")]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[1] == "runs: 4 (4 finished)" and printed[3].split()[:3] == ["ca", "mesh.n", "status"]
    assert [r.split()[:3] for r in printed[4:8]] == [
        ["0.15", "3", "finished"],
        ["0.15", "4", "finished"],
        ["0.3", "3", "finished"],
        ["0.3", "4", "finished"],
    ]

    # Each point's movie (every frame of its run file) and snapshot lie beside its run file.
    from pxr import Usd, UsdGeom

    for path in t["run_file"]:
        movie, png = Path(path).with_suffix(".usdc"), Path(path).with_suffix(".png")
        stage = Usd.Stage.Open(str(movie))
        samples = UsdGeom.Mesh(stage.GetPrimAtPath("/World/sheet_0")).GetPointsAttr().GetTimeSamples()
        with h5py.File(path) as f:
            assert len(samples) == len(f["trajectory/strain"]) == 4
        assert png.stat().st_size > 0

    # Second invocation: nothing runs and no run file or picture is touched.
    before, drawn = mtimes(out), pictures(out)
    assert len(drawn) == 8
    code, err = sweep(toml, out, capsys)
    assert code == 0 and "4 already finished (skipped), 0 to run" in err
    assert mtimes(out) == before and pictures(out) == drawn
    # A missing picture of a finished point is made again, and only that one.
    lost = next(iter(sorted(drawn)))
    (out / "runs" / lost).unlink()
    code, err = sweep(toml, out, capsys)
    assert code == 0 and mtimes(out) == before
    again = pictures(out)
    assert again.keys() == drawn.keys() and [k for k in drawn if again[k] != drawn[k]] == [lost]

    # A lost table is rebuilt from the finished run files, still without running anything.
    (out / "results.h5").unlink()
    code, err = sweep(toml, out, capsys)
    assert "4 already finished" in err and mtimes(out) == before
    assert sorted(read_table(out / "results.h5")["run_id"]) == sorted(t["run_id"])

    # A new grid axis whose one value the base already had renames nothing that ran: still all skipped.
    toml.write_text(SWEEP + "seed = [0]\n")
    code, err = sweep(toml, out, capsys)
    assert "4 already finished (skipped), 0 to run" in err and mtimes(out) == before

    # A run killed mid-way (file not finished) is run again; the finished ones are kept.
    victim = next(iter(sorted(before)))
    with h5py.File(out / "runs" / victim, "r+") as f:
        f.attrs["status"] = "running"
    code, err = sweep(toml, out, capsys)
    assert "3 already finished (skipped), 1 to run" in err
    after = mtimes(out)
    assert after[victim] != before[victim] and all(after[k] == v for k, v in before.items() if k != victim)


def test_failing_run_is_recorded_and_the_others_go_on(tmp_path, capsys):
    toml = tmp_path / "sweep.toml"
    toml.write_text(
        SWEEP.replace('"mesh.n" = [3, 4]', 'initial = ["rest", "missing.h5"]').replace("[0.15, 0.3]", "[0.3]")
    )
    out = tmp_path / "out"
    code, err = sweep(toml, out, capsys, "--no-pictures")
    assert code == 1 and "failed" in err
    assert sorted(p.suffix for p in (out / "runs").iterdir()) == [".h5"]  # --no-pictures: run files only
    t = read_table(out / "results.h5")
    by_initial = {Path(i).name: k for k, i in enumerate(t["initial"])}
    bad, good = by_initial["missing.h5"], by_initial["rest"]
    assert t["status"][bad] == "failed" and "missing.h5" in t["error"][bad] and np.isnan(t["half_length"][bad])
    assert t["status"][good] == "finished" and t["half_length"][good] > 1.0


def test_sweep_file_errors_name_the_field(tmp_path):
    def check(text, match):
        path = tmp_path / "bad.toml"
        path.write_text(text)
        with pytest.raises(SceneError, match=match):
            load_sweep(path)

    check("[grid]\nspeed = [1, 2]\n", "grid.speed: not a scene field")
    check("[grid]\nca = []\n", "grid.ca")
    check("[grid]\nca = [0.1, -1.0]\n", r"grid point \(ca=-1.0\).*scene.ca")
    check("[[ramp]]\nname = 'a'\n", "exactly one scene field")
    check("[sweep]\ncolour = 1\n", "sweep.colour")


def test_sweep_on_an_existing_scheduler(tmp_path, capsys):
    import warp as wp
    from dask.distributed import LocalCluster

    wp.init()  # this process's Warp cache stays as it is when the in-process worker joins
    toml = tmp_path / "sweep.toml"
    toml.write_text(SWEEP.replace('"mesh.n" = [3, 4]', "").replace("[0.15, 0.3]", "[0.3]"))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster:
        code = main(
            ["sweep", str(toml), "--out", str(tmp_path / "out"), "--scheduler", cluster.scheduler_address, "--quiet"]
        )
    assert code == 0, capsys.readouterr().err
    t = read_table(tmp_path / "out" / "results.h5")
    assert list(t["status"]) == ["finished"] and t["half_length"][0] > 1.0


def test_interrupted_run_continues_from_its_checkpoint(tmp_path):
    import warpsheet as ws
    from warpsheet.study.runs import run_scene

    scene = ws.Scene(
        ca=0.3,
        kb=float("inf"),
        strain=0.5,
        output_every=0.05,
        steady_tol=0.0,
        checkpoint_every=20,
        mesh=ws.MeshSpec(n=3),
    )
    path = tmp_path / "r.h5"

    class Interrupt:  # stands in for Ctrl-C after a few frames
        frames = 0

        def append(self, obs):
            Interrupt.frames += 1
            if Interrupt.frames == 6:
                raise KeyboardInterrupt

        def finish(self, *args, **kwargs):
            pass

    with pytest.raises(KeyboardInterrupt):
        ws.Simulation(scene).run(out=path, progress=False, observers=[Interrupt()])
    with h5py.File(path) as f:
        assert f.attrs["status"] == "interrupted"
    row = run_scene(scene, path)
    with h5py.File(path) as f:
        assert f.attrs["status"] == "finished" and f.attrs["resumed"] == 1  # continued, not started again
        np.testing.assert_allclose(f["trajectory/strain"][:], np.arange(11) * 0.05, atol=1e-9)
    assert row["status"] == "finished" and row["strain"] == pytest.approx(0.5)


def test_a_sweep_with_a_run_beyond_the_cost_limits_is_refused_before_any_runs(tmp_path, capsys):
    """Up front, naming the point and how many are over; nothing is created: no --out, no table."""
    toml = tmp_path / "sweep.toml"
    toml.write_text(
        SWEEP.replace('"mesh.n" = [3, 4]', "dt_max = [1e-3, 1e-12, 1e-13]").replace(
            "kb = inf", 'kb = inf\nintegrator = "rk4"'
        )
    )
    out = tmp_path / "out"
    code, err = sweep(toml, out, capsys)
    assert code == 2, err
    last = err.strip().splitlines()[-1]
    assert "sweep run 'ca=0.15_dt_max=1e-12' (4 of the 6 runs are)" in last, last
    assert "steps is more than 1e+08" in last and "--allow-costly" in last
    assert not out.exists()


def test_the_sweep_states_its_total_cost_up_front(tmp_path, capsys):
    from warpsheet.core import budget
    from warpsheet.core.scene import MeshSpec, Scene

    toml = tmp_path / "sweep.toml"
    toml.write_text(SWEEP)
    code, err = sweep(toml, tmp_path / "out", capsys)
    assert code == 0, err
    expected = 0.0
    for ca in (0.15, 0.3):
        for n in (3, 4):
            scene = Scene(ca=ca, kb=float("inf"), strain=0.3, output_every=0.1, steady_tol=0.0, mesh=MeshSpec(n=n))
            expected += budget.estimate(
                scene, scene.mesh.estimated_nodes(), scene.mesh.estimated_l_min()
            ).pair_evaluations
    assert "the 4 runs to do need about" in err and f"{expected:.3g} Stokeslet pair evaluations in all" in err
    code, err = sweep(toml, tmp_path / "out", capsys)  # all finished: nothing to do, no estimate
    assert code == 0 and "runs to do" not in err


def _unequal_columns(path: Path) -> None:
    with h5py.File(path, "a") as f:
        column = f["runs/half_length"][()]
        del f["runs/half_length"]
        f["runs/half_length"] = column[:2]


TABLE_DAMAGES = {
    "empty": lambda p: p.write_bytes(b""),
    "garbage": lambda p: p.write_bytes(bytes(range(256)) * 64),
    "truncated": lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
    "unequal columns": _unequal_columns,
}


def test_a_damaged_table_is_rebuilt_from_the_run_files(tmp_path, capsys):
    toml, out = swept(tmp_path, capsys)
    before, runs = mtimes(out), read_table(out / "results.h5")
    for name, damage in TABLE_DAMAGES.items():
        damage(out / "results.h5")
        code, err = sweep(toml, out, capsys)
        assert code == 0, (name, err)
        assert "rebuilt it from the run files" in err and "4 already finished" in err, (name, err)
        assert mtimes(out) == before  # nothing ran again
        table = read_table(out / "results.h5")
        assert sorted(table["run_id"]) == sorted(runs["run_id"]) and len(table["half_length"]) == 4, name
        assert sorted(p.name for p in out.iterdir()) == ["results.h5", "runs"]  # no temporary left
