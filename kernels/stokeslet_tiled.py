"""CUDA fast paths of the regularized Stokeslet sum (same formula as `stokeslet.py`).

- `tiled_velocity`: one thread per target; each thread block walks the sources in
  tiles of `tile` nodes staged through shared memory with `wp.tile_load`, as in
  Warp's tile N-body example, so every source is read from device memory once per
  block. Sources and targets are a padded, permuted copy of the sheet (`pack`): a
  whole number of tiles per sheet, nodes in spatially compact groups so that the
  threads of a warp take the near-pair branch together.
- `split_velocity`: for small sheets (a few thousand targets leave most of a GPU
  idle), each target gets a block of threads that share its source loop, reduced
  with `wp.tile_sum` (a fixed tree, so runs repeat bit for bit).

Far pairs (r >= far_cut / kappa) take the plain Stokeslet with one reciprocal
square root (CUDA's rsqrt, 1 ulp); near pairs the full regularized kernel, the
self pair its limit. Both kernels also run on the CPU (tile kernels with one
thread per block), which is how the CPU tests check them.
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

# Sources per shared-memory tile (= threads per block of tiled_velocity).
TILE = {wp.float64: 64, wp.float32: 128}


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
def build(scalar, tile: int | None = None) -> types.SimpleNamespace:
    t = types_for(scalar)
    vec3, mat33 = t.vec3, t.mat33
    tile = TILE[scalar] if tile is None else int(tile)
    rsqrt = rsqrt64 if scalar == wp.float64 else rsqrt32
    background_velocity = flow.build(scalar).background_velocity

    @wp.func
    def pair_velocity(d: vec3, force: vec3, kappa: scalar, near_r2: scalar) -> vec3:
        """G_k(d) force; the plain Stokeslet (one rsqrt) when r^2 >= near_r2."""
        r2 = wp.dot(d, d)
        if r2 >= near_r2:
            inv_r = rsqrt(r2)
            c1 = inv_r * scalar(INV_8PI)
            return (force + d * (wp.dot(d, force) * inv_r * inv_r)) * c1
        if r2 == scalar(0.0):
            return force * (kappa * scalar(SELF_COEFF))
        inv_r = scalar(1.0) / wp.sqrt(r2)
        kr = kappa * r2 * inv_r
        a = wp.erf(kr) * inv_r * scalar(INV_8PI)
        b = kappa * wp.exp(-kr * kr) * scalar(INV_4PI_15)
        return force * (a + b) + d * (wp.dot(d, force) * inv_r * inv_r * (a - b))

    @wp.kernel(enable_backward=False, module="unique")
    def pack(
        x: wp.array(dtype=vec3),
        f: wp.array(dtype=vec3),
        slot_node: wp.array(dtype=wp.int32),
        n_nodes: int,
        n_slots: int,
        xp: wp.array(dtype=vec3),
        fp: wp.array(dtype=vec3),
    ):
        """Padded, permuted copy: slot s of a sheet holds node slot_node[s]; pad slots
        (s >= n_nodes) copy a real node's position and carry zero force."""
        sheet, slot = wp.tid()
        node = sheet * n_nodes + slot_node[slot]
        k = sheet * n_slots + slot
        xp[k] = x[node]
        if slot < n_nodes:
            fp[k] = f[node]
        else:
            fp[k] = vec3()

    @wp.kernel(enable_backward=False, module="unique", module_options={"block_dim": tile})
    def tiled_velocity(
        xp: wp.array(dtype=vec3),
        fp: wp.array(dtype=vec3),
        slot_node: wp.array(dtype=wp.int32),
        n_nodes: int,
        n_slots: int,
        kappa: scalar,
        near_r2: scalar,
        gradient: mat33,
        rate: wp.array(dtype=scalar),
        in_plane: int,
        v: wp.array(dtype=vec3),
    ):
        """v = v_inf + sum over sources, one thread per (padded) target, launched with block_dim = tile."""
        sheet, slot = wp.tid()
        first = sheet * n_slots
        xi = xp[first + slot]
        acc = vec3()
        for k in range(n_slots / tile):
            xs = wp.tile_load(xp, shape=tile, offset=first + k * tile)
            fs = wp.tile_load(fp, shape=tile, offset=first + k * tile)
            for j in range(tile):
                acc = acc + pair_velocity(xi - xs[j], fs[j], kappa, near_r2)
        if slot < n_nodes:
            vi = acc + background_velocity(gradient, rate[sheet], xi)
            if in_plane != 0:
                vi[1] = scalar(0.0)
            v[sheet * n_nodes + slot_node[slot]] = vi

    @functools.cache
    def split_velocity(threads: int):
        """Kernel with `threads` threads per target (launch_tiled, block_dim = threads)."""

        @wp.kernel(enable_backward=False, module="unique", module_options={"block_dim": threads})
        def split_kernel(
            x: wp.array(dtype=vec3),
            f: wp.array(dtype=vec3),
            n_nodes: int,
            kappa: scalar,
            near_r2: scalar,
            gradient: mat33,
            rate: wp.array(dtype=scalar),
            in_plane: int,
            v: wp.array(dtype=vec3),
        ):
            """v = v_inf + sum over sources; lane l of target i's block sums sources l, l + threads, ..."""
            sheet, i, lane = wp.tid()
            base = sheet * n_nodes
            xi = x[base + i]
            acc = vec3()
            for j in range(lane, n_nodes, wp.block_dim()):
                acc = acc + pair_velocity(xi - x[base + j], f[base + j], kappa, near_r2)
            total = wp.tile_sum(wp.tile(acc, preserve_type=True))
            if lane == 0:
                vi = wp.tile_extract(total, 0) + background_velocity(gradient, rate[sheet], xi)
                if in_plane != 0:
                    vi[1] = scalar(0.0)
                v[base + i] = vi

        return split_kernel

    return types.SimpleNamespace(
        tile=tile,
        pair_velocity=pair_velocity,
        pack=pack,
        tiled_velocity=tiled_velocity,
        split_velocity=split_velocity,
    )
