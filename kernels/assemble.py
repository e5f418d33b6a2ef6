"""The one place where the terms' laws become kernels.

A term module (kernels/elastic.py, bending.py, repulsion.py) holds only its law: per-element
or per-pair `@wp.func`s and a `Params` struct of its device data. This module builds every
kernel a force evaluation launches from them, for two kinds of term:

- An `ElementLaw` acts on elements of a fixed number of corner nodes (triangles, hinges).
  `law.forces(x, base, p, sheet, e)` is the force (minus the energy gradient) on each corner of
  element e, the rows of a corners x 3 matrix; `law.energy(x, base, p, sheet, e)` its energy.
  `p.elements[e, c]` is the local node of corner c. `element_kernels` builds `forces` (atomic
  scatter), `corner_forces` (each corner to a slot of its own, for the fixed-order sum of
  kernels/gather.py) and `energy` (per element).
- A `PairLaw` acts between node pairs of one sheet closer than `p.sigma` that are not on each
  other's exclusion list (`p.exclusion_offsets`, `p.exclusion_list`).
  `law.force_over_r(r2, p, sheet)` is -(dE/dr) / r and `law.energy(r2, p, sheet)` the pair
  energy, at squared distance r2. `pair_kernels` builds `forces` (hash-grid candidates, each
  thread gathers its own node's force), `forces_all_pairs` (every node of the sheet, in parts
  written to slots) and `pair_stats` (energy and nearest distance per node).
- `node_forces` composes any set of element laws and at most one pair law into one kernel that
  pulls the whole force on each node with a block of lanes (the CUDA path; it runs on the CPU
  with one thread per block, which is how the CPU tests check it).

Arrays of sheets are flat: node i of sheet b is at b * n_nodes + i.
"""

import dataclasses
import functools
import types
from typing import Any

import warp as wp

from ._types import types_for


@dataclasses.dataclass(frozen=True, eq=False)
class ElementLaw:
    """A term of elements with `corners` nodes each; see the module docstring."""

    name: str
    scalar: type
    corners: int
    Params: type  # a wp.struct with an `elements` field (int32, elements x corners)
    forces: Any  # wp.func (x, base, p, sheet, e) -> matrix (corners x 3): force on each corner
    energy: Any  # wp.func (x, base, p, sheet, e) -> scalar


@dataclasses.dataclass(frozen=True, eq=False)
class PairLaw:
    """A pair term within `p.sigma`; see the module docstring."""

    name: str
    scalar: type
    Params: type  # a wp.struct with exclusion_offsets, exclusion_list (int32) and sigma (scalar)
    force_over_r: Any  # wp.func (r2, p, sheet) -> scalar: -(dE/dr) / r
    energy: Any  # wp.func (r2, p, sheet) -> scalar


@functools.cache
def element_kernels(law: ElementLaw) -> types.SimpleNamespace:
    """The scatter, slot and energy kernels of an element law, and the two functions that
    `node_forces` pulls a corner with."""
    scalar, vec3 = law.scalar, types_for(law.scalar).vec3
    Params, n_corners = law.Params, law.corners
    element_forces, element_energy = law.forces, law.energy

    @wp.kernel(enable_backward=False, module="unique")
    def forces(x: wp.array(dtype=vec3), p: Params, n_nodes: int, f: wp.array(dtype=vec3)):
        """f += the force on each corner of each element (atomic adds)."""
        sheet, e = wp.tid()
        base = sheet * n_nodes
        corner = element_forces(x, base, p, sheet, e)
        for c in range(wp.static(n_corners)):
            wp.atomic_add(f, base + p.elements[e, c], corner[c])

    @wp.kernel(enable_backward=False, module="unique")
    def corner_forces(
        x: wp.array(dtype=vec3), p: Params, n_nodes: int, corners: wp.array(dtype=vec3), slot_base: int, stride: int
    ):
        """The force on corner c of element e of each sheet, at slot sheet * stride + slot_base + corners e + c."""
        sheet, e = wp.tid()
        corner = element_forces(x, sheet * n_nodes, p, sheet, e)
        slot = sheet * stride + slot_base + e * n_corners
        for c in range(wp.static(n_corners)):
            corners[slot + c] = corner[c]

    @wp.kernel(enable_backward=False, module="unique")
    def energy(x: wp.array(dtype=vec3), p: Params, n_nodes: int, energies: wp.array2d(dtype=scalar)):
        """energies[sheet, e] = the energy of element e of each sheet."""
        sheet, e = wp.tid()
        energies[sheet, e] = element_energy(x, sheet * n_nodes, p, sheet, e)

    @wp.func
    def region_size(p: Params) -> int:
        """Slots of the law's corners in one sheet."""
        return p.elements.shape[0] * n_corners

    @wp.func
    def slot_force(x: wp.array(dtype=vec3), base: int, p: Params, sheet: int, slot: int) -> vec3:
        """The force on corner `slot` of the law's region (corners e + c for corner c of element e)."""
        e = slot // n_corners
        return element_forces(x, base, p, sheet, e)[slot - n_corners * e]

    return types.SimpleNamespace(
        forces=forces, corner_forces=corner_forces, energy=energy, region_size=region_size, slot_force=slot_force
    )


@functools.cache
def pair_kernels(law: PairLaw) -> types.SimpleNamespace:
    """The hash-grid, all-pairs and statistics kernels of a pair law, and the strided sum that
    `forces_all_pairs` and `node_forces` share."""
    scalar, vec3 = law.scalar, types_for(law.scalar).vec3
    Params = law.Params
    force_over_r, pair_energy = law.force_over_r, law.energy

    @wp.func
    def is_excluded(j: int, p: Params, i: int) -> bool:
        """True if local node j is on local node i's exclusion list."""
        for m in range(p.exclusion_offsets[i], p.exclusion_offsets[i + 1]):
            if p.exclusion_list[m] == j:
                return True
        return False

    @wp.func
    def strided_pair_forces(
        x: wp.array(dtype=vec3), p: Params, sheet: int, n_nodes: int, base: int, i: int, first: int, stride: int
    ) -> vec3:
        """Force on node i from nodes j = first, first + stride, ... of its sheet (nodes base
        to base + n_nodes - 1), skipping i and its exclusion list."""
        xi = x[base + i]
        acc = vec3()
        for j in range(first, n_nodes, stride):
            d = xi - x[base + j]
            r2 = wp.dot(d, d)
            if j == i or r2 >= p.sigma * p.sigma:
                continue
            if is_excluded(j, p, i):
                continue
            acc = acc + d * force_over_r(r2, p, sheet)
        return acc

    @wp.kernel(enable_backward=False, module="unique")
    def forces(grid: wp.uint64, x: wp.array(dtype=vec3), p: Params, n_nodes: int, f: wp.array(dtype=vec3)):
        """f += the pair force on each node, from the candidates of a hash grid grouped by sheet."""
        sheet, i = wp.tid()
        gi = sheet * n_nodes + i
        xi = x[gi]
        acc = vec3()
        query = wp.hash_grid_query(grid, xi, p.sigma, sheet)
        gj = int(0)  # a dynamic variable: Warp may not mutate a constant in a loop
        while wp.hash_grid_query_next(query, gj):
            j = gj - sheet * n_nodes
            if j == i:
                continue
            d = xi - x[gj]
            r2 = wp.dot(d, d)
            if r2 >= p.sigma * p.sigma:
                continue
            if is_excluded(j, p, i):
                continue
            acc = acc + d * force_over_r(r2, p, sheet)
        f[gi] = f[gi] + acc

    @wp.kernel(enable_backward=False, module="unique")
    def forces_all_pairs(
        x: wp.array(dtype=vec3),
        p: Params,
        n_nodes: int,
        n_parts: int,
        parts: wp.array(dtype=vec3),
        slot_base: int,
        stride: int,
    ):
        """Part q of the force on node i from nodes j = q, q + P, ... of its sheet (P = n_parts:
        enough threads to hide a GPU's memory latency), at slot sheet * stride + slot_base + P i + q,
        for the fixed-order sum of kernels/gather.py."""
        sheet, i, q = wp.tid()
        acc = strided_pair_forces(x, p, sheet, n_nodes, sheet * n_nodes, i, q, n_parts)
        parts[sheet * stride + slot_base + i * n_parts + q] = acc

    @wp.kernel(enable_backward=False, module="unique")
    def pair_stats(
        grid: wp.uint64,
        x: wp.array(dtype=vec3),
        p: Params,
        radius: scalar,
        n_nodes: int,
        node_energy: wp.array(dtype=scalar),
        node_min_distance: wp.array(dtype=scalar),
    ):
        """Half the pair energy of each node, and its nearest non-excluded node within `radius`."""
        sheet, i = wp.tid()
        gi = sheet * n_nodes + i
        xi = x[gi]
        e = scalar(0.0)
        nearest = radius
        query = wp.hash_grid_query(grid, xi, radius, sheet)
        gj = int(0)  # a dynamic variable: Warp may not mutate a constant in a loop
        while wp.hash_grid_query_next(query, gj):
            j = gj - sheet * n_nodes
            if j == i or is_excluded(j, p, i):
                continue
            d = xi - x[gj]
            r2 = wp.dot(d, d)
            nearest = wp.min(nearest, wp.sqrt(r2))
            if r2 < p.sigma * p.sigma:
                e = e + scalar(0.5) * pair_energy(r2, p, sheet)
        node_energy[gi] = e
        node_min_distance[gi] = nearest

    return types.SimpleNamespace(
        strided_pair_forces=strided_pair_forces, forces=forces, forces_all_pairs=forces_all_pairs, pair_stats=pair_stats
    )


# Kernel arguments are fixed in number, so `node_forces` takes its element terms' Params as the
# fields term0, term1, ... of one struct, and reads field t with READERS[t].
@wp.func
def _term0(terms: Any):
    return terms.term0


@wp.func
def _term1(terms: Any):
    return terms.term1


@wp.func
def _term2(terms: Any):
    return terms.term2


@wp.func
def _term3(terms: Any):
    return terms.term3


READERS = (_term0, _term1, _term2, _term3)


def terms_struct(element_laws: tuple, pair_law: PairLaw | None) -> type:
    """The struct of `node_forces`' parameters: term0, term1, ... (the element laws' Params, in
    order) and, with a pair law, `pair`."""
    if len(element_laws) > len(READERS):
        raise ValueError(f"node_forces takes at most {len(READERS)} element terms, not {len(element_laws)}")
    fields = {f"term{t}": law.Params for t, law in enumerate(element_laws)}
    if pair_law is not None:
        fields["pair"] = pair_law.Params
    name = "Terms_" + "_".join([law.name for law in element_laws] + ([pair_law.name] if pair_law else []))
    return wp.struct(type(name, (), {"__annotations__": fields}))


@functools.cache
def node_forces(element_laws: tuple, pair_law: PairLaw | None, threads: int) -> types.SimpleNamespace:
    """The kernel that pulls the whole force on each node, `threads` lanes per node
    (launch_tiled, block_dim = threads), and `Terms`, the struct of its parameters (`terms_struct`).

    Node i's lanes share its incident corners `corners[corner_offsets[i]:corner_offsets[i + 1]]`,
    numbered region by region in the order of `element_laws` (law t's corner c of element e at
    start_t + corners e + c, start_t the sizes of the regions before it) and, with a pair law,
    every node of its sheet. The lanes' sums are reduced with `wp.tile_sum` (a fixed tree: no
    atomics, runs repeat bit for bit). Each element is evaluated once per corner: for small
    batches cheaper than the launches it replaces, for large ones not."""
    scalar = element_laws[0].scalar
    vec3 = types_for(scalar).vec3
    Terms = terms_struct(element_laws, pair_law)
    elements = [element_kernels(law) for law in element_laws]
    region_sizes = [k.region_size for k in elements]
    slot_forces = [k.slot_force for k in elements]
    n_terms = len(element_laws)
    has_pairs = pair_law is not None
    strided_pair_forces = pair_kernels(pair_law).strided_pair_forces if has_pairs else None

    @wp.kernel(enable_backward=False, module="unique", module_options={"block_dim": threads})
    def node_forces_kernel(
        x: wp.array(dtype=vec3),
        terms: Terms,
        corner_offsets: wp.array(dtype=wp.int32),
        corners: wp.array(dtype=wp.int32),
        n_nodes: int,
        f: wp.array(dtype=vec3),
    ):
        """f = the force of every term on every node."""
        sheet, i, lane = wp.tid()
        base = sheet * n_nodes
        first = corner_offsets[i]
        n_corners = corner_offsets[i + 1] - first
        acc = vec3()
        if wp.static(has_pairs):
            acc = wp.static(strided_pair_forces)(x, terms.pair, sheet, n_nodes, base, i, lane, wp.block_dim())
        for item in range(lane, n_corners, wp.block_dim()):
            slot = corners[first + item]
            start = int(0)  # dynamic (see gj)
            for t in range(wp.static(n_terms)):
                size = wp.static(region_sizes[t])(wp.static(READERS[t])(terms))
                if slot >= start and slot < start + size:
                    acc = acc + wp.static(slot_forces[t])(x, base, wp.static(READERS[t])(terms), sheet, slot - start)
                start = start + size
        total = wp.tile_sum(wp.tile(acc, preserve_type=True))
        if lane == 0:
            f[base + i] = wp.tile_extract(total, 0)

    return types.SimpleNamespace(kernel=node_forces_kernel, Terms=Terms)
