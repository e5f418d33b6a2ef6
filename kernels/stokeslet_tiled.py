"""CUDA fast paths of the regularized Stokeslet sum (the pair formula of `stokeslet_pair.py`;
like every sum, without the background flow, which `flow.py` adds).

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
square root (CUDA's rsqrt, 1 ulp: `stokeslet_pair.fast_pair_velocity`); near pairs
the full regularized kernel, the self pair its limit. Both kernels also run on the
CPU (tile kernels with one thread per block), which is how the CPU tests check them.
"""

import functools
import types

import warp as wp

from . import stokeslet_pair
from ._types import types_for

# Sources per shared-memory tile (= threads per block of tiled_velocity).
TILE = {wp.float64: 64, wp.float32: 128}


@functools.cache
def build(scalar, tile: int | None = None) -> types.SimpleNamespace:
    vec3 = types_for(scalar).vec3
    tile = TILE[scalar] if tile is None else int(tile)
    pair_velocity = stokeslet_pair.build(scalar).fast_pair_velocity

    @wp.func
    def strided_velocity(
        xi: vec3,
        x: wp.array(dtype=vec3),
        f: wp.array(dtype=vec3),
        base: int,
        n_nodes: int,
        first: int,
        stride: int,
        kappa: scalar,
        near_r2: scalar,
    ) -> vec3:
        """Velocity at xi from the sources j = first, first + stride, ... of one sheet (nodes
        base to base + n_nodes - 1): one lane's share of the split path's source loop."""
        acc = vec3()
        for j in range(first, n_nodes, stride):
            acc = acc + pair_velocity(xi - x[base + j], f[base + j], kappa, near_r2)
        return acc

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
        v: wp.array(dtype=vec3),
    ):
        """v = sum over sources, one thread per (padded) target, launched with block_dim = tile."""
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
            v[sheet * n_nodes + slot_node[slot]] = acc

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
            v: wp.array(dtype=vec3),
        ):
            """v = sum over sources; lane l of target i's block sums sources l, l + threads, ..."""
            sheet, i, lane = wp.tid()
            base = sheet * n_nodes
            acc = strided_velocity(x[base + i], x, f, base, n_nodes, lane, wp.block_dim(), kappa, near_r2)
            total = wp.tile_sum(wp.tile(acc, preserve_type=True))
            if lane == 0:
                v[base + i] = wp.tile_extract(total, 0)

        return split_kernel

    return types.SimpleNamespace(
        tile=tile,
        pair_velocity=pair_velocity,
        strided_velocity=strided_velocity,
        pack=pack,
        tiled_velocity=tiled_velocity,
        split_velocity=split_velocity,
    )
