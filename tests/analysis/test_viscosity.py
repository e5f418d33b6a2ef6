"""Stresslet and intrinsic viscosity (warpsheet.analysis.viscosity): the normalisation
against a sphere (Einstein), the rigid-disc reference against quadrature of the flat-disc
single layer, and the engine's stiff sheet at Ca -> 0 against the rigid disc, converging
with the mesh."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

import warpsheet as ws
from warpsheet.analysis.viscosity import RIGID_DISC_DIPOLE, RIGID_DISC_IN_PLANE, intrinsic_viscosity, stresslet
from warpsheet.core.scene import FLOWS
from warpsheet.runner import Simulation


def test_stresslet_is_the_symmetric_traceless_part():
    d = np.arange(9.0).reshape(3, 3)
    s = stresslet(d)
    assert np.allclose(s, s.T)
    assert abs(np.trace(s)) < 1e-14
    assert np.allclose(s + np.trace(d) / 3 * np.eye(3), 0.5 * (d + d.T))


@pytest.mark.parametrize("flow", ["uniaxial", "planar", "biaxial"])
def test_sphere_gives_einstein(flow):
    # A rigid sphere's stresslet is (20/3) pi eta a^3 E; per volume fraction 5/2 (Einstein).
    ca = 0.3
    e = ca * 0.5 * (FLOWS[flow] + FLOWS[flow].T)
    eta = intrinsic_viscosity(20.0 / 3.0 * math.pi * e, FLOWS[flow], ca)
    assert eta / (4.0 / 3.0 * math.pi) == pytest.approx(2.5, rel=1e-14)


def test_rejects_a_flow_without_strain():
    with pytest.raises(ValueError, match="velocity_gradient"):
        intrinsic_viscosity(np.eye(3), [[0, 1, 0], [-1, 0, 0], [0, 0, 0]], 0.2)
    with pytest.raises(ValueError, match="ca"):
        intrinsic_viscosity(np.eye(3), FLOWS["uniaxial"], 0.0)


def disc_single_layer(x0, b):
    """Velocity at x0 (in the unit disc's plane) from the in-plane force density
    f(x) = b x / sqrt(1 - r^2) on the disc, through the singular Stokeslet (eta = 1).
    Polar coordinates about x0 cancel the 1/r; the edge's inverse square root is the
    quadrature weight."""
    x0 = np.asarray(x0, dtype=np.float64)

    def along(phi, k):
        e = np.array([math.cos(phi), math.sin(phi)])
        p = float(x0 @ e)
        s = math.sqrt(p * p + 1.0 - float(x0 @ x0))
        r_plus, r_minus = -p + s, -p - s  # 1 - |x0 + r e|^2 = (r_plus - r)(r - r_minus)
        m = (np.eye(2) + np.outer(e, e)) / (8.0 * math.pi)
        inner = []
        for j in range(2):
            a0, a1 = float((b @ x0)[j]), float((b @ e)[j])
            inner.append(
                quad(
                    lambda r: (a0 + a1 * r) / math.sqrt(r - r_minus),
                    0.0,
                    r_plus,
                    weight="alg",
                    wvar=(0.0, -0.5),
                    epsabs=1e-13,
                    epsrel=1e-12,
                )[0]
            )
        return float(m[k] @ np.array(inner))

    return np.array(
        [quad(along, 0.0, 2 * math.pi, args=(k,), limit=200, epsabs=1e-13, epsrel=1e-12)[0] for k in range(2)]
    )


@pytest.mark.parametrize("x0", [(0.1, 0.5), (-0.6, 0.2)])
def test_flat_disc_single_layer_constants(x0):
    # The reference's two constants: isotropic b -> (pi/16) b x, traceless b -> (3 pi/32) b x,
    # at any point of the disc (so the traction b x / sqrt(1 - r^2) is exact).
    iso = disc_single_layer(x0, np.eye(2))
    dev = disc_single_layer(x0, np.diag([1.0, -1.0]))
    assert iso == pytest.approx(math.pi / 16 * np.array(x0), rel=1e-9)
    assert dev == pytest.approx(3 * math.pi / 32 * np.diag([1.0, -1.0]) @ np.array(x0), rel=1e-9)


def test_rigid_disc_reference_follows_from_the_constants():
    # The disc holds u = -A x, A = diag(-1/2, 1) (x across, z along the axis) split as
    # A = (1/4) I + (3/4) diag(-1, 1); b = -(16/pi)(1/4) I - (32/(3 pi))(3/4) diag(-1, 1),
    # and S = -int f x^T dA = -(2 pi / 3) b  (int x x^T / sqrt(1 - r^2) dA = (2 pi/3) I).
    b = -(16 / math.pi) * 0.25 * np.eye(2) - 32 / (3 * math.pi) * 0.75 * np.diag([-1.0, 1.0])
    s_plane = -(2 * math.pi / 3) * b
    assert np.allclose(np.diag(s_plane), [RIGID_DISC_DIPOLE[0, 0], RIGID_DISC_DIPOLE[2, 2]], rtol=1e-14)
    assert intrinsic_viscosity(RIGID_DISC_DIPOLE, FLOWS["uniaxial"], 1.0) == pytest.approx(
        RIGID_DISC_IN_PLANE, rel=1e-14
    )


def steady_stiff_viscosity(n, ca):
    """[eta] of a stiff sheet's steady state: a steady sheet does not move, so it is a rigid body
    of its steady shape, and that shape tends to the disc as ca -> 0."""
    scene = ws.Scene(
        ca=ca,
        kb=math.inf,
        strain=2.0,
        integrator="dopri5",
        rtol=1e-8,
        steady_tol=1e-7,
        steady_window=0.2,
        output_every=0.05,
        mesh=ws.MeshSpec(n=n),
    )
    sim = Simulation(scene, cpu_threads=1)
    result = sim.run(progress=False)
    assert result.stop_reason == "steady"
    return float(intrinsic_viscosity(sim.observe()["dipole"], scene.velocity_gradient, ca))


def test_stiff_sheet_tends_to_the_rigid_disc():
    meshes = (4, 6, 8)
    # ca -> 0: the steady shape departs from the disc by O(ca), so extrapolate linearly from 0.01, 0.02.
    values = np.array([2 * steady_stiff_viscosity(n, 0.01) - steady_stiff_viscosity(n, 0.02) for n in meshes])
    errors = values - RIGID_DISC_IN_PLANE
    assert np.all(errors > 0) and np.all(np.diff(errors) < 0)  # the blobs make the disc look larger; shrinks with l_min
    # Fit eta(n) = eta_inf + C n^-p through the three meshes (l_min ~ 1/n).
    ratio = (values[0] - values[1]) / (values[1] - values[2])
    p = _order(ratio, meshes)
    assert 0.8 < p < 1.6  # first order, like l_s (docs/accuracy.md)
    c = (values[1] - values[2]) / (meshes[1] ** -p - meshes[2] ** -p)
    extrapolated = values[2] - c * meshes[2] ** -p
    # This triple extrapolates to 3.0996 (-0.37%), the finer n = 6, 8, 12 to 3.1034 (-0.25%,
    # docs/reports/viscosity.md): 1% tolerates the fits' own error and nothing more.
    assert extrapolated == pytest.approx(RIGID_DISC_IN_PLANE, rel=1e-2)


def _order(ratio, meshes):
    from scipy.optimize import brentq

    n0, n1, n2 = meshes
    return brentq(lambda p: (n0**-p - n1**-p) / (n1**-p - n2**-p) - ratio, 0.1, 5.0)


def test_info_and_results_table_report_it(tmp_path):
    from warpsheet.analysis.summary import summary
    from warpsheet.io.runfile import open_run
    from warpsheet.study.runs import summarize_run

    scene = ws.Scene(ca=0.1, kb=math.inf, strain=0.2, output_every=0.1, integrator="dopri5", mesh=ws.MeshSpec(n=3))
    path = tmp_path / "run.h5"
    Simulation(scene, cpu_threads=1).run(out=path, progress=False)
    with open_run(path) as f:
        expected = float(intrinsic_viscosity(f["observables/dipole"][-1], scene.velocity_gradient, scene.ca))
    assert expected > RIGID_DISC_IN_PLANE  # stretched beyond the disc, and the blobs of n = 3 enlarge it
    assert summarize_run(path)["intrinsic_viscosity"] == pytest.approx(expected, rel=1e-12)
    assert f"[eta] = {expected:.5g} per n a^3" in summary(path)
