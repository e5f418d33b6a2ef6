"""Steady-state detection (rotation about the stretching axis counts as steady) and
quasi-static Ca ramps: continuation from the previous state, branch-end brackets
narrowed by bisection, restarts after runaways, resumption without rerunning."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import warpsheet as ws
from warpsheet.analysis.field import elastic_forces
from warpsheet.core import mesh as meshes
from warpsheet.core.observables import dipole_eigenvalues, force_dipole, half_length
from warpsheet.runner import SteadyState
from warpsheet.study.ramp import RampSpec, expand_values, load_manifest, run_ramp

AXIS = np.array([0.0, 0.0, 1.0])


def rotation(axis, angle):
    """Rodrigues rotation matrix about a unit axis."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


@pytest.fixture(scope="module")
def wrinkled_state():
    """An asymmetric, S-like bent and stretched disc with its real elastic + bending forces."""
    mesh = meshes.disc(5)
    x = mesh.vertices.copy()
    x[:, 2] *= 1.4
    x[:, 0] *= 0.8
    x[:, 1] = 0.25 * np.sin(2.5 * x[:, 0]) + 0.05 * x[:, 2] * x[:, 0]
    scene = ws.Scene(ca=0.25, kb=1e-3, phi0=0.0, mesh=ws.MeshSpec(n=5))
    return x, elastic_forces(scene, mesh, x)


def feed(detector, frames):
    return [detector.update(half_length(x, AXIS), dipole_eigenvalues(force_dipole(x, f)), x) for x, f in frames]


def test_rigidly_rotating_shape_counts_as_steady(wrinkled_state):
    x, f = wrinkled_state
    frames = [(x @ rotation(AXIS, 0.2 * k).T, f @ rotation(AXIS, 0.2 * k).T) for k in range(8)]
    # The nodes really move: a test on positions would never call this steady.
    assert np.abs(frames[-1][0] - frames[0][0]).max() > 0.2
    verdicts = feed(SteadyState(tol=1e-9, window=4), frames)
    assert verdicts[:4] == [False] * 4  # not before a full window
    assert all(verdicts[4:])


def test_rotation_about_another_axis_or_stretching_is_not_steady(wrinkled_state):
    x, f = wrinkled_state
    tilted = [(x @ rotation([1.0, 0.0, 0.0], 0.05 * k).T, f @ rotation([1.0, 0.0, 0.0], 0.05 * k).T) for k in range(8)]
    assert not any(feed(SteadyState(tol=1e-4, window=4), tilted))
    growing = [(x * [1.0, 1.0, 1.0 + 1e-3 * k], f) for k in range(8)]
    assert not any(feed(SteadyState(tol=1e-4, window=4), growing))
    # A change in a small dipole eigenvalue alone (l fixed) also keeps the state unsteady.
    detector = SteadyState(tol=1e-4, window=2)
    verdicts = [detector.update(1.5, [-0.3, -0.01 * (1 + 0.1 * k), 4.0]) for k in range(6)]
    assert not any(verdicts)
    assert not any(feed(SteadyState(tol=0.0, window=1), [(x, f)] * 4))  # tol = 0 turns it off


def test_ramp_spec_from_table_and_ranges():
    spec = RampSpec.from_dict(
        {"name": "down", "ca": {"start": 0.4, "stop": 0.2, "step": 0.1}, "refine": 2, "strain": 5.0}
    )
    assert spec.parameter == "ca" and spec.values == (0.4, 0.3, 0.2)
    assert spec.overrides == {"strain": 5.0} and spec.refine == 2
    assert expand_values("0.1:0.3:0.1", "x") == [0.1, 0.2, 0.3]
    assert expand_values("0.3,0.1", "x") == [0.3, 0.1]
    with pytest.raises(ws.SceneError, match="exactly one scene field"):
        RampSpec.from_dict({"ca": [0.1], "kb": [1.0]})
    with pytest.raises(ws.SceneError, match="on_unbounded"):
        RampSpec.from_dict({"ca": [0.1], "on_unbounded": "sometimes"})
    with pytest.raises(ws.SceneError, match="step"):
        expand_values({"start": 0.1, "stop": 0.3, "step": -0.1}, "ramp.ca")


STIFF = dict(
    kb=float("inf"),
    strain=20.0,
    dt_max=2.5e-3,
    output_every=0.1,
    steady_tol=1e-4,
    max_half_length=4.0,
    mesh=ws.MeshSpec(n=3),
)


def test_up_ramp_brackets_the_end_of_the_compact_branch(tmp_path):
    base = ws.Scene(ca=0.2, **STIFF)
    spec = RampSpec(parameter="ca", values=(0.3, 0.6), refine=1, name="up")
    result = run_ramp(base, spec, tmp_path / "up")
    steps = result.ramp_steps()
    assert result.complete and [s.value for s in steps] == [0.3, 0.6]
    low, high = steps
    assert low.initial == "rest" and low.row["stop_reason"] == "steady" and low.row["half_length"] > 1.1
    assert high.initial == low.path  # continuation from the previous steady state
    assert high.row["stop_reason"] == "unbounded" and high.row["half_length"] > base.max_half_length
    (bracket,) = result.brackets
    refine = [s for s in result.steps if s.role == "refine"]
    assert len(refine) == 1 and refine[0].value == pytest.approx(0.45) and refine[0].initial == low.path
    # The bisection run lands on the side it resembles, halving the bracket.
    if refine[0].outcome == "unbounded":
        assert (bracket.from_value, bracket.to_value) == (0.3, pytest.approx(0.45))
    else:
        assert (bracket.from_value, bracket.to_value) == (pytest.approx(0.45), 0.6)
    assert bracket.to_outcome == "unbounded" and bracket.bisections == 1

    # Resumable: a second call reuses every finished file and finds the same bracket.
    mtimes = {s.path: Path(s.path).stat().st_mtime_ns for s in result.steps}
    again = run_ramp(base, spec, tmp_path / "up")
    assert {s.path: Path(s.path).stat().st_mtime_ns for s in again.steps} == mtimes
    assert (again.brackets[0].lo, again.brackets[0].hi) == (bracket.lo, bracket.hi)
    loaded = load_manifest(tmp_path / "up")
    assert loaded.complete and [s.path for s in loaded.steps] == [s.path for s in result.steps]


def test_down_ramp_from_a_stretched_state_restarts_after_runaways(tmp_path):
    base = ws.Scene(ca=0.2, **STIFF)
    spec = RampSpec(
        parameter="ca", values=(0.6, 0.2), stretch_to=2.5, stretch_ca=0.6, on_unbounded="restart", name="down"
    )
    result = run_ramp(base, spec, tmp_path / "down")
    pre, high, low = result.steps
    assert pre.role == "prestretch" and pre.row["half_length"] > 2.5 and pre.row["stop_reason"] == "unbounded"
    assert high.initial == pre.path and high.outcome == "unbounded"
    assert low.initial == pre.path  # restarted from the stretched state, not from the runaway
    assert low.outcome == "bounded" and low.row["half_length"] < 2.0  # collapsed to the compact branch
    (bracket,) = result.brackets
    assert (bracket.from_value, bracket.to_value) == (0.6, 0.2)


def _fake_runs(l_of_value):
    """A stand-in for run_ramp's runner: the outcome is a given function of the value."""
    from warpsheet.study.ramp import Step

    made = []

    def run(role, index, value, initial, path, **changes):
        l_s = l_of_value(value)
        row = {
            "status": "finished",
            "stop_reason": "unbounded" if l_s is None else "steady",
            "half_length": l_s or 99.0,
        }
        made.append(Step(role, index, value, str(path), initial, row))
        return made[-1]

    return run, made


def test_bisection_drops_a_steep_continuous_change_and_keeps_a_jump(tmp_path):
    from warpsheet.study.ramp import _bisect

    spec = RampSpec(parameter="ca", values=(0.2, 0.3), refine=4, jump=0.15)
    steep = lambda ca: 1.0 + 40.0 * (ca - 0.2) ** 2  # noqa: E731  continuous, 40% change over the step
    run, made = _fake_runs(steep)
    a, b = run("step", 0, 0.2, "rest", "a"), run("step", 1, 0.3, "a", "b")
    assert _bisect(a, b, spec, tmp_path, run) is None
    jump = lambda ca: 1.2 + ca if ca < 0.263 else None  # noqa: E731  runs away above 0.263
    run, made = _fake_runs(jump)
    a, b = run("step", 0, 0.2, "rest", "a"), run("step", 1, 0.3, "a", "b")
    bracket = _bisect(a, b, spec, tmp_path, run)
    assert bracket.lo < 0.263 < bracket.hi and bracket.hi - bracket.lo == pytest.approx(0.1 / 2**4)
    assert bracket.bisections == 4 and bracket.to_outcome == "unbounded"
    assert all(s.initial == "a" for s in made[2:])  # every bisection run starts where the off-branch step did


def test_ramp_picture_without_runaways_keeps_its_panel_inside_the_figure(tmp_path):
    # an empty unclipped runaway line used to count as a box at the figure's origin, so
    # tight_layout shrank every panel of a ramp figure that had no runaway
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from warpsheet.study.ramp import plot_branches

    result = run_ramp(ws.Scene(ca=0.2, **STIFF), RampSpec(parameter="ca", values=(0.3,), name="up"), tmp_path / "up")
    assert all(s.outcome == "bounded" for s in result.ramp_steps())
    fig, ax = plt.subplots()
    plot_branches(ax, [result])
    fig.canvas.draw()
    box = ax.get_tightbbox(fig.canvas.get_renderer())
    plt.close(fig)
    assert box.x0 >= 0 and box.y0 >= 0


def _moving_runs(l_of_value, moving):
    """Like _fake_runs, but the values in `moving` stop at the strain limit with l still changing."""
    from warpsheet.study.ramp import Step

    made = []

    def run(role, index, value, initial, path, **changes):
        l_s = l_of_value(value)
        still = any(abs(value - m) < 1e-12 for m in moving)
        row = {
            "status": "finished",
            "stop_reason": "unbounded" if l_s is None else ("strain" if still else "steady"),
            "half_length": l_s or 99.0,
            "steady_tol": 1e-4,
            "l_spread": 3e-3 if still else 2e-5,
        }
        made.append(Step(role, index, value, str(path), initial, row))
        return made[-1]

    return run, made


def test_a_bracket_whose_on_branch_end_is_still_moving_is_flagged(tmp_path):
    from warpsheet.study.ramp import _bisect

    spec = RampSpec(parameter="ca", values=(0.36, 0.34), refine=4, jump=0.15)
    collapse = lambda ca: 8.6 if ca >= 0.345 else 1.96  # noqa: E731  the branch ends at 0.345
    # The bisection at 0.35 lands on the branch but is still moving (it may be leaving too).
    run, made = _moving_runs(collapse, moving=(0.35,))
    a, b = run("step", 0, 0.36, "rest", "a"), run("step", 1, 0.34, "a", "b")
    bracket = _bisect(a, b, spec, tmp_path, run)
    assert bracket.bisections == 4 and bracket.lo < 0.345 <= bracket.hi  # bisection goes on as before
    assert bracket.unsettled is False  # its on-branch end is a later, settled bisection run
    # A still-moving on-branch end at the end of the bisection is flagged.
    spec1 = RampSpec(parameter="ca", values=(0.36, 0.34), refine=1, jump=0.15)
    run, made = _moving_runs(collapse, moving=(0.35,))
    a, b = run("step", 0, 0.36, "rest", "a"), run("step", 1, 0.34, "a", "b")
    bracket = _bisect(a, b, spec1, tmp_path, run)
    assert not made[2].settled and "still moving" in made[2].describe()
    assert (bracket.from_value, bracket.to_value) == (pytest.approx(0.35), 0.34)
    assert bracket.unsettled is True
    # A still-moving off-branch end is only on its way (it has left already): not flagged.
    run, made = _moving_runs(collapse, moving=(0.34,))
    a, b = run("step", 0, 0.36, "rest", "a"), run("step", 1, 0.34, "a", "b")
    assert _bisect(a, b, spec1, tmp_path, run).unsettled is False


def test_a_real_step_cut_short_while_stretching_is_unsettled_and_its_bracket_flagged(tmp_path):
    import h5py

    from warpsheet.study.runs import summarize_run

    # Strain 1.5 at Ca = 0.3 stops a stiff disc from rest mid-stretch; 0.6 runs away.
    base = ws.Scene(ca=0.2, **{**STIFF, "strain": 1.5, "steady_window": 0.5, "max_half_length": 3.0})
    spec = RampSpec(parameter="ca", values=(0.3, 0.6), refine=0, name="short")
    lines = []
    result = run_ramp(base, spec, tmp_path / "short", log=lines.append)
    low, high = result.ramp_steps()
    assert low.row["stop_reason"] == "strain" and high.outcome == "unbounded"
    with h5py.File(low.path, "r") as f:  # the row's spread, from the file directly
        s, l = f["observables/strain"][:], f["observables/half_length"][:]
    tail = l[s >= s[-1] - 0.5 - 1e-9]
    assert low.row["l_spread"] == pytest.approx((tail.max() - tail.min()) / tail[-1], rel=1e-12)
    assert low.row["l_spread"] > 1e-4 and not low.settled
    (bracket,) = result.brackets
    assert bracket.from_value == 0.3 and bracket.unsettled is True
    assert any("still moving" in line and "run that step longer" in line for line in lines)
    # The flag survives the manifest.
    (again,) = load_manifest(tmp_path / "short").brackets
    assert again.from_value == 0.3 and again.unsettled is True
    # Run long enough, the same step settles by the steady test, whose spread the row reports.
    (long,) = run_ramp(
        ws.Scene(ca=0.2, **STIFF), RampSpec(parameter="ca", values=(0.3,), name="long"), tmp_path / "long"
    ).ramp_steps()
    assert long.row["stop_reason"] == "steady" and long.settled
    assert summarize_run(long.path)["l_spread"] <= 1e-4


def test_a_manifest_from_before_the_flag_is_judged_from_its_steps(tmp_path):
    import json

    base = ws.Scene(ca=0.2, **{**STIFF, "strain": 1.5, "steady_window": 0.5, "max_half_length": 3.0})
    run_ramp(base, RampSpec(parameter="ca", values=(0.3, 0.6), name="old"), tmp_path / "old")
    manifest = tmp_path / "old" / "ramp.json"
    data = json.loads(manifest.read_text())
    del data["brackets"][0]["unsettled"]
    manifest.write_text(json.dumps(data))
    (judged,) = load_manifest(tmp_path / "old").brackets
    assert judged.from_value == 0.3 and judged.unsettled is True
