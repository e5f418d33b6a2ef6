"""`warpsheet run` (a scene, the embedded default, or `--resume RUN.h5`) and `warpsheet info`."""

from __future__ import annotations

from pathlib import Path

from warpsheet.cli.common import COLOR_CHOICES, add_output_args, add_scene_args, count, load_scene, log, path_text
from warpsheet.core import interrupts
from warpsheet.core.scene import Scene, SceneError, apply_overrides

STOPPED = {
    "steady": "reached a steady state",
    "strain": "ran to the end strain (no steady state yet)",
    "unbounded": "stretched without bound (half-length past scene.max_half_length)",
}


def default_out(scene_path: str | None) -> Path:
    """RUN file name when --out is not given: SCENE.h5 beside the scene, run.h5 for the main job."""
    return Path(scene_path).with_suffix(".h5") if scene_path else Path("run.h5")


def cmd_run(args) -> int:
    if args.show_scene:
        print(load_scene(args.scene, args.set, args.device).to_toml(), end="")
        return 0
    if args.resume:
        target = resume_target(args)
        if target is None:
            return 0
        scene, out, ckpt = target
        positions = ckpt.positions
    else:
        scene = load_scene(args.scene, args.set, args.device)  # a bad scene is refused before h5py loads
        out = Path(args.out) if args.out else default_out(args.scene)
        check_cost(scene, out, args.allow_costly)  # ... and so is an absurd cost, for the disc
    from warpsheet.io.runfile import RunLock, check_writable  # h5py: only once the scene is good
    from warpsheet.io.usd import check_usd_path

    if not args.resume:
        out = Path(args.out) if args.out else default_out(args.scene)
        check_writable(out, args.overwrite)
        positions, ckpt = None, None
    RunLock(out).acquire().release()  # another writer of this file: say so now, not after Warp loads
    # Every run leaves a movie and a picture beside its run file (--no-pictures: none; --usd: the
    # movie goes there). A resume rewrites them, with the frames from before the stop too.
    movie = args.usd or (str(out.with_suffix(".usdc")) if not args.no_pictures else None)
    snapshot_path = out.with_suffix(".png") if not args.no_pictures else None
    outputs = {"the run file": out, "--usd": movie and Path(movie), "the snapshot": snapshot_path}
    check_distinct({name: path for name, path in outputs.items() if path is not None})
    replace_pictures = args.overwrite or bool(args.resume)
    if movie:
        check_usd_path(Path(movie), replace_pictures)
    if snapshot_path is not None:
        check_writable(snapshot_path, replace_pictures)
    mesh = preflight(scene, out, args.allow_costly, resume=ckpt)
    from warpsheet.analysis.summary import shape_line  # SciPy and Warp: only once the input has been checked
    from warpsheet.runner import BlowUp, Simulation

    sim = Simulation(
        scene, cpu_threads=args.threads, log=log, positions=positions, mesh=mesh, allow_costly=args.allow_costly
    )

    def pictures() -> list[str]:
        return write_run_pictures(out, movie, snapshot_path, args.usd_color, replace_pictures)

    try:
        # SIGTERM ends the run like Ctrl-C (cli.main's handler): the frames so far are committed
        result = sim.run(
            out=out, progress=not args.quiet, overwrite=args.overwrite, resume=ckpt if ckpt is not None else False
        )
    except BlowUp as exc:
        shown = pictures()
        log(
            f"warpsheet: {exc}. The last good state (strain {exc.last_good_strain:.4g}) is in {out}:/last_good"
            + (f"; the frames up to it in {', '.join(map(str, shown))}" if shown else "")
        )
        return 3
    except (KeyboardInterrupt, BrokenPipeError) as exc:
        if not isinstance(exc, KeyboardInterrupt) and not during_a_stop(exc):
            raise
        # (`run 2>&1 | tee log` and Ctrl-C: tee is gone first, and the progress bar's last write
        # fails while the stop is handled; the run file is committed, and the pictures are made.)
        interrupts.handled()
        try:
            shown = pictures()
        except KeyboardInterrupt:  # a second stop: leave the pictures, not the run file, unmade
            interrupts.handled()
            shown = []
            log(
                "warpsheet: stopped again while writing the pictures; none written "
                f"(make them later: warpsheet export {out} --usd ..., warpsheet snapshot {out})"
            )
        log(
            f"warpsheet: interrupted; the frames so far are kept in {out}"
            + (f" and shown in {', '.join(map(str, shown))}" if shown else "")
            + f" (continue with: warpsheet run --resume {out})"
        )
        return 130
    log(
        f"done: {STOPPED.get(result.stop_reason, result.stop_reason)} at strain {result.strain:.4g} after "
        f"{result.steps} steps in {result.wall_time:.1f} s ({1e3 * result.seconds_per_step:.2f} ms/step, compile "
        f"excluded); half-length {result.half_length:.5f}"
    )
    log(shape_line(result.positions, sim.mesh.triangles, scene))
    written = [f"{out} (warpsheet info {out})"]
    for path in pictures():
        written.append(f"{path} ({'USD movie' if path.suffix != '.png' else 'snapshot of the last frame'})")
    log("wrote " + ", ".join(written))
    return 0


def during_a_stop(exc: BaseException) -> bool:
    """True when `exc` was raised while a Ctrl-C or SIGTERM was being handled."""
    while exc is not None:
        if isinstance(exc, KeyboardInterrupt):
            return True
        exc = exc.__context__
    return interrupts.pending is not None


def write_run_pictures(
    out: Path, movie: str | None, snapshot_path: Path | None, color: str | None, overwrite: bool
) -> list[Path]:
    """The run's movie and snapshot, made from its run file (analysis/pictures.py); none, with a
    line saying why, when the file holds no frame yet (a stop during start-up)."""
    if movie is None and snapshot_path is None:
        return []
    from warpsheet.analysis.pictures import write_pictures  # matplotlib and usd-core: only for pictures
    from warpsheet.io.errors import RunFileError

    try:
        return write_pictures(out, movie, snapshot_path, color=color, overwrite=overwrite)
    except RunFileError as exc:
        log(f"warpsheet: no pictures: {exc}")
        return []


def check_distinct(outputs: dict[str, Path]) -> None:
    """Refuse two outputs of one command that are the same file (`--usd x.usda --out x.usda`)."""
    seen: dict[Path, str] = {}
    for name, path in outputs.items():
        key = path.resolve()
        if key in seen:
            raise SceneError(f"{name} '{path}' is also {seen[key]}: give them different files")
        seen[key] = name


def check_cost(
    scene: Scene,
    out: Path,
    allow_costly: bool,
    nodes: int | None = None,
    l_min: float | None = None,
    memory: bool = False,
    resume=None,
) -> None:
    """The run's cost estimate against the limits of core/budget.py and (`memory`: once the
    output has been checked) the free memory and the free disk where `out` goes; the disc's size
    is known from the scene, so it needs no mesh. `resume`: the checkpoint `out` continues from
    (the disk a resume needs counts the file as it is)."""
    import shutil

    from warpsheet.core import budget

    nodes = scene.mesh.estimated_nodes() if nodes is None else nodes
    l_min = scene.mesh.estimated_l_min() if l_min is None else l_min
    if nodes is None:
        return  # a mesh file: checked once it is loaded (`preflight`)
    parent = out.parent if str(out.parent) else Path(".")
    free_disk = shutil.disk_usage(parent).free if memory and parent.is_dir() else None
    free_memory = None
    if memory and scene.device == "cpu":
        # Imported here, so that its import cost stays off the first, scene-only check:
        # docs/performance.md#start-up-and-the-main-job.
        import psutil

        free_memory = psutil.virtual_memory().available
    written = None
    if resume is not None and free_disk is not None:
        written = (float(out.stat().st_size), float(resume.strain))
    budget.check(scene, nodes, l_min, allow_costly, free_disk=free_disk, free_memory=free_memory, resume=written)


def preflight(scene: Scene, out: Path, allow_costly: bool, resume=None):
    """The scene's mesh, built and checked, with the run's cost (`check_cost`): before Warp loads."""
    from warpsheet.core import mesh as meshes

    check_cost(scene, out, allow_costly, memory=True, resume=resume)  # the disc: refused before it is built
    mesh = meshes.from_spec(scene.mesh, max_nodes=None if allow_costly else meshes.MAX_NODES)
    if scene.mesh.n is None or scene.mesh.family != "diamond":
        check_cost(scene, out, allow_costly, mesh.n_nodes, mesh.l_min, memory=True, resume=resume)
    check_initial(scene, mesh.n_nodes)
    return mesh


def check_initial(scene: Scene, n_nodes: int) -> None:
    """Read the scene's initial state file (a run frame or a stability mode) once before Warp loads:
    a missing, damaged or non-finite state, or one of another node count, is refused here."""
    from warpsheet.io.modes import seeded_state
    from warpsheet.io.runfile import read_frame

    if scene.initial_mode() is not None:
        path, k = scene.initial_mode()
        seeded_state(path, k, scene.perturb, n_nodes)
    elif scene.initial_source() is not None:
        path, strain = scene.initial_source()
        x = read_frame(path, strain, field="initial")
        if x.shape != (n_nodes, 3):
            raise SceneError(f"scene.initial = {scene.initial!r}: has {len(x)} nodes but the mesh has {n_nodes}")


def resume_target(args):
    """(scene, run file, checkpoint) to continue `--resume RUN.h5`, or None when it already finished.
    A scene file, --set or --device may only repeat what the run file stores."""
    from warpsheet.io import checkpoint  # h5py: only once the command runs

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


def cmd_info(args) -> int:
    import sys

    from warpsheet.io.table import is_results_table  # h5py: only once the command runs

    if is_results_table(args.run):  # a sweep's or ramp's results.h5
        from warpsheet.analysis.table import table_csv, table_text

        if args.csv:
            table_csv(args.run, sys.stdout)
        else:
            print(table_text(args.run))
        return 0
    if args.csv:
        from warpsheet.analysis.summary import observables_csv

        observables_csv(args.run, sys.stdout)
        return 0
    from warpsheet.analysis.summary import summary  # loads the classifier's SciPy

    print(summary(args.run))
    return 0


def register(subparsers) -> None:
    run = subparsers.add_parser("run", help="run a scene (the main job, an embedded default, when no file is given)")
    add_scene_args(run, "scene TOML file; omitted: the main job (see --show-scene)")
    run.add_argument("--out", type=path_text, help="run file to write (default: SCENE.h5, or run.h5 for the main job)")
    run.add_argument(
        "--show-scene", action="store_true", help="print the full scene (with --set applied) as TOML and exit"
    )
    run.add_argument(
        "--no-pictures",
        action="store_true",
        help="write no USD movie (RUN.usdc) or PNG snapshot (RUN.png) beside the run file",
    )
    run.add_argument(
        "--resume",
        type=path_text,
        metavar="RUN.h5",
        help="continue a stopped run from its last checkpoint (same scene)",
    )
    run.add_argument(
        "--threads", type=count, default=None, help="CPU threads for the Stokeslet sum (default: all cores)"
    )
    add_output_args(run)
    run.add_argument(
        "--usd",
        type=path_text,
        metavar="RUN.usd[a|c|z]",
        help="write the USD movie here instead of RUN.usdc (also with --no-pictures)",
    )
    run.add_argument(
        "--allow-costly",
        action="store_true",
        help="run even if the estimate passes 1e8 steps or 1e15 Stokeslet pair evaluations (docs/reports/faults.md)",
    )
    run.add_argument(
        "--usd-color",
        choices=COLOR_CHOICES,
        default=None,
        help="per-vertex displayColor of the USD movie (default: displacement; energy for a stiff sheet)",
    )
    run.set_defaults(func=cmd_run)

    info = subparsers.add_parser(
        "info", help="describe a run file (where it came from, what it holds) or print a results table"
    )
    info.add_argument("run", metavar="RUN.h5|results.h5")
    info.add_argument(
        "--csv",
        action="store_true",
        help="print CSV instead: a run's observables per saved frame (strain, l, dipole eigenvalues, steps, "
        "step size, each term's energy), "
        "or a results table's every column, one row per run",
    )
    info.set_defaults(func=cmd_info)
