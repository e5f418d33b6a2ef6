"""Launching the Stokeslet sum v_i = sum_j G_k(x_i - x_j) f_j at the nodes (no background
flow: `Model.node_velocity` adds it): picks the fastest exact path for the device and
keeps the buffers it needs, so that a step launches nothing but kernels (nothing is
allocated, nothing is copied to the host: CUDA graphs capture it).

Paths (`method`):
- ``plain``: `kernels.stokeslet` node kernel, one thread per target (the reference);
- ``blocked``: CPU SIMD blocks (`kernels.stokeslet.build_blocked`), one target block per
  launch thread;
- ``pairs``: the same blocks, each pair of blocks once (G(d) = G(-d)): about half the
  square roots and erfs; default on the CPU;
- ``tiled``: CUDA, sources staged through shared memory (`kernels.stokeslet_tiled`);
- ``split``: CUDA, each target's source loop shared by a block of threads; default
  on CUDA while the batch has few targets.
``auto`` picks per device and batch size. On the CPU, ``plain`` and ``blocked``
split their targets over `cpu_threads` Python threads, each launching a disjoint
range on an already loaded module (a Warp CPU launch runs on one core); every
target is summed by one launch thread whatever the split, so all thread counts
give bit-identical velocities. ``pairs`` splits the triangle of block pairs into
max(2, cpu_threads) parts of equal work, each summed into its own buffer and the
buffers added in a fixed order: bit-identical for one and two threads (and run to
run for any count; other counts differ from these in the last bits).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp

from kernels import stokeslet, stokeslet_pair, stokeslet_tiled
from warpsheet.core import kernel_loading
from warpsheet.core.launches import Launcher

METHODS = ("auto", "plain", "blocked", "pairs", "tiled", "split")
PARTS = 2  # symmetric CPU path: pair-triangle parts, each summed into its own buffer
# CUDA: below this many targets in the batch the shared-memory tiles leave most SMs idle, and the
# split path wins: docs/performance.md#which-path-a-batch-takes.
SPLIT_BELOW_TARGETS = 60_000
SPLIT_THREADS = 32  # threads per target on the split path
# ... and for batches of at most SPLIT_WIDE_MAX_TARGETS targets, where 32 leave the GPU waiting on
# latency: docs/performance.md#lanes-per-target-and-per-node.
SPLIT_THREADS_WIDE = 128
SPLIT_WIDE_MAX_TARGETS = 2048


def block_order(points: np.ndarray, size: int) -> np.ndarray:
    """Node permutation whose consecutive groups of `size` are spatially compact
    (recursive coordinate bisection of the reference positions). Every group is
    full except the last one, so padding to a multiple of `size` only pads that one."""
    points = np.asarray(points, dtype=np.float64)

    def split(index: np.ndarray) -> list[np.ndarray]:
        if len(index) <= size:
            return [index]
        p = points[index]
        axis = int(np.argmax(np.ptp(p, axis=0)))
        left = (-(-len(index) // size) // 2) * size  # a whole number of groups on the left
        ordered = index[np.argsort(p[:, axis], kind="stable")]
        return split(ordered[:left]) + split(ordered[left:])

    return np.concatenate(split(np.arange(len(points))))


def padded_slots(points: np.ndarray, size: int) -> np.ndarray:
    """Slot -> node map: `block_order`, padded to a multiple of `size` by repeating the last node."""
    order = block_order(points, size)
    pad = (-len(order)) % size
    return np.concatenate([order, np.full(pad, order[-1])]).astype(np.int32)


def balanced_rows(n_blocks: int, parts: int) -> list[np.ndarray]:
    """Rows of the block-pair triangle (row I holds the pairs I <= J) dealt to `parts` parts
    of nearly equal work (longest rows first, each to the lightest part); rows ascending."""
    load = [0] * parts
    rows: list[list[int]] = [[] for _ in range(parts)]
    for row in range(n_blocks):  # row 0 is the longest
        p = min(range(parts), key=lambda q: (load[q], q))
        rows[p].append(row)
        load[p] += n_blocks - row
    return [np.array(sorted(r), dtype=np.int32) for r in rows]


class StokesletSum:
    """v_i = sum_j G_k(x_i - x_j) f_j at every node of a batch of sheets on one mesh."""

    def __init__(
        self,
        scalar,
        n_sheets: int,
        reference: np.ndarray,
        kappa: float,
        device,
        cpu_threads: int = 1,
        method: str = "auto",
        tile: int | None = None,
        load: bool = True,
    ):
        """tile: sources per shared-memory tile of the tiled path (default per precision);
        load=False: the kernels load at the caller's `kernel_loading.load(self.kernels())`
        (or at their first launch)."""
        self.scalar = scalar
        self.tile = tile
        self.device = wp.get_device(device)
        self.n_sheets = int(n_sheets)
        self.n_nodes = len(reference)
        self.kappa = float(kappa)
        self.cpu_threads = max(1, int(cpu_threads)) if self.device.is_cpu else 1
        self.reference = np.asarray(reference, dtype=np.float64)
        self.plain = stokeslet.build(scalar)
        self.vec3 = wp.types.vector(3, scalar)
        self.split_threads = (
            SPLIT_THREADS_WIDE if self.n_sheets * self.n_nodes <= SPLIT_WIDE_MAX_TARGETS else SPLIT_THREADS
        )
        self._pool = ThreadPoolExecutor(self.cpu_threads - 1) if self.cpu_threads > 1 else None
        self._buffers: dict[str, dict] = {}
        self.launch = Launcher(self.device)  # CPU paths: packed once, replayed after
        self.method = self.resolve(method)
        self.prepare(self.method, load=load)

    def kernels(self, method: str | None = None) -> list:
        """The kernels path `method` (default: this sum's) launches, the slowest to compile first."""
        method = self.resolve(self.method if method is None else method)
        if method == "plain":
            return [self.plain.node_velocity]
        if method == "blocked":
            k = stokeslet.build_blocked(self.scalar)
            return [k.far_blocks, k.near_blocks, k.pack_blocks]
        if method == "pairs":
            k = stokeslet.build_blocked(self.scalar)
            return [k.far_pairs, k.near_pairs, k.pack_blocks, k.sum_parts]
        k = stokeslet_tiled.build(self.scalar, self.tile if method == "tiled" else None)
        if method == "tiled":
            return [k.pack, k.tiled_velocity]
        return [k.split_velocity(self.split_threads)]

    def prepare(self, method: str, load: bool = True) -> None:
        """Allocate the path's buffers and (with `load`) load its kernels now, not inside a step or a
        graph capture. load=False leaves loading to the caller (`Model`, which compiles every module
        of a run in one parallel batch) or to the first launch."""
        method = self.resolve(method)
        if method in self._buffers:
            return
        dev = self.device
        if method == "plain":
            buf = {"kernel": self.plain.node_velocity}
        elif method == "blocked":
            k = stokeslet.build_blocked(self.scalar)
            slots = padded_slots(self.reference, k.lanes)
            n_blocks = len(slots) // k.lanes
            nb = self.n_sheets * n_blocks
            buf = dict(
                kernels=k,
                n_blocks=n_blocks,
                slot_node=wp.array(slots, dtype=wp.int32, device=dev),
                xb=wp.zeros((3, nb), dtype=k.lane_vec, device=dev),
                fb=wp.zeros((3, nb), dtype=k.lane_vec, device=dev),
                vb=wp.zeros((3, nb), dtype=k.lane_vec, device=dev),
                sphere=wp.zeros(nb, dtype=k.sphere_t, device=dev),
            )
        elif method == "pairs":
            k = stokeslet.build_blocked(self.scalar)
            slots = padded_slots(self.reference, k.lanes)
            n_blocks = len(slots) // k.lanes
            nb = self.n_sheets * n_blocks
            parts = max(PARTS, self.cpu_threads)
            buf = dict(
                kernels=k,
                n_blocks=n_blocks,
                parts=parts,
                rows=[wp.array(r, dtype=wp.int32, device=dev) for r in balanced_rows(n_blocks, parts)],
                slot_node=wp.array(slots, dtype=wp.int32, device=dev),
                xb=wp.zeros((3, nb), dtype=k.lane_vec, device=dev),
                fb=wp.zeros((3, nb), dtype=k.lane_vec, device=dev),
                acc=wp.zeros((3 * parts, nb), dtype=k.lane_vec, device=dev),
                sphere=wp.zeros(nb, dtype=k.sphere_t, device=dev),
            )
        elif method == "tiled":
            k = stokeslet_tiled.build(self.scalar, self.tile)
            slots = padded_slots(self.reference, k.tile)
            n = self.n_sheets * len(slots)
            buf = dict(
                kernels=k,
                n_slots=len(slots),
                slot_node=wp.array(slots, dtype=wp.int32, device=dev),
                xp=wp.zeros(n, dtype=self.vec3, device=dev),
                fp=wp.zeros(n, dtype=self.vec3, device=dev),
            )
        else:  # split
            buf = dict(kernels=stokeslet_tiled.build(self.scalar))
        if load:
            if method == "tiled":  # the tiled kernel's block size is its tile
                kernel_loading.load([buf["kernels"].pack], dev)
                wp.load_module(buf["kernels"].tiled_velocity.module, device=dev, block_dim=buf["kernels"].tile)
            elif method == "split":
                wp.load_module(self.kernels("split")[0].module, device=dev, block_dim=self.split_threads)
            else:
                kernel_loading.load(self.kernels(method), dev)
        self._buffers[method] = buf

    def resolve(self, method: str) -> str:
        """The path `method` stands for on this device and batch (tiled and split also
        run on the CPU, one thread per block, which is how the CPU tests check them)."""
        if method not in METHODS:
            raise ValueError(f"method = {method!r}: must be one of {', '.join(METHODS)}")
        if method != "auto":
            return method
        if self.device.is_cpu:
            return "pairs"
        return "split" if self.n_sheets * self.n_nodes < SPLIT_BELOW_TARGETS else "tiled"

    def __call__(self, x, f, v, far_cut: float | None = None, method: str | None = None) -> None:
        """v = the sum at every node; far_cut: k r past which pairs take the plain Stokeslet
        (default: exact for the precision); method: a path of METHODS (default: this sum's)."""
        method = self.method if method is None else self.resolve(method)
        self.prepare(method)
        cut = self.plain.far_cut if far_cut is None else float(far_cut)
        getattr(self, "_" + method)(x, f, v, cut)

    # -- helpers ------------------------------------------------------------------

    def _run_ranges(self, launch, count: int) -> None:
        """Call launch(start, n) over `count` items, split over the CPU threads."""
        if self._pool is None or count < 2:
            launch(0, count)
            return
        bounds = np.linspace(0, count, self.cpu_threads + 1).astype(int)
        ranges = [(a, b - a) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        self._in_parallel([lambda a=a, n=n: launch(a, n) for a, n in ranges])

    def _in_parallel(self, tasks) -> None:
        """Run the tasks on the pool, the first one on this thread (one wake-up fewer)."""
        jobs = [self._pool.submit(task) for task in tasks[1:]]
        tasks[0]()
        for job in jobs:
            job.result()

    def near_r2(self, far_cut: float | None = None):
        """(r_cut^2, r_cut) in the sum's precision, for far_cut (default: exact for the precision)."""
        return self._near_r2(self.plain.far_cut if far_cut is None else float(far_cut))

    def _near_r2(self, cut: float):
        """(r_cut^2, r_cut) in the sum's precision."""
        r_cut, near_r2 = stokeslet_pair.near_radius(cut, self.kappa)
        return self.scalar(near_r2), self.scalar(r_cut)

    # -- paths ----------------------------------------------------------------------

    def _plain(self, x, f, v, cut):
        s, kernel = self.scalar, self._buffers["plain"]["kernel"]
        near_r2, _ = self._near_r2(cut)

        def launch(start, count):
            self.launch(kernel, (self.n_sheets, count), [x, f, self.n_nodes, start, s(self.kappa), near_r2, v])

        self._run_ranges(launch, self.n_nodes)

    def _blocked(self, x, f, v, cut):
        b = self._buffers["blocked"]
        k, s, nb = b["kernels"], self.scalar, b["n_blocks"]
        near_r2, r_cut = self._near_r2(cut)
        self.launch(
            k.pack_blocks, (self.n_sheets, nb), [x, f, b["slot_node"], self.n_nodes, nb, b["xb"], b["fb"], b["sphere"]]
        )

        def launch(start, count):
            self.launch(k.far_blocks, (self.n_sheets, count), [b["xb"], b["fb"], nb, start, near_r2, b["vb"]])
            self.launch(
                k.near_blocks,
                (self.n_sheets, count),
                [
                    b["xb"],
                    b["fb"],
                    b["sphere"],
                    b["slot_node"],
                    self.n_nodes,
                    nb,
                    start,
                    s(self.kappa),
                    r_cut,
                    b["vb"],
                    v,
                ],
            )

        self._run_ranges(launch, nb)

    def _pairs(self, x, f, v, cut):
        b = self._buffers["pairs"]
        k, s, nb = b["kernels"], self.scalar, b["n_blocks"]
        near_r2, r_cut = self._near_r2(cut)
        self.launch(
            k.pack_blocks, (self.n_sheets, nb), [x, f, b["slot_node"], self.n_nodes, nb, b["xb"], b["fb"], b["sphere"]]
        )
        b["acc"].zero_()

        def part(p):
            rows = b["rows"][p]
            self.launch(k.far_pairs, (self.n_sheets, len(rows)), [b["xb"], b["fb"], rows, nb, near_r2, p, b["acc"]])
            self.launch(
                k.near_pairs,
                (self.n_sheets, len(rows)),
                [b["xb"], b["fb"], b["sphere"], rows, nb, s(self.kappa), r_cut, p, b["acc"]],
            )

        if self._pool is None:
            for p in range(b["parts"]):
                part(p)
        else:
            self._in_parallel([lambda p=p: part(p) for p in range(b["parts"])])
        self.launch(k.sum_parts, (self.n_sheets, nb), [b["acc"], b["slot_node"], self.n_nodes, nb, b["parts"], v])

    def _tiled(self, x, f, v, cut):
        b = self._buffers["tiled"]
        k, s, dev, ns = b["kernels"], self.scalar, self.device, b["n_slots"]
        near_r2, _ = self._near_r2(cut)
        wp.launch(
            k.pack,
            dim=(self.n_sheets, ns),
            inputs=[x, f, b["slot_node"], self.n_nodes, ns, b["xp"], b["fp"]],
            device=dev,
        )
        wp.launch(
            k.tiled_velocity,
            dim=(self.n_sheets, ns),
            inputs=[b["xp"], b["fp"], b["slot_node"], self.n_nodes, ns, s(self.kappa), near_r2, v],
            device=dev,
            block_dim=k.tile,
        )

    def _split(self, x, f, v, cut):
        k, s, threads = self._buffers["split"]["kernels"], self.scalar, self.split_threads
        near_r2, _ = self._near_r2(cut)
        wp.launch_tiled(
            k.split_velocity(threads),
            dim=(self.n_sheets, self.n_nodes),
            inputs=[x, f, self.n_nodes, s(self.kappa), near_r2, v],
            device=self.device,
            block_dim=threads,
        )

    def set_split_threads(self, threads: int) -> None:
        """Threads per target of the split path (benchmarks tune it)."""
        self.split_threads = int(threads)
        self._buffers.pop("split", None)
        if self.method == "split":
            self.prepare("split")
