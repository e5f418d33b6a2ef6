"""The long fuzzing profile of tests/test_fuzz.py: thousands of random mutations of scene
files, --set items, OBJ meshes and run files through the command line (CI runs the
derandomised `ci` profile, a few hundred examples).

    python benchmarks/fuzz.py                  # WARPSHEET_FUZZ=long: 2000 examples per target
    python benchmarks/fuzz.py -k run_files     # one target (pytest -k)

It prints hypothesis's statistics (examples run, exit codes, which checks refused what)
and exits with pytest's status: a failing example is printed with its reproduction blob.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str]) -> int:
    env = {**os.environ, "WARPSHEET_FUZZ": "long", "PYTHONPATH": str(REPO)}
    cmd = [
        sys.executable,
        "-m",
        "pytest",
        "-q",
        "-p",
        "no:cacheprovider",
        str(REPO / "tests" / "test_fuzz.py"),
        "--hypothesis-show-statistics",
        *argv,
    ]
    return subprocess.call(cmd, cwd=REPO, env=env)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
