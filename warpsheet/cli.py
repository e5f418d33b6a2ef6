"""The `warpsheet` command line.

Exit codes: 0 success, 2 bad input (one line, no traceback), 3 the run blew up,
130 interrupted (the run file keeps every frame written so far).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .io import RunFileError
from .mesh import MeshError
from .scene import Scene, SceneError

# The main job: a flexible neo-Hookean sheet wrinkling in uniaxial extension,
# on a coarse disc so that it finishes in a few minutes on 2 CPU cores.
DEFAULT_SCENE = """\
ca = 0.25
kb = 1e-3
c = 0.0
flow = "uniaxial"
strain = 6.0
perturb = 1e-3
seed = 1
output_every = 0.1
steady_tol = 0.0

[mesh]
n = 10
"""

BAD_INPUT = (SceneError, MeshError, RunFileError)

# Feature modules that add sub-commands; each has `register(subparsers)`.
COMMAND_MODULES: list[str] = []


def _log(msg: str) -> None:
    print(msg, file=sys.stderr)


def load_scene(path: str | None, overrides: list[str], device: str | None) -> Scene:
    if path is None:
        from .scene import apply_overrides

        scene = Scene.from_dict(apply_overrides(Scene.parse_toml_text(DEFAULT_SCENE, "default"), overrides))
    else:
        scene = Scene.from_toml(path, overrides)
    if device is not None:
        scene = Scene.from_dict({**scene.to_dict(), "device": device})
    return scene


def cmd_run(args) -> int:
    from .simulation import BlowUp, Simulation

    scene = load_scene(args.scene, args.set, args.device)
    out = Path(args.out) if args.out else Path((Path(args.scene).stem if args.scene else "warpsheet-default") + ".h5")
    from .io import check_writable

    check_writable(out, args.overwrite)
    sim = Simulation(scene, cpu_threads=args.threads, log=_log)
    try:
        result = sim.run(out=out, progress=not args.quiet, overwrite=args.overwrite)
    except BlowUp as exc:
        _log(f"warpsheet: {exc}. The last good state (strain {exc.last_good_strain:.4g}) is in {out}:/last_good")
        return 3
    _log(
        f"done: {result.stop_reason} at strain {result.strain:.4g} after {result.steps} steps in {result.wall_time:.1f} s "
        f"({1e3 * result.seconds_per_step:.2f} ms/step); half-length {result.half_length:.5f}; wrote {out}"
    )
    return 0


def cmd_info(args) -> int:
    from .io import summary

    print(summary(args.run))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="warpsheet", description="Elastic sheets in viscous flow, on NVIDIA Warp.")
    sub = p.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a scene (the embedded default when no file is given)")
    run.add_argument("scene", nargs="?", help="scene TOML file")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scene field (repeatable)")
    run.add_argument("--out", help="run file to write (default: SCENE.h5)")
    run.add_argument("--device", help="cpu, cuda or cuda:N (overrides the scene)")
    run.add_argument("--overwrite", action="store_true", help="replace an existing run file")
    run.add_argument("--threads", type=int, default=None, help="CPU threads for the Stokeslet sum (default: all cores)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)

    info = sub.add_parser("info", help="describe a run file")
    info.add_argument("run")
    info.set_defaults(func=cmd_info)

    import importlib

    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except BAD_INPUT as exc:
        print(f"warpsheet: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("warpsheet: interrupted; frames written so far are kept", file=sys.stderr)
        return 130
