"""Every figure of docs/reports/reproduction.md, from the run files and results tables that
examples/reproduction/run_all.sh writes (a figure whose data is missing is skipped
with a message). Each figure names the mesh and the device that made its runs.

    python examples/reproduction/make_figures.py --data out/reproduction --figures docs/figures
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
import textwrap
import time
from pathlib import Path

import h5py
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from warpsheet.analysis.field import load_state, plane_field, write_field  # noqa: E402
from warpsheet.analysis.permeation import fitted_order, permeation, trend  # noqa: E402
from warpsheet.study.ramp import load_manifest, plot_branches  # noqa: E402
from warpsheet.study.runs import read_table  # noqa: E402

SHAPE_COLOURS = {
    "flat": "tab:blue",
    "taco": "tab:orange",
    "S": "tab:green",
    "M": "tab:red",
    "heart": "tab:pink",
    "double S": "tab:olive",
    "roll": "tab:purple",
    "other": "tab:gray",
    "unclassified": "black",
}
FIELD_SHAPES = ("flat", "taco", "S")
RAMP_COLOURS = {"up": "tab:blue", "down": "tab:red"}
RELAX = 0.1  # strain each carried shape is advanced before its permeation is measured


def device_note(paths) -> str:
    """'mesh n=8, cpu' from the run files (all runs of a figure share them)."""
    ns, devices = set(), set()
    for p in paths:
        with h5py.File(p, "r") as f:
            devices.add(str(f.attrs.get("device", "?")))
            n_nodes = f["mesh/reference"].shape[0]
        ns.add(int(round((-2 + np.sqrt(4 + 8 * (n_nodes - 1))) / 4)))  # N = 2n^2 + 2n + 1
    return f"mesh n={','.join(map(str, sorted(ns)))}, {'/'.join(sorted(devices))} (2 shared cores)"


def series(path):
    with h5py.File(path, "r") as f:
        return (
            f["observables/strain"][:],
            f["observables/half_length"][:],
            f["observables/dipole_eigenvalues"][:, -1],
            f["trajectory/positions"][-1],
            f["mesh/triangles"][:],
        )


def cross_section(ax, x, triangles, colour="k", scale=1.0, offset=(0.0, 0.0)):
    """The cut of the sheet by the plane across the stretching axis at its middle (x-y)."""
    from warpsheet.analysis.field import plane_trace

    z = x[:, 2]
    seg = plane_trace(x, triangles, axis=2, offset=0.5 * (z.max() + z.min()) + 1e-9)
    for a, b in seg:
        ax.plot(
            [offset[0] + scale * a[0], offset[0] + scale * b[0]],
            [offset[1] + scale * a[1], offset[1] + scale * b[1]],
            "-",
            color=colour,
            lw=1.2,
        )


def square_limits(ax, x):
    """Equal axes around the cross-section, wide enough to show a flat one as flat."""
    r = 1.1 * max(np.abs(x[:, [0, 1]]).max(), 0.3)
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)


def ramps_by(data: Path, sweep: str, key: str):
    """{value of key (from the step rows): [RampResult, ...]} for every ramp of a sweep."""
    out = {}
    for d in sorted(glob.glob(str(data / sweep / "ramps" / "*"))):
        res = load_manifest(d)
        if res is None or not res.steps:
            print(f"  skipping unfinished ramp {d}", file=sys.stderr)
            continue
        out.setdefault(res.steps[0].row[key], []).append(res)
    return out


def all_paths(results):
    return [s.path for r in results for s in r.steps if Path(s.path).is_file()]


# -- figures ---------------------------------------------------------------------------


def stiff_bifurcation(data, figs):
    groups = ramps_by(data, "stiff_ramps", "c")
    if not groups:
        return None
    fig, axes = plt.subplots(1, len(groups), figsize=(4.2 * len(groups), 3.8), dpi=150, sharey=True)
    lines = []
    ext_table = data / "stiff_extensions" / "results.h5"
    ext = read_table(ext_table) if ext_table.is_file() else {}
    extensions = [{k: v[i] for k, v in ext.items()} for i in range(len(ext.get("run_id", [])))]
    for ax, (c, results) in zip(np.atleast_1d(axes), sorted(groups.items())):
        results = sorted(results, key=lambda r: r.spec.name, reverse=True)  # up first
        plot_branches(
            ax,
            results,
            labels=[{"up": "from rest (Ca up)", "down": "from l=6 (Ca down)"}[r.spec.name] for r in results],
            colors=[RAMP_COLOURS[r.spec.name] for r in results],
        )
        ax.set_title(f"stiff sheet, c = {c:g}", fontsize=9)
        for row in extensions:
            if row["c"] == c and row["status"] == "finished":
                colour = RAMP_COLOURS[row["run_id"].split("_")[0]]
                y = row["half_length"] if row["stop_reason"] != "unbounded" else 0.97
                ax.plot(
                    row["ca"],
                    y,
                    "x",
                    color=colour,
                    ms=7,
                    mew=1.5,
                    transform=ax.transData if row["stop_reason"] != "unbounded" else ax.get_xaxis_transform(),
                )
                lines.append(
                    f"c={c:g} {row['run_id']} continued {row['strain']:.3g} more strain: {row['stop_reason']}, "
                    f"l={row['half_length']:.4g}"
                )
        for r in results:
            for b in r.brackets:
                lines.append(
                    f"c={c:g} {r.spec.name}: Ca in [{b.lo:.4g}, {b.hi:.4g}] ({b.bisections} bisections; "
                    f"{b.from_outcome} -> {b.to_outcome})"
                )
    np.atleast_1d(axes)[0].legend(fontsize=7, loc="upper left")
    note = device_note([p for rs in groups.values() for p in all_paths(rs)])
    fig.suptitle(
        f"l_s against Ca (triangles: ran away past l=20; open: not settled by strain 30; small dots: bisection "
        f"runs; x: those continued 40 more strain; shaded: brackets) - {note}",
        fontsize=7,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(figs / "reproduction-stiff_bifurcation.png")
    plt.close(fig)
    return lines


def transients(data, figs):
    t = _table(data / "transients")
    if t is None:
        return None
    fig, ax = plt.subplots(figsize=(5.2, 3.6), dpi=150)
    styles = {0.25: "tab:blue", 0.35: "tab:red"}
    lines = []
    for i in np.argsort(t["ca"]):
        s, l, _, _, _ = series(t["run_file"][i])
        start = "rest" if t["initial"][i] == "rest" else "stretched (l=6)"
        ax.plot(
            s,
            l,
            "-" if start == "rest" else "--",
            color=styles.get(t["ca"][i], "k"),
            label=f"Ca={t['ca'][i]:g}, from {start}",
        )
        lines.append(
            f"Ca={t['ca'][i]:g} from {start}: l_s={t['half_length'][i]:.4g} ({t['stop_reason'][i]} at strain "
            f"{t['strain'][i]:.3g})"
        )
    ax.set_xlabel("strain")
    ax.set_ylabel("half-length l")
    ax.legend(fontsize=7)
    ax.set_title(f"stiff sheet c=1e-5: transients - {device_note(t['run_file'])}", fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(figs / "reproduction-transients.png")
    plt.close(fig)
    return lines


def _table(directory: Path):
    path = directory / "results.h5"
    if not path.is_file():
        print(f"  no table {path}", file=sys.stderr)
        return None
    t = read_table(path)
    ok = t["status"] != "failed"
    return {k: v[ok] for k, v in t.items()}


def flexible_ca025(data, figs):
    t = _table(data / "flexible_ca025")
    if t is None:
        return None
    order = np.argsort(-t["kb"])
    fig = plt.figure(figsize=(11, 6.6), dpi=150)
    grid = fig.add_gridspec(2, 2 * len(order))
    ax_l, ax_d = fig.add_subplot(grid[0, : len(order)]), fig.add_subplot(grid[0, len(order) :])
    lines = []
    for k, i in enumerate(order):
        s, l, dmax, x, tri = series(t["run_file"][i])
        label = f"KB={t['kb'][i]:g}"
        ax_l.plot(s, l, label=label)
        ax_d.plot(s, dmax, label=label)
        ax = fig.add_subplot(grid[1, 2 * k : 2 * k + 2])
        cross_section(ax, x, tri, colour=SHAPE_COLOURS.get(t["shape"][i], "k"))
        square_limits(ax, x)
        ax.set_title(f"{label}: {t['shape'][i]}\nl_s={t['half_length'][i]:.3f} ({t['stop_reason'][i]})", fontsize=8)
        ax.tick_params(labelsize=6)
        lines.append(
            f"KB={t['kb'][i]:g}: {t['shape'][i]}, l={t['half_length'][i]:.4g}, largest dipole eigenvalue "
            f"{t['dipole_eigenvalues'][i, -1]:.4g}, stop {t['stop_reason'][i]} at strain {t['strain'][i]:.3g}"
        )
    ax_l.set_xlabel("strain")
    ax_l.set_ylabel("half-length l")
    ax_d.set_xlabel("strain")
    ax_d.set_ylabel("largest dipole eigenvalue")
    ax_l.legend(fontsize=7)
    fig.suptitle(
        f"flexible neo-Hookean sheets, Ca = 0.25, from rest + 1e-3 perturbation; bottom: cross-sections "
        f"(x-y) at mid-length - {device_note(t['run_file'])}",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(figs / "reproduction-flexible_ca025.png")
    plt.close(fig)
    return lines


def above_critical(data, figs):
    t = _table(data / "flexible_above_critical")
    if t is None:
        return None
    fig, (ax_l, ax_d, ax_x) = plt.subplots(1, 3, figsize=(12, 3.6), dpi=150)
    lines = []
    stiff_done = False
    for i in np.lexsort((t["perturb"], -t["kb"])):
        if np.isinf(t["kb"][i]) and stiff_done:
            continue  # the stiff sheet loses any out-of-plane perturbation: one curve is enough
        s, l, dmax, x, tri = series(t["run_file"][i])
        stiff_done |= bool(np.isinf(t["kb"][i]))
        label = "stiff" if np.isinf(t["kb"][i]) else f"KB={t['kb'][i]:g}, perturbation {t['perturb'][i]:g}"
        (line,) = ax_l.plot(s, l, label=label)
        ax_d.plot(s, dmax, label=label)
        if not np.isinf(t["kb"][i]):
            cross_section(ax_x, x, tri, colour=line.get_color())
            square_limits(ax_x, x)
            ax_x.set_title("final cross-sections (x-y, mid-length)", fontsize=8)
        lines.append(
            f"{label}: {t['stop_reason'][i]} at strain {t['strain'][i]:.3g}, l={t['half_length'][i]:.4g}, "
            f"shape {t['shape'][i]}, largest dipole eigenvalue {t['dipole_eigenvalues'][i, -1]:.4g}"
        )
    for res in ramps_by(data, "above_critical_ramp", "kb").get(5e-4, []):
        for step in res.ramp_steps():
            if step.value != 0.4 or not Path(step.path).is_file():
                continue
            s, l, dmax, x, tri = series(step.path)
            label = f"KB=5e-4, from the folded Ca=0.25 state ({res.ramp_steps()[0].row['shape']})"
            (line,) = ax_l.plot(s, l, "k--", label=label)
            ax_d.plot(s, dmax, "k--", label=label)
            cross_section(ax_x, x, tri, colour="k")
            square_limits(ax_x, x)
            lines.append(
                f"{label}: {step.row['stop_reason']} at strain {step.row['strain']:.3g}, "
                f"l={step.row['half_length']:.4g}, shape {step.row['shape']}, largest dipole eigenvalue "
                f"{step.row['dipole_eigenvalues'][-1]:.4g}"
            )
    for ax, name in ((ax_l, "half-length l"), (ax_d, "largest dipole eigenvalue")):
        ax.set_xlabel("strain")
        ax.set_ylabel(name)
        ax.legend(fontsize=7)
    fig.suptitle(f"Ca = 0.4 from rest, neo-Hookean - {device_note(t['run_file'])}", fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(figs / "reproduction-above_critical.png")
    plt.close(fig)
    return lines


def shape_map(data, figs, sweep, title, name):
    t = _table(data / sweep)
    if t is None:
        return None
    cas, kbs = np.unique(t["ca"]), np.unique(t["kb"])[::-1]
    fig, ax = plt.subplots(figsize=(1.9 * len(kbs) + 1.5, 1.7 * len(cas) + 1.2), dpi=150)
    lines = []
    for i in range(len(t["ca"])):
        col, row = list(kbs).index(t["kb"][i]), list(cas).index(t["ca"][i])
        _, _, _, x, tri = series(t["run_file"][i])
        span = max(np.abs(x[:, [0, 1]]).max(), 1e-9)
        colour = SHAPE_COLOURS.get(t["shape"][i], "k")
        cross_section(ax, x, tri, colour=colour, scale=0.38 / span, offset=(col, row))
        ax.text(
            col,
            row - 0.42,
            f"{t['shape'][i]}  l={t['half_length'][i]:.2f}"
            + ("" if t["stop_reason"][i] == "steady" else f"\n({t['stop_reason'][i]})"),
            ha="center",
            va="top",
            fontsize=6,
            color=colour,
        )
        lines.append(
            f"Ca={t['ca'][i]:g}, KB={t['kb'][i]:g}: {t['shape'][i]}, l={t['half_length'][i]:.3g}, "
            f"{t['stop_reason'][i]} at strain {t['strain'][i]:.3g}"
        )
    ax.set_xticks(range(len(kbs)), [f"{k:g}" for k in kbs])
    ax.set_yticks(range(len(cas)), [f"{c:g}" for c in cas])
    ax.set_xlim(-0.6, len(kbs) - 0.4)
    ax.set_ylim(-0.75, len(cas) - 0.4)
    ax.set_xlabel("KB (bending parameter)")
    ax.set_ylabel("Ca")
    ax.set_title(
        f"{title}\ncross-sections at mid-length, each scaled to its cell - {device_note(t['run_file'])}", fontsize=8
    )
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(figs / f"reproduction-{name}")
    plt.close(fig)
    return lines


def flexible_bifurcation(
    data,
    figs,
    target: str = "reproduction-flexible_bifurcation.png",
    strain_limit: float = 30.0,
    stiff_fold: float | None = None,
    stiff_branch=None,
    sweeps=("flexible_ramps",),
    ramps: str = "blue: from rest, Ca up; red: from l=6, Ca down",
    ramp_labels: dict | None = None,
    continued: dict | None = None,
):
    """l_s against Ca of the flexible ramps (sweep DATA/flexible_ramps), one panel per KB; if given,
    a dashed line at `stiff_fold`, where the stiff sheet's compact branch ends, and the stiff
    sheet's branches in grey: `stiff_branch`, a list of (Ca, l_s, stable) curves (stable solid,
    unstable dashed).
    `sweeps`: the sweeps whose ramps are drawn (a later one may go on from an earlier one's state);
    `ramp_labels`: legend text per ramp name;
    `continued`: {resolved step file: {"l", "stop", "strain", "shape"}} of bracket ends run on
    further, each drawn as a diamond at its final l, joined to the step it continues."""
    continued = continued or {}
    ramp_labels = ramp_labels or {"up": "from rest", "down": "from l=6"}
    curves = stiff_branch or []
    groups = {}
    for sweep in sweeps:
        for kb, results in ramps_by(data, sweep, "kb").items():
            groups.setdefault(kb, []).extend(results)
    if not groups:
        return None
    keys = sorted(groups, reverse=True)
    fig, axes = plt.subplots(1, len(keys), figsize=(3.6 * len(keys), 3.6), dpi=150, sharey=True)
    lines = []
    for ax, kb in zip(np.atleast_1d(axes), keys):
        results = sorted(groups[kb], key=lambda r: r.spec.name, reverse=True)
        plot_branches(
            ax,
            results,
            labels=[ramp_labels[r.spec.name] for r in results],
            colors=[RAMP_COLOURS[r.spec.name] for r in results],
            show_refine=False,
        )
        for r in results:
            for s in r.steps:
                if s.outcome == "bounded" and s.role != "prestretch":
                    if s.row.get("shape") not in ("flat", "unclassified", ""):  # wrinkled: a star in the shape's colour
                        ax.plot(
                            s.value,
                            s.row["half_length"],
                            "*",
                            ms=10,
                            mfc=SHAPE_COLOURS.get(s.row.get("shape"), "k"),
                            mec="k",
                            mew=0.4,
                            zorder=5,
                        )
                    elif s.role == "refine":  # plot_branches leaves bisections out: a flat one as a circle, like a step
                        colour = RAMP_COLOURS[r.spec.name]
                        ax.plot(
                            s.value,
                            s.row["half_length"],
                            "o",
                            ms=5,
                            color=colour,
                            mfc=colour if s.row.get("stop_reason") == "steady" else "none",
                            zorder=4,
                        )
                    lines.append(
                        f"KB={kb:g} {r.spec.name} {s.role} Ca={s.value:.3g}: {s.row.get('shape')}, "
                        f"l={s.row['half_length']:.3g} ({s.row.get('stop_reason')})"
                    )
                elif s.role != "prestretch":
                    lines.append(f"KB={kb:g} {r.spec.name} {s.role} Ca={s.value:.3g}: {s.outcome}")
                c = continued.get(str(Path(s.path).resolve()))
                if c is not None:
                    colour = RAMP_COLOURS[r.spec.name]
                    ax.plot([s.value, s.value], [s.row["half_length"], c["l"]], "-", color=colour, lw=0.8, zorder=4)
                    ax.plot(
                        s.value,
                        c["l"],
                        "D",
                        ms=5,
                        color=colour,
                        mec="k",
                        mew=0.5,
                        mfc=colour if c["stop"] == "steady" else "none",
                        zorder=6,
                    )
                    lines.append(
                        f"KB={kb:g} {r.spec.name} {s.role} Ca={s.value:.4g} continued to strain {c['strain']:.4g}: "
                        f"{c['shape']}, l={s.row['half_length']:.4g} -> {c['l']:.4g} ({c['stop']})"
                    )
            for b in r.brackets:
                lines.append(
                    f"KB={kb:g} {r.spec.name}: branch end Ca in [{b.lo:.3g}, {b.hi:.3g}]"
                    + (
                        f" (not sure: its on-branch end Ca = {b.from_value:.4g} was still moving at its strain limit)"
                        if b.unsettled
                        else ""
                    )
                )
        values = [s.value for r in results for s in r.steps]
        for ca, l_s, stable in curves:  # over the ramps' range of Ca only
            keep = (ca >= min(values) - 0.01) & (ca <= max(values) + 0.01)
            if not np.all(stable):  # dashed underneath, solid over the stable stretches
                ax.plot(ca, np.where(keep, l_s, np.nan), color="0.6", lw=0.6, ls="--", zorder=1)
            ax.plot(ca, np.where(keep & stable, l_s, np.nan), color="0.6", lw=0.8, zorder=1)
        if stiff_fold is not None:
            ax.axvline(stiff_fold, color="0.4", ls="--", lw=0.8)
        ax.set_title(f"c=1e-5, KB={kb:g}", fontsize=9)
    names = {r.spec.name for rs in groups.values() for r in rs}
    handles = [plt.Line2D([], [], color=RAMP_COLOURS[k], label=v) for k, v in ramp_labels.items() if k in names]
    handles += [
        plt.Line2D([], [], marker="*", ms=9, ls="", mfc=v, mec="k", label=k)
        for k, v in SHAPE_COLOURS.items()
        if k in ("taco", "S", "M", "heart", "double S", "roll", "other")
    ]
    if curves:
        handles.append(plt.Line2D([], [], color="0.6", lw=0.8, label="stiff sheet: stable"))
    if not all(np.all(stable) for _, _, stable in curves):
        handles.append(plt.Line2D([], [], color="0.6", lw=0.6, ls="--", label="stiff sheet: unstable"))
    if stiff_fold is not None:
        handles.append(plt.Line2D([], [], color="0.4", ls="--", lw=0.8, label=f"stiff fold {stiff_fold:.4f}"))
    if continued:
        handles.append(
            plt.Line2D(
                [],
                [],
                marker="D",
                ms=5,
                ls="",
                color="0.5",
                mec="k",
                mew=0.5,
                label="bracket end run on (filled: steady)",
            )
        )
    np.atleast_1d(axes)[-1].legend(handles=handles, fontsize=6, loc="upper left")
    note = device_note([p for rs in groups.values() for p in all_paths(rs)])
    title = (
        f"flexible sheets, c=1e-5: l_s against Ca ({ramps}; circles: flat, "
        f"open: not settled by strain {strain_limit:g}; stars: wrinkled, by shape; shaded: brackets, hatched where the "
        f"on-branch end was still moving at its strain limit) - {note}"
    )
    fig.suptitle("\n".join(textwrap.wrap(title, 50 * len(keys))), fontsize=7)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(figs / target)
    plt.close(fig)
    return lines


def pick_states(data) -> dict:
    """A run file per shape name in FIELD_SHAPES from any table: a flexible sheet that did
    not run away, preferring steady states, then the finer mesh."""
    candidates = {shape: [] for shape in FIELD_SHAPES}
    for table in sorted(glob.glob(str(data / "*" / "results.h5"))):
        t = read_table(table)
        for i in range(len(t["run_id"])):
            if (
                t["shape"][i] in candidates
                and t["status"][i] == "finished"
                and np.isfinite(t["kb"][i])
                and t["stop_reason"][i] in ("steady", "strain")
            ):
                rank = (t["stop_reason"][i] == "steady", t["mesh.n"][i])
                candidates[t["shape"][i]].append((rank, str(t["run_file"][i])))
    return {shape: max(c)[1] for shape, c in candidates.items() if c}


def fields(data, figs):
    states = pick_states(data)
    if not states:
        return None
    return velocity_slices(
        data,
        figs / "reproduction-fields.png",
        states,
        panel_title=lambda shape, path, state: (
            f"{shape}: Ca={state.scene.ca:g}, KB={state.scene.kb:g}, n={state.scene.mesh.n}, strain "
            f"{state.strain:.3g}\n{Path(path).parent.parent.name}/{Path(path).name[:34]}"
        ),
        line=lambda shape, path, state, field, seconds: (
            f"{shape}: {path} (n={state.scene.mesh.n}, strain {state.strain:.3g}); {_inside_fold(field)}"
        ),
        suptitle=f"velocity on the plane across the stretching axis at mid-length (top: |v|; bottom: in-plane strain "
        f"rate |sym grad v| over the background flow's) - {device_note(states.values())}",
        title_size=6,
    )


def velocity_slices(data, target: Path, states: dict, panel_title, line, suptitle: str, title_size: int) -> list[str]:
    """|v| and the in-plane strain rate (over the background's) on the plane across the stretching
    axis at mid-length, one column per state ({shape: run file}); each field is also written under
    DATA/fields. `panel_title(shape, path, state)` and `line(shape, path, state, field, seconds)`
    give each column's title and its report line (seconds: the 121 x 121 grid's time)."""
    from warpsheet.analysis.field import plane_trace

    fig, axes = plt.subplots(2, len(states), figsize=(4.2 * len(states), 7.4), dpi=150, squeeze=False)
    lines = []
    for k, (shape, path) in enumerate(states.items()):
        state = load_state(path)
        z = state.positions[:, 2]
        offset = 0.5 * (z.max() + z.min())
        cut = plane_trace(state.positions, state.mesh.triangles, 2, offset).reshape(-1, 3)
        extent = max(1.4 * np.abs(cut[:, :2]).max(), 0.6)
        t0 = time.perf_counter()
        field = plane_field(state, axis=2, offset=offset, extent=extent, resolution=121)
        seconds = time.perf_counter() - t0
        write_field(field, state, _mkdir(data / "fields") / f"{shape}_z0")  # the data (HDF5) and a plot of each
        ratio = in_plane_strain_rate(field) / in_plane_strain_rate(field, background=True)
        box = (field.u[0], field.u[-1], field.v[0], field.v[-1])
        for row, (values, label, cmap, vmax) in enumerate(
            (
                (field.magnitude / state.scene.ca, "|v| / (rate a)", "viridis", None),
                (ratio, "in-plane strain rate / background's", "magma", 2.0),
            )
        ):
            ax = axes[row, k]
            im = ax.imshow(values, origin="lower", extent=box, cmap=cmap, vmin=0, vmax=vmax)
            for a, b in field.trace:
                ax.plot([a[0], b[0]], [a[1], b[1]], "c-", lw=1.5)
            fig.colorbar(im, ax=ax, shrink=0.8, label=label)
            ax.set_xlabel("x")
            ax.set_ylabel("y")
        axes[0, k].set_title(panel_title(shape, path, state), fontsize=title_size)
        lines.append(line(shape, path, state, field, seconds))
    fig.suptitle(suptitle, fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    fig.savefig(target)
    plt.close(fig)
    return lines


def in_plane_strain_rate(field, background: bool = False) -> np.ndarray:
    """|sym grad v| of the velocity components in the plane (x, y on a z plane), by finite differences."""
    v = field.velocity - field.disturbance if background else field.velocity
    du = np.gradient(v[..., 0], field.v, field.u)  # d/dy (rows), d/dx (columns)
    dv = np.gradient(v[..., 1], field.v, field.u)
    exx, eyy, exy = du[1], dv[0], 0.5 * (du[0] + dv[1])
    return np.sqrt(exx**2 + eyy**2 + 2 * exy**2)


def _inside_fold(field) -> str:
    """The in-plane strain rate of the fluid the cut encloses (its convex hull) against the background's."""
    from matplotlib.path import Path as Polygon
    from scipy.spatial import ConvexHull, QhullError

    trace = field.trace.reshape(-1, 3)[:, :2]
    rate = (in_plane_strain_rate(field) / in_plane_strain_rate(field, background=True)).reshape(-1)
    try:
        hull = ConvexHull(trace)
    except QhullError:
        hull = None
    if hull is None or hull.volume < 1e-3:
        return "the cut encloses no fluid (flat)"
    inside = Polygon(trace[hull.vertices]).contains_points(field.points.reshape(-1, 3)[:, :2])
    return (
        f"fluid inside the cut's convex hull ({hull.volume:.3g} a^2): in-plane strain rate mean "
        f"{rate[inside].mean():.3g}, median {np.median(rate[inside]):.3g} of the background's"
    )


def _mkdir(p: Path) -> Path:
    p.mkdir(parents=True, exist_ok=True)
    return p


def permeation_figure(data, figs):
    t = _table(data / "flexible_ca025")
    if t is None:
        return None
    lines = []
    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(9.5, 3.6), dpi=150)
    taco = None
    for i in np.argsort(-t["kb"]):
        state = load_state(t["run_file"][i])
        p = permeation(state.scene, state.mesh, state.positions, state.forces)
        ax_s.bar(f"{t['kb'][i]:g}\n{t['shape'][i]}", p.mean_abs / p.rate, color=SHAPE_COLOURS.get(t["shape"][i], "k"))
        lines.append(
            f"KB={t['kb'][i]:g} ({t['shape'][i]}, n={state.scene.mesh.n}): mean |w|/rate = {p.mean_abs / p.rate:.3g}"
        )
        if taco is None or t["shape"][i] == "taco":
            taco = state
    ax_s.set_ylabel("mean |n.(v_interp - v_S)| / (rate a)")
    ax_s.set_title("final states, Ca=0.25 (run mesh)", fontsize=8)
    sizes = (8, 12, 16, 20, 28)
    carried = trend(taco, sizes=sizes)
    rows = trend(taco, sizes=sizes, relax_strain=RELAX, progress=True)
    n = [r["n"] for r in rows]
    ax_t.loglog(n, [r["mean_abs"] / r["rate"] for r in rows], "o-", label=f"carried, then relaxed {RELAX:g} strain")
    ax_t.loglog(
        n, [r["mean_abs"] / r["rate"] for r in carried], "s--", ms=4, label="carried only (mesh-scale force noise)"
    )
    ax_t.set_xticks(n, [str(k) for k in n])
    ax_t.set_xlabel("mesh n")
    ax_t.set_ylabel("mean |w| / (rate a)")
    ax_t.legend(fontsize=7)
    ax_t.set_title(
        f"the KB={taco.scene.kb:g} taco (run n={taco.scene.mesh.n}) on discs n: slope {fitted_order(rows):.2f} "
        f"relaxed, {fitted_order(carried):.2f} carried",
        fontsize=7,
    )
    for r, c in zip(rows, carried):
        lines.append(
            f"trend n={r['n']}: relaxed mean |w|/rate = {r['mean_abs'] / r['rate']:.4g} (area-weighted "
            f"{r['area_weighted'] / r['rate']:.4g}, max {r['max_abs'] / r['rate']:.4g}); carried only "
            f"{c['mean_abs'] / c['rate']:.4g}"
        )
    lines.append(f"fitted slope: relaxed {fitted_order(rows):.3f}, carried {fitted_order(carried):.3f}")
    fig.suptitle(
        f"permeation error (forces and Stokeslet sums on the CPU) - runs {device_note(t['run_file'])}", fontsize=8
    )
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(figs / "reproduction-permeation.png")
    plt.close(fig)
    return lines


def stiff_mesh(data, figs):
    """No figure: the up-ramp steps and brackets of the stiff c = 0 sheet on discs n = 6 and 10 (n = 8: stiff_ramps)."""
    lines = []
    for n, results in sorted(ramps_by(data, "stiff_mesh", "mesh.n").items()):
        for r in results:
            for st in sorted(r.steps, key=lambda st: st.value):
                lines.append(f"n={n} {st.role} Ca={st.value:.4g}: {st.describe()} at strain {st.row['strain']:.3g}")
            lines.extend(
                f"n={n} bracket Ca in [{b.lo:.4g}, {b.hi:.4g}]: {b.from_outcome} -> {b.to_outcome}" for b in r.brackets
            )
    return lines or None


def compute(data, figs):
    """Runs, steps and summed run wall time per sweep (wall time on a shared CPU overstates CPU time)."""
    lines = []
    for table in sorted(glob.glob(str(data / "*" / "results.h5"))):
        t = read_table(table)
        done = t["status"] != "failed"
        lines.append(
            f"{Path(table).parent.name}: {int(done.sum())} runs ({int((~done).sum())} failed), "
            f"{int(t['steps'][done].sum())} steps, {t['wall_time'][done].sum() / 60:.1f} min summed run wall time, "
            f"mesh n={sorted(set(int(n) for n in t['mesh.n']))}"
        )
    return lines


FIGURES = {
    "stiff_bifurcation": stiff_bifurcation,
    "transients": transients,
    "flexible_ca025": flexible_ca025,
    "above_critical": above_critical,
    "map_compact": lambda d, f: shape_map(
        d, f, "map_compact", "compact neo-Hookean sheets (from rest)", "map_compact.png"
    ),
    "map_stretched": lambda d, f: shape_map(
        d, f, "map_stretched", "initially stretched sheets (l=6), c=1e-5", "map_stretched.png"
    ),
    "flexible_bifurcation": flexible_bifurcation,
    "fields": fields,
    "permeation": permeation_figure,
    "stiff_mesh": stiff_mesh,
    "compute": compute,
}


def make_report(
    parts: dict,
    argv,
    default_data: str,
    summary_name: str,
    label: str = "part",
    timed: bool = False,
    copy_to: str | None = None,
) -> int:
    """Make each of `parts` (name -> make(data, figs), which returns summary lines or None
    without data) and keep their lines in DATA/summary_name (--only updates its entries);
    `timed` adds each part's own time, `copy_to` writes the summary beside the figures too."""
    p = argparse.ArgumentParser(description=sys.modules["__main__"].__doc__.splitlines()[0])
    p.add_argument("--data", default=default_data)
    p.add_argument("--figures", default="runs/figures", help="where the figures go (docs/figures to refresh the docs)")
    p.add_argument("--only", nargs="*", choices=list(parts), help=f"make only these {label}s")
    args = p.parse_args(argv)
    data, figs = Path(args.data), Path(args.figures)
    figs.mkdir(parents=True, exist_ok=True)
    summary_path = data / summary_name
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    if copy_to and (figs / copy_to).is_file():
        # The copy kept in git may hold parts whose data are not on this machine: keep them.
        summary = {**json.loads((figs / copy_to).read_text()), **summary}
    for name, make in parts.items():
        if args.only and name not in args.only:
            continue
        print(f"{label} {name}", file=sys.stderr)
        t0 = time.perf_counter()
        lines = make(data, figs)
        if lines is None:
            print("  skipped (no data yet)", file=sys.stderr)
            continue
        summary[name] = lines + ([f"(this part took {time.perf_counter() - t0:.0f} s to make)"] if timed else [])
        for line in summary[name]:
            print(f"  {line}")
    summary_path.write_text(json.dumps(summary, indent=1))
    if copy_to:
        (figs / copy_to).write_text(json.dumps(summary, indent=1))  # the copy kept in git
    return 0


def main(argv=None) -> int:
    return make_report(FIGURES, argv, "out/reproduction", "figures_summary.json", label="figure")


if __name__ == "__main__":
    sys.exit(main())
