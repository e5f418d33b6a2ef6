"""Speed of the regularized Stokeslet sum at the nodes, in pairs per second (N^2 per
evaluation of the sum at all N nodes divided by its time; the sum alone, without the
background flow), for every path, device and precision, against a dense NumPy
reference and pykeops measured in the same run.

    python benchmarks/stokeslet.py                       # CPU, float64 and float32, N = 841 and 2113
    python benchmarks/stokeslet.py --device cuda:0 --sizes 841,4141,16381,65161,99905 --json out.json

Paths (warpsheet/core/stokeslet_sum.py): plain (one thread per target; "nocut" = without the
far-pair shortcut, the reference every other path is checked against), blocked (CPU
SIMD blocks), pairs (the same, each block pair once), tiled (CUDA shared-memory tiles),
split (CUDA, threads per target).
CPU paths run with 1 and with --threads CPU threads. Times are medians of repeated
evaluations: on the CPU wall-clock (the CPU time per core is reported beside it, since
the machine may be shared), on CUDA a captured graph of one evaluation replayed and
timed with CUDA events. The NumPy reference builds the 3x3 G matrix per pair with scipy's
erf, in chunks of targets (memory O(chunk N)). pykeops has no erf: its formula uses
Numerical Recipes' erfc (relative error < 1.2e-7), which costs what an erf costs.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import warp as wp  # noqa: E402

wp.config.quiet = True

import warpsheet as ws  # noqa: E402
from kernels._types import types_for  # noqa: E402
from warpsheet.core.stokeslet_sum import StokesletSum  # noqa: E402
from warpsheet.io.provenance import cpu_model  # noqa: E402

KAPPA_LMIN = 2.1842
SCALARS = {"float64": wp.float64, "float32": wp.float32}
# The dense NumPy reference is the slowest path by far (docs/performance.md#cpu-the-stokeslet-sum):
# stop before it dominates the run.
NUMPY_MAX_N = 2200
KEOPS_MAX_N = {"cpu": 2200, "cuda": 20_000}
SPLIT_MAX_N = 20_000  # default --split-max-n: the split path is timed up to this N


def disc_n_for(nodes: int) -> int:
    """Subdivision n of the reference disc with about `nodes` nodes (2n^2 + 2n + 1)."""
    return max(1, round((-2 + math.sqrt(4 - 8 * (1 - nodes))) / 4))


def sample_state(n: int, seed: int = 0):
    """A deformed disc (stretched, bumped out of plane, noisy) and random nodal forces."""
    rng = np.random.default_rng(seed)
    mesh = ws.disc(n)
    x = mesh.vertices * [1.4, 1.0, 0.8]
    x[:, 1] = 0.2 * np.cos(1.7 * x[:, 0]) * np.sin(1.1 * x[:, 2])
    x += 0.1 * mesh.l_min * rng.standard_normal(x.shape)
    return mesh, x, rng.standard_normal(x.shape), KAPPA_LMIN / mesh.l_min


def numpy_velocity(x: np.ndarray, f: np.ndarray, k: float, chunk_bytes: float = 2e8) -> np.ndarray:
    """Dense reference: G_k(x_i - x_j) as 3x3 blocks (scipy erf), applied to f, by target chunks."""
    from scipy.special import erf

    n = len(x)
    out = np.empty_like(x)
    chunk = max(1, int(chunk_bytes // (n * 9 * 8 * 3)))
    eye = np.eye(3)
    for a in range(0, n, chunk):
        d = x[a : a + chunk, None, :] - x[None, :, :]
        r = np.linalg.norm(d, axis=2)
        safe = np.where(r > 0, r, 1.0)
        dd = d[..., :, None] * d[..., None, :] / safe[..., None, None] ** 2
        a_ = erf(k * safe) / (8 * np.pi * safe)
        b_ = k * np.exp(-((k * safe) ** 2)) / (4 * np.pi**1.5)
        g = (a_ + b_)[..., None, None] * eye + (a_ - b_)[..., None, None] * dd
        g[r == 0] = k / (2 * np.pi**1.5) * eye
        out[a : a + chunk] = np.einsum("tjab,jb->ta", g, f)
    return out


def keops_velocity(x, f, k, lazy):
    """The regularized Stokeslet sum as a KeOps reduction (`lazy`: a pykeops LazyTensor class).
    x, f: (N,3) arrays or tensors; the self pair is completed outside (KeOps' rsqrt(0) = 0)."""
    xi, xj, fj = lazy(x[:, None, :]), lazy(x[None, :, :]), lazy(f[None, :, :])
    d = xi - xj
    r2 = (d**2).sum(-1)
    inv_r = r2.rsqrt()
    kr = k * r2 * inv_r
    t = 1.0 / (1.0 + 0.5 * kr)
    poly = -1.26551223 + t * (
        1.00002368
        + t
        * (
            0.37409196
            + t
            * (
                0.09678418
                + t
                * (
                    -0.18628806
                    + t * (0.27886807 + t * (-1.13520398 + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277))))
                )
            )
        )
    )
    erf = 1.0 - t * (poly - kr**2).exp()
    a = erf * inv_r * (1.0 / (8 * math.pi))
    b = k * (-(kr**2)).exp() * (1.0 / (4 * math.pi**1.5))
    v = ((a + b) * fj + ((a - b) * (d | fj) * inv_r * inv_r) * d).sum(dim=1)
    return v + (k / (4 * math.pi**1.5)) * f  # r -> 0 limit of the erf term, which rsqrt(0) = 0 dropped


def keops_backend(device: str):
    """(prepare(x, f, k) -> (call() -> result, to_numpy(result)), description), or (None, reason)."""
    try:
        import pykeops

        pykeops.set_verbose(False)
        if device == "cpu":
            from pykeops.numpy import LazyTensor

            def prepare(x, f, k):
                return (lambda: keops_velocity(x, f, k, LazyTensor)), np.asarray

            return prepare, f"pykeops {pykeops.__version__} (numpy, CPU)"
        import torch
        from pykeops.torch import LazyTensor

        def prepare(x, f, k):
            xt, ft = torch.as_tensor(x, device="cuda"), torch.as_tensor(f, device="cuda")

            def call():
                out = keops_velocity(xt, ft, k, LazyTensor)
                torch.cuda.synchronize()
                return out

            return call, lambda out: out.cpu().numpy()

        return prepare, f"pykeops {pykeops.__version__} (torch {torch.__version__}, CUDA)"
    except Exception as exc:  # not installed, or its compiler failed
        return None, f"pykeops unavailable: {type(exc).__name__}: {str(exc).splitlines()[0][:160] if str(exc) else ''}"


def median_time_cpu(fn, repeats: int, budget: float) -> tuple[float, float]:
    """(median wall seconds, median CPU seconds per call) of fn(), after one warm-up call."""
    fn()
    wall, cpu = [], []
    start = time.perf_counter()
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
        if time.perf_counter() - start > budget and len(wall) >= 3:
            break
    return statistics.median(wall), statistics.median(cpu)


def median_time_cuda(fn, device, repeats: int, budget: float = 1.0) -> float:
    """Median seconds per call of fn() captured in a CUDA graph and replayed, timed by CUDA
    events; each sample averages enough replays to last ~20 ms, and all samples ~`budget` s."""
    fn()
    wp.synchronize_device(device)
    with wp.ScopedCapture(device=device) as capture:
        fn()
    graph = capture.graph

    def replay(count: int) -> float:
        e0, e1 = wp.Event(device, enable_timing=True), wp.Event(device, enable_timing=True)
        wp.record_event(e0)
        for _ in range(count):
            wp.capture_launch(graph)
        wp.record_event(e1)
        wp.synchronize_event(e1)
        return wp.get_event_elapsed_time(e0, e1) * 1e-3 / count

    first = replay(1)
    inner = int(min(50, max(1, 0.02 / first)))
    samples = max(3, min(repeats, int(budget / (inner * first))))
    return statistics.median(replay(inner) for _ in range(samples))


def machine_info(devices: list[str]) -> dict:
    info = {
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.executable).name] + sys.argv),
        "host": platform.node(),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
        "python": platform.python_version(),
        "warp": wp.__version__,
        "numpy": np.__version__,
        "devices": {d: wp.get_device(d).name for d in devices},
    }
    return info


def bench_device(
    device: str,
    precision: str,
    sizes: list[int],
    threads: int,
    repeats: int,
    budget: float,
    split_threads: list[int],
    keops,
    log,
    warp_paths: bool = True,
    outside: bool = True,
    tiles: tuple[int, ...] = (64,),
    split_max_n: int = SPLIT_MAX_N,
) -> list[dict]:
    """Time every Warp path (warp_paths) and/or the outside references (outside: NumPy, pykeops)
    at each size; errors are against the shortcut-free plain kernel on the same device."""
    scalar = SCALARS[precision]
    t = types_for(scalar)
    rows = []
    is_cuda = wp.get_device(device).is_cuda
    for nodes in sizes:
        mesh, xn, fn_, k = sample_state(disc_n_for(nodes))
        n = mesh.n_nodes
        pairs = float(n) * n
        x = wp.array(xn, dtype=t.vec3, device=device)
        f = wp.array(fn_, dtype=t.vec3, device=device)
        one = StokesletSum(scalar, 1, mesh.vertices, k, device, cpu_threads=1, method="plain")
        many = (
            StokesletSum(scalar, 1, mesh.vertices, k, device, cpu_threads=threads, method="plain")
            if not is_cuda
            else one
        )

        variants = [("plain-nocut", one, "plain", 1e30, None), ("plain", one, "plain", None, None)]
        if is_cuda:
            for size in tiles:
                summer = StokesletSum(scalar, 1, mesh.vertices, k, device, method="tiled", tile=size)
                variants.append((f"tiled{size}", summer, "tiled", None, None))
            if n <= split_max_n:
                variants += [(f"split{p}", one, "split", None, p) for p in split_threads]
        else:
            if threads > 1:
                variants.append((f"plain-{threads}t", many, "plain", None, None))
            variants.append(("blocked", one, "blocked", None, None))
            if threads > 1:
                variants.append((f"blocked-{threads}t", many, "blocked", None, None))
            variants.append(("pairs", one, "pairs", None, None))
            if threads > 1:
                variants.append((f"pairs-{threads}t", many, "pairs", None, None))

        reference = None
        if not warp_paths:
            v = wp.zeros_like(x)
            one(x, f, v, far_cut=1e30)
            reference = v.numpy().astype(np.float64)
            variants = []
        for name, summer, method, cut, p in variants:
            if p is not None:
                try:
                    summer.set_split_threads(p)
                except Exception as exc:
                    log(f"  {device} {precision} N={n} {name}: FAILED {type(exc).__name__}: {str(exc)[:300]}")
                    continue
            v = wp.zeros_like(x)

            def call(summer=summer, method=method, cut=cut, v=v):
                summer(x, f, v, far_cut=cut, method=method)

            try:
                if is_cuda:
                    wall = median_time_cuda(call, device, repeats)
                    cpu = None
                else:
                    wall, cpu = median_time_cpu(call, repeats, budget)
                out = v.numpy().astype(np.float64)
                v.zero_()
                call()  # once more: the same inputs must give the same bits
                repeatable = bool(np.array_equal(v.numpy().astype(np.float64), out))
            except Exception as exc:  # one broken path must not cost the others
                log(f"  {device} {precision} N={n} {name}: FAILED {type(exc).__name__}: {str(exc)[:300]}")
                continue
            if reference is None:
                reference = out
            err = float(np.abs(out - reference).max() / np.abs(reference).max())
            row = dict(
                device=device,
                device_name=wp.get_device(device).name,
                precision=precision,
                n_nodes=n,
                path=name,
                threads=summer.cpu_threads,
                seconds=wall,
                pairs_per_s=pairs / wall,
                rel_err_vs_plain_nocut=err,
                repeatable=repeatable,
            )
            if cpu is not None:
                row["cpu_seconds"] = cpu
                row["pairs_per_cpu_s"] = pairs / cpu
            rows.append(row)
            log(
                f"  {device} {precision} N={n:6d} {name:14s} {wall * 1e3:9.3f} ms  {pairs / wall:9.3g} pairs/s  "
                f"err {err:.1e}{'' if repeatable else '  NOT REPEATABLE'}"
            )

        # Outside references, same state, same machine, same run.
        extra = []
        if not outside:
            continue
        if precision == "float64" and n <= NUMPY_MAX_N:
            wall, _ = median_time_cpu(lambda: numpy_velocity(xn, fn_, k), 3, budget)
            ref_np = numpy_velocity(xn, fn_, k)
            extra.append(("numpy-dense", wall, ref_np))
        kdev = "cuda" if is_cuda else "cpu"
        if keops[0] is not None and n <= KEOPS_MAX_N[kdev]:
            cast = np.float64 if precision == "float64" else np.float32
            try:
                kcall, to_numpy = keops[0](xn.astype(cast), fn_.astype(cast), k)
                wall, _ = median_time_cpu(kcall, max(3, repeats // 2), budget)
                extra.append(("pykeops", wall, to_numpy(kcall()).astype(np.float64)))
            except Exception as exc:
                log(
                    f"  pykeops failed at N={n}: {type(exc).__name__}: {str(exc).splitlines()[0][:200] if str(exc) else ''}"
                )
        for name, wall, out in extra:
            err = float(np.abs(out - reference).max() / np.abs(reference).max())
            rows.append(
                dict(
                    device="cpu" if name == "numpy-dense" else kdev,
                    device_name=name,
                    precision=precision,
                    n_nodes=n,
                    path=name,
                    threads=1,
                    seconds=wall,
                    pairs_per_s=pairs / wall,
                    rel_err_vs_plain_nocut=err,
                )
            )
            log(f"  {name} {precision} N={n:6d} {wall * 1e3:9.3f} ms  {pairs / wall:9.3g} pairs/s  err {err:.1e}")
    return rows


def add_ratios(rows: list[dict]) -> None:
    """Speed-ups over the outside references measured in the same run (same N and precision)."""
    for row in rows:
        for ref_name in ("numpy-dense", "pykeops"):
            ref = [
                r
                for r in rows
                if r["path"] == ref_name and r["n_nodes"] == row["n_nodes"] and r["precision"] == row["precision"]
            ]
            if ref and row["path"] not in ("numpy-dense", "pykeops"):
                row[f"x_{ref_name.split('-')[0]}"] = row["pairs_per_s"] / ref[0]["pairs_per_s"]


def print_table(rows: list[dict]) -> None:
    print(
        f"\n{'device':8s} {'prec':7s} {'N':>6s} {'path':14s} {'thr':>3s} {'ms':>10s} {'pairs/s':>10s} "
        f"{'x numpy':>8s} {'x keops':>8s} {'err':>8s}"
    )
    for r in rows:
        xn = f"{r['x_numpy']:.0f}" if "x_numpy" in r else "-"
        xk = f"{r['x_pykeops']:.1f}" if "x_pykeops" in r else "-"
        print(
            f"{r['device']:8s} {r['precision']:7s} {r['n_nodes']:6d} {r['path']:14s} {r['threads']:3d} "
            f"{r['seconds'] * 1e3:10.3f} {r['pairs_per_s']:10.3g} {xn:>8s} {xk:>8s} {r['rel_err_vs_plain_nocut']:8.1e}"
        )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu", help="cpu, cuda:0, or all (every Warp device)")
    ap.add_argument("--precision", default="float64,float32")
    ap.add_argument("--sizes", default=None, help="node counts (nearest reference disc), comma separated")
    ap.add_argument("--threads", type=int, default=2, help="CPU threads of the threaded paths")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--budget", type=float, default=20.0, help="seconds per CPU measurement at most")
    ap.add_argument("--split-threads", default="32,64", help="threads per target tried on the CUDA split path")
    ap.add_argument("--tiles", default="64,128", help="sources per shared-memory tile tried on the CUDA tiled path")
    ap.add_argument("--split-max-n", type=int, default=SPLIT_MAX_N, help="largest N the CUDA split path is timed at")
    ap.add_argument("--no-keops", action="store_true")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    wp.init()
    devices = [d.alias for d in wp.get_devices()] if args.device == "all" else [args.device]
    log = lambda msg: print(msg, flush=True)  # noqa: E731
    info = machine_info(devices)
    log(
        f"{info['date']}  {info['cpu']} ({info['cpu_count']} cores, load {info['load_average'][0]:.1f})  "
        f"warp {info['warp']}  devices {info['devices']}"
    )
    rows = []
    for device in devices:
        is_cuda = wp.get_device(device).is_cuda
        sizes = (
            [int(s) for s in args.sizes.split(",")]
            if args.sizes
            else ([841, 4141, 16381, 65161] if is_cuda else [841, 2113])
        )
        keops = (None, "disabled") if args.no_keops else keops_backend("cuda" if is_cuda else "cpu")
        info.setdefault("keops", {})[device] = keops[1]
        log(f"{device}: {keops[1]}")
        split = [int(p) for p in args.split_threads.split(",")]
        # Warp paths first, outside references last: a run cut short loses the references, not ours.
        for warp_paths, outside in ((True, False), (False, True)):
            for precision in args.precision.split(","):
                rows += bench_device(
                    device,
                    precision,
                    sizes,
                    args.threads,
                    args.repeats,
                    args.budget,
                    split,
                    keops,
                    log,
                    warp_paths=warp_paths,
                    outside=outside,
                    tiles=tuple(int(t) for t in args.tiles.split(",")),
                    split_max_n=args.split_max_n,
                )
                add_ratios(rows)
                save(args.json, info, rows)  # after each series, so that a run cut short keeps what it measured
    print_table(rows)
    if args.json:
        log(f"wrote {args.json}")
    return 0


def save(path: str | None, info: dict, rows: list[dict]) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps({"meta": info, "results": rows}, indent=1))


if __name__ == "__main__":
    raise SystemExit(main())
