"""Fault test: real runs killed with SIGKILL at random moments, then resumed.

Each trial starts `warpsheet run` in a subprocess, kills it with SIGKILL, checks
that the run file still opens with a checkpoint, resumes it with
`warpsheet run --resume`, and compares every output array with an uninterrupted
reference run, bit for bit. Kills come in three kinds:

- random: at a uniformly random moment of the run (after the run file exists);
- in-commit: as soon as a checkpoint commit's temporary copy appears, so the
  kill lands while a checkpoint is being written (counted as such only if the
  temporary is still there after the kill, i.e. the rename had not happened);
- twice: a random kill, then an in-commit kill of the resumed run (often during
  the resume's own first commit, which drops the frames past the checkpoint),
  then a resume.

    python benchmarks/faults.py                  # until 24 kills, n = 8, about 6 minutes on 2 CPU cores
    python benchmarks/faults.py --kills 30 --n 6 --json faults.json
    python benchmarks/faults.py --inplace-control 40   # negative control: h5py appends in place
    python benchmarks/faults.py --kills 0 --bitflips 3000 --writers 4 --writer-trials 6 --disk-full 6

The last line runs the file and machine faults of benchmarks/faults_files.py instead of
kills: single-bit flips of the reference run file (each refused or harmless), concurrent
writers of one run file (one wins, the others exit 2), and a disk filling up mid-run
(a 2 MiB tmpfs: root only, skipped otherwise).

It prints one line per trial and a summary: how many kills, how many during a
checkpoint write, how many files were unreadable, how many resumed, how many
were bit-identical to the reference.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from warpsheet.io import atomic, checkpoint  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import faults_files  # noqa: E402

DATASETS = (
    "trajectory/strain",
    "trajectory/positions",
    "observables/strain",
    "observables/half_length",
    "observables/dipole",
    "observables/dipole_eigenvalues",
)


def scene_toml(n: int, strain: float, checkpoint_every: int) -> str:
    # A flexible sheet: elastic, bending and repulsion kernels, a random start from the seed.
    # Fixed RK4 steps, so that checkpoint_every (in steps) falls at the same strains in every trial.
    return f"""ca = 0.3
kb = 0.01
integrator = "rk4"
strain = {strain}
output_every = 0.05
steady_tol = 0.0
seed = 7
perturb = 0.001
perturb_inplane = 0.001
checkpoint_every = {checkpoint_every}
checkpoint_seconds = 0.5

[mesh]
n = {n}
"""


def start(args: list[str], capture: bool = False) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "warpsheet", "run", "--quiet", *args],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE if capture else subprocess.DEVNULL,
        text=True,
    )


def temporaries(path: Path, pid: int | None = None) -> list[Path]:
    """Commit temporaries beside `path` (of process `pid` only, if given)."""
    prefix = f".{path.name}.commit-" + ("" if pid is None else f"{pid}.")
    return [p for p in path.parent.iterdir() if p.name.startswith(prefix)]


def wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120.0) -> bool:
    """Wait until the run file exists (True) or the process has ended (False)."""
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None or time.monotonic() - t0 > timeout:
            return False
        time.sleep(0.005)
    return True


def kill_at_random(proc: subprocess.Popen, path: Path, delay: float) -> dict:
    if not wait_for(path, proc):
        return {"killed": False}
    t0 = time.monotonic()
    while time.monotonic() - t0 < delay:
        if proc.poll() is not None:
            return {"killed": False}
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return {"killed": True, "in_commit": bool(temporaries(path, proc.pid)), "after": round(delay, 3)}


def kill_in_commit(proc: subprocess.Popen, path: Path, delay: float) -> dict:
    """Kill as soon as a commit's temporary copy shows up after `delay` seconds."""
    if not wait_for(path, proc):
        return {"killed": False}
    t0 = time.monotonic()
    while True:
        if proc.poll() is not None:
            return {"killed": False}
        if time.monotonic() - t0 >= delay and temporaries(path, proc.pid):
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return {
                "killed": True,
                "in_commit": bool(temporaries(path, proc.pid)),
                "after": round(time.monotonic() - t0, 3),
            }
        time.sleep(0.0005)


def inspect(path: Path) -> dict:
    """Can the killed run's file be read, and where is its checkpoint?"""
    try:
        ckpt = checkpoint.read(path)
        return {"readable": True, "checkpoint_step": ckpt.step, "frames": ckpt.frames}
    except Exception as exc:  # any failure to read counts as an unreadable file
        return {"readable": False, "error": str(exc)[:200]}


def arrays(path: Path) -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as f:
        return {key: f[key][()] for key in DATASETS}


def identical(path: Path, reference: dict[str, np.ndarray]) -> bool:
    got = arrays(path)
    return all(got[k].shape == reference[k].shape and np.array_equal(got[k], reference[k]) for k in DATASETS)


# Negative control: the obvious alternative design, appending frames to the HDF5 file in place
# and flushing after each (what RunWriter did before checkpoints), killed the same way.
INPLACE_WRITER = """
import sys, h5py
f = h5py.File(sys.argv[1], "w")
pos = f.create_dataset("positions", (0, 145, 3), maxshape=(None, 145, 3), chunks=(1, 145, 3), dtype="f8")
strain = f.create_dataset("strain", (0,), maxshape=(None,), dtype="f8")
i = 0
while True:
    pos.resize(i + 1, axis=0); pos[i] = i
    strain.resize(i + 1, axis=0); strain[i] = i
    f.attrs["frames"] = i + 1
    f.flush()
    i += 1
"""


def inplace_control(kills: int, work: Path, rng) -> dict:
    unreadable = inconsistent = 0
    for k in range(kills):
        path = work / f"inplace{k}.h5"
        proc = subprocess.Popen([sys.executable, "-c", INPLACE_WRITER, str(path)])
        wait_for(path, proc)
        time.sleep(0.3 + float(rng.uniform(0.0, 0.5)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        try:
            with h5py.File(path, "r") as f:
                n = f["positions"].shape[0]
                f["positions"][n - 1]
                inconsistent += int(f["strain"].shape[0] != n or f.attrs.get("frames") != n)
        except Exception:  # any failure to read counts as an unreadable file
            unreadable += 1
        path.unlink(missing_ok=True)
    return {"kills": kills, "unreadable": unreadable, "readable_but_inconsistent": inconsistent}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kills", type=int, default=24, help="run trials until this many kills have happened")
    ap.add_argument("--n", type=int, default=8, help="mesh.n of the reference disc")
    ap.add_argument("--strain", type=float, default=0.5)
    ap.add_argument("--checkpoint-every", type=int, default=50, help="steps between checkpoints")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--json", help="also write the trial records here")
    ap.add_argument("--workdir", help="where the run files go (default: a temporary directory)")
    ap.add_argument(
        "--bitflips", type=int, default=0, metavar="N", help="flip N random single bits of the reference file"
    )
    ap.add_argument("--writers", type=int, default=0, metavar="K", help="start K writers of one run file at once")
    ap.add_argument("--writer-trials", type=int, default=5)
    ap.add_argument("--disk-full", type=int, default=0, metavar="T", help="fill a 2 MiB tmpfs mid-run, T times (root)")
    ap.add_argument(
        "--inplace-control",
        type=int,
        default=0,
        metavar="KILLS",
        help="only run the negative control: an in-place appending h5py writer killed KILLS times",
    )
    args = ap.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    work = Path(args.workdir or tempfile.mkdtemp(prefix="warpsheet-faults-"))
    work.mkdir(parents=True, exist_ok=True)
    if args.inplace_control:
        result = inplace_control(args.inplace_control, work, rng)
        print("in-place writer: " + ", ".join(f"{k} = {v}" for k, v in result.items()))
        return 0
    scene = work / "scene.toml"
    scene.write_text(scene_toml(args.n, args.strain, args.checkpoint_every))

    ref = work / "reference.h5"
    t0 = time.monotonic()
    proc = start([str(scene), "--out", str(ref), "--overwrite"], capture=True)
    wait_for(ref, proc)
    t_file = time.monotonic()
    if proc.wait() != 0:
        print(proc.stderr.read(), file=sys.stderr)
        return 1
    run_seconds = time.monotonic() - t_file
    reference = arrays(ref)
    print(
        f"reference: mesh n = {args.n}, strain {args.strain}, {reference['trajectory/strain'].shape[0]} frames, "
        f"checkpoint every {args.checkpoint_every} steps; {time.monotonic() - t0:.1f} s in all, "
        f"{run_seconds:.1f} s after the run file appeared; work dir {work}",
        flush=True,
    )

    # Commit cost: one atomic update (copy, write, fsync, rename) of a file of the reference's size.
    probe = work / "commit-probe.h5"
    probe.write_bytes(ref.read_bytes())
    t_commit = time.perf_counter()
    for _ in range(20):
        with atomic.atomic_update(probe) as f:
            f.attrs["probe"] = time.time()
    commit_ms = (time.perf_counter() - t_commit) / 20 * 1e3
    print(f"one commit of a {probe.stat().st_size / 1024:.0f} KiB run file: {commit_ms:.1f} ms", flush=True)
    probe.unlink()

    extra = {}
    if args.bitflips:
        extra["bit_flips"] = faults_files.bit_flips(ref, args.bitflips, rng, work)
        print(
            "bit flips: " + ", ".join(f"{k} = {v}" for k, v in extra["bit_flips"].items() if k != "examples"),
            flush=True,
        )
        for example in extra["bit_flips"]["examples"]:
            print(f"  bit {example['bit']}: {example['outcome']} {example.get('why', '')}", flush=True)
    if args.writers:
        extra["concurrent_writers"] = faults_files.concurrent_writers(
            scene, reference, args.writers, args.writer_trials, work, start, identical
        )
        print(
            "concurrent writers: "
            + ", ".join(f"{k} = {v}" for k, v in extra["concurrent_writers"].items() if k != "records"),
            flush=True,
        )
    if args.disk_full:
        extra["disk_full"] = faults_files.disk_full(
            scene, reference, args.disk_full, rng, work, start, identical, run_seconds
        )
        print(
            "disk full: " + ", ".join(f"{k} = {v}" for k, v in extra["disk_full"].items() if k != "records"), flush=True
        )
    if extra and not args.kills:
        if args.json:
            Path(args.json).write_text(json.dumps({**extra, "args": vars(args)}, indent=1))
        flips = extra.get("bit_flips", {})
        bad = flips.get("traceback", 0) + flips.get("crash", 0) + flips.get("silently different", 0)
        writers = extra.get("concurrent_writers", {})
        bad += writers.get("trials", 0) - writers.get("one_winner", 0)
        full = extra.get("disk_full", {})
        bad += full.get("other_exit", 0) + full.get("tracebacks", 0)
        return 0 if bad == 0 else 1

    kinds = ["random", "in-commit", "twice", "in-commit"]
    records = []
    trial = 0
    while sum(k["killed"] for r in records for k in r["kills"]) < args.kills and trial < 2 * args.kills:
        kind = kinds[trial % len(kinds)]
        path = work / f"trial{trial:02d}.h5"
        for p in [path, *temporaries(path)]:
            p.unlink(missing_ok=True)
        record = {"trial": trial, "kind": kind, "kills": []}
        proc = start([str(scene), "--out", str(path)])
        delay = float(rng.uniform(0.0, 0.9 * run_seconds))
        kill = kill_in_commit(proc, path, delay) if kind == "in-commit" else kill_at_random(proc, path, delay)
        kill.update(inspect(path) if path.exists() else {"readable": False, "error": "no run file"})
        record["kills"].append(kill)
        if kind == "twice" and kill["killed"] and kill["readable"]:
            proc = start(["--resume", str(path)])
            second = kill_in_commit(proc, path, float(rng.uniform(0.0, 0.5 * run_seconds)))
            second.update(inspect(path))
            record["kills"].append(second)
        resumed = subprocess.run(
            [sys.executable, "-m", "warpsheet", "run", "--quiet", "--resume", str(path)],
            cwd=REPO,
            capture_output=True,
            text=True,
        )
        record["resume_rc"] = resumed.returncode
        record["resumed"] = resumed.returncode == 0
        record["identical"] = record["resumed"] and identical(path, reference)
        record["leftover_temporaries"] = len(temporaries(path))
        if not record["resumed"]:
            record["resume_error"] = resumed.stderr.strip().splitlines()[-1:] if resumed.stderr else []
        records.append(record)
        ks = "; ".join(
            (
                f"killed {k['after']:.2f} s in"
                + (" [during a checkpoint write]" if k["in_commit"] else "")
                + (
                    f", file readable, checkpoint at step {k['checkpoint_step']}"
                    if k["readable"]
                    else ", FILE UNREADABLE"
                )
            )
            if k["killed"]
            else "finished before the kill"
            for k in record["kills"]
        )
        print(
            f"trial {trial:2d} {kind:9s}: {ks}; resume rc {record['resume_rc']}, "
            f"{'bit-identical' if record['identical'] else 'DIFFERENT'}",
            flush=True,
        )
        path.unlink(missing_ok=True)
        trial += 1

    kills = [k for r in records for k in r["kills"] if k["killed"]]
    summary = {
        "trials": len(records),
        "kills": len(kills),
        "kills_during_checkpoint_write": sum(k["in_commit"] for k in kills),
        "unreadable_files": sum(not k["readable"] for k in kills),
        "resumed": sum(r["resumed"] for r in records),
        "bit_identical": sum(r["identical"] for r in records),
        "leftover_temporaries": sum(r["leftover_temporaries"] for r in records),
        "commit_ms": round(commit_ms, 1),
    }
    print("summary: " + ", ".join(f"{k} = {v}" for k, v in summary.items()))
    if args.json:
        Path(args.json).write_text(json.dumps({"summary": summary, "trials": records, "args": vars(args)}, indent=1))
    ok = summary["unreadable_files"] == 0 and summary["bit_identical"] == summary["trials"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
