"""Time integration on the device: RK4 stage updates, the stages and error norm
of embedded (adaptive) Runge-Kutta pairs, and recentring on the centroid.

Integration runs in strain units: the stages are velocities per unit strain
(kernels/flow.py `strain_velocity`, where each sheet's rate enters), so no kernel
here needs the rate. The step `dt` (strain) lives in a one-element device array so
that a captured graph reads its current value.

Embedded pairs keep their stage velocities in one (stages, nodes) array and
their Butcher tableau on the device, one row of coefficients per combination,
so one kernel forms every stage input, the solution and the error estimate.
"""

import functools
import types

import warp as wp

from ._types import types_for


@functools.cache
def build(scalar) -> types.SimpleNamespace:
    t = types_for(scalar)
    vec3, mat33 = t.vec3, t.mat33

    @wp.kernel(enable_backward=False, module="unique")
    def stage(
        x: wp.array(dtype=vec3),
        k: wp.array(dtype=vec3),
        weight: scalar,
        dt: wp.array(dtype=scalar),
        n_nodes: int,
        x_out: wp.array(dtype=vec3),
    ):
        """x_out = x + weight * dt * k."""
        sheet, i = wp.tid()
        gi = sheet * n_nodes + i
        x_out[gi] = x[gi] + k[gi] * (weight * dt[0])

    @wp.kernel(enable_backward=False, module="unique")
    def rk4_combine(
        k1: wp.array(dtype=vec3),
        k2: wp.array(dtype=vec3),
        k3: wp.array(dtype=vec3),
        k4: wp.array(dtype=vec3),
        dt: wp.array(dtype=scalar),
        n_nodes: int,
        x: wp.array(dtype=vec3),
    ):
        """x += dt/6 (k1 + 2 k2 + 2 k3 + k4)."""
        sheet, i = wp.tid()
        gi = sheet * n_nodes + i
        h = dt[0] / scalar(6.0)
        x[gi] = x[gi] + (k1[gi] + scalar(2.0) * (k2[gi] + k3[gi]) + k4[gi]) * h

    @wp.kernel(enable_backward=False, module="unique")
    def centroid(x: wp.array(dtype=vec3), n_nodes: int, out: wp.array(dtype=vec3)):
        """Centroid of each sheet, summed serially so that it is deterministic."""
        sheet = wp.tid()
        acc = vec3()
        for i in range(n_nodes):
            acc = acc + x[sheet * n_nodes + i]
        out[sheet] = acc / scalar(n_nodes)

    @wp.kernel(enable_backward=False, module="unique")
    def subtract_centroid(x: wp.array(dtype=vec3), centre: wp.array(dtype=vec3), n_nodes: int):
        sheet, i = wp.tid()
        gi = sheet * n_nodes + i
        x[gi] = x[gi] - centre[sheet]

    @wp.func
    def stage_sum(
        stages: wp.array2d(dtype=vec3), coeffs: wp.array2d(dtype=scalar), row: int, n_terms: int, gi: int
    ) -> vec3:
        """sum_j coeffs[row, j] * stages[j, gi] over the first n_terms stages."""
        acc = vec3()
        for j in range(n_terms):
            acc = acc + stages[j, gi] * coeffs[row, j]
        return acc

    @wp.kernel(enable_backward=False, module="unique")
    def rk_combine_stages(
        x: wp.array(dtype=vec3),
        stages: wp.array2d(dtype=vec3),
        coeffs: wp.array2d(dtype=scalar),
        row: int,
        n_terms: int,
        dt: wp.array(dtype=scalar),
        n_nodes: int,
        x_out: wp.array(dtype=vec3),
    ):
        """x_out = x + dt * sum_j coeffs[row, j] k_j (a stage input or the new solution)."""
        sheet, i = wp.tid()
        gi = sheet * n_nodes + i
        x_out[gi] = x[gi] + stage_sum(stages, coeffs, row, n_terms, gi) * dt[0]

    @wp.func
    def scaled_error(
        x: wp.array(dtype=vec3),
        x_new: wp.array(dtype=vec3),
        stages: wp.array2d(dtype=vec3),
        coeffs: wp.array2d(dtype=scalar),
        row: int,
        n_terms: int,
        dt: wp.array(dtype=scalar),
        atol: scalar,
        rtol: scalar,
        gi: int,
    ) -> scalar:
        """|e_i| / (atol + rtol max(|x_i|, |x_new_i|)), e_i = dt * sum_j coeffs[row, j] k_j
        the embedded error estimate of node i. Node vectors (not components) are scaled, so the
        norm does not depend on the frame's orientation."""
        e = stage_sum(stages, coeffs, row, n_terms, gi) * dt[0]
        scale = atol + rtol * wp.max(wp.length(x[gi]), wp.length(x_new[gi]))
        return wp.length(e) / scale

    @wp.kernel(enable_backward=False, module="unique")
    def rk_error_terms(
        x: wp.array(dtype=vec3),
        x_new: wp.array(dtype=vec3),
        stages: wp.array2d(dtype=vec3),
        coeffs: wp.array2d(dtype=scalar),
        row: int,
        n_terms: int,
        dt: wp.array(dtype=scalar),
        atol: scalar,
        rtol: scalar,
        n_nodes: int,
        node_sq: wp.array2d(dtype=scalar),
    ):
        """scaled_error^2 of each node, summed per sheet on the host in node order (atomic adds
        would land in a varying order on CUDA). NaN or Inf anywhere makes the sum non-finite,
        which rejects the step."""
        sheet, i = wp.tid()
        r = scaled_error(x, x_new, stages, coeffs, row, n_terms, dt, atol, rtol, sheet * n_nodes + i)
        node_sq[sheet, i] = r * r

    @wp.kernel(enable_backward=False, module="unique")
    def shift_velocity(
        v: wp.array(dtype=vec3),
        centre: wp.array(dtype=vec3),
        gradient: mat33,
        in_plane: int,
        n_nodes: int,
    ):
        """v(x - c) = v(x) - L c: the velocity per unit strain after the sheet is moved by -c.
        Forces and the Stokeslet sum depend on node differences only; the background
        flow is linear. Lets a first-same-as-last stage survive recentring."""
        sheet, i = wp.tid()
        gi = sheet * n_nodes + i
        vi = v[gi] - gradient @ centre[sheet]
        if in_plane != 0:
            vi[1] = scalar(0.0)
        v[gi] = vi

    @wp.kernel(enable_backward=False, module="unique")
    def count_changed(a: wp.array(dtype=vec3), b: wp.array(dtype=vec3), count: wp.array(dtype=wp.int32)):
        """Number of nodes where a and b differ (0 when a state was left untouched)."""
        i = wp.tid()
        d = a[i] - b[i]
        if d[0] != scalar(0.0) or d[1] != scalar(0.0) or d[2] != scalar(0.0):
            wp.atomic_add(count, 0, 1)

    return types.SimpleNamespace(
        stage=stage,
        rk4_combine=rk4_combine,
        centroid=centroid,
        subtract_centroid=subtract_centroid,
        rk_combine_stages=rk_combine_stages,
        rk_error_terms=rk_error_terms,
        shift_velocity=shift_velocity,
        count_changed=count_changed,
    )
