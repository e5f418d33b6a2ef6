"""Compiling and loading the Warp kernel modules a run launches, all at once.

Warp compiles a module the first time it is loaded on a device and keeps the object
file in its kernel cache (`~/.cache/warp/<version>`, or `WARP_CACHE_PATH`); later
loads take milliseconds. A cold start of the main job compiles 14 modules in two
compiler-flag groups: the four SIMD Stokeslet modules (their own flags) and the ten
others (Warp's default flags). Much of each group's time is its precompiled header,
which Warp builds once per thread and flag set
(docs/performance.md#cold-start-compiling-the-kernels). `load` therefore compiles the
two flag groups in two threads at once (Warp's native compile releases the GIL), each
group in the order given (slowest first). `uncached` says beforehand which modules will
compile, for the log line of a first run.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor, as_completed

import warp as wp

# Compile threads: one per core (Warp compiles a module on one core), at most this many.
MAX_WORKERS = 4


def modules_of(kernels) -> list:
    """The Warp modules of `kernels` (kernels or modules), each once, in the given order."""
    seen, out = set(), []
    for k in kernels:
        module = getattr(k, "module", k)
        if id(module) not in seen:
            seen.add(id(module))
            out.append(module)
    return out


def cache_dir() -> str:
    """Where Warp keeps compiled kernels (after wp.init())."""
    wp.init()
    return str(wp.config.kernel_cache_dir)


def _cpu_object_path(module, device) -> str:
    """Path of the module's compiled object in the kernel cache (CPU devices)."""
    from warp._src.context import _resolve_launch_block_dim

    block_dim = _resolve_launch_block_dim(device, None)
    name = module.get_module_identifier(block_dim=block_dim)
    return os.path.join(wp.config.kernel_cache_dir, name, module._get_compile_output_name(device, block_dim=block_dim))


def uncached(modules, device) -> list | None:
    """Modules whose compiled object is not in the kernel cache yet (they compile on load);
    None where that cannot be told (CUDA devices, or a Warp whose cache layout differs)."""
    device = wp.get_device(device)
    if not device.is_cpu:
        return None
    try:
        return [m for m in modules if not os.path.exists(_cpu_object_path(m, device))]
    except (AttributeError, ImportError, TypeError):
        return None


def default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, MAX_WORKERS))


def _compile_groups(modules, device) -> list[list]:
    """Modules in the groups that load() hands to one thread each: on the CPU one group per
    compiler-flag set, because Warp builds its precompiled header once per thread and flag set
    (docs/performance.md#cold-start-compiling-the-kernels), so that each thread builds it once;
    on CUDA one module a group."""
    if not device.is_cpu:
        return [[m] for m in modules]
    groups: dict = {}
    for m in modules:
        groups.setdefault(str(m.options.get("cpu_compiler_flags")), []).append(m)
    return list(groups.values())


def load(modules, device, workers: int | None = None, on_loaded=None) -> float:
    """Compile (where not cached) and load `modules` on `device`, `workers` threads at a time
    (default: one per core, at most MAX_WORKERS; 0 or 1: one after the other); returns the
    seconds it took. Modules start in the given order within their group (see
    `_compile_groups`): put the slowest first. `on_loaded(module)` is called from the calling
    thread as each one is ready."""
    start = time.perf_counter()
    device = wp.get_device(device)
    modules = modules_of(modules)
    workers = default_workers() if workers is None else int(workers)

    def one(module):
        # force_load picks the block size a plain launch uses on this device.
        wp.force_load(device=device, modules=[module], max_workers=0)
        return module

    def group(members):
        for m in members:
            one(m)
        return members

    groups = _compile_groups(modules, device)
    if workers <= 1 or len(groups) <= 1:
        for m in modules:
            one(m)
            if on_loaded is not None:
                on_loaded(m)
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            for job in as_completed([pool.submit(group, g) for g in groups]):
                for module in job.result():
                    if on_loaded is not None:
                        on_loaded(module)
    return time.perf_counter() - start
