"""Time integrators. Each advances the flat position array of a model by one step,
with every stage on the device (no copies to NumPy inside a step).

An integrator keeps its stage buffers; `state()` / `load_state()` carry whatever
it needs beyond positions (an adaptive step size, say) across a checkpoint.

`RK4` takes a fixed step. `DormandPrince54` ("dopri5") and `BogackiShampine32`
("bs32") are embedded pairs with error control: each step is accepted only when
the error estimate, measured per node against `atol + rtol |x|`, has an RMS norm
of at most 1; the next step grows or shrinks with that norm. Their stages, the
solution and each node's error term are formed on the device; the host adds the
terms in node order (a view of them on the CPU, a copy from a GPU) to decide acceptance.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.integrate
import warp as wp

from kernels import fused, integrate
from warpsheet.core.launches import Launcher

FUSE_ON_CUDA = True  # RK4's fused_stages default on CUDA (benchmarks switch it off for a same-run baseline)


class RK4:
    """Classical fourth-order Runge-Kutta at a fixed strain step.

    fused_stages (default: on CUDA with the split Stokeslet path) takes each stage in two
    launches, the forces and the Stokeslet sum with the background flow and the stage update
    in its epilogue, and recentres in one (`FusedStages`): 9 launches a step instead of 23."""

    name = "rk4"
    adaptive = False

    def __init__(self, model, dt: float, fused_stages: bool | None = None):
        self.model = model
        self.kernels = integrate.build(model.scalar)
        self.launch = Launcher(model.device)  # the step's launches repeat: packed once, replayed after
        n = model.n_sheets * model.n_nodes
        vec3, dev = model.types.vec3, model.device
        self.f = wp.zeros(n, dtype=vec3, device=dev)
        self.dt_device = wp.array([dt], dtype=model.scalar, device=dev)
        self.dt = dt
        if fused_stages is None:
            fused_stages = dev.is_cuda and FUSE_ON_CUDA and model.stokeslet_sum.method == "split"
        self.fused = FusedStages(model, self.dt_device) if fused_stages else None
        if self.fused is None:  # the unfused step's stage buffers (the fused one keeps its own)
            self.x_stage = wp.zeros(n, dtype=vec3, device=dev)
            self.k = [wp.zeros(n, dtype=vec3, device=dev) for _ in range(4)]
            self.recentre = Recentre(model, self.kernels, self.launch)

    def kernels_used(self) -> list:
        """The kernels a step launches besides the model's."""
        if self.fused is not None:
            return self.fused.kernels
        k = self.kernels
        return [k.stage, k.rk4_combine, *self.recentre.kernels]

    def step(self, x: wp.array) -> float:
        """Advance x in place by one step; returns the strain advanced."""
        if self.fused is not None:
            self.fused.step(x, self.f)
            return self.dt
        m, kern = self.model, self.kernels
        dims = (m.n_sheets, m.n_nodes)
        xs, f, (k1, k2, k3, k4) = self.x_stage, self.f, self.k
        s = m.scalar
        m.strain_velocity(x, f, k1)
        self.launch(kern.stage, dims, [x, k1, s(0.5), self.dt_device, m.n_nodes, xs])
        m.strain_velocity(xs, f, k2)
        self.launch(kern.stage, dims, [x, k2, s(0.5), self.dt_device, m.n_nodes, xs])
        m.strain_velocity(xs, f, k3)
        self.launch(kern.stage, dims, [x, k3, s(1.0), self.dt_device, m.n_nodes, xs])
        m.strain_velocity(xs, f, k4)
        self.launch(kern.rk4_combine, dims, [k1, k2, k3, k4, self.dt_device, m.n_nodes, x])
        self.recentre(x)
        return self.dt

    def state(self) -> dict:
        return {"dt": self.dt}

    def load_state(self, state: dict) -> None:
        self.dt = float(state["dt"])
        self.dt_device.assign([self.dt])


class GraphStep:
    """One fixed integrator step captured as a CUDA graph on first use and replayed after
    (a replayed kernel costs less than a launch: docs/performance.md#launches-in-a-graph). The
    repulsion's hash grid is rebuilt inside the graph from the current positions. Elsewhere
    (CPU, adaptive steps, `enabled = False`) the step is launched kernel by kernel; both give
    the same bits (tests/test_cuda.py)."""

    def __init__(self, integrator, x: wp.array, enabled: bool = True):
        self.integrator, self.x = integrator, x
        device = integrator.model.device
        self.enabled = bool(enabled) and device.is_cuda and not integrator.adaptive
        self.graph = None

    def __call__(self) -> float:
        """Advance x by one step; returns the strain advanced."""
        if not self.enabled:
            return self.integrator.step(self.x)
        if self.graph is None:
            # One evaluation outside the capture allocates what the terms allocate lazily
            # (the hash grid's buffers), so the graph holds launches only.
            m = self.integrator.model
            m.forces(self.x, self.integrator.f)
            with wp.ScopedCapture(device=m.device) as capture:
                self.integrator.step(self.x)
            self.graph = capture.graph
        wp.capture_launch(self.graph)
        return self.integrator.dt


class FusedStages:
    """The RK4 step of `kernels/fused.py`: per stage `model.forces` and one `stokeslet_stage`
    launch, whose stage inputs alternate between two buffers (a stage reads every node of
    its input while it writes the next); then `recentre`. The same sums in the same order as
    the unfused step with the split path (bit-identical on the CPU, tests/kernels/test_fused.py)."""

    def __init__(self, model, dt_device: wp.array):
        self.model, self.dt_device = model, dt_device
        dev, vec3 = model.device, model.types.vec3
        n = model.n_sheets * model.n_nodes
        summer = model.stokeslet_sum
        self.threads = summer.split_threads
        kern = fused.build(model.scalar)
        self.stage_kernel = kern.stokeslet_stage(self.threads)
        self.recentre = Recentre(model, integrate.build(model.scalar), Launcher(dev))
        self.kernels = [self.stage_kernel, *self.recentre.kernels]
        self.stage_x = [wp.zeros(n, dtype=vec3, device=dev) for _ in range(2)]
        self.k = wp.zeros((4, n), dtype=vec3, device=dev)
        near_r2, _ = summer.near_r2()
        self.sum_args = [
            model.n_nodes,
            model.scalar(summer.kappa),
            near_r2,
            model.gradient,
            model.rate,
            1 if model.stiff else 0,
        ]
        wp.load_module(self.stage_kernel.module, device=dev, block_dim=self.threads)

    def step(self, x: wp.array, f: wp.array) -> None:
        """Advance x in place by one RK4 step of dt_device; f is scratch for the forces."""
        m = self.model
        a, b = self.stage_x
        for stage, (source, target) in enumerate([(x, a), (a, b), (b, a), (a, x)]):
            m.forces(source, f)
            wp.launch_tiled(
                self.stage_kernel,
                dim=(m.n_sheets, m.n_nodes),
                inputs=[source, f, *self.sum_args, x, self.k, stage, self.dt_device, target],
                device=m.device,
                block_dim=self.threads,
            )
        self.recentre(x)


class Recentre:
    """Moves each sheet's centroid to the origin (the frame follows the sheet); `centre` holds
    the centroids moved. On CUDA one launch: a block per sheet sums its nodes with a fixed
    tree (`fused.recentre`; one GPU thread summing 841 nodes costs more than the rest of a
    stiff step) and subtracts the centroid; on the CPU a serial sum, then the subtraction."""

    CUDA_THREADS = 256

    def __init__(self, model, kern, launch):
        self.model, self.kern, self.launch = model, kern, launch
        dev, vec3 = model.device, model.types.vec3
        self.centre = wp.zeros(model.n_sheets, dtype=vec3, device=dev)
        if dev.is_cuda:
            self.tiled = fused.build(model.scalar).recentre(self.CUDA_THREADS)
            wp.load_module(self.tiled.module, device=dev, block_dim=self.CUDA_THREADS)
            self.kernels = [self.tiled]
        else:
            self.tiled = None
            self.kernels = [kern.centroid, kern.subtract_centroid]

    def __call__(self, x: wp.array) -> None:
        m, kern = self.model, self.kern
        if self.tiled is not None:
            wp.launch_tiled(
                self.tiled,
                dim=(m.n_sheets,),
                inputs=[x, m.n_nodes, self.centre],
                device=m.device,
                block_dim=self.CUDA_THREADS,
            )
            return
        self.launch(kern.centroid, m.n_sheets, [x, m.n_nodes, self.centre])
        self.launch(kern.subtract_centroid, (m.n_sheets, m.n_nodes), [x, self.centre, m.n_nodes])


class StepSizeError(RuntimeError):
    """An adaptive integrator could not meet its tolerance with any reasonable step."""


class EmbeddedRK:
    """Explicit embedded Runge-Kutta pair with error control and first-same-as-last reuse.

    `step(x, max_step)` retries with smaller steps until the error norm is <= 1, then
    proposes the next step with a PI controller (Hairer, Norsett & Wanner, II.4).
    `dt` is the step the next call will try; `last_step`, `accepted`, `rejected`
    record what happened. The tableau is a scipy one (scipy.integrate.RK45/RK23).
    """

    adaptive = True
    tableau = None  # a scipy.integrate.RungeKutta subclass: A, B, E, error_estimator_order
    SAFETY, FAC_MIN, FAC_MAX = 0.9, 0.2, 5.0
    BETA = 0.04  # PI-controller memory: damps the step oscillation at the stability boundary
    MAX_REJECTIONS = 60
    MIN_STEP_FRACTION = 1e-7  # of the starting step: below that the tolerance is out of reach

    def __init__(self, model, dt: float, rtol: float = 1e-6, atol: float = 1e-8):
        self.model = model
        self.kernels = integrate.build(model.scalar)
        self.launch = Launcher(model.device)  # the step's launches repeat: packed once, replayed after
        dev, vec3 = model.device, model.types.vec3
        n = model.n_sheets * model.n_nodes
        tab = self.tableau
        self.n_stages = tab.n_stages
        self.order_low = tab.error_estimator_order
        coeffs = np.zeros((self.n_stages + 1, self.n_stages + 1))
        for s in range(1, self.n_stages):
            coeffs[s - 1, :s] = tab.A[s, :s]
        coeffs[self.n_stages - 1, : self.n_stages] = tab.B
        coeffs[self.n_stages, : self.n_stages + 1] = tab.E
        self.coeffs = wp.array(coeffs, dtype=model.scalar, device=dev)
        self.stages = wp.zeros((self.n_stages + 1, n), dtype=vec3, device=dev)
        self.x_stage = wp.zeros(n, dtype=vec3, device=dev)
        self.x_new = wp.zeros(n, dtype=vec3, device=dev)
        self.f = wp.zeros(n, dtype=vec3, device=dev)
        self.recentre = Recentre(model, self.kernels, self.launch)
        # Per-node error terms, summed on the host in node order (on the CPU a view, no copy).
        self.node_sq = wp.zeros((model.n_sheets, model.n_nodes), dtype=model.scalar, device=dev)
        self.changed = wp.zeros(1, dtype=wp.int32, device=dev)
        self.dt_device = wp.array([dt], dtype=model.scalar, device=dev)
        # On the CPU the step size is written through a NumPy view: assign() wraps and copies on every
        # call (docs/performance.md#the-main-jobs-step-on-the-cpu-launch-overhead).
        self._dt_host = self.dt_device.numpy() if self.dt_device.device.is_cpu else None
        # Below ~100 eps the error estimate is round-off; tighter tolerances only shrink the step.
        eps = float(np.finfo(np.float32 if model.scalar == wp.float32 else np.float64).eps)
        self.rtol = max(float(rtol), 100.0 * eps)
        self.atol = max(float(atol), 0.0)
        self.dt = float(dt)
        self.min_step = self.MIN_STEP_FRACTION * float(dt)
        self.last_step = float("nan")
        self.last_error = float("nan")  # error norm of the last accepted step (<= 1)
        self.err_prev = 1.0
        self.accepted = 0
        self.rejected = 0
        self._fsal = False  # stages[0] holds v(x) for the state in x_new

    def _error_norm(self, x: wp.array) -> float:
        """RMS over nodes of the scaled error estimate, of the sheet where it is largest."""
        m, ns = self.model, self.n_stages
        args = [
            x,
            self.x_new,
            self.stages,
            self.coeffs,
            ns,
            ns + 1,
            self.dt_device,
            m.scalar(self.atol),
            m.scalar(self.rtol),
            m.n_nodes,
        ]
        self.launch(self.kernels.rk_error_terms, (m.n_sheets, m.n_nodes), [*args, self.node_sq])
        # A running sum in the array's precision: the order and rounding of a serial sum.
        sum_sq = np.cumsum(self.node_sq.numpy(), axis=1)[:, -1]
        return math.sqrt(float(sum_sq.max()) / m.n_nodes)

    def kernels_used(self) -> list:
        """The kernels a step launches besides the model's."""
        k = self.kernels
        return [k.rk_combine_stages, k.rk_error_terms, *self.recentre.kernels, k.shift_velocity, k.count_changed]

    def step(self, x: wp.array, max_step: float | None = None) -> float:
        """Advance x in place by one accepted step of at most `max_step`; returns the strain advanced."""
        m, kern = self.model, self.kernels
        dims = (m.n_sheets, m.n_nodes)
        ns = self.n_stages
        k = [self.stages[j] for j in range(ns + 1)]
        if not self._still_fsal(x):
            m.strain_velocity(x, self.f, k[0])
        h = self.dt
        if max_step is not None and float(max_step) < 2.0 * self.dt:
            # Land on max_step in one step, or in two even ones: never leave a sliver for later.
            h = float(max_step) if max_step <= self.dt * (1 + 1e-9) else 0.5 * float(max_step)
        clipped = h < self.dt
        rejected_here = False
        for _ in range(self.MAX_REJECTIONS):
            if self._dt_host is not None:
                self._dt_host[0] = h
            else:
                self.dt_device.assign([h])
            for s in range(1, ns):
                self.launch(
                    kern.rk_combine_stages,
                    dims,
                    [x, self.stages, self.coeffs, s - 1, s, self.dt_device, m.n_nodes, self.x_stage],
                )
                m.strain_velocity(self.x_stage, self.f, k[s])
            self.launch(
                kern.rk_combine_stages,
                dims,
                [x, self.stages, self.coeffs, ns - 1, ns, self.dt_device, m.n_nodes, self.x_new],
            )
            m.strain_velocity(self.x_new, self.f, k[ns])
            err = self._error_norm(x)
            if math.isfinite(err) and err <= 1.0:
                break
            self.rejected += 1
            rejected_here = True
            shrink = (
                self.FAC_MIN
                if not math.isfinite(err)
                else max(self.FAC_MIN, self.SAFETY * err ** (-1.0 / (self.order_low + 1)))
            )
            h *= shrink
            if h < self.min_step:
                raise StepSizeError(f"adaptive step fell below {self.min_step:.3g} strain (error norm {err:.3g})")
        else:
            raise StepSizeError(f"{self.MAX_REJECTIONS} rejected steps in a row (error norm {err:.3g})")

        # Accept: recentre the new state, carry its velocity over as the next first stage.
        self.recentre(self.x_new)
        self.launch(
            kern.shift_velocity,
            dims,
            [k[ns], self.recentre.centre, m.gradient, 1 if getattr(m, "stiff", False) else 0, m.n_nodes],
        )
        wp.copy(k[0], k[ns])
        wp.copy(x, self.x_new)
        self._fsal = True

        alpha = 1.0 / (self.order_low + 1) - 0.75 * self.BETA
        if err == 0.0:
            factor = self.FAC_MAX
        else:
            factor = self.SAFETY * err ** (-alpha) * self.err_prev**self.BETA
            factor = min(self.FAC_MAX, max(self.FAC_MIN, factor))
        if rejected_here:
            factor = min(factor, 1.0)
        proposal = h * factor
        # A step shortened to land on an output strain says little about the step the
        # dynamics allows, so it may only lower the proposal, never raise it.
        self.dt = min(self.dt, proposal) if clipped else proposal
        self.err_prev = max(err, 1e-4)
        self.last_error = err
        self.last_step = h
        self.accepted += 1
        return h

    def _still_fsal(self, x: wp.array) -> bool:
        """True if x is still the state whose velocity sits in stages[0] (nobody moved it)."""
        if not self._fsal:
            return False
        self.changed.zero_()
        self.launch(self.kernels.count_changed, len(x), [x, self.x_new, self.changed])
        return int(self.changed.numpy()[0]) == 0

    def state(self) -> dict:
        state = {"dt": self.dt, "err_prev": self.err_prev, "accepted": self.accepted, "rejected": self.rejected}
        if self._fsal:
            # The carried-over first stage is a shifted velocity, not one evaluated at x: a resume
            # that re-evaluated it would differ in the last bits, so it travels with the checkpoint.
            # Copies: on the CPU .numpy() is a view that the next step would overwrite.
            state["fsal_strain_velocity"] = self.stages[0].numpy().copy()
            state["fsal_positions"] = self.x_new.numpy().copy()
        return state

    def load_state(self, state: dict) -> None:
        self.dt = float(state["dt"])
        self.err_prev = float(state.get("err_prev", 1.0))
        self.accepted = int(state.get("accepted", 0))
        self.rejected = int(state.get("rejected", 0))
        # An older checkpoint's carried stage ("fsal_velocity", time units) is not reused: the
        # first stage is evaluated afresh.
        self._fsal = "fsal_strain_velocity" in state
        if self._fsal:
            self.stages[0].assign(state["fsal_strain_velocity"])
            self.x_new.assign(state["fsal_positions"])


class DormandPrince54(EmbeddedRK):
    """Dormand-Prince 5(4): fifth-order solution, fourth-order error estimate, 6 velocity evaluations per step."""

    name = "dopri5"
    tableau = scipy.integrate.RK45


class BogackiShampine32(EmbeddedRK):
    """Bogacki-Shampine 3(2): third-order solution, second-order error estimate, 3 velocity evaluations per step."""

    name = "bs32"
    tableau = scipy.integrate.RK23


INTEGRATORS = {"rk4": RK4, "dopri5": DormandPrince54, "bs32": BogackiShampine32}


def make(name: str, model, dt: float, rtol: float = 1e-6, atol: float = 1e-8):
    """The integrator called `name`; rtol and atol reach the adaptive ones only."""
    cls = INTEGRATORS[name]
    return cls(model, dt, rtol=rtol, atol=atol) if cls.adaptive else cls(model, dt)
