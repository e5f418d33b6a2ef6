"""Pseudo-arclength continuation: the folds of an analytic S-curve through the same
tracer that sheets use, the S-shaped l_s(Ca) of a coarse stiff sheet with an
unstable middle branch that really separates the two stable ones, the branch
file and plot, and clear errors for bad requests."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

import warpsheet as ws
from warpsheet.analysis.continuation import (
    ContinuationError,
    NoFoldError,
    Tracer,
    load_branch,
    load_branches,
    make_tracer,
    plot_branch,
    save_branch,
    trace,
    trace_sheet,
)
from warpsheet.cli import main
from warpsheet.core.observables import half_length
from warpsheet.core.scene import SceneError
from warpsheet.study.overlays import load_overlay

A = 1.0  # S-curve p = y^3 - A y: folds at y = +-sqrt(A/3), p = -+2 (A/3)^1.5
FOLD = 2.0 * (A / 3.0) ** 1.5


class MixedSCurve:
    """dy/dt = f(y, p) with an S-shaped branch in y1, slaved y2 and y3, seen through a
    fixed rotation z = Q y so that every unknown takes part. Folds at p = +-FOLD;
    the middle branch (|y1| < sqrt(A/3)) has one unstable mode."""

    fd_step = 1e-7

    def __init__(self):
        rng = np.random.default_rng(3)
        self.q, _ = np.linalg.qr(rng.standard_normal((3, 3)))

    def f(self, y, p):
        return np.array([p - y[0] ** 3 + A * y[0], -2.0 * y[1] + y[0] ** 2, -y[2] + y[0] * y[1]])

    def residual(self, z, param):
        return self.q @ self.f(self.q.T @ z, param[1])

    def measure(self, z):
        return float((self.q.T @ z)[0])

    def state(self, y1):
        y2 = y1**2 / 2
        return self.q @ np.array([y1, y2, y1 * y2])


@pytest.fixture(scope="module")
def s_curve_branch():
    problem = MixedSCurve()
    y1 = np.roots([1, 0, -A, 1.0])  # p = -1: y^3 - y = -1, the one real root
    y1 = float(y1[np.abs(y1.imag) < 1e-12].real[0])
    return problem, trace(problem, "p", -1.0, 1.0, problem.state(y1), ds=0.05, ds_max=0.1, progress=False)


def test_analytic_s_curve_folds_are_found_where_they_are(s_curve_branch):
    _, branch = s_curve_branch
    assert branch.stop_reason == "reached_end"
    assert [f.kind for f in branch.folds] == ["max", "min"]
    for fold, exact in zip(branch.folds, (FOLD, -FOLD)):
        assert abs(fold.param - exact) < 1e-6
        assert abs(fold.param - exact) <= fold.error  # the error estimate bounds the actual error
        assert fold.error < 1e-4
        assert fold.measure == pytest.approx(-np.sign(exact) * np.sqrt(A / 3), abs=1e-3)
    # Every point is on the curve.
    y1 = branch.measures
    assert np.abs(branch.params - (y1**3 - A * y1)).max() < 1e-8


def test_analytic_s_curve_stability_changes_at_the_folds(s_curve_branch):
    _, branch = s_curve_branch
    y1 = branch.measures
    middle = np.abs(y1) < np.sqrt(A / 3) - 1e-3
    outer = np.abs(y1) > np.sqrt(A / 3) + 1e-3
    assert middle.sum() >= 3 and outer.sum() >= 6
    assert np.all(branch.n_unstable[middle] == 1)
    assert np.all(branch.n_unstable[outer] == 0)
    assert np.all(branch.det_sign[middle] == 1) and np.all(branch.det_sign[outer] == -1)  # 3 eigenvalues
    # The leading growth rate is df1/dy1 = A - 3 y1^2.
    assert np.allclose(branch.leading_growth[middle], A - 3 * y1[middle] ** 2, atol=1e-6)


def test_branch_file_plot_and_overlay(s_curve_branch, tmp_path):
    problem, branch = s_curve_branch
    save_branch(tmp_path / "b.h5", branch)
    data = load_branch(tmp_path / "b.h5")
    assert np.array_equal(data["param"], branch.params)
    assert np.array_equal(data["n_unstable"], branch.n_unstable)
    assert np.allclose(data["folds"]["param"], [f.param for f in branch.folds])
    with pytest.raises(SceneError, match="exists"):
        save_branch(tmp_path / "b.h5", branch)

    ramp = tmp_path / "ramp.h5"
    with h5py.File(ramp, "w") as f:
        f["ramp/p"] = [-1.0, 0.0, 0.3]
        f["ramp/half_length"] = [-1.32, -1.0, -0.85]
        f["ramp"].attrs["direction"] = "up"
    overlay = load_overlay(ramp, "p")
    assert overlay["kind"] == "ramp up" and np.allclose(overlay["param"], [-1.0, 0.0, 0.3])
    plot_branch(tmp_path / "b.png", branch, [overlay], title="S-curve")
    assert (tmp_path / "b.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(SceneError, match="no such file"):
        load_overlay(tmp_path / "missing.h5", "p")


@pytest.fixture(scope="module")
def sheet_branch(cpu):
    scene = ws.Scene(ca=0.3, c=1e-5, mesh=ws.MeshSpec(n=4), max_half_length=12)
    return trace_sheet(scene, "ca", 0.3, 0.4, ds=0.05, ds_max=0.1, progress=False)


def test_stiff_sheet_s_curve_has_two_folds_and_an_unstable_middle(sheet_branch):
    branch, problem = sheet_branch
    assert branch.stop_reason == "reached_end"
    upper, lower = branch.folds
    assert (upper.kind, lower.kind) == ("max", "min")
    assert lower.param < upper.param  # bistable between the folds
    assert upper.measure < lower.measure  # the compact branch ends first, the stretched one later
    assert upper.error < 1e-4 and lower.error < 1e-4
    k1, k2 = upper.index, lower.index
    # Stable, then one mirror-symmetric unstable mode between the folds, then stable again.
    assert np.all(branch.n_unstable_symmetric[: k1 - 1] == 0)
    assert np.all(branch.n_unstable_symmetric[k1 + 2 : k2 - 1] == 1)
    assert np.all(branch.n_unstable_symmetric[k2 + 2 :] == 0)
    # The determinant changes sign at each fold.
    assert branch.det_sign[k1 - 2] == -branch.det_sign[k1 + 2]
    assert branch.det_sign[k2 - 2] == -branch.det_sign[k2 + 2]
    # Every point is steady: Newton from it at the same Ca does not move.
    mid = (k1 + k2) // 2
    z = branch.states[mid]
    assert np.abs(problem.residual(z, ("ca", branch.params[mid]))).max() < 1e-8


def test_middle_branch_separates_compact_from_stretched(sheet_branch):
    """Nudged along its unstable mode, a middle-branch state runs to the stretched side
    one way and to the compact side the other, in RK4."""
    branch, problem = sheet_branch
    k = (branch.folds[0].index + branch.folds[1].index) // 2
    ca, x_s = branch.params[k], problem.positions(branch.states[k])
    problem.set_param("ca", ca)
    q = problem._gauge_basis(x_s)
    sym = problem._symmetric_basis(q)
    lam, vecs = np.linalg.eig(sym.T @ problem.jacobian(x_s, q) @ sym)
    j = int(np.argmax(lam.real))
    assert lam[j].real > 0.05
    mode = (q @ sym @ vecs[:, j].real).reshape(-1, 2)
    mode /= np.abs(mode).max()
    axis = problem.scene.stretching_axis
    l_s = half_length(x_s, axis)
    strain = 8.0  # grows by exp(lambda strain) ~ 2.6 in the linear regime
    starts, ends = [], []
    for sign in (+1, -1):
        x0 = x_s.copy()
        x0[:, [0, 2]] += sign * 1e-3 * mode
        sim = ws.Simulation(problem.scene.replace(ca=float(ca), dt=4e-3, integrator="rk4"), cpu_threads=1, positions=x0)
        sim.step(round(strain / 4e-3))
        starts.append(half_length(x0, axis) - l_s)
        ends.append(half_length(sim.positions(), axis) - l_s)
    assert ends[0] * ends[1] < 0  # to opposite sides
    # Moving away at the predicted growth rate, not settling back.
    for s0, e in zip(starts, ends):
        assert e / s0 == pytest.approx(np.exp(lam[j].real * strain), rel=0.05)


def test_stretched_sheet_branch_point_breaks_the_fore_aft_mirror(sheet_branch):
    """On n = 4 the symmetric stretched branch loses stability to a mode odd under z -> -z
    (the mirror across the stretching axis's normal plane) at a branch point; the branch
    that leaves it keeps x -> -x, is steady, and is really asymmetric."""
    branch, problem = sheet_branch
    assert branch.symmetries == ["mirror x", "mirror z"]
    (bp,) = branch.branch_points
    assert bp.sector == "odd in mirror z" and bp.broken == ["mirror z"]
    assert branch.folds[1].param < bp.param and bp.measure > branch.folds[1].measure  # on the stretched branch
    assert bp.error < 1e-6 and abs(bp.eigenvalue) < 1e-6
    j = branch.sectors.index("odd in mirror z")
    k = bp.index
    assert branch.sector_near_zero[k, j] * branch.sector_near_zero[k + 1, j] < 0
    assert branch.sector_unstable[k, j] == 0 and branch.sector_unstable[k + 1, j] == 1  # the mode goes unstable there
    tracer = Tracer(problem, "ca", p_scale=0.1, tol=1e-9)
    half = tracer.switch(bp, +1, 0.3, 0.4, ds=0.05, ds_max=0.1, max_points=8, progress=False)
    assert half.symmetries == ["mirror x"] and half.sectors == ["even", "odd in mirror x"]
    ops = problem.symmetry_operators
    for z, ca in zip(half.states[1:], half.params[1:]):
        assert np.abs(problem.residual(z, ("ca", ca))).max() < 1e-8
        assert np.abs(ops["mirror x"] @ z - z).max() < 1e-10
        assert np.abs(ops["mirror z"] @ z - z).max() > 1e-4  # broken
        # Its mirror image is the other half: steady too.
        assert np.abs(problem.residual(ops["mirror z"] @ z, ("ca", ca))).max() < 1e-8
    assert np.all(np.diff(np.abs(half.asymmetry)) > 0)  # moving away from the symmetric branch
    assert np.all(half.n_unstable[1:] == 0)  # supercritical on this mesh: the asymmetric states are stable


def test_unknown_parameter_and_empty_ranges_are_refused(cpu):
    scene = ws.Scene(ca=0.3, mesh=ws.MeshSpec(n=4))
    with pytest.raises(SceneError, match=r"--param 'eta'.*choose one of ca"):
        trace_sheet(scene, "eta", 0.1, 0.2)
    with pytest.raises(SceneError, match="kb = inf"):
        trace_sheet(scene, "kb", 1e-3, 1e-2)
    with pytest.raises(ContinuationError, match="two different"):
        trace_sheet(scene, "ca", 0.2, 0.2)
    with pytest.raises(SceneError, match=r"--from ca = -0.1"):
        trace_sheet(scene, "ca", -0.1, 0.2)
    with pytest.raises(SceneError, match=r"--to c = 2"):
        trace_sheet(scene, "c", 0.0, 2.0)


def test_range_without_a_fold_is_an_error_when_folds_are_required(cpu):
    # A strongly hardening sheet: l_s grows monotonically with Ca.
    scene = ws.Scene(ca=0.2, c=1e-2, mesh=ws.MeshSpec(n=4))
    with pytest.raises(NoFoldError, match=r"no fold in this range.*monotonically"):
        trace_sheet(scene, "ca", 0.2, 0.5, ds=0.1, ds_max=0.2, stability=False, require_folds=True, progress=False)
    problem = MixedSCurve()
    with pytest.raises(NoFoldError, match="--from 1 --to 2"):
        trace(problem, "p", 1.0, 2.0, problem.state(1.3247), require_folds=True, progress=False, stability=False)


def test_continue_command_exit_codes(tmp_path, cpu, capsys):
    scene_file = tmp_path / "s.toml"
    scene_file.write_text("ca = 0.2\nc = 1e-2\n[mesh]\nn = 4\n")
    out = tmp_path / "b.h5"
    assert main(["continue", str(scene_file), "--param", "nope", "--from", "0.1", "--to", "0.2"]) == 2
    assert main(["continue", str(scene_file), "--param", "ca", "--from", "0.2", "--to", "0.2"]) == 2
    assert (
        main(
            [
                "continue",
                str(scene_file),
                "--param",
                "ca",
                "--from",
                "0.2",
                "--to",
                "0.3",
                "--require-folds",
                "--no-stability",
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    lines = [s for s in capsys.readouterr().err.splitlines() if s.startswith("warpsheet:")]
    assert len(lines) == 3
    assert "nope" in lines[0] and "two different" in lines[1] and "no fold" in lines[2]
    assert (
        main(
            [
                "continue",
                str(scene_file),
                "--param",
                "ca",
                "--from",
                "0.2",
                "--to",
                "0.3",
                "--ds-max",
                "0.2",
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    with h5py.File(out) as f:
        assert f.attrs["param"] == "ca" and "scene" in f.attrs
        assert f["branch/positions"].shape[1:] == (41, 3)
        assert np.all(f["branch/n_unstable"][:] == 0)
    assert out.with_suffix(".png").is_file()


# -- branch points: a mirror-symmetric toy with an exact pitchfork ------------------------------

P0 = 0.2  # pitchfork where p - P0 - p^2 = 0 on the trivial branch a = c = 0, b = p^2
PITCHFORK = (1 - np.sqrt(1 - 4 * P0)) / 2


class Pitchfork:
    """F = ((p - P0) a - a^3 - a b, -b + p^2 + a^2, -c + a b), odd in (a, c) under the mirror
    M = diag(-1, 1, -1). Trivial branch a = c = 0, b = p^2, whose eigenvalue p - P0 - p^2 in
    the odd sector crosses zero at p = (1 - sqrt(1 - 4 P0))/2 (a supercritical pitchfork;
    the eigenvalue is not linear in p, so locating it takes iterations); the two halves of
    the other branch are a = +-sqrt((p - P0 - p^2)/2), b = p^2 + a^2, c = a b."""

    fd_step = 1e-7
    symmetry_operators = {"mirror": np.diag([-1.0, 1.0, -1.0])}

    def residual(self, z, param):
        a, b, c = z
        p = param[1]
        return np.array([(p - P0) * a - a**3 - a * b, -b + p**2 + a**2, -c + a * b])

    def measure(self, z):
        return float(z[1])


class PitchforkNoSymmetry(Pitchfork):
    """The same system, declaring no symmetry: found by det(J) * sign(dp/ds) alone."""

    symmetry_operators = None


def _pitchfork_branches(problem, ds, switch=True):
    return trace(
        problem, "p", 0.1, 0.6, np.array([0.0, 0.01, 0.0]), ds=ds, ds_max=max(ds, 0.1), switch=switch, progress=False
    )


@pytest.fixture(scope="module")
def pitchfork_branches():
    return _pitchfork_branches(Pitchfork(), 0.05)


def test_pitchfork_is_located_where_it_is(pitchfork_branches):
    main_branch = pitchfork_branches[0]
    assert main_branch.symmetries == ["mirror"] and main_branch.sectors == ["even", "odd in mirror"]
    assert main_branch.stop_reason == "reached_end" and not main_branch.folds
    (bp,) = main_branch.branch_points
    assert bp.sector == "odd in mirror" and bp.broken == ["mirror"]
    assert abs(bp.param - PITCHFORK) < 1e-8
    assert abs(bp.param - PITCHFORK) <= bp.error < 1e-6  # the error estimate bounds the actual error
    assert abs(bp.eigenvalue) < 1e-6
    # The null vector of J there: (1, 0, b) with b = p^2 (dF3/da = b, dF3/dc = -1), unit RMS length.
    phi = bp.null_vector / bp.null_vector[0]
    assert np.allclose(phi, [1.0, 0.0, PITCHFORK**2], atol=1e-6)
    assert np.linalg.norm(bp.null_vector) == pytest.approx(np.sqrt(3))
    # The trivial branch: stable below the pitchfork, one unstable (mirror-odd) mode above.
    below, above = main_branch.params < PITCHFORK - 1e-3, main_branch.params > PITCHFORK + 1e-3
    assert np.all(main_branch.n_unstable[below] == 0) and np.all(main_branch.n_unstable[above] == 1)
    assert np.all(main_branch.n_unstable_symmetric == 0)
    assert np.allclose(main_branch.states[:, 1], main_branch.params**2, atol=1e-9)


def test_branch_switching_finds_both_halves(pitchfork_branches):
    halves = pitchfork_branches[1:]
    assert len(halves) == 2
    signs = []
    for half in halves:
        assert half.stop_reason == "left_range" and half.params.max() > 0.6 - 1e-9
        assert half.symmetries == []  # the mirror is broken
        a, b, c = half.states[1:].T
        p = half.params[1:]
        assert np.allclose(a**2, (p - P0 - p**2) / 2, atol=1e-8)
        assert np.allclose(b, p**2 + a**2, atol=1e-8) and np.allclose(c, a * b, atol=1e-8)
        assert np.all(half.n_unstable[1:] == 0)  # supercritical: the new branch takes over stability
        assert not half.branch_points[1:]  # nothing else happens on it
        signs.append(np.sign(a[-1]))
        assert np.all(np.sign(half.asymmetry[1:]) == np.sign(half.asymmetry[1]))
    assert sorted(signs) == [-1, 1]


def test_branch_point_location_does_not_depend_on_the_step():
    located = []
    for ds in (0.05, 0.013, 0.0071):
        branch = _pitchfork_branches(Pitchfork(), ds, switch=False)
        bp = branch.branch_points[0]
        assert abs(bp.param - PITCHFORK) <= bp.error < 2e-8
        located.append(bp.param)
    assert max(located) - min(located) < 5e-9


def test_branch_point_without_declared_symmetry():
    branches = _pitchfork_branches(PitchforkNoSymmetry(), 0.05)
    main_branch = branches[0]
    assert main_branch.sectors == ["all"]
    (bp,) = main_branch.branch_points
    assert bp.sector == "all" and bp.broken == []
    assert abs(bp.param - PITCHFORK) < 1e-7 and abs(bp.param - PITCHFORK) <= bp.error
    # Switching along the null vector still reaches both halves.
    ends = sorted(float(np.sign(b.states[-1, 0])) for b in branches[1:])
    assert ends == [-1.0, 1.0]


P1, P2 = 0.4, 0.7  # bridge: a second branch a^2 = (p - P1)(P2 - p) between two pitchforks


class Bridge:
    """F = (a ((p - P1)(P2 - p) - a^2), -b + p): the trivial branch a = 0 loses stability at
    p = P1 and regains it at P2; the branch between them rejoins it at P2."""

    fd_step = 1e-7
    symmetry_operators = {"mirror": np.diag([-1.0, 1.0])}

    def residual(self, z, param):
        a, b = z
        p = param[1]
        return np.array([a * ((p - P1) * (P2 - p) - a**2), -b + p])

    def measure(self, z):
        return float(z[1])


def test_on_branch_sees_each_finished_branch_in_order(pitchfork_branches):
    """A long switched trace reports every branch as it finishes (what a script saves
    partial results from); the lists it is given grow by one and end as the returned list."""
    seen = []
    branches = trace(
        Pitchfork(),
        "p",
        0.1,
        0.6,
        np.array([0.0, 0.01, 0.0]),
        ds=0.05,
        ds_max=0.1,
        switch=True,
        progress=False,
        on_branch=lambda bs: seen.append(list(bs)),
    )
    assert [len(bs) for bs in seen] == list(range(1, len(branches) + 1)) == [1, 2, 3]
    for bs in seen:
        assert all(a is b for a, b in zip(bs, branches))
    assert np.allclose(branches[0].params, pitchfork_branches[0].params)  # the callback changes nothing


def test_switched_branch_stops_where_it_rejoins():
    branches = trace(Bridge(), "p", 0.2, 0.9, np.array([0.0, 0.2]), ds=0.05, switch=True, progress=False)
    main_branch = branches[0]
    assert [round(bp.param, 7) for bp in main_branch.branch_points] == [P1, P2]
    from_p1 = [b for b in branches[1:] if abs(b.params[0] - P1) < 1e-6]
    assert len(from_p1) == 2
    for b in from_p1:
        assert b.stop_reason == "rejoined_branch"
        assert abs(b.params[-1] - P2) < 0.05  # crossed the trivial branch next to the other pitchfork
        a, p = b.states[1:-1, 0], b.params[1:-1]
        assert np.allclose(a**2, (p - P1) * (P2 - p), atol=1e-8)


def test_continue_command_reports_and_switches_at_branch_points(tmp_path, cpu, capsys):
    """`warpsheet continue --switch` on n = 4: the branch point on the stretched branch is
    reported, the branch leaving it is traced both ways, and every branch is in the file."""
    scene_file = tmp_path / "s.toml"
    scene_file.write_text("ca = 0.345\nc = 1e-5\nmax_half_length = 12\n[mesh]\nn = 4\n")
    out = tmp_path / "b.h5"
    assert (
        main(
            [
                "continue",
                str(scene_file),
                "--param",
                "ca",
                "--from",
                "0.345",
                "--to",
                "0.356",
                "--switch",
                "--no-stability",
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    assert "--switch: needs branch points" in capsys.readouterr().err
    assert (
        main(
            [
                "continue",
                str(scene_file),
                "--param",
                "ca",
                "--from",
                "0.3",
                "--to",
                "0.356",
                "--ds-max",
                "0.15",
                "--switch",
                "--stability-stride",
                "3",
                "--max-points",
                "40",
                "--quiet",
                "--out",
                str(out),
                "--overwrite",
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "branch point: ca = 0.35276" in err and "sector 'odd in mirror z', breaks mirror z" in err
    branches = load_branches(out)
    assert len(branches) == 3
    assert branches[0]["symmetries"] == "mirror x,mirror z"
    assert {b["origin"].split("direction ")[1] for b in branches[1:]} == {"+1", "-1"}
    for b in branches[1:]:
        assert b["symmetries"] == "mirror x" and b["stop_reason"] == "left_range"
    assert np.allclose(branches[1]["half_length"][-1], branches[2]["half_length"][-1], atol=1e-8)  # mirror images
    assert np.allclose(branches[1]["asymmetry"], -branches[2]["asymmetry"], atol=1e-8)
    assert out.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"


class TwoMirrorPitchfork:
    """F = (a (p - P0 - b) - a^3, -b + p^2 + a^2, -d) under the mirrors m1 = diag(-1, 1, -1) and
    m2 = diag(-1, 1, 1). The pitchfork's mode a is odd under both but even under their product
    m1*m2 = diag(1, 1, -1) (for a sheet, the half-turn about its normal), which the branch that
    leaves keeps."""

    fd_step = 1e-7
    symmetry_operators = {"m1": np.diag([-1.0, 1.0, -1.0]), "m2": np.diag([-1.0, 1.0, 1.0])}

    def residual(self, z, param):
        a, b, d = z
        p = param[1]
        return np.array([a * (p - P0 - b) - a**3, -b + p**2 + a**2, -d])

    def measure(self, z):
        return float(z[1])


def test_mode_odd_under_two_mirrors_keeps_their_product():
    branches = trace(
        TwoMirrorPitchfork(),
        "p",
        0.1,
        0.6,
        np.array([0.0, 0.01, 0.0]),
        ds=0.05,
        switch=True,
        directions=(1,),
        progress=False,
    )
    main_branch, half = branches
    (bp,) = main_branch.branch_points
    assert bp.sector == "odd in m1 & m2" and bp.broken == ["m1", "m2"]
    assert abs(bp.param - PITCHFORK) <= bp.error
    assert half.symmetries == ["m1*m2"] and half.sectors == ["even", "odd in m1*m2"]
    a, b, d = half.states[1:].T
    assert np.all(np.abs(a) > 0) and np.allclose(d, 0.0)
    assert np.allclose(a**2, (half.params[1:] - P0 - half.params[1:] ** 2) / 2, atol=1e-8)


def test_three_point_tangent_is_second_order():
    """The secant's direction error is O(h), the parabola's at least O(h^2) (on a circle,
    whose curvature is constant, O(h^3))."""
    from warpsheet.analysis.continuation import three_point_tangent

    def errors(h):
        pts = [np.array([np.cos(a), np.sin(a)]) for a in (0.0, h, 2.3 * h)]  # unequal steps
        exact = np.array([-np.sin(2.3 * h), np.cos(2.3 * h)])
        secant = (pts[2] - pts[1]) / np.linalg.norm(pts[2] - pts[1])
        curved = three_point_tangent(*pts, np.linalg.norm)
        angle = lambda t: float(np.arccos(np.clip(t @ exact, -1, 1)))  # noqa: E731
        return angle(secant), angle(curved)

    (s1, c1), (s2, c2) = errors(0.02), errors(0.01)
    assert s1 / s2 == pytest.approx(2.0, rel=0.02)  # first order
    assert c1 / c2 > 3.8  # second order or better
    assert c1 < 0.01 * s1


def test_a_coarse_step_gets_round_both_folds_with_the_three_point_tangent(monkeypatch):
    """ds = 0.2 on the S-curve: the secant alone fails to correct near a fold and the step
    shrinks below ds_min (the trace stops); with the three-point tangent as fallback the
    same trace passes both folds and locates them."""
    import warpsheet.analysis.continuation as continuation

    problem = MixedSCurve()
    y1 = np.roots([1, 0, -A, 1.0])
    y1 = float(y1[np.abs(y1.imag) < 1e-12].real[0])
    logs = []
    branch = trace(problem, "p", -1.0, 1.0, problem.state(y1), ds=0.2, ds_max=0.4, progress=False, log=logs.append)
    assert sorted(f.param for f in branch.folds) == pytest.approx([-FOLD, FOLD], abs=3e-6)
    assert branch.stop_reason == "reached_end"
    assert any("three-point tangent did" in line for line in logs)

    monkeypatch.setattr(
        continuation, "three_point_tangent", lambda first, prev, last, norm: (last - prev) / norm(last - prev)
    )
    secant_only = trace(problem, "p", -1.0, 1.0, problem.state(y1), ds=0.2, ds_max=0.4, progress=False)
    assert secant_only.stop_reason == "step_too_small" and not secant_only.folds


def test_a_product_made_at_one_switch_is_not_paired_again_at_the_next():
    """At n = 20 (c = 1e-5) the trace switched first at a point odd under both mirrors (keeps
    their product, declared "mirror x*mirror z") and then at one odd under mirror x only. The
    second branch keeps mirror z alone; before the fix the product was paired with mirror x and
    the branch was said to keep "mirror z, mirror x*mirror x*mirror z" (z twice)."""
    problem = TwoMirrorPitchfork()
    tracer = make_tracer(problem, "p", 0.1, 0.6, 1e-9, {})
    symmetric = np.array([0.0, 0.3, 0.0])
    odd_in_both = np.array([1.0, 0.0, 0.0])  # odd under m1 and m2, even under m1*m2
    odd_in_m1 = np.array([0.0, 0.0, 1.0])  # odd under m1 only
    assert tracer._kept_by(symmetric, odd_in_both) == ["m1*m2"]
    assert "m1*m2" in tracer.symmetries_of(symmetric)
    assert tracer._kept_by(symmetric, odd_in_m1) == ["m2"]
    assert sorted(tracer.ops) == sorted(["m1", "m2", "m1*m2"])


def test_style_runs_join_equal_segments_into_one_line():
    from warpsheet.analysis.continuation import style_runs

    assert style_runs(["-", "-", "--", "--", "--", "-"]) == [(0, 2, "-"), (2, 5, "--"), (5, 6, "-")]
    assert style_runs(["--"]) == [(0, 1, "--")]
    assert style_runs([]) == []


def test_the_branch_ends_ignore_a_wiggle_of_the_stretched_branch():
    from warpsheet.analysis.continuation import branch_ends

    folds = [
        {"kind": "max", "ca": 0.3935, "l": 3.34},
        {"kind": "min", "ca": 0.3702, "l": 6.86},
        {"kind": "max", "ca": 0.4429, "l": 10.27},
        {"kind": "min", "ca": 0.44, "l": 10.11},
    ]
    assert branch_ends(folds) == (0.3935, 0.3702)
    assert branch_ends([{"kind": "min", "ca": 0.35, "l": 2.0}, *folds[:1]]) == (0.3935, None)  # a min below is no end
    assert branch_ends([{"kind": "max", "ca": 0.38, "l": 3.0}]) == (0.38, None)
    assert branch_ends([]) == (None, None)
