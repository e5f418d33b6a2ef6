"""Where a CUDA step's time goes: per-kernel GPU times of one RK4 step at n = 20 (Warp's
activity timing, kernels launched one by one), beside the step time with the captured graph
and without it, for each step.py scene, with deterministic force sums on and off, and for
the repulsion both candidate searches (all pairs, the CUDA default for small sheets; hash grid).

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

import warpsheet as ws  # noqa: E402
import warpsheet.core.model  # noqa: E402
from step import SCENES, scene_for, sync  # noqa: E402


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
    return sorted(({"name": name, "source": sources.get(name), "us_per_step": 1e3 * total[name] / steps,
                    "calls_per_step": count[name] / steps} for name in total), key=lambda row: -row["us_per_step"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--json", default="profile_cuda.json")
    ap.add_argument("--precisions", default="float64,float32")
    ap.add_argument("--kinds", default=",".join(SCENES))
    ap.add_argument("--n", type=int, default=20)
    args = ap.parse_args()
    wp.init()
    rows = []
    cases = [(kind, det, "all-pairs") for kind in args.kinds.split(",") for det in (True, False)]
    if "flexible" in args.kinds.split(","):
        cases.append(("flexible", True, "hash-grid"))
    # getattr: this script also profiles older trees (a baseline), which lack the switch
    all_pairs_max = getattr(warpsheet.core.model, "REPULSION_ALL_PAIRS_MAX_NODES", 0)
    for precision in args.precisions.split(","):
        for kind, deterministic, search in cases:
            warpsheet.core.model.REPULSION_ALL_PAIRS_MAX_NODES = all_pairs_max if search == "all-pairs" else 0
            sim = ws.Simulation(scene_for(kind, args.n, args.device, precision, deterministic=deterministic))
            graph = seconds_per_step(sim, args.device, 400)
            sim.use_graph = False
            launched = seconds_per_step(sim, args.device, 100)
            kernels = kernel_breakdown(sim, args.device, 20)
            row = dict(precision=precision, scene=kind, deterministic=deterministic, n_nodes=sim.mesh.n_nodes,
                       repulsion_search=None if sim.model.repulsion is None else
                       "all-pairs" if getattr(sim.model, "repulsion_all_pairs", False) else "hash-grid",
                       device_name=wp.get_device(args.device).name, us_per_step_graph=1e6 * graph,
                       us_per_step_launched=1e6 * launched, stokeslet_path=sim.model.stokeslet_sum.method,
                       gpu_us_per_step=sum(k["us_per_step"] for k in kernels), kernels=kernels)
            rows.append(row)
            Path(args.json).write_text(json.dumps(rows, indent=1))
            label = f"{kind}{'/' + row['repulsion_search'] if row['repulsion_search'] else ''}"
            print(f"{precision} {label:20s} deterministic={deterministic!s:5s} graph {1e6 * graph:8.1f} us/step, "
                  f"launched {1e6 * launched:8.1f}, timed GPU activity {row['gpu_us_per_step']:8.1f}", flush=True)
            for k in kernels[:10]:
                print(f"    {k['us_per_step']:8.1f} us  x{k['calls_per_step']:5.1f}  {(k['source'] or k['name'])[:90]}", flush=True)
    warpsheet.core.model.REPULSION_ALL_PAIRS_MAX_NODES = all_pairs_max
    return 0


if __name__ == "__main__":
    sys.exit(main())
