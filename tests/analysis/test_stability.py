"""Tests of the linear stability analysis (warpsheet/analysis/stability.py, `warpsheet stability`).

Exact checks on a linear problem with known eigenvalues; physics on a coarse
disc (n = 4, 41 nodes) in uniaxial extension at Ca = 0.2: the rotation about the
stretching axis is neutral and the tilt about the cross axis decays at
E_yy - E_zz = -3/2 per strain (both exact for any flat steady state, see
below); a stiff-ish sheet (large KB) has no unstable mode; eps does not move
the leading eigenvalues; a mode-seeded run grows at the predicted rate; bad
requests get clear errors.
"""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
from numpy.polynomial import legendre
from scipy.linalg import expm

import warpsheet as ws
from warpsheet import cli
from warpsheet.analysis import stability as st

# A coarse disc and a step cap 4x the default (still below the elastic rule
# 0.1 Ca l_min) keep each operator application at 25 RK4 steps.
N_MESH = 4
BASE = dict(ca=0.2, c=0.0, mesh=ws.MeshSpec(n=N_MESH), dt_max=2e-3, steady_tol=1e-5, strain=20.0)


@pytest.fixture(scope="module")
def flat_run(cpu, tmp_path_factory):
    """A stiff sheet run to its steady state: the flat steady state of the flexible sheet."""
    path = tmp_path_factory.mktemp("stability") / "stiff.h5"
    result = ws.Simulation(ws.Scene(kb=math.inf, perturb=0.0, **BASE)).run(out=path, progress=False)
    assert result.stop_reason == "steady"
    return path, result.positions


@pytest.fixture(scope="module")
def wrinkling(flat_run, tmp_path_factory):
    """Analysis of a flexible sheet that wrinkles (KB = 1e-3), saved to a stability file."""
    result = st.analyse(ws.Scene(kb=1e-3, **BASE), flat_run[1], k=4)
    path = tmp_path_factory.mktemp("modes") / "wrinkling-stability.h5"
    result.save(path)
    return result, path


@pytest.fixture(scope="module")
def stiffish(flat_run):
    """Analysis of a flexible sheet with a large bending parameter (KB = 0.1)."""
    return st.analyse(ws.Scene(kb=0.1, **BASE), flat_run[1], k=4)


# -- exact: a linear problem through the same wrapper ------------------------------------


def linear_stepper(base, normal, generator, tau):
    """Phi(X) for dx/dt = M x on the normal displacement (in-plane motion left alone)."""
    propagator = expm(tau * generator)

    def phi(x):
        w = (x - base) @ normal
        return x + np.outer(propagator @ w - w, normal)

    return phi


def test_linear_problem_eigenvalues_and_growth_rates_are_exact():
    rng = np.random.default_rng(7)
    n, tau = 30, 0.05
    # Known growth rates: a complex pair, a neutral one, unstable and decaying ones;
    # |Im| * tau < pi so the principal logarithm recovers them.
    known = np.array([0.8, 0.3 + 2.0j, 0.3 - 2.0j, 0.0, -0.4, -1.1] + list(-2.0 - 3.0 * rng.random(n - 6)))
    basis = rng.standard_normal((n, n))
    blocks = np.diag(known.real)
    blocks[1, 2], blocks[2, 1] = 2.0, -2.0  # real 2x2 block of 0.3 +- 2i
    generator = basis @ blocks @ np.linalg.inv(basis)
    # A tilted plane, so that the projection on the normal is exercised too.
    normal = np.array([0.3, 0.9, -0.2]) / np.linalg.norm([0.3, 0.9, -0.2])
    base = rng.standard_normal((n, 3))
    base -= np.outer(base @ normal, normal)
    operator = st.OutOfPlaneOperator(linear_stepper(base, normal, generator, tau), base, normal, eps=1e-3)

    x = rng.standard_normal(n)
    np.testing.assert_allclose(operator.matvec(x), expm(tau * generator) @ x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(operator.matvec(3.0 * x), 3.0 * operator.matvec(x), rtol=1e-12)  # linear in scale

    values, vectors, converged = st.dominant_eigenpairs(operator, k=4, tol=1e-12)
    assert converged
    rates = st.growth_rates(values, tau)
    order = np.lexsort((rates.imag, -rates.real))
    np.testing.assert_allclose(rates[order], [0.8, 0.3 - 2.0j, 0.3 + 2.0j, 0.0], atol=1e-9)
    assert operator.applications > 0
    assert np.all(st.eigen_residuals(operator, values, vectors) < 1e-9)


def test_growth_rate_is_log_multiplier_over_tau():
    rates = np.array([0.5, -2.0, 1.0 + 10.0j, -0.3 - 40.0j])
    for tau in (0.01, 0.05):
        np.testing.assert_allclose(st.growth_rates(np.exp(tau * rates), tau), rates, rtol=1e-13)
    assert st.growth_rates([0.0], 0.05)[0].real == -np.inf  # a mode removed outright (translation)


# -- physics on a coarse mesh ----------------------------------------------------------------


def shape_of(result, i):
    return st.real_shape(result.modes[i])


def correlation(a, b):
    return abs(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))


def test_rotation_about_stretching_axis_is_neutral(stiffish):
    # The uniaxial flow is axisymmetric about z: a flat steady state turned about z is
    # another steady state, so this rigid rotation neither grows nor decays. With
    # the other modes decaying it is the leading one.
    u, s = stiffish.state.coordinates()
    assert correlation(shape_of(stiffish, 0), u) > 0.999
    assert abs(stiffish.growth[0]) < 1e-4
    assert stiffish.names[0] == "rotation about the stretching axis"
    assert stiffish.residuals[0] < 1e-6


def test_rotation_is_neutral_on_a_wrinkling_sheet_too(wrinkling):
    # Below the unstable modes ARPACK would need more pairs to reach it: apply A directly.
    result, _ = wrinkling
    u, _ = result.state.coordinates()
    stepper = st.TimeStepper(result.scene, result.tau)
    operator = st.OutOfPlaneOperator(stepper, result.state.positions, result.state.normal, result.eps)
    assert np.linalg.norm(operator.matvec(u) - u) < 1e-5 * np.linalg.norm(u)
    assert stepper.calls == 2  # the reference Phi(X_s) and one application


def test_tilt_about_cross_axis_decays_at_jeffery_rate(stiffish):
    # Tilting a flat steady state X_s rigidly by R = I + d W (W: rotation about the
    # cross axis x) gives, with G F = -E X_s at the steady state, the velocity
    # (E W - W E) X_s d = (E_yy - E_zz) z d along y: an exact mode with rate -3/2.
    u, s = stiffish.state.coordinates()
    i = int(np.argmax([correlation(shape_of(stiffish, j), s) for j in range(len(stiffish.growth))]))
    assert correlation(shape_of(stiffish, i), s) > 0.999
    assert stiffish.growth[i].real == pytest.approx(-1.5, abs=1e-4)
    assert stiffish.names[i] == "tilt (rotation about the cross axis)"


def test_large_kb_has_no_unstable_mode(stiffish, wrinkling):
    assert stiffish.n_unstable == 0
    assert np.all(stiffish.growth.real < st.UNSTABLE_MIN)
    # ... while the same flat state with KB = 1e-3 wrinkles.
    wrinkled, _ = wrinkling
    assert wrinkled.n_unstable >= 1 and wrinkled.growth[0].real > 0.1


def test_leading_skips_the_neutral_rotation(wrinkling):
    import dataclasses

    result, _ = wrinkling
    assert result.growth[result.leading].real > 0.1  # the wrinkle, not the rotation
    assert np.all(np.abs(result.growth[: result.leading]) < st.NEUTRAL_MAX)
    # the rotation (|lambda_L| ~ 1e-7) ahead of an unstable and a stable mode; only the rotation: -1
    names = [st.ROTATION, "taco", "S"]
    ordered = dataclasses.replace(result, growth=np.array([1e-7 + 0j, 0.3 + 0.1j, -0.2 + 0j]), names=names)
    assert ordered.leading == 1
    assert dataclasses.replace(result, growth=np.array([1e-7 + 0j, -2e-3 + 0j]), names=[st.ROTATION] * 2).leading == -1
    # a taco on the neutral curve (the n = 20 map at Ca = 0.3, KB = 1e-2: -4.9e-6) is the leading
    # mode, not the stable S behind it
    marginal = dataclasses.replace(result, growth=np.array([-2.4e-8 + 0j, -4.9e-6 + 0j, -0.68 + 0j]), names=names)
    assert marginal.leading == 1
    # the rotation's name from the namer itself: a rigid turn of the flat sheet about the stretching axis
    u, s = result.state.coordinates()
    assert st.name_mode(u - u.mean(), u, s, result.triangles) == st.ROTATION


def test_leading_eigenvalues_do_not_depend_on_eps(wrinkling):
    result, _ = wrinkling
    scene = result.scene
    other = st.analyse(scene, result.state.positions, k=4, eps=10 * result.eps)
    np.testing.assert_allclose(other.growth[:2], result.growth[:2], atol=1e-5)
    assert np.all(result.residuals < 1e-6) and np.all(other.residuals < 1e-6)


def test_seeded_mode_grows_at_its_growth_rate(wrinkling):
    result, path = wrinkling
    i = int(np.argmax(result.growth.real))
    assert abs(result.growth[i].imag) < 1e-9  # a real mode: it keeps its shape
    amplitude, strain = 1e-4, 0.4
    scene = result.scene.replace(
        initial=f"mode:{path}#{i}", perturb=amplitude, strain=strain, steady_tol=0.0, output_every=strain
    )
    sim = ws.Simulation(scene)
    start = sim.positions()
    np.testing.assert_allclose(start, result.seeded(i, amplitude), atol=1e-12)
    run = sim.run(progress=False)
    w = (run.positions - result.state.positions) @ result.state.normal
    mode = shape_of(result, i)
    assert correlation(w, mode) > 0.9999
    grown = (w @ mode) / (mode @ mode) / amplitude
    assert grown == pytest.approx(math.exp(result.growth[i].real * run.strain), rel=2e-3)


# -- mode names on analytic fields --------------------------------------------------------------


def test_mode_names_of_analytic_fields():
    mesh = ws.disc(8)
    x = mesh.vertices * np.array([0.8, 0.0, 1.4])  # a stretched flat sheet
    u, s = x[:, 0], x[:, 2]
    uu, ss = u / np.abs(u).max(), s / np.abs(s).max()

    def p(k, t):
        return legendre.legval(t, np.eye(k + 1)[k])

    cases = {
        "rotation about the stretching axis": uu,
        "tilt (rotation about the cross axis)": ss,
        "twist": uu * ss,
        "bow (bent along the stretching axis)": p(2, ss),
        "taco": p(2, uu),
        "S": p(3, uu),  # an S-shaped cut: three sign changes ...
        "S ": uu**3,  # ... or one, curved (not a rigid rotation)
        "M": p(4, uu),
        "double S": p(5, uu),
        "taco, 1 nodal line across the stretching axis": p(2, uu) * ss,
    }
    for name, w in cases.items():
        assert st.name_mode(w, u, s, mesh.triangles) == name.strip()


def _node_speed(scene, positions):
    """Largest node speed relative to the centroid, a per strain, of `positions` under the stiff twin."""
    sim = ws.Simulation(scene.replace(kb=math.inf, perturb=0.0))
    sim.x.assign(positions)
    v = sim.velocities() / scene.ca
    return float(np.abs(v - v.mean(axis=0)).max())


def test_flat_state_of_a_scene_is_run_again_while_its_nodes_still_move(cpu, monkeypatch):
    # steady_tol 1e-3 settles l while the nodes still move at about 9e-5 a/strain (n = 4)
    scene = ws.Scene(kb=1e-3, **{**BASE, "steady_tol": 1e-3})
    limit = 3e-5
    monkeypatch.setattr(st, "TIGHTER_STEADY", 0)
    assert _node_speed(scene, st.steady_from_scene(scene, steady_limit=limit)) > limit  # what the retry is for
    monkeypatch.undo()
    said = []
    positions = st.steady_from_scene(scene, log=said.append, steady_limit=limit)
    assert _node_speed(scene, positions) <= limit
    assert any("running it again to steady_tol 0.0001 over 5 strain" in line for line in said)


def test_a_rerun_whose_nodes_have_slowed_is_accepted_without_its_own_steady_test(cpu):
    # the first run passes steady_tol 1e-3 at strain 4.1 with nodes at 9e-5 a/strain; the rerun (1e-4 over
    # 5 strain) cannot pass by strain 5.6, but its nodes end at a few 1e-6: steady for the analysis
    scene = ws.Scene(kb=1e-3, **{**BASE, "steady_tol": 1e-3, "strain": 5.6})
    limit = 3e-5
    positions = st.steady_from_scene(scene, steady_limit=limit)
    assert _node_speed(scene, positions) <= limit
    with pytest.raises(st.NotSteadyError, match="node speed"):  # a limit no run of 5.6 strain meets
        st.steady_from_scene(scene, steady_limit=1e-9)


# -- bad requests ----------------------------------------------------------------------------------


def test_stiff_sheet_is_refused(flat_run):
    with pytest.raises(ws.SceneError, match="stiff sheet"):
        st.analyse(ws.Scene(kb=math.inf, **BASE), flat_run[1])
    with pytest.raises(ws.SceneError, match="kb"):
        ws.Scene(kb=math.inf, initial="mode:x.h5#0")


def test_state_that_is_not_steady_or_not_flat_is_refused(cpu):
    scene = ws.Scene(kb=1e-3, **BASE)
    rest = ws.disc(N_MESH).vertices
    with pytest.raises(st.NotSteadyError, match="not steady"):
        st.analyse(scene, rest)
    bumped = rest + np.outer(0.05 * (1 - rest[:, 0] ** 2), [0.0, 1.0, 0.0])
    with pytest.raises(st.NotSteadyError, match="not flat"):
        st.analyse(scene, bumped)
    with pytest.raises(ws.SceneError, match="--k"):
        st.analyse_scene(scene, k=len(rest) - 1)  # refused before the steady state is sought


def test_cli_refuses_stiff_run_and_unsteady_state(flat_run, tmp_path, capsys):
    path, _ = flat_run
    assert cli.main(["stability", str(path), "--out", str(tmp_path / "a.h5"), "--quiet"]) == 2
    assert "stiff sheet" in capsys.readouterr().err
    short = tmp_path / "short.h5"
    ws.Simulation(ws.Scene(kb=math.inf, perturb=0.0, **{**BASE, "strain": 0.1})).run(out=short, progress=False)
    assert cli.main(["stability", str(short), "--set", "kb=1e-3", "--out", str(tmp_path / "b.h5"), "--quiet"]) == 2
    assert "not steady" in capsys.readouterr().err


def test_cli_writes_modes(flat_run, tmp_path, capsys):
    path, positions = flat_run
    out = tmp_path / "modes.h5"
    code = cli.main(["stability", str(path), "--set", "kb=0.1", "--k", "3", "--out", str(out), "--quiet"])
    assert code == 0
    text = capsys.readouterr().out
    assert "0 unstable mode(s)" in text and "operator applications" in text
    with h5py.File(out) as f:
        assert f.attrs["kind"] == st.MODE_FILE_KIND and f.attrs["applications"] > 0
        assert f["stability/modes"].shape == (3, len(positions))
        np.testing.assert_allclose(
            f["stability/growth_rates"][:], np.log(f["stability/multipliers"][:]) / f.attrs["tau"]
        )
        assert f["steady/positions"].shape == positions.shape
    assert out.with_suffix(".png").stat().st_size > 0
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(out.with_suffix(".usda")))
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert len(meshes) == 3
    # A mode-seeded scene pointing at a missing file, or a mode that is not there, fails cleanly.
    with pytest.raises(ws.SceneError, match="no such file"):
        ws.Simulation(ws.Scene(kb=0.1, initial=f"mode:{tmp_path / 'nope.h5'}#0", **BASE))
    with pytest.raises(ws.SceneError, match="modes 0 to 2"):
        ws.Simulation(ws.Scene(kb=0.1, initial=f"mode:{out}#5", **BASE))


def test_float32_gives_the_same_leading_eigenvalues(flat_run, stiffish):
    # float32 uses eps = 1e-3 (round-off 1e-7 / eps against truncation eps^2).
    single = st.analyse(ws.Scene(kb=0.1, precision="float32", **BASE), flat_run[1], k=4)
    assert single.eps == st.DEFAULT_EPS["float32"]
    np.testing.assert_allclose(single.growth.real, stiffish.growth.real, atol=1e-3)
    assert single.names[:2] == ["rotation about the stretching axis", "tilt (rotation about the cross axis)"]


def test_phi_tau_steps_at_the_steady_states_shortest_edge(cpu):
    """A stretched state's elements are squeezed across the flow: the step rule is taken at
    its shortest edge (elastic and bending limits shrink with the element), not the rest mesh's."""
    scene = ws.Scene(ca=0.4, kb=1e-2, mesh=ws.MeshSpec(n=4), dt_max=1.0)  # no cap: the limits decide
    rest = ws.disc(4)
    at_rest = st.TimeStepper(scene, state=rest.vertices.astype(np.float64))
    assert at_rest.sim.dt == pytest.approx(scene.step_size(rest.l_min))
    stretched = rest.vertices.astype(np.float64) * np.array([1 / 3, 1.0, 3.0])  # x squeezed, z stretched
    e = rest.edges
    shortest = np.linalg.norm(stretched[e[:, 0]] - stretched[e[:, 1]], axis=1).min()
    squeezed = st.TimeStepper(scene, state=stretched)
    assert shortest < rest.l_min / 2
    assert squeezed.sim.dt == pytest.approx(scene.step_size(shortest))
    assert squeezed.sim.dt < at_rest.sim.dt / 3
    explicit = st.TimeStepper(scene.replace(dt=1e-3), state=stretched)  # an explicit dt is the user's
    assert explicit.sim.dt == pytest.approx(1e-3)
