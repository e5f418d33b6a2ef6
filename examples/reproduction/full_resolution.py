"""Numbers and figures of the full-resolution (n = 20) section of docs/reports/reproduction.md, from
the run files and results tables that examples/reproduction/full_resolution.sh writes
under out/n20. A part whose data is missing is skipped with a message; every number it
prints is also kept in OUT/full_resolution_summary.json and FIGURES/reproduction-n20-summary.json.

    python examples/reproduction/full_resolution.py --data out/n20 --figures docs/figures [--only PART ...]
"""

from __future__ import annotations

import glob
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import h5py
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling scripts make_figures.py and stability.py
from make_figures import (  # noqa: E402
    SHAPE_COLOURS,
    _inside_fold,
    cross_section,
    flexible_bifurcation,
    make_report,
    ramps_by,
    square_limits,
    velocity_slices,
)

from warpsheet.analysis.classify import classify_cuts  # noqa: E402
from warpsheet.analysis.field import load_state  # noqa: E402
from warpsheet.analysis.permeation import fitted_order, permeation, trend  # noqa: E402
from warpsheet.analysis.stability import StabilityResult  # noqa: E402
from warpsheet.analysis.viscosity import RIGID_DISC_IN_PLANE, intrinsic_viscosity  # noqa: E402
from warpsheet.io.runfile import read_scene  # noqa: E402
from warpsheet.runner import sheet_thickness  # noqa: E402
from warpsheet.study.runs import read_table, summarize_run  # noqa: E402

KB_COLOURS = {5e-3: "tab:blue", 1e-3: "tab:orange", 3e-4: "tab:green", 1e-4: "tab:red", 5e-4: "tab:purple"}
SEED_STYLES = {1: "-", 2: "--", 3: ":"}
RELAX = 0.1  # strain each carried shape is advanced before its permeation is measured
TREND_SIZES = (8, 12, 16, 20, 28)
CONTINUED_FROM = 37.0  # strain of the rtol 1e-6 n = 20 taco frame that taco_continue.toml starts from


def nodes(n: int) -> int:
    return 2 * n * n + 2 * n + 1


def cpu_note() -> str:
    try:
        model = [
            ln.split(":", 1)[1].strip()
            for ln in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
            if ln.startswith("Model name")
        ][0]
    except (OSError, IndexError):
        model = platform.processor() or "CPU"
    return f"{model}, 2 shared cores, float64"


def table(directory: Path, n: int | None = None):
    """Rows of a results table that did not fail (and on disc n, if given); None if missing."""
    path = directory / "results.h5"
    if not path.is_file():
        print(f"  no table {path}", file=sys.stderr)
        return None
    t = read_table(path)
    if "status" not in t:  # no finished run yet
        return None
    keep = t["status"] != "failed"
    if n is not None:
        keep &= t["mesh.n"] == n
    return {k: v[keep] for k, v in t.items()}


def merged(*tables):
    tables = [t for t in tables if t is not None and len(t["run_id"])]
    if not tables:
        return None
    keys = set.intersection(*(set(t) for t in tables))
    return {k: np.concatenate([t[k] for t in tables]) for k in keys}


def run_series(path):
    """Strain, l, largest dipole eigenvalue, [eta], last positions, triangles, scene of a run file."""
    scene = read_scene(path)
    with h5py.File(path, "r") as f:
        strain = f["observables/strain"][:]
        dipole = f["observables/dipole"][:]
        out = dict(
            strain=strain,
            l=f["observables/half_length"][:],
            dmax=f["observables/dipole_eigenvalues"][:, -1],
            x=f["trajectory/positions"][-1],
            tri=f["mesh/triangles"][:],
            steps=int(f.attrs.get("steps", 0)),
            wall=float(f.attrs.get("wall_time", np.nan)),
        )
        if "steps" not in f.attrs and "checkpoint" in f:  # stopped by its budget: counted to its checkpoint
            out.update(steps=int(f["checkpoint"].attrs["step"]), wall=float(f["checkpoint"].attrs["wall_time"]))
    ok = np.all(np.isfinite(dipole), axis=(1, 2)) & (strain > 0)
    eta = np.full(len(strain), np.nan)
    eta[ok] = intrinsic_viscosity(dipole[ok], scene.velocity_gradient, scene.ca)
    out.update(eta=eta, scene=scene)
    return out


def drift(s, values, window=5.0) -> float:
    """Relative change per strain over the last `window` strain (how settled a run is)."""
    if len(s) < 2 or s[-1] - s[0] < window:
        return np.nan
    i = np.searchsorted(s, s[-1] - window)
    return float(abs(values[-1] - values[i]) / (abs(values[-1]) * (s[-1] - s[i])))


def run_line(name: str, t, i: int, r: dict, stop: str) -> str:
    """The summary line of row i of results table t, whose run_series is r."""
    return (
        f"{name}: {t['shape'][i]}, l={t['half_length'][i]:.5g}, largest dipole eigenvalue "
        f"{t['dipole_eigenvalues'][i, -1]:.5g}, [eta]={t['intrinsic_viscosity'][i]:.4g}, stop "
        f"{stop} at strain {t['strain'][i]:.4g}; relative drift over the last 5 strain: l "
        f"{drift(r['strain'], r['l']):.2g}/strain, largest dipole eigenvalue "
        f"{drift(r['strain'], r['dmax']):.2g}/strain; {r['steps']} steps, {r['wall'] / 60:.1f} min wall"
    )


# -- item 2: flexible sheets at Ca = 0.25 --------------------------------------------------------


def flexible_tables(data):
    return merged(table(data / "flexible_ca025"), table(data / "flexible_ca025_seeds"))


def flexible_ca025(data, figs):
    t = flexible_tables(data)
    if t is None:
        return None
    kbs = sorted(set(t["kb"]), reverse=True)
    cases = sorted({(int(n), int(s)) for n, s in zip(t["mesh.n"], t["seed"])}, key=lambda c: (-c[0], c[1]))
    fig = plt.figure(figsize=(12, 4.0 + 2.2 * len(cases)), dpi=150)
    grid = fig.add_gridspec(1 + len(cases), len(kbs), height_ratios=[1.6] + [1.0] * len(cases))
    ax_l = fig.add_subplot(grid[0, : len(kbs) // 2])
    ax_d = fig.add_subplot(grid[0, len(kbs) // 2 :])
    lines = []
    for col, kb in enumerate(kbs):
        for row, (n, seed) in enumerate(cases):
            idx = np.flatnonzero((t["kb"] == kb) & (t["seed"] == seed) & (t["mesh.n"] == n))
            ax = fig.add_subplot(grid[1 + row, col])
            if not len(idx):
                ax.axis("off")
                continue
            i = idx[0]
            r = run_series(t["run_file"][i])
            stop = t["stop_reason"][i] or "budget"
            kw = dict(color=KB_COLOURS.get(kb, "k"))
            if n == 20:
                kw.update(lw=1.8, ls="-", label=f"KB={kb:g}, n=20")
            else:
                kw.update(lw=0.7, ls=SEED_STYLES.get(seed, "-."), alpha=0.8)
            ax_l.plot(r["strain"], r["l"], **kw)
            ax_d.plot(r["strain"], r["dmax"], **kw)
            shown = dict(
                x=r["x"], tri=r["tri"], shape=t["shape"][i], l=t["half_length"][i], stop=stop, strain=t["strain"][i]
            )
            cont = table(data / "taco_continue") if (n, kb, seed) == (20, 1e-3, 1) else None
            if cont is not None and len(cont["run_id"]):  # the continued taco is the furthest this sheet got
                rc = run_series(cont["run_file"][0])
                shown = dict(
                    x=rc["x"],
                    tri=rc["tri"],
                    shape=cont["shape"][0],
                    l=cont["half_length"][0],
                    stop=cont["stop_reason"][0] or "budget",
                    strain=cont["strain"][0] + CONTINUED_FROM,
                )
            cross_section(ax, shown["x"], shown["tri"], colour=SHAPE_COLOURS.get(shown["shape"], "k"))
            square_limits(ax, shown["x"])
            ax.set_title(
                f"n={n}, KB={kb:g}, seed {seed}: {shown['shape']}\nl={shown['l']:.4f} "
                f"({shown['stop']} at {shown['strain']:.3g})",
                fontsize=7,
            )
            lines.append(run_line(f"n={n} KB={kb:g} seed={seed}", t, i, r, stop))
    reference = data / "tolerance_check" / "kb=0.001_seed=1_rtol1e-6.h5"
    cont = table(data / "taco_continue")
    if reference.is_file():
        r = run_series(reference)
        ax_l.plot(r["strain"], r["l"], "k-", lw=0.6, label="KB=1e-3, n=20, rtol 1e-6")
        ax_d.plot(r["strain"], r["dmax"], "k-", lw=0.6)
    if cont is not None and len(cont["run_id"]):
        r = run_series(cont["run_file"][0])
        kw = dict(color=KB_COLOURS[1e-3], lw=1.8, ls="--")
        ax_l.plot(r["strain"] + CONTINUED_FROM, r["l"], label=f"KB=1e-3, n=20, continued from {CONTINUED_FROM:g}", **kw)
        ax_d.plot(r["strain"] + CONTINUED_FROM, r["dmax"], **kw)
        stop = cont["stop_reason"][0] or "budget"
        lines.append(
            f"n=20 KB=0.001 seed=1 continued from strain {CONTINUED_FROM:g} (rtol 1e-6 run) with rtol 1e-4: "
            f"{cont['shape'][0]}, l={cont['half_length'][0]:.5g}, largest dipole eigenvalue "
            f"{cont['dipole_eigenvalues'][0, -1]:.5g}, [eta]={cont['intrinsic_viscosity'][0]:.4g}, stop {stop} at strain "
            f"{cont['strain'][0] + CONTINUED_FROM:.4g}; relative drift over the last 5 strain: l "
            f"{drift(r['strain'], r['l']):.2g}/strain, largest dipole eigenvalue {drift(r['strain'], r['dmax']):.2g}/strain; "
            f"{r['steps']} steps, {r['wall'] / 60:.1f} min wall"
        )
    for ax, name in ((ax_l, "half-length l"), (ax_d, "largest dipole eigenvalue")):
        ax.set_xlabel("strain")
        ax.set_ylabel(name)
    ax_l.legend(fontsize=7, title="thick: n=20 seed 1; thin: n=8 seeds 1 solid, 2 dashed, 3 dotted", title_fontsize=6)
    fig.suptitle(
        f"flexible neo-Hookean sheets, Ca = 0.25, from rest + 1e-3 random out-of-plane perturbation; rows: final\n"
        f"cross-sections (x-y, mid-length) - n = 20 (841 nodes) and n = 8 (145), bs32 rtol 1e-4, {cpu_note()}",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(figs / "reproduction-n20-flexible_ca025.png")
    plt.close(fig)
    return lines


def tolerance(data, figs):
    """The n = 20 KB = 1e-3 run made first at rtol 1e-6 (stopped at strain 37) against the
    rtol 1e-4 run of the same scene: l and the largest dipole eigenvalue at common frames."""
    reference = data / "tolerance_check" / "kb=0.001_seed=1_rtol1e-6.h5"
    t = table(data / "flexible_ca025")
    if t is None or not reference.is_file():
        return None
    idx = np.flatnonzero((t["kb"] == 1e-3) & (t["seed"] == 1))
    if not len(idx):
        return None
    a, b = run_series(reference), run_series(t["run_file"][idx[0]])
    common, ia, ib = np.intersect1d(np.round(a["strain"], 6), np.round(b["strain"], 6), return_indices=True)
    dl = np.abs(a["l"][ia] - b["l"][ib]) / b["l"][ib]
    dd = np.abs(a["dmax"][ia] - b["dmax"][ib]) / np.abs(b["dmax"][ib])
    last = common[-1]
    with h5py.File(reference, "r") as fa, h5py.File(t["run_file"][idx[0]], "r") as fb:
        xa = fa["trajectory/positions"][ia[-1]]
        xb = fb["trajectory/positions"][ib[-1]]
    shape = float(np.sqrt(np.mean(np.sum((xa - xa.mean(0) - (xb - xb.mean(0))) ** 2, axis=1))))
    return [
        f"rtol 1e-6 against 1e-4 (bs32, n=20, KB=1e-3, seed 1), {len(common)} common frames to strain {last:.4g}: "
        f"largest relative difference in l {dl.max():.2g} (at strain {common[np.argmax(dl)]:.3g}), in the largest "
        f"dipole eigenvalue {dd.max():.2g}; RMS node distance at strain {last:.4g}: {shape:.2g} a; steps to strain "
        f"{last:.4g}: {a['steps']} (rtol 1e-6, whole run) against {b['steps']} (rtol 1e-4, whole run to strain "
        f"{b['strain'][-1]:.4g})"
    ]


# -- item 3: above the stiff critical Ca ----------------------------------------------------------


def above_critical(data, figs):
    t = table(data / "above_critical")
    if t is None:
        return None
    fig, (ax_l, ax_d, ax_x) = plt.subplots(1, 3, figsize=(12, 3.6), dpi=150)
    lines = []
    for i in np.lexsort((t["perturb"], -t["kb"])):
        r = run_series(t["run_file"][i])
        stiff = np.isinf(t["kb"][i])
        label = (
            f"stiff (perturbation {t['perturb'][i]:g}: removed)"
            if stiff
            else f"KB={t['kb'][i]:g}, perturbation {t['perturb'][i]:g}"
        )
        (line,) = ax_l.plot(r["strain"], r["l"], "--" if stiff and t["perturb"][i] > 1e-3 else "-", label=label)
        ax_d.semilogy(r["strain"], r["dmax"], color=line.get_color())
        if not stiff:
            cross_section(ax_x, r["x"], r["tri"], colour=line.get_color())
            square_limits(ax_x, r["x"])
        thickness = float(np.ptp(r["x"][:, 1]))
        lines.append(
            f"{label}: {t['stop_reason'][i]} at strain {t['strain'][i]:.4g}, l={t['half_length'][i]:.4g}, shape "
            f"{t['shape'][i]}, out-of-plane extent {thickness:.3g}, largest dipole eigenvalue "
            f"{t['dipole_eigenvalues'][i, -1]:.4g}, [eta]={t['intrinsic_viscosity'][i]:.4g}; {r['steps']} steps, "
            f"{r['wall'] / 60:.1f} min wall"
        )
    check = table(data / "stiff_ca04_check")
    if check is not None and len(check["run_id"]):
        r = run_series(check["run_file"][0])
        start = float(str(r["scene"].initial).rsplit("@", 1)[1])
        ax_l.plot(
            r["strain"] + start, r["l"], "k:", lw=1.5, label=f"stiff, continued from strain {start:g} with rtol 1e-6"
        )
        ax_d.semilogy(r["strain"] + start, r["dmax"], "k:", lw=1.5)
        lines.append(
            f"check: the stiff run continued from strain {start:g} with rtol 1e-6: {check['stop_reason'][0]} at strain "
            f"{check['strain'][0] + start:.4g}, l={check['half_length'][0]:.4g}, {r['steps']} steps, {r['wall'] / 60:.1f} min wall"
        )
    ax_x.set_title("final cross-sections (x-y, mid-length)", fontsize=8)
    for ax, name in ((ax_l, "half-length l"), (ax_d, "largest dipole eigenvalue")):
        ax.set_xlabel("strain")
        ax.set_ylabel(name)
    ax_l.legend(fontsize=6)
    fig.suptitle(f"Ca = 0.4 from rest, neo-Hookean - n = 20, bs32 rtol 1e-4, {cpu_note()}", fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(figs / "reproduction-n20-above_critical.png")
    plt.close(fig)
    return lines


def continued_chains(*tables: Path) -> list[list[dict]]:
    """Every chain (its legs; the first is the run it continues) of those n20/steady_continue.py
    tables (OUT/steady_continue.json) that exist, in their order."""
    return [entry["chain"] for table in tables if table.is_file() for entry in json.loads(table.read_text()).values()]


def chain_series(chain: list[dict]):
    """run_series of a steady_continue.py chain's legs joined into one: strain counted from the
    first leg's start; the last leg's positions."""
    legs = [run_series(leg["file"]) for leg in chain]
    offsets = [leg["total_strain"] - leg["leg_strain"] for leg in chain]
    joined = dict(legs[-1])
    for key in ("strain", "l", "dmax", "eta"):
        joined[key] = np.concatenate([r[key] + (o if key == "strain" else 0.0) for r, o in zip(legs, offsets)])
    joined.update(steps=sum(r["steps"] for r in legs), wall=sum(r["wall"] for r in legs))
    return joined


def above_critical_folded(data, figs):
    """Item 3 from a folded start (n20/above_critical_folded.toml, each run continued by
    steady_continue.py): l(t), the largest dipole eigenvalue and the final cross-sections of
    KB = 5e-4 sheets at Ca = 0.4 started from steady folded Ca = 0.25 states, with those
    starts' own cross-sections."""
    t = table(data / "above_critical_folded")
    if t is None:
        return None
    chains = {
        Path(chain[0]["file"]).name: chain
        for chain in continued_chains(data / "above_critical_folded" / "continued" / "steady_continue.json")
    }
    fig, (ax_l, ax_d, ax_x, ax_0) = plt.subplots(1, 4, figsize=(15, 3.6), dpi=150)
    lines, ends = [], []
    for i in np.argsort(t["run_file"]):
        chain = chains.get(Path(t["run_file"][i]).name)
        r = chain_series(chain) if chain else run_series(t["run_file"][i])
        first = run_series(t["run_file"][i])
        start = run_series(str(first["scene"].initial))
        last = summarize_run(chain[-1]["file"]) if chain else {k: t[k][i] for k in t}
        name = (
            f"from the KB={start['scene'].kb:g} {summarize_run(first['scene'].initial)['shape']} "
            f"(seed {start['scene'].seed})"
        )
        (line,) = ax_l.plot(r["strain"], r["l"], label=name)
        ax_d.plot(r["strain"], r["dmax"], color=line.get_color())
        cross_section(ax_x, r["x"], r["tri"], colour=line.get_color())
        cross_section(ax_0, start["x"], start["tri"], colour=line.get_color())
        ends += [r["x"], start["x"]]
        lines.append(
            f"{name} (l {start['l'][-1]:.5g}, [eta] {start['eta'][-1]:.4g} at Ca 0.25): after 60 strain l="
            f"{first['l'][-1]:.5g}, shape {t['shape'][i]}; {last['stop_reason']} at strain {r['strain'][-1]:.4g}, "
            f"l={last['half_length']:.5g}, shape {last['shape']}, out-of-plane extent {np.ptp(r['x'][:, 1]):.3g}, "
            f"largest dipole eigenvalue {r['dmax'][-1]:.4g}, [eta]={last['intrinsic_viscosity']:.4g}; drift over "
            f"the last 5 strain: l {drift(r['strain'], r['l']):.2g}/strain, [eta] {eta_drift(r):.2g}/strain; "
            f"{r['steps']} steps, {r['wall'] / 60:.1f} min wall in {len(chain or [1])} leg(s)"
        )
    for ax in (ax_x, ax_0):
        square_limits(ax, np.concatenate(ends))
    ax_x.set_title("cross-sections at the end (x-y, mid-length)", fontsize=8)
    ax_0.set_title("the starts: steady at Ca = 0.25", fontsize=8)
    for ax, name in ((ax_l, "half-length l"), (ax_d, "largest dipole eigenvalue")):
        ax.set_xlabel("strain at Ca = 0.4")
        ax.set_ylabel(name)
    ax_l.legend(fontsize=6)
    fig.suptitle(
        f"Ca = 0.4, KB = 5e-4, c = 0 from folded starts (from rest the same sheet runs away) - n = 20, "
        f"bs32 rtol 1e-4, {cpu_note()}",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(figs / "reproduction-n20-above_critical_folded.png")
    plt.close(fig)
    return lines


# -- item 7: permeation against mesh size ---------------------------------------------------------


def taco_runs(data):
    """{n: run file} of the KB = 1e-3, seed 1 runs at Ca = 0.25 on every disc."""
    out = {}
    for name in (
        "taco_mesh",
        "flexible_ca025",
        "taco_continue",
    ):  # later tables override: the continued n = 20 taco last
        t = table(data / name)
        if t is None:
            continue
        offset = CONTINUED_FROM if name == "taco_continue" else 0.0
        for i in range(len(t["run_id"])):
            if t["kb"][i] == 1e-3 and t["seed"][i] == 1 and t["ca"][i] == 0.25:
                out[int(t["mesh.n"][i])] = (
                    str(t["run_file"][i]),
                    str(t["shape"][i]),
                    str(t["stop_reason"][i] or "budget"),
                    float(t["strain"][i]) + offset,
                )
    return dict(sorted(out.items()))


def permeation_figure(data, figs):
    runs = taco_runs(data)
    if 20 not in runs:
        return None
    lines = []
    independent = []
    for n, (path, shape, stop, strain) in runs.items():
        state = load_state(path)
        p = permeation(state.scene, state.mesh, state.positions, state.forces)
        independent.append(dict(n=n, mean_abs=p.mean_abs, rate=p.rate, max_abs=float(np.abs(p.w).max())))
        lines.append(
            f"independent n={n} ({shape}, {stop} at strain {strain:.3g}): mean |w|/rate = {p.mean_abs / p.rate:.4g}, "
            f"max {np.abs(p.w).max() / p.rate:.3g}"
        )
    taco = load_state(runs[20][0])
    t0 = time.perf_counter()
    relaxed = trend(taco, sizes=TREND_SIZES, relax_strain=RELAX, progress=False)
    carried = trend(taco, sizes=TREND_SIZES)
    for r, c in zip(relaxed, carried):
        lines.append(
            f"n=20 taco carried to n={r['n']}: relaxed {RELAX:g} strain mean |w|/rate = {r['mean_abs'] / r['rate']:.4g} "
            f"(max {r['max_abs'] / r['rate']:.3g}); carried only {c['mean_abs'] / c['rate']:.4g}"
        )
    slope_ind = fitted_order(independent) if len(independent) > 1 else np.nan
    lines.append(
        f"fitted slope d log|w| / d log n: independent states {slope_ind:.3f} (n={','.join(str(r['n']) for r in independent)}); "
        f"carried n=20 taco relaxed {fitted_order(relaxed):.3f}, carried only {fitted_order(carried):.3f}; "
        f"trend wall time {time.perf_counter() - t0:.0f} s"
    )
    fig, ax = plt.subplots(figsize=(5.6, 4.0), dpi=150)
    for rows, style, label in (
        (independent, "o-", f"independent taco runs (slope {slope_ind:.2f})"),
        (relaxed, "s-", f"n=20 taco carried, relaxed {RELAX:g} strain (slope {fitted_order(relaxed):.2f})"),
        (carried, "^--", f"n=20 taco carried only (slope {fitted_order(carried):.2f})"),
    ):
        ax.loglog([r["n"] for r in rows], [r["mean_abs"] / r["rate"] for r in rows], style, ms=4, label=label)
    ax.set_xticks(TREND_SIZES, [str(k) for k in TREND_SIZES])
    ax.set_xlabel("mesh n")
    ax.set_ylabel("mean |n.(v_interp - v_S)| / (rate a)")
    ax.legend(fontsize=6)
    ax.set_title(f"permeation error of the Ca=0.25, KB=1e-3 taco - {cpu_note()}", fontsize=7)
    fig.tight_layout()
    fig.savefig(figs / "reproduction-n20-permeation.png")
    plt.close(fig)
    return lines


# -- item 8: velocity slices --------------------------------------------------------------------


def steady_chain_ends(data) -> dict:
    """{run file: (shape, total strain)} of the last leg of every `n20/steady_continue.py` chain
    that passed the steady test."""
    ends = {}
    for chain in continued_chains(data / "steady" / "steady_continue.json"):
        last = chain[-1]
        if last["stop_reason"] == "steady" and Path(last["file"]).is_file():
            ends[last["file"]] = (last["shape"], float(last["total_strain"]))
    return ends


def n20_states(data):
    """({shape: run file}, {run file: total strain}) of a flat, a taco, an S and a heart among the
    n = 20 flexible runs that did not run away: steady ones first (the continued chains' ends
    count), then the taco of the study's KB = 1e-3 case, then the latest strain."""
    candidates, strains = {}, {}
    for name in ("flexible_ca025", "taco_continue", "above_critical"):
        t = table(data / name, n=20)
        if t is None:
            continue
        for i in range(len(t["run_id"])):
            if (
                np.isfinite(t["kb"][i])
                and t["stop_reason"][i] in ("steady", "strain", "")
                and t["shape"][i] != "unclassified"
            ):
                strain = float(t["strain"][i]) + (CONTINUED_FROM if name == "taco_continue" else 0.0)
                rank = (t["stop_reason"][i] == "steady", bool(np.isclose(t["kb"][i], 1e-3)), strain)
                candidates.setdefault(str(t["shape"][i]), []).append((rank, str(t["run_file"][i])))
                strains[str(t["run_file"][i])] = strain
    for path, (shape, strain) in steady_chain_ends(data).items():
        candidates.setdefault(shape, []).append(((True, bool(np.isclose(read_scene(path).kb, 1e-3)), strain), path))
        strains[path] = strain
    found = {shape: max(c)[1] for shape, c in candidates.items()}
    stiff = table(data / "stiff_ca025")
    settled_flat = "flat" in candidates and max(candidates["flat"])[0][0]
    if not settled_flat and stiff is not None and len(stiff["run_id"]):
        found["flat"] = str(stiff["run_file"][0])  # the state a KB = 5e-3 sheet settles on
        strains[found["flat"]] = float(stiff["strain"][0])
    return {s: found[s] for s in ("flat", "taco", "S", "heart") if s in found}, strains


def fields(data, figs):
    states, strains = n20_states(data)
    if not states:
        return None

    def where(path, state):
        return f"seed {state.scene.seed}, strain {strains.get(str(path), state.strain):.4g}"

    return velocity_slices(
        data,
        figs / "reproduction-n20-fields.png",
        states,
        panel_title=lambda shape, path, state: (
            f"{shape}: Ca={state.scene.ca:g}, KB={state.scene.kb:g}, {where(path, state)}, n=20"
        ),
        line=lambda shape, path, state, field, seconds: (
            f"{shape}: {Path(path).parent.parent.name}/{Path(path).name} (Ca={state.scene.ca:g}, KB={state.scene.kb:g}, "
            f"{where(path, state)}); {_inside_fold(field)}; the 121x121 grid took {seconds:.0f} s"
        ),
        suptitle=f"plane across the stretching axis at mid-length (top: |v|; bottom: in-plane strain rate over the "
        f"background's)\nn = 20, {cpu_note()}",
        title_size=7,
    )


# -- item 6: flexible bifurcation diagrams ----------------------------------------------------------

# the n = 20 ramp sweeps (n20/*.toml), in the order full_resolution.sh runs them
FLEXIBLE_RAMPS = (
    "flexible_ramps",
    "flexible_ramps_high",
    "flexible_ramps_kb5e-3",
    "flexible_ramps_down_kb1e-3",
    "flexible_ramps_down_kb3e-4",
    "flexible_ramps_down_kb2e-3",
    "flexible_ramps_down_kb5e-3",
)


def flexible_ramps(data, figs):
    """The n = 20 ramps of n20/flexible_ramps.toml (and flexible_ramps_high.toml, which goes on
    from the last KB = 3e-4 step), with the stiff c = 1e-5 branch of
    branch_points.py (DATA/../branch_points/n20-c1e-05.h5) where it is there."""
    stiff = data.parent / "branch_points" / "n20-c1e-05.h5"
    fold = None
    if stiff.is_file():
        with h5py.File(stiff, "r") as f:
            kinds, params = f["branch/folds/kind"][:].astype(str), f["branch/folds/param"][:]
        fold = float(params[kinds == "max"][0])  # the end of the compact branch
    curves = [
        (ca, l_s, stable)
        for _, ca, l_s, _, stable in stiff_branches(data.parent / "branch_points" / "n20-c1e-05-viscosity.json")
    ]
    return flexible_bifurcation(
        data,
        figs,
        target="reproduction-n20-flexible_bifurcation.png",
        strain_limit=60.0,
        stiff_fold=fold,
        stiff_branch=curves or None,
        sweeps=FLEXIBLE_RAMPS,
        ramps="each step from the last one's state; KB = 5e-3 up from its steady Ca = 0.25 taco",
        ramp_labels={"up": "Ca up", "down": "Ca down from a stretched state"},
        continued=continued_bracket_ends(data),
    )


def continued_bracket_ends(data) -> dict:
    """{ramp step file: its chain's end} for the bracket ends that steady_continue.py ran on
    (DATA/bracket_checks/*, and the KB = 5e-3 down ramp's 0.345 step)."""
    out = {}
    for chain in continued_chains(
        *sorted((data / "bracket_checks").glob("*/steady_continue.json")),
        data / "flexible_ramps_down_kb5e-3" / "continued" / "steady_continue.json",
    ):
        last = chain[-1]
        if last.get("status") == "failed":
            continue
        out[str(Path(chain[0]["file"]).resolve())] = {
            "l": last["l"],
            "stop": last["stop_reason"],
            "strain": last["total_strain"],
            "shape": last["shape"],
        }
    return out


# -- item 9: intrinsic extensional viscosity ------------------------------------------------------


def viscosity(data, figs):
    stiff = ramps_by(data, "viscosity_stiff", "mesh.n") if (data / "viscosity_stiff").is_dir() else {}
    fmap = table(data / "map_compact")
    flex20 = table(data / "flexible_ca025", n=20)
    above = merged(table(data / "above_critical"), table(data / "taco_continue"))
    if not stiff and fmap is None and flex20 is None:
        return None
    lines = [
        f"rigid disc in the stretching plane: [eta] = 28/9 = {RIGID_DISC_IN_PLANE:.4f} (tests/analysis/test_viscosity.py)"
    ]
    fig, (ax_s, ax_f) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=150)
    markers = {8: "o", 12: "s", 20: "D"}
    for n, results in sorted(stiff.items()):
        for res in results:
            steps = sorted(
                (s for s in res.steps if s.role in ("step", "refine") and s.row.get("status") != "failed"),
                key=lambda s: s.value,
            )
            ca = np.array([s.value for s in steps])
            eta = np.array(
                [summarize_run(s.path)["intrinsic_viscosity"] if Path(s.path).is_file() else np.nan for s in steps]
            )
            reason = [s.row.get("stop_reason") for s in steps]
            bounded = np.array([r in ("steady", "strain") for r in reason])
            colour = "tab:blue" if res.spec.name == "up" else "tab:red"
            ax_s.semilogy(
                ca[bounded],
                eta[bounded],
                markers.get(n, "x") + "-",
                color=colour,
                ms=4,
                mfc="none" if n != 12 else colour,
                label=f"{'from rest (Ca up)' if res.spec.name == 'up' else 'from l = 6 (Ca down)'}, n={n}",
            )
            for s, e, ok in zip(steps, eta, bounded):
                lines.append(
                    f"stiff c=1e-5 n={n} {res.spec.name} Ca={s.value:.4g}: {s.describe()}, [eta]={e:.4g}"
                    + ("" if ok else " (ran away: no steady viscosity)")
                )
    ax_s.axhline(RIGID_DISC_IN_PLANE, color="k", lw=0.6, ls=":", label="rigid disc 28/9")
    ax_s.set_xlabel("Ca")
    ax_s.set_ylabel("[eta]_E (per n a^3)")
    ax_s.set_title("stiff sheets, c = 1e-5: both branches", fontsize=8)
    ax_s.legend(fontsize=6)
    if fmap is not None:
        for kb in sorted(set(fmap["kb"]), reverse=True):
            idx = np.flatnonzero(fmap["kb"] == kb)
            idx = idx[np.argsort(fmap["ca"][idx])]
            bounded = np.isin(fmap["stop_reason"][idx], ["steady", "strain", ""])  # "": stopped by its budget
            ax_f.semilogy(
                fmap["ca"][idx][bounded],
                fmap["intrinsic_viscosity"][idx][bounded],
                "o-",
                ms=3,
                mfc="none",
                color=KB_COLOURS.get(kb, "k"),
                label=f"KB={kb:g}, n={int(fmap['mesh.n'][0])}",
            )
            for i in idx:
                lines.append(
                    f"map n={fmap['mesh.n'][i]} Ca={fmap['ca'][i]:g} KB={kb:g}: {fmap['shape'][i]}, l={fmap['half_length'][i]:.4g}, "
                    f"{fmap['stop_reason'][i]} at strain {fmap['strain'][i]:.3g}, [eta]={fmap['intrinsic_viscosity'][i]:.4g}"
                )
    for t in (flex20, above):
        if t is None:
            continue
        for i in range(len(t["run_id"])):
            if not np.isfinite(t["kb"][i]) or t["stop_reason"][i] not in ("steady", "strain", ""):
                continue  # runaways have no steady viscosity; "" is a run stopped by its budget
            ax_f.semilogy(
                [t["ca"][i]],
                [t["intrinsic_viscosity"][i]],
                "D",
                ms=5,
                color=KB_COLOURS.get(t["kb"][i], "k"),
                label=f"n=20, KB={t['kb'][i]:g}" if t["seed"][i] == 1 else None,
            )
            continued = "initial" in t and str(t["initial"][i]).endswith(".h5")
            lines.append(
                f"n=20 Ca={t['ca'][i]:g} KB={t['kb'][i]:g} seed {t['seed'][i]}{' (continued taco)' if continued else ''}: "
                f"{t['shape'][i]}, [eta]={t['intrinsic_viscosity'][i]:.4g} ({t['stop_reason'][i] or 'budget'} at "
                f"{t['strain'][i] + (CONTINUED_FROM if continued else 0.0):.3g})"
            )
    ax_f.axhline(RIGID_DISC_IN_PLANE, color="k", lw=0.6, ls=":")
    ax_f.set_xlabel("Ca")
    ax_f.set_ylabel("[eta]_E (per n a^3)")
    ax_f.set_title("flexible neo-Hookean sheets from rest: n=6 map (lines), n=20 (diamonds)", fontsize=8)
    ax_f.legend(fontsize=6)
    fig.suptitle(
        f"intrinsic extensional viscosity [eta]_E = S:E / (2 eta a^3 E:E) per sheet, eta_E = 3 eta (1 + [eta]_E n a^3)\n"
        f"{cpu_note()}",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(figs / "reproduction-n20-viscosity.png")
    plt.close(fig)
    return lines


# -- item 9 across the flexible map: [eta]_E of the n = 20 map runs and ramps ------------------------

MAP_WORK = Path(
    os.environ.get("MAP_WORK", "runs/stability-n20")
)  # examples/reproduction/stability.py --work of the n = 20 map
COMPACT_L = 4.0  # l_s below which a ramp step is on the compact branch (the stretched ones have l_s > 10)


def eta_drift(r, window=5.0) -> float:
    """Relative change of [eta]_E per strain over a run's last `window` strain."""
    ok = np.isfinite(r["eta"])
    return drift(r["strain"][ok], r["eta"][ok], window)


def map_runs(work: Path) -> list[dict]:
    """One row per time-stepping run of the n = 20 compact map (examples/reproduction/stability.py): Ca,
    KB, seed, shape and [eta]_E at its last frame, and how fast [eta]_E still moved there."""
    rows = []
    for path in sorted(work.glob("run-compact-*-n20-strain*.h5")):
        summary, series = summarize_run(path), run_series(path)
        rows.append(
            dict(
                ca=summary["ca"],
                kb=summary["kb"],
                seed=int(summary["seed"]),
                shape=str(summary["shape"]),
                eta=float(summary["intrinsic_viscosity"]),
                strain=float(summary["strain"]),
                drift=eta_drift(series),
                steps=series["steps"],
                wall=series["wall"],
                path=path,
            )
        )
    return rows


def stiff_map_states(work: Path) -> dict:
    """{Ca: [eta]_E} of the stiff compact steady states the map's runs start from."""
    summaries = [summarize_run(p) for p in sorted(work.glob("steady-compact-ca*-c0-n20.h5"))]
    return {float(s["ca"]): float(s["intrinsic_viscosity"]) for s in summaries}


def stiff_branches(path: Path):
    """[(label, Ca, l_s, [eta]_E, stable)] of every curve that branch_points.py's viscosity stage traced."""
    if not path.is_file():
        return []
    curves = json.loads(path.read_text())["curves"]
    return [
        (c["label"], np.array(c["ca"]), np.array(c["l"]), np.array(c["viscosity"]), np.array(c["n_unstable"]) == 0)
        for c in curves
    ]


def thickness_series(chain: list[dict]):
    """Strain since rest and sheet thickness (smallest principal extent) of every frame of a chain."""
    strain, thick = [], []
    for leg in chain:
        with h5py.File(leg["file"], "r") as f:
            s, x = f["trajectory/strain"][:], f["trajectory/positions"]
            offset = leg["total_strain"] - leg["leg_strain"]
            keep = slice(None) if not strain else slice(1, None)  # a leg's first frame is the last one's end
            strain.append(s[keep] + offset)
            thick.append([sheet_thickness(x[i]) for i in range(len(s))][keep])
    return np.concatenate(strain), np.concatenate(thick)


def growth_fit(strain, thick, factor_low: float = 2.0, factor_high: float = 10.0, cap: float = 0.03):
    """Slope of log(thickness) against strain after the noise has decayed: from where the thickness,
    past its minimum, first exceeds factor_low x that minimum to where it first exceeds factor_high x
    it (or `cap`, well below the fold's 0.15 a). (slope, first strain, last strain), or None."""
    i0 = int(np.argmin(thick))
    low, high = factor_low * thick[i0], min(factor_high * thick[i0], cap)
    after = np.arange(len(thick)) >= i0
    above_low, above_high = np.nonzero(after & (thick > low))[0], np.nonzero(after & (thick > high))[0]
    if high <= low or not len(above_low) or not len(above_high) or above_high[0] - above_low[0] < 5:
        return None
    i, j = above_low[0], above_high[0]
    return float(np.polyfit(strain[i:j], np.log(thick[i:j]), 1)[0]), float(strain[i]), float(strain[j])


def leading_mode(
    ca: float, kb: float, branch: str = "compact", n: int = 20, work: Path | None = None
) -> tuple[float, str]:
    """The leading non-neutral growth rate and mode name of a map's spectrum at (Ca, KB) (the
    n = 20 maps in MAP_WORK unless `work` is given); (NaN, "") without it."""
    spectrum = (work or MAP_WORK) / f"stability-{branch}-ca{ca:g}-kb{kb:g}-n{n}.h5"
    if not spectrum.is_file():
        return np.nan, ""
    result = StabilityResult.load(spectrum)
    return float(result.growth[result.leading].real), result.names[result.leading]


def map_steady(data, figs):
    """Item 5: the n = 20 map runs continued by steady_continue.py to the steady test, in two rows:
    those still flat at strain 20 and those folded by then. Thickness against strain beside the
    leading growth rate of the map's spectrum, l, and the final cross-sections. A third row:
    the KB = 1e-2 map runs (no unstable mode), whose thickness decays, against the leading
    decay rate; and every cell's fitted rate against its linear one."""
    entries = continued_chains(*sorted(data.glob("map_kb*_steady/steady_continue.json")))
    if not entries:
        return None
    scenes = [read_scene(chain[0]["file"]) for chain in entries]
    groups = [
        ("still flat at strain 20", [i for i in range(len(entries)) if entries[i][0]["shape"] == "flat"]),
        ("folded by strain 20", [i for i in range(len(entries)) if entries[i][0]["shape"] != "flat"]),
    ]
    groups = [(title, sorted(idx, key=lambda i: (-scenes[i].kb, scenes[i].ca))) for title, idx in groups if idx]
    decaying = sorted(MAP_WORK.glob("run-compact-ca*-kb0.01-n20-strain20.h5"))
    fig, axes = plt.subplots(len(groups) + 1, 3, figsize=(15, 4.2 * (len(groups) + 1)), dpi=150, squeeze=False)
    lines, compared = [], []  # compared: (linear rate, fitted rate, stepping kind)
    for (title, order), (ax_t, ax_l, ax_x) in zip(groups, axes):
        colours = plt.cm.plasma(np.linspace(0.0, 0.85, len(order)))
        ends = []
        for i, colour in zip(order, colours):
            chain, scene = entries[i], scenes[i]
            r = chain_series(chain)
            strain, thick = thickness_series(chain)
            rate = leading_mode(scene.ca, scene.kb)[0]
            fit = growth_fit(strain, thick)
            last = chain[-1]
            label = f"Ca {scene.ca:g}, KB {scene.kb:g}"
            ax_t.semilogy(strain, thick, color=colour, label=label)
            if fit is not None and np.isfinite(rate):  # the linear rate through the fit's first point
                s0, s1 = fit[1], fit[2]
                t0 = np.interp(s0, strain, thick)
                ax_t.semilogy([s0, s1], [t0, t0 * np.exp(rate * (s1 - s0))], ":", color=colour, lw=2)
                compared.append((rate, fit[0], "growth"))
            ax_l.plot(r["strain"], r["l"], color=colour, label=label)
            ax_l.plot(
                [last["total_strain"]], [last["l"]], "o" if last["stop_reason"] == "steady" else "x", color=colour
            )
            cross_section(ax_x, r["x"], r["tri"], colour=colour)
            ends.append(r["x"])
            legs = chain[1:]
            fitted = (
                f"thickness grows at {fit[0]:.3f}/strain between strain {fit[1]:.3g} and {fit[2]:.3g} (2 to 10 x its "
                f"minimum {thick.min():.2g} a, at most 0.03 a), {fit[0] / rate:.2f} x the leading linear rate {rate:+.3f}"
                if fit is not None
                else f"no exponential range to fit (leading linear rate {rate:+.3f})"
            )
            lines.append(
                f"{label}: after {chain[0]['total_strain']:g} strain {chain[0]['shape']} "
                f"(thickness {thick[np.searchsorted(strain, chain[0]['total_strain'])]:.3g}); {last['stop_reason']} "
                f"at strain {last['total_strain']:.4g}: {last['shape']}, l={last['l']:.6g}, [eta]={last['intrinsic_viscosity']:.4g}, "
                f"drift l {last['drift_l']:.2g}/strain; {fitted}; {len(legs)} legs, "
                f"{sum(int(g['steps']) for g in legs)} steps, {sum(float(g['wall_time_s']) for g in legs):.0f} s"
            )
        square_limits(ax_x, np.concatenate(ends))
        ax_t.set_ylabel("thickness (smallest principal extent) / a")
        ax_t.set_title(f"{title}; dotted: the leading linear growth rate of the map's spectrum", fontsize=8)
        ax_l.set_ylabel("half-length l / a")
        ax_l.set_title(f"{title}; o: passed the steady test, x: stopped at the strain limit", fontsize=8)
        for ax in (ax_t, ax_l):
            ax.set_xlabel("strain since rest (20 strain of the map run, then legs of 40)")
            ax.grid(alpha=0.3)
        ax_l.legend(fontsize=7)
        ax_x.set_title(f"{title}: cross-sections at the end (x-y, mid-length)", fontsize=8)
    ax_t, ax_c, ax_off = axes[-1]
    colours = plt.cm.viridis(np.linspace(0.0, 0.85, max(len(decaying), 1)))
    for path, colour in zip(decaying, colours):
        scene = read_scene(path)
        strain, thick = thickness_series(
            [{"file": str(path), "total_strain": scene.strain, "leg_strain": scene.strain}]
        )
        rate = leading_mode(scene.ca, scene.kb)[0]
        late = strain >= 10.0  # past the fast modes (the next ones decay at 0.6 per strain or faster)
        slope = float(np.polyfit(strain[late], np.log(thick[late]), 1)[0])
        ax_t.semilogy(strain, thick, color=colour, label=f"Ca {scene.ca:g}")
        t0 = np.interp(10.0, strain, thick)
        ax_t.semilogy([10.0, strain[-1]], [t0, t0 * np.exp(rate * (strain[-1] - 10.0))], ":", color="k", lw=1.2)
        compared.append((rate, slope, "decay"))
        with h5py.File(path, "r") as f:
            steps, wall = int(f.attrs["steps"]), float(f.attrs["wall_time"])
        lines.append(
            f"Ca {scene.ca:g}, KB {scene.kb:g} (no unstable mode): thickness {thick[0]:.3g} -> {thick[-1]:.3g} a "
            f"in {strain[-1]:g} strain; from strain 10 on it changes at {slope:+.4g}/strain, against the leading "
            f"non-neutral rate {rate:+.4g}; {steps} steps, {wall:.0f} s"
        )
    ax_t.set_xlabel("strain since rest")
    ax_t.set_ylabel("thickness / a")
    ax_t.set_title("KB = 1e-2 map runs (no unstable mode); dotted: the leading decay rate from strain 10", fontsize=8)
    ax_t.grid(alpha=0.3)
    ax_t.legend(fontsize=7)
    for kind, marker in (("growth", "o"), ("decay", "s")):
        pts = np.array([(a, b) for a, b, k in compared if k == kind])
        if len(pts):
            ax_c.plot(pts[:, 0], pts[:, 1], marker, ls="", label=f"{kind} (fitted from the runs)")
    if compared:
        span = np.array([min(min(a, b) for a, b, _ in compared), max(max(a, b) for a, b, _ in compared)])
        ax_c.plot(span, span, "k-", lw=0.6, label="equal")
    ax_c.set_xlabel("leading rate of the spectrum (Arnoldi), per strain")
    ax_c.set_ylabel("rate fitted to the run's thickness, per strain")
    ax_c.set_title("time-stepping against linear stability, every continued or KB = 1e-2 cell", fontsize=8)
    ax_c.grid(alpha=0.3)
    ax_c.legend(fontsize=7)
    ax_off.axis("off")
    fig.suptitle(
        f"n = 20 compact map runs continued to the steady test, and the KB = 1e-2 runs (flat steady state "
        f"+ 0.02 noise, c = 0; bs32 rtol 1e-4; {cpu_note()})",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(figs / "reproduction-n20-map_steady.png")
    plt.close(fig)
    return lines


def map_low_kb(data, figs):
    """Item 5 at KB <= 1e-3: the compact map's strain-20 runs (seeds 1 to 3) continued by
    steady_continue.py (OUT/map_low_kb*/). Per KB a row: l against strain (colour: Ca, line:
    seed) and each (Ca, seed)'s shape at strain 20 (grey) beside its final shape (black:
    steady; white: still moving at the chain's strain limit)."""
    entries = continued_chains(*sorted(data.glob("map_low_kb*/steady_continue.json")))
    if not entries:
        return None
    import stability as example  # examples/reproduction/stability.py: the map's classify_final and MARKERS

    scenes = [read_scene(chain[0]["file"]) for chain in entries]
    kbs = sorted({sc.kb for sc in scenes})
    cas = sorted({sc.ca for sc in scenes})
    fig, axes = plt.subplots(
        len(kbs), 2, figsize=(13, 4.4 * len(kbs)), dpi=150, squeeze=False, gridspec_kw={"width_ratios": [1.6, 1]}
    )
    colours = dict(zip(cas, plt.cm.plasma(np.linspace(0.0, 0.85, len(cas)))))
    lines, seen = [], set()
    for (ax_l, ax_s), kb in zip(axes, kbs):
        for i in sorted(
            (i for i in range(len(entries)) if scenes[i].kb == kb), key=lambda i: (scenes[i].ca, scenes[i].seed)
        ):
            chain, scene = entries[i], scenes[i]
            r, last = chain_series(chain), chain[-1]
            # named as the map names them (classify_cuts: the most deformed of three cuts)
            early, final = (example.classify_final(Path(leg["file"])) for leg in (chain[0], last))
            ax_l.plot(
                r["strain"],
                r["l"],
                SEED_STYLES.get(scene.seed, "-"),
                color=colours[scene.ca],
                lw=0.9,
                label=f"Ca {scene.ca:g}" if scene.seed == 1 else None,
            )
            ax_l.plot(
                [last["total_strain"]],
                [last["l"]],
                "o" if last["stop_reason"] == "steady" else "x",
                color=colours[scene.ca],
                ms=4,
            )
            y = cas.index(scene.ca)
            for dx, shape, face in (
                (-0.16, early, "0.75"),
                (0.16, final, "k" if last["stop_reason"] == "steady" else "w"),
            ):
                ax_s.scatter(
                    scene.seed + dx,
                    y,
                    marker=example.MARKERS.get(shape, "X"),
                    s=60,
                    c=face,
                    edgecolors="k",
                    zorder=3,
                    label=shape if shape not in seen else None,
                )
                seen.add(shape)
            legs = chain[1:]
            lines.append(
                f"Ca {scene.ca:g}, KB {kb:g}, seed {scene.seed}: {early} at strain "
                f"{chain[0]['total_strain']:g}; {last['stop_reason']} at strain {last['total_strain']:.4g}: "
                f"{final}, l={last['l']:.6g}, [eta]={last['intrinsic_viscosity']:.4g}, drift l "
                f"{last['drift_l']:.2g}/strain, largest dipole eigenvalue {last['drift_dipole']:.2g}/strain; "
                f"{len(legs)} legs, {sum(int(g['steps']) for g in legs)} steps, "
                f"{sum(float(g['wall_time_s']) for g in legs):.0f} s"
            )
        ax_l.set(
            xlabel="strain since rest (20 strain of the map run, then legs of 40)",
            ylabel="half-length l / a",
            title=f"KB = {kb:g}: seed 1 solid, 2 dashed, 3 dotted; o: passed the steady test, x: strain limit",
        )
        ax_l.title.set_fontsize(8)
        ax_l.grid(alpha=0.3)
        ax_l.legend(fontsize=7)
        ax_s.set_xticks([1, 2, 3], ["seed 1", "seed 2", "seed 3"])
        ax_s.set_yticks(range(len(cas)), [f"Ca {ca:g}" for ca in cas])
        ax_s.set_xlim(0.5, 3.5)
        ax_s.set_ylim(-0.6, len(cas) - 0.4)
        ax_s.grid(alpha=0.2)
        ax_s.set_title(f"KB = {kb:g}: shape at strain 20 (grey), at the end (black: steady, white: moving)", fontsize=8)
    handles = [h for ax in axes[:, 1] for h in ax.get_legend_handles_labels()[0]]
    fig.legend(handles=handles, loc="lower center", ncol=8, fontsize=7, frameon=False)
    fig.suptitle(
        f"n = 20 compact map runs at KB <= 1e-3 continued to the steady test (flat steady state + 0.02 noise, "
        f"c = 0; bs32 rtol 1e-4; {cpu_note()})",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0.04, 1, 0.97))
    fig.savefig(figs / "reproduction-n20-map_low_kb.png")
    plt.close(fig)
    return lines


STRETCHED_MESH_CHECK = (14, 17)  # meshes of the KB = 1e-4 column computed again beside n = 20 (runs/stability-nN)


def map_stretched(data, figs):
    """Items 4 and 5 for the stretched c = 1e-5 states at n = 20 (examples/reproduction/stability.py stretched
    --map-mesh 20): each map run's thickness against strain beside the leading growth rate of its
    cell's spectrum, the rate fitted to every run against that linear rate, and the KB = 1e-4
    column's leading rate on n = 14, 17 and 20 (the n = 14 map's fast "bend along the stretching
    axis" checked on finer meshes)."""
    runs = sorted(p for p in MAP_WORK.glob("run-stretched-ca*-n20-strain20*.h5") if not p.name.endswith(".part.h5"))
    if not runs:
        return None
    scenes = {path: read_scene(path) for path in runs}
    fig, (ax_t, ax_c, ax_m) = plt.subplots(1, 3, figsize=(15, 4.6), dpi=150)
    lines, compared = [], []  # compared: (KB, linear rate, fitted rate)
    kbs = sorted({scene.kb for scene in scenes.values()})
    colours = dict(zip(kbs, plt.cm.viridis(np.linspace(0.0, 0.9, len(kbs)))))
    steps = wall = 0
    for path, scene in scenes.items():
        strain, thick = thickness_series(
            [{"file": str(path), "total_strain": scene.strain, "leg_strain": scene.strain}]
        )
        rate, mode = leading_mode(scene.ca, scene.kb, "stretched")
        fit = growth_fit(strain, thick)
        with h5py.File(path, "r") as f:
            steps, wall = steps + int(f.attrs["steps"]), wall + float(f.attrs["wall_time"])
            shape = classify_cuts(f["trajectory/positions"][-1], triangles=f["mesh/triangles"][:]).name  # as the map
            half_length = float(f["observables/half_length"][-1])
        if scene.ca == 0.4 and scene.seed == 1:  # one row of the map, every KB
            ax_t.semilogy(strain, thick, color=colours[scene.kb], label=f"KB {scene.kb:g} ({shape})")
            if fit is not None and rate > 0:  # the linear rate from the fit's start, up to the run's top
                t0 = np.interp(fit[1], strain, thick)
                s1 = min(fit[2], fit[1] + np.log(thick.max() / t0) / rate)
                ax_t.semilogy([fit[1], s1], [t0, t0 * np.exp(rate * (s1 - fit[1]))], ":", color=colours[scene.kb], lw=2)
        if fit is not None and np.isfinite(rate):
            compared.append((scene.kb, rate, fit[0]))
        fitted = (
            f"grows at {fit[0]:.3f}/strain between strain {fit[1]:.3g} and {fit[2]:.3g}, "
            f"{fit[0] / rate:.2f} x the leading rate {rate:+.3f} ({mode})"
            if fit is not None and np.isfinite(rate)
            else f"no exponential range to fit (leading rate {rate:+.3f}, {mode})"
        )
        lines.append(
            f"Ca {scene.ca:g}, KB {scene.kb:g}, seed {scene.seed}: {shape} at strain {scene.strain:g}, "
            f"l {half_length:.5g}; thickness {thick[0]:.3g} -> min {thick.min():.2g} -> {thick[-1]:.3g} a, "
            f"{'still growing' if thick[-1] > 1.05 * np.interp(strain[-1] - 2.0, strain, thick) else 'levelled'} "
            f"over the last 2 strain; {fitted}"
        )
    lines.insert(
        0,
        f"map runs: {len(runs)} runs of 20 strain from the stretched steady state + 0.02 noise, "
        f"{steps} steps, {wall:.0f} s summed",
    )
    ax_t.set_xlabel("strain from the stretched steady state")
    ax_t.set_ylabel("thickness (smallest principal extent) / a")
    ax_t.set_title("Ca = 0.4, seed 1; dotted: the leading linear rate of the cell's spectrum", fontsize=8)
    ax_t.grid(alpha=0.3)
    ax_t.legend(fontsize=7)
    for kb in kbs:
        pts = np.array([(a, b) for k, a, b in compared if k == kb])
        if len(pts):
            ax_c.plot(pts[:, 0], pts[:, 1], "o", color=colours[kb], label=f"KB {kb:g}")
    if compared:
        span = np.array([min(min(a, b) for _, a, b in compared), max(max(a, b) for _, a, b in compared)])
        ax_c.plot(span, span, "k-", lw=0.6, label="equal")
        ratios = np.array([b / a for _, a, b in compared])
        lines.append(
            f"fitted / leading rate over {len(ratios)} runs: median {np.median(ratios):.2f}, "
            f"range {ratios.min():.2f} to {ratios.max():.2f}"
        )
    check = MAP_WORK / "stretched_rate_check.json"  # n20/stretched_rate_check.py: the same cells from 1e-6
    if check.is_file():
        rows = [r for r in json.loads(check.read_text()) if r["height_rate"] is not None]
        for start, marker in (("mode", "*"), ("noise", "P")):
            pts = np.array([(r["leading_rate"], r["height_rate"]) for r in rows if r["start"] == start])
            if len(pts):
                ax_c.plot(
                    pts[:, 0],
                    pts[:, 1],
                    marker,
                    ms=11,
                    mfc="none",
                    color="C3",
                    label=f"from amplitude 1e-6 ({'the leading mode' if start == 'mode' else 'noise'})",
                )
        for r in rows:
            lines.append(
                f"from amplitude 1e-6 ({r['start']}), Ca {r['ca']:g}, KB {r['kb']:g}: largest |w| grows at "
                f"{r['height_rate']:.4f}/strain against the leading rate {r['leading_rate']:+.4f} "
                f"(frequency {r['leading_frequency']:.3f}; {r['steps']} steps, {r['wall_s']:.0f} s)"
            )
    ax_c.set_xscale("log")
    ax_c.set_yscale("log")
    ax_c.set_xlabel("leading rate of the spectrum (Arnoldi), per strain")
    ax_c.set_ylabel("fitted growth rate, per strain")
    ax_c.set_title(
        "time-stepping against linear stability: map runs (thickness 2 to 10 x its minimum)\n"
        "and runs from amplitude 1e-6 (largest |w| up to 1e-3 a)",
        fontsize=8,
    )
    ax_c.grid(alpha=0.3, which="both")
    ax_c.legend(fontsize=7)
    cas = sorted({scene.ca for scene in scenes.values()})
    for n, marker in zip(STRETCHED_MESH_CHECK + (20,), ("s", "^", "o")):
        work = MAP_WORK if n == 20 else MAP_WORK.parent / f"stability-n{n}"
        modes = [leading_mode(ca, 1e-4, "stretched", n, work) for ca in cas]
        if not any(np.isfinite(r) for r, _ in modes):
            continue
        ax_m.plot(cas, [r for r, _ in modes], marker + "-", label=f"n = {n} ({nodes(n)} nodes)")
        lines.append(
            f"KB 1e-4, n = {n}: leading rate "
            + ", ".join(f"Ca {ca:g} {r:+.2f} ({name})" for ca, (r, name) in zip(cas, modes))
        )
    ax_m.set_yscale("log")
    ax_m.set_xlabel("Ca")
    ax_m.set_ylabel("leading non-neutral growth rate, per strain")
    ax_m.set_title("KB = 1e-4 column on three meshes (stretched c = 1e-5 states)", fontsize=8)
    ax_m.grid(alpha=0.3, which="both")
    ax_m.legend(fontsize=7)
    fig.suptitle(
        f"n = 20 stretched map (Yeoh c = 1e-5): runs of 20 strain from the stretched steady state + 0.02 noise "
        f"(bs32 rtol 1e-4) against the spectra (k = 8, tau = 0.0125); {cpu_note()}",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(figs / "reproduction-n20-map_stretched.png")
    plt.close(fig)
    return lines


def viscosity_map(data, figs):
    """[eta]_E over the n = 20 compact map (20 strain from the flat state, several seeds), the
    steady n = 20 states at Ca = 0.25, and the c = 1e-5 ramps against the stiff branches."""
    runs = map_runs(MAP_WORK) if MAP_WORK.is_dir() else []
    if not runs:
        return None
    stiff = stiff_map_states(MAP_WORK)
    chains = {}  # the Ca = 0.25 runs and the map runs continued to the steady test (KB >= 2e-3)
    for chain in continued_chains(
        data / "steady" / "steady_continue.json", *sorted(data.glob("map_kb*_steady/steady_continue.json"))
    ):
        last = chain[-1]
        scene = read_scene(last["file"])
        chains[Path(last["file"]).name] = (scene.ca, scene.kb, last)
    lines = [
        f"map runs: {MAP_WORK} ({len(runs)} runs, {sum(r['steps'] for r in runs)} steps, "
        f"{sum(r['wall'] for r in runs):.0f} s summed); [eta]_E at each run's last frame"
    ]
    fig, (ax_c, ax_m, ax_r) = plt.subplots(1, 3, figsize=(15, 4.6), dpi=150)

    # Left: [eta]_E against Ca per KB, every seed, beside the stiff sheet and the steady Ca = 0.25 states.
    kbs = sorted({r["kb"] for r in runs}, reverse=True)
    colours = dict(zip(kbs, plt.cm.viridis(np.linspace(0.0, 0.9, len(kbs)))))
    ca_stiff = np.array(sorted(stiff))
    ax_c.plot(ca_stiff, [stiff[c] for c in ca_stiff], "k-", lw=1.2, label="stiff (flat) steady state")
    for kb in kbs:
        mine = [r for r in runs if r["kb"] == kb]
        cas = np.array(sorted({r["ca"] for r in mine}))
        ax_c.plot(
            cas,
            [np.mean([r["eta"] for r in mine if r["ca"] == c]) for c in cas],
            "-",
            color=colours[kb],
            lw=0.8,
            label=f"KB={kb:g}",
        )
        for r in mine:
            ax_c.plot(
                r["ca"] + 0.004 * (r["seed"] - 2),
                r["eta"],
                "o",
                ms=4,
                mec="k",
                mew=0.3,
                mfc=SHAPE_COLOURS.get(r["shape"], "k"),
            )
    for name, (ca, kb, last) in sorted(chains.items()):
        if last["stop_reason"] == "steady":
            ax_c.plot(
                ca + 0.012,
                last["intrinsic_viscosity"],
                "*",
                ms=8,
                mec="k",
                mew=0.3,
                mfc=SHAPE_COLOURS.get(last["shape"], "k"),
            )
        lines.append(
            f"Ca={ca:g} KB={kb:g} chain {name}: {last['shape']}, [eta]={last['intrinsic_viscosity']:.4g} "
            f"({last['stop_reason']} at strain {last['total_strain']:.4g})"
        )
    ax_c.axhline(RIGID_DISC_IN_PLANE, color="k", lw=0.6, ls=":", label="rigid disc 28/9")
    ax_c.set_xlabel("Ca")
    ax_c.set_ylabel("[eta]_E (per n a^3)")
    ax_c.set_title(
        "compact map, n = 20: circles after 20 strain (colour: shape; seeds side by side);\n"
        "stars: steady states (runs to the steady test: Ca = 0.25, and the map runs of KB >= 2e-3)",
        fontsize=7,
    )
    handles = [
        plt.Line2D([], [], marker="o", ls="", mfc=SHAPE_COLOURS[s], mec="k", mew=0.3, label=s)
        for s in SHAPE_COLOURS
        if any(r["shape"] == s for r in runs)
    ]
    handles.append(plt.Line2D([], [], marker="*", ls="", ms=8, mfc="w", mec="k", mew=0.3, label="steady"))
    ax_c.legend(handles=ax_c.get_legend_handles_labels()[0] + handles, fontsize=5.5, ncol=2)

    # Middle: the seed mean over the stiff sheet's, on the (Ca, KB) grid.
    cas = sorted({r["ca"] for r in runs})
    kbs = kbs[::-1]  # KB upwards
    ratio = np.full((len(kbs), len(cas)), np.nan)
    for i, kb in enumerate(kbs):
        for j, ca in enumerate(cas):
            cell = [r for r in runs if r["kb"] == kb and r["ca"] == ca]
            if cell and ca in stiff:
                etas = [r["eta"] for r in cell]
                ratio[i, j] = np.mean(etas) / stiff[ca]
                shapes = ", ".join(f"{r['shape']} {r['eta']:.3g} (drift {r['drift']:.1g}/strain)" for r in cell)
                lines.append(
                    f"map Ca={ca:g} KB={kb:g}: stiff {stiff[ca]:.4g}; mean {np.mean(etas):.4g} = {ratio[i, j]:.3f} "
                    f"of the stiff; seeds: {shapes}"
                )
                ax_m.text(
                    j,
                    i,
                    f"{ratio[i, j]:.2f}" + (f"\n±{np.ptp(etas) / 2 / stiff[ca]:.2f}" if len(cell) > 1 else ""),
                    ha="center",
                    va="center",
                    fontsize=6,
                    color="w" if ratio[i, j] < 0.75 else "k",
                )
    image = ax_m.imshow(ratio, origin="lower", cmap="magma", vmin=0.4, vmax=1.05, aspect="auto")
    ax_m.set_xticks(range(len(cas)), [f"{c:g}" for c in cas])
    ax_m.set_yticks(range(len(kbs)), [f"{k:g}" for k in kbs])
    ax_m.set_xlabel("Ca")
    ax_m.set_ylabel("KB")
    ax_m.set_title("[eta]_E after 20 strain over the stiff sheet's (seed mean, ± half the seed range)", fontsize=7)
    fig.colorbar(image, ax=ax_m, shrink=0.8)

    # Right: the c = 1e-5 ramps (each step's last frame) on the stiff c = 1e-5 branches.
    for _label, ca, _, eta, stable in stiff_branches(data.parent / "branch_points" / "n20-c1e-05-viscosity.json"):
        ax_r.semilogy(np.where(stable, ca, np.nan), eta, "-", color="0.5", lw=0.8)
        ax_r.semilogy(np.where(stable, np.nan, ca), eta, "--", color="0.5", lw=0.6)
    ax_r.plot([], [], "-", color="0.5", lw=0.8, label="stiff c=1e-5 (continuation; dashed unstable)")
    ramp_colours = {2e-3: "tab:blue", 1e-3: "tab:orange", 3e-4: "tab:green", 5e-3: "tab:purple"}
    drawn = set()
    for sweep in FLEXIBLE_RAMPS:
        for kb, results in (ramps_by(data, sweep, "kb") if (data / sweep).is_dir() else {}).items():
            for res in results:
                for s in res.steps:
                    if s.role == "prestretch" or not Path(s.path).is_file():
                        continue
                    row = s.row  # the ramp's summary of the step's run file
                    drawn.add(kb)
                    compact = row["half_length"] < COMPACT_L
                    ax_r.semilogy(
                        s.value,
                        row["intrinsic_viscosity"],
                        "o" if res.spec.name == "up" else "v",
                        ms=4,
                        color=ramp_colours.get(kb, "k"),
                        mfc=ramp_colours.get(kb, "k") if compact else "none",
                    )
                    lines.append(
                        f"ramp c=1e-5 KB={kb:g} {res.spec.name} {s.role} Ca={s.value:.4g}: {row['shape']}, l={row['half_length']:.4g}, "
                        f"[eta]={row['intrinsic_viscosity']:.4g} ({s.outcome}, {row['stop_reason']} at strain "
                        f"{row['strain']:.3g}; drift {eta_drift(run_series(s.path)):.1g}/strain)"
                    )
    for kb, colour in ramp_colours.items():
        if kb in drawn:
            ax_r.plot([], [], "o", color=colour, ms=4, label=f"KB={kb:g}")
    ax_r.plot([], [], "o", color="k", mfc="none", ms=4, label="circles: Ca up, triangles: Ca down; open: stretched")
    ax_r.axhline(RIGID_DISC_IN_PLANE, color="k", lw=0.6, ls=":")
    ax_r.set_xlabel("Ca")
    ax_r.set_ylabel("[eta]_E (per n a^3)")
    ax_r.set_title("c = 1e-5 ramps (item 6; 60 or 40 strain or steady per step), n = 20", fontsize=7)
    ax_r.legend(fontsize=5.5)
    fig.suptitle(
        f"intrinsic extensional viscosity of flexible neo-Hookean sheets at n = 20 (841 nodes), bs32 rtol 1e-4; "
        f"{cpu_note()}",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(figs / "reproduction-n20-viscosity_map.png")
    plt.close(fig)
    return lines


def kappa(data, figs):
    """No figure: the flat stiff state at Ca = 0.25 (n = 20) under three regularisation rules."""
    rows = []
    for name in ("kappa", "stiff_ca025"):
        t = table(data / name)
        if t is None:
            continue
        for i in range(len(t["run_id"])):
            scene = read_scene(t["run_file"][i])
            rows.append(
                (
                    scene.kappa_lmin,
                    t["half_length"][i],
                    t["dipole_eigenvalues"][i, -1],
                    t["intrinsic_viscosity"][i],
                    t["stop_reason"][i] or "budget",
                    t["strain"][i],
                )
            )
    if len(rows) < 2:
        return None
    return [
        f"kappa l_min = {k:.4g}: l_s = {l:.5g}, largest dipole eigenvalue {d:.5g}, [eta]_E = {e:.4g} ({stop} at strain {s:.3g})"
        for k, l, d, e, stop, s in sorted(rows)
    ]


# -- item 10: cost -------------------------------------------------------------------------------


def run_files(data, sweep):
    return sorted(
        glob.glob(str(data / sweep / "runs" / "*.h5"))
        + glob.glob(str(data / sweep / "ramps" / "*" / "*.h5"))
        + glob.glob(str(data / sweep / "*.h5"))
    )


FIGURE_SWEEPS = {
    "flexible_ca025 (item 2)": ("flexible_ca025", "taco_continue", "flexible_ca025_seeds"),
    "above_critical (item 3)": ("above_critical", "stiff_ca04_check"),
    "tolerance check (rtol 1e-6 runs, stopped)": ("tolerance_check",),
    "velocity slices (item 8; the other states are item 2's)": ("stiff_ca025",),
    "permeation (item 7; the n = 20 taco is item 2's)": ("taco_mesh",),
    "viscosity (item 9)": ("viscosity_stiff", "map_compact"),
    "kappa dependence of the flat state": ("kappa",),
}


def cost(data, figs):
    lines = []
    per_step = {}
    for figure, sweeps in FIGURE_SWEEPS.items():
        runs = steps = 0
        wall = strain = 0.0
        for sweep in sweeps:
            for path in run_files(data, sweep):
                with h5py.File(path, "r") as f:
                    if "mesh/reference" not in f:  # killed while it was created: nothing ran
                        continue
                    a = dict(f.attrs)
                    if "steps" not in a and "checkpoint" in f:  # stopped by its budget: counted to its checkpoint
                        a.update(
                            steps=int(f["checkpoint"].attrs["step"]),
                            wall_time=float(f["checkpoint"].attrs["wall_time"]),
                        )
                    n_nodes = f["mesh/reference"].shape[0]
                    s = f["observables/strain"][-1] if f["observables/strain"].shape[0] else 0.0
                    kb = read_scene(path).kb
                runs += 1
                steps += int(a.get("steps", 0))
                wall += float(a.get("wall_time", 0.0))
                strain += float(s)
                if n_nodes == nodes(20) and int(a.get("steps", 0)) > 0:
                    per_step.setdefault(
                        "bending-limited" if kb >= 5e-3 and np.isfinite(kb) else "elastic-limited", []
                    ).append((float(a["wall_time"]), int(a["steps"]), float(s)))
        if runs:
            lines.append(
                f"{figure}: {runs} runs, {steps} steps, {strain:.0f} strain, {wall / 60:.1f} min summed run wall time"
            )
    for kind, rows in per_step.items():
        wall, steps, strain = (sum(r[k] for r in rows) for k in range(3))
        ms = 1e3 * wall / steps
        per_strain = steps / strain
        lines.append(f"n=20 {kind} runs: {ms:.1f} ms/step (wall, shared cores), {per_strain:.0f} steps per strain")
        power = 3 if kind == "bending-limited" else 1  # steps per strain ~ 1/l_min (elastic) or 1/l_min^3 (bending)
        for n in (28, 40):
            scale_step = (nodes(n) / nodes(20)) ** 2  # the Stokeslet sum is N^2
            scale_count = (n / 20) ** power
            lines.append(
                f"  projected n={n} ({nodes(n)} nodes): {ms * scale_step:.0f} ms/step, {per_strain * scale_count:.0f} "
                f"steps per strain, {ms * scale_step * per_strain * scale_count / 1e3 / 60:.1f} min per strain "
                f"(x{scale_step * scale_count:.1f} of n=20)"
            )
    return lines or None


def flexible_seeds_n20(data, figs):
    """Seeds 1 to 3 of every KB at n = 20 (flexible_ca025 for seed 1, flexible_ca025_seeds_n20
    for 2 and 3): l and the thickness against strain, and each final cross-section."""
    t = merged(table(data / "flexible_ca025", n=20), table(data / "flexible_ca025_seeds_n20", n=20))
    if t is None:
        return None
    kbs = sorted(set(t["kb"]), reverse=True)
    seeds = sorted(set(int(s) for s in t["seed"]))
    fig = plt.figure(figsize=(12, 3.6 + 2.3 * len(seeds)), dpi=150)
    grid = fig.add_gridspec(1 + len(seeds), len(kbs), height_ratios=[1.6] + [1.0] * len(seeds))
    ax_l = fig.add_subplot(grid[0, : max(1, len(kbs) // 2)])
    ax_t = fig.add_subplot(grid[0, max(1, len(kbs) // 2) :])
    lines = []
    for col, kb in enumerate(kbs):
        for row, seed in enumerate(seeds):
            ax = fig.add_subplot(grid[1 + row, col])
            idx = np.flatnonzero((t["kb"] == kb) & (t["seed"] == seed))
            if not len(idx):
                ax.axis("off")
                continue
            i = idx[0]
            with h5py.File(t["run_file"][i], "r") as f:
                frames = f["trajectory/positions"]
                thickness = np.array([sheet_thickness(frames[k]) for k in range(frames.shape[0])])
                frame_strain = f["trajectory/strain"][:]
            if not len(thickness):  # just begun (or being written now): no frame yet
                ax.axis("off")
                continue
            r = run_series(t["run_file"][i])
            kw = dict(color=KB_COLOURS.get(kb, "k"), ls=SEED_STYLES.get(seed, "-."), lw=1.3)
            ax_l.plot(r["strain"], r["l"], label=f"KB={kb:g}, seed {seed}", **kw)
            ax_t.semilogy(frame_strain, thickness, **kw)
            stop = t["stop_reason"][i] or "budget"
            cross_section(ax, r["x"], r["tri"], colour=SHAPE_COLOURS.get(t["shape"][i], "k"))
            square_limits(ax, r["x"])
            ax.set_title(
                f"KB={kb:g}, seed {seed}: {t['shape'][i]}\nl={t['half_length'][i]:.4f} "
                f"({stop} at {t['strain'][i]:.3g})",
                fontsize=7,
            )
            lines.append(run_line(f"n=20 KB={kb:g} seed={seed}", t, i, r, stop))
    ax_l.set_ylabel("half-length l")
    ax_t.set_ylabel("thickness (smallest principal extent)")
    for ax in (ax_l, ax_t):
        ax.set_xlabel("strain")
    ax_l.legend(fontsize=6, ncol=2, title="seed 1 solid, 2 dashed, 3 dotted", title_fontsize=6)
    fig.suptitle(
        "flexible neo-Hookean sheets at n = 20 (841 nodes), Ca = 0.25, three seeds of the 1e-3 out-of-plane "
        f"perturbation;\nrows: final cross-sections (x-y, mid-length); bs32 rtol 1e-4, {cpu_note()}",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(figs / "reproduction-n20-flexible_seeds.png")
    plt.close(fig)
    return lines


PARTS = {
    "flexible_ca025": flexible_ca025,
    "flexible_seeds_n20": flexible_seeds_n20,
    "tolerance": tolerance,
    "above_critical": above_critical,
    "above_critical_folded": above_critical_folded,
    "permeation": permeation_figure,
    "fields": fields,
    "flexible_ramps": flexible_ramps,
    "viscosity": viscosity,
    "viscosity_map": viscosity_map,
    "map_steady": map_steady,
    "map_low_kb": map_low_kb,
    "map_stretched": map_stretched,
    "kappa": kappa,
    "cost": cost,
}


def main(argv=None) -> int:
    return make_report(
        PARTS, argv, "out/n20", "full_resolution_summary.json", timed=True, copy_to="reproduction-n20-summary.json"
    )


if __name__ == "__main__":
    sys.exit(main())
