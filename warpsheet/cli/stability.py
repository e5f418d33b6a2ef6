"""The `warpsheet stability` sub-command: dominant out-of-plane eigenpairs of a flat
steady state (from a run file's last frame, or found for a scene), saved to HDF5
with top-view pictures (PNG) and USD of the modes.

    warpsheet stability run.h5 --set kb=1e-3 --k 8 --out run-stability.h5
    warpsheet stability scene.toml --tau 0.05 --eps 1e-5 --device cuda
"""

from __future__ import annotations

from pathlib import Path

from warpsheet.cli.common import add_device_arg, add_output_args, count, log, path_text, positive
from warpsheet.core.scene import Scene, SceneError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "stability",
        help="linear stability of a flat steady state (ARPACK on the time-stepper)",
        description="Dominant eigenvalues of the linearised time-tau map about a flat steady state, for "
        "out-of-plane perturbations. RUN.h5: its last frame with its scene (a stiff run needs "
        "--set kb=...); SCENE.toml: the flat steady state of the scene is found first.",
    )
    p.add_argument("input", metavar="RUN.h5|SCENE.toml")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a scene field (repeatable)"
    )
    p.add_argument(
        "--tau",
        type=positive,
        default=None,
        help="strain per application of Phi_tau (default 0.0125: docs/reports/stability.md)",
    )
    p.add_argument(
        "--eps", type=positive, default=None, help="finite-difference amplitude (default 1e-5; 1e-3 in float32)"
    )
    p.add_argument("--k", type=count, default=None, help="number of eigenpairs (default 8)")
    p.add_argument("--ncv", type=count, default=None, help="Arnoldi basis size (default max(2k+1, 20))")
    p.add_argument("--tol", type=positive, default=1e-7, help="ARPACK relative tolerance (default 1e-7)")
    p.add_argument(
        "--steady-limit",
        type=positive,
        default=None,
        help="largest node speed (a per strain) accepted as steady (default 1e-3)",
    )
    add_device_arg(p)
    p.add_argument("--out", type=path_text, help="HDF5 file of eigenvalues and modes (default: INPUT-stability.h5)")
    p.add_argument("--png", type=path_text, help="top views of the modes (default: next to --out, .png)")
    p.add_argument("--usd", type=path_text, help="the modes as USD (default: next to --out, .usda)")
    p.add_argument("--no-pictures", action="store_true", help="write neither PNG nor USD")
    p.add_argument("--threads", type=count, default=None, help="CPU threads for the Stokeslet sum")
    add_output_args(p)
    p.set_defaults(func=cmd_stability)


def cmd_stability(args) -> int:
    from warpsheet.analysis import stability  # loads Warp and SciPy: only when the command runs
    from warpsheet.io.runfile import check_writable
    from warpsheet.io.usd import check_usd_path

    source = Path(args.input)
    if source.suffix not in (".h5", ".toml"):
        raise SceneError(f"input '{source}': give a run file (.h5) or a scene file (.toml)")
    out = Path(args.out) if args.out else source.with_name(source.stem + "-stability.h5")
    png = None if args.no_pictures else Path(args.png) if args.png else out.with_suffix(".png")
    usd = None if args.no_pictures else Path(args.usd) if args.usd else out.with_suffix(".usda")
    for path in (out, png):
        if path is not None:
            check_writable(path, args.overwrite)
    if usd is not None:
        check_usd_path(usd, args.overwrite)
    overrides = list(args.set) + ([f'device="{args.device}"'] if args.device else [])
    defaults = dict(k=stability.DEFAULT_K, tau=stability.DEFAULT_TAU, steady_limit=stability.STEADY_LIMIT)
    given = dict(k=args.k, tau=args.tau, steady_limit=args.steady_limit)
    options = dict(
        eps=args.eps,
        ncv=args.ncv,
        tol=args.tol,
        cpu_threads=args.threads,
        **{key: defaults[key] if value is None else value for key, value in given.items()},
    )
    if source.suffix == ".h5":
        result = stability.analyse_run(source, overrides, progress=not args.quiet, **options)
    else:
        scene = Scene.from_toml(source, overrides)
        stability.check_flexible(scene)
        log("finding the flat steady state (the scene's stiff twin run to steady)")
        result = stability.analyse_scene(scene, progress=not args.quiet, log=log, **options)
    print(result.table())
    print(result.summary())
    result.save(out, overwrite=args.overwrite)
    written = [str(out)]
    if png is not None:
        written.append(str(result.plot(png)))
    if usd is not None:
        written.append(str(result.write_usd(usd)))
    log("wrote " + ", ".join(written) + f'; seed a run with initial = "mode:{out}#K" and perturb = amplitude')
    return 0
