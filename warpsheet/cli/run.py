"""`warpsheet run` (a scene, the embedded default, or `--resume RUN.h5`) and `warpsheet info`."""

from __future__ import annotations

import contextlib
import signal
import threading
from pathlib import Path

from warpsheet.cli.common import add_output_args, add_scene_args, load_scene, log
from warpsheet.core.scene import Scene, SceneError, apply_overrides
from warpsheet.io import checkpoint
from warpsheet.io.runfile import RunLock, check_writable
from warpsheet.io.usd import COLOR_FIELDS, UsdWriter


def cmd_run(args) -> int:
    if args.resume:
        target = resume_target(args)
        if target is None:
            return 0
        scene, out, ckpt = target
        positions = ckpt.positions
    else:
        scene = load_scene(args.scene, args.set, args.device)
        out = Path(args.out) if args.out else Path((Path(args.scene).stem if args.scene else "warpsheet-default") + ".h5")
        check_writable(out, args.overwrite)
        positions, ckpt = None, None
    RunLock(out).acquire().release()  # another writer of this file: say so now, not after Warp loads
    from warpsheet.runner import BlowUp, Simulation  # loads Warp: only once the input has been checked

    sim = Simulation(scene, cpu_threads=args.threads, log=log, positions=positions)
    observers = []
    if args.usd:
        observers.append(UsdWriter(args.usd, sim.mesh.triangles, scene=scene, reference=sim.mesh.vertices,
                                   color=args.usd_color, overwrite=args.overwrite))
    try:
        with _sigterm_as_interrupt():
            result = sim.run(out=out, progress=not args.quiet, overwrite=args.overwrite, observers=observers,
                             resume=ckpt if ckpt is not None else False)
    except BlowUp as exc:
        log(f"warpsheet: {exc}. The last good state (strain {exc.last_good_strain:.4g}) is in {out}:/last_good")
        return 3
    log(
        f"done: {result.stop_reason} at strain {result.strain:.4g} after {result.steps} steps in {result.wall_time:.1f} s "
        f"({1e3 * result.seconds_per_step:.2f} ms/step); half-length {result.half_length:.5f}; wrote {out}"
    )
    return 0


def resume_target(args):
    """(scene, run file, checkpoint) to continue `--resume RUN.h5`, or None when it already finished.
    A scene file, --set or --device may only repeat what the run file stores."""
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
        log(f"warpsheet: {out} has already finished; nothing to resume")
        return None
    checkpoint.resume_point(out, given, ckpt)  # refuses a changed scene or a blown-up run
    return given, out, ckpt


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
    from warpsheet.analysis.summary import summary  # loads the classifier's SciPy

    print(summary(args.run))
    return 0


def register(subparsers) -> None:
    run = subparsers.add_parser("run", help="run a scene (the embedded default when no file is given)")
    add_scene_args(run)
    run.add_argument("--out", help="run file to write (default: SCENE.h5)")
    run.add_argument("--resume", metavar="RUN.h5", help="continue a stopped run from its last checkpoint (same scene)")
    run.add_argument("--threads", type=int, default=None, help="CPU threads for the Stokeslet sum (default: all cores)")
    add_output_args(run)
    run.add_argument("--usd", metavar="RUN.usd[a|c|z]", help="also write a USD movie while the run goes")
    run.add_argument("--usd-color", choices=COLOR_FIELDS, default=None,
                     help="per-vertex displayColor of the USD movie")
    run.set_defaults(func=cmd_run)

    info = subparsers.add_parser("info", help="describe a run file")
    info.add_argument("run")
    info.set_defaults(func=cmd_info)

