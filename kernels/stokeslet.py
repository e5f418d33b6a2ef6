"""Hydrodynamics: the all-pairs regularized Stokeslet sum (eta = 1).

    G_k(d) = erf(k r)/(8 pi r) (I + d d^T/r^2) + k exp(-k^2 r^2)/(4 pi^1.5) (I - d d^T/r^2),
    G_k(0) = k/(2 pi^1.5) I.

For k r > `far_cut` the pair is evaluated as the plain Stokeslet: erf = 1 and
the exponential term is below round-off there (far_cut = 6 in float64, 4.5 in
float32), which skips erf and exp for most pairs. Pass a huge far_cut for the
plain kernel. Needed by every scene.
"""

import functools
import math
import types

import warp as wp

from . import flow
from ._types import types_for

INV_8PI = 1.0 / (8.0 * math.pi)
INV_4PI_15 = 1.0 / (4.0 * math.pi**1.5)
SELF_COEFF = 1.0 / (2.0 * math.pi**1.5)
FAR_CUT = {wp.float64: 6.0, wp.float32: 4.5}
NO_CUT = 1.0e30


@functools.cache
def build(scalar) -> types.SimpleNamespace:
    t = types_for(scalar)
    vec3, mat33 = t.vec3, t.mat33
    background_velocity = flow.build(scalar).background_velocity

    @wp.func
    def regularized_stokeslet(d: vec3, force: vec3, kappa: scalar, far_cut: scalar) -> vec3:
        """G_k(d) force."""
        r2 = wp.dot(d, d)
        if r2 == scalar(0.0):
            return force * (kappa * scalar(SELF_COEFF))
        inv_r = scalar(1.0) / wp.sqrt(r2)
        kr = kappa * r2 * inv_r
        proj = wp.dot(d, force) * inv_r * inv_r
        if kr > far_cut:
            return (force + d * proj) * (inv_r * scalar(INV_8PI))
        a = wp.erf(kr) * inv_r * scalar(INV_8PI)
        b = kappa * wp.exp(-kr * kr) * scalar(INV_4PI_15)
        return force * (a + b) + d * (proj * (a - b))

    @wp.kernel(enable_backward=False, module="unique")
    def node_velocity(
        x: wp.array(dtype=vec3),
        f: wp.array(dtype=vec3),
        n_nodes: int,
        target_start: int,
        kappa: scalar,
        far_cut: scalar,
        gradient: mat33,
        rate: wp.array(dtype=scalar),
        in_plane: int,
        v: wp.array(dtype=vec3),
    ):
        """v_i = v_inf(x_i) + sum_j G_k(x_i - x_j) f_j; y component zeroed for in-plane sheets."""
        sheet, t = wp.tid()
        base = sheet * n_nodes
        gi = base + target_start + t
        xi = x[gi]
        acc = vec3()
        for j in range(n_nodes):
            acc = acc + regularized_stokeslet(xi - x[base + j], f[base + j], kappa, far_cut)
        vi = acc + background_velocity(gradient, rate[sheet], xi)
        if in_plane != 0:
            vi[1] = scalar(0.0)
        v[gi] = vi

    @wp.kernel(enable_backward=False, module="unique")
    def target_velocity(
        targets: wp.array(dtype=vec3),
        n_targets: int,
        x: wp.array(dtype=vec3),
        f: wp.array(dtype=vec3),
        n_nodes: int,
        kappa: scalar,
        far_cut: scalar,
        v: wp.array(dtype=vec3),
    ):
        """Stokeslet sum (no background flow) at arbitrary target points of each sheet."""
        sheet, t = wp.tid()
        base = sheet * n_nodes
        xt = targets[sheet * n_targets + t]
        acc = vec3()
        for j in range(n_nodes):
            acc = acc + regularized_stokeslet(xt - x[base + j], f[base + j], kappa, far_cut)
        v[sheet * n_targets + t] = acc

    return types.SimpleNamespace(
        regularized_stokeslet=regularized_stokeslet,
        node_velocity=node_velocity,
        target_velocity=target_velocity,
        far_cut=FAR_CUT[scalar],
    )
