"""Fused kernels for the CUDA RK4 step: fewer, larger launches. A step at n = 20 is bound
by its launches on a GPU (about 3 us each in a graph, whatever their size), so these
compose the terms' own `@wp.func`s into three kernels and hold no physics of their own:

- `node_forces`: the whole force on each node, pulled by a block of threads per node:
  its triangle corners (`elastic.corner_gradients`), hinge corners
  (`bending.hinge_gradients`) and repulsion pairs over every node of its sheet
  (`repulsion.lj_pair_force_over_r`), dealt round the lanes and reduced with
  `wp.tile_sum` (a fixed tree: no atomics, runs repeat bit for bit). Each triangle is
  evaluated once per corner and each hinge once per node: for small batches cheaper than
  the launches it replaces (per-term kernels, slot sum), for large ones not
  (core/model.PULL_MAX_TARGETS).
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

from . import bending, elastic, flow, repulsion, stokeslet_tiled
from ._types import types_for

RK4_STAGE_WEIGHTS = (0.5, 0.5, 1.0)  # stage input s + 1 = x + w_s dt k_s


@functools.cache
def build(scalar) -> types.SimpleNamespace:
    t = types_for(scalar)
    vec3, mat22, mat33 = t.vec3, t.mat22, t.mat33
    corner_gradients = elastic.build(scalar).corner_gradients
    hinge_gradients = bending.build(scalar).hinge_gradients
    rep = repulsion.build(scalar)
    strain_velocity = flow.build(scalar).strain_velocity
    strided_velocity = stokeslet_tiled.build(scalar).strided_velocity

    @functools.cache
    def node_forces(has_bending: bool, has_repulsion: bool, threads: int):
        """Kernel for one set of terms, `threads` lanes per node (launch_tiled, block_dim = threads).

        Node i's lanes share its incident corners `corners[corner_offsets[i]:corner_offsets[i + 1]]`
        (3 t + c for corner c of triangle t; 3 n_triangles + 4 h + c for corner c of hinge h)
        and, with repulsion, every node of its sheet (`repulsion.strided_pair_forces`)."""

        @wp.kernel(enable_backward=False, module="unique", module_options={"block_dim": threads})
        def node_forces_kernel(
            x: wp.array(dtype=vec3),
            triangles: wp.array2d(dtype=wp.int32),
            dm_inv: wp.array(dtype=mat22),
            area0: wp.array(dtype=scalar),
            yeoh_c: wp.array(dtype=scalar),
            hinges: wp.array2d(dtype=wp.int32),
            k_b: wp.array(dtype=scalar),
            exclusion_offsets: wp.array(dtype=wp.int32),
            exclusion_list: wp.array(dtype=wp.int32),
            sigma: scalar,
            phi0: wp.array(dtype=scalar),
            corner_offsets: wp.array(dtype=wp.int32),
            corners: wp.array(dtype=wp.int32),
            n_nodes: int,
            f: wp.array(dtype=vec3),
        ):
            """f = the elastic (+ bending, + repulsion) force on every node."""
            sheet, i, lane = wp.tid()
            base = sheet * n_nodes
            first = corner_offsets[i]
            n_corners = corner_offsets[i + 1] - first
            triangle_slots = triangles.shape[0] * 3
            acc = vec3()
            if wp.static(has_repulsion):
                acc = rep.strided_pair_forces(x, exclusion_offsets, exclusion_list, sigma, phi0[sheet], n_nodes, base, i,
                                              lane, wp.block_dim())
            for item in range(lane, n_corners, wp.block_dim()):
                slot = corners[first + item]
                if slot < triangle_slots:
                    tri = slot // 3
                    c = slot - 3 * tri
                    g1, g2 = corner_gradients(x[base + triangles[tri, 0]], x[base + triangles[tri, 1]],
                                              x[base + triangles[tri, 2]], dm_inv[tri], area0[tri], yeoh_c[sheet])
                    if c == 0:
                        acc = acc + (g1 + g2)
                    elif c == 1:
                        acc = acc - g1
                    else:
                        acc = acc - g2
                elif wp.static(has_bending):
                    h = (slot - triangle_slots) // 4
                    c = slot - triangle_slots - 4 * h
                    gi, gj, gk, gl = hinge_gradients(x[base + hinges[h, 0]], x[base + hinges[h, 1]],
                                                     x[base + hinges[h, 2]], x[base + hinges[h, 3]])
                    g = gl
                    if c == 0:
                        g = gi
                    elif c == 1:
                        g = gj
                    elif c == 2:
                        g = gk
                    acc = acc + k_b[sheet] * g
            total = wp.tile_sum(wp.tile(acc, preserve_type=True))
            if lane == 0:
                f[base + i] = wp.tile_extract(total, 0)

        return node_forces_kernel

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

    return types.SimpleNamespace(node_forces=node_forces, stokeslet_stage=stokeslet_stage, recentre=recentre)
