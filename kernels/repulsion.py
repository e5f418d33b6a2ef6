"""Self-repulsion: truncated Lennard-Jones between nodes that are not mesh neighbours.

E = 4 phi0 ((s/r)^12 - (s/r)^6) for r < s, else 0, summed over node pairs more
than `rings` edges apart in the reference mesh (the exclusion lists are built
once, by the driver). Candidate pairs come from a Warp hash grid (grouped by
sheet), so the cost is O(N); `forces_all_pairs` tries every node of the sheet instead, in
parts that kernels/gather.py adds up: on a GPU, for small sheets, far cheaper than the grid. Each thread
gathers the force on its own node: no atomics, deterministic on every device. Needed by flexible sheets with phi0 > 0.
"""

import functools
import types

import warp as wp

from ._types import types_for


@functools.cache
def build(scalar) -> types.SimpleNamespace:
    t = types_for(scalar)
    vec3 = t.vec3

    @wp.func
    def is_excluded(j: int, offsets: wp.array(dtype=wp.int32), excluded: wp.array(dtype=wp.int32), i: int) -> bool:
        """True if local node j is on local node i's exclusion list."""
        for m in range(offsets[i], offsets[i + 1]):
            if excluded[m] == j:
                return True
        return False

    @wp.func
    def lj_pair_force_over_r(r2: scalar, sigma: scalar, phi0: scalar) -> scalar:
        """-(dE/dr) / r of the truncated Lennard-Jones pair."""
        s2 = sigma * sigma / r2
        s6 = s2 * s2 * s2
        return scalar(24.0) * phi0 * (scalar(2.0) * s6 * s6 - s6) / r2

    @wp.func
    def strided_pair_forces(
        x: wp.array(dtype=vec3),
        offsets: wp.array(dtype=wp.int32),
        excluded: wp.array(dtype=wp.int32),
        sigma: scalar,
        phi0: scalar,
        n_nodes: int,
        base: int,
        i: int,
        first: int,
        stride: int,
    ) -> vec3:
        """Force on node i from nodes j = first, first + stride, ... of its sheet (nodes base
        to base + n_nodes - 1), skipping i and its exclusion list."""
        xi = x[base + i]
        acc = vec3()
        for j in range(first, n_nodes, stride):
            d = xi - x[base + j]
            r2 = wp.dot(d, d)
            if j == i or r2 >= sigma * sigma:
                continue
            if is_excluded(j, offsets, excluded, i):
                continue
            acc = acc + d * lj_pair_force_over_r(r2, sigma, phi0)
        return acc

    @wp.kernel(enable_backward=False, module="unique")
    def forces(
        grid: wp.uint64,
        x: wp.array(dtype=vec3),
        offsets: wp.array(dtype=wp.int32),
        excluded: wp.array(dtype=wp.int32),
        sigma: scalar,
        phi0: wp.array(dtype=scalar),
        n_nodes: int,
        f: wp.array(dtype=vec3),
    ):
        sheet, i = wp.tid()
        gi = sheet * n_nodes + i
        xi = x[gi]
        acc = vec3()
        query = wp.hash_grid_query(grid, xi, sigma, sheet)
        gj = int(0)
        while wp.hash_grid_query_next(query, gj):
            j = gj - sheet * n_nodes
            if j == i:
                continue
            d = xi - x[gj]
            r2 = wp.dot(d, d)
            if r2 >= sigma * sigma:
                continue
            if is_excluded(j, offsets, excluded, i):
                continue
            acc = acc + d * lj_pair_force_over_r(r2, sigma, phi0[sheet])
        f[gi] = f[gi] + acc

    @wp.kernel(enable_backward=False, module="unique")
    def forces_all_pairs(
        x: wp.array(dtype=vec3),
        offsets: wp.array(dtype=wp.int32),
        excluded: wp.array(dtype=wp.int32),
        sigma: scalar,
        phi0: wp.array(dtype=scalar),
        n_nodes: int,
        n_parts: int,
        parts: wp.array(dtype=vec3),
        slot_base: int,
        stride: int,
    ):
        """Part p of the force on node i from nodes j = p, p + P, ... of its sheet (P = n_parts:
        enough threads to hide a GPU's memory latency), at slot sheet * stride + slot_base + P i + p,
        for the fixed-order sum of kernels/gather.py."""
        sheet, i, p = wp.tid()
        acc = strided_pair_forces(x, offsets, excluded, sigma, phi0[sheet], n_nodes, sheet * n_nodes, i, p, n_parts)
        parts[sheet * stride + slot_base + i * n_parts + p] = acc

    @wp.kernel(enable_backward=False, module="unique")
    def pair_stats(
        grid: wp.uint64,
        x: wp.array(dtype=vec3),
        offsets: wp.array(dtype=wp.int32),
        excluded: wp.array(dtype=wp.int32),
        sigma: scalar,
        radius: scalar,
        phi0: wp.array(dtype=scalar),
        n_nodes: int,
        node_energy: wp.array(dtype=scalar),
        node_min_distance: wp.array(dtype=scalar),
    ):
        """Half the pair energy of each node, and its nearest non-neighbour within `radius`."""
        sheet, i = wp.tid()
        gi = sheet * n_nodes + i
        xi = x[gi]
        e = scalar(0.0)
        nearest = radius
        query = wp.hash_grid_query(grid, xi, radius, sheet)
        gj = int(0)
        while wp.hash_grid_query_next(query, gj):
            j = gj - sheet * n_nodes
            if j == i or is_excluded(j, offsets, excluded, i):
                continue
            d = xi - x[gj]
            r = wp.length(d)
            nearest = wp.min(nearest, r)
            if r < sigma:
                s6 = wp.pow(sigma / r, scalar(6.0))
                e = e + scalar(2.0) * phi0[sheet] * (s6 * s6 - s6)
        node_energy[gi] = e
        node_min_distance[gi] = nearest

    return types.SimpleNamespace(strided_pair_forces=strided_pair_forces, forces=forces,
                                 forces_all_pairs=forces_all_pairs, pair_stats=pair_stats)
