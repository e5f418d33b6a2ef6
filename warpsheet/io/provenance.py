"""Where a run file came from: when, by which command, with which software, on which
hardware. RunWriter stores it as root attributes when a run starts (and one record per
resume); `warpsheet info` prints it.

    started_utc    ISO 8601 UTC time the run file was created, e.g. 2026-12-24T11:51:02Z
    command_line   sys.argv joined as a shell would read it (shlex.join)
    git_commit     `git rev-parse HEAD` of the checkout warpsheet was imported from, with
                   " (modified)" when its tracked files differ; absent outside a checkout
    python_version platform.python_version()
    device_name    the GPU's name for a CUDA device, the CPU model for the CPU
(warpsheet_version, warp_version and device are stored beside them, as before.)
"""

from __future__ import annotations

import datetime
import functools
import platform
import shlex
import subprocess
import sys
from pathlib import Path

GIT_TIMEOUT = 2.0  # seconds per git call: a slow or hung git must not hold up a run

PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the directory holding warpsheet/


def utc_now() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def command_line(argv: list[str] | None = None) -> str:
    """The command as typed: `python -m warpsheet` leaves the path of warpsheet/__main__.py
    in sys.argv[0], written back here as the module run."""
    argv = list(sys.argv if argv is None else argv)
    if argv and Path(argv[0]).name == "__main__.py" and Path(argv[0]).parent.name == "warpsheet":
        argv[0:1] = [sys.executable, "-m", "warpsheet"]
    return shlex.join(argv)


def _git(*args: str) -> str | None:
    try:
        proc = subprocess.run(
            ["git", "-C", str(PACKAGE_ROOT), *args],
            capture_output=True,
            text=True,
            timeout=GIT_TIMEOUT,
            stdin=subprocess.DEVNULL,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The commit of the git checkout warpsheet runs from, or None (an installed copy, no git).
    A checkout that merely contains an installed copy (a venv inside some project) is not it."""
    top = _git("rev-parse", "--show-toplevel")
    if top is None or Path(top).resolve() != PACKAGE_ROOT:
        return None
    commit = _git("rev-parse", "HEAD")
    if not commit:
        return None
    changed = _git("status", "--porcelain", "--untracked-files=no")
    return commit + (" (modified)" if changed else "")


@functools.lru_cache(maxsize=1)
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def device_name(device) -> str:
    """The GPU's name for a CUDA Warp device (or its alias), the CPU model otherwise."""
    name = str(device)
    if name.startswith("cuda"):
        import warp as wp

        try:
            return str(wp.get_device(name).name)
        except Exception:  # noqa: BLE001  a name is only information: never stop a run for it
            return "unknown GPU"
    return cpu_model()


def record(device, argv: list[str] | None = None) -> dict[str, str]:
    """This process's provenance for a run on `device` (the attributes of the module docstring)."""
    info = {
        "started_utc": utc_now(),
        "command_line": command_line(argv),
        "python_version": platform.python_version(),
        "device_name": device_name(device),
    }
    commit = git_commit()
    if commit:
        info["git_commit"] = commit
    return info
