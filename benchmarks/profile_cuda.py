"""Where a CUDA step's time goes: per-kernel GPU times of one RK4 step at n = 20 (Warp's
activity timing, kernels launched one by one), beside the step time with the captured graph
and without it, for each step.py scene, with deterministic force sums on and off, and for
the repulsion both candidate searches (all pairs, the CUDA default for small sheets; hash grid).

Each case runs fused (the CUDA default: pulled node forces and the fused RK4 stages of
kernels/fused.py, at each --split-threads lane count of the Stokeslet) and unfused (one
kernel per term and per stage update: the same-run baseline).

    python benchmarks/profile_cuda.py --json profile.json          # needs a CUDA device

Rows are written to the JSON after each case, so a lease taken back mid-run keeps them.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import warp as wp  # noqa: E402

wp.config.quiet = True

from step import SCENES, scene_for, sync  # noqa: E402

import warpsheet as ws  # noqa: E402
import warpsheet.core.integrators  # noqa: E402
import warpsheet.core.model  # noqa: E402
import warpsheet.core.stokeslet_sum  # noqa: E402


def seconds_per_step(sim, device: str, steps: int) -> float:
    sim.step(2)
    sync(device)
    t0 = time.perf_counter()
    sim.step(steps)
    sync(device)
    return (time.perf_counter() - t0) / steps


def kernel_sources(sim) -> dict[str, str]:
    """The Python kernel behind each module name the activity timing reports (a kernel's
    module name carries a hash, the same for the elastic and the bending `corner_forces`)."""
    kernels = sim.model.kernels() + sim.integrator.kernels_used()
    node_forces = getattr(sim.model, "node_forces", None)
    if node_forces is not None:
        kernels.append(node_forces.kernel)
    return {f"forward kernel {k.module.name}": f"{k.func.__module__}.{k.func.__name__}" for k in kernels}


def kernel_breakdown(sim, device: str, steps: int) -> list[dict]:
    """GPU time per step of each kernel (and copy) name, largest first, with its source kernel
    where the model or integrator names it."""
    sim.step(1)
    sync(device)
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    sim.step(steps)
    results = wp.timing_end()
    total, count = collections.defaultdict(float), collections.Counter()
    for r in results:
        total[r.name] += r.elapsed
        count[r.name] += 1
    sources = kernel_sources(sim)
    return sorted(
        (
            {
                "name": name,
                "source": sources.get(name),
                "us_per_step": 1e3 * total[name] / steps,
                "calls_per_step": count[name] / steps,
            }
            for name in total
        ),
        key=lambda row: -row["us_per_step"],
    )


def repulsion_search(model) -> str | None:
    """ "all-pairs", "hash-grid", or None without repulsion (also on older trees, before core/terms.py)."""
    term = model.term("repulsion") if hasattr(model, "term") else getattr(model, "repulsion", None)
    if term is None:
        return None
    all_pairs = term.all_pairs if hasattr(model, "term") else getattr(model, "repulsion_all_pairs", False)
    return "all-pairs" if all_pairs else "hash-grid"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--json", default="profile_cuda.json")
    ap.add_argument("--precisions", default="float64,float32")
    ap.add_argument("--kinds", default=",".join(SCENES))
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument(
        "--split-threads",
        default="default,256",
        help="Stokeslet lanes per target tried fused (default: the engine's choice)",
    )
    ap.add_argument("--node-threads", default="default,32,128", help="node-force lanes per node tried fused")
    ap.add_argument("--no-hash-grid", action="store_true", help="skip the hash-grid repulsion case")
    ap.add_argument("--no-unfused", action="store_true", help="skip the unfused baseline")
    ap.add_argument("--no-nondeterministic", action="store_true", help="deterministic cases only")
    args = ap.parse_args()
    wp.init()
    rows = []
    dets = (True,) if args.no_nondeterministic else (True, False)
    cases = [(kind, det, "all-pairs") for kind in args.kinds.split(",") for det in dets]
    if "flexible" in args.kinds.split(",") and not args.no_hash_grid:
        cases.append(("flexible", True, "hash-grid"))
    lanes = lambda text: [None if t == "default" else int(t) for t in text.split(",")]  # noqa: E731
    variants = [("fused", t, nt) for t in lanes(args.split_threads) for nt in lanes(args.node_threads)]
    variants += [] if args.no_unfused else [("unfused", 32, None)]
    # getattr: this script also profiles older trees (a baseline), which lack the switches
    terms_module = getattr(warpsheet.core, "terms", warpsheet.core.model)  # where the term switches live
    all_pairs_max = getattr(terms_module, "REPULSION_ALL_PAIRS_MAX_NODES", 0)
    module_defaults = [(warpsheet.core.stokeslet_sum, name) for name in ("SPLIT_THREADS", "SPLIT_THREADS_WIDE")]
    module_defaults += [(warpsheet.core.model, name) for name in ("NODE_FORCE_THREADS", "NODE_FORCE_THREADS_REPULSION")]
    defaults = [(module, name, getattr(module, name, None)) for module, name in module_defaults]
    for precision, (kind, deterministic, search), (variant, split_threads, node_threads) in (
        (p, c, v) for p in args.precisions.split(",") for c in cases for v in variants
    ):
        terms_module.REPULSION_ALL_PAIRS_MAX_NODES = all_pairs_max if search == "all-pairs" else 0
        warpsheet.core.model.PULL_ON_CUDA = warpsheet.core.integrators.FUSE_ON_CUDA = variant == "fused"
        for module, name, value in defaults:
            setattr(module, name, value)
        if split_threads is not None:
            warpsheet.core.stokeslet_sum.SPLIT_THREADS = warpsheet.core.stokeslet_sum.SPLIT_THREADS_WIDE = split_threads
        if node_threads is not None:
            warpsheet.core.model.NODE_FORCE_THREADS = warpsheet.core.model.NODE_FORCE_THREADS_REPULSION = node_threads
        sim = ws.Simulation(scene_for(kind, args.n, args.device, precision, deterministic=deterministic))
        graph = seconds_per_step(sim, args.device, 400)
        sim.use_graph = False
        launched = seconds_per_step(sim, args.device, 100)
        kernels = kernel_breakdown(sim, args.device, 20)
        node_forces = getattr(sim.model, "node_forces", None)
        row = dict(
            precision=precision,
            scene=kind,
            deterministic=deterministic,
            n_nodes=sim.mesh.n_nodes,
            variant=variant,
            split_threads=sim.model.stokeslet_sum.split_threads,
            node_threads=node_forces.threads if node_forces is not None else None,
            force_path=getattr(sim.model, "force_path", "terms"),
            fused_stages=getattr(sim.integrator, "fused", None) is not None,
            repulsion_search=repulsion_search(sim.model),
            device_name=wp.get_device(args.device).name,
            us_per_step_graph=1e6 * graph,
            us_per_step_launched=1e6 * launched,
            stokeslet_path=sim.model.stokeslet_sum.method,
            gpu_us_per_step=sum(k["us_per_step"] for k in kernels),
            kernels=kernels,
        )
        rows.append(row)
        Path(args.json).write_text(json.dumps(rows, indent=1))
        label = (
            f"{kind}{'/' + row['repulsion_search'] if row['repulsion_search'] else ''} "
            f"{variant}/{row['split_threads']}/{row['node_threads']}"
        )
        print(
            f"{precision} {label:32s} deterministic={deterministic!s:5s} graph {1e6 * graph:8.1f} us/step, "
            f"launched {1e6 * launched:8.1f}, timed GPU activity {row['gpu_us_per_step']:8.1f}",
            flush=True,
        )
        for k in kernels[:10]:
            print(
                f"    {k['us_per_step']:8.1f} us  x{k['calls_per_step']:5.1f}  {(k['source'] or k['name'])[:90]}",
                flush=True,
            )
    terms_module.REPULSION_ALL_PAIRS_MAX_NODES = all_pairs_max
    warpsheet.core.model.PULL_ON_CUDA = warpsheet.core.integrators.FUSE_ON_CUDA = True
    for module, name, value in defaults:
        setattr(module, name, value)
    return 0


if __name__ == "__main__":
    sys.exit(main())
