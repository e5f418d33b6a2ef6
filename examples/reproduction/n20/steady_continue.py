"""Continue n = 20 runs that stopped at their strain limit until they pass the steady test,
so that each ends at a steady state rather than at its strain limit.

Each run that stopped at `strain` is continued in legs of --leg strain: a new run file whose
scene is the old one with `initial` = the previous leg's file (its last frame), no
perturbation, and the same integrator, tolerances and steady test. A chain stops when a leg
stops for any reason but the strain limit (steady, unbounded, blow-up) or when the total
strain reaches --until. Resumable: a finished leg is read back, an unfinished one resumes
from its checkpoint.

    python examples/reproduction/n20/steady_continue.py out/n20/flexible_ca025_seeds_n20/runs/*kb=0.001_*.h5 \\
        --out out/n20/steady --leg 100 --until 300

`--set key=value` changes every leg's scene (a tighter rtol, say); give such chains their own
--out, since a leg's file is named by its run and total strain only.

Writes OUT/LEG.h5 per leg and OUT/steady_continue.json (every leg: strain, l, shape, stop,
drift of l and of the largest dipole eigenvalue over the last 5 strain, steps, wall time);
--figure PNG draws every chain of that table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import h5py

from warpsheet.core.scene import Scene, apply_overrides
from warpsheet.io.provenance import cpu_model
from warpsheet.io.runfile import read_scene
from warpsheet.study.runs import run_scene, summarize_run

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from full_resolution import drift  # noqa: E402  (sibling script: the same drift measure as the report)


def total_strain(path: Path) -> float:
    """Strain since rest: a leg's own strain plus that of the chain behind it (attrs of this script)."""
    with h5py.File(path, "r") as f:
        own = float(f["observables/strain"][-1])
    before = (
        json.loads(path.with_suffix(".chain.json").read_text())["strain_before"]
        if path.with_suffix(".chain.json").is_file()
        else 0.0
    )
    return before + own


def leg_row(path: Path) -> dict:
    row = summarize_run(path)
    with h5py.File(path, "r") as f:
        s, l, dmax = (
            f["observables/strain"][:],
            f["observables/half_length"][:],
            f["observables/dipole_eigenvalues"][:, -1],
        )
    return {
        "file": str(path),
        "stop_reason": row["stop_reason"],
        "status": row["status"],
        "shape": row["shape"],
        "l": row["half_length"],
        "largest_dipole_eigenvalue": float(row["dipole_eigenvalues"][-1]),
        "intrinsic_viscosity": row["intrinsic_viscosity"],
        "leg_strain": row["strain"],
        "total_strain": total_strain(path),
        "drift_l": drift(s, l),
        "drift_dipole": drift(s, dmax),
        "steps": row["steps"],
        "wall_time_s": row["wall_time"],
    }


def continue_chain(
    source: Path, out: Path, leg: float, until: float, threads: int, overrides: list[str] = ()
) -> list[dict]:
    rows = [leg_row(source)]
    current = source
    while rows[-1]["stop_reason"] == "strain" and rows[-1]["total_strain"] < until - 1e-9:
        before = rows[-1]["total_strain"]
        length = min(leg, until - before)
        scene = read_scene(current).replace(initial=str(current.resolve()), perturb=0.0, strain=float(length))
        if overrides:
            scene = Scene.from_dict(apply_overrides(scene.to_dict(), list(overrides)))
        stem = source.stem.split("__")[0]
        target = out / f"{stem}__to{before + length:g}.h5"
        target.with_suffix(".chain.json").parent.mkdir(parents=True, exist_ok=True)
        target.with_suffix(".chain.json").write_text(
            json.dumps({"source": str(source), "previous": str(current), "strain_before": before})
        )
        t0 = time.perf_counter()
        print(
            f"[{time.strftime('%H:%M:%S')}] {stem}: strain {before:g} -> {before + length:g} into {target}", flush=True
        )
        result = run_scene(scene, target, threads=threads)
        if result.get("status") == "failed":
            rows.append(
                {
                    "file": str(target),
                    "status": "failed",
                    "error": result.get("error", ""),
                    "stop_reason": "failed",
                    "total_strain": before,
                }
            )
            break
        rows.append(leg_row(target) | {"this_call_s": time.perf_counter() - t0})
        r = rows[-1]
        print(
            f"[{time.strftime('%H:%M:%S')}] {stem}: stop {r['stop_reason']} at total strain {r['total_strain']:.4g}, "
            f"{r['shape']}, l = {r['l']:.6g}, drift l {r['drift_l']:.2g}/strain, dipole {r['drift_dipole']:.2g}/strain, "
            f"[eta] {r['intrinsic_viscosity']:.4g}",
            flush=True,
        )
        current = target
    return rows


def plot_chains(summary: dict, target: Path) -> None:
    """l and the largest dipole eigenvalue against the total strain of every chain (legs
    joined), the end of each chain marked by how it stopped."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5.4))
    folded_l, folded_d = [], []  # after the first 10 strain: the axes show the folded states, not the rest disc
    scenes = {stem: read_scene(entry["chain"][0]["file"]) for stem, entry in summary.items()}
    kbs = sorted({sc.kb for sc in scenes.values()}, reverse=True)
    colours = {kb: plt.cm.tab10(i % 10) for i, kb in enumerate(kbs)}  # colour: KB; line style: seed
    styles = {1: "-", 2: "--", 3: ":"}
    for stem, entry in sorted(summary.items()):
        colour, style = colours[scenes[stem].kb], styles.get(scenes[stem].seed, "-.")
        for leg in entry["chain"]:
            if leg.get("status") == "failed":
                continue
            with h5py.File(leg["file"], "r") as f:
                s, l = f["observables/strain"][:], f["observables/half_length"][:]
                d = f["observables/dipole_eigenvalues"][:, -1]
            start = leg["total_strain"] - s[-1]
            ax.plot(start + s, l, style, color=colour, lw=1.2)
            ax2.plot(start + s, d, style, color=colour, lw=1.2)
            folded_l += list(l[start + s > 10])
            folded_d += list(d[start + s > 10])
        last = entry["chain"][-1]
        mark = "o" if last["stop_reason"] == "steady" else "x"
        ax.plot([last["total_strain"]], [last["l"]], mark, color=colour, ms=7)
        ax2.plot([last["total_strain"]], [last["largest_dipole_eigenvalue"]], mark, color=colour, ms=7)
        ax.annotate(f" {last['shape']}", (last["total_strain"], last["l"]), fontsize=7, color=colour)
    if folded_l:
        for a_, v in ((ax, folded_l), (ax2, folded_d)):
            lo, hi = min(v), max(v)
            a_.set_ylim(lo - 0.08 * (hi - lo), hi + 0.08 * (hi - lo))
    ax.set_xlabel("strain since rest")
    ax.set_ylabel("half-length l / a")
    ax2.set_xlabel("strain since rest")
    ax2.set_ylabel("largest dipole eigenvalue")
    for a_ in (ax, ax2):
        a_.grid(alpha=0.3)
    for kb, colour in colours.items():
        ax.plot([], [], "-", color=colour, label=f"KB = {kb:g}")
    for seed, style in styles.items():
        ax.plot([], [], style, color="k", label=f"seed {seed}")
    ax.plot([], [], "ko", label="passed the steady test")
    ax.plot([], [], "kx", label="stopped at the strain limit")
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, ncol=5, loc="lower center", frameon=False)
    cpu = next(iter(summary.values()))["cpu"]
    fig.suptitle(
        f"n = 20 flexible sheets, Ca = 0.25, continued to a steady state (legs of 100 strain); "
        f"CPU {cpu}, Warp {next(iter(summary.values()))['warp']}",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    target.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(target, dpi=130)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path, help="run files that stopped at their strain limit")
    p.add_argument("--out", type=Path, default=Path("out/n20/steady"))
    p.add_argument("--leg", type=float, default=100.0, help="strain per continuation run")
    p.add_argument("--until", type=float, default=300.0, help="total strain (from rest) at which a chain gives up")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--figure", type=Path, default=None, help="draw every chain in the table into this PNG")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="change every leg's scene, e.g. --set rtol=1e-5 (repeatable)",
    )
    args = p.parse_args(argv)
    if not args.leg > 0 or not args.until > 0:
        p.error("--leg and --until must be > 0")
    missing = [str(r) for r in args.runs if not r.is_file()]
    if missing:
        p.error(f"runs: no such file: {', '.join(missing)}")
    summary_path = args.out / "steady_continue.json"
    for source in args.runs:
        entry = {
            "chain": continue_chain(source, args.out, args.leg, args.until, args.threads, args.overrides),
            "overrides": args.overrides,
            "cpu": cpu_model(),
            "warp": __import__("warp").__version__,
            "load": os.getloadavg(),
        }
        args.out.mkdir(parents=True, exist_ok=True)
        # Read the table again just before writing (and replace it whole): two of these running
        # at once on different runs each keep the other's chains.
        summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
        summary[source.stem] = entry
        partial = summary_path.with_suffix(f".{os.getpid()}.tmp")
        partial.write_text(json.dumps(summary, indent=1, default=float))
        os.replace(partial, summary_path)
    if args.figure is not None:
        plot_chains(json.loads(summary_path.read_text()), args.figure)
        print(f"wrote {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
