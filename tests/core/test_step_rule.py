"""The automatic step rule: the elastic scale, the cap, and the bending limit.

Bending makes the right-hand side stiff: its fastest decay rate grows as
KB / l_min^3, so classical RK4 (stable for |h lambda| up to about 2.785 on the
negative real axis) needs dt ~ l_min^3 / KB in time units, times ca in strain.
The tests compute the eigenvalues of the right-hand side's Jacobian by finite
differences on a tiny mesh and check the rule's step against RK4's stability
polynomial, then run a stiff-bending scene with it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

import warpsheet as ws
from warpsheet.core.model import Model


def rk4_amplification(z: np.ndarray) -> np.ndarray:
    """|R(z)| of classical RK4, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24."""
    return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def jacobian_eigenvalues(scene: ws.Scene, mesh: ws.SheetMesh) -> np.ndarray:
    """Eigenvalues (time units) of dv/dx at the flat rest state, by central differences."""
    model = Model([scene], mesh, "cpu")
    n = mesh.n_nodes
    f = wp.zeros(n, dtype=model.types.vec3)
    v = wp.zeros(n, dtype=model.types.vec3)

    def velocity(x):
        model.velocity(wp.array(x, dtype=model.types.vec3), f, v)
        return v.numpy().ravel().copy()

    x0 = mesh.vertices.copy()
    eps = 1e-6
    jac = np.empty((3 * n, 3 * n))
    for col in range(3 * n):
        xp, xm = x0.copy(), x0.copy()
        xp.flat[col] += eps
        xm.flat[col] -= eps
        jac[:, col] = (velocity(xp) - velocity(xm)) / (2 * eps)
    return np.linalg.eigvals(jac)


@pytest.fixture(scope="module")
def disc3():
    return ws.disc(3)  # 25 nodes, l_min = 1/3


def test_step_shrinks_as_kb_grows():
    l_min = ws.disc(8).l_min
    kbs = np.logspace(-5, 0, 11)
    steps = [ws.Scene(ca=0.25, kb=float(kb)).step_size(l_min) for kb in kbs]
    assert all(b <= a for a, b in zip(steps, steps[1:]))
    assert steps[-1] < steps[0]
    # Where the bending limit binds, the step scales as 1 / KB.
    assert steps[-1] * kbs[-1] == pytest.approx(steps[-3] * kbs[-3])
    # Where the bending limit binds, the step is exactly dt_bending_factor * ca * l_min^3 / kb.
    sc = ws.Scene(ca=0.25, kb=1.0)
    assert sc.step_size(l_min) == pytest.approx(sc.dt_bending_factor * 0.25 * l_min**3 / 1.0)
    # Soft sheets and stiff (flat) sheets keep the elastic rule and its cap.
    for kb in (1e-5, math.inf):
        assert ws.Scene(ca=0.25, kb=kb).step_size(l_min) == min(0.1 * 0.25 * l_min, 5e-4)
    assert ws.Scene(ca=0.25, kb=1.0, dt=1e-3).step_size(l_min) == 1e-3  # an explicit dt is obeyed


def test_bending_stiffness_scales_as_kb_over_lmin_cubed(cpu, disc3):
    """The fastest rate of a flexible sheet grows linearly with KB once bending dominates."""
    fast = [np.abs(jacobian_eigenvalues(ws.Scene(ca=0.02, kb=kb, phi0=0.0), disc3)).max() for kb in (0.1, 1.0)]
    assert fast[1] / fast[0] == pytest.approx(10.0, rel=0.05)


@pytest.mark.parametrize("kb", [1e-2, 1.0])
def test_auto_step_lies_inside_the_rk4_stability_region(cpu, disc3, kb):
    """Every fast mode (|lambda| well above the flow rate) is damped by the auto step;
    without the bending limit, the old rule's step amplifies the bending modes at KB = 1."""
    scene = ws.Scene(ca=0.02, kb=kb, phi0=0.0)
    lam = jacobian_eigenvalues(scene, disc3)
    fast = lam[np.abs(lam) > 3.0]  # the flow itself has rate 1 (and a growing mode of rate 1)
    h_auto = scene.step_size(disc3.l_min) / scene.ca  # time units
    assert rk4_amplification(h_auto * fast).max() <= 1.0
    h_old = min(scene.dt_factor * scene.ca * disc3.l_min, scene.dt_max) / scene.ca
    if kb == 1.0:
        assert rk4_amplification(h_old * fast).max() > 1.0


def test_stiff_bending_scene_runs_with_the_auto_rule(cpu):
    """KB = 1 on a tiny mesh: the auto step runs cleanly; the step the rule gave before it
    had a bending limit (dt_max here) blows up, so the limit is what keeps it alive."""
    common = dict(
        ca=0.02, kb=1.0, strain=0.02, output_every=0.005, steady_tol=0.0, integrator="rk4", mesh=ws.MeshSpec(n=4)
    )
    result = ws.Simulation(ws.Scene(**common), cpu_threads=1).run(progress=False)
    assert result.stop_reason == "strain" and np.all(np.isfinite(result.positions))
    assert result.step_max == pytest.approx(0.1 * 0.02 * ws.disc(4).l_min ** 3)
    with pytest.raises(ws.BlowUp):
        ws.Simulation(ws.Scene(dt=5e-4, **common), cpu_threads=1).run(progress=False)


def test_adaptive_integrator_copes_with_stiff_bending(cpu):
    """dopri5 on the same scene needs no step rule: error control settles on a step near
    its stability boundary (of the order of RK4's linear limit, neither far past it nor
    crawling far below it) and the run finishes."""
    scene = ws.Scene(
        ca=0.02,
        kb=1.0,
        strain=0.02,
        output_every=0.005,
        steady_tol=0.0,
        integrator="dopri5",
        rtol=1e-6,
        mesh=ws.MeshSpec(n=4),
    )
    sim = ws.Simulation(scene, cpu_threads=1)
    result = sim.run(progress=False)
    assert result.stop_reason == "strain" and np.all(np.isfinite(result.positions))
    rk4_limit = 0.219 * scene.ca * ws.disc(4).l_min ** 3 / scene.kb  # linear RK4 limit (docs/accuracy.md)
    assert rk4_limit / 3 < result.step_max < 3 * rk4_limit
