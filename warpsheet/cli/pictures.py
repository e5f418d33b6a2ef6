"""Sub-commands for pictures and movies of run files: export (USD), plot, snapshot, movie.

    warpsheet export RUN.h5 --usd OUT.usdc [--every K] [--color FIELD]
    warpsheet export RUN.h5 --vtk DIR [--every K]     (ParaView: DIR/RUN.pvd)
    warpsheet plot RUN.h5 [--out PNG]
    warpsheet snapshot RUN.h5 [--strain S] [--out PNG]
    warpsheet movie RUN.h5 OUT.gif|OUT.mp4 [--every K] [--fps F]

Bad input (missing run file, unknown extension, existing output without
--overwrite, no ffmpeg for .mp4) ends with one line and exit code 2.
"""

from __future__ import annotations

import sys
from pathlib import Path

from warpsheet.cli.common import COLOR_CHOICES, add_output_args, count, finite, path_text, positive
from warpsheet.core.scene import SceneError


def _default_out(run: str, tag: str, suffix: str) -> Path:
    run_path = Path(run)
    return run_path.with_name(f"{run_path.stem}-{tag}{suffix}")


def cmd_export(args) -> int:
    if args.vtk:
        from warpsheet.analysis.frames import FrameTerms  # loads Warp: the forces need the run's model
        from warpsheet.io.vtk import export_vtk

        usd_only = [
            flag
            for flag, value in (
                ("--color", args.color),
                ("--fps", args.fps),
                ("--meters-per-unit", args.meters_per_unit),
            )
            if value is not None
        ]
        if usd_only:
            raise SceneError(
                f"{usd_only[0]}: a USD setting; --vtk writes displacement, velocity and force, time = strain"
            )

        out = export_vtk(
            args.run,
            args.vtk,
            every=args.every,
            overwrite=args.overwrite,
            progress=not args.quiet,
            node_forces=FrameTerms(args.run).forces,
        )
        print(f"wrote {out} (open it in ParaView) and its frames", file=sys.stderr)
        return 0
    from warpsheet.io.usd import export_usd

    out = export_usd(
        args.run,
        args.usd,
        every=args.every,
        color=args.color,
        codes_per_second=24.0 if args.fps is None else args.fps,
        meters_per_unit=1.0 if args.meters_per_unit is None else args.meters_per_unit,
        overwrite=args.overwrite,
        progress=not args.quiet,
    )
    print(f"wrote {out}", file=sys.stderr)
    return 0


def cmd_plot(args) -> int:
    from warpsheet.analysis.plots import plot

    out = plot(args.run, args.out or _default_out(args.run, "plot", ".png"), overwrite=args.overwrite)
    print(f"wrote {out}", file=sys.stderr)
    return 0


def cmd_snapshot(args) -> int:
    from warpsheet.analysis.plots import snapshot

    tag = "snapshot" if args.strain is None else f"snapshot-{args.strain:g}"
    out = snapshot(
        args.run, args.out or _default_out(args.run, tag, ".png"), strain=args.strain, overwrite=args.overwrite
    )
    print(f"wrote {out}", file=sys.stderr)
    return 0


def cmd_movie(args) -> int:
    from warpsheet.analysis.plots import movie

    out = movie(args.run, args.out, every=args.every, fps=args.fps, overwrite=args.overwrite, progress=not args.quiet)
    print(f"wrote {out}", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("export", help="write a run file's trajectory as a USD movie or for ParaView (VTK)")
    p.add_argument("run", help="run file (HDF5)")
    to = p.add_mutually_exclusive_group(required=True)
    to.add_argument("--usd", type=path_text, metavar="OUT.usd[a|c|z]", help="USD file to write (format by extension)")
    to.add_argument(
        "--vtk",
        type=path_text,
        metavar="DIR",
        help="directory for ParaView: DIR/RUN.pvd (time = strain) and one .vtu per frame with "
        "displacement, velocity and force (--color, --fps, --meters-per-unit are USD only)",
    )
    p.add_argument("--every", type=count, default=1, metavar="K", help="keep every K-th saved frame (default 1)")
    p.add_argument("--color", choices=COLOR_CHOICES, default=None, help="per-vertex displayColor from this field")
    p.add_argument("--fps", type=positive, default=None, help="time codes per second (default 24)")
    p.add_argument(
        "--meters-per-unit", type=positive, default=None, help="stage metersPerUnit (default 1: 1 unit = disc radius)"
    )
    add_output_args(p)
    p.set_defaults(func=cmd_export)

    p = subparsers.add_parser("plot", help="half-length and largest dipole eigenvalue against strain")
    p.add_argument("run", help="run file (HDF5)")
    p.add_argument("--out", type=path_text, help="picture to write (.png, .pdf, .svg; default RUN-plot.png)")
    add_output_args(p, quiet=False)
    p.set_defaults(func=cmd_plot)

    p = subparsers.add_parser("snapshot", help="top and front view of one frame, for a paper")
    p.add_argument("run", help="run file (HDF5)")
    p.add_argument("--strain", type=finite, default=None, help="the frame nearest this strain (default: the last)")
    p.add_argument("--out", type=path_text, help="picture to write (.png, .pdf, .svg; default RUN-snapshot.png)")
    add_output_args(p, quiet=False)
    p.set_defaults(func=cmd_snapshot)

    p = subparsers.add_parser("movie", help="top and front view over time (.gif, or .mp4 with ffmpeg)")
    p.add_argument("run", help="run file (HDF5)")
    p.add_argument("out", help="movie to write: OUT.gif or OUT.mp4")
    p.add_argument("--every", type=count, default=1, metavar="K", help="one picture per K saved frames (default 1)")
    p.add_argument("--fps", type=positive, default=10.0, help="pictures per second (default 10)")
    add_output_args(p)
    p.set_defaults(func=cmd_movie)
