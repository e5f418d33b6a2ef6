"""Work-precision: error against run time for every accuracy knob of warpsheet.

Two problems:

* stiff: a stiff sheet (kb = inf) relaxing to its steady half-length l_s at
  ca = 0.1, well inside the compact range. Measured: l at strain 3.2 (within
  1e-9 of l_s: the relaxation decays by e per 0.16 strain) and the largest
  error of l(strain) over the transient, frames every 0.08 strain up to 1.
* taco: a flexible neo-Hookean sheet (ca = 0.25, kb = 3e-3) seeded with the
  smooth out-of-plane mode y = 0.05 (x^2 - <x^2>) that wrinkles into a taco (one
  C-shaped fold about the stretching axis). The fold keeps closing slowly, so
  there is no steady state in reach: measured are l and the shape at strain 12,
  the shape error as the RMS node distance after the rotation about the
  stretching axis that best aligns the two shapes.

Knobs: the fixed RK4 step (multiples of the automatic rule), the adaptive
dopri5 and bs32 at several tolerances, float32 against float64 (same mesh:
their reference is the finest float64 run), and the mesh n (its own, finer
reference, Richardson-extrapolated in l_min where the three finest meshes allow).
The steady-state stopping tolerance is a knob too (stiff problem).

References: time knobs, dopri5 at rtol = 1e-11 on the same mesh, checked against
Richardson extrapolation of the two finest RK4 runs (their difference is quoted
as the accuracy of the reference); mesh knob, see above.

Run time is the process CPU time of a single-threaded run (cpu_threads = 1):
on this shared 2-core machine wall time also counts other people's jobs, while
the CPU time of a single-threaded run is what its wall time would be on an idle
core. Both are in the JSON and the tables.

    python benchmarks/accuracy.py              # everything, about 15 minutes on an idle 2-core CPU
    python benchmarks/accuracy.py --only stiff --quick
    python benchmarks/accuracy.py --replot     # redraw figures and tables from the saved JSON

Writes benchmarks/results/accuracy.{json,md} and docs/figures/accuracy-{stiff,taco,mesh}.png.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import textwrap
import time
from pathlib import Path

import numpy as np
import warp as wp

import warpsheet as ws

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
FIGURES = HERE.parent / "docs" / "figures"
FRAME = 0.08  # strain between frames: a whole number of steps for every RK4 multiple used (rule 5e-4)

PROBLEMS = {
    "stiff": dict(scene=dict(ca=0.1, kb=math.inf, strain=3.2, perturb_inplane=0.0), n=12, transient_until=1.0),
    "taco": dict(scene=dict(ca=0.25, kb=3e-3, c=0.0, strain=12.0, perturb=0.0), n=8, seed_amplitude=0.05),
}


# -- running one setting -------------------------------------------------------------


def initial_state(problem: str, mesh: ws.SheetMesh) -> np.ndarray | None:
    if problem != "taco":
        return None
    x = mesh.vertices.copy()
    x[:, 1] = PROBLEMS["taco"]["seed_amplitude"] * (x[:, 0] ** 2 - np.mean(x[:, 0] ** 2))
    return x - x.mean(axis=0)


class Frames:
    """Observer keeping the strain and half-length of every frame and the last positions."""

    def __init__(self):
        self.strain, self.half_length, self.positions = [], [], None

    def append(self, obs):
        self.strain.append(float(obs["strain"]))
        self.half_length.append(float(obs["half_length"]))
        self.positions = obs["positions"]

    def finish(self, *args, **kwargs):
        pass


def run_setting(
    problem: str,
    n: int | None = None,
    integrator: str = "rk4",
    precision: str = "float64",
    multiple: float | None = None,
    rtol: float | None = None,
    strain: float | None = None,
    positions: np.ndarray | None = None,
    **extra,
) -> dict:
    """One run of a problem; returns its measurements (or its blow-up)."""
    spec = PROBLEMS[problem]
    n = spec["n"] if n is None else n
    mesh = ws.disc(n)
    fields = dict(
        spec["scene"],
        steady_tol=0.0,
        output_every=FRAME,
        integrator=integrator,
        precision=precision,
        mesh=ws.MeshSpec(n=n),
        **extra,
    )
    if strain is not None:
        fields["strain"] = strain
    if rtol is not None:
        fields.update(rtol=rtol, atol=rtol * 1e-2)
    scene = ws.Scene(**fields)
    if multiple is not None:
        scene = scene.replace(dt=multiple * scene.step_size(mesh.l_min))
    x0 = initial_state(problem, mesh) if positions is None else positions
    sim = ws.Simulation(scene, cpu_threads=1, mesh=mesh, positions=x0)
    frames = Frames()
    t0, c0 = time.perf_counter(), time.process_time()
    row = dict(
        problem=problem,
        n=n,
        integrator=integrator,
        precision=precision,
        multiple=multiple,
        rtol=rtol,
        dt=scene.step_size(mesh.l_min),
        strain=scene.strain,
    )
    try:
        sim.run(progress=False, observers=[frames])
        row["blowup"] = None
    except ws.BlowUp as exc:
        row["blowup"] = exc.cause
    row.update(
        wall=time.perf_counter() - t0,
        cpu=time.process_time() - c0,
        steps=sim.steps,
        rejected=getattr(sim.integrator, "rejected", 0),
        step_min=sim.step_min,
        step_max=sim.step_max,
        frame_strain=frames.strain,
        frame_l=frames.half_length,
        l_final=frames.half_length[-1] if frames.half_length else math.nan,
        positions=None if frames.positions is None else frames.positions.tolist(),
    )
    return row


def label(row: dict) -> str:
    knob = f"dt x{row['multiple']:g}" if row["integrator"] == "rk4" else f"rtol {row['rtol']:g}"
    return f"{row['problem']} n={row['n']} {row['integrator']} {row['precision']} {knob}"


# -- errors ---------------------------------------------------------------------------


def rotation_aligned_rms(a: np.ndarray, b: np.ndarray, axis: int = 2) -> float:
    """RMS node distance between shapes a and b (same nodes) after centring both and
    turning a about the coordinate axis `axis` (the stretching axis) to best match b."""
    a = a - a.mean(axis=0)
    b = b - b.mean(axis=0)
    u, v = [i for i in range(3) if i != axis]
    # The angle minimising sum |R a_i - b_i|^2 in the (u, v) plane.
    theta = math.atan2(np.sum(a[:, u] * b[:, v] - a[:, v] * b[:, u]), np.sum(a[:, u] * b[:, u] + a[:, v] * b[:, v]))
    c, s = math.cos(theta), math.sin(theta)
    r = a.copy()
    r[:, u], r[:, v] = c * a[:, u] - s * a[:, v], s * a[:, u] + c * a[:, v]
    return float(np.sqrt(np.mean(np.sum((r - b) ** 2, axis=1))))


def common_nodes(n_coarse: int, n_fine: int) -> np.ndarray:
    """Indices in disc(n_fine) of the nodes of disc(n_coarse) (n_fine a multiple of n_coarse)."""
    coarse, fine = ws.disc(n_coarse).vertices, ws.disc(n_fine).vertices
    d = np.linalg.norm(coarse[:, None, :] - fine[None, :, :], axis=2)
    idx = d.argmin(axis=1)
    assert np.all(d[np.arange(len(coarse)), idx] < 1e-9), "meshes do not nest"
    return idx


def transient_error(row: dict, ref: dict, until: float) -> float:
    """Largest relative error of l over the frames up to strain `until` (frames at equal strains)."""
    s, l = np.array(row["frame_strain"]), np.array(row["frame_l"])
    rs, rl = np.array(ref["frame_strain"]), np.array(ref["frame_l"])
    errs = []
    for strain, value in zip(s, l):
        if strain > until + 1e-9:
            break
        j = int(np.argmin(np.abs(rs - strain)))
        if abs(rs[j] - strain) > 1e-6:
            raise ValueError(f"frame at strain {strain} has no reference frame")
        errs.append(abs(value - rl[j]) / rl[j])
    return float(max(errs))


# -- the sweeps -----------------------------------------------------------------------


def time_knobs(problem: str, quick: bool, log) -> dict:
    """Every (integrator, precision, step or tolerance) on the problem's base mesh."""
    multiples = [1, 4, 16] if quick else [1, 2, 4, 8, 16, 32]
    settings = [dict(integrator="rk4", multiple=m) for m in multiples]
    settings += [
        dict(integrator="dopri5", rtol=r)
        for r in ([1e-3, 1e-5, 1e-7] if quick else [1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8])
    ]
    settings += [dict(integrator="bs32", rtol=r) for r in ([1e-3, 1e-5] if quick else [1e-3, 1e-4, 1e-5, 1e-6])]
    settings += [dict(integrator="rk4", multiple=m, precision="float32") for m in ([1, 16] if quick else [1, 4, 16])]
    settings += [
        dict(integrator="dopri5", rtol=r, precision="float32") for r in ([1e-4] if quick else [1e-3, 1e-4, 1e-5])
    ]
    ref_settings = [dict(integrator="dopri5", rtol=1e-11), dict(integrator="dopri5", rtol=1e-10)]
    rows = []
    for setting in ref_settings + settings:
        row = run_setting(problem, **setting)
        if problem != "taco":
            row["positions"] = None  # only the taco's shape error needs them
        rows.append(row)
        log(
            f"  {label(row)}: l = {row['l_final']:.10f}, {row['steps']} steps, cpu {row['cpu']:.1f} s"
            + (f", BLOWUP {row['blowup']}" if row["blowup"] else "")
        )
    return {"rows": rows}


def analyse_time_knobs(problem: str, data: dict) -> dict:
    rows = data["rows"]
    ref, ref_check = rows[0], rows[1]
    rk4 = sorted(
        [r for r in rows if r["integrator"] == "rk4" and r["precision"] == "float64" and not r["blowup"]],
        key=lambda r: r["multiple"],
    )
    out = {
        "reference": label(ref),
        "l_ref": ref["l_final"],
        "ref_vs_looser": abs(ref["l_final"] - ref_check["l_final"]) / ref["l_final"],
    }
    if len(rk4) >= 2:
        fine, coarse = rk4[0], rk4[1]
        ratio = coarse["multiple"] / fine["multiple"]
        richardson = fine["l_final"] + (fine["l_final"] - coarse["l_final"]) / (ratio**4 - 1)
        out["richardson"] = richardson
        out["ref_vs_richardson"] = abs(richardson - ref["l_final"]) / ref["l_final"]
    if problem == "taco":
        ref_x = np.array(ref["positions"])
        out["shape_ref_vs_looser"] = rotation_aligned_rms(np.array(ref_check["positions"]), ref_x)
    table = []
    for r in rows[2:]:
        e = {
            "label": label(r),
            "integrator": r["integrator"],
            "precision": r["precision"],
            "knob": r["multiple"] or r["rtol"],
            "cpu": r["cpu"],
            "wall": r["wall"],
            "steps": r["steps"],
            "rejected": r["rejected"],
            "step_min": r["step_min"],
            "step_max": r["step_max"],
            "blowup": r["blowup"],
        }
        if not r["blowup"]:
            e["err_l"] = abs(r["l_final"] - ref["l_final"]) / ref["l_final"]
            if problem == "stiff":
                e["err_transient"] = transient_error(r, ref, PROBLEMS["stiff"]["transient_until"])
            else:
                e["err_shape"] = rotation_aligned_rms(np.array(r["positions"]), np.array(ref["positions"]))
        table.append(e)
    out["table"] = table
    return out


def stiff_mesh_knob(quick: bool, log) -> dict:
    """l_s against n: n <= 16 from rest to strain 3.2; n = 20, 28 (expensive) continue from the
    steady state of n = 16 interpolated onto their nodes, for strain 1.6 (the interpolation error
    decays by e^-10 over it); n = 16 is run both ways to check that protocol."""
    from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

    meshes = [8, 12] if quick else [8, 12, 16, 20, 28]
    rows = {}
    for n in [m for m in meshes if m <= 16]:
        rows[n] = run_setting("stiff", n=n, integrator="dopri5", rtol=1e-9)
        log(f"  stiff n={n} from rest: l = {rows[n]['l_final']:.10f}, cpu {rows[n]['cpu']:.1f} s")
    restarted = {}
    if not quick:
        base = ws.disc(16)
        # Displacement of the n = 16 steady state over the reference plane: linear inside the
        # n = 16 polygon, nearest outside it (finer discs reach further out on the unit circle).
        shift = np.array(rows[16]["positions"]) - base.vertices
        inside = LinearNDInterpolator(base.vertices[:, [0, 2]], shift)
        outside = NearestNDInterpolator(base.vertices[:, [0, 2]], shift)
        for n in (16, 20, 28):
            ref_nodes = ws.disc(n).vertices
            d = inside(ref_nodes[:, [0, 2]])
            gap = np.isnan(d).any(axis=1)
            d[gap] = outside(ref_nodes[gap][:, [0, 2]])
            x0 = ref_nodes + d
            x0[:, 1] = 0.0
            row = run_setting("stiff", n=n, integrator="dopri5", rtol=1e-9, strain=1.6, positions=x0)
            restarted[n] = row
            log(f"  stiff n={n} restarted: l = {row['l_final']:.10f}, cpu {row['cpu']:.1f} s")
        rows[20], rows[28] = restarted[20], restarted[28]
    ns = sorted(rows)
    l = {n: rows[n]["l_final"] for n in ns}
    out = {
        "l": l,
        "cpu": {n: rows[n]["cpu"] for n in ns},
        "wall": {n: rows[n]["wall"] for n in ns},
        "steps": {n: rows[n]["steps"] for n in ns},
        "strain": {n: rows[n]["strain"] for n in ns},
        "l_min": {n: ws.disc(n).l_min for n in ns},
    }
    if restarted:
        out["restart_check_16"] = abs(restarted[16]["l_final"] - rows[16]["l_final"]) / rows[16]["l_final"]
    out.update(mesh_extrapolation(out["l_min"], l))
    return out


def mesh_extrapolation(l_min: dict, l: dict) -> dict:
    """Fit l(h) = l_inf + C h^p through the three finest meshes (h = l_min); the same through
    the next three gives the uncertainty of l_inf."""
    from scipy.optimize import brentq

    ns = sorted(l)
    if len(ns) < 3:
        return {"l_inf": l[ns[-1]], "order": math.nan, "l_inf_uncertainty": math.nan, "extrapolated": False}

    def fit(three):
        (h1, y1), (h2, y2), (h3, y3) = [(l_min[n], l[n]) for n in three]  # coarse to fine

        def g(p):
            return (y1 - y2) * (h2**p - h3**p) - (y2 - y3) * (h1**p - h2**p)

        p = brentq(g, 0.3, 6.0)
        c = (y2 - y3) / (h2**p - h3**p)
        return y3 - c * h3**p, p

    try:
        l_inf, p = fit(ns[-3:])
    except ValueError:
        return {"l_inf": l[ns[-1]], "order": math.nan, "l_inf_uncertainty": math.nan, "extrapolated": False}
    unc = math.nan
    if len(ns) >= 4:
        try:
            unc = abs(fit(ns[-4:-1])[0] - l_inf)
        except ValueError:
            pass
    return {"l_inf": l_inf, "order": p, "l_inf_uncertainty": unc, "extrapolated": True}


def taco_mesh_knob(quick: bool, log) -> dict:
    """l and shape at strain 12 against n (dopri5, rtol 1e-7), on the nodes common to every mesh
    (the n = 4 sub-lattice). Its steps are bending-limited (~ l_min^3): n = 28 would need
    ~13000 of them, about 20 CPU minutes here, so the finest mesh is n = 20."""
    meshes = [8, 12] if quick else [8, 12, 16, 20]
    rows = {}
    for n in meshes:
        rows[n] = run_setting("taco", n=n, integrator="dopri5", rtol=1e-7)
        log(f"  taco n={n}: l = {rows[n]['l_final']:.8f}, cpu {rows[n]['cpu']:.1f} s, {rows[n]['steps']} steps")
    finest = meshes[-1]
    ref_x = np.array(rows[finest]["positions"])[common_nodes(4, finest)]
    out = {"reference_n": str(finest), "l": {}, "shape_rms": {}, "cpu": {}, "wall": {}, "steps": {}}
    for n in meshes:
        x = np.array(rows[n]["positions"])[common_nodes(4, n)]
        out["l"][n] = rows[n]["l_final"]
        out["shape_rms"][n] = rotation_aligned_rms(x, ref_x)
        out["cpu"][n], out["wall"][n], out["steps"][n] = rows[n]["cpu"], rows[n]["wall"], rows[n]["steps"]
    return out


def steady_tol_knob(log) -> dict:
    """Where the steady-state test stops the stiff problem, and the error in l_s it leaves."""
    out = []
    for tol in (1e-3, 1e-4, 1e-5, 1e-6):
        scene = ws.Scene(
            **dict(PROBLEMS["stiff"]["scene"], strain=10.0),
            steady_tol=tol,
            output_every=0.1,
            integrator="dopri5",
            rtol=1e-9,
            atol=1e-11,
            mesh=ws.MeshSpec(n=PROBLEMS["stiff"]["n"]),
        )
        c0 = time.process_time()
        result = ws.Simulation(scene, cpu_threads=1).run(progress=False)
        out.append(
            {
                "steady_tol": tol,
                "stop": result.stop_reason,
                "strain": result.strain,
                "l": result.half_length,
                "cpu": time.process_time() - c0,
            }
        )
        log(f"  steady_tol {tol:g}: {result.stop_reason} at strain {result.strain:.3g}, l = {result.half_length:.10f}")
    return {"rows": out}


# -- figures and tables ---------------------------------------------------------------

STYLE = {
    ("rk4", "float64"): dict(color="C0", marker="o"),
    ("dopri5", "float64"): dict(color="C1", marker="s"),
    ("bs32", "float64"): dict(color="C2", marker="^"),
    ("rk4", "float32"): dict(color="C0", marker="o", linestyle="--", mfc="none"),
    ("dopri5", "float32"): dict(color="C1", marker="s", linestyle="--", mfc="none"),
}
FLOOR = 1e-13  # errors below this are drawn at it (exact agreement in the last digits)


def plot_time_knobs(problem: str, res: dict, path: Path, header: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    second = "err_transient" if problem == "stiff" else "err_shape"
    titles = {
        "stiff": ("error in l_s (l at strain 3.2)", "largest error of l(strain) over the transient, strain <= 1"),
        "taco": ("error in l at strain 12", "shape error at strain 12 (RMS node distance, a)"),
    }[problem]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    for ax, key, title in zip(axes, ("err_l", second), titles):
        for (integ, prec), style in STYLE.items():
            pts = [e for e in res["table"] if e["integrator"] == integ and e["precision"] == prec and not e["blowup"]]
            if not pts:
                continue
            pts.sort(key=lambda e: -e["knob"])  # along the knob: larger step or looser tolerance first
            ax.loglog([e["cpu"] for e in pts], [max(e[key], FLOOR) for e in pts], label=f"{integ} {prec}", **style)
            for e in pts:
                tag = f"x{e['knob']:g}" if integ == "rk4" else f"{e['knob']:.0e}"
                ax.annotate(tag, (e["cpu"], max(e[key], FLOOR)), fontsize=6, xytext=(3, 3), textcoords="offset points")
        if key != "err_shape":
            for target, text in ((1e-2, "1%"), (1e-3, "0.1%"), (1e-4, "0.01%")):
                ax.axhline(target, color="grey", lw=0.6, ls=":")
                ax.text(ax.get_xlim()[0], target, f" {text}", fontsize=6, va="bottom", color="grey")
        ax.axhline(FLOOR, color="grey", lw=0.6)
        ax.set_xlabel("run time (CPU s, one thread)")
        ax.set_ylabel(
            ("relative error" if key != "err_shape" else "RMS distance (a)") + f"  (drawn at {FLOOR:g} if below)"
        )
        ax.set_title(title, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(textwrap.fill(f"{problem}: {header}", 190), fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_mesh(stiff: dict, taco: dict | None, path: Path, header: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    ns = sorted(stiff["l"], key=int)
    errs = [max(abs(stiff["l"][n] - stiff["l_inf"]) / stiff["l_inf"], FLOOR) for n in ns]
    cpu = [stiff["cpu"][n] for n in ns]
    ax = axes[0]
    ax.loglog(cpu, errs, "o-", color="C3", label="stiff: l_s vs extrapolated (dopri5 1e-9)")
    for n, x, y in zip(ns, cpu, errs):
        ax.annotate(f"n={n}", (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    if taco:
        tn = sorted(taco["l"], key=int)
        ref_n = taco["reference_n"]
        te = [abs(taco["l"][n] - taco["l_inf"]) / taco["l_inf"] for n in tn]
        ax.loglog([taco["cpu"][n] for n in tn], te, "s-", color="C4", label="taco: l(12) vs extrapolated (dopri5 1e-7)")
        for n, x, y in zip(tn, [taco["cpu"][n] for n in tn], te):
            ax.annotate(f"n={n}", (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("run time (CPU s, one thread; n=20, 28 stiff: restarted, strain 1.6)")
    ax.set_ylabel("relative error in l")
    ax.set_title("mesh knob: error against run time", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax = axes[1]
    h = [stiff["l_min"][n] for n in ns]
    ax.loglog(h, errs, "o-", color="C3", label=f"stiff (fitted order {stiff['order']:.2f})")
    if taco:
        ax.loglog(
            [ws.disc(int(n)).l_min for n in tn], te, "s-", color="C4", label=f"taco l(12) (order {taco['order']:.2f})"
        )
        ax.loglog(
            [ws.disc(int(n)).l_min for n in tn[:-1]],
            [taco["shape_rms"][n] for n in tn[:-1]],
            "s--",
            color="C4",
            mfc="none",
            label=f"taco shape RMS vs n={ref_n} (a)",
        )
    ax.set_xlabel("l_min (a)")
    ax.set_title("mesh knob: error against l_min", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.suptitle(textwrap.fill(header, 190), fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _e(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.2e}"


def tables(data: dict, analysed: dict, header: str) -> str:
    parts = [header, ""]
    for problem in ("stiff", "taco"):
        if problem not in analysed:
            continue
        res = analysed[problem]
        second = "err_transient" if problem == "stiff" else "err_shape"
        parts.append(f"### {problem} (n = {PROBLEMS[problem]['n']}), time knobs\n")
        parts.append(
            f"Reference: {res['reference']}, l = {res['l_ref']:.10f}; against rtol 1e-10: "
            f"{_e(res['ref_vs_looser'])}; against Richardson of the two finest RK4 runs: "
            f"{_e(res.get('ref_vs_richardson'))}"
            + (f"; shape against rtol 1e-10: {_e(res.get('shape_ref_vs_looser'))} a" if problem == "taco" else "")
            + ".\n"
        )
        parts.append(
            f"| setting | error in l | {'transient error' if problem == 'stiff' else 'shape RMS (a)'} | CPU s | wall s | steps (rejected) | step min..max |"
        )
        parts.append("|---|---|---|---|---|---|---|")
        for e in sorted(res["table"], key=lambda e: (e["precision"], e["integrator"], -e["cpu"])):
            if e["blowup"]:
                parts.append(
                    f"| {e['label']} | blew up: {e['blowup']} | | {e['cpu']:.1f} | {e['wall']:.1f} | {e['steps']} | |"
                )
                continue
            parts.append(
                f"| {e['label']} | {_e(e['err_l'])} | {_e(e[second])} | {e['cpu']:.1f} | {e['wall']:.1f} | "
                f"{e['steps']} ({e['rejected']}) | {e['step_min']:.2g}..{e['step_max']:.2g} |"
            )
        parts.append("")
    if "stiff_mesh" in analysed:
        m = analysed["stiff_mesh"]
        parts.append("### stiff, mesh knob (dopri5, rtol 1e-9)\n")
        parts.append(
            f"Extrapolated l_s = {m['l_inf']:.8f} (fitted order {m['order']:.2f} in l_min; uncertainty "
            f"{_e(m['l_inf_uncertainty'])} from the next-coarser triple)"
            + (
                f"; restart protocol checked on n = 16: {_e(m.get('restart_check_16'))}"
                if "restart_check_16" in m
                else ""
            )
            + ".\n"
        )
        parts.append("| n | l_min | l_s | error vs extrapolated | strain run | steps | CPU s | wall s |")
        parts.append("|---|---|---|---|---|---|---|---|")
        for n in sorted(m["l"], key=int):
            parts.append(
                f"| {n} | {m['l_min'][n]:.4f} | {m['l'][n]:.8f} | {_e(abs(m['l'][n] - m['l_inf']) / m['l_inf'])} | "
                f"{m['strain'][n]:g} | {m['steps'][n]} | {m['cpu'][n]:.1f} | {m['wall'][n]:.1f} |"
            )
        parts.append("")
    if "taco_mesh" in analysed:
        m = analysed["taco_mesh"]
        ref_n = m["reference_n"]
        parts.append(f"### taco, mesh knob (dopri5, rtol 1e-7; shapes against n = {ref_n})\n")
        parts.append(
            f"l(12) extrapolated in l_min from the three finest meshes: {m['l_inf']:.6f} (fitted order "
            f"{m['order']:.2f}; uncertainty {_e(m['l_inf_uncertainty'])} from the next-coarser triple). "
            f"Shapes have no extrapolation: their RMS distances are to the finest mesh.\n"
        )
        parts.append(
            "| n | l(12) | error in l vs extrapolated | shape RMS vs finest on the 41 common nodes (a) | steps | CPU s | wall s |"
        )
        parts.append("|---|---|---|---|---|---|---|")
        for n in sorted(m["l"], key=int):
            parts.append(
                f"| {n} | {m['l'][n]:.6f} | {_e(abs(m['l'][n] - m['l_inf']) / m['l_inf'])} | "
                f"{_e(m['shape_rms'][n])} | {m['steps'][n]} | {m['cpu'][n]:.1f} | {m['wall'][n]:.1f} |"
            )
        parts.append("")
    if "steady" in data:
        l_ref = analysed.get("stiff", {}).get("l_ref")
        parts.append("### stiff, steady-state stopping tolerance (dopri5 rtol 1e-9, n = 12)\n")
        parts.append("| steady_tol | stop | strain at stop | l | error vs l_s | CPU s |")
        parts.append("|---|---|---|---|---|---|")
        for r in data["steady"]["rows"]:
            err = abs(r["l"] - l_ref) / l_ref if l_ref else math.nan
            parts.append(
                f"| {r['steady_tol']:g} | {r['stop']} | {r['strain']:.3g} | {r['l']:.10f} | {_e(err)} | {r['cpu']:.1f} |"
            )
        parts.append("")
    return "\n".join(parts)


# -- driver ---------------------------------------------------------------------------


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--only",
        choices=["stiff", "taco", "stiff-mesh", "taco-mesh", "steady"],
        action="append",
        help="run only these parts (repeatable); the others keep their saved results",
    )
    p.add_argument("--quick", action="store_true", help="fewer settings and meshes (a smoke test)")
    p.add_argument("--replot", action="store_true", help="no runs: redraw from the saved JSON")
    p.add_argument("--outdir", type=Path, default=RESULTS)
    p.add_argument("--figdir", type=Path, default=FIGURES)
    args = p.parse_args(argv)
    args.outdir.mkdir(parents=True, exist_ok=True)
    args.figdir.mkdir(parents=True, exist_ok=True)
    store = args.outdir / "accuracy.json"
    data = json.loads(store.read_text()) if store.exists() else {}
    command = (
        "python benchmarks/accuracy.py"
        + "".join(f" --only {o}" for o in (args.only or []))
        + (" --quick" if args.quick else "")
    )

    def log(msg):
        print(msg, flush=True)

    if not args.replot:
        wp.init()
        parts = args.only or ["stiff", "taco", "stiff-mesh", "taco-mesh", "steady"]
        t0 = time.perf_counter()
        meta = data.setdefault("meta", {})
        for part in parts:
            log(f"== {part}")
            started, c0 = time.strftime("%Y-%m-%d %H:%M"), time.process_time()
            if part in ("stiff", "taco"):
                data[part] = time_knobs(part, args.quick, log)
            elif part == "stiff-mesh":
                data["stiff_mesh"] = stiff_mesh_knob(args.quick, log)
            elif part == "taco-mesh":
                data["taco_mesh"] = taco_mesh_knob(args.quick, log)
            elif part == "steady":
                data["steady"] = steady_tol_knob(log)
            meta[part] = {"command": command, "date": started, "cpu_seconds": time.process_time() - c0}
            meta["machine"] = f"{platform.machine()}, {os.cpu_count()} cores (shared)"
            meta["warp"] = wp.__version__
            store.write_text(json.dumps(data, default=float))  # after every part: a crash keeps the others
        log(f"total {time.perf_counter() - t0:.0f} s wall")
        data = json.loads(store.read_text())  # one form (string keys) for fresh and saved results

    meta = data.get("meta", {})
    by_command = {}
    for part, m in meta.items():
        if isinstance(m, dict):
            by_command.setdefault(m["command"], []).append(f"{part} {m['date']}")
    runs = "; ".join(f"`{cmd}` ({', '.join(parts)})" for cmd, parts in by_command.items())
    header = (
        f"Produced by {runs or command} on the CPU device ({meta.get('machine', '?')}), "
        f"warp {meta.get('warp', '?')}, cpu_threads = 1"
    )
    analysed = {}
    for problem in ("stiff", "taco"):
        if problem in data:
            analysed[problem] = analyse_time_knobs(problem, data[problem])
            plot_time_knobs(problem, analysed[problem], args.figdir / f"accuracy-{problem}.png", header)
    if "taco_mesh" in data:
        taco = data["taco_mesh"]
        taco.update(mesh_extrapolation({n: ws.disc(int(n)).l_min for n in taco["l"]}, taco["l"]))
    if "stiff_mesh" in data:
        analysed["stiff_mesh"] = data["stiff_mesh"]
        if "taco_mesh" in data:
            analysed["taco_mesh"] = data["taco_mesh"]
        plot_mesh(data["stiff_mesh"], data.get("taco_mesh"), args.figdir / "accuracy-mesh.png", header)
    text = tables(data, analysed, header)
    (args.outdir / "accuracy.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
