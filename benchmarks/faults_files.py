"""Faults of files and machines for benchmarks/faults.py (robustness):

- bit flips: every one of a sample of single-bit flips of a real run file is read by what a
  resume and `warpsheet info` read; each must be refused (exit 2's errors) or harmless (the
  same data as the original), never a crash, a traceback or silently different data;
- concurrent writers: several `warpsheet run` processes started at once on one run file:
  exactly one writes it, the others exit 2 naming the writer, and the file is the reference;
- disk full: a small tmpfs (root only, else skipped) filled up while a run writes to it: the
  run exits 2 with a clear message, its file reads at its last commit, and once space is freed
  `warpsheet run --resume` finishes it bit-identical to the reference.

Each bit flip is checked in a child process (a crash inside HDF5 must not end the benchmark).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Run in a child per batch of flips: prints one JSON line per flip as it goes.
FLIP_CHECKER = r"""
import json, sys, warnings
import numpy as np
warnings.simplefilter("ignore")
from warpsheet.io import checkpoint
from warpsheet.io.runfile import load_run
from warpsheet.io.errors import RunFileError, CheckpointError
from warpsheet.core.scene import SceneError
original, work = sys.argv[1], sys.argv[2]
data = open(original, "rb").read()
ref_run, ref_ckpt = load_run(original), checkpoint.read(original)
def same(run, ckpt):
    arrays = ("strain", "positions", "half_length", "dipole", "dipole_eigenvalues", "triangles", "reference")
    return (all(np.array_equal(getattr(run, k), getattr(ref_run, k)) for k in arrays)
            and run.scene == ref_run.scene and np.array_equal(ckpt.positions, ref_ckpt.positions)
            and ckpt.step == ref_ckpt.step and ckpt.strain == ref_ckpt.strain and ckpt.scene == ref_ckpt.scene
            and ckpt.integrator.keys() == ref_ckpt.integrator.keys()
            and all(np.array_equal(ckpt.integrator[k], ref_ckpt.integrator[k]) for k in ckpt.integrator))
for line in sys.stdin:
    bit = int(line)
    flipped = bytearray(data)
    flipped[bit // 8] ^= 1 << (bit % 8)
    open(work, "wb").write(flipped)
    print(json.dumps({"bit": bit, "outcome": "started"}), flush=True)
    try:
        ckpt = checkpoint.read(work)
        run = load_run(work)
        outcome = "harmless" if same(run, ckpt) else "silently different"
    except (RunFileError, CheckpointError, SceneError) as exc:
        outcome, why = "refused", str(exc)
    except Exception as exc:  # a traceback for the user: counted as a defect
        outcome, why = "traceback", f"{type(exc).__name__}: {exc}"
    record = {"bit": bit, "outcome": outcome}
    if outcome != "harmless" and outcome != "silently different":
        record["why"] = why[:160]
    print(json.dumps(record), flush=True)
"""


def bit_flips(run_file: Path, flips: int, rng, work: Path) -> dict:
    """Flip `flips` distinct random bits of `run_file`, one at a time, and classify each."""
    size_bits = run_file.stat().st_size * 8
    bits = sorted(rng.choice(size_bits, size=min(flips, size_bits), replace=False).tolist())
    records, todo = [], list(bits)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    t0 = time.monotonic()
    while todo:
        proc = subprocess.run(
            [sys.executable, "-c", FLIP_CHECKER, str(run_file), str(work / "flipped.h5")],
            input="\n".join(map(str, todo)) + "\n",
            capture_output=True,
            text=True,
            env=env,
        )
        done = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
        finished = [r for r in done if r["outcome"] != "started"]
        records.extend(finished)
        started = [r["bit"] for r in done if r["outcome"] == "started"]
        if proc.returncode != 0:  # the child died on the last flip it started
            crashed = started[-1] if started else todo[0]
            records.append({"bit": crashed, "outcome": "crash", "why": f"exit {proc.returncode}: {proc.stderr[-160:]}"})
            todo = todo[todo.index(crashed) + 1 :]
        else:
            todo = []
    counts = {
        k: sum(r["outcome"] == k for r in records)
        for k in ("refused", "harmless", "silently different", "traceback", "crash")
    }
    return {
        "file_bytes": run_file.stat().st_size,
        "flips": len(records),
        **counts,
        "seconds": round(time.monotonic() - t0, 1),
        "examples": [r for r in records if r["outcome"] not in ("refused", "harmless")][:10],
    }


def concurrent_writers(scene: Path, reference: dict, writers: int, trials: int, work: Path, start, identical) -> dict:
    """`writers` processes start `warpsheet run SCENE --out SAME --overwrite` at once, `trials` times."""
    outcomes = []
    for trial in range(trials):
        path = work / f"shared{trial}.h5"
        procs = [start([str(scene), "--out", str(path), "--overwrite"], capture=True) for _ in range(writers)]
        codes, errors = [], []
        for p in procs:
            _, err = p.communicate()
            codes.append(p.returncode)
            errors.append(err.strip().splitlines()[-1] if err.strip() else "")
        losers = [e for c, e in zip(codes, errors) if c != 0]
        outcomes.append(
            {
                "trial": trial,
                "codes": codes,
                "winners": codes.count(0),
                "losers_exit_2_naming_the_writer": sum(c == 2 and "pid" in e for c, e in zip(codes, errors)),
                "tracebacks": sum("Traceback" in e for e in errors),
                "identical": path.exists() and identical(path, reference),
                "loser_message": losers[:1],
            }
        )
        path.unlink(missing_ok=True)
    return {
        "trials": trials,
        "writers": writers,
        "one_winner": sum(o["winners"] == 1 for o in outcomes),
        "losers_refused_cleanly": sum(o["losers_exit_2_naming_the_writer"] == writers - 1 for o in outcomes),
        "bit_identical": sum(o["identical"] for o in outcomes),
        "records": outcomes,
    }


def disk_full(scene: Path, reference: dict, trials: int, rng, work: Path, start, identical, run_seconds: float) -> dict:
    """Fill a 2 MiB tmpfs at a random moment of a run writing there, `trials` times (root only)."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return {"skipped": "needs root to mount a tmpfs"}
    mount = work / "tmpfs"
    mount.mkdir(exist_ok=True)
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)], capture_output=True).returncode:
        return {"skipped": "mount -t tmpfs failed (no CAP_SYS_ADMIN?)"}
    records = []
    try:
        for trial in range(trials):
            for p in mount.iterdir():
                p.unlink()
            path = mount / "run.h5"
            proc = start([str(scene), "--out", str(path)], capture=True)
            while not path.exists() and proc.poll() is None:
                time.sleep(0.01)
            time.sleep(float(rng.uniform(0.0, 0.8 * run_seconds)))
            free = shutil.disk_usage(mount).free
            with open(mount / "filler", "wb") as f:  # leave 40 KiB: less than a commit needs
                f.write(b"\0" * max(free - 40 * 1024, 0))
            _, err = proc.communicate()
            last = err.strip().splitlines()[-1] if err.strip() else ""
            record = {"trial": trial, "rc": proc.returncode, "message": last[:200], "traceback": "Traceback" in err}
            readable = (
                subprocess.run(
                    [
                        sys.executable,
                        "-c",
                        "import sys; from warpsheet.io import checkpoint; checkpoint.read(sys.argv[1])",
                        str(path),
                    ],
                    capture_output=True,
                    env={**os.environ, "PYTHONPATH": str(REPO)},
                ).returncode
                == 0
            )
            record["readable_after"] = readable
            (mount / "filler").unlink()
            resumed = subprocess.run(
                [sys.executable, "-m", "warpsheet", "run", "--quiet", "--resume", str(path)],
                cwd=REPO,
                capture_output=True,
                text=True,
            )
            record["resume_rc"] = resumed.returncode
            record["identical_after_resume"] = resumed.returncode == 0 and identical(path, reference)
            records.append(record)
            print(
                f"disk full trial {trial}: rc {record['rc']}, readable {readable}, resume rc {record['resume_rc']}, "
                f"{'bit-identical' if record['identical_after_resume'] else 'DIFFERENT'}; {record['message'][:110]}",
                flush=True,
            )
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True)
    return {
        "trials": trials,
        "exit_2": sum(r["rc"] == 2 for r in records),
        "finished_first": sum(r["rc"] == 0 for r in records),
        "other_exit": sum(r["rc"] not in (0, 2) for r in records),
        "tracebacks": sum(r["traceback"] for r in records),
        "readable_after": sum(r["readable_after"] for r in records),
        "bit_identical_after_resume": sum(r["identical_after_resume"] for r in records),
        "records": records,
    }


def temporary_dir() -> Path:
    return Path(tempfile.mkdtemp(prefix="warpsheet-faults-files-"))
