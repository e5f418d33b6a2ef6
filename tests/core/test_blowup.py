"""The blow-up guard: NaN/Inf, collapsed or inverted triangles, runaway size or speed,
and an adaptive step that collapses. On any of them a run stops with `BlowUp`
(cause and knob in the message), the run file keeps the last good state, and
`warpsheet run` exits with code 3.
"""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest

import warpsheet as ws
from warpsheet import cli
from warpsheet.core import integrators

# A stiff disc of n = 4 (l_min = 0.25): RK4 is linearly stable up to about 1.2 l_min
# in time units here, i.e. 0.03 strain at ca = 0.1 (docs/accuracy.md). 0.12 is 4x that.
GUARD_CAUSES = ("NaN", "collapsed", "inverted", "runaway node positions", "runaway speed")
UNSTABLE = dict(
    ca=0.1, kb=math.inf, dt=0.12, strain=3.0, output_every=0.36, steady_tol=0.0, integrator="rk4", mesh=ws.MeshSpec(n=4)
)


def test_unstable_step_stops_with_cause_and_knob(cpu, tmp_path):
    sim = ws.Simulation(ws.Scene(**UNSTABLE), cpu_threads=1)
    out = tmp_path / "run.h5"
    with pytest.raises(ws.BlowUp) as info:
        sim.run(out=out, progress=False)
    exc = info.value
    assert any(cause in exc.cause for cause in GUARD_CAUSES)
    assert "dt" in exc.knob and exc.strain < UNSTABLE["strain"]
    with h5py.File(out) as f:
        assert f.attrs["stop_reason"] == "blowup"
        good = f["last_good/positions"][()]
    assert np.all(np.isfinite(good)) and np.abs(good).max() < 10


def test_warpsheet_run_exits_with_code_3_and_names_the_knob(cpu, tmp_path, capsys):
    out = tmp_path / "cli.h5"
    argv = [
        "run",
        "--quiet",
        "--out",
        str(out),
        "--threads",
        "1",
        "--set",
        "integrator=rk4",
    ]  # the main job's is adaptive
    for key, value in UNSTABLE.items():
        argv += ["--set", f"{key}={'inf' if value == math.inf else value}"] if key != "mesh" else ["--set", "mesh.n=4"]
    assert cli.main(argv) == 3
    err = capsys.readouterr().err
    assert "blew up at strain" in err and "Try: a smaller dt" in err and "/last_good" in err


def test_guard_names_each_cause(cpu):
    sim = ws.Simulation(ws.Scene(ca=0.1, kb=1e-3, strain=1.0, mesh=ws.MeshSpec(n=4)), cpu_threads=1)
    x = sim.positions()
    sim.check_health(x, x, 0.0)  # the rest state is healthy, before and after a step
    sim.step(1)
    sim.check_health(sim.positions(), x, 0.0)

    bad = x.copy()
    bad[3] = np.nan
    with pytest.raises(ws.BlowUp, match="NaN"):
        sim.check_health(bad, x, 0.0)
    good_x = sim.positions()
    sim.x.assign(bad)  # the run loop observes before it checks: NaN must get that far
    assert np.all(np.isnan(sim.observe()["dipole_eigenvalues"]))
    sim.x.assign(good_x)

    squashed = x.copy()
    t = sim.mesh.triangles[0]
    squashed[t[2]] = 0.5 * (squashed[t[0]] + squashed[t[1]])  # a triangle of zero area
    with pytest.raises(ws.BlowUp, match="collapsed"):
        sim.check_health(squashed, x, 0.0)

    with pytest.raises(ws.BlowUp, match="runaway node positions"):
        sim.check_health(x * 2000.0, x, 0.0)

    # A healthy state, but a step so long that the edges would turn over within it.
    sim.last_step = 1e4
    with pytest.raises(ws.BlowUp, match="runaway speed"):
        sim.check_health(sim.positions(), x, 0.0)


def test_inverted_triangle_of_a_flat_sheet(cpu):
    sim = ws.Simulation(ws.Scene(ca=0.1, kb=math.inf, mesh=ws.MeshSpec(n=4)), cpu_threads=1)
    x = sim.positions()
    flipped = x.copy()
    centre = sim.mesh.triangles[0][0]
    flipped[centre, [0, 2]] += 3 * sim.mesh.l_min  # drag one node across its neighbours
    with pytest.raises(ws.BlowUp, match="inverted|collapsed"):
        sim.check_health(flipped, x, 0.0)


def test_collapsing_adaptive_step_is_a_blowup_with_exit_code_3(cpu, tmp_path, capsys, monkeypatch):
    """An adaptive step that cannot meet its tolerance (here: allowed to shrink by at most
    half, at a tolerance the first step cannot meet) ends as a blow-up naming rtol."""
    monkeypatch.setattr(integrators.EmbeddedRK, "MIN_STEP_FRACTION", 0.5)
    out = tmp_path / "adaptive.h5"
    argv = [
        "run",
        "--quiet",
        "--out",
        str(out),
        "--threads",
        "1",
        "--set",
        "mesh.n=3",
        "--set",
        "kb=inf",
        "--set",
        "integrator=dopri5",
        "--set",
        "rtol=1e-12",
        "--set",
        "atol=0",
        "--set",
        "dt=0.05",
        "--set",
        "strain=0.5",
    ]
    assert cli.main(argv) == 3
    err = capsys.readouterr().err
    assert "adaptive step collapsed" in err and "rtol" in err


def test_bounded_oscillation_past_the_stability_limit_is_caught(cpu, monkeypatch):
    """Just past RK4's bending limit the run does not explode: the bending force saturates
    and the sheet settles into a bounded mesh-scale zig-zag, wrong but finite. Only the
    step-doubling test sees it; with that test switched off the run "finishes"."""
    limit = 0.219 * 0.02 * ws.disc(4).l_min ** 3 / 1.0  # linear RK4 limit in strain (docs/accuracy.md)
    scene = ws.Scene(
        ca=0.02,
        kb=1.0,
        dt=1.5 * limit,
        strain=300 * limit,
        output_every=50 * limit,
        steady_tol=0.0,
        perturb=1e-3,
        integrator="rk4",
        mesh=ws.MeshSpec(n=4),
    )
    from warpsheet.core import engine as simulation

    monkeypatch.setattr(simulation, "UNRESOLVED_STEP_GAP", math.inf)
    wrong = ws.Simulation(scene, cpu_threads=1).run(progress=False)
    right = ws.Simulation(scene.replace(dt=0.5 * limit), cpu_threads=1).run(progress=False)
    assert wrong.stop_reason == "strain" and np.all(np.isfinite(wrong.positions))
    assert abs(wrong.half_length - right.half_length) > 0.01  # silently wrong
    monkeypatch.undo()
    with pytest.raises(ws.BlowUp, match="does not resolve the motion"):
        ws.Simulation(scene, cpu_threads=1).run(progress=False)
