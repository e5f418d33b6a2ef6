"""Speed of whole RK4 steps: the time per step at n = 20, the projected time of a full
flexible run (n = 20, 20 strain units), batched-ensemble throughput, and step time
against the node count with a fitted exponent.

    python benchmarks/step.py                                   # CPU, float64 and float32
    python benchmarks/step.py --device cuda:0 --json step.json
    python benchmarks/step.py --plot docs/performance_scaling.png stokeslet_cpu.json step_cpu.json ...

Scenes (uniaxial extension, ca = 0.25): `stiff` (kb = inf: elastic + Stokeslets, in plane),
`flexible-norep` (kb = 1e-3, phi0 = 0: + bending), `flexible` (kb = 1e-3 with the default
repulsion: on the CPU a hash grid rebuilt every evaluation, on CUDA all pairs). On CUDA a
step is a captured graph replayed, repulsion included. Times are medians
over chunks of steps, synchronised at the end of each chunk; the first steps (compilation,
graph capture) are not timed. The full-run projection is steps x step time plus, per saved
frame, the measured cost of observing and checking the state (observe + check_health).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import warp as wp  # noqa: E402

wp.config.quiet = True

from stokeslet import disc_n_for, machine_info, save  # noqa: E402

import warpsheet as ws  # noqa: E402
import warpsheet.core.integrators  # noqa: E402
import warpsheet.core.model  # noqa: E402
from warpsheet.study.ensemble import Ensemble  # noqa: E402

FULL_RUN_STRAIN = 20.0
# --ensemble-variants: (Stokeslet method, pulled node forces and fused RK4 stages where they apply)
ENSEMBLE_VARIANTS = {
    "auto": ("auto", True),
    "split": ("split", True),
    "split-terms": ("split", False),
    "tiled-terms": ("tiled", False),
    "tiled": ("tiled", True),
}
SCENES = {
    "stiff": dict(ca=0.25, kb=math.inf),
    "flexible-norep": dict(ca=0.25, kb=1e-3, phi0=0.0),
    "flexible": dict(ca=0.25, kb=1e-3),
}


def scene_for(kind: str, n: int, device: str, precision: str, **extra) -> ws.Scene:
    return ws.Scene(
        mesh=ws.MeshSpec(n=n),
        device=device,
        precision=precision,
        **{"seed": 1, "integrator": "rk4", **SCENES[kind], **extra},
    )


def sync(device: str) -> None:
    if wp.get_device(device).is_cuda:
        wp.synchronize_device(device)


LAST_CPU_TIME = {"seconds_per_step": float("nan")}


def time_steps(stepper, device: str, chunk: int, chunks: int, budget: float) -> float:
    """Median wall seconds per step of stepper.step(chunk) (warm it up first: `probe`); the
    median CPU time per step of this process goes to LAST_CPU_TIME (on a shared machine
    the CPU time shows the work, the wall time what other processes left of the cores)."""
    samples, cpu = [], []
    start = time.perf_counter()
    for _ in range(chunks):
        c0, t0 = time.process_time(), time.perf_counter()
        stepper.step(chunk)
        sync(device)
        samples.append((time.perf_counter() - t0) / chunk)
        cpu.append((time.process_time() - c0) / chunk)
        if time.perf_counter() - start > budget and len(samples) >= 2:
            break
    LAST_CPU_TIME["seconds_per_step"] = statistics.median(cpu)
    return statistics.median(samples)


def chunk_for(seconds_per_step_guess: float) -> int:
    return int(min(200, max(1, 0.2 / seconds_per_step_guess)))


def probe(stepper, device: str) -> float:
    """Warm up (compilation, graph capture: one step) and return a rough seconds per step
    (one more step), to size the timed chunks."""
    stepper.step(1)
    sync(device)
    t0 = time.perf_counter()
    stepper.step(1)
    sync(device)
    return time.perf_counter() - t0


def bench_steps(device, precision, threads_list, log, budget) -> list[dict]:
    rows = []
    for kind in SCENES:
        for threads in threads_list:
            try:
                sim = ws.Simulation(scene_for(kind, 20, device, precision), cpu_threads=threads)
                guess = probe(sim, device)
                t = time_steps(sim, device, chunk_for(guess), 7, budget)
            except Exception as exc:
                log(f"  {device} {precision} {kind}: FAILED {type(exc).__name__}: {str(exc)[:300]}")
                continue
            row = dict(
                kind="step",
                device=device,
                device_name=wp.get_device(device).name,
                precision=precision,
                scene=kind,
                n_nodes=sim.mesh.n_nodes,
                threads=sim.model.cpu_threads,
                seconds_per_step=t,
                cpu_seconds_per_step=LAST_CPU_TIME["seconds_per_step"],
                graph=sim._graph is not None,
                stokeslet_path=sim.model.stokeslet_sum.method,
            )
            if kind == "flexible":
                # Full run: steps of the scene's own step rule, plus the per-frame observation and checks.
                full = scene_for(kind, 20, device, precision, strain=FULL_RUN_STRAIN)
                steps = math.ceil(FULL_RUN_STRAIN / full.step_size(sim.mesh.l_min) - 1e-9)
                frames = math.ceil(FULL_RUN_STRAIN / full.output_every)
                frame_times = []
                for _ in range(3):
                    t0 = time.perf_counter()
                    obs = sim.observe()
                    sim.check_health(obs["positions"], obs["positions"], sim.strain)
                    frame_times.append(time.perf_counter() - t0)
                row.update(
                    full_run_steps=steps,
                    full_run_frames=frames,
                    seconds_per_frame=statistics.median(frame_times),
                    full_run_seconds=steps * t + frames * statistics.median(frame_times),
                )
            rows.append(row)
            extra = f", full run {row['full_run_seconds']:.1f} s" if "full_run_seconds" in row else ""
            log(
                f"  {device} {precision} {kind:15s} threads={row['threads']} {t * 1e6:10.1f} us/step "
                f"(cpu {row['cpu_seconds_per_step'] * 1e6:.0f} us; graph {row['graph']}, {row['stokeslet_path']}){extra}"
            )
    return rows


def bench_ensembles(device, precision, batches, threads, log, budget, kinds, variants=("auto",)) -> list[dict]:
    rows = []
    rng = np.random.default_rng(3)
    for kind, kind_batches, variant in ((k, kb, v) for k, kb in kinds for v in variants):
        for b in batches:
            if b > kind_batches:
                continue
            scenes = [
                scene_for(kind, 20, device, precision, ca=float(ca), kb=float(kb), seed=int(s))
                for ca, kb, s in zip(rng.uniform(0.15, 0.35, b), 10 ** rng.uniform(-3.2, -2.8, b), range(b))
            ]
            method, fused = ENSEMBLE_VARIANTS[variant]
            warpsheet.core.model.PULL_ON_CUDA = warpsheet.core.integrators.FUSE_ON_CUDA = fused
            try:
                ens = Ensemble(scenes, cpu_threads=threads, stokeslet_method=method)
                guess = probe(ens, device)
                t = time_steps(ens, device, chunk_for(guess), 5, budget)
            except Exception as exc:
                log(f"  {device} {precision} ensemble {kind} B={b}: FAILED {type(exc).__name__}: {str(exc)[:300]}")
                continue
            finally:
                warpsheet.core.model.PULL_ON_CUDA = warpsheet.core.integrators.FUSE_ON_CUDA = True
            steps_per_run = math.ceil(FULL_RUN_STRAIN / ens.dt - 1e-9)
            row = dict(
                kind="ensemble",
                device=device,
                device_name=wp.get_device(device).name,
                precision=precision,
                scene=kind,
                batch=b,
                n_nodes=ens.mesh.n_nodes,
                threads=ens.model.cpu_threads,
                seconds_per_step=t,
                cpu_seconds_per_step=LAST_CPU_TIME["seconds_per_step"],
                sheet_steps_per_s=b / t,
                steps_per_run=steps_per_run,
                runs_per_s=b / (steps_per_run * t),
                graph=ens._graph is not None,
                stokeslet_path=ens.model.stokeslet_sum.method,
                variant=variant,
                force_path=getattr(ens.model, "force_path", "terms"),
                fused_stages=getattr(ens.integrator, "fused", None) is not None,
            )
            rows.append(row)
            log(
                f"  {device} {precision} ensemble {kind:15s} B={b:4d} {t * 1e3:9.3f} ms/step  {b / t:9.1f} sheet-steps/s  "
                f"{row['runs_per_s'] * 3600:8.2f} full runs/hour ({row['stokeslet_path']}, {row['force_path']} forces"
                f"{', fused stages' if row['fused_stages'] else ''}; variant {variant})"
            )
    return rows


def bench_scaling(device, precision, sizes, threads, log, budget) -> list[dict]:
    rows = []
    for nodes in sizes:
        try:
            # A few timed steps, not a run: the cost guard's whole-run estimate does not apply.
            sim = ws.Simulation(
                scene_for("stiff", disc_n_for(nodes), device, precision), cpu_threads=threads, allow_costly=True
            )
            guess = probe(sim, device)
            t = time_steps(sim, device, chunk_for(guess), 5, budget)
        except Exception as exc:
            log(f"  {device} {precision} scaling N~{nodes}: FAILED {type(exc).__name__}: {str(exc)[:300]}")
            continue
        rows.append(
            dict(
                kind="scaling",
                device=device,
                device_name=wp.get_device(device).name,
                precision=precision,
                scene="stiff",
                n_nodes=sim.mesh.n_nodes,
                threads=sim.model.cpu_threads,
                seconds_per_step=t,
                cpu_seconds_per_step=LAST_CPU_TIME["seconds_per_step"],
                stokeslet_path=sim.model.stokeslet_sum.method,
            )
        )
        log(
            f"  {device} {precision} scaling N={sim.mesh.n_nodes:6d} {t * 1e3:10.3f} ms/step ({sim.model.stokeslet_sum.method})"
        )
    if not rows:
        return rows
    fit = fit_exponent([r["n_nodes"] for r in rows], [r["seconds_per_step"] for r in rows])
    for r in rows:
        r["fit"] = fit
    log(
        f"  {device} {precision} step time ~ N^{fit['exponent']:.2f} (N >= {fit['from_n']}; all points: N^{fit['exponent_all']:.2f})"
    )
    return rows


def fit_exponent(n, t) -> dict:
    """Least-squares slope of log t against log N: over all points, and over N >= 2000 (where
    the O(N^2) sum dominates the O(N) terms and the launch overheads) when 3 such points exist."""
    n, t = np.asarray(n, float), np.asarray(t, float)
    all_slope = float(np.polyfit(np.log(n), np.log(t), 1)[0]) if len(n) > 1 else float("nan")
    big = n >= 2000
    if big.sum() >= 3:
        slope, icpt = np.polyfit(np.log(n[big]), np.log(t[big]), 1)
        from_n = int(n[big].min())
    else:
        slope, icpt = np.polyfit(np.log(n), np.log(t), 1) if len(n) > 1 else (float("nan"), float("nan"))
        from_n = int(n.min())
    return {"exponent": float(slope), "log_prefactor": float(icpt), "from_n": from_n, "exponent_all": all_slope}


def plot(out: str, files: list[str]) -> None:
    """Scaling plot from benchmark JSON files: Stokeslet pairs/s against N, step time against N."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    rows = []
    for fname in files:
        data = json.loads(Path(fname).read_text())
        for r in data["results"]:
            r["_source"] = fname
            rows.append(r)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12.5, 6.6))
    sums = [r for r in rows if "pairs_per_s" in r]
    keys = sorted({(r["device_name"], r["path"], r["precision"]) for r in sums})
    paths = sorted({(name, path) for name, path, _ in keys})
    colours = {key: plt.cm.tab20(i % 20) for i, key in enumerate(paths)}
    for name, path, prec in keys:
        pts = sorted(
            (r["n_nodes"], r["pairs_per_s"])
            for r in sums
            if (r["device_name"], r["path"], r["precision"]) == (name, path, prec)
        )
        label = path if name == path else f"{name[:14]} {path}"
        ax1.plot(
            *zip(*pts),
            "-" if prec == "float64" else "--",
            marker="o",
            ms=3,
            color=colours[(name, path)],
            label=f"{label} {'f64' if prec == 'float64' else 'f32'}",
        )
    ax1.set(
        xscale="log",
        yscale="log",
        xlabel="nodes N",
        ylabel="pairs / s (N^2 per evaluation / time)",
        title="Stokeslet sum at the nodes (solid f64, dashed f32)",
    )
    ax1.legend(fontsize=6, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.13))  # below: no line hidden
    scaling = [r for r in rows if r.get("kind") == "scaling"]
    for name, prec in sorted({(r["device_name"], r["precision"]) for r in scaling}):
        pts = sorted(
            (r["n_nodes"], r["seconds_per_step"]) for r in scaling if (r["device_name"], r["precision"]) == (name, prec)
        )
        fit = fit_exponent(*zip(*pts))
        (line,) = ax2.plot(*zip(*pts), "o", ms=4, label=f"{name[:18]} {prec[-2:]}: N^{fit['exponent']:.2f}")
        nn = np.geomspace(pts[0][0], pts[-1][0], 50)
        ax2.plot(nn, np.exp(fit["log_prefactor"]) * nn ** fit["exponent"], ":", color=line.get_color())
    ax2.set(
        xscale="log",
        yscale="log",
        xlabel="nodes N",
        ylabel="seconds per RK4 step",
        title="RK4 step, stiff sheet (fit over N >= 2000)",
    )
    ax2.legend(fontsize=7)
    for ax in (ax1, ax2):
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    print(f"wrote {out}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--precision", default="float64,float32")
    ap.add_argument("--threads", default="1,2", help="CPU thread counts for the n = 20 step times")
    ap.add_argument("--batches", default=None, help="ensemble sizes (default: 1,16,64,256 on CUDA, 1,4,16 on the CPU)")
    ap.add_argument("--sizes", default=None, help="node counts of the scaling series")
    ap.add_argument("--budget", type=float, default=8.0, help="seconds per timed series at most")
    ap.add_argument("--skip", default="", help="comma-separated parts to skip: steps, ensembles, scaling")
    ap.add_argument(
        "--ensemble-kinds",
        default="flexible-norep:100000,flexible:16",
        help="scene kinds of the ensemble series, each with the largest batch to time",
    )
    ap.add_argument(
        "--ensemble-variants",
        default="auto",
        help=f"CUDA ensemble paths to time, comma-separated: {', '.join(ENSEMBLE_VARIANTS)}",
    )
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--plot", nargs="+", metavar=("PNG", "JSON"), help="write the scaling plot from JSON files and exit"
    )
    args = ap.parse_args(argv)
    if args.plot:
        plot(args.plot[0], args.plot[1:])
        return 0
    wp.init()
    device = args.device
    is_cuda = wp.get_device(device).is_cuda
    info = machine_info([device])
    log = lambda msg: print(msg, flush=True)  # noqa: E731
    log(
        f"{info['date']}  {info['cpu']} ({info['cpu_count']} cores, load {info['load_average'][0]:.1f})  "
        f"warp {info['warp']}  device {info['devices']}"
    )
    threads_list = [1] if is_cuda else [int(t) for t in args.threads.split(",")]
    batches = (
        [int(b) for b in args.batches.split(",")] if args.batches else ([1, 16, 64, 256] if is_cuda else [1, 4, 16])
    )
    sizes = (
        [int(s) for s in args.sizes.split(",")]
        if args.sizes
        else ([841, 4141, 16381, 40000, 65161, 99905] if is_cuda else [221, 841, 2113, 3281, 5101])
    )
    skip = set(filter(None, args.skip.split(",")))
    rows = []
    for precision in args.precision.split(","):
        if "steps" not in skip:
            rows += bench_steps(device, precision, threads_list, log, args.budget)
            save(args.json, info, rows)  # after each part, so that a run cut short keeps what it measured
        if "ensembles" not in skip:
            kinds = [(k, int(b)) for k, b in (item.split(":") for item in args.ensemble_kinds.split(","))]
            rows += bench_ensembles(
                device,
                precision,
                batches,
                max(threads_list),
                log,
                args.budget,
                kinds,
                args.ensemble_variants.split(","),
            )
            save(args.json, info, rows)
        if "scaling" not in skip:
            rows += bench_scaling(device, precision, sizes, max(threads_list), log, args.budget)
            save(args.json, info, rows)
    if args.json:
        log(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
