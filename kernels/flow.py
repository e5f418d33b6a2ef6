"""Background linear flow: v_inf(x) = rate * L x, L the velocity-gradient tensor
(uniaxial, planar, biaxial extension, simple shear, or any traceless tensor).
Needed by every scene; fused into the Stokeslet node kernel, standalone for targets.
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
    def add_background(
        targets: wp.array(dtype=vec3),
        gradient: mat33,
        rate: wp.array(dtype=scalar),
        n_targets: int,
        v: wp.array(dtype=vec3),
    ):
        sheet, i = wp.tid()
        gi = sheet * n_targets + i
        v[gi] = v[gi] + background_velocity(gradient, rate[sheet], targets[gi])

    return types.SimpleNamespace(background_velocity=background_velocity, add_background=add_background)
