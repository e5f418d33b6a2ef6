"""What the commands share: the scene flags (SCENE, --set, --device), the output flags
(--out, --overwrite, --quiet), the embedded default scene, the log line, and the errors
that count as bad input (exit 2, one line). Light on purpose: the parser and these checks
run before Warp, SciPy or matplotlib load."""

from __future__ import annotations

import argparse
import math
import os
import sys

from warpsheet.core.mesh import MeshError
from warpsheet.core.scene import Scene, SceneError, apply_overrides
from warpsheet.io.errors import CheckpointError, RunFileError

# The main job: a flexible neo-Hookean sheet in uniaxial extension that folds into a taco
# and settles there, on a coarse disc (n = 8, 145 nodes) with the scene defaults' integrator
# (dopri5, rtol 1e-5, core/scene.py: about 1650 steps, set by stability, not by rtol), so that
# it meets the main job's time target (docs/performance.md#start-up-and-the-main-job). The
# perturbation (1e-2 a, seed 1) is large enough that the fold grows within the run,
# mirror-symmetric. steady_tol = 3e-4 stops it at strain 66.5 with l = 1.58075; the default
# 1e-4 runs on to strain 76 for l = 1.58064 (7e-5 apart).
DEFAULT_SCENE = """\
ca = 0.3
kb = 1e-3
c = 0.0
flow = "uniaxial"
strain = 100.0
perturb = 1e-2
seed = 1
output_every = 0.5
steady_tol = 3e-4

[mesh]
n = 8
"""

# USD colour fields (= warpsheet.io.usd.COLOR_FIELDS, which loads h5py; tests/io/test_usd.py checks they agree).
COLOR_CHOICES = ("displacement", "energy", "speed")

BAD_INPUT = (SceneError, MeshError, RunFileError, CheckpointError)  # StorageError (disk full) is a RunFileError


# Argument types: a bad flag value is refused by the parser (exit 2, usage and the flag named).


def count(text: str) -> int:
    """An integer >= 1 (--threads, --workers, --every, ...)."""
    return int_range(1, None)(text)


def int_range(lo: int, hi: int | None):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < lo or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"{value} must be " + (f">= {lo}" if hi is None else f"from {lo} to {hi}"))
        return value

    parse.__name__ = "integer"
    return parse


def _number(text: str, lo: float | None, open_lo: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value) or (lo is not None and (value < lo or (open_lo and value == lo))):
        raise argparse.ArgumentTypeError(
            f"{text} must be a finite number" + ("" if lo is None else f" {'>' if open_lo else '>='} {lo:g}")
        )
    return value


def finite(text: str) -> float:
    return _number(text, None, False)


def positive(text: str) -> float:
    return _number(text, 0.0, True)


def nonnegative(text: str) -> float:
    return _number(text, 0.0, False)


def path_text(text: str) -> str:
    """A file path: not empty (which would mean the working directory) and without control characters."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path")
    if any(ord(ch) < 32 for ch in text):
        raise argparse.ArgumentTypeError(f"{text!r} contains a control character")
    return text


finite.__name__ = positive.__name__ = nonnegative.__name__ = "number"
count.__name__ = "integer"
path_text.__name__ = "path"


def log(msg: str) -> None:
    """A line on stderr. Once its reader has gone (`2>&1 | tee` closed) the log goes to
    /dev/null and the command carries on: its files matter more than its messages."""
    try:
        print(msg, file=sys.stderr)
        sys.stderr.flush()
    except BrokenPipeError:
        sys.stderr = open(os.devnull, "w")


def add_scene_args(
    p, scene_help: str = "scene TOML file (the embedded default when omitted)", optional: bool = True
) -> None:
    """SCENE, --set KEY=VALUE (repeatable) and --device."""
    p.add_argument("scene", nargs="?" if optional else None, type=path_text, help=scene_help)
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a scene field (repeatable)"
    )
    add_device_arg(p)


def add_device_arg(p, default: str | None = None) -> None:
    p.add_argument(
        "--device", default=default, help="cpu, cuda or cuda:N" + (" (overrides the scene)" if default is None else "")
    )


def add_output_args(p, overwrite: bool = True, quiet: bool = True) -> None:
    if overwrite:
        p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    if quiet:
        p.add_argument("--quiet", action="store_true", help="no progress bar")


def load_scene(path: str | None, overrides: list[str], device: str | None) -> Scene:
    """The scene file (or the embedded default) with --set overrides and --device applied."""
    if path is None:
        scene = Scene.from_dict(apply_overrides(Scene.parse_toml_text(DEFAULT_SCENE, "default"), overrides))
    else:
        scene = Scene.from_toml(path, overrides)
    if device is not None:
        scene = Scene.from_dict({**scene.to_dict(), "device": device})
    return scene
