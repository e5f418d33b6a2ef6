"""Background linear flow: v_inf(x) = rate * L x, L the velocity-gradient tensor
(uniaxial, planar, biaxial extension, simple shear, or any traceless tensor).
Needed by every scene: the nodal velocity is the Stokeslet sum plus this flow, with
the out-of-plane (y) component zeroed for stiff sheets, which stay in the x-z plane.

The integrators step in strain (rate t), whose velocity is the Stokeslet sum / rate
plus L x (`strain_velocity`): the rate enters once, on the Stokeslet sum.
"""

import functools
import types

import warp as wp

from ._types import types_for


@functools.cache
def build(scalar) -> types.SimpleNamespace:
    t = types_for(scalar)
    vec3, mat33 = t.vec3, t.mat33

    @wp.func
    def background_velocity(gradient: mat33, rate: scalar, x: vec3) -> vec3:
        """v_inf = rate * L x."""
        return rate * (gradient @ x)

    @wp.kernel(enable_backward=False, module="unique")
    def add_background_flow(
        x: wp.array(dtype=vec3),
        gradient: mat33,
        rate: wp.array(dtype=scalar),
        in_plane: int,
        n_points: int,
        v: wp.array(dtype=vec3),
    ):
        """v += rate[sheet] * L x at every point of every sheet; then, if in_plane != 0, v_y = 0."""
        sheet, i = wp.tid()
        gi = sheet * n_points + i
        vi = v[gi] + background_velocity(gradient, rate[sheet], x[gi])
        if in_plane != 0:
            vi[1] = scalar(0.0)
        v[gi] = vi

    @wp.func
    def strain_velocity(stokeslet: vec3, gradient: mat33, rate: scalar, x: vec3) -> vec3:
        """dx/d(strain) = stokeslet / rate + L x, the Stokeslet sum `stokeslet` in time units."""
        return stokeslet / rate + gradient @ x

    @wp.kernel(enable_backward=False, module="unique")
    def to_strain_velocity(
        x: wp.array(dtype=vec3),
        gradient: mat33,
        rate: wp.array(dtype=scalar),
        in_plane: int,
        n_points: int,
        v: wp.array(dtype=vec3),
    ):
        """v = v / rate[sheet] + L x (v the Stokeslet sum): the velocity per unit strain at
        every point of every sheet; then, if in_plane != 0, v_y = 0."""
        sheet, i = wp.tid()
        gi = sheet * n_points + i
        vi = strain_velocity(v[gi], gradient, rate[sheet], x[gi])
        if in_plane != 0:
            vi[1] = scalar(0.0)
        v[gi] = vi

    return types.SimpleNamespace(
        background_velocity=background_velocity,
        add_background_flow=add_background_flow,
        strain_velocity=strain_velocity,
        to_strain_velocity=to_strain_velocity,
    )
