"""Model assembly: the force terms a scene needs, and how their forces are added up.

A `Model` holds one or more sheets (a batch) that share a mesh, precision and
device; each sheet has its own rate, bending, hardening and repulsion strength.
It is a list of `Term`s (core/terms.py): only those the scenes need are built;
`Model.left_out` says which were skipped and why. `Model.strain_velocity(x, f, v)` is the
integrators' right-hand side dx/d(strain) = v(x) / ca; `Model.velocity(x, f, v)` is v(x)
in time units.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from kernels import assemble, flow, gather
from kernels._types import types_for
from warpsheet.core import kernel_loading
from warpsheet.core.batch import check_shared
from warpsheet.core.launches import Launcher
from warpsheet.core.mesh import SheetMesh
from warpsheet.core.scene import Scene
from warpsheet.core.stokeslet_sum import StokesletSum
from warpsheet.core.terms import TERMS, Batch, ElementTerm, PairTerm, Term, elastic_law  # noqa: F401 (elastic_law)

MIN_NODES_PER_THREAD = 250
# CUDA: the whole force on a node in one launch, by a block of this many lanes (kernels/assemble.py);
# more with repulsion, whose lanes walk every node of the sheet.
NODE_FORCE_THREADS = 32
NODE_FORCE_THREADS_REPULSION = 128
PULL_ON_CUDA = True  # force_path "auto" on CUDA (benchmarks switch it off for a same-run baseline)
# ... for batches of at most this many nodes: past it the per-term kernels win (each triangle once,
# not once per corner): docs/performance.md#which-path-a-batch-takes.
PULL_MAX_TARGETS = 4096
FORCE_PATHS = ("auto", "terms", "pull")

_WARP_SCALAR = {"float64": wp.float64, "float32": wp.float32}


def warp_scalar(precision: str):
    return _WARP_SCALAR[precision]


class Model:
    """Static data and force terms for a batch of sheets on one mesh."""

    def __init__(
        self,
        scenes: list[Scene],
        mesh: SheetMesh,
        device: str | None = None,
        cpu_threads: int = 1,
        stokeslet_method: str = "auto",
        load: bool = True,
        force_path: str = "auto",
    ):
        """load: compile (where not cached) and load the kernels of `kernels()` now, in parallel;
        False leaves that to the caller (the engine adds the integrator's and loads them together).
        force_path: "terms" launches one kernel per term (and, where sums must be fixed-order, a
        slot sum); "pull" one kernel for every term (`assemble.node_forces`: a block of lanes per
        node); "auto" pulls on CUDA for batches of at most PULL_MAX_TARGETS nodes whose repulsion,
        if any, tries all pairs."""
        if force_path not in FORCE_PATHS:
            raise ValueError(f"force_path = {force_path!r}: must be one of {', '.join(FORCE_PATHS)}")
        if not scenes:
            raise ValueError("a model needs at least one scene")
        first = scenes[0]
        check_shared(scenes, "model")
        self.scenes = scenes
        self.mesh = mesh
        self.device = wp.get_device(device or first.device)
        self.scalar = warp_scalar(first.precision)
        self.types = types_for(self.scalar)
        self.n_sheets = len(scenes)
        self.n_nodes = mesh.n_nodes
        self.stiff = first.stiff
        self.kappa = first.kappa_for(mesh)
        # Threads pay only when each has enough targets to amortise the launch.
        big_enough = self.n_sheets * self.n_nodes >= MIN_NODES_PER_THREAD * cpu_threads
        self.cpu_threads = max(1, int(cpu_threads)) if self.device.is_cpu and big_enough else 1
        # The Stokeslet sum picks its path (CPU SIMD blocks, CUDA tiles, ...) and owns the thread split.
        # CPU paths join the model's parallel load; CUDA paths load themselves (their own block sizes).
        self.stokeslet_sum = StokesletSum(
            self.scalar,
            self.n_sheets,
            mesh.vertices,
            self.kappa,
            self.device,
            cpu_threads=self.cpu_threads,
            method=stokeslet_method,
            load=not self.device.is_cpu,
        )

        dev, s = self.device, self.scalar
        self.launch = Launcher(dev)  # the step's launches repeat: packed once, replayed after
        self.rate = wp.array([sc.ca for sc in scenes], dtype=s, device=dev)
        self.gradient = self.types.mat33(*first.velocity_gradient.flatten())
        self.flow = flow.build(s)

        batch = Batch(scenes, mesh, dev, s, self.launch)
        self.terms: list[Term] = []
        self.left_out: list[tuple[str, str]] = []
        for name, build in TERMS:
            term = build(batch)
            if isinstance(term, str):
                self.left_out.append((name, term))
            else:
                self.terms.append(term)
        self.active: list[str] = [self.terms[0].description, "hydrodynamics (regularized Stokeslets + background flow)"]
        if self.stiff:
            self.active.append("in-plane constraint (stiff sheet: no out-of-plane motion)")
        self.active += [t.description for t in self.terms[1:]]

        pairs = [t for t in self.terms if isinstance(t, PairTerm)]
        pull_ok = (
            all(t.all_pairs for t in pairs) or force_path == "pull"
        ) and self.n_sheets * self.n_nodes <= PULL_MAX_TARGETS
        self.force_path = (
            force_path if force_path != "auto" else ("pull" if dev.is_cuda and PULL_ON_CUDA and pull_ok else "terms")
        )
        self.force_sum, self.node_forces = None, None
        if self.force_path == "pull":
            self.node_forces = NodeForces(self)
            self.active.append(f"forces: one launch, {self.node_forces.threads} lanes per node")
        else:
            # Terms that write their contributions to slots, for one fixed-order sum per node: all
            # of them on CUDA with scene.deterministic (CPU launches are serial, so the atomic
            # scatter repeats there anyway), and the all-pairs repulsion's parts.
            fixed_order = self.device.is_cuda and first.deterministic
            regions = {t.name: t.slot_nodes for t in self.terms if t.slotted(fixed_order)}
            self.force_sum = ForceSum(regions, self) if regions else None
        if load:
            kernel_loading.load(self.kernels(), dev)  # now, not inside a step or a graph capture

    def kernels(self) -> list:
        """The kernels a velocity evaluation launches (only the active terms'; no energy kernels),
        the slowest to compile first."""
        out = list(self.stokeslet_sum.kernels()) if self.device.is_cpu else []
        out += [self.flow.to_strain_velocity]
        if self.node_forces is not None:
            return out  # the pulled forces' kernel loads itself (its block size)
        slotted = self.force_sum.base if self.force_sum is not None else {}
        out += [t.force_kernel(t.name in slotted) for t in self.terms]
        if slotted:
            out.append(self.force_sum.kernel)
        return out

    def term(self, name: str) -> Term | None:
        """The term called `name`, or None where the scenes left it out."""
        return next((t for t in self.terms if t.name == name), None)

    def set_parameters(self, ca: float | None = None, c: float | None = None, kb: float | None = None) -> None:
        """Change ca, c or kb of every sheet on the built model (no rebuild, no recompile); each
        term maps its scene values to its device arrays (`Term.per_sheet`)."""
        if ca is not None:
            self.rate.assign(np.full(self.n_sheets, float(ca)))
        for field, value in (("c", c), ("kb", kb)):
            if value is not None:
                for t in self.terms:
                    t.set_parameter(field, value)

    # -- the right-hand side --------------------------------------------------

    def forces(self, x: wp.array, f: wp.array) -> None:
        """The force of every term on each node (the force it passes to the fluid): the slotted
        terms' through the fixed-order sum, which writes f whole, then the others' added."""
        if self.node_forces is not None:
            self.node_forces(x, f)
            return
        fs = self.force_sum
        slotted = fs.base if fs is not None else {}
        if fs is not None:
            for t in self.terms:
                if t.name in slotted:
                    t.write_slots(x, *fs.slots_of(t.name))
            fs.sum_into(f, overwrite=True)
        else:
            f.zero_()
        for t in self.terms:
            if t.name not in slotted:
                t.add_forces(x, f)

    def velocity(self, x: wp.array, f: wp.array, v: wp.array) -> None:
        """Nodal velocities v(x): forces into f, then the Stokeslet sum plus background flow."""
        self.forces(x, f)
        self.node_velocity(x, f, v)

    def strain_velocity(self, x: wp.array, f: wp.array, v: wp.array) -> None:
        """Nodal velocities per unit strain, v(x) / ca: forces into f, then the Stokeslet sum
        divided by each sheet's ca plus L x (y zeroed for stiff sheets)."""
        self.forces(x, f)
        self.stokeslet_sum(x, f, v)
        self.launch(
            self.flow.to_strain_velocity,
            (self.n_sheets, self.n_nodes),
            [x, self.gradient, self.rate, 1 if self.stiff else 0, self.n_nodes, v],
        )

    def node_velocity(self, x, f, v, far_cut: float | None = None, method: str | None = None) -> None:
        """Stokeslet sum plus background flow at the nodes (y zeroed for stiff sheets).
        method: a `stokeslet_sum.METHODS` path, default the model's; far_cut: k r past which
        pairs take the plain Stokeslet (default: exact for the precision; 1e30 = never)."""
        self.stokeslet_sum(x, f, v, far_cut=far_cut, method=method)
        self.launch(
            self.flow.add_background_flow,
            (self.n_sheets, self.n_nodes),
            [x, self.gradient, self.rate, 1 if self.stiff else 0, self.n_nodes, v],
        )

    # -- diagnostics ----------------------------------------------------------

    def energies(self, x: wp.array) -> dict[str, np.ndarray]:
        """Energy of each active term, per sheet."""
        return {t.name: t.energy(x) for t in self.terms}

    def repulsion_stats(self, x: wp.array, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Repulsion energy per sheet and the smallest non-excluded node distance (capped at radius)."""
        term = self.term("repulsion")
        if term is None:
            raise RuntimeError("repulsion is not active in this model")
        return term.stats(x, radius)

    def describe(self) -> str:
        lines = ["active terms: " + "; ".join(self.active)]
        for name, why in self.left_out:
            lines.append(f"left out: {name} ({why})")
        return "\n".join(lines)


def corner_incidence(
    regions: dict[str, np.ndarray], n_nodes: int
) -> tuple[dict[str, int], int, np.ndarray, np.ndarray]:
    """Each term's base slot, the slots per sheet, and node i's slots in a fixed order:
    `slots[offsets[i]:offsets[i + 1]]`. `regions` maps each term to the node of each of its
    slots in one sheet (triangle corners: triangles.ravel()), the regions one after another."""
    base, start = {}, 0
    for term, nodes in regions.items():
        base[term], start = start, start + len(nodes)
    nodes = np.concatenate(list(regions.values()))
    slots = np.argsort(nodes, kind="stable").astype(np.int32)
    offsets = np.concatenate([[0], np.cumsum(np.bincount(nodes, minlength=n_nodes))]).astype(np.int32)
    return base, start, offsets, slots


class NodeForces:
    """The whole force on every node in one launch (`assemble.node_forces`): node i's lanes take
    its element terms' corners (slots numbered as `ForceSum`'s) and, with a pair term, every
    node of its sheet. The kernel takes the terms' Params as the fields of one struct."""

    def __init__(self, model: Model):
        self.model = model
        dev = model.device
        elements = [t for t in model.terms if isinstance(t, ElementTerm)]
        pairs = [t for t in model.terms if isinstance(t, PairTerm)]
        if len(elements) + len(pairs) != len(model.terms) or len(pairs) > 1:
            raise ValueError("the pulled forces take element terms and at most one pair term")
        pair = pairs[0] if pairs else None
        _, _, offsets, slots = corner_incidence({t.name: t.slot_nodes for t in elements}, model.n_nodes)
        self.offsets = wp.array(offsets, dtype=wp.int32, device=dev)
        self.slots = wp.array(slots, dtype=wp.int32, device=dev)
        self.threads = NODE_FORCE_THREADS_REPULSION if pair is not None else NODE_FORCE_THREADS
        built = assemble.node_forces(tuple(t.law for t in elements), pair.law if pair else None, self.threads)
        self.kernel = built.kernel
        self.terms = built.Terms()
        for index, t in enumerate(elements):
            setattr(self.terms, f"term{index}", t.params)
        if pair is not None:
            self.terms.pair = pair.params
        wp.load_module(self.kernel.module, device=dev, block_dim=self.threads)

    def __call__(self, x: wp.array, f: wp.array) -> None:
        m = self.model
        wp.launch_tiled(
            self.kernel,
            dim=(m.n_sheets, m.n_nodes),
            inputs=[x, self.terms, self.offsets, self.slots, m.n_nodes, f],
            device=m.device,
            block_dim=self.threads,
        )


class ForceSum:
    """Fixed-order per-node sums of the force contributions that terms write to slots (kernels/gather.py).

    `regions` maps each term to the node of each of its slots in one sheet, in the order the
    term's kernel writes them (triangle corners: triangles.ravel()). Each sheet owns `stride`
    consecutive slots, the regions one after another from `base[term]`; node i adds its slots
    region by region, in slot order."""

    def __init__(self, regions: dict[str, np.ndarray], model: Model):
        self.model = model
        self.base, self.stride, offsets, order = corner_incidence(regions, model.n_nodes)
        dev = model.device
        self.offsets = wp.array(offsets, dtype=wp.int32, device=dev)
        self.slots = wp.array(order, dtype=wp.int32, device=dev)
        self.values = wp.zeros(model.n_sheets * self.stride, dtype=model.types.vec3, device=dev)
        self.kernel = gather.build(model.scalar).add_corner_sums

    def slots_of(self, term: str) -> list:
        """The slot arguments of a term's kernel: the values array, the term's base, the stride."""
        return [self.values, self.base[term], self.stride]

    def sum_into(self, f: wp.array, overwrite: bool = False) -> None:
        """f += each node's sum (f = it with `overwrite`, which spares zeroing f first)."""
        m = self.model
        m.launch(
            self.kernel,
            (m.n_sheets, m.n_nodes),
            [self.values, self.offsets, self.slots, m.n_nodes, self.stride, int(overwrite), f],
        )
