"""The force terms of a model, one `Term` each: its law's kernels, its device arrays and
launch arguments, its energy.

`TERMS` registers every term: a name and a function that builds it for a batch of scenes, or
says why the scenes do not need it. A `Model` (core/model.py) is the list of the terms its
scenes need, in this order (the order their forces are added in). Two kinds of term, as in
kernels/assemble.py: `ElementTerm` (a law on mesh elements: triangles, hinges) and `PairTerm`
(a law between node pairs: self-repulsion). docs/architecture.md, "Adding a term", walks
through adding one.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import warp as wp

from kernels import assemble, bending, elastic, repulsion
from kernels._types import types_for
from warpsheet.core.mesh import SheetMesh
from warpsheet.core.scene import Scene

BENDING_PREFACTOR = 1.5 * math.sqrt(3.0)  # k_b = (3 sqrt 3 / 2) KB
# Hash-grid cells (hashed, so a sheet larger than the grid only adds candidates);
# small enough that rebuilding every evaluation stays cheap on the CPU.
GRID_DIMS = (32, 32, 32)
# On CUDA a sheet this small tries all its node pairs for repulsion, in REPULSION_PARTS parts
# per node: at 841 nodes the hash-grid query leaves the GPU waiting on memory with one
# thread per node (benchmarks/profile_cuda.py).
REPULSION_ALL_PAIRS_MAX_NODES = 4096
REPULSION_PARTS = 32
# scene.repulsion -> the pair law of kernels/repulsion.py and its name in Model.describe().
REPULSION_LAWS = {"lj": "truncated LJ", "wca": "WCA"}


@dataclasses.dataclass(frozen=True)
class Batch:
    """What a term is built for: the scenes of a batch on one mesh, precision and device."""

    scenes: list[Scene]
    mesh: SheetMesh
    device: wp.context.Device
    scalar: type
    launch: Callable  # core.launches.Launcher of the model: launch(kernel, dim, inputs)

    @property
    def n_sheets(self) -> int:
        return len(self.scenes)

    @property
    def n_nodes(self) -> int:
        return self.mesh.n_nodes

    def per_sheet(self, values) -> wp.array:
        return wp.array(list(values), dtype=self.scalar, device=self.device)

    def indices(self, values) -> wp.array:
        return wp.array(np.ascontiguousarray(values, dtype=np.int32), dtype=wp.int32, device=self.device)


class Term:
    """A force term on the device. `per_sheet` maps the scene fields it reads per sheet to
    (device array, the array's value for a scene value), which `set_parameter` writes."""

    name: str
    description: str  # for Model.describe()
    slot_nodes: np.ndarray | None  # the node of each slot it writes in one sheet (None: it writes none)

    def __init__(self, batch: Batch, name: str, description: str, per_sheet: dict[str, tuple[wp.array, Callable]]):
        self.batch, self.name, self.description, self.per_sheet = batch, name, description, per_sheet

    def add_forces(self, x: wp.array, f: wp.array) -> None:
        """f += this term's force on every node."""
        raise NotImplementedError

    def write_slots(self, x: wp.array, values: wp.array, base: int, stride: int) -> None:
        """This term's force contributions to slots sheet * stride + base + ..., for `model.ForceSum`."""
        raise NotImplementedError

    def slotted(self, fixed_order: bool) -> bool:
        """Whether its forces go through the slot sum: where `fixed_order` asks for it (CUDA with
        scene.deterministic), or where the term only writes slots."""
        raise NotImplementedError

    def force_kernel(self, slotted: bool):
        """The kernel `add_forces` (slotted False) or `write_slots` (True) launches."""
        raise NotImplementedError

    def energy(self, x: wp.array) -> np.ndarray:
        """The term's energy, per sheet."""
        raise NotImplementedError

    def set_parameter(self, field: str, value: float) -> bool:
        """Set scene field `field` to `value` on every sheet; False if the term does not read it."""
        if field not in self.per_sheet:
            return False
        array, of_scene = self.per_sheet[field]
        array.assign(np.full(self.batch.n_sheets, of_scene(float(value))))
        return True


class ElementTerm(Term):
    """A law on mesh elements (kernels/assemble.ElementLaw). `params` is the law's Params struct
    on the device; its `elements` are the elements' local corner nodes."""

    def __init__(
        self,
        batch: Batch,
        law: assemble.ElementLaw,
        elements: np.ndarray,
        description: str,
        per_sheet: dict | None = None,
        **arrays,
    ):
        super().__init__(batch, law.name, description, per_sheet or {})
        self.law = law
        self.kernels = assemble.element_kernels(law)
        self.n_elements = len(elements)
        self.slot_nodes = np.asarray(elements).ravel()
        self.params = law.Params()
        self.params.elements = batch.indices(elements)
        for field, array in arrays.items():
            setattr(self.params, field, array)

    def add_forces(self, x, f):
        b = self.batch
        b.launch(self.kernels.forces, (b.n_sheets, self.n_elements), [x, self.params, b.n_nodes, f])

    def write_slots(self, x, values, base, stride):
        b = self.batch
        b.launch(
            self.kernels.corner_forces, (b.n_sheets, self.n_elements), [x, self.params, b.n_nodes, values, base, stride]
        )

    def slotted(self, fixed_order):
        return fixed_order

    def force_kernel(self, slotted):
        return self.kernels.corner_forces if slotted else self.kernels.forces

    def energy(self, x):
        b = self.batch
        e = wp.zeros((b.n_sheets, self.n_elements), dtype=b.scalar, device=b.device)
        wp.launch(self.kernels.energy, dim=e.shape, inputs=[x, self.params, b.n_nodes, e], device=b.device)
        return e.numpy().sum(axis=1)


class PairTerm(Term):
    """A law between the node pairs of a sheet closer than sigma and more than `rings` mesh
    edges apart (kernels/assemble.PairLaw). On CUDA, sheets of at most
    REPULSION_ALL_PAIRS_MAX_NODES nodes try every pair, in REPULSION_PARTS parts per node that
    the slot sum adds up; elsewhere a hash grid finds the candidates."""

    def __init__(
        self,
        batch: Batch,
        name: str,
        law: assemble.PairLaw,
        rings: int,
        sigma: float,
        description: str,
        per_sheet: dict | None = None,
        **arrays,
    ):
        super().__init__(batch, name, description, per_sheet or {})
        self.law = law
        self.kernels = assemble.pair_kernels(law)
        self.sigma = float(sigma)
        excluded = batch.mesh.neighbours_within(rings)
        p = self.params = law.Params()
        p.exclusion_offsets = batch.indices(np.concatenate([[0], np.cumsum([len(r) for r in excluded])]))
        p.exclusion_list = batch.indices(np.concatenate(excluded))
        p.sigma = batch.scalar(sigma)
        for field, array in arrays.items():
            setattr(p, field, array)
        self.groups = batch.indices(np.repeat(np.arange(batch.n_sheets), batch.n_nodes))
        self.all_pairs = batch.device.is_cuda and batch.n_nodes <= REPULSION_ALL_PAIRS_MAX_NODES
        self.parts = REPULSION_PARTS
        self.slot_nodes = np.repeat(np.arange(batch.n_nodes), self.parts) if self.all_pairs else None
        self.grid = None if self.all_pairs else wp.HashGrid(*GRID_DIMS, device=batch.device, dtype=batch.scalar)
        self.search = f"all pairs in {self.parts} parts" if self.all_pairs else "hash grid"

    def add_forces(self, x, f):
        b = self.batch
        self.grid.build(x, self.sigma, groups=self.groups)
        b.launch(self.kernels.forces, (b.n_sheets, b.n_nodes), [self.grid.id, x, self.params, b.n_nodes, f])

    def write_slots(self, x, values, base, stride, parts: int | None = None):
        """`parts` (default REPULSION_PARTS) must match the slots' layout."""
        b, parts = self.batch, parts or self.parts
        b.launch(
            self.kernels.forces_all_pairs,
            (b.n_sheets, b.n_nodes, parts),
            [x, self.params, b.n_nodes, parts, values, base, stride],
        )

    def slotted(self, fixed_order):
        return self.all_pairs

    def force_kernel(self, slotted):
        return self.kernels.forces_all_pairs if slotted else self.kernels.forces

    def energy(self, x):
        return self.stats(x, self.sigma)[0]

    def stats(self, x: wp.array, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Energy per sheet and the smallest non-excluded node distance (capped at radius)."""
        b = self.batch
        n = b.n_sheets * b.n_nodes
        energy = wp.zeros(n, dtype=b.scalar, device=b.device)
        nearest = wp.zeros(n, dtype=b.scalar, device=b.device)
        grid = wp.HashGrid(*GRID_DIMS, device=b.device, dtype=b.scalar)
        grid.build(x, float(radius), groups=self.groups)
        wp.launch(
            self.kernels.pair_stats,
            dim=(b.n_sheets, b.n_nodes),
            inputs=[grid.id, x, self.params, b.scalar(radius), b.n_nodes, energy, nearest],
            device=b.device,
        )
        shape = (b.n_sheets, b.n_nodes)
        return energy.numpy().reshape(shape).sum(axis=1), nearest.numpy().reshape(shape).min(axis=1)


# -- the registered terms: each returns its Term, or why the scenes leave it out -----------


def elastic_term(batch: Batch) -> Term:
    """Needed by every scene."""
    dm_inv, area0 = batch.mesh.reference_frames
    law = elastic.build(batch.scalar)
    yeoh_c = batch.per_sheet(sc.c for sc in batch.scenes)
    return ElementTerm(
        batch,
        law,
        batch.mesh.triangles,
        elastic_law(batch.scenes),
        per_sheet={"c": (yeoh_c, float)},
        dm_inv=wp.array(dm_inv, dtype=types_for(batch.scalar).mat22, device=batch.device),
        area0=wp.array(area0, dtype=batch.scalar, device=batch.device),
        yeoh_c=yeoh_c,
    )


def bending_term(batch: Batch) -> Term | str:
    if batch.scenes[0].stiff:
        return "stiff sheet (kb = inf) stays flat"
    hinges = batch.mesh.hinges

    def k_b(kb):
        return BENDING_PREFACTOR * kb

    array = batch.per_sheet(k_b(sc.kb) for sc in batch.scenes)
    return ElementTerm(
        batch,
        bending.build(batch.scalar),
        hinges,
        f"bending ({len(hinges)} hinges)",
        per_sheet={"kb": (array, k_b)},
        k_b=array,
    )


def repulsion_term(batch: Batch) -> Term | str:
    first = batch.scenes[0]
    if first.stiff:
        return "stiff sheet (kb = inf) cannot fold onto itself"
    if all(sc.phi0 == 0 for sc in batch.scenes):
        return "phi0 = 0"
    law = getattr(repulsion.build(batch.scalar), first.repulsion)
    phi0 = batch.per_sheet(sc.phi0 for sc in batch.scenes)
    term = PairTerm(
        batch, "repulsion", law, first.exclusion_rings, first.sigma, "", per_sheet={"phi0": (phi0, float)}, phi0=phi0
    )
    term.description = f"repulsion ({REPULSION_LAWS[law.name]}, {first.exclusion_rings}-ring exclusion, {term.search})"
    return term


TERMS: tuple[tuple[str, Callable[[Batch], Term | str]], ...] = (
    ("elastic", elastic_term),
    ("bending", bending_term),
    ("repulsion", repulsion_term),
)


def elastic_law(scenes: list[Scene]) -> str:
    """The elastic term's name for these sheets: Yeoh with c = 0 is neo-Hookean."""
    cs = sorted({sc.c for sc in scenes})
    if cs == [0.0]:
        return "elastic (neo-Hookean)"
    if len(cs) == 1:
        return f"elastic (Yeoh, c = {cs[0]:g})"
    return "elastic (Yeoh, c per sheet: " + ", ".join(f"{c:g}" for c in cs) + ")"
