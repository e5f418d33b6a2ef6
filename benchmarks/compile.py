"""Cold compile of the Warp kernel modules the main job loads, under Warp's compile options.

Each measurement runs in a fresh process with a fresh kernel cache (WARP_CACHE_PATH =
a new temporary directory), builds the main job's model and integrator without loading
them, applies one configuration, then compiles the modules: one at a time (wall and
CPU seconds of each module) or all together over `--workers` threads (wall seconds of
the batch). After the compile it times one velocity evaluation at the main job's size
(n = 8, 145 nodes) and the Stokeslet sum at n = 20 (841 nodes), so that an option that
compiles faster but runs slower shows, and checks that the velocities equal those of
the reference configuration bit for bit (max |dv| / max |v| otherwise). Compile and
evaluation times are CPU seconds of the thread doing them (the machine is shared; CPU time
is what other processes change least), the batch time is wall-clock.

    python benchmarks/compile.py                          # every configuration, 3 repeats
    python benchmarks/compile.py --configs current,O1 --repeats 5 --json compile.json

Configurations (CONFIGS below): `current` is what the code does (one parallel batch);
`serial` the same options one module at a time (per-module times); the others change one
thing, serially: `unrolled` lets Warp unroll the lane loops of the symmetric Stokeslet
kernels again (max_unroll 16, Warp's default; the code sets 1), `O1`/`O3` Warp's
optimisation level (default O2 on the CPU), `no-pch` turns precompiled headers off,
`fast_math` turns fast math on. Backward (adjoint) code is off in every configuration:
every kernel is declared enable_backward=False and nothing uses wp.Tape.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# name -> (wp.config settings, per-kernel module options {kernel name or "*": options}, workers)
CONFIGS = {
    "serial": ({}, {}, 0),
    "current": ({}, {}, None),
    "unrolled": ({}, {"near_pairs": {"max_unroll": 16}, "far_pairs": {"max_unroll": 16}}, 0),
    "O1": ({"optimization_level": 1}, {}, 0),
    "O3": ({"optimization_level": 3}, {}, 0),
    "no-pch": ({"use_precompiled_headers": False}, {}, 0),
    "fast_math": ({}, {"*": {"fast_math": True}}, 0),
}
REFERENCE = "serial"


def child(config: str, out: str) -> None:
    """One measurement (runs in a fresh process with a fresh cache)."""
    sys.path.insert(0, str(ROOT))
    import numpy as np
    import warp as wp

    settings, options, workers = CONFIGS[config]
    from warpsheet.core.device import init_warp

    init_warp("cpu")
    for key, value in settings.items():
        setattr(wp.config, key, value)
    from warpsheet.cli.common import DEFAULT_SCENE
    from warpsheet.core import integrators, kernel_loading
    from warpsheet.core import mesh as meshes
    from warpsheet.core.engine import perturbed
    from warpsheet.core.model import Model
    from warpsheet.core.scene import MeshSpec, Scene

    scene = Scene.from_dict(Scene.parse_toml_text(DEFAULT_SCENE, "default"))
    mesh = meshes.disc(scene.mesh.n)
    model = Model([scene], mesh, "cpu", cpu_threads=2, load=False)
    integ = integrators.make(scene.integrator, model, scene.step_size(mesh.l_min), rtol=scene.rtol, atol=scene.atol)
    kernels = model.kernels() + integ.kernels_used()
    big = {"far_pairs", "near_pairs", "pack_blocks", "sum_parts"}
    names = []
    for k in kernels:
        name = k.key.split("__")[-1]
        name = name if name != "forces" else f"{k.func.__module__.split('.')[-1]}.forces"
        names.append(name)
        opts = {
            **options.get("*", {}),
            **options.get(name, {}),
            **(options.get("small", {}) if name not in big else {}),
        }
        if opts:
            k.module.options.update(opts)
            k.module.mark_modified()
    modules = kernel_loading.modules_of(kernels)
    assert len(modules) == len(kernels), "one module per kernel expected"
    assert kernel_loading.uncached(modules, "cpu") == modules, "the cache is not fresh"
    rows = []
    start, cpu_start = time.perf_counter(), time.process_time()
    if workers == 0:
        for name, m in zip(names, modules):
            w0, c0 = time.perf_counter(), time.thread_time()
            kernel_loading.load([m], "cpu", workers=0)
            rows.append(dict(module=name, wall=time.perf_counter() - w0, cpu=time.thread_time() - c0))
    else:
        kernel_loading.load(modules, "cpu", workers=workers)
    total, total_cpu = time.perf_counter() - start, time.process_time() - cpu_start  # process_time: all threads
    assert not kernel_loading.uncached(modules, "cpu")

    x = wp.array(perturbed(scene, mesh.vertices), dtype=model.types.vec3, device="cpu")
    f = wp.zeros_like(x)
    v = wp.zeros_like(x)

    def per_call(fn, repeats=200):
        """Median CPU seconds of this thread per call (one thread launches everything here, and
        CPU time is what a busy machine changes least)."""
        fn()
        times = []
        for _ in range(repeats):
            t0 = time.thread_time()
            fn()
            times.append(time.thread_time() - t0)
        return statistics.median(times)

    velocity_ms = 1e3 * per_call(lambda: model.velocity(x, f, v))
    v_main = v.numpy().copy()
    big_mesh = meshes.disc(20)
    big_model = Model([Scene(kb=1e-3, mesh=MeshSpec(n=20))], big_mesh, "cpu", cpu_threads=1)
    rng = np.random.default_rng(0)
    xb = wp.array(
        big_mesh.vertices + 0.05 * rng.standard_normal(big_mesh.vertices.shape), dtype=model.types.vec3, device="cpu"
    )
    fb = wp.array(rng.standard_normal(big_mesh.vertices.shape), dtype=model.types.vec3, device="cpu")
    vb = wp.zeros_like(xb)
    sum_ms = 1e3 * per_call(lambda: big_model.stokeslet_sum(xb, fb, vb), repeats=50)
    np.savez(out + ".npz", v_main=v_main, v_big=vb.numpy())
    Path(out).write_text(
        json.dumps(
            dict(
                config=config,
                workers=workers,
                total=total,
                total_cpu=total_cpu,
                modules=rows,
                velocity_ms_n8=velocity_ms,
                stokeslet_sum_ms_n20_1thread=sum_ms,
            )
        )
    )


def measure(config: str, scratch: Path, index: int) -> dict:
    out = scratch / f"{config}-{index}.json"
    env = {**os.environ, "WARP_CACHE_PATH": tempfile.mkdtemp(prefix="warp-cold-"), "PYTHONPATH": str(ROOT)}
    load0 = os.getloadavg()[0]
    done = subprocess.run(
        [sys.executable, __file__, "--child", config, str(out)], env=env, capture_output=True, text=True
    )
    if done.returncode != 0:
        raise RuntimeError(f"{config}: {done.stderr[-3000:]}")
    row = json.loads(out.read_text())
    row["load_before"] = load0
    row["load_after"] = os.getloadavg()[0]
    row["arrays"] = str(out) + ".npz"
    return row


def deviation(a: str, b: str) -> dict:
    import numpy as np

    ra, rb = np.load(a), np.load(b)
    out = {}
    for key in ("v_main", "v_big"):
        d = float(np.abs(ra[key] - rb[key]).max()) / float(np.abs(rb[key]).max())
        out[key] = d
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child)
        return 0
    configs = args.configs.split(",")
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        ap.error(f"--configs: unknown {', '.join(unknown)}; known: {', '.join(CONFIGS)}")
    import warp

    from warpsheet.io.provenance import cpu_model

    cpu = cpu_model()
    meta = dict(
        date=time.strftime("%Y-%m-%dT%H:%M:%S"),
        cpu=cpu,
        cores=os.cpu_count(),
        load=os.getloadavg(),
        python=platform.python_version(),
        warp=warp.__version__,
        command=" ".join(sys.argv),
    )
    print(meta, flush=True)
    scratch = Path(tempfile.mkdtemp(prefix="compile-bench-"))
    results = []
    reference = None
    if REFERENCE not in configs:
        reference = measure(REFERENCE, scratch, 0)["arrays"]
    # Interleaved repeats: a burst of load from elsewhere spreads over the configurations.
    for i in range(args.repeats):
        for config in configs:
            row = measure(config, scratch, i)
            if reference is None and config == REFERENCE:
                reference = row["arrays"]
            results.append(row)
            print(
                f"{config:>15} #{i}: batch {row['total']:.1f} s, cpu {row['total_cpu']:.1f} s, "
                f"v(n=8) {row['velocity_ms_n8']:.3f} ms, sum(n=20) {row['stokeslet_sum_ms_n20_1thread']:.3f} ms, "
                f"load {row['load_before']:.2f}-{row['load_after']:.2f}",
                flush=True,
            )
    summary = {}
    for config in configs:
        rows = [r for r in results if r["config"] == config]
        per_module = {}
        for r in rows:
            for m in r["modules"]:
                per_module.setdefault(m["module"], []).append(m)
        summary[config] = dict(
            batch_wall_median=statistics.median(r["total"] for r in rows),
            batch_wall_all=[round(r["total"], 2) for r in rows],
            cpu_sum_median=statistics.median(r["total_cpu"] for r in rows),
            modules={
                k: dict(wall=statistics.median(m["wall"] for m in v), cpu=statistics.median(m["cpu"] for m in v))
                for k, v in per_module.items()
            },
            velocity_ms_n8=statistics.median(r["velocity_ms_n8"] for r in rows),
            stokeslet_sum_ms_n20_1thread=statistics.median(r["stokeslet_sum_ms_n20_1thread"] for r in rows),
            deviation_from_reference=deviation(rows[0]["arrays"], reference),
            load=[(round(r["load_before"], 2), round(r["load_after"], 2)) for r in rows],
        )
        s = summary[config]
        print(
            f"{config:>15}: batch {s['batch_wall_median']:.1f} s (median of {len(rows)}), cpu "
            f"{s['cpu_sum_median'] if s['cpu_sum_median'] is None else round(s['cpu_sum_median'], 1)} s, "
            f"v(n=8) {s['velocity_ms_n8']:.3f} ms, sum(n=20) {s['stokeslet_sum_ms_n20_1thread']:.3f} ms, "
            f"dev {s['deviation_from_reference']}",
            flush=True,
        )
        for name, m in s["modules"].items():
            print(f"{'':>17}{name:<20} wall {m['wall']:.2f} s, cpu {m['cpu']:.2f} s")
    if args.json:
        Path(args.json).write_text(json.dumps({"meta": meta, "summary": summary, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
