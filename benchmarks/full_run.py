"""Whole flexible runs at n = 20 (841 nodes), timed: one run (Ca = 0.25, KB = 1e-3, to
strain 20) and the four Ca = 0.25 scenes (KB = 5e-3, 1e-3, 3e-4, 1e-4) in one ensemble
launch, with their final shapes. Run it on each device and compare the two .npz files:

    python benchmarks/full_run.py --device cuda:0 --out cuda_full    # writes cuda_full.json, .npz
    python benchmarks/full_run.py --device cpu --out cpu_full --skip single
    python benchmarks/full_run.py --compare cuda_full.npz cpu_full.npz
    python benchmarks/full_run.py --n 40 --strain 100 --steady-only --skip ensemble   # finer mesh, to steady

The timed single run excludes compilation (a short warm-up run of the same scene comes
first) and runs the whole 20 strain (steady test off); the default run with the steady
test on is timed beside it. Results are written after each part.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import warp as wp  # noqa: E402

wp.config.quiet = True

from stokeslet import machine_info  # noqa: E402

import warpsheet as ws  # noqa: E402
from warpsheet.study.ensemble import Ensemble  # noqa: E402

KBS = (5e-3, 1e-3, 3e-4, 1e-4)


def scene(device: str, n: int = 20, **fields) -> ws.Scene:
    base = dict(ca=0.25, kb=1e-3, strain=20.0, seed=1, integrator="rk4", mesh=ws.MeshSpec(n=n), device=device)
    return ws.Scene(**{**base, **fields})


def shape(positions: np.ndarray) -> dict:
    name, features = ws.classify(positions)
    return {
        "shape": name,
        "features": {k: float(v) for k, v in features.items() if isinstance(v, (int, float, np.floating))},
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--out", default="full_run", help="stem of the .json and .npz written")
    ap.add_argument("--skip", default="", help="comma-separated parts to skip: single, ensemble")
    ap.add_argument("--ensemble-strain", type=float, default=20.0)
    ap.add_argument("--n", type=int, default=20, help="mesh resolution (841 nodes at 20)")
    ap.add_argument("--strain", type=float, default=20.0, help="strain limit of the single runs")
    ap.add_argument("--steady-only", action="store_true", help="only the single run with the steady test on")
    ap.add_argument(
        "--compare", nargs=2, metavar="NPZ", help="compare the ensembles of two runs of this script and exit"
    )
    args = ap.parse_args()
    if args.compare:
        return compare(*args.compare)
    wp.init()
    skip = set(filter(None, args.skip.split(",")))
    info = machine_info([args.device])
    report: dict = {"meta": info}
    arrays: dict[str, np.ndarray] = {}

    def save():
        Path(args.out + ".json").write_text(json.dumps(report, indent=1, default=float))
        np.savez(args.out + ".npz", **arrays)

    log = lambda msg: print(msg, flush=True)  # noqa: E731
    log(f"{info['date']} {info['cpu']} warp {info['warp']} device {info['devices']}")
    if "single" not in skip:
        t0 = time.perf_counter()
        ws.Simulation(scene(args.device, args.n, strain=0.01)).run(progress=False)  # compile and load every module
        report["warmup_seconds"] = time.perf_counter() - t0
        runs = [(f"full_strain_{args.strain:g}", dict(steady_tol=0.0)), ("default_steady_test", {})]
        for label, fields in runs[1:] if args.steady_only else runs:
            sim = ws.Simulation(scene(args.device, args.n, strain=args.strain, **fields))
            t0 = time.perf_counter()
            result = sim.run(progress=False)
            wall = time.perf_counter() - t0
            row = dict(
                label=label,
                wall_seconds=wall,
                steps=result.steps,
                strain=result.strain,
                stop=result.stop_reason,
                half_length=result.half_length,
                us_per_step=1e6 * wall / max(result.steps, 1),
                graph=sim._graph is not None,
                stokeslet_path=sim.model.stokeslet_sum.method,
                **shape(result.positions),
            )
            report[label] = row
            arrays[label] = result.positions
            log(
                f"{label}: {wall:.2f} s, {result.steps} steps ({row['us_per_step']:.1f} us/step), "
                f"stop {result.stop_reason} at strain {result.strain:.3g}, l = {result.half_length:.5f}, {row['shape']}"
            )
            save()
    if "ensemble" not in skip:
        scenes = [scene(args.device, args.n, kb=kb, strain=args.ensemble_strain) for kb in KBS]
        ens = Ensemble(scenes)
        ens.step(1)  # compile, capture
        ens = Ensemble(scenes)
        t0 = time.perf_counter()
        result = ens.run(progress=False)
        wall = time.perf_counter() - t0
        rows = []
        for b, kb in enumerate(KBS):
            rows.append(
                dict(
                    kb=kb,
                    stop=result.stop_reasons[b],
                    half_length=float(result.half_length[b]),
                    dipole_max=float(np.max(result.dipole_eigenvalues[b])),
                    **shape(result.positions[b]),
                )
            )
            log(f"  kb = {kb:g}: {rows[-1]['stop']}, l = {rows[-1]['half_length']:.5f}, {rows[-1]['shape']}")
        report["ensemble"] = dict(
            wall_seconds=wall,
            steps=result.steps,
            strain=result.strain,
            dt=ens.dt,
            sheet_steps_per_s=result.sheet_steps_per_second,
            sheets=rows,
        )
        arrays["ensemble"] = result.positions
        log(f"ensemble of {len(KBS)}: {wall:.2f} s, {result.steps} steps to strain {result.strain:.3g}")
        save()
    return 0


def compare(a_path: str, b_path: str) -> int:
    a, b = np.load(a_path)["ensemble"], np.load(b_path)["ensemble"]
    for i, kb in enumerate(KBS):
        gap = np.abs(a[i] - b[i]).max()
        la = 0.5 * np.ptp(a[i][:, 2])
        lb = 0.5 * np.ptp(b[i][:, 2])
        print(
            f"kb = {kb:g}: largest node gap {gap:.3g}, l {la:.6f} vs {lb:.6f}, "
            f"shapes {ws.classify(a[i])[0]} vs {ws.classify(b[i])[0]}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
