"""The `warpsheet steady` and `warpsheet continue` sub-commands.

warpsheet steady SCENE.toml [--compare-rk4] [--out STEADY.h5]
warpsheet continue SCENE.toml --param ca --from 0.2 --to 0.45 [--switch] [--out BRANCH.h5] [--plot BRANCH.png]
"""

from __future__ import annotations

from pathlib import Path

from warpsheet.cli.common import (
    add_output_args,
    add_scene_args,
    count,
    finite,
    load_scene,
    log,
    nonnegative,
    path_text,
    positive,
)
from warpsheet.core.scene import SceneError


def _common(p) -> None:
    add_scene_args(p, "scene TOML file (its `initial` is the starting guess: rest or RUN.h5)", optional=False)
    p.add_argument(
        "--tol",
        type=positive,
        default=None,
        help="max |residual| (node velocity per unit strain); default 1e-9 (float64), 1e-4 (float32)",
    )
    p.add_argument("--threads", type=count, default=1, help="CPU threads for the Stokeslet sum (default 1)")
    p.add_argument(
        "--frame-rotation",
        choices=("auto", "on", "off"),
        default="auto",
        help="solve in a frame turning in the sheet's plane (its rate is an unknown): a stiff sheet on a "
        "mesh without both mirrors turns slowly and has no steady state otherwise (docs/reports/meshes.md); "
        "auto (default): on for exactly those",
    )
    add_output_args(p)


def register(subparsers) -> None:
    st = subparsers.add_parser("steady", help="solve for a steady shape by Newton-Krylov")
    _common(st)
    st.add_argument("--out", type=path_text, help="run file with the steady state (default: SCENE-steady.h5)")
    st.add_argument("--max-iter", type=count, default=40, help="Newton steps per attempt (default 40)")
    st.add_argument(
        "--warmup",
        type=nonnegative,
        default=0.0,
        metavar="STRAIN",
        help="RK4 strain before the first Newton attempt (default 0)",
    )
    st.add_argument(
        "--retry-strain",
        type=nonnegative,
        default=1.0,
        metavar="STRAIN",
        help="RK4 strain between failed attempts, up to the scene's strain (default 1; 0 = no retries)",
    )
    st.add_argument(
        "--compare-rk4",
        action="store_true",
        help="also run RK4 from the same guess to its steady test; report the speed-up",
    )
    st.set_defaults(func=cmd_steady)

    co = subparsers.add_parser("continue", help="trace a branch of steady states by pseudo-arclength continuation")
    _common(co)
    co.add_argument("--param", required=True, help="parameter to vary: ca, c or kb")
    co.add_argument("--from", dest="start", type=finite, required=True, help="parameter value to start at")
    co.add_argument("--to", dest="stop", type=finite, required=True, help="parameter value to trace towards")
    co.add_argument(
        "--ds", type=positive, default=0.02, help="first arclength step (the range has length 1; default 0.02)"
    )
    co.add_argument("--ds-max", type=positive, default=0.05, help="largest arclength step (default 0.05)")
    co.add_argument("--max-points", type=count, default=400, help="stop after this many points (default 400)")
    co.add_argument("--no-stability", action="store_true", help="skip the eigenvalues at each point")
    co.add_argument("--require-folds", action="store_true", help="exit 2 if the range holds no fold")
    co.add_argument(
        "--switch",
        action="store_true",
        help="at each branch point, trace the branch that leaves it (both halves) into the same file",
    )
    co.add_argument(
        "--no-branch-points",
        action="store_true",
        help="do not look for branch points (they need the stability eigenvalues)",
    )
    co.add_argument(
        "--no-symmetry",
        action="store_true",
        help="trace in all unknowns, not in the subspace of the mirrors the start keeps",
    )
    co.add_argument(
        "--stability-stride",
        type=count,
        default=1,
        metavar="S",
        help="eigenvalues at every S-th point, then by bisection where they changed (default 1)",
    )
    co.add_argument(
        "--jacobian",
        choices=("central", "forward"),
        default="central",
        help="finite differences of the dense stability Jacobian (forward: half the cost)",
    )
    co.add_argument("--out", type=path_text, help="branch file (default: SCENE-branch.h5)")
    co.add_argument("--plot", help="PNG plot (default: the branch file with .png)")
    co.add_argument(
        "--overlay",
        action="append",
        default=[],
        metavar="FILE.h5",
        help="time-stepping results to draw on the plot: run files or ramp files (repeatable)",
    )
    co.set_defaults(func=cmd_continue)


def _frame(args):
    return {"auto": "auto", "on": True, "off": False}[args.frame_rotation]


def _scene(args):
    return load_scene(args.scene, args.set, args.device)


def cmd_steady(args) -> int:
    from warpsheet.analysis.steady import SteadyProblem, compare_with_rk4, solve_steady, write_steady
    from warpsheet.io.runfile import check_writable  # h5py: only once the command runs

    scene = _scene(args)
    out = Path(args.out) if args.out else Path(Path(args.scene).stem + "-steady.h5")
    check_writable(out, args.overwrite)
    problem = SteadyProblem(scene, cpu_threads=args.threads, log=log, frame_rotation=_frame(args))
    log(problem.model.describe())
    log(
        f"mesh: {problem.n_nodes} nodes, {problem.n_unknowns} unknowns; gauge: translation"
        + "".join(f", rotation about {a.tolist()}" for a in problem.axes)
    )
    result = solve_steady(
        scene,
        tol=args.tol,
        max_iter=args.max_iter,
        warmup=args.warmup,
        retry_strain=args.retry_strain,
        problem=problem,
        log=log,
    )
    log("residual history (max |r|): " + " ".join(f"{h:.2e}" for h in result.residual_history))
    rk4 = None
    if args.compare_rk4 and result.converged:
        log("running RK4 from the same guess to its steady test ...")
        rk4 = compare_with_rk4(scene, result, cpu_threads=args.threads, progress=not args.quiet)
        log(
            f"RK4: {rk4['stop_reason']} at strain {rk4['strain']:.4g} after {rk4['steps']} steps in "
            f"{rk4['wall_time']:.2f} s; half-length {rk4['half_length']:.6f} (|diff| {rk4['half_length_difference']:.2e}), "
            f"its max |r| {rk4['residual']:.2e}; Newton-Krylov speed-up {rk4['speedup']:.1f}x"
        )
    write_steady(out, scene, problem, result, overwrite=args.overwrite, rk4=rk4)
    status = "steady" if result.converged else "NOT converged"
    log(
        f"done: {status}: {result.message}; half-length {result.half_length:.6f}; max |r| {result.residual:.2e}; "
        f"{result.evaluations} residual evaluations in {result.wall_time:.2f} s; wrote {out}"
    )
    return 0 if result.converged else 1


def cmd_continue(args) -> int:
    from warpsheet.analysis.continuation import (
        check_sheet_request,
        plot_branch,
        plot_branches,
        save_branch,
        trace_sheet,
    )
    from warpsheet.io.runfile import check_writable  # h5py: only once the command runs
    from warpsheet.study.overlays import load_overlay

    scene = _scene(args)
    check_sheet_request(scene, args.param, args.start, args.stop)
    out = Path(args.out) if args.out else Path(Path(args.scene).stem + "-branch.h5")
    plot = Path(args.plot) if args.plot else out.with_suffix(".png")
    check_writable(out, args.overwrite)
    check_writable(plot, args.overwrite)
    overlays = [load_overlay(path, args.param) for path in args.overlay]
    if args.switch and (args.no_stability or args.no_branch_points):
        raise SceneError(
            "--switch: needs branch points, which need the stability eigenvalues "
            "(drop --no-stability / --no-branch-points)"
        )
    if args.stability_stride < 1:
        raise SceneError(f"--stability-stride {args.stability_stride}: must be 1 or more")
    result, problem = trace_sheet(
        scene,
        args.param,
        args.start,
        args.stop,
        cpu_threads=args.threads,
        log=log,
        ds=args.ds,
        ds_max=args.ds_max,
        max_points=args.max_points,
        stability=not args.no_stability,
        require_folds=args.require_folds,
        branch_points=not args.no_branch_points,
        switch=args.switch,
        keep_symmetry=not args.no_symmetry,
        stability_stride=args.stability_stride,
        jacobian_differences=args.jacobian,
        progress=not args.quiet,
        frame_rotation=_frame(args),
        **({} if args.tol is None else {"tol": args.tol}),
    )
    branches = result if isinstance(result, list) else [result]
    save_branch(out, branches, problem=problem, scene=scene, overwrite=args.overwrite)
    mesh = f"n = {scene.mesh.n}" if scene.mesh.n else Path(scene.mesh.file).name
    title = (
        f"{'stiff' if scene.stiff else f'kb = {scene.kb:g}'} sheet, c = {scene.c:g}, mesh {mesh} "
        f"({problem.n_nodes} nodes), {problem.model.device}"
    )
    if len(branches) > 1:
        plot_branches(plot, branches, overlays, title=title)
    else:
        plot_branch(plot, branches[0], overlays, title=title)
    for i, branch in enumerate(branches):
        _report(args, branch, "branch" if i == 0 else f"switched branch {i} ({branch.origin})")
    log(f"wrote {out} and {plot}")
    return 0


def _report(args, branch, what: str) -> None:
    log(
        f"{what}: {len(branch.params)} points, {args.param} from {branch.params.min():.6g} to "
        f"{branch.params.max():.6g}, half-length {branch.measures.min():.4f} to {branch.measures.max():.4f}; "
        f"stopped: {branch.stop_reason}{'; ' + branch.stop_detail if branch.stop_detail else ''}; "
        f"{branch.evaluations} residual evaluations in {branch.wall_time:.1f} s"
    )
    if branch.symmetries:
        log(f"  traced keeping {', '.join(branch.symmetries)}")
    for fold in branch.folds:
        log(
            f"  fold ({fold.kind} of {args.param}): {args.param} = {fold.param:.7g} +- {fold.error:.1g}, "
            f"half-length {fold.measure:.4f}"
        )
    for bp in branch.branch_points:
        breaks = f", breaks {' & '.join(bp.broken)}" if bp.broken else ""
        log(
            f"  branch point: {args.param} = {bp.param:.7g} +- {bp.error:.1g}, half-length {bp.measure:.4f}, "
            f"zero eigenvalue in sector '{bp.sector}'{breaks}"
        )
    if not args.no_stability:
        changes = [k for k in range(1, len(branch.params)) if branch.n_unstable[k] != branch.n_unstable[k - 1]]
        for k in changes:
            log(
                f"  stability: {branch.n_unstable[k - 1]} -> {branch.n_unstable[k]} unstable modes "
                f"(mirror-symmetric: {branch.n_unstable_symmetric[k - 1]} -> {branch.n_unstable_symmetric[k]}) between "
                f"{args.param} = {branch.params[k - 1]:.6g} and {branch.params[k]:.6g} (l = {branch.measures[k]:.4f})"
            )
