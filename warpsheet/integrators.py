"""Time integrators. Each advances the flat position array of a model by one step,
with every stage on the device (no copies to NumPy inside a step).

An integrator keeps its stage buffers; `state()` / `load_state()` carry whatever
it needs beyond positions (an adaptive step size, say) across a checkpoint.
"""

from __future__ import annotations

import warp as wp

from kernels import integrate


class RK4:
    """Classical fourth-order Runge-Kutta at a fixed strain step."""

    name = "rk4"
    adaptive = False

    def __init__(self, model, dt: float):
        self.model = model
        self.kernels = integrate.build(model.scalar)
        n = model.n_sheets * model.n_nodes
        vec3, dev = model.types.vec3, model.device
        self.x_stage = wp.zeros(n, dtype=vec3, device=dev)
        self.f = wp.zeros(n, dtype=vec3, device=dev)
        self.k = [wp.zeros(n, dtype=vec3, device=dev) for _ in range(4)]
        self.centre = wp.zeros(model.n_sheets, dtype=vec3, device=dev)
        self.dt_device = wp.array([dt], dtype=model.scalar, device=dev)
        self.dt = dt

    def step(self, x: wp.array) -> float:
        """Advance x in place by one step; returns the strain advanced."""
        m, kern, dev = self.model, self.kernels, self.model.device
        dims = (m.n_sheets, m.n_nodes)
        xs, f, (k1, k2, k3, k4) = self.x_stage, self.f, self.k
        s = m.scalar
        m.velocity(x, f, k1)
        wp.launch(kern.stage, dim=dims, inputs=[x, k1, s(0.5), self.dt_device, m.rate, m.n_nodes, xs], device=dev)
        m.velocity(xs, f, k2)
        wp.launch(kern.stage, dim=dims, inputs=[x, k2, s(0.5), self.dt_device, m.rate, m.n_nodes, xs], device=dev)
        m.velocity(xs, f, k3)
        wp.launch(kern.stage, dim=dims, inputs=[x, k3, s(1.0), self.dt_device, m.rate, m.n_nodes, xs], device=dev)
        m.velocity(xs, f, k4)
        wp.launch(kern.rk4_combine, dim=dims, inputs=[k1, k2, k3, k4, self.dt_device, m.rate, m.n_nodes, x], device=dev)
        recentre(m, kern, x, self.centre)
        return self.dt

    def state(self) -> dict:
        return {"dt": self.dt}

    def load_state(self, state: dict) -> None:
        self.dt = float(state["dt"])
        self.dt_device.assign([self.dt])


def recentre(model, kern, x: wp.array, centre: wp.array) -> None:
    """Move each sheet's centroid to the origin (the frame follows the sheet)."""
    wp.launch(kern.centroid, dim=model.n_sheets, inputs=[x, model.n_nodes, centre], device=model.device)
    wp.launch(kern.subtract_centroid, dim=(model.n_sheets, model.n_nodes), inputs=[x, centre, model.n_nodes], device=model.device)


INTEGRATORS = {"rk4": RK4}


def make(name: str, model, dt: float):
    return INTEGRATORS[name](model, dt)
