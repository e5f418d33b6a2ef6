"""What a new user waits for: `warpsheet --help`, `--version`, `run --help`, a bad-input
error, the main job (`warpsheet run --out run.h5`, the embedded default) with a warm and
with a cold Warp kernel cache, and `warpsheet warmup` on a cold cache. Each is timed idle
and again while a second process keeps one core busy (the machine is 2-core and shared),
and the table says which.

    python benchmarks/first_hour.py                 # everything, about 10 minutes on 2 cores
    python benchmarks/first_hour.py --skip cold     # no cold-cache runs (the slow part)
    python benchmarks/first_hour.py --main-repeats 3 --json first_hour.json

Commands run as subprocesses of this interpreter (`python -m warpsheet`), in a scratch
directory; wall times are medians of --repeats runs (main job and warmup: of
--main-repeats runs, every run listed too). The main job's own closing lines give its
compile time and its run time without compilation; they are reported beside. The load
average is recorded before and after each main job.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def burn(stop) -> None:
    """Keep one core busy until `stop` is set (the 'second process' of a shared machine)."""
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x += 1


def timed(argv: list[str], cwd: Path, env: dict) -> tuple[float, subprocess.CompletedProcess]:
    """Wall seconds of `python -m warpsheet ARGV`; the run's CPU seconds (user + sys) go to done.cpu_seconds."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "warpsheet", *argv], cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    done.cpu_seconds = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, done


def main_job(cwd: Path, env: dict) -> dict:
    for f in cwd.glob("run.*"):
        f.unlink()
    wall, done = timed(["run", "--out", "run.h5", "--quiet"], cwd, env)
    if done.returncode != 0:
        raise RuntimeError(f"main job failed ({done.returncode}): {done.stderr[-2000:]}")
    err = done.stderr
    run = re.search(r"in ([\d.]+) s \(([\d.]+) ms/step", err)
    kernels = re.search(r"kernels ready in ([\d.]+) s", err)
    shape = re.search(r"shape of the last frame: (.*)", err)
    stop = re.search(r"done: (.*?) at strain ([\d.]+) after (\d+) steps", err)
    half = re.search(r"half-length ([\d.]+)", err)
    return dict(
        wall_seconds=wall,
        cpu_seconds=done.cpu_seconds,
        half_length=half.group(1),
        run_seconds=float(run.group(1)),
        ms_per_step=float(run.group(2)),
        kernel_seconds=float(kernels.group(1)),
        stop=stop.group(1),
        strain=float(stop.group(2)),
        steps=int(stop.group(3)),
        shape=shape.group(1) if shape else "?",
    )


def median_row(runs: list[dict]) -> dict:
    """Medians of the numeric fields over runs, with every run's wall time and load kept."""
    row = {key: statistics.median(r[key] for r in runs) for key in runs[0] if isinstance(runs[0][key], float | int)}
    row.update({key: runs[0][key] for key in runs[0] if isinstance(runs[0][key], str)})
    row["runs"] = len(runs)
    row["wall_each"] = [round(r["wall_seconds"], 2) for r in runs]
    row["load_each"] = [r["load"] for r in runs]
    return row


def with_load(fn):
    before = os.getloadavg()[0]
    row = fn()
    row["load"] = (round(before, 2), round(os.getloadavg()[0], 2))
    return row


def measure(label: str, skip: set, repeats: int, main_repeats: int, cache: Path, work: Path) -> list[dict]:
    # PYTHONPATH: the checkout this script is in, not whatever warpsheet the interpreter has installed.
    env = {**os.environ, "WARP_CACHE_PATH": str(cache), "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)}
    rows = []
    for name, argv in (
        ("--help", ["--help"]),
        ("--version", ["--version"]),
        ("run --help", ["run", "--help"]),
        ("bad input", ["run", "--set", "ca=-1", "--out", "bad.h5"]),
    ):
        times = [timed(argv, work, env)[0] for _ in range(repeats)]
        rows.append(dict(load=label, what=name, wall_seconds=statistics.median(times)))
        print(f"{label:>9}  {name:<12} {rows[-1]['wall_seconds']:.2f} s", flush=True)
    if "cold" not in skip:
        runs = [
            with_load(lambda: main_job(work, {**env, "WARP_CACHE_PATH": tempfile.mkdtemp(prefix="warp-cold-")}))
            for _ in range(main_repeats)
        ]
        rows.append(dict(load=label, what="main job, cold cache", **median_row(runs)))
        print(f"{label:>9}  main job, cold cache: {rows[-1]}", flush=True)

        def warmup():
            wall, done = timed(
                ["warmup", "--quiet"], work, {**env, "WARP_CACHE_PATH": tempfile.mkdtemp(prefix="warp-cold-")}
            )
            if done.returncode != 0:
                raise RuntimeError(f"warmup failed ({done.returncode}): {done.stderr[-2000:]}")
            return dict(wall_seconds=wall, summary=done.stderr.strip().splitlines()[0])

        runs = [with_load(warmup) for _ in range(main_repeats)]
        rows.append(dict(load=label, what="warmup, cold cache", **median_row(runs)))
        print(f"{label:>9}  warmup, cold cache: {rows[-1]}", flush=True)
    if "warm" not in skip:
        main_job(work, env)  # fills the cache if it was empty
        runs = [with_load(lambda: main_job(work, env)) for _ in range(main_repeats)]
        rows.append(dict(load=label, what="main job, warm cache", **median_row(runs)))
        print(f"{label:>9}  main job, warm cache: {rows[-1]}", flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5, help="runs of each quick command (median)")
    ap.add_argument("--main-repeats", type=int, default=3, help="runs of the main job and of warmup (median)")
    ap.add_argument("--skip", default="", help="comma-separated: cold, warm, loaded")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    from warpsheet.io.provenance import cpu_model

    cpu = cpu_model()
    import warp  # noqa: F401  (only for its version in the report)

    info = dict(
        date=time.strftime("%Y-%m-%dT%H:%M:%S"),
        cpu=cpu,
        cores=os.cpu_count(),
        load=os.getloadavg(),
        python=platform.python_version(),
        warp=warp.__version__,
        command=" ".join(sys.argv),
    )
    print(info, flush=True)
    work = Path(tempfile.mkdtemp(prefix="first-hour-"))
    cache = Path(tempfile.mkdtemp(prefix="warp-cache-"))
    rows = measure("idle", skip, args.repeats, args.main_repeats, cache, work)
    if "loaded" not in skip:
        stop = multiprocessing.Event()
        hog = multiprocessing.Process(target=burn, args=(stop,), daemon=True)
        hog.start()
        try:
            rows += measure("1 busy", skip, args.repeats, args.main_repeats, cache, work)
        finally:
            stop.set()
            hog.join()
    if args.json:
        Path(args.json).write_text(json.dumps({"meta": info, "results": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
