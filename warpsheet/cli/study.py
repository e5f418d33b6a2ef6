"""Study commands: `sweep` (Dask), `ramp` (quasi-static Ca ramps), `field` (velocity on a
plane through a saved state) and `permeation` (no-penetration error)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from warpsheet.cli.common import (
    add_device_arg,
    add_output_args,
    add_scene_args,
    count,
    finite,
    int_range,
    load_scene,
    nonnegative,
    path_text,
    positive,
)


def field_command(args) -> int:
    from warpsheet.analysis import field  # loads Warp: only when the command runs

    axis, offset = field.parse_plane(args.plane)
    state = field.load_state(args.run, args.strain, args.device)
    plane = field.plane_field(state, axis, offset, args.extent, args.resolution, args.device)
    prefix = (
        Path(args.out)
        if args.out
        else Path(args.run).with_name(f"{Path(args.run).stem}_field_{field.AXES[axis]}{offset:g}")
    )
    h5_path, png_path = field.write_field(
        plane, state, prefix, "disturbance" if args.disturbance else "velocity", args.device
    )
    mag = plane.magnitude / state.scene.ca
    print(
        f"field on {field.AXES[axis]}={offset:g} at strain {state.strain:.4g}: |v|/rate from {mag.min():.3g} to {mag.max():.3g}; "
        f"wrote {png_path} and {h5_path}",
        file=sys.stderr,
    )
    return 0


def permeation_command(args) -> int:
    from warpsheet.analysis import permeation  # loads Warp: only when the command runs
    from warpsheet.analysis.field import load_state

    state = load_state(args.run, args.strain, args.device)
    p = permeation.permeation(state.scene, state.mesh, state.positions, state.forces, args.device)
    print(
        f"{args.run} @ strain {state.strain:.4g} (mesh n={state.scene.mesh.n}): mean |w| = {p.mean_abs:.4g} "
        f"({p.mean_abs / p.rate:.4g} rate a), area-weighted {p.area_weighted:.4g}, max {np.abs(p.w).max():.4g}"
    )
    if args.trend:
        sizes = [int(s) for s in args.trend.split(",")]
        rows = permeation.trend(state, sizes, args.device, relax_strain=args.relax, progress=True)
        for r in rows:
            print(
                f"  n={r['n']:3d} ({r['nodes']:5d} nodes): mean |w|/rate = {r['mean_abs'] / r['rate']:.4g}, "
                f"area-weighted {r['area_weighted'] / r['rate']:.4g}, max {r['max_abs'] / r['rate']:.4g}"
            )
        print(f"  fitted slope d log|w| / d log n = {permeation.fitted_order(rows):.3f}")
        prefix = Path(args.out) if args.out else Path(args.run).with_name(f"{Path(args.run).stem}_permeation")
        h5_path, png_path = permeation.write_trend(rows, state, prefix, args.device)
        print(f"wrote {png_path} and {h5_path}", file=sys.stderr)
    return 0


def sweep_command(args) -> int:
    from warpsheet.study import sweep  # loads Warp and Dask: only when the command runs

    summary = sweep.run_sweep(
        args.sweep,
        args.out,
        scheduler=args.scheduler,
        workers=args.workers,
        processes=not args.in_process,
        overrides=args.set,
        device=args.device,
        progress=not args.quiet,
        dashboard=args.dashboard,
        allow_costly=args.allow_costly,
        pictures=not args.no_pictures,
    )
    return 1 if summary.failed else 0


def ramp_command(args) -> int:
    from warpsheet.io.safeopen import save_figure
    from warpsheet.study import ramp  # loads Warp: only when the command runs
    from warpsheet.study.runs import ResultsTable, ramp_rows

    scene = load_scene(args.scene, args.set, args.device)
    spec = ramp.RampSpec(
        parameter=args.parameter,
        values=tuple(ramp.expand_values(args.values, "--values")),
        name=args.name,
        refine=args.refine,
        jump=args.jump,
        stretch_to=args.stretch_to,
        stretch_ca=args.stretch_ca,
        on_unbounded=args.on_unbounded,
    )
    out = Path(args.out)
    result = ramp.run_ramp(
        scene,
        spec,
        out,
        threads=args.threads or 1,
        progress=not args.quiet,
        log=lambda msg: print(msg, file=sys.stderr),
        allow_costly=args.allow_costly,
    )
    table = ResultsTable(out / "results.h5", rebuild=True)  # this ramp's rows are all written again
    table.upsert(ramp_rows(result, {"job_id": "ramp", "label": spec.name}))
    table.save({"ramp": result.to_json()})
    import matplotlib  # optional and slow to load: only for the picture

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=150)
    ramp.plot_branches(ax, [result])
    n = scene.mesh.n if scene.mesh.n is not None else Path(scene.mesh.file).name
    ax.set_title(f"ramp {spec.name}: kb={scene.kb:g}, c={scene.c:g}, mesh n={n}, {scene.device}", fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / "ramp.png")
    plt.close(fig)
    for b in result.brackets:
        print(
            f"branch end: {spec.parameter} in [{b.lo:.6g}, {b.hi:.6g}] ({b.bisections} bisections): "
            f"{spec.parameter}={b.from_value:.6g} {b.from_outcome} -> {spec.parameter}={b.to_value:.6g} {b.to_outcome}"
            + (
                f"; not sure: {spec.parameter}={b.from_value:.6g} was still moving at its strain limit"
                if b.unsettled
                else ""
            )
        )
    if not result.brackets:
        print("no branch end within the ramp")
    print(f"wrote {out / ramp.MANIFEST}, {out / 'results.h5'}, {out / 'ramp.png'}")
    return 0 if result.complete else 1


def register(subparsers) -> None:
    p = subparsers.add_parser("field", help="velocity magnitude on a plane through a saved state (PNG + HDF5)")
    p.add_argument("run", help="run file")
    p.add_argument("--plane", default="x=0", help="AXIS=OFFSET, e.g. x=0 (a cut across the stretching axis: z=0)")
    p.add_argument(
        "--strain", type=finite, help="frame nearest this strain, within the run's range (default: the last)"
    )
    p.add_argument("--extent", type=positive, help="half-width of the square grid (default: from the sheet's size)")
    p.add_argument("--resolution", type=int_range(2, 2001), default=121, help="grid points per side")
    p.add_argument("--disturbance", action="store_true", help="plot |v - v_inf| instead of |v|")
    p.add_argument("--out", type=path_text, help="output prefix (default: RUN_field_AXISOFFSET)")
    add_device_arg(p, default="cpu")
    p.set_defaults(func=field_command)

    p = subparsers.add_parser("permeation", help="permeation error n.(v_interp - v_stokeslet) of a saved state")
    p.add_argument("run", help="run file")
    p.add_argument(
        "--strain", type=finite, help="frame nearest this strain, within the run's range (default: the last)"
    )
    p.add_argument(
        "--trend",
        nargs="?",
        const="8,12,16,20,28",
        help="also carry the shape to discs of these n (default 8,12,16,20,28)",
    )
    p.add_argument(
        "--relax",
        type=nonnegative,
        default=0.0,
        help="advance each carried shape by this strain before measuring (e.g. 0.1: mesh-scale force noise relaxes)",
    )
    p.add_argument("--out", type=path_text, help="output prefix of the trend PNG/HDF5 (default: RUN_permeation)")
    add_device_arg(p, default="cpu")
    p.set_defaults(func=permeation_command)

    p = subparsers.add_parser("sweep", help="run a parameter sweep (grid or ramps) on Dask distributed")
    p.add_argument("sweep", help="sweep TOML: a base scene plus [grid] lists and/or [[ramp]] tables")
    p.add_argument("--out", type=path_text, required=True, help="output directory (results.h5, runs/, ramps/)")
    p.add_argument("--scheduler", help="address of a running Dask scheduler (default: start a LocalCluster)")
    p.add_argument("--workers", type=count, help="LocalCluster workers (default: [sweep] workers, else the core count)")
    p.add_argument("--in-process", action="store_true", help="LocalCluster workers as threads of this process")
    p.add_argument(
        "--dashboard",
        nargs="?",
        const="127.0.0.1:8787",
        default=None,
        metavar="HOST:PORT",
        help="serve the LocalCluster's Dask dashboard (default off; bare flag: 127.0.0.1:8787)",
    )
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a base scene field")
    p.add_argument(
        "--allow-costly",
        action="store_true",
        help="run points whose cost estimate is beyond the limits (docs/reports/faults.md); else the sweep is refused",
    )
    p.add_argument(
        "--no-pictures",
        action="store_true",
        help="write no USD movie or PNG snapshot beside each grid point's run file (OUT/runs/RUN.usdc, RUN.png)",
    )
    add_device_arg(p)
    add_output_args(p, overwrite=False)
    p.set_defaults(func=sweep_command)

    p = subparsers.add_parser("ramp", help="quasi-static ramp of Ca (or another field), each step from the last state")
    add_scene_args(p)
    p.add_argument(
        "--values", required=True, help="ramp values: v1,v2,... or start:stop:step (stop included, either direction)"
    )
    p.add_argument("--parameter", default="ca", help="scene field to ramp (default ca)")
    p.add_argument("--name", default="ramp")
    p.add_argument("--refine", type=int_range(0, 50), default=0, help="bisection runs per branch end")
    p.add_argument("--jump", type=positive, default=0.15, help="relative change of l_s that counts as leaving a branch")
    p.add_argument("--stretch-to", type=positive, help="start from a state stretched to this half-length")
    p.add_argument("--stretch-ca", type=positive, help="Ca of that stretching run (default: the largest ramp value)")
    p.add_argument("--on-unbounded", default="stop")
    p.add_argument(
        "--out", type=path_text, required=True, help="directory for the step run files, ramp.json, results.h5, ramp.png"
    )
    p.add_argument("--threads", type=count, help="CPU threads per run")
    p.add_argument(
        "--allow-costly",
        action="store_true",
        help="run even if the ramp's estimate passes 1e8 steps or 1e15 Stokeslet pair evaluations in all",
    )
    add_output_args(p, overwrite=False)
    p.set_defaults(func=ramp_command)
