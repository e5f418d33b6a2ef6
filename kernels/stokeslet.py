"""Hydrodynamics: the all-pairs regularized Stokeslet sum v_i = sum_j G_k(x_i - x_j) f_j
(eta = 1; the pair formula G_k is `stokeslet_pair.py`). The sums return only this sum:
the background flow and the in-plane constraint are added after it (`flow.py`).

For k r > `far_cut` the pair is evaluated as the plain Stokeslet: erf = 1 and the
exponential term is below round-off there (far_cut = 6 in float64, 4.5 in float32),
which skips erf and exp for most pairs. Kernels take the cut as near_r2 = (far_cut / k)^2
(`stokeslet_pair.near_radius`); a huge far_cut gives the plain kernel. Needed by every scene.

`build(scalar)` holds the plain kernels (one thread per target, any device).
`build_blocked(scalar)` holds the CPU fast path, the same sum reorganised for SIMD:

- the nodes of a sheet are grouped into blocks of `lanes` spatially close nodes
  (the grouping is launch data: any permutation gives the same sum), stored as
  one lane vector per coordinate, so LLVM's SLP vectoriser turns each pair
  operation into one AVX instruction over the lanes of a target block;
- `far_blocks` sums the plain Stokeslet over every source, branch-free: pairs
  closer than far_cut / kappa (and the self pair) are masked to zero;
- `near_blocks` adds the full regularized kernel for exactly those masked pairs,
  visiting only source blocks whose bounding sphere comes within far_cut / kappa
  of the target block's, and writes the sum of every real node.
Each target's sum is computed by one launch thread whatever the split of target
blocks over CPU threads, so any thread count gives bit-identical results.
`far_pairs` / `near_pairs` / `sum_parts` are the symmetric variant: each pair of
blocks once (G(d) = G(-d)), the second block's lanes rotated through the first's,
rows of the pair triangle grouped into parts that sum into their own buffers,
added in a fixed order at the end (see warpsheet/core/stokeslet_sum.py).

The near pairs call the shared `stokeslet_pair` functions. The far lanes keep their own
plain-Stokeslet arithmetic on lane vectors: per-lane `stokeslet_coefficients` calls
measured 3-6% slower, and round differently (these paths' bits are kept).
"""

import functools
import types

import warp as wp

from . import stokeslet_pair
from ._types import types_for
from .stokeslet_pair import INV_8PI, INV_8PI_SQ64

FAR_CUT = {wp.float64: 6.0, wp.float32: 4.5}
NO_CUT = 1.0e30
# Lanes per target block: one AVX-512 register of float64, or two AVX2 ones; float32 twice as many.
BLOCK_LANES = {wp.float64: 8, wp.float32: 8}
# Host SIMD features with LLVM's default SLP-vectoriser depth (Warp's default CPU flags cap
# that depth at 4, which leaves the lane arithmetic of the blocked kernels scalar and slower:
# docs/performance.md#cpu-the-stokeslet-sum), and 512-bit vectors preferred: the symmetric
# kernel rotates lanes, one permute per vector when a block fills one AVX-512 register.
PAIRS_CPU_FLAGS = "-march=native -mprefer-vector-width=512"


@functools.cache
def build(scalar) -> types.SimpleNamespace:
    vec3 = types_for(scalar).vec3
    pair_velocity = stokeslet_pair.build(scalar).pair_velocity

    @wp.kernel(enable_backward=False, module="unique")
    def node_velocity(
        x: wp.array(dtype=vec3),
        f: wp.array(dtype=vec3),
        n_nodes: int,
        target_start: int,
        kappa: scalar,
        near_r2: scalar,
        v: wp.array(dtype=vec3),
    ):
        """v_i = sum_j G_k(x_i - x_j) f_j at nodes target_start + t of each sheet."""
        sheet, t = wp.tid()
        base = sheet * n_nodes
        gi = base + target_start + t
        xi = x[gi]
        acc = vec3()
        for j in range(n_nodes):
            acc = acc + pair_velocity(xi - x[base + j], f[base + j], kappa, near_r2)
        v[gi] = acc

    @wp.kernel(enable_backward=False, module="unique")
    def target_velocity(
        targets: wp.array(dtype=vec3),
        n_targets: int,
        x: wp.array(dtype=vec3),
        f: wp.array(dtype=vec3),
        n_nodes: int,
        kappa: scalar,
        near_r2: scalar,
        v: wp.array(dtype=vec3),
    ):
        """The same sum at arbitrary target points of each sheet."""
        sheet, t = wp.tid()
        base = sheet * n_nodes
        xt = targets[sheet * n_targets + t]
        acc = vec3()
        for j in range(n_nodes):
            acc = acc + pair_velocity(xt - x[base + j], f[base + j], kappa, near_r2)
        v[sheet * n_targets + t] = acc

    return types.SimpleNamespace(
        node_velocity=node_velocity,
        target_velocity=target_velocity,
        far_cut=FAR_CUT[scalar],
    )


# -- CPU SIMD blocks ---------------------------------------------------------------------


@functools.cache
def block_types(scalar) -> types.SimpleNamespace:
    """Types of the blocked kernels: lanes per block, its lane vector, a bounding sphere."""
    lanes = BLOCK_LANES[scalar]
    return types.SimpleNamespace(
        scalar=scalar,
        vec3=types_for(scalar).vec3,
        lanes=lanes,
        lane_vec=wp.types.vector(lanes, scalar),
        sphere_t=wp.types.vector(4, scalar),  # centre, radius
    )


@functools.cache
def build_blocked(scalar) -> types.SimpleNamespace:
    """CPU SIMD kernels of the Stokeslet sum over blocks of `lanes` nodes (see the module docstring)."""
    bt = block_types(scalar)
    return types.SimpleNamespace(
        lanes=bt.lanes,
        lane_vec=bt.lane_vec,
        sphere_t=bt.sphere_t,
        pack_blocks=pack_blocks_kernel(scalar),
        far_blocks=far_blocks_kernel(scalar),
        near_blocks=near_blocks_kernel(scalar),
        far_pairs=far_pairs_kernel(scalar),
        near_pairs=near_pairs_kernel(scalar),
        sum_parts=sum_parts_kernel(scalar),
        far_cut=FAR_CUT[scalar],
    )


# Every blocked and symmetric kernel compiles with the symmetric kernels' flags: Warp builds a
# precompiled header per compiler-flag set (most of the first module's compile time), so one set
# for the SIMD modules saves one (docs/performance.md#cold-start-compiling-the-kernels). The wider
# vector preference does not change results (no fast math: the same IEEE operations,
# vectorised or not).
BLOCKED_OPTIONS = {"enable_backward": False, "cpu_compiler_flags": PAIRS_CPU_FLAGS}
PAIRS_OPTIONS = {"enable_backward": False, "cpu_compiler_flags": PAIRS_CPU_FLAGS}
# The symmetric kernels' lane loops stay loops (wp.static ones still unroll): Warp's unrolling
# of them made far more C++, several times slower to compile, for the same bits and the same
# speed (docs/performance.md#cold-start-compiling-the-kernels).
ROLLED = {"max_unroll": 1}


@functools.cache
def pack_blocks_kernel(scalar):
    bt = block_types(scalar)
    vec3, lane_vec, sphere_t, lanes = bt.vec3, bt.lane_vec, bt.sphere_t, bt.lanes
    inv_lanes = 1.0 / lanes

    @wp.kernel(module="unique", module_options=BLOCKED_OPTIONS)
    def pack_blocks(
        x: wp.array(dtype=vec3),
        f: wp.array(dtype=vec3),
        slot_node: wp.array(dtype=wp.int32),
        n_nodes: int,
        n_blocks: int,
        xb: wp.array2d(dtype=lane_vec),
        fb: wp.array2d(dtype=lane_vec),
        sphere: wp.array(dtype=sphere_t),
    ):
        """Gather positions and forces into lane vectors (xb[c, block]) and the block's bounding sphere.
        Slots past n_nodes pad the last block: a copy of a real node's position with zero force."""
        sheet, block = wp.tid()
        base = sheet * n_nodes
        px = lane_vec()
        py = lane_vec()
        pz = lane_vec()
        qx = lane_vec()
        qy = lane_vec()
        qz = lane_vec()
        for lane in range(wp.static(lanes)):
            slot = block * lanes + lane
            node = base + slot_node[slot]
            p = x[node]
            px[lane] = p[0]
            py[lane] = p[1]
            pz[lane] = p[2]
            if slot < n_nodes:
                q = f[node]
                qx[lane] = q[0]
                qy[lane] = q[1]
                qz[lane] = q[2]
        k = sheet * n_blocks + block
        xb[0, k] = px
        xb[1, k] = py
        xb[2, k] = pz
        fb[0, k] = qx
        fb[1, k] = qy
        fb[2, k] = qz
        mean = lane_vec(scalar(inv_lanes))
        cx = wp.dot(px, mean)
        cy = wp.dot(py, mean)
        cz = wp.dot(pz, mean)
        ex = px - lane_vec(cx)
        ey = py - lane_vec(cy)
        ez = pz - lane_vec(cz)
        radius = wp.sqrt(wp.max(wp.cw_mul(ex, ex) + wp.cw_mul(ey, ey) + wp.cw_mul(ez, ez)))
        # Pad by a relative epsilon so that rounding in the sphere test can never drop a near pair.
        sphere[k] = sphere_t(cx, cy, cz, radius * scalar(1.0 + 1.0e-6))

    return pack_blocks


@functools.cache
def far_lane_funcs(scalar) -> types.SimpleNamespace:
    """Lane-vector helpers of the far kernels: the masked plain-Stokeslet coefficient 1/(8 pi r)
    and the lane rotation of the symmetric variant."""
    bt = block_types(scalar)
    lane_vec, lanes = bt.lane_vec, bt.lanes

    @wp.func
    def far_inv_8pi_r(r2: lane_vec, near_r2: scalar) -> lane_vec:
        """1/(8 pi r) per lane, zero for the near pairs (r^2 < near_r2, the self pair included)."""
        c1 = lane_vec()
        for lane in range(wp.static(lanes)):
            c1[lane] = wp.where(r2[lane] < near_r2, scalar(0.0), scalar(INV_8PI) / wp.sqrt(r2[lane]))
        return c1

    @wp.func
    def rotate(v: lane_vec) -> lane_vec:
        """Lanes shifted by one (lane l takes lane l + 1): one permute instruction."""
        out = lane_vec()
        for lane in range(wp.static(lanes)):
            out[lane] = v[(lane + 1) % lanes]
        return out

    return types.SimpleNamespace(far_inv_8pi_r=far_inv_8pi_r, rotate=rotate)


@functools.cache
def far_blocks_kernel(scalar):
    bt = block_types(scalar)
    lane_vec, lanes = bt.lane_vec, bt.lanes
    far_inv_8pi_r = far_lane_funcs(scalar).far_inv_8pi_r

    @wp.kernel(module="unique", module_options=BLOCKED_OPTIONS)
    def far_blocks(
        xb: wp.array2d(dtype=lane_vec),
        fb: wp.array2d(dtype=lane_vec),
        n_blocks: int,
        block_start: int,
        near_r2: scalar,
        vb: wp.array2d(dtype=lane_vec),
    ):
        """Plain Stokeslet from every source onto the lanes of one target block, one
        SIMD operation per source; pairs with r^2 < near_r2 contribute zero here."""
        sheet, i = wp.tid()
        first = sheet * n_blocks
        ki = first + block_start + i
        tx = xb[0, ki]
        ty = xb[1, ki]
        tz = xb[2, ki]
        ax = lane_vec()
        ay = lane_vec()
        az = lane_vec()
        for jb in range(n_blocks):
            kj = first + jb
            sx = xb[0, kj]
            sy = xb[1, kj]
            sz = xb[2, kj]
            gx = fb[0, kj]
            gy = fb[1, kj]
            gz = fb[2, kj]
            for jl in range(lanes):
                dx = tx - lane_vec(sx[jl])
                dy = ty - lane_vec(sy[jl])
                dz = tz - lane_vec(sz[jl])
                c1 = far_inv_8pi_r(wp.cw_mul(dx, dx) + wp.cw_mul(dy, dy) + wp.cw_mul(dz, dz), near_r2)
                proj = dx * gx[jl] + dy * gy[jl] + dz * gz[jl]
                c2 = wp.cw_mul(wp.cw_mul(c1, c1), wp.cw_mul(c1, proj)) * scalar(INV_8PI_SQ64)  # (d . f) / (8 pi r^3)
                ax = ax + c1 * gx[jl] + wp.cw_mul(c2, dx)
                ay = ay + c1 * gy[jl] + wp.cw_mul(c2, dy)
                az = az + c1 * gz[jl] + wp.cw_mul(c2, dz)
        vb[0, ki] = ax
        vb[1, ki] = ay
        vb[2, ki] = az

    return far_blocks


@functools.cache
def near_blocks_kernel(scalar):
    bt = block_types(scalar)
    vec3, lane_vec, sphere_t, lanes = bt.vec3, bt.lane_vec, bt.sphere_t, bt.lanes
    regularized_terms = stokeslet_pair.build(scalar).regularized_terms

    @wp.kernel(module="unique", module_options=BLOCKED_OPTIONS)
    def near_blocks(
        xb: wp.array2d(dtype=lane_vec),
        fb: wp.array2d(dtype=lane_vec),
        sphere: wp.array(dtype=sphere_t),
        slot_node: wp.array(dtype=wp.int32),
        n_nodes: int,
        n_blocks: int,
        block_start: int,
        kappa: scalar,
        r_cut: scalar,
        vb: wp.array2d(dtype=lane_vec),
        v: wp.array(dtype=vec3),
    ):
        """Add the pairs far_blocks masked (r < r_cut: full regularized kernel, self term at r = 0)
        to its sums, then write the sum of every real node of the block to v."""
        sheet, i = wp.tid()
        first = sheet * n_blocks
        ki = first + block_start + i
        tx = xb[0, ki]
        ty = xb[1, ki]
        tz = xb[2, ki]
        ax = vb[0, ki]
        ay = vb[1, ki]
        az = vb[2, ki]
        near_r2 = r_cut * r_cut
        si = sphere[ki]
        reach_i = si[3] + r_cut
        for jb in range(n_blocks):
            kj = first + jb
            sj = sphere[kj]
            cx = si[0] - sj[0]
            cy = si[1] - sj[1]
            cz = si[2] - sj[2]
            reach = reach_i + sj[3]
            if cx * cx + cy * cy + cz * cz <= reach * reach:
                sx = xb[0, kj]
                sy = xb[1, kj]
                sz = xb[2, kj]
                gx = fb[0, kj]
                gy = fb[1, kj]
                gz = fb[2, kj]
                # Run-time loops: unrolling these 64 near-pair branches only bloats the compile.
                for jl in range(lanes):
                    for lane in range(lanes):
                        dx = tx[lane] - sx[jl]
                        dy = ty[lane] - sy[jl]
                        dz = tz[lane] - sz[jl]
                        r2 = dx * dx + dy * dy + dz * dz
                        if r2 < near_r2:
                            # (a + b, a - b, 1/r): this path has always formed (a - b)(d . f)/r/r in this order.
                            g = regularized_terms(r2, kappa)
                            c2 = g[1] * (dx * gx[jl] + dy * gy[jl] + dz * gz[jl]) * g[2] * g[2]
                            ax[lane] += g[0] * gx[jl] + c2 * dx
                            ay[lane] += g[0] * gy[jl] + c2 * dy
                            az[lane] += g[0] * gz[jl] + c2 * dz
        base = sheet * n_nodes
        for lane in range(wp.static(lanes)):
            slot = (block_start + i) * lanes + lane
            if slot < n_nodes:
                v[base + slot_node[slot]] = vec3(ax[lane], ay[lane], az[lane])

    return near_blocks


# -- symmetric variant: each pair of blocks once, G(d) = G(-d) -----------------------------


@functools.cache
def far_pairs_kernel(scalar):
    bt = block_types(scalar)
    lane_vec, lanes = bt.lane_vec, bt.lanes
    lane_funcs = far_lane_funcs(scalar)
    far_inv_8pi_r, rotate = lane_funcs.far_inv_8pi_r, lane_funcs.rotate

    @wp.kernel(module="unique", module_options=PAIRS_OPTIONS | ROLLED)
    def far_pairs(
        xb: wp.array2d(dtype=lane_vec),
        fb: wp.array2d(dtype=lane_vec),
        rows: wp.array(dtype=wp.int32),
        n_blocks: int,
        near_r2: scalar,
        part: int,
        acc: wp.array2d(dtype=lane_vec),
    ):
        """Far pairs of block row I with every block J >= I, each unordered pair once: the
        same coefficients give both I's velocity and J's (G is even). J's lanes are rotated
        through I's, so every operation stays a SIMD one. Sums go to this part's buffer
        acc[3 part + c, block]; pairs with r^2 < near_r2 contribute zero here."""
        sheet, r = wp.tid()
        first = sheet * n_blocks
        row = rows[r]
        ki = first + row
        tx = xb[0, ki]
        ty = xb[1, ki]
        tz = xb[2, ki]
        hx = fb[0, ki]
        hy = fb[1, ki]
        hz = fb[2, ki]
        ax = lane_vec()
        ay = lane_vec()
        az = lane_vec()
        for jl in range(lanes):  # the diagonal block: all ordered pairs, onto I only
            dx = tx - lane_vec(tx[jl])
            dy = ty - lane_vec(ty[jl])
            dz = tz - lane_vec(tz[jl])
            c1 = far_inv_8pi_r(wp.cw_mul(dx, dx) + wp.cw_mul(dy, dy) + wp.cw_mul(dz, dz), near_r2)
            proj = dx * hx[jl] + dy * hy[jl] + dz * hz[jl]
            c2 = wp.cw_mul(wp.cw_mul(c1, c1), wp.cw_mul(c1, proj)) * scalar(INV_8PI_SQ64)
            ax = ax + c1 * hx[jl] + wp.cw_mul(c2, dx)
            ay = ay + c1 * hy[jl] + wp.cw_mul(c2, dy)
            az = az + c1 * hz[jl] + wp.cw_mul(c2, dz)
        c = 3 * part
        for jb in range(row + 1, n_blocks):
            kj = first + jb
            sx = xb[0, kj]
            sy = xb[1, kj]
            sz = xb[2, kj]
            gx = fb[0, kj]
            gy = fb[1, kj]
            gz = fb[2, kj]
            bx = lane_vec()
            by = lane_vec()
            bz = lane_vec()
            for _step in range(lanes):
                dx = tx - sx
                dy = ty - sy
                dz = tz - sz
                c1 = far_inv_8pi_r(wp.cw_mul(dx, dx) + wp.cw_mul(dy, dy) + wp.cw_mul(dz, dz), near_r2)
                c3 = wp.cw_mul(wp.cw_mul(c1, c1), c1) * scalar(INV_8PI_SQ64)  # 1 / (8 pi r^3)
                qj = wp.cw_mul(c3, wp.cw_mul(dx, gx) + wp.cw_mul(dy, gy) + wp.cw_mul(dz, gz))
                qi = wp.cw_mul(c3, wp.cw_mul(dx, hx) + wp.cw_mul(dy, hy) + wp.cw_mul(dz, hz))
                ax = ax + wp.cw_mul(c1, gx) + wp.cw_mul(qj, dx)
                ay = ay + wp.cw_mul(c1, gy) + wp.cw_mul(qj, dy)
                az = az + wp.cw_mul(c1, gz) + wp.cw_mul(qj, dz)
                bx = bx + wp.cw_mul(c1, hx) + wp.cw_mul(qi, dx)
                by = by + wp.cw_mul(c1, hy) + wp.cw_mul(qi, dy)
                bz = bz + wp.cw_mul(c1, hz) + wp.cw_mul(qi, dz)
                # After `lanes` rotations J's data (and its sums) are back in their own lanes.
                sx = rotate(sx)
                sy = rotate(sy)
                sz = rotate(sz)
                gx = rotate(gx)
                gy = rotate(gy)
                gz = rotate(gz)
                bx = rotate(bx)
                by = rotate(by)
                bz = rotate(bz)
            acc[c, kj] = acc[c, kj] + bx
            acc[c + 1, kj] = acc[c + 1, kj] + by
            acc[c + 2, kj] = acc[c + 2, kj] + bz
        acc[c, ki] = acc[c, ki] + ax
        acc[c + 1, ki] = acc[c + 1, ki] + ay
        acc[c + 2, ki] = acc[c + 2, ki] + az

    return far_pairs


@functools.cache
def near_pairs_kernel(scalar):
    bt = block_types(scalar)
    lane_vec, sphere_t, lanes = bt.lane_vec, bt.sphere_t, bt.lanes
    regularized_coefficients = stokeslet_pair.build(scalar).regularized_coefficients

    @wp.kernel(module="unique", module_options=BLOCKED_OPTIONS | ROLLED)
    def near_pairs(
        xb: wp.array2d(dtype=lane_vec),
        fb: wp.array2d(dtype=lane_vec),
        sphere: wp.array(dtype=sphere_t),
        rows: wp.array(dtype=wp.int32),
        n_blocks: int,
        kappa: scalar,
        r_cut: scalar,
        part: int,
        acc: wp.array2d(dtype=lane_vec),
    ):
        """The pairs far_pairs masked, full regularized kernel, each unordered pair once (both
        ends), visiting only blocks J >= I whose bounding sphere comes within r_cut of I's."""
        sheet, r = wp.tid()
        first = sheet * n_blocks
        row = rows[r]
        ki = first + row
        tx = xb[0, ki]
        ty = xb[1, ki]
        tz = xb[2, ki]
        hx = fb[0, ki]
        hy = fb[1, ki]
        hz = fb[2, ki]
        ax = lane_vec()
        ay = lane_vec()
        az = lane_vec()
        near_r2 = r_cut * r_cut
        si = sphere[ki]
        reach_i = si[3] + r_cut
        c = 3 * part
        for lane in range(lanes):  # the diagonal block, all ordered pairs onto I
            for jl in range(lanes):
                dx = tx[lane] - tx[jl]
                dy = ty[lane] - ty[jl]
                dz = tz[lane] - tz[jl]
                r2 = dx * dx + dy * dy + dz * dz
                if r2 < near_r2:
                    g = regularized_coefficients(r2, kappa)
                    q = g[1] * (dx * hx[jl] + dy * hy[jl] + dz * hz[jl])
                    ax[lane] += g[0] * hx[jl] + q * dx
                    ay[lane] += g[0] * hy[jl] + q * dy
                    az[lane] += g[0] * hz[jl] + q * dz
        for jb in range(row + 1, n_blocks):
            kj = first + jb
            sj = sphere[kj]
            cx = si[0] - sj[0]
            cy = si[1] - sj[1]
            cz = si[2] - sj[2]
            reach = reach_i + sj[3]
            if cx * cx + cy * cy + cz * cz <= reach * reach:
                sx = xb[0, kj]
                sy = xb[1, kj]
                sz = xb[2, kj]
                gx = fb[0, kj]
                gy = fb[1, kj]
                gz = fb[2, kj]
                bx = acc[c, kj]
                by = acc[c + 1, kj]
                bz = acc[c + 2, kj]
                touched = int(0)  # a dynamic variable: set inside the loop
                for jl in range(lanes):
                    for lane in range(lanes):
                        # Same operations, same order as far_pairs' mask: a pair is in exactly one of the two.
                        dx = tx[lane] - sx[jl]
                        dy = ty[lane] - sy[jl]
                        dz = tz[lane] - sz[jl]
                        r2 = dx * dx + dy * dy + dz * dz
                        if r2 < near_r2:
                            g = regularized_coefficients(r2, kappa)
                            qj = g[1] * (dx * gx[jl] + dy * gy[jl] + dz * gz[jl])
                            qi = g[1] * (dx * hx[lane] + dy * hy[lane] + dz * hz[lane])
                            ax[lane] += g[0] * gx[jl] + qj * dx
                            ay[lane] += g[0] * gy[jl] + qj * dy
                            az[lane] += g[0] * gz[jl] + qj * dz
                            bx[jl] += g[0] * hx[lane] + qi * dx
                            by[jl] += g[0] * hy[lane] + qi * dy
                            bz[jl] += g[0] * hz[lane] + qi * dz
                            touched = 1
                if touched != 0:
                    acc[c, kj] = bx
                    acc[c + 1, kj] = by
                    acc[c + 2, kj] = bz
        acc[c, ki] = acc[c, ki] + ax
        acc[c + 1, ki] = acc[c + 1, ki] + ay
        acc[c + 2, ki] = acc[c + 2, ki] + az

    return near_pairs


@functools.cache
def sum_parts_kernel(scalar):
    bt = block_types(scalar)
    vec3, lane_vec, lanes = bt.vec3, bt.lane_vec, bt.lanes

    @wp.kernel(module="unique", module_options=BLOCKED_OPTIONS)
    def sum_parts(
        acc: wp.array2d(dtype=lane_vec),
        slot_node: wp.array(dtype=wp.int32),
        n_nodes: int,
        n_blocks: int,
        n_parts: int,
        v: wp.array(dtype=vec3),
    ):
        """v = the parts' sums, added in part order (deterministic), at every real node."""
        sheet, block = wp.tid()
        k = sheet * n_blocks + block
        sx = acc[0, k]
        sy = acc[1, k]
        sz = acc[2, k]
        for p in range(1, n_parts):
            sx = sx + acc[3 * p, k]
            sy = sy + acc[3 * p + 1, k]
            sz = sz + acc[3 * p + 2, k]
        for lane in range(lanes):
            slot = block * lanes + lane
            if slot < n_nodes:
                v[sheet * n_nodes + slot_node[slot]] = vec3(sx[lane], sy[lane], sz[lane])

    return sum_parts
