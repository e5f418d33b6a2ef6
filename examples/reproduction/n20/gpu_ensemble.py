"""The n = 20 flexible sheets at Ca = 0.25 as one batched ensemble:
every KB of `flexible_ca025.toml` times several seeds, each run to the steady test or
the strain limit, on a GPU in minutes instead of CPU-hours.

    python examples/reproduction/n20/gpu_ensemble.py --device cuda:0 --out out/n20/gpu_ensemble
    python examples/reproduction/n20/gpu_ensemble.py --device cpu --kb 1e-3 --seeds 2 --strain 1   # a check
    python examples/reproduction/n20/gpu_ensemble.py --n 28 --permeation OUT.npz   # permeation of its sheets, CPU
    python examples/reproduction/n20/gpu_ensemble.py --n 40 --kb 1e-3 --initial OUT.npz --out OUT2   # carry on
    python examples/reproduction/n20/gpu_ensemble.py --plot l.png OUT.json [OUT2.json ...] --reference 1.391522 --reference-label "n = 20 steady taco"
    python examples/reproduction/n20/gpu_ensemble.py --n 40 --kb 1e-3 --carry N28.npz --strain 40 --out OUT3   # n = 28 shapes on n = 40
    python examples/reproduction/n20/gpu_ensemble.py --map compact --ca 0.1 0.15 0.2 0.25 0.3 0.35 --kb 3e-4 1e-3 \
        --steady-dir runs/stability-n20 --out out/n20/gpu_map_compact   # the compact map's runs to steady
    python examples/reproduction/n20/gpu_ensemble.py --map compact --seeds 1 --cells 0.1,1e-2 0.1,5e-3 --out OUT4
    python examples/reproduction/n20/gpu_ensemble.py --map stretched --ca 0.38 0.4 0.42 0.45 0.47 0.5 \
        --kb 1e-4 2e-4 3e-4 5e-4 --dt 2e-3 --out out/n20/gpu_map_stretched   # the stretched map's

`--map compact` runs the nonlinear runs of the compact stability map instead (the scenes of
`examples/reproduction/stability.py compact --map-mesh N --map-grid 6x6`: each Ca's flat steady state from
`--steady-dir`, plus 2e-2 random out-of-plane noise, the FINE_STEP rule), but to the steady
test (1e-4 over 5 strain) or `--strain` instead of 20 strain, and with the ensemble's RK4 in
place of bs32. `--carry` starts each sheet from the same (Ca, KB, seed) sheet of an OUT.npz
made on another mesh, interpolated onto this one (`carried_positions`). `--cells` names
(Ca, KB) cells instead of the grid `--ca` x `--kb`, so that cells with similar steps share one
ensemble. `--map stretched` does the same for the stretched map (c = 1e-5, from each Ca's
stretched steady state, `examples/reproduction/stability.py stretched --map-mesh N`). `--dt` fixes every
sheet's step: the step rule takes the reference mesh's shortest edge, and a stretched sheet's
squeezed elements need a smaller step (about half of bs32's mean step there, from the CPU runs).

The scenes are those of `flexible_ca025.toml` (perturbation 1e-3, steady test 1e-4 over
5 strain), but every sheet takes the ensemble's fixed RK4 step (the scenes' step rule,
5e-4 at n = 20) instead of bs32. Every `--save-every` strain (through `Ensemble.run`'s `on_frame`) the script writes
OUT.json (per sheet: trajectory of strain, l, largest dipole eigenvalue and thickness,
stop reason, shape) and OUT.npz (the latest positions), so a run stopped by its
`--time-limit` (or taken away) still leaves every number up to there.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples" / "reproduction"))  # stability.py there: the map's scenes and markers

import warp as wp  # noqa: E402

wp.config.quiet = True

import warpsheet as ws  # noqa: E402
from warpsheet.core.mesh import MeshError  # noqa: E402
from warpsheet.core.mesh_transfer import carried_positions, disc_n  # noqa: E402
from warpsheet.io import provenance  # noqa: E402
from warpsheet.runner import sheet_thickness  # noqa: E402
from warpsheet.study.ensemble import Ensemble  # noqa: E402
from warpsheet.study.map_ensembles import (  # noqa: E402
    MAP_RUN_STRAIN,
    map_finals,
    shape_key,
    stems,
    step_text,
    thin_trajectories,
    trim_steady,
)
from warpsheet.study.runs import classify_state  # noqa: E402

SCENE_FILE = Path(__file__).with_name("flexible_ca025.toml")
SHAPE_AT = MAP_RUN_STRAIN  # the strain of the stability maps' runs: each sheet's shape there is recorded too
SHAPE_AT_KEY = shape_key(SHAPE_AT)  # its field in OUT.json


def base_scene(n: int, device: str, strain: float) -> ws.Scene:
    """The scene of flexible_ca025.toml without its grid, on `device`, at mesh n."""
    import tomllib

    fields = tomllib.loads(SCENE_FILE.read_text())
    fields.pop("grid", None)
    for k in ("rtol", "atol", "checkpoint_seconds"):  # the ensemble steps RK4 at a fixed step
        fields.pop(k, None)
    fields["integrator"] = "rk4"
    fields["mesh"] = ws.MeshSpec(n=n)
    return ws.Scene(**{**fields, "device": device, "strain": strain})


def map_scene(
    ca: float, kb: float, seed: int, n: int, device: str, strain: float, steady_dir: Path, branch: str = "compact"
) -> ws.Scene:
    """The nonlinear run at (ca, kb, seed) of a stability map (`branch` compact or stretched) as
    examples/reproduction/stability.py builds it, but run to the steady test (1e-4 over 5 strain) or `strain`
    instead of its 20 strain."""
    import stability as example

    c = example.MAP_C[branch]
    steady = steady_dir / f"steady-{branch}-ca{ca:g}-c{c:g}-n{n}.h5"  # example.Cache.steady's name
    if not steady.is_file():
        raise SystemExit(
            f"--steady-dir: no {steady} (examples/reproduction/stability.py {branch} --map-mesh {n} makes it)"
        )
    return example.map_run(
        example.flexible(ca, kb, c, n, **example.FINE_STEP),
        steady,
        seed,
        strain=strain,
        steady_tol=1e-4,
        steady_window=5.0,
        device=device,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--out", default="out/n20/gpu_ensemble", help="stem of OUT.json and OUT.npz")
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument(
        "--map",
        choices=["compact", "stretched"],
        help="a stability map's runs (above; stretched: from the c = 1e-5 stretched states) instead of flexible_ca025.toml's",
    )
    ap.add_argument("--ca", type=float, nargs="+", default=[0.25], help="--map: the capillary numbers")
    ap.add_argument(
        "--cells",
        type=map_cell,
        nargs="+",
        metavar="CA,KB",
        help="--map: these (Ca, KB) cells instead of the grid --ca x --kb, so that cells of "
        "similar step share one ensemble (its step is the smallest of its sheets')",
    )
    ap.add_argument(
        "--steady-dir",
        type=Path,
        default=Path("runs/stability-n20"),
        help="--map: examples/reproduction/stability.py's --work with the flat steady states",
    )
    ap.add_argument("--kb", type=float, nargs="+", default=[5e-3, 1e-3, 3e-4, 1e-4])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--strain", type=float, default=150.0, help="strain limit (a safety stop)")
    ap.add_argument(
        "--dt",
        type=positive,
        default=None,
        help="every sheet's fixed RK4 step (strain), in place of the scenes' step rule, which takes the "
        "reference mesh's shortest edge and so misses the squeezed elements of a stretched sheet",
    )
    ap.add_argument(
        "--steady-tol",
        type=float,
        default=None,
        help="the steady test's tolerance of every scene (0: none, run to --strain); default the scene's",
    )
    ap.add_argument("--save-every", type=float, default=5.0, help="strain between writes of the results")
    ap.add_argument("--time-limit", type=float, default=math.inf, help="wall seconds; then write and stop")
    ap.add_argument(
        "--initial",
        metavar="NPZ",
        help="start every sheet from its positions in an OUT.npz of this "
        "script (same --n, --kb, --seeds) instead of rest; strains then count from that file's",
    )
    ap.add_argument(
        "--carry",
        metavar="NPZ",
        help="start every sheet from the same sheet of an OUT.npz of this "
        "script on another mesh, interpolated onto mesh --n; strains count from that file's",
    )
    ap.add_argument(
        "--permeation",
        metavar="NPZ",
        help="print the permeation error of each sheet in an OUT.npz of this script (mesh --n) on the CPU, and exit",
    )
    ap.add_argument(
        "--plot",
        nargs="+",
        metavar=("PNG", "JSON"),
        help="draw l and the largest dipole eigenvalue "
        "against strain of every sheet in OUT.json files of this script, and exit",
    )
    ap.add_argument(
        "--plot-map",
        nargs="+",
        metavar=("PNG", "JSON"),
        help="draw the (Ca, KB) grid of a --map OUT.json "
        f"(or of its legs, first to last, joined by --initial): each seed's shape at strain {SHAPE_AT:g} "
        "(from the first) and at its end (from the last), and exit",
    )
    ap.add_argument(
        "--plot-from",
        type=float,
        default=0.0,
        metavar="STRAIN",
        help="--plot: draw from this strain on (the axes fit what is drawn)",
    )
    ap.add_argument(
        "--thin",
        nargs=3,
        metavar=("STRAIN", "JSON", "OUT_JSON"),
        help="write a copy of an OUT.json with each trajectory thinned to about one point per STRAIN "
        "(and its last), for keeping in the repository, and exit",
    )
    ap.add_argument(
        "--trim-steady",
        nargs=2,
        metavar=("DIR", "OUT_DIR"),
        help="copy the steady-*.h5 files of examples/reproduction/stability.py's --work DIR with their last frame "
        "only (what --steady-dir reads), small enough to carry to a GPU machine, and exit",
    )
    ap.add_argument("--reference", type=float, default=None, help="--plot: a horizontal line at this l")
    ap.add_argument("--reference-label", default="reference", help="--plot: what the --reference line is")
    args = ap.parse_args(argv)
    if args.trim_steady:
        try:
            written = trim_steady(args.trim_steady[0], args.trim_steady[1])
        except FileNotFoundError as exc:
            raise SystemExit(f"--trim-steady: {exc}") from None
        for path in written:
            print(f"{path}: {path.stat().st_size} bytes")
        return 0
    if args.thin:
        src = Path(args.thin[1])
        dst = thin_trajectories(float(args.thin[0]), src, args.thin[2])
        print(f"wrote {dst} ({src.stat().st_size} -> {dst.stat().st_size} bytes)")
        return 0
    if args.plot_map:
        if len(args.plot_map) < 2:
            ap.error("--plot-map: give PNG and at least one JSON")
        return plot_map(args.plot_map[0], [Path(p) for p in args.plot_map[1:]])
    if args.plot:
        return plot(
            args.plot[0], [Path(p) for p in args.plot[1:]], args.reference, args.reference_label, args.plot_from
        )
    wp.init()
    if args.permeation:
        return print_permeation(Path(args.permeation), args.n)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.cells and not args.map:
        ap.error("--cells needs --map")
    if args.map:
        cells = args.cells or [(ca, kb) for ca in args.ca for kb in args.kb]
        scenes = [
            map_scene(ca, kb, seed, args.n, args.device, args.strain, args.steady_dir, args.map)
            for ca, kb in cells
            for seed in args.seeds
        ]
    else:
        base = base_scene(args.n, args.device, args.strain)
        scenes = [base.replace(ca=ca, kb=kb, seed=seed) for ca in args.ca for kb in args.kb for seed in args.seeds]
    if args.steady_tol is not None:
        scenes = [sc.replace(steady_tol=args.steady_tol) for sc in scenes]
    if args.dt is not None:
        scenes = [sc.replace(dt=args.dt) for sc in scenes]
    base = scenes[0]
    labels = [{"ca": sc.ca, "kb": sc.kb, "seed": sc.seed} for sc in scenes]
    t_start = time.perf_counter()
    ens = Ensemble(scenes)
    triangles = ens.mesh.triangles
    start_strain = 0.0
    if args.initial:
        start_strain = continue_from(ens, Path(args.initial), labels)
    elif args.carry:
        start_strain = carry_from(ens, Path(args.carry), labels)
    every = max(1, round(base.output_every / ens.dt))
    save_every = max(1, round(args.save_every / (every * ens.dt)))  # in output intervals
    report = {
        "meta": machine(args.device),
        "scene": base.to_toml(),
        "dt": ens.dt,
        "sheets": labels,
        "stokeslet_path": ens.model.stokeslet_sum.method,
        "map": args.map,
        "carried_from": args.carry,
    }
    traj = [[] for _ in scenes]
    shape_at = [None] * len(scenes)  # each sheet's shape at strain SHAPE_AT
    reasons = [""] * len(scenes)
    final = ens.positions()  # each sheet's latest positions while it runs, then those it stopped with
    frames = [0]
    status = ["strain"]

    def save(state: str) -> None:
        rows = []
        for b, lab in enumerate(labels):
            x = final[b]
            shape, feats = (
                classify_state(x, base.stretching_axis, triangles) if np.isfinite(x).all() else ("blowup", {})
            )
            rows.append(
                {
                    **lab,
                    "stop": reasons[b] or "running",
                    "strain": traj[b][-1][0] if traj[b] else 0.0,
                    "half_length": traj[b][-1][1] if traj[b] else None,
                    "shape": shape,
                    SHAPE_AT_KEY: shape_at[b],
                    "features": {k: float(v) for k, v in feats.items() if isinstance(v, (int, float, np.floating))},
                    "trajectory": traj[b],
                }
            )
        wall = time.perf_counter() - t_start
        report.update(
            status=state,
            steps=ens.steps,
            strain=ens.strain,
            start_strain=start_strain,
            wall_seconds=wall,
            graph=ens._graph is not None,
            us_per_step_with_observation=1e6 * wall / max(ens.steps, 1),
            results=rows,
        )
        out.with_suffix(".json").write_text(json.dumps(report, indent=1, default=float))
        np.savez(
            out.with_suffix(".npz"),
            positions=final,
            ca=[lab["ca"] for lab in labels],
            kb=[lab["kb"] for lab in labels],
            seed=[lab["seed"] for lab in labels],
            triangles=triangles,
        )

    def on_frame(obs, now) -> bool:
        """Record the sheets that ran up to this frame; write every save_every frames."""
        for b in range(len(scenes)):
            if reasons[b] or not np.isfinite(obs["positions"][b]).all():
                continue
            x = obs["positions"][b]
            final[b] = x
            traj[b].append(
                [
                    start_strain + obs["strain"],
                    float(obs["half_length"][b]),
                    float(np.max(obs["dipole_eigenvalues"][b])),
                    sheet_thickness(x),
                ]
            )
            if shape_at[b] is None and start_strain + obs["strain"] >= SHAPE_AT - 1e-9:
                shape_at[b] = classify_state(x, base.stretching_axis, triangles)[0]
        reasons[:] = now
        frames[0] += 1
        if frames[0] % save_every == 0 or all(now):
            save("running")
            print(
                f"strain {start_strain + obs['strain']:7.2f}: "
                + ", ".join(
                    f"{label(lab)} l {traj[b][-1][1]:.5f}{'*' if reasons[b] else ''}"
                    for b, lab in enumerate(labels)
                    if traj[b]
                )
                + f"  ({1e6 * (time.perf_counter() - t_start) / max(ens.steps, 1):.0f} us/step)",
                flush=True,
            )
        if time.perf_counter() - t_start > args.time_limit:
            status[0] = "time-limit"
            return True
        return False

    print(
        f"{len(scenes)} sheets, n = {args.n}, dt {ens.dt:g}, {math.ceil((args.strain - start_strain) / ens.dt - 1e-9)} steps from strain {start_strain:g} to "
        f"strain {args.strain:g}, device {args.device}, path {report['stokeslet_path']}",
        flush=True,
    )
    result = ens.run(args.strain - start_strain, progress=False, on_frame=on_frame)
    final = result.positions
    if all(reasons):
        status[0] = "all stopped"
    save(status[0])
    for b, lab in enumerate(labels):
        print(
            f"{label(lab)}: {reasons[b] or status[0]} at strain "
            f"{traj[b][-1][0] if traj[b] else 0:.2f}, l = {traj[b][-1][1] if traj[b] else float('nan'):.5f}",
            flush=True,
        )
    print(
        f"{status[0]}: {ens.steps} steps, {result.wall_time:.1f} s of stepping and checks, "
        f"{time.perf_counter() - t_start:.1f} s wall",
        flush=True,
    )
    return 0


def positive(text: str) -> float:
    """A positive number of the command line."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive")
    return value


def map_cell(text: str) -> tuple[float, float]:
    """'CA,KB' of --cells."""
    try:
        ca, kb = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--cells: {text!r} is not CA,KB (two numbers)") from None
    if not (ca > 0 and kb > 0):
        raise argparse.ArgumentTypeError(f"--cells: {text!r}: Ca and KB must be positive")
    return ca, kb


def machine(device: str) -> dict:
    """OUT.json's "meta": this process's provenance, the machine and the device's name."""
    return {
        **provenance.record(device),
        "cpu": provenance.cpu_model(),
        "cpu_count": os.cpu_count(),
        "warp": wp.__version__,
        "numpy": np.__version__,
        "devices": {device: provenance.device_name(device)},
    }


def label(lab: dict) -> str:
    return f"Ca {lab['ca']:g} kb {lab['kb']:g} s{lab['seed']}"


def saved_labels(data) -> list[dict]:
    """The sheets of an OUT.npz (one without a Ca field has Ca = 0.25, flexible_ca025.toml's)."""
    cas = data["ca"] if "ca" in data.files else [0.25] * len(data["kb"])
    return [
        {"ca": float(ca), "kb": float(kb), "seed": int(seed)} for ca, kb, seed in zip(cas, data["kb"], data["seed"])
    ]


def continue_from(ens: Ensemble, npz: Path, labels: list[dict]) -> float:
    """Load each sheet's positions from an OUT.npz of this script (its OUT.json beside it gives
    the strain reached); returns that strain."""
    data = np.load(npz)
    saved = saved_labels(data)
    if saved != labels or data["positions"].shape[1] != ens.mesh.n_nodes:
        raise SystemExit(
            f"{npz}: sheets {saved} of {data['positions'].shape[1]} nodes; this run has {labels} of {ens.mesh.n_nodes}"
        )
    ens.x.assign(data["positions"].reshape(-1, 3))
    return reached_strain(npz)


def carry_from(ens: Ensemble, npz: Path, labels: list[dict]) -> float:
    """Start each sheet from the same (Ca, KB, seed) sheet of an OUT.npz of this script on
    another mesh (carried_positions); returns the strain that file had reached."""
    data = np.load(npz)
    saved = saved_labels(data)
    missing = [lab for lab in labels if lab not in saved]
    if missing:
        raise SystemExit(f"--carry {npz}: no sheets {missing} (it has {saved})")
    try:
        source_mesh = ws.disc(disc_n(data["positions"].shape[1]))
    except MeshError as exc:
        raise SystemExit(f"--carry {npz}: {exc}") from None
    x = [carried_positions(source_mesh, data["positions"][saved.index(lab)], ens.mesh) for lab in labels]
    ens.x.assign(np.concatenate(x))
    return reached_strain(npz)


def reached_strain(npz: Path) -> float:
    """The strain since rest that an OUT.npz of this script holds (from its OUT.json beside it)."""
    report = json.loads(npz.with_suffix(".json").read_text())
    return float(report["strain"]) + float(report.get("start_strain", 0.0))


def plot(png: str, files: list[Path], reference: float | None, reference_label: str, start: float = 0.0) -> int:
    """l(strain) and the largest dipole eigenvalue of every sheet of the given OUT.json files
    (one line style per file), from strain `start` on."""
    import textwrap
    import tomllib

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_l, ax_d) = plt.subplots(1, 2, figsize=(10, 4.2), dpi=150)
    colours: dict[tuple, str] = {}  # one colour per (mesh, KB, seed), one line style per file
    sources = []
    styles = ["-", "--", "-.", ":", (0, (5, 1)), (0, (1, 1)), (0, (3, 1, 1, 1, 1, 1))]
    for path, style in zip(files, styles * len(files)):
        report = json.loads(path.read_text())
        n = ws.MeshSpec(**tomllib.loads(report["scene"])["mesh"]).n
        sources.append(f"{path.stem} ({next(iter(report['meta']['devices'].values()))})")
        for r in report["results"]:
            t = np.array(r["trajectory"])
            t = t[t[:, 0] >= start]
            if len(t) == 0:
                continue
            key = (n, r["kb"], r["seed"])
            colour = colours.setdefault(key, f"C{len(colours) % 10}")
            label = f"n = {n}, KB {r['kb']:g}, seed {r['seed']}: {r['shape']}, {r['stop']} at {r['strain']:.1f}"
            ax_l.plot(t[:, 0], t[:, 1], lw=1, label=label, ls=style, color=colour)
            ax_d.plot(t[:, 0], t[:, 2], lw=1, ls=style, color=colour)
    if reference is not None:
        ax_l.axhline(reference, color="k", lw=0.8, ls=":", label=f"l = {reference:g}: {reference_label}")
    ax_l.set(xlabel="strain", ylabel="half-length l")
    ax_d.set(xlabel="strain", ylabel="largest dipole eigenvalue")
    if start > 0:
        ax_l.set_xlim(left=start)
        ax_d.set_xlim(left=start)
    entries = len(ax_l.get_legend_handles_labels()[1])
    below = 0.0 if entries <= 8 else 0.11 * entries / 2  # inches of legend under the panels
    if below == 0.0:
        ax_l.legend(fontsize=6, loc="lower right" if start == 0 else "best")
    else:  # below the panels, where it hides no line
        fig.set_size_inches(10, 4.2 + below)
        fig.legend(*ax_l.get_legend_handles_labels(), fontsize=6, loc="lower center", ncol=2, frameon=False)
    fig.suptitle(
        textwrap.fill("; ".join(sources) + " - examples/reproduction/n20/gpu_ensemble.py --plot", 160), fontsize=7
    )
    fig.tight_layout(rect=(0, 0 if below == 0.0 else below / fig.get_size_inches()[1] + 0.05, 1, 1))
    fig.savefig(png)
    plt.close(fig)
    print(f"wrote {png}")
    return 0


def plot_map(png: str, paths: list[Path]) -> int:
    """Two panels over the (Ca, KB) grid of --map OUT.json files (legs first to last, of one
    ensemble or of several: warpsheet.study.map_ensembles.map_finals): each seed's shape at strain
    SHAPE_AT (the stability map's markers, from the first file with that sheet) and at its end
    (from the last); filled where the sheet passed the steady test, open where it was still
    moving at its strain or time limit."""
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import stability as example

    finals, legs = map_finals(paths)
    report, rows = legs[-1], list(finals.values())
    cas, kbs = sorted({r["ca"] for r in rows}), sorted({r["kb"] for r in rows})
    seeds = sorted({r["seed"] for r in rows})
    cell_seeds = {}  # (Ca, KB) -> its seeds, so that a cell's markers centre on it
    for r in rows:
        cell_seeds.setdefault((r["ca"], r["kb"]), []).append(r["seed"])
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 4.6), dpi=150, sharey=True)
    seen = set()
    for ax, title, key in zip(
        axes, [f"at strain {SHAPE_AT:g}", "at the end (strain in the cell)"], [SHAPE_AT_KEY, "shape"]
    ):
        for r in rows:
            mine = sorted(cell_seeds[(r["ca"], r["kb"])])
            a, b, j = cas.index(r["ca"]), kbs.index(r["kb"]), mine.index(r["seed"])
            # a sheet steady before strain SHAPE_AT stopped there with its final shape
            before = r["first_steady"] is not None and r["first_steady"] < SHAPE_AT
            name = r[key] or (r["shape"] if before else "not reached")
            stopped_steady = r["stop"] == "steady"
            end = r["first_steady"] if stopped_steady and r["first_steady"] is not None else r["strain"]
            steady = stopped_steady and key == "shape"  # filled marker
            legend_label = name if name not in seen else None
            seen.add(name)
            x = b + 0.28 * (j - (len(mine) - 1) / 2)
            ax.scatter(
                x,
                a,
                marker=example.MARKERS.get(name, "X"),
                s=70,
                c="k" if steady else "w",
                edgecolors="k",
                label=legend_label,
                zorder=3,
            )
            if key == "shape":
                ax.text(x, a - 0.3, f"{end:.0f}", ha="center", va="center", fontsize=6)
        ax.set_xticks(range(len(kbs)), [f"{kb:g}" for kb in kbs])
        ax.set_yticks(range(len(cas)), [f"{ca:g}" for ca in cas])
        ax.set_xlim(-0.6, len(kbs) - 0.4)
        ax.set_ylim(-0.6, len(cas) - 0.4)
        ax.set(xlabel="KB", title=title)
        ax.grid(alpha=0.2)
    axes[0].set_ylabel("Ca")
    fig.legend(loc="lower center", ncol=8, fontsize=7, frameon=False)
    n = ws.MeshSpec(**__import__("tomllib").loads(report["scene"])["mesh"]).n
    device = next(iter(report["meta"]["devices"].values()))
    fig.suptitle(
        textwrap.fill(
            f"{stems(paths)}: n = {n}, seeds {', '.join(map(str, seeds))} left to right; "
            f"filled: passed the steady test (1e-4 over 5 strain), open: still moving; number: the strain where it "
            f"first passed, or (open) where its last leg ended; "
            f"RK4 dt {step_text(legs)}, {sum(leg['steps'] for leg in legs)} steps, "
            f"{sum(leg['wall_seconds'] for leg in legs):.0f} s on {device} - "
            f"examples/reproduction/n20/gpu_ensemble.py --plot-map",
            140,
        ),
        fontsize=7,
    )
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(png)
    plt.close(fig)
    print(f"wrote {png}")
    return 0


def print_permeation(npz: Path, n: int) -> int:
    """mean |n . (v_interp - v_stokeslet)| / rate at triangle centres (warpsheet.analysis.permeation)
    of each sheet's saved positions, on the CPU; forces from the positions."""
    from warpsheet.analysis.permeation import permeation

    data = np.load(npz)
    base = base_scene(n, "cpu", 1.0)
    mesh = ws.disc(n)
    if data["positions"].shape[1] != mesh.n_nodes:
        raise SystemExit(f"{npz}: {data['positions'].shape[1]} nodes, but the n = {n} disc has {mesh.n_nodes}")
    for x, kb, seed in zip(data["positions"], data["kb"], data["seed"]):
        p = permeation(base.replace(kb=float(kb), seed=int(seed)), mesh, x)
        print(
            f"n = {n}, kb {float(kb):g}, seed {int(seed)}: mean |w|/rate = {p.mean_abs / p.rate:.4g}, "
            f"max {np.abs(p.w).max() / p.rate:.3g}, area-weighted {p.area_weighted / p.rate:.4g}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
