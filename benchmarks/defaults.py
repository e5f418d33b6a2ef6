"""The default integrator against the study's RK4 rule: wall time and half-length l.

    python benchmarks/defaults.py                       # n = 20, Ca = 0.25, four KB, to strain 5
    python benchmarks/defaults.py --kb 1e-3 --strain 2  # fewer or shorter runs

For each KB, the same scene (n = 20, Ca = 0.25, perturbed rest with seed 0, the
steady stop off so that both end at the same strain) runs twice: once with the
scene defaults (`ws.Scene()`'s integrator and tolerances) and once with the
study's rule, `integrator = "rk4"` at the automatic step (dt_max = 5e-4). It
prints wall and CPU seconds, steps and l for both, the time ratio and the
difference in l, and writes them to benchmarks/results/defaults_cpu.json after
every pair (a stopped run keeps the pairs done). One CPU thread per run, so that
CPU time is what the wall time would be on an idle core.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import warp as wp

import warpsheet as ws
from warpsheet.io.provenance import cpu_model

RESULTS = Path(__file__).parent / "results" / "defaults_cpu.json"


def timed_run(scene: ws.Scene) -> dict:
    sim = ws.Simulation(scene, cpu_threads=1, log=lambda msg: None)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    result = sim.run(progress=False)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    return {
        "integrator": scene.integrator,
        "rtol": scene.rtol if scene.integrator != "rk4" else None,
        "dt": sim.dt,
        "wall_s": wall,
        "cpu_s": cpu,
        "steps": result.steps,
        "strain": result.strain,
        "stop_reason": result.stop_reason,
        "half_length": result.half_length,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kb", type=float, nargs="+", default=[5e-3, 1e-3, 3e-4, 1e-4])
    p.add_argument("--n", type=int, default=20)
    p.add_argument("--ca", type=float, default=0.25)
    p.add_argument("--strain", type=float, default=5.0)
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args()

    defaults = ws.Scene()
    header = {
        "command": "python benchmarks/defaults.py "
        + " ".join(
            f"--{k} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in vars(args).items() if k != "out"
        ),
        "cpu": cpu_model(),
        "warp": wp.config.version,
        "cpu_threads": 1,
        "defaults": {"integrator": defaults.integrator, "rtol": defaults.rtol, "atol": defaults.atol},
    }
    rows = []
    print(f"{header['cpu']}, warp {header['warp']}, one thread per run; defaults: {header['defaults']}", flush=True)
    print(
        "| KB | default: wall s (CPU s), steps | rk4: wall s (CPU s), steps | rk4 / default (wall, CPU) "
        "| l default | l rk4 | l difference (relative) |"
    )
    print("|---|---|---|---|---|---|---|", flush=True)
    for kb in args.kb:
        base = ws.Scene(ca=args.ca, kb=kb, strain=args.strain, steady_tol=0.0, seed=0, mesh=ws.MeshSpec(n=args.n))
        new = timed_run(base)
        old = timed_run(base.replace(integrator="rk4"))
        diff = abs(new["half_length"] - old["half_length"]) / old["half_length"]
        rows.append(
            {
                "kb": kb,
                "default": new,
                "rk4": old,
                "wall_ratio": old["wall_s"] / new["wall_s"],
                "cpu_ratio": old["cpu_s"] / new["cpu_s"],
                "l_relative_difference": diff,
            }
        )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({**header, "rows": rows}, indent=1) + "\n")
        print(
            f"| {kb:g} | {new['wall_s']:.1f} ({new['cpu_s']:.1f}), {new['steps']} "
            f"| {old['wall_s']:.1f} ({old['cpu_s']:.1f}), {old['steps']} "
            f"| {rows[-1]['wall_ratio']:.1f}, {rows[-1]['cpu_ratio']:.1f} "
            f"| {new['half_length']:.7f} | {old['half_length']:.7f} | {diff:.1e} |",
            flush=True,
        )
        if not (math.isfinite(diff) and math.isclose(new["strain"], old["strain"], rel_tol=1e-9)):
            print(
                f"   (the runs ended at strain {new['strain']:g} and {old['strain']:g}: "
                f"{new['stop_reason']}, {old['stop_reason']})",
                flush=True,
            )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
