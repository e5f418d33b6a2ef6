"""Steady states by Newton-Krylov: the same shape as a long RK4 run, gauge modes
that are (and are not) symmetries of the flow, growth rates that match the decay
seen by time-stepping, float32, and the `warpsheet steady` command."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

import warpsheet as ws
from warpsheet.analysis.steady import SteadyProblem, gauge_rotation_axes, solve_steady
from warpsheet.cli import main
from warpsheet.core.observables import half_length

# A coarse stiff, slightly hardening sheet, well below its critical Ca.
STIFF = dict(ca=0.2, c=1e-5, mesh=ws.MeshSpec(n=4))
# RK4 step for the comparison runs: far inside RK4's stability region for this mesh
# (fastest decay rate ~ 50 per strain), and steady states do not depend on the step.
RK4_DT = 4e-3


def rotation_y(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


@pytest.fixture(scope="module")
def stiff_steady(cpu):
    scene = ws.Scene(**STIFF)
    problem = SteadyProblem(scene)
    return scene, problem, solve_steady(scene, problem=problem)


def test_newton_krylov_reaches_the_long_rk4_state(stiff_steady):
    scene, problem, result = stiff_steady
    assert result.converged, result.message
    assert result.residual <= 1e-9
    assert result.half_length > 1.2  # visibly stretched, so agreeing means something
    # Newton converges superlinearly at the end.
    h = result.residual_history
    assert h[-1] < 1e-6 * h[0] and h[-1] < 1e-2 * h[-2]

    sim = ws.Simulation(scene.replace(dt=RK4_DT, integrator="rk4"), cpu_threads=1)
    sim.step(round(10.0 / RK4_DT))  # 10 strain from rest: the slowest symmetric mode decays by ~e^-20
    x_rk4 = sim.positions()
    v = sim.velocities() / scene.ca
    assert np.abs(v - v.mean(axis=0)).max() < 1e-7  # RK4 really is at rest
    assert abs(half_length(x_rk4, scene.stretching_axis) - result.half_length) < 1e-7
    assert np.abs((x_rk4 - x_rk4.mean(0)) - (result.positions - result.positions.mean(0))).max() < 1e-7


def test_rotation_is_a_gauge_mode_only_where_the_flow_allows_it(cpu):
    # Uniaxial extension turns a tilted stiff sheet back: no gauge rotation in its plane,
    # and a tilted steady state is not steady.
    uni = ws.Scene(**STIFF)
    assert gauge_rotation_axes(uni) == []
    flexible_axes = gauge_rotation_axes(uni.replace(kb=1e-3))
    assert len(flexible_axes) == 1 and np.allclose(flexible_axes[0], [0, 0, 1])  # the stretching axis
    problem = SteadyProblem(uni)
    x = solve_steady(uni, problem=problem).positions
    v = problem.velocity(x @ rotation_y(0.3).T)
    assert np.abs(v - v.mean(0)).max() > 1e-2

    # Biaxial extension is isotropic in the sheet's plane: rotating a steady state about
    # the normal gives another steady state, and the solver pins that mode.
    bi = ws.Scene(ca=0.15, c=1e-5, flow="biaxial", mesh=ws.MeshSpec(n=4))
    axes = gauge_rotation_axes(bi)
    assert len(axes) == 1 and np.allclose(axes[0], [0, 1, 0])
    problem = SteadyProblem(bi)
    result = solve_steady(bi, problem=problem)
    assert result.converged, result.message
    assert abs(result.rotation_rate[0]) < 1e-8
    v = problem.velocity(result.positions @ rotation_y(0.7).T)
    assert np.abs(v - v.mean(0)).max() < 1e-8


def test_growth_rate_is_the_decay_rate_seen_by_rk4(stiff_steady):
    """Perturb the steady state along the slowest symmetric mode: RK4 shrinks that
    component (measured with the left eigenvector) by exp(lambda * strain)."""
    scene, problem, result = stiff_steady
    x_s = result.positions
    q = problem._gauge_basis(x_s)
    sym = problem._symmetric_basis(q)
    a = sym.T @ problem.jacobian(x_s, q) @ sym
    lam, right = np.linalg.eig(a)
    k = int(np.argmax(lam.real))
    assert abs(lam[k].imag) < 1e-9 and lam[k].real < 0  # a stable, real leading symmetric mode
    lam_left, left = np.linalg.eig(a.T)
    left_k = left[:, int(np.argmin(np.abs(lam_left - lam[k])))].real
    mode = (q @ sym @ right[:, k].real).reshape(-1, 2)

    eps, strain = 1e-4, 0.5
    x0 = x_s.copy()
    x0[:, [0, 2]] += eps * mode / np.abs(mode).max()
    sim = ws.Simulation(scene.replace(dt=RK4_DT / 4, integrator="rk4"), cpu_threads=1, positions=x0)
    sim.step(round(strain / (RK4_DT / 4)))

    def coordinate(x):
        d = (x - x.mean(0) - (x_s - x_s.mean(0)))[:, [0, 2]].ravel()
        return left_k @ (sym.T @ (q.T @ d))

    ratio = coordinate(sim.positions()) / coordinate(x0)
    assert ratio == pytest.approx(np.exp(lam[k].real * strain), rel=5e-4)


def test_float32_solve_agrees_with_float64(stiff_steady):
    _, _, result64 = stiff_steady
    result32 = solve_steady(ws.Scene(**STIFF, precision="float32"))
    assert result32.converged, result32.message
    assert result32.residual <= 1e-4
    assert result32.half_length == pytest.approx(result64.half_length, abs=2e-4)


def test_steady_command_writes_a_run_file_that_starts_a_run(tmp_path, cpu, capsys):
    scene_file = tmp_path / "stiff.toml"
    scene_file.write_text(f"ca = 0.2\nc = 1e-5\ndt = {RK4_DT}\nstrain = 20\n[mesh]\nn = 4\n")
    out = tmp_path / "s.h5"
    assert main(["steady", str(scene_file), "--out", str(out), "--compare-rk4", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "residual history" in err and "speed-up" in err
    with h5py.File(out) as f:
        assert f.attrs["stop_reason"] == "steady"
        assert f["steady"].attrs["converged"]
        hist = f["steady/residual_history"][:]
        assert hist[-1] <= 1e-9 < hist[0]
        rk4 = dict(f["steady/rk4"].attrs)
        l_newton = f["observables/half_length"][-1]
    assert rk4["stop_reason"] == "steady"
    # RK4's own steady test stops it early; it agrees to about its residual.
    assert abs(rk4["half_length"] - l_newton) < 100 * rk4["residual"] + 1e-9
    # The steady file is a valid initial state: started there, nothing moves.
    sim = ws.Simulation(ws.Scene.from_toml(scene_file, [f"initial='{out}'"]), cpu_threads=1)
    v = sim.velocities() / 0.2
    assert np.abs(v - v.mean(0)).max() < 1e-8


def test_steady_command_refuses_a_missing_initial_file(tmp_path, cpu, capsys):
    scene_file = tmp_path / "bad.toml"
    scene_file.write_text(f"initial = '{tmp_path / 'nope.h5'}'\n[mesh]\nn = 4\n")
    assert main(["steady", str(scene_file), "--out", str(tmp_path / "o.h5")]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warpsheet:")]
    assert len(err) == 1 and "scene.initial" in err[0] and "no such file" in err[0]


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_guess_that_is_not_finite_is_refused_by_name(cpu, bad):
    """A blown-up run's last state as the guess: a clear refusal, not a LAPACK error from inside Newton."""
    scene = ws.Scene(**STIFF)
    guess = ws.disc(4).vertices.astype(np.float64).copy()
    guess[3, 1] = bad
    with pytest.raises(ws.SceneError, match="guess has positions that are not finite"):
        solve_steady(scene, guess=guess)
