"""Tests of warpsheet/runner.py (with the model assembly and RK4 it drives):
stiff sheets stay in their plane, runs repeat bit for bit (also across CPU
threads), the stop rules (steady, unbounded), and starting from an earlier run."""

import h5py
import numpy as np
import pytest

import warpsheet as ws
from warpsheet.core.model import Model
from warpsheet.core.scene import MeshSpec, Scene

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick

OUT_OF_PLANE_FLOW = [[0.1, 0.4, -0.2], [0.3, -0.5, 0.2], [0.0, 0.1, 0.4]]  # traceless; moves nodes along y


class Frames:
    """Observer that keeps every saved frame."""

    def __init__(self):
        self.frames, self.finished = [], None

    def append(self, obs):
        self.frames.append({k: np.copy(v) for k, v in obs.items()})

    def finish(self, stop_reason, steps, wall_time, blowup=None):
        self.finished = (stop_reason, steps)

    def stacked(self, key):
        return np.array([f[key] for f in self.frames])


def run_frames(scene, **kwargs):
    frames = Frames()
    sim = ws.Simulation(scene, **kwargs)
    result = sim.run(progress=False, observers=[frames])
    return sim, result, frames


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_stiff_sheet_stays_exactly_in_its_plane(cpu, precision):
    scene = Scene(
        ca=0.3,
        flow=OUT_OF_PLANE_FLOW,
        perturb=1e-2,
        perturb_inplane=1e-3,
        strain=0.05,
        output_every=0.01,
        precision=precision,
        mesh=MeshSpec(n=4),
    )
    sim, result, frames = run_frames(scene)
    positions = frames.stacked("positions")
    assert len(positions) == 6 and frames.finished == ("strain", result.steps)
    assert np.all(positions[:, :, 1] == 0.0)
    assert np.all(sim.velocities()[:, 1] == 0.0)
    assert np.abs(positions[-1] - positions[0]).max() > 1e-3  # it did move, in the plane


def test_model_leaves_out_the_terms_a_scene_does_not_need(disc4):
    stiff = Model([Scene()], disc4, "cpu")
    assert [t.name for t in stiff.terms] == ["elastic"]
    assert {name for name, _ in stiff.left_out} == {"bending", "repulsion"}
    assert "left out: bending (stiff sheet" in stiff.describe()
    no_lj = Model([Scene(kb=1e-3, phi0=0.0)], disc4, "cpu")
    assert [t.name for t in no_lj.terms] == ["elastic", "bending"]
    assert no_lj.left_out == [("repulsion", "phi0 = 0")]
    full = Model([Scene(kb=1e-3)], disc4, "cpu")
    assert full.left_out == [] and [t.name for t in full.terms] == ["elastic", "bending", "repulsion"]
    assert "repulsion" in full.describe() and "bending" in full.describe()


def test_the_elastic_term_is_named_by_c():
    from warpsheet.core.model import elastic_law

    assert elastic_law([Scene()]) == "elastic (neo-Hookean)"
    assert elastic_law([Scene(c=0.1), Scene(c=0.1)]) == "elastic (Yeoh, c = 0.1)"
    assert elastic_law([Scene(c=0.1), Scene()]) == "elastic (Yeoh, c per sheet: 0, 0.1)"


def flexible_scene(**fields):
    base = dict(
        ca=0.2,
        kb=1e-3,
        c=0.1,
        perturb=1e-2,
        perturb_inplane=1e-3,
        seed=3,
        strain=0.01,
        output_every=0.0025,
        integrator="rk4",
        mesh=MeshSpec(n=6),
    )
    return Scene(**{**base, **fields})


def test_short_run_is_deterministic(cpu):
    _, first, a = run_frames(flexible_scene())
    _, second, b = run_frames(flexible_scene())
    assert len(a.frames) == 5 and first.steps == second.steps == 20
    for key in ("positions", "dipole", "half_length", "strain"):
        np.testing.assert_array_equal(a.stacked(key), b.stacked(key))
    _, _, other = run_frames(flexible_scene(seed=4))
    assert not np.array_equal(other.stacked("positions")[0], a.stacked("positions")[0])  # the seed matters


def test_cpu_threads_give_bit_identical_positions(cpu):
    scene = Scene(ca=0.2, kb=1e-3, perturb=1e-2, seed=5, mesh=MeshSpec(n=16))  # 545 nodes
    one = ws.Simulation(scene, cpu_threads=1)
    two = ws.Simulation(scene, cpu_threads=2)
    assert one.model.cpu_threads == 1 and two.model.cpu_threads == 2  # the split is really used
    np.testing.assert_array_equal(one.velocities(), two.velocities())
    one.step(3)
    two.step(3)
    np.testing.assert_array_equal(one.positions(), two.positions())
    assert np.abs(one.positions() - one.mesh.vertices).max() > 0


def test_stiff_sheet_at_small_ca_reaches_a_steady_state(cpu):
    scene = Scene(
        ca=0.05, strain=20.0, dt_max=2e-3, steady_window=0.5, steady_tol=1e-4, integrator="rk4", mesh=MeshSpec(n=4)
    )
    sim, result, frames = run_frames(scene)
    assert result.stop_reason == "steady" and result.strain < scene.strain
    assert 1.0 < result.half_length < 1.5  # stretched, but not far
    # Steady shape: in the sheet's frame the nodes hardly move (strain units: v / ca).
    v = sim.velocities()
    assert np.abs(v - v.mean(axis=0)).max() / scene.ca < scene.steady_tol
    assert frames.finished[0] == "steady"


def test_neo_hookean_sheet_at_large_ca_stretches_without_bound(cpu):
    scene = Scene(ca=1.0, c=0.0, strain=5.0, max_half_length=1.5, mesh=MeshSpec(n=4))
    _, result, frames = run_frames(scene)
    assert result.stop_reason == "unbounded" and result.strain < scene.strain
    assert result.half_length > scene.max_half_length
    assert np.all(np.diff(frames.stacked("half_length")) > 0)  # it only ever grows


def test_step_rule_and_output_cadence(cpu):
    scene = Scene(ca=0.1, strain=0.02, output_every=0.005, integrator="rk4", mesh=MeshSpec(n=4))
    sim, result, frames = run_frames(scene)
    assert sim.dt == pytest.approx(min(0.1 * 0.1 * sim.mesh.l_min, 5e-4))
    np.testing.assert_allclose(frames.stacked("strain"), [0.0, 0.005, 0.01, 0.015, 0.02])
    assert result.steps == 40 and result.strain == pytest.approx(0.02)


def test_initial_state_from_an_earlier_run(cpu, tmp_path):
    first = tmp_path / "first.h5"
    ws.Simulation(Scene(ca=0.5, strain=0.05, output_every=0.025, mesh=MeshSpec(n=4))).run(out=first, progress=False)
    with h5py.File(first) as f:
        last = f["trajectory/positions"][-1]
        middle = f["trajectory/positions"][1]
    resumed = ws.Simulation(Scene(ca=0.5, initial=str(first), mesh=MeshSpec(n=4)))
    np.testing.assert_allclose(resumed.positions(), last, atol=1e-15)
    at = ws.Simulation(Scene(ca=0.5, initial=f"{first}@0.025", mesh=MeshSpec(n=4)))
    np.testing.assert_allclose(at.positions(), middle, atol=1e-15)
    with pytest.raises(ws.SceneError, match="scene.initial"):
        ws.Simulation(Scene(initial=str(first), mesh=MeshSpec(n=5)))  # wrong node count


def test_rk4_converges_at_fourth_order(cpu):
    """Positions after a fixed strain, at halved steps, against a fine-step reference:
    the error falls by 2^4 per halving (a flexible sheet, so all three components move)."""
    strain = 0.4

    def final(dt):
        sim = ws.Simulation(
            Scene(ca=0.5, kb=1e-2, phi0=0.0, perturb=0.05, seed=2, dt=dt, integrator="rk4", mesh=MeshSpec(n=4))
        )
        sim.step(round(strain / dt))
        return sim.positions()

    reference = final(strain / 640)
    errors = [np.abs(final(strain / steps) - reference).max() for steps in (10, 20, 40)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 3.5) & (orders < 4.6)), (errors, orders)


def test_steady_test_waits_for_a_growing_wrinkle():
    """l and the dipole change only at second order in a wrinkle's amplitude; the
    thickness (first order) keeps a flat state with a growing wrinkle from counting as steady."""
    from warpsheet.runner import SteadyState, sheet_thickness

    flat = ws.disc(4).vertices
    bump = np.cos(np.pi * flat[:, 0])  # a taco-like out-of-plane shape
    eig = np.array([-0.1, 0.0, 0.5])
    growing = [flat + np.outer(1e-3 * 1.3**k * bump, [0, 1, 0]) for k in range(6)]
    assert sheet_thickness(flat) < 1e-12
    assert sheet_thickness(growing[-1]) > sheet_thickness(growing[0])
    # Same l and dipole in every frame, so only the thickness can tell them apart.
    without = SteadyState(tol=1e-4, window=3)
    assert any(without.update(1.0, eig) for _ in growing)
    with_thickness = SteadyState(tol=1e-4, window=3)
    assert not any(with_thickness.update(1.0, eig, x) for x in growing)
    settled = SteadyState(tol=1e-4, window=3)
    assert any(settled.update(1.0, eig, flat) for _ in range(6))
    # A small wrinkle decaying on a stable flat state counts as steady once l and D settle.
    decaying = SteadyState(tol=1e-4, window=3)
    assert any(decaying.update(1.0, eig, x) for x in reversed(growing))
    # ... but not while l still moves.
    moving = SteadyState(tol=1e-4, window=3)
    assert not any(moving.update(1.0 + 0.01 * k, eig, x) for k, x in enumerate(reversed(growing)))


def test_steady_test_accepts_a_chattering_dipole_without_trend():
    """A fold whose rims touch holds node pairs at the repulsion's range, where its force
    jumps: the dipole then scatters from frame to frame while l stays put. Scatter below
    the tolerance with no trend is steady; a trend or a larger scatter is not."""
    from warpsheet.runner import SteadyState, settled_with_noise

    tol, frames, largest = 1e-4, 26, 0.78
    rng = np.random.default_rng(3)
    noise = rng.standard_normal(frames)
    noise *= 0.4 * tol * largest / np.sqrt(np.mean(noise**2))  # scatter 0.4 tol, as the n = 20 tacos'

    def verdicts(series):
        detector = SteadyState(tol=tol, window=frames - 1)
        return [detector.update(1.134, [-0.07, -0.045, d]) for d in series]

    chatter = largest + noise
    assert np.ptp(chatter) > tol * largest  # the spread alone would never call this steady
    assert verdicts(chatter)[-1] and not any(verdicts(chatter)[:-1])
    drifting = chatter + np.linspace(0.0, 3 * tol * largest, frames)  # the same noise on a trend of 3 tol
    assert not any(verdicts(drifting))
    loud = largest + 5 * noise  # scatter 2 tol, no trend
    assert not any(verdicts(loud))
    # The line and scatter against NumPy's least-squares fit.
    series = np.column_stack([chatter, drifting, loud])
    t = np.arange(frames)
    fits = [np.polyfit(t, series[:, k], 1) for k in range(3)]
    change = np.array([abs(f[0]) * (frames - 1) for f in fits])
    scatter = np.array([np.sqrt(np.mean((series[:, k] - np.polyval(f, t)) ** 2)) for k, f in enumerate(fits)])
    bound = tol * largest
    np.testing.assert_array_equal(settled_with_noise(series, bound), (change <= bound) & (scatter <= bound))
    assert list(settled_with_noise(series, bound)) == [True, False, False]
