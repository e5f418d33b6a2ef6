"""Tests of kernels/flow.py: background linear flows v_inf = rate * L x and the in-plane
constraint of stiff sheets, added after the Stokeslet sum (Model.node_velocity with zero
forces) and on their own (add_background_flow).
The velocity gradients are written here from the design brief, not imported."""

import numpy as np
import pytest
import warp as wp

from kernels import flow
from warpsheet.core.model import Model
from warpsheet.core.scene import Scene

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick

CUSTOM = [[0.1, 0.4, -0.2], [0.3, -0.5, 0.2], [0.0, 0.1, 0.4]]  # traceless, with out-of-plane parts
GRADIENTS = {
    "uniaxial": np.diag([-0.5, -0.5, 1.0]),
    "planar": np.diag([0.0, -1.0, 1.0]),
    "biaxial": np.diag([0.5, -1.0, 0.5]),
    "shear": np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),  # v_x = rate z
    "custom": np.array(CUSTOM),
}


def scene_flow(name):
    return CUSTOM if name == "custom" else name


def node_velocity_without_forces(model, x):
    xw = wp.array(x, dtype=model.types.vec3, device=model.device)
    v = wp.zeros_like(xw)
    model.node_velocity(xw, wp.zeros_like(xw), v)
    return v.numpy().astype(np.float64)


@pytest.mark.parametrize("name", list(GRADIENTS))
def test_node_kernel_adds_rate_times_gradient(cpu, disc4, rng, name):
    ca = 0.37
    model = Model([Scene(ca=ca, kb=1e-2, phi0=0.0, flow=scene_flow(name))], disc4, cpu)
    x = rng.normal(size=(disc4.n_nodes, 3))
    np.testing.assert_allclose(node_velocity_without_forces(model, x), ca * x @ GRADIENTS[name].T, rtol=0, atol=1e-14)


@pytest.mark.parametrize("name", list(GRADIENTS))
def test_stiff_sheet_flow_has_no_out_of_plane_part(cpu, disc4, rng, name):
    ca = 0.37
    model = Model([Scene(ca=ca, flow=scene_flow(name))], disc4, cpu)
    x = disc4.vertices + 0.1 * rng.normal(size=disc4.vertices.shape) * [1, 0, 1]
    v = node_velocity_without_forces(model, x)
    expected = ca * x @ GRADIENTS[name].T
    assert np.all(v[:, 1] == 0.0)
    np.testing.assert_allclose(v[:, [0, 2]], expected[:, [0, 2]], rtol=0, atol=1e-14)


@pytest.mark.parametrize("in_plane", [0, 1])
@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_add_background_flow_on_a_batch(cpu, rng, precision, in_plane):
    """v += rate[sheet] * L x per sheet of a batch, and for in-plane sheets v_y = 0 exactly
    (whatever v_y was before: the constraint holds for the sum plus the flow)."""
    scalar = {"float64": wp.float64, "float32": wp.float32}[precision]
    kern = flow.build(scalar)
    vec3, mat33 = wp.types.vector(3, scalar), wp.types.matrix((3, 3), scalar)
    rates = np.array([0.2, 1.5])
    n_points = 30
    x = rng.normal(size=(2 * n_points, 3))
    v0 = rng.normal(size=x.shape)
    v = wp.array(v0, dtype=vec3, device=cpu)
    grad = GRADIENTS["custom"]
    wp.launch(
        kern.add_background_flow,
        dim=(2, n_points),
        inputs=[
            wp.array(x, dtype=vec3, device=cpu),
            mat33(*grad.flatten()),
            wp.array(rates, dtype=scalar, device=cpu),
            in_plane,
            n_points,
            v,
        ],
        device=cpu,
    )
    expected = v0 + np.repeat(rates, n_points)[:, None] * x @ grad.T
    if in_plane:
        expected[:, 1] = 0.0
    out = v.numpy()
    tol = 1e-14 if precision == "float64" else 1e-5
    np.testing.assert_allclose(out, expected, rtol=0, atol=tol * np.abs(expected).max())
    assert np.all(out[:, 1] == 0.0) if in_plane else np.all(out[:, 1] != 0.0)


@pytest.mark.parametrize("in_plane", [0, 1])
@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_to_strain_velocity_on_a_batch(cpu, rng, precision, in_plane):
    """v = v / rate[sheet] + L x per sheet of a batch (the velocity per unit strain from the
    Stokeslet sum v), and for in-plane sheets v_y = 0 exactly."""
    scalar = {"float64": wp.float64, "float32": wp.float32}[precision]
    kern = flow.build(scalar)
    vec3, mat33 = wp.types.vector(3, scalar), wp.types.matrix((3, 3), scalar)
    rates = np.array([0.2, 1.5])
    n_points = 30
    x = rng.normal(size=(2 * n_points, 3))
    v0 = rng.normal(size=x.shape)
    v = wp.array(v0, dtype=vec3, device=cpu)
    grad = GRADIENTS["custom"]
    wp.launch(
        kern.to_strain_velocity,
        dim=(2, n_points),
        inputs=[
            wp.array(x, dtype=vec3, device=cpu),
            mat33(*grad.flatten()),
            wp.array(rates, dtype=scalar, device=cpu),
            in_plane,
            n_points,
            v,
        ],
        device=cpu,
    )
    expected = v0 / np.repeat(rates, n_points)[:, None] + x @ grad.T
    if in_plane:
        expected[:, 1] = 0.0
    out = v.numpy()
    tol = 1e-14 if precision == "float64" else 1e-5
    np.testing.assert_allclose(out, expected, rtol=0, atol=tol * np.abs(expected).max())
    assert np.all(out[:, 1] == 0.0) if in_plane else np.all(out[:, 1] != 0.0)


@pytest.mark.parametrize("kb", [1e-2, float("inf")])
def test_strain_velocity_is_the_velocity_over_ca(cpu, disc4, rng, kb):
    """The integrators' right-hand side, per unit strain, is the time-unit velocity / ca for
    each sheet of a batch, on a deformed state whose forces are far from zero."""
    scenes = [Scene(ca=0.37, kb=kb, phi0=0.0, c=0.1), Scene(ca=1.9, kb=kb, phi0=0.0)]
    model = Model(scenes, disc4, cpu)
    x = np.concatenate([disc4.vertices + 0.05 * rng.normal(size=disc4.vertices.shape) for _ in scenes])
    if kb == float("inf"):
        x[:, 1] = 0.0
    xw = wp.array(x, dtype=model.types.vec3, device=cpu)
    f, v, s = wp.zeros_like(xw), wp.zeros_like(xw), wp.zeros_like(xw)
    model.velocity(xw, f, v)
    model.strain_velocity(xw, f, s)
    expected = v.numpy().reshape(2, -1, 3) / np.array([sc.ca for sc in scenes])[:, None, None]
    stokeslet = expected - x.reshape(2, -1, 3) @ GRADIENTS["uniaxial"].T
    assert np.abs(stokeslet).max() > 1e-2  # the forces move the nodes, not only the flow
    np.testing.assert_allclose(s.numpy().reshape(2, -1, 3), expected, rtol=0, atol=1e-13 * np.abs(expected).max())
