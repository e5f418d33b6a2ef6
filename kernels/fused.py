"""Fused kernels for the CUDA RK4 step: fewer, larger launches. A step at n = 20 is bound
by its launches on a GPU (each costs about the same in a graph, whatever its size:
docs/performance.md#launches-in-a-graph), so these compose other modules' `@wp.func`s
into kernels and hold no physics of their own. The whole force on each node in one
launch is `assemble.node_forces`, built from the terms' laws; here are the other two:

- `stokeslet_stage`: the split Stokeslet sum (`stokeslet_tiled.split_velocity`) with the
  background flow and the RK4 stage update in its epilogue: the stage velocity k_s is
  stored and the next stage input (or, at the last stage, the new positions) written.
- `recentre`: each sheet's centroid summed by one block and subtracted, in one launch.

Every kernel also runs on the CPU (one thread per block), which is how the CPU tests
check them against the unfused kernels.
"""

import functools
import types

import warp as wp

from . import flow, stokeslet_tiled
from ._types import types_for

RK4_STAGE_WEIGHTS = (0.5, 0.5, 1.0)  # stage input s + 1 = x + w_s dt k_s


@functools.cache
def build(scalar) -> types.SimpleNamespace:
    t = types_for(scalar)
    vec3, mat33 = t.vec3, t.mat33
    strain_velocity = flow.build(scalar).strain_velocity
    strided_velocity = stokeslet_tiled.build(scalar).strided_velocity

    @functools.cache
    def stokeslet_stage(threads: int):
        """Kernel with `threads` lanes per target (launch_tiled, block_dim = threads)."""

        @wp.kernel(enable_backward=False, module="unique", module_options={"block_dim": threads})
        def stokeslet_stage_kernel(
            xs: wp.array(dtype=vec3),
            f: wp.array(dtype=vec3),
            n_nodes: int,
            kappa: scalar,
            near_r2: scalar,
            gradient: mat33,
            rate: wp.array(dtype=scalar),
            in_plane: int,
            x: wp.array(dtype=vec3),
            k: wp.array2d(dtype=vec3),
            stage: int,
            dt: wp.array(dtype=scalar),
            x_out: wp.array(dtype=vec3),
        ):
            """k[stage] = v(xs) per unit strain, the Stokeslet sum / rate plus L xs (y zeroed with
            in_plane); then x_out = x + w dt k[stage] for stages 0 to 2, and at stage 3
            x_out = x + dt/6 (k0 + 2 k1 + 2 k2 + k3). x_out must not be xs (other blocks
            still read it) but may be x at stage 3."""
            sheet, i, lane = wp.tid()
            base = sheet * n_nodes
            gi = base + i
            xi = xs[gi]
            acc = strided_velocity(xi, xs, f, base, n_nodes, lane, wp.block_dim(), kappa, near_r2)
            total = wp.tile_sum(wp.tile(acc, preserve_type=True))
            if lane == 0:
                v = strain_velocity(wp.tile_extract(total, 0), gradient, rate[sheet], xi)
                if in_plane != 0:
                    v[1] = scalar(0.0)
                k[stage, gi] = v
                if stage < 3:
                    weight = scalar(0.5)
                    if stage == 2:
                        weight = scalar(1.0)
                    x_out[gi] = x[gi] + v * (weight * dt[0])
                else:
                    h = dt[0] / scalar(6.0)
                    x_out[gi] = x[gi] + (k[0, gi] + scalar(2.0) * (k[1, gi] + k[2, gi]) + v) * h

        return stokeslet_stage_kernel

    @functools.cache
    def recentre(threads: int):
        """Kernel with one block of `threads` per sheet (launch_tiled dim = n_sheets)."""

        @wp.kernel(enable_backward=False, module="unique", module_options={"block_dim": threads})
        def recentre_kernel(x: wp.array(dtype=vec3), n_nodes: int, centre: wp.array(dtype=vec3)):
            """Moves each sheet's centroid to the origin; centre = the centroid moved."""
            sheet, lane = wp.tid()
            base = sheet * n_nodes
            acc = vec3()
            for i in range(lane, n_nodes, wp.block_dim()):
                acc = acc + x[base + i]
            c = wp.tile_extract(wp.tile_sum(wp.tile(acc, preserve_type=True)), 0) / scalar(n_nodes)
            for i in range(lane, n_nodes, wp.block_dim()):
                x[base + i] = x[base + i] - c
            if lane == 0:
                centre[sheet] = c

        return recentre_kernel

    return types.SimpleNamespace(stokeslet_stage=stokeslet_stage, recentre=recentre)
