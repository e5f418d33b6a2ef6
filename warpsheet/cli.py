"""The `warpsheet` command line.

Exit codes: 0 success, 2 bad input (one line, no traceback), 3 the run blew up,
130 interrupted (the run file keeps every frame written so far).
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from pathlib import Path

from .checkpoint import CheckpointError
from .io import RunFileError
from .mesh import MeshError
from .scene import Scene, SceneError

# The main job: a flexible neo-Hookean sheet wrinkling into a taco in uniaxial
# extension, on a coarse disc (n = 10, 221 nodes) so that it finishes in about
# three minutes on 2 CPU cores (60000 RK4 steps at the reference step rule).
DEFAULT_SCENE = """\
ca = 0.35
kb = 2e-3
c = 0.0
flow = "uniaxial"
strain = 30.0
perturb = 1e-3
seed = 5
output_every = 0.1

[mesh]
n = 10
"""

BAD_INPUT = (SceneError, MeshError, RunFileError, CheckpointError)

# Feature modules that add sub-commands; each has `register(subparsers)`.
COMMAND_MODULES: list[str] = ["warpsheet.cli_stability", "warpsheet.cli_pictures", "warpsheet.cli_study", "warpsheet.cli_continuation"]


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

    if args.resume:
        target = resume_target(args)
        if target is None:
            return 0
        scene, out, positions = target
    else:
        scene = load_scene(args.scene, args.set, args.device)
        out = Path(args.out) if args.out else Path((Path(args.scene).stem if args.scene else "warpsheet-default") + ".h5")
        from .io import check_writable

        check_writable(out, args.overwrite)
        positions = None
    sim = Simulation(scene, cpu_threads=args.threads, log=_log, positions=positions)
    observers = []
    if args.usd:
        from .usd import UsdWriter

        observers.append(UsdWriter(args.usd, sim.mesh.triangles, scene=scene, reference=sim.mesh.vertices,
                                   color=args.usd_color, overwrite=args.overwrite))
    try:
        with _sigterm_as_interrupt():
            result = sim.run(out=out, progress=not args.quiet, overwrite=args.overwrite, observers=observers,
                             resume=bool(args.resume))
    except BlowUp as exc:
        _log(f"warpsheet: {exc}. The last good state (strain {exc.last_good_strain:.4g}) is in {out}:/last_good")
        return 3
    _log(
        f"done: {result.stop_reason} at strain {result.strain:.4g} after {result.steps} steps in {result.wall_time:.1f} s "
        f"({1e3 * result.seconds_per_step:.2f} ms/step); half-length {result.half_length:.5f}; wrote {out}"
    )
    return 0


def resume_target(args):
    """(scene, run file, positions) to continue `--resume RUN.h5`, or None when it already finished.
    A scene file, --set or --device may only repeat what the run file stores."""
    from . import checkpoint
    from .scene import apply_overrides

    out = Path(args.resume)
    if args.out and Path(args.out).resolve() != out.resolve():
        raise SceneError(f"--out {args.out}: a resume continues its own run file ({out}); leave --out out")
    ckpt = checkpoint.read(out)
    stored = Scene.from_dict(Scene.parse_toml_text(ckpt.scene, source=f"{out}:/checkpoint"))
    if args.scene is not None:
        given = Scene.from_toml(args.scene, args.set)
    else:
        given = Scene.from_dict(apply_overrides(stored.to_dict(), args.set))
    if args.device is not None:
        given = given.replace(device=args.device)
    if ckpt.status == "finished" and not checkpoint.scene_differences(stored, given):
        _log(f"warpsheet: {out} has already finished; nothing to resume")
        return None
    checkpoint.resume_point(out, given)  # refuses a changed scene or a blown-up run
    return given, out, ckpt.positions


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """A batch scheduler's stop (SIGTERM) ends the run like Ctrl-C: the frames so far are committed."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread
        return
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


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
    run.add_argument("--resume", metavar="RUN.h5", help="continue a stopped run from its last checkpoint (same scene)")
    run.add_argument("--threads", type=int, default=None, help="CPU threads for the Stokeslet sum (default: all cores)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--usd", metavar="RUN.usd[a|c|z]", help="also write a USD movie while the run goes")
    run.add_argument("--usd-color", choices=("displacement", "energy", "speed"), default=None,
                     help="per-vertex displayColor of the USD movie")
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
        print("warpsheet: interrupted; the frames so far are kept (continue with: warpsheet run --resume RUN.h5)",
              file=sys.stderr)
        return 130
