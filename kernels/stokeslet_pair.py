"""The velocity one point force induces at one point (eta = 1): the pair formula that
every Stokeslet summation path shares (`stokeslet.py`, `stokeslet_tiled.py`).

    G_k(d) = (a + b) I + (a - b) d d^T / r^2,  a = erf(k r) / (8 pi r),  b = k exp(-k^2 r^2) / (4 pi^1.5),
    G_k(0) = k / (2 pi^1.5) I  (the self term, the r -> 0 limit),

and far away (k r > ~6 in float64: erf = 1, the exponential below round-off) the plain
Stokeslet (I + d d^T / r^2) / (8 pi r). Both are written as two coefficients,
G(d) f = c0 f + c1 (d . f) d.

`build(scalar)`, cached per precision, returns these Warp functions:
- `regularized_terms(r2, kappa)`: (a + b, a - b, 1/r), the self term at r2 = 0: the only
  place erf, exp and the self term are written;
- `regularized_coefficients(r2, kappa)`: (c0, c1) of G_k, from the terms;
- `stokeslet_coefficients(inv_r)`: (c0, c1) of the plain Stokeslet;
- `apply_coefficients(c, d, f)`: c0 f + c1 (d . f) d;
- `pair_velocity(d, f, kappa, near_r2)`: G_k(d) f, the plain Stokeslet where r^2 >= near_r2
  (the plain kernels);
- `fast_pair_velocity`: the same with CUDA's rsqrt (1 ulp) for the far pairs' 1/r (the
  CUDA tile and split kernels).
Callers that multiply the terms in their own order (pair_velocity for speed, the blocked
kernel to keep its bits) take `regularized_terms`; the rest take the coefficients.
"""

import functools
import math
import types

import warp as wp

INV_8PI = 1.0 / (8.0 * math.pi)
INV_4PI_15 = 1.0 / (4.0 * math.pi**1.5)
SELF_COEFF = 1.0 / (2.0 * math.pi**1.5)
INV_8PI_SQ64 = 64.0 * math.pi**2  # (1/r)^2 = 64 pi^2 (1/(8 pi r))^2


def near_radius(far_cut: float, kappa: float) -> tuple[float, float]:
    """(r_cut, r_cut^2), r_cut = far_cut / kappa the distance below which pairs take the
    regularized kernel; capped so that a huge far_cut (all pairs near) stays finite in float64."""
    r_cut = far_cut / kappa
    return min(r_cut, 1e150), min(r_cut * r_cut, 1e300)


@wp.func_native(
    """
#if defined(__CUDA_ARCH__)
return rsqrt(x);
#else
return 1.0 / sqrt(x);
#endif
"""
)
def rsqrt64(x: wp.float64) -> wp.float64: ...


@wp.func_native(
    """
#if defined(__CUDA_ARCH__)
return rsqrtf(x);
#else
return 1.0f / sqrtf(x);
#endif
"""
)
def rsqrt32(x: wp.float32) -> wp.float32: ...


@functools.cache
def build(scalar) -> types.SimpleNamespace:
    vec2 = wp.types.vector(2, scalar)
    vec3 = wp.types.vector(3, scalar)

    @wp.func
    def regularized_terms(r2: scalar, kappa: scalar) -> vec3:
        """(a + b, a - b, 1/r) of G_k = (a + b) I + (a - b) d d^T / r^2; (k / (2 pi^1.5), 0, 0) at r2 = 0."""
        if r2 == scalar(0.0):
            return vec3(kappa * scalar(SELF_COEFF), scalar(0.0), scalar(0.0))
        inv_r = scalar(1.0) / wp.sqrt(r2)
        kr = kappa * r2 * inv_r
        a = wp.erf(kr) * inv_r * scalar(INV_8PI)
        b = kappa * wp.exp(-kr * kr) * scalar(INV_4PI_15)
        return vec3(a + b, a - b, inv_r)

    @wp.func
    def regularized_coefficients(r2: scalar, kappa: scalar) -> vec2:
        """(a + b, (a - b) / r^2): G_k(d) f = c0 f + c1 (d . f) d; (k / (2 pi^1.5), 0) at r2 = 0."""
        g = regularized_terms(r2, kappa)
        return vec2(g[0], g[1] * g[2] * g[2])

    @wp.func
    def stokeslet_coefficients(inv_r: scalar) -> vec2:
        """(1 / (8 pi r), 1 / (8 pi r^3)) of the plain Stokeslet, from 1/r."""
        c0 = inv_r * scalar(INV_8PI)
        return vec2(c0, c0 * inv_r * inv_r)

    @wp.func
    def apply_coefficients(c: vec2, d: vec3, force: vec3) -> vec3:
        """c0 f + c1 (d . f) d."""
        return force * c[0] + d * (wp.dot(d, force) * c[1])

    def pair_velocity_with(inv_sqrt):
        @wp.func
        def pair_velocity(d: vec3, force: vec3, kappa: scalar, near_r2: scalar) -> vec3:
            """G_k(d) force; the plain Stokeslet when r^2 >= near_r2 (erf = 1, exp = 0 there)."""
            r2 = wp.dot(d, d)
            if r2 >= near_r2:
                return apply_coefficients(stokeslet_coefficients(inv_sqrt(r2)), d, force)
            g = regularized_terms(r2, kappa)
            # The old plain kernel's order ((d . f) / r^2 first): keeps its no-cut bits, and
            # runs ~8% faster in float32 than through regularized_coefficients.
            return force * g[0] + d * (wp.dot(d, force) * g[2] * g[2] * g[1])

        return pair_velocity

    @wp.func
    def exact_rsqrt(r2: scalar) -> scalar:
        """1 / sqrt(r2), correctly rounded sqrt and division (the CPU paths)."""
        return scalar(1.0) / wp.sqrt(r2)

    return types.SimpleNamespace(
        vec2=vec2,
        regularized_terms=regularized_terms,
        regularized_coefficients=regularized_coefficients,
        stokeslet_coefficients=stokeslet_coefficients,
        apply_coefficients=apply_coefficients,
        pair_velocity=pair_velocity_with(exact_rsqrt),
        fast_pair_velocity=pair_velocity_with(rsqrt64 if scalar == wp.float64 else rsqrt32),
    )
