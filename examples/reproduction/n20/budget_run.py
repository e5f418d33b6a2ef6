"""Run the jobs of sweep files one at a time, each within a wall-time budget, and keep each
sweep's results table current (finished runs and runs stopped by the budget alike).

    python examples/reproduction/n20/budget_run.py --out out/n20 --scale 1.0 STAGE [STAGE ...]

A STAGE is a sweep name of this directory (NAME.toml into OUT/NAME). Each job's budget is
BUDGET_MINUTES[NAME] times --scale. A run still going when its budget ends is interrupted
(SIGINT: the runner commits a checkpoint, status "interrupted") and is continued from there
by the next invocation, so calling this again with a larger --scale extends every unsettled
run instead of starting it over. Finished runs are skipped. The run files and their ids
are the ones `warpsheet sweep` uses (warpsheet.study.sweep.plan), so either tool continues
the other's runs. Ramps (sweeps with [[ramp]] tables) run whole, without a budget.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from warpsheet.study.runs import ResultsTable, is_finished, param_columns, summarize_run
from warpsheet.study.sweep import TABLE_NAME, load_sweep, plan

HERE = Path(__file__).resolve().parent
# Wall minutes per run on a shared 2-core CPU.
BUDGET_MINUTES = {
    "flexible_ca025": 12.0,
    "above_critical": 10.0,
    "taco_mesh": 8.0,
    "flexible_ca025_seeds": 4.0,
    "flexible_ca025_seeds_n20": 12.0,
    "map_compact": 3.0,
    "viscosity_stiff": 60.0,
    "stiff_ca025": 10.0,
    "taco_continue": 30.0,
    "stiff_ca04_check": 10.0,
    "kappa": 10.0,
}
# Jobs left out: the stiff sheet loses any out-of-plane perturbation, so one perturbation is enough.
SKIP = {"above_critical": lambda p: p.get("kb") == float("inf") and p.get("perturb") != 1e-3}
CHILD = (
    "import json, sys; from warpsheet.study.sweep import run_job; "
    "rows = run_job(json.loads(sys.argv[1])); print(json.dumps([r.get('status') for r in rows['runs']]))"
)


def run_within(job: dict, seconds: float) -> str:
    """Run one job in a child process; interrupt it (SIGINT, then kill) when the budget ends."""
    child = subprocess.Popen([sys.executable, "-c", CHILD, json.dumps(job)])
    try:
        child.wait(timeout=seconds)
        return "done"
    except subprocess.TimeoutExpired:
        child.send_signal(signal.SIGINT)
        try:
            child.wait(timeout=60)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        return "budget"


def write_table(out: Path, jobs: list[dict]) -> None:
    table = ResultsTable(out / TABLE_NAME)
    for job in jobs:
        if job["kind"] != "run" or not Path(job["path"]).is_file():
            continue
        try:
            row = summarize_run(job["path"])
        except Exception as exc:  # a file killed while it was created: no row yet
            print(f"budget_run: no row for {job['path']}: {exc}", file=sys.stderr)
            continue
        table.upsert(
            {
                "runs": [
                    {
                        **row,
                        "job_id": job["job_id"],
                        "label": job["label"],
                        **param_columns(job["params"]),
                        "kind": "run",
                        "ramp": "",
                        "step": -1,
                        "run_id": job["job_id"],
                    }
                ]
            }
        )
    table.save()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("stages", nargs="+", choices=sorted(BUDGET_MINUTES))
    p.add_argument("--out", default="out/n20")
    p.add_argument("--scale", type=float, default=1.0, help="multiplies every run's budget")
    p.add_argument(
        "--tables-only", action="store_true", help="run nothing: rebuild the results tables from the run files"
    )
    p.add_argument("--new-only", action="store_true", help="start the runs that have no file yet; continue none")
    p.add_argument(
        "--label", action="append", help="run only the jobs with this label (repeatable), e.g. kb=0.0003_seed=1"
    )
    args = p.parse_args(argv)
    for name in args.stages:
        spec = load_sweep(HERE / f"{name}.toml")
        out = Path(args.out) / name
        jobs = [j for j in plan(spec, out) if not SKIP.get(name, lambda _: False)(j["params"])]
        if args.tables_only:
            if not spec.ramps:
                write_table(out, jobs)
            continue
        if spec.ramps:  # cheap: the sweep itself, whole
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "warpsheet",
                    "sweep",
                    str(HERE / f"{name}.toml"),
                    "--out",
                    str(out),
                    "--workers",
                    "1",
                ],
                check=False,
            )
            continue
        for job in jobs:
            if is_finished(job["path"]) or (args.new_only and Path(job["path"]).is_file()):
                continue
            if args.label and job["label"] not in args.label:
                continue
            t0 = time.perf_counter()
            how = run_within(job, 60.0 * BUDGET_MINUTES[name] * args.scale)
            print(
                f"budget_run: {name} {job['label']}: {how} after {time.perf_counter() - t0:.0f} s",
                file=sys.stderr,
                flush=True,
            )
            write_table(out, jobs)
        write_table(out, jobs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
