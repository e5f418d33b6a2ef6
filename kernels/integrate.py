"""Time integration on the device: RK4 stage updates and recentring on the centroid.

Integration runs in strain units: dx/d(strain) = v / rate, so each sheet of a
batch scales by its own rate. The step `dt` (strain) lives in a one-element
device array so that a captured graph reads its current value.
"""

import functools
import types

import warp as wp

from ._types import types_for


@functools.cache
def build(scalar) -> types.SimpleNamespace:
    t = types_for(scalar)
    vec3 = t.vec3

    @wp.kernel(enable_backward=False, module="unique")
    def stage(
        x: wp.array(dtype=vec3),
        k: wp.array(dtype=vec3),
        weight: scalar,
        dt: wp.array(dtype=scalar),
        rate: wp.array(dtype=scalar),
        n_nodes: int,
        x_out: wp.array(dtype=vec3),
    ):
        """x_out = x + weight * dt * k / rate."""
        sheet, i = wp.tid()
        gi = sheet * n_nodes + i
        x_out[gi] = x[gi] + k[gi] * (weight * dt[0] / rate[sheet])

    @wp.kernel(enable_backward=False, module="unique")
    def rk4_combine(
        k1: wp.array(dtype=vec3),
        k2: wp.array(dtype=vec3),
        k3: wp.array(dtype=vec3),
        k4: wp.array(dtype=vec3),
        dt: wp.array(dtype=scalar),
        rate: wp.array(dtype=scalar),
        n_nodes: int,
        x: wp.array(dtype=vec3),
    ):
        """x += dt/6 (k1 + 2 k2 + 2 k3 + k4) / rate."""
        sheet, i = wp.tid()
        gi = sheet * n_nodes + i
        h = dt[0] / (scalar(6.0) * rate[sheet])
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

    return types.SimpleNamespace(
        stage=stage, rk4_combine=rk4_combine, centroid=centroid, subtract_centroid=subtract_centroid
    )
