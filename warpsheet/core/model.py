"""Model assembly: the static mesh data on the device and the force terms a scene needs.

A `Model` holds one or more sheets (a batch) that share a mesh, precision and
device; each sheet has its own rate, bending, hardening and repulsion strength.
Only the terms the scenes need are built; `Model.left_out` says which were
skipped and why. `Model.strain_velocity(x, f, v)` is the integrators' right-hand side
dx/d(strain) = v(x) / ca; `Model.velocity(x, f, v)` is v(x) in time units.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from kernels import bending, elastic, flow, fused, gather, repulsion
from kernels._types import types_for
from warpsheet.core import kernel_loading
from warpsheet.core.batch import check_shared
from warpsheet.core.launches import Launcher
from warpsheet.core.mesh import SheetMesh
from warpsheet.core.scene import Scene
from warpsheet.core.stokeslet_sum import StokesletSum

BENDING_PREFACTOR = 1.5 * math.sqrt(3.0)  # k_b = (3 sqrt 3 / 2) KB
# Hash-grid cells (hashed, so a sheet larger than the grid only adds candidates);
# small enough that rebuilding every evaluation stays cheap on the CPU.
GRID_DIMS = (32, 32, 32)
MIN_NODES_PER_THREAD = 250
# On CUDA a sheet this small tries all its node pairs for repulsion, in REPULSION_PARTS parts
# per node: at 841 nodes the hash-grid query leaves the GPU waiting on memory with one
# thread per node (benchmarks/profile_cuda.py).
REPULSION_ALL_PAIRS_MAX_NODES = 4096
REPULSION_PARTS = 32
# CUDA: the whole force on a node in one launch, by a block of this many lanes (kernels/fused.py);
# more with repulsion, whose lanes walk every node of the sheet.
NODE_FORCE_THREADS = 32
NODE_FORCE_THREADS_REPULSION = 128
PULL_ON_CUDA = True  # force_path "auto" on CUDA (benchmarks switch it off for a same-run baseline)
# ... for batches of at most this many nodes: past it the per-term kernels win (each triangle once,
# not once per corner); on an H200 pulling was 1.4 times faster at 4 x 841, 0.7 times at 16 x 841
# with repulsion (benchmarks/step.py --ensemble-variants).
PULL_MAX_TARGETS = 4096
FORCE_PATHS = ("auto", "terms", "pull")

_WARP_SCALAR = {"float64": wp.float64, "float32": wp.float32}


def warp_scalar(precision: str):
    return _WARP_SCALAR[precision]


class Model:
    """Static data and force terms for a batch of sheets on one mesh."""

    def __init__(self, scenes: list[Scene], mesh: SheetMesh, device: str | None = None, cpu_threads: int = 1,
                 stokeslet_method: str = "auto", load: bool = True, force_path: str = "auto"):
        """load: compile (where not cached) and load the kernels of `kernels()` now, in parallel;
        False leaves that to the caller (the engine adds the integrator's and loads them together).
        force_path: "terms" launches one kernel per term (and, where sums must be fixed-order, a
        slot sum); "pull" one kernel for every term (`fused.node_forces`: a block of lanes per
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
        self.stokeslet_sum = StokesletSum(self.scalar, self.n_sheets, mesh.vertices, self.kappa, self.device,
                                          cpu_threads=self.cpu_threads, method=stokeslet_method,
                                          load=not self.device.is_cpu)

        dev, s = self.device, self.scalar
        self.launch = Launcher(dev)  # the step's launches repeat: packed once, replayed after
        dm_inv, area0 = mesh.reference_frames
        self.triangles = wp.array(mesh.triangles.astype(np.int32), dtype=wp.int32, device=dev)
        self.dm_inv = wp.array(dm_inv, dtype=self.types.mat22, device=dev)
        self.area0 = wp.array(area0, dtype=s, device=dev)
        self.rate = wp.array([sc.ca for sc in scenes], dtype=s, device=dev)
        self.yeoh_c = wp.array([sc.c for sc in scenes], dtype=s, device=dev)
        self.gradient = self.types.mat33(*first.velocity_gradient.flatten())
        self.elastic = elastic.build(s)
        self.flow = flow.build(s)

        self.active: list[str] = [elastic_law(scenes), "hydrodynamics (regularized Stokeslets + background flow)"]
        self.left_out: list[tuple[str, str]] = []

        self.bending = None
        if self.stiff:
            self.left_out.append(("bending", "stiff sheet (kb = inf) stays flat"))
            self.active.append("in-plane constraint (stiff sheet: no out-of-plane motion)")
        else:
            self.hinges = wp.array(mesh.hinges, dtype=wp.int32, device=dev)
            self.k_b = wp.array([BENDING_PREFACTOR * sc.kb for sc in scenes], dtype=s, device=dev)
            self.bending = bending.build(s)
            self.active.append(f"bending ({len(mesh.hinges)} hinges)")

        self.repulsion, self.repulsion_all_pairs = None, False
        if self.stiff:
            self.left_out.append(("repulsion", "stiff sheet (kb = inf) cannot fold onto itself"))
        elif all(sc.phi0 == 0 for sc in scenes):
            self.left_out.append(("repulsion", "phi0 = 0"))
        else:
            rings = mesh.neighbours_within(first.exclusion_rings)
            offsets = np.concatenate([[0], np.cumsum([len(r) for r in rings])]).astype(np.int32)
            self.exclusion_offsets = wp.array(offsets, dtype=wp.int32, device=dev)
            self.exclusion_list = wp.array(np.concatenate(rings).astype(np.int32), dtype=wp.int32, device=dev)
            self.phi0 = wp.array([sc.phi0 for sc in scenes], dtype=s, device=dev)
            self.sigma = s(first.sigma)
            groups = np.repeat(np.arange(self.n_sheets, dtype=np.int32), self.n_nodes)
            self.groups = wp.array(groups, dtype=wp.int32, device=dev)
            self.repulsion = repulsion.build(s)
            self.repulsion_all_pairs = dev.is_cuda and self.n_nodes <= REPULSION_ALL_PAIRS_MAX_NODES
            self.grid = None if self.repulsion_all_pairs else wp.HashGrid(*GRID_DIMS, device=dev, dtype=s)
            search = f"all pairs in {REPULSION_PARTS} parts" if self.repulsion_all_pairs else "hash grid"
            self.active.append(f"repulsion (truncated LJ, {first.exclusion_rings}-ring exclusion, {search})")
        corner_regions = {"elastic": mesh.triangles.ravel()}
        if self.bending is not None:
            corner_regions["bending"] = np.asarray(mesh.hinges).ravel()
        pull_ok = ((self.repulsion is None or self.repulsion_all_pairs or force_path == "pull")
                   and self.n_sheets * self.n_nodes <= PULL_MAX_TARGETS)
        self.force_path = force_path if force_path != "auto" else ("pull" if dev.is_cuda and PULL_ON_CUDA and pull_ok else "terms")
        self.force_sum, self.node_forces = None, None
        if self.force_path == "pull":
            self.node_forces = NodeForces(corner_regions, self)
            self.active.append(f"forces: one launch, {self.node_forces.threads} lanes per node")
        else:
            # Terms that write their contributions to slots, for one fixed-order sum per node: all
            # of them on CUDA with scene.deterministic (CPU launches are serial, so the atomic
            # scatter repeats there anyway), and the all-pairs repulsion's parts.
            regions = dict(corner_regions) if self.device.is_cuda and first.deterministic else {}
            if self.repulsion is not None and self.repulsion_all_pairs:
                regions["repulsion"] = np.repeat(np.arange(self.n_nodes), REPULSION_PARTS)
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
        out.append(self.elastic.corner_forces if "elastic" in slotted else self.elastic.forces)
        if self.bending is not None:
            out.append(self.bending.corner_forces if "bending" in slotted else self.bending.forces)
        if self.repulsion is not None:
            out.append(self.repulsion.forces_all_pairs if "repulsion" in slotted else self.repulsion.forces)
        if slotted:
            out.append(self.force_sum.kernel)
        return out

    def set_parameters(self, ca: float | None = None, c: float | None = None, kb: float | None = None) -> None:
        """Change ca, c or kb of every sheet on the built model (no rebuild, no recompile): the one
        place that maps these scene values to device arrays (k_b = (3 sqrt 3 / 2) KB)."""
        n = self.n_sheets
        if ca is not None:
            self.rate.assign(np.full(n, float(ca)))
        if c is not None:
            self.yeoh_c.assign(np.full(n, float(c)))
        if kb is not None and self.bending is not None:
            self.k_b.assign(np.full(n, BENDING_PREFACTOR * float(kb)))

    # -- the right-hand side --------------------------------------------------

    def forces(self, x: wp.array, f: wp.array) -> None:
        """Elastic force on each node (the force it passes to the fluid)."""
        if self.node_forces is not None:
            self.node_forces(x, f)
            return
        fs = self.force_sum
        slotted = fs.base if fs is not None else {}
        if "elastic" not in slotted:
            f.zero_()  # else the slot sum writes f whole
        elastic_args = [x, self.triangles, self.dm_inv, self.area0, self.yeoh_c, self.n_nodes]
        if "elastic" in slotted:
            self.launch(self.elastic.corner_forces, (self.n_sheets, self.mesh.n_triangles), [*elastic_args, *fs.slots_of("elastic")])
        else:
            self.launch(self.elastic.forces, (self.n_sheets, self.mesh.n_triangles), [*elastic_args, f])
        if self.bending is not None:
            bending_args = [x, self.hinges, self.k_b, self.n_nodes]
            if "bending" in slotted:
                self.launch(self.bending.corner_forces, (self.n_sheets, len(self.mesh.hinges)), [*bending_args, *fs.slots_of("bending")])
            else:
                self.launch(self.bending.forces, (self.n_sheets, len(self.mesh.hinges)), [*bending_args, f])
        pair_args = [x, self.exclusion_offsets, self.exclusion_list, self.sigma, self.phi0, self.n_nodes] if self.repulsion is not None else []
        if "repulsion" in slotted:
            self.launch(self.repulsion.forces_all_pairs, (self.n_sheets, self.n_nodes, REPULSION_PARTS),
                        [*pair_args, REPULSION_PARTS, *fs.slots_of("repulsion")])
        if fs is not None:
            fs.sum_into(f, overwrite="elastic" in slotted)
        if self.repulsion is not None and "repulsion" not in slotted:  # after the sum: it adds to f
            self.grid.build(x, float(self.scenes[0].sigma), groups=self.groups)
            self.launch(self.repulsion.forces, (self.n_sheets, self.n_nodes), [self.grid.id, *pair_args, f])

    def velocity(self, x: wp.array, f: wp.array, v: wp.array) -> None:
        """Nodal velocities v(x): forces into f, then the Stokeslet sum plus background flow."""
        self.forces(x, f)
        self.node_velocity(x, f, v)

    def strain_velocity(self, x: wp.array, f: wp.array, v: wp.array) -> None:
        """Nodal velocities per unit strain, v(x) / ca: forces into f, then the Stokeslet sum
        divided by each sheet's ca plus L x (y zeroed for stiff sheets)."""
        self.forces(x, f)
        self.stokeslet_sum(x, f, v)
        self.launch(self.flow.to_strain_velocity, (self.n_sheets, self.n_nodes),
                    [x, self.gradient, self.rate, 1 if self.stiff else 0, self.n_nodes, v])

    def node_velocity(self, x, f, v, far_cut: float | None = None, method: str | None = None) -> None:
        """Stokeslet sum plus background flow at the nodes (y zeroed for stiff sheets).
        method: a `stokeslet_sum.METHODS` path, default the model's; far_cut: k r past which
        pairs take the plain Stokeslet (default: exact for the precision; 1e30 = never)."""
        self.stokeslet_sum(x, f, v, far_cut=far_cut, method=method)
        self.launch(self.flow.add_background_flow, (self.n_sheets, self.n_nodes),
                    [x, self.gradient, self.rate, 1 if self.stiff else 0, self.n_nodes, v])

    # -- diagnostics ----------------------------------------------------------

    def energies(self, x: wp.array) -> dict[str, np.ndarray]:
        """Energy of each active term, per sheet."""
        out = {}
        e = wp.zeros((self.n_sheets, self.mesh.n_triangles), dtype=self.scalar, device=self.device)
        wp.launch(
            self.elastic.energy,
            dim=e.shape,
            inputs=[x, self.triangles, self.dm_inv, self.area0, self.yeoh_c, self.n_nodes, e],
            device=self.device,
        )
        out["elastic"] = e.numpy().sum(axis=1)
        if self.bending is not None:
            e = wp.zeros((self.n_sheets, len(self.mesh.hinges)), dtype=self.scalar, device=self.device)
            wp.launch(self.bending.energy, dim=e.shape, inputs=[x, self.hinges, self.k_b, self.n_nodes, e], device=self.device)
            out["bending"] = e.numpy().sum(axis=1)
        if self.repulsion is not None:
            energy, _ = self.repulsion_stats(x, radius=self.scenes[0].sigma)
            out["repulsion"] = energy
        return out

    def repulsion_stats(self, x: wp.array, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Repulsion energy per sheet and the smallest non-excluded node distance (capped at radius)."""
        if self.repulsion is None:
            raise RuntimeError("repulsion is not active in this model")
        n = self.n_sheets * self.n_nodes
        energy = wp.zeros(n, dtype=self.scalar, device=self.device)
        nearest = wp.zeros(n, dtype=self.scalar, device=self.device)
        grid = wp.HashGrid(*GRID_DIMS, device=self.device, dtype=self.scalar)
        grid.build(x, float(radius), groups=self.groups)
        wp.launch(
            self.repulsion.pair_stats,
            dim=(self.n_sheets, self.n_nodes),
            inputs=[grid.id, x, self.exclusion_offsets, self.exclusion_list, self.sigma, self.scalar(radius), self.phi0, self.n_nodes, energy, nearest],
            device=self.device,
        )
        shape = (self.n_sheets, self.n_nodes)
        return energy.numpy().reshape(shape).sum(axis=1), nearest.numpy().reshape(shape).min(axis=1)

    def describe(self) -> str:
        lines = ["active terms: " + "; ".join(self.active)]
        for name, why in self.left_out:
            lines.append(f"left out: {name} ({why})")
        return "\n".join(lines)


def elastic_law(scenes: list[Scene]) -> str:
    """The elastic term's name for these sheets: Yeoh with c = 0 is neo-Hookean."""
    cs = sorted({sc.c for sc in scenes})
    if cs == [0.0]:
        return "elastic (neo-Hookean)"
    if len(cs) == 1:
        return f"elastic (Yeoh, c = {cs[0]:g})"
    return "elastic (Yeoh, c per sheet: " + ", ".join(f"{c:g}" for c in cs) + ")"


def corner_incidence(regions: dict[str, np.ndarray], n_nodes: int) -> tuple[dict[str, int], int, np.ndarray, np.ndarray]:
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
    """The whole force on every node in one launch (`fused.node_forces`): node i's lanes take
    its triangle and hinge corners (slots numbered as `ForceSum`'s) and, with repulsion, every
    node of its sheet. Arguments of absent terms are one-element placeholders."""

    def __init__(self, corner_regions: dict[str, np.ndarray], model: Model):
        self.model = model
        dev, s = model.device, model.scalar
        _, _, offsets, slots = corner_incidence(corner_regions, model.n_nodes)
        self.offsets = wp.array(offsets, dtype=wp.int32, device=dev)
        self.slots = wp.array(slots, dtype=wp.int32, device=dev)
        self.threads = NODE_FORCE_THREADS_REPULSION if model.repulsion is not None else NODE_FORCE_THREADS
        self.kernel = fused.build(s).node_forces(model.bending is not None, model.repulsion is not None, self.threads)
        no_index = wp.zeros(1, dtype=wp.int32, device=dev)
        no_value = wp.zeros(model.n_sheets, dtype=s, device=dev)
        m = model
        hinges = (m.hinges, m.k_b) if m.bending is not None else (wp.zeros((1, 4), dtype=wp.int32, device=dev), no_value)
        pairs = ((m.exclusion_offsets, m.exclusion_list, m.sigma, m.phi0) if m.repulsion is not None
                 else (no_index, no_index, s(0.0), no_value))
        self.inputs = [m.triangles, m.dm_inv, m.area0, m.yeoh_c, *hinges, *pairs, self.offsets, self.slots, m.n_nodes]
        wp.load_module(self.kernel.module, device=dev, block_dim=self.threads)

    def __call__(self, x: wp.array, f: wp.array) -> None:
        m = self.model
        wp.launch_tiled(self.kernel, dim=(m.n_sheets, m.n_nodes), inputs=[x, *self.inputs, f],
                        device=m.device, block_dim=self.threads)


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
        m.launch(self.kernel, (m.n_sheets, m.n_nodes),
                 [self.values, self.offsets, self.slots, m.n_nodes, self.stride, int(overwrite), f])
