"""Time integrators: RK4 and the adaptive embedded pairs (dopri5, bs32).

The adaptive ones are checked on an ODE with a known solution that runs through
the same device code: a Model-free harness whose right-hand side is the
strain-velocity kernel with no Stokeslet sum, dx/ds = L x in strain s, solved exactly
by expm(L s) x0 (the recentring keeps it exact: the centroid follows the same map).
"""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
import scipy.linalg
import warp as wp

import warpsheet as ws
from kernels import flow
from kernels import integrate as integrate_kernels
from kernels._types import types_for
from warpsheet.core import integrators
from warpsheet.core.launches import Launcher

# Non-normal, with rotation, stretching and compression: a fair test of error control.
GRADIENT = np.array([[-0.3, 1.0, 0.2], [-1.0, -0.1, 0.0], [0.5, 0.0, 0.4]])
ADAPTIVE = ["dopri5", "bs32"]


class LinearFlowModel:
    """The part of `Model` an integrator uses, with v = L x per unit strain (no elastic forces)."""

    stiff = False

    def __init__(self, rates, n_nodes, scalar=wp.float64, gradient=GRADIENT, poison=False):
        self.scalar, self.types = scalar, types_for(scalar)
        self.device = wp.get_device("cpu")
        self.n_sheets, self.n_nodes = len(rates), n_nodes
        self.rate = wp.array(rates, dtype=scalar, device=self.device)
        self.gradient = self.types.mat33(*np.asarray(gradient, dtype=np.float64).flatten())
        self.flow = flow.build(scalar)
        self.poison = poison  # every velocity NaN: no step can be accepted
        self.evaluations = 0

    def strain_velocity(self, x, f, v):
        self.evaluations += 1
        if self.poison:
            v.fill_(self.types.vec3(math.nan, math.nan, math.nan))
            return
        v.zero_()
        wp.launch(
            self.flow.to_strain_velocity,
            dim=(self.n_sheets, self.n_nodes),
            inputs=[x, self.gradient, self.rate, 0, self.n_nodes, v],
            device=self.device,
        )


def exact(x0: np.ndarray, n_sheets: int, strain: float) -> np.ndarray:
    """expm(L s) applied to each sheet's centred initial state."""
    out = []
    for b in range(n_sheets):
        y = x0.reshape(n_sheets, -1, 3)[b]
        out.append((y - y.mean(axis=0)) @ scipy.linalg.expm(GRADIENT * strain).T)
    return np.concatenate(out)


def integrate(integ, x: wp.array, strain: float) -> float:
    done = 0.0
    while done < strain - 1e-12:
        done += integ.step(x, max_step=strain - done) if integ.adaptive else integ.step(x)
    return done


@pytest.fixture
def start(cpu, rng):
    return rng.standard_normal((2 * 12, 3))  # two sheets of 12 nodes


@pytest.mark.parametrize("name", ADAPTIVE)
def test_adaptive_meets_its_tolerance_on_a_known_solution(name, start):
    """Global error at strain 3 stays within a small multiple of the tolerance, and falls
    with it: a fixed-step method would not improve when only the tolerance changes."""
    errors, steps = [], []
    for tol in (1e-4, 1e-6, 1e-8):
        model = LinearFlowModel([0.5, 2.0], 12)
        x = wp.array(start, dtype=model.types.vec3)
        integ = integrators.make(name, model, 0.01, rtol=tol, atol=tol)
        assert integrate(integ, x, 3.0) == pytest.approx(3.0, abs=1e-12)
        want = exact(start, 2, 3.0)
        err = np.abs(x.numpy() - want).max() / np.abs(want).max()
        assert err <= 10 * tol, f"{name} at tol {tol}: error {err:.3g}"
        errors.append(err)
        steps.append(integ.accepted)
    assert errors[2] < errors[0] / 100
    assert steps[0] < steps[1] < steps[2]


@pytest.mark.parametrize("name", ADAPTIVE)
def test_adaptive_float32_reaches_its_roundoff_floor(name, start, cpu):
    """In float32 the tolerance is floored at 100 eps; the error stays at that level."""
    model = LinearFlowModel([1.0, 1.0], 12, scalar=wp.float32)
    x = wp.array(start.astype(np.float32), dtype=model.types.vec3)
    integ = integrators.make(name, model, 0.01, rtol=1e-9, atol=1e-9)
    assert integ.rtol == pytest.approx(100 * np.finfo(np.float32).eps)
    integrate(integ, x, 1.0)
    want = exact(start, 2, 1.0)
    assert np.abs(x.numpy() - want).max() / np.abs(want).max() < 10 * integ.rtol


@pytest.mark.parametrize("name, order", [("dopri5", 5), ("bs32", 3), ("rk4", 4)])
def test_convergence_order_at_fixed_steps(name, order, start):
    """Halving a fixed step divides the global error by about 2^order (the tableau and
    the stage kernels are right). Adaptive ones get loose tolerances so every step is accepted."""
    errs = []
    for h in (0.1, 0.05):
        model = LinearFlowModel([1.0, 1.0], 12)
        x = wp.array(start, dtype=model.types.vec3)
        integ = integrators.make(name, model, h, rtol=0.1, atol=0.1)
        if integ.adaptive:
            integ.dt = 1.0  # so max_step sets every step
            done = 0.0
            while done < 2.0 - 1e-12:
                done += integ.step(x, max_step=min(h, 2.0 - done))
            assert integ.rejected == 0
        else:
            integrate(integ, x, 2.0)
        errs.append(np.abs(x.numpy() - exact(start, 2, 2.0)).max())
    assert math.log2(errs[0] / errs[1]) == pytest.approx(order, abs=0.3)


@pytest.mark.parametrize("name, low_order", [("dopri5", 4), ("bs32", 2)])
def test_error_estimate_scales_as_the_embedded_order(name, low_order, start):
    """The device error norm of one step scales as h^(q+1), q the embedded order."""
    norms = []
    for h in (0.08, 0.04):
        model = LinearFlowModel([1.0, 1.0], 12)
        x = wp.array(start, dtype=model.types.vec3)
        integ = integrators.make(name, model, h, rtol=1.0, atol=1.0)
        integ.step(x)
        norms.append(integ.last_error)
    assert math.log2(norms[0] / norms[1]) == pytest.approx(low_order + 1, abs=0.3)


@pytest.mark.parametrize("name", ADAPTIVE)
def test_first_same_as_last_survives_recentring_and_outside_edits(name, start):
    """The carried-over first stage equals a fresh velocity of the recentred state, and
    an integrator notices when someone else changed the positions between steps."""
    model = LinearFlowModel([0.7, 1.3], 12)
    x = wp.array(start + 5.0, dtype=model.types.vec3)  # far from the origin: recentring moves it
    integ = integrators.make(name, model, 0.02, rtol=1e-8, atol=1e-8)
    integ.step(x)
    fresh = wp.zeros_like(x)
    model.strain_velocity(x, None, fresh)
    np.testing.assert_allclose(integ.stages[0].numpy(), fresh.numpy(), rtol=0, atol=1e-12)

    x.assign(x.numpy() * 1.1)
    before, rejected = model.evaluations, integ.rejected
    integ.step(x)
    tries = 1 + integ.rejected - rejected
    # n_stages evaluations per try, plus the first stage that could not be reused
    assert model.evaluations - before == integ.n_stages * tries + 1
    before, rejected = model.evaluations, integ.rejected
    integ.step(x)
    assert model.evaluations - before == integ.n_stages * (1 + integ.rejected - rejected)


@pytest.mark.parametrize("name", ADAPTIVE)
def test_too_large_a_step_is_rejected_and_shrunk(name, start):
    model = LinearFlowModel([1.0, 1.0], 12)
    x = wp.array(start, dtype=model.types.vec3)
    integ = integrators.make(name, model, 1.0, rtol=1e-9, atol=1e-9)
    h = integ.step(x)
    assert integ.rejected > 0 and h < 1.0
    want = exact(start, 2, h)
    assert np.abs(x.numpy() - want).max() < 1e-7


@pytest.mark.parametrize("name", ADAPTIVE)
def test_non_finite_stages_never_reach_the_state(name, start):
    """NaN velocities reject every try; the step gives up with StepSizeError, x untouched."""
    model = LinearFlowModel([1.0, 1.0], 12, poison=True)
    x = wp.array(start, dtype=model.types.vec3)
    integ = integrators.make(name, model, 0.01)
    with pytest.raises(integrators.StepSizeError):
        integ.step(x)
    np.testing.assert_array_equal(x.numpy(), start)


@pytest.mark.parametrize("name", ADAPTIVE)
def test_state_round_trip(name, start):
    """state() / load_state() (what a checkpoint keeps) continue a run bit for bit."""
    model = LinearFlowModel([1.0, 1.0], 12)
    x = wp.array(start, dtype=model.types.vec3)
    integ = integrators.make(name, model, 0.01, rtol=1e-6)
    for _ in range(5):
        integ.step(x)
    saved, x_saved = integ.state(), x.numpy().copy()
    h_next = integ.step(x)
    x_next = x.numpy().copy()

    other = integrators.make(name, LinearFlowModel([1.0, 1.0], 12), 0.5)
    y = wp.array(x_saved, dtype=other.model.types.vec3)
    other.load_state(saved)
    before = other.model.evaluations
    assert other.step(y) == h_next
    assert other.model.evaluations - before == other.n_stages  # the saved first stage was reused
    np.testing.assert_array_equal(y.numpy(), x_next)  # bit for bit


def test_integrator_names_are_registered_and_validated():
    for name in ("rk4", "dopri5", "bs32"):
        cls = integrators.INTEGRATORS[name]
        assert cls.name == name and isinstance(cls.adaptive, bool)
        ws.Scene(integrator=name)
    with pytest.raises(ws.SceneError, match="integrator"):
        ws.Scene(integrator="euler")
    with pytest.raises(ws.SceneError, match="rtol"):
        ws.Scene(rtol=0.0)
    with pytest.raises(ws.SceneError, match="atol"):
        ws.Scene(atol=-1.0)


SHEET = dict(ca=0.1, kb=math.inf, strain=0.6, output_every=0.2, steady_tol=0.0, mesh=ws.MeshSpec(n=3))


@pytest.fixture(scope="module")
def fine_rk4(cpu):
    """The stiff test sheet by fixed-step RK4 at a step far below its stability limit."""
    return ws.Simulation(ws.Scene(dt=5e-4, integrator="rk4", **SHEET), cpu_threads=1).run(progress=False)


@pytest.mark.parametrize("name", ADAPTIVE)
def test_simulation_with_adaptive_steps_lands_on_frames(name, fine_rk4):
    """A stiff sheet through Simulation: strain accumulates from the steps taken, frames
    land on multiples of output_every, and the result matches a fine fixed-step RK4 run."""

    class Frames:
        def __init__(self):
            self.strains = []

        def append(self, obs):
            self.strains.append(obs["strain"])

        def finish(self, *args, **kwargs):
            pass

    frames = Frames()
    sim = ws.Simulation(ws.Scene(integrator=name, rtol=1e-8, atol=1e-10, **SHEET), cpu_threads=1)
    result = sim.run(progress=False, observers=[frames])
    np.testing.assert_allclose(frames.strains, [0.0, 0.2, 0.4, 0.6], atol=1e-12)
    assert result.strain == pytest.approx(0.6, abs=1e-12)
    assert result.step_min <= result.step_max and result.steps == sim.integrator.accepted
    assert result.step_max > 10 * sim.dt  # it did not crawl at the starting step

    np.testing.assert_allclose(result.positions, fine_rk4.positions, atol=1e-6)


def recentre_matches_numpy(device: str, precision, n_nodes: int = 145) -> integrators.Recentre:
    """Recentres a batch of 3 random sheets on `device` and checks positions and reported
    centroids against NumPy; returns the Recentre (tests/test_cuda.py uses it too)."""
    rng = np.random.default_rng(5)
    n_sheets = 3
    x_np = rng.standard_normal((n_sheets * n_nodes, 3)) + np.repeat(
        [[1.0, -2.0, 0.5], [0, 0, 3], [4, 1, 1]], n_nodes, 0
    )
    dev = wp.get_device(device)
    model = types.SimpleNamespace(
        device=dev, types=types_for(precision), n_sheets=n_sheets, n_nodes=n_nodes, scalar=precision
    )
    recentre = integrators.Recentre(model, integrate_kernels.build(precision), Launcher(dev))
    x = wp.array(x_np, dtype=model.types.vec3, device=dev)
    recentre(x)
    expected = x_np.reshape(n_sheets, n_nodes, 3).mean(axis=1)
    tol = 1e-14 if precision == wp.float64 else 1e-6
    np.testing.assert_allclose(recentre.centre.numpy(), expected, rtol=0, atol=tol * 5)
    np.testing.assert_allclose(
        x.numpy().reshape(n_sheets, n_nodes, 3),
        x_np.reshape(n_sheets, n_nodes, 3) - expected[:, None],
        rtol=0,
        atol=tol * 20,
    )
    return recentre


@pytest.mark.parametrize("precision", [wp.float64, wp.float32])
def test_recentre_moves_each_centroid_to_the_origin(precision):
    """`Recentre` (the CPU's serial sum) moves each sheet of a batch to its NumPy centroid
    and reports the centroid it moved (the CUDA one-launch kernel: tests/kernels/test_fused.py, test_cuda.py)."""
    recentre = recentre_matches_numpy("cpu", precision)
    assert len(recentre.kernels) == 2  # the serial sum, then the subtraction


@pytest.mark.parametrize("name", ADAPTIVE)
def test_error_norm_equals_a_numpy_evaluation(name, start):
    """The error norm (per-node terms on the device, summed per sheet on the host) equals the
    RMS over nodes, of the worse sheet, of |dt sum_j E_j k_j| / (atol + rtol max(|x|,
    |x_new|)) evaluated in NumPy from the same stages, on a step whose error is far from zero."""
    model = LinearFlowModel([0.7, 1.3], 12)
    x = wp.array(start, dtype=model.types.vec3)
    integ = integrators.make(name, model, 0.3, rtol=1e-8, atol=1e-8)
    x0 = wp.clone(x)
    integ.step(x)  # stages and x_new now hold the last attempt from x0
    norm = integ._error_norm(x0)
    ns = integ.n_stages
    stages = integ.stages.numpy()[: ns + 1].reshape(ns + 1, model.n_sheets, model.n_nodes, 3)
    weights = integ.coeffs.numpy()[ns, : ns + 1]
    e = np.einsum("j,jbnc->bnc", weights, stages) * float(integ.dt_device.numpy()[0])
    x_np = x0.numpy().reshape(model.n_sheets, model.n_nodes, 3)
    x_new = integ.x_new.numpy().reshape(x_np.shape)
    scale = integ.atol + integ.rtol * np.maximum(np.linalg.norm(x_np, axis=2), np.linalg.norm(x_new, axis=2))
    r = np.linalg.norm(e, axis=2) / scale
    expected = math.sqrt((r**2).sum(axis=1).max() / model.n_nodes)
    assert norm == pytest.approx(expected, rel=1e-12)
    assert norm > 1e-3


@pytest.mark.parametrize("name", ADAPTIVE)
def test_an_older_checkpoints_time_unit_stage_is_not_reused(name, start):
    """The carried-over stage travels per unit strain (fsal_strain_velocity); an older
    checkpoint's stage in time units (fsal_velocity) is read but evaluated afresh."""
    model = LinearFlowModel([0.7, 1.3], 12)
    x = wp.array(start, dtype=model.types.vec3)
    integ = integrators.make(name, model, 0.02, rtol=1e-8, atol=1e-8)
    integ.step(x)
    state = integ.state()
    assert "fsal_strain_velocity" in state and "fsal_velocity" not in state
    integ.load_state(state)
    assert integ._still_fsal(x)
    older = {k: v for k, v in state.items() if k != "fsal_strain_velocity"}
    older["fsal_velocity"] = 0.7 * state["fsal_strain_velocity"]
    integ.load_state(older)
    assert not integ._still_fsal(x)
