"""Steady states and S-shaped branches of stiff sheets: everything in docs/reports/continuation.md.

    python examples/reproduction/continuation.py --out runs/continuation            # all stages (~25 min on 2 shared CPU cores)
    python examples/reproduction/continuation.py --out runs/continuation --stages branch,ramps,figure

Stages:
  branch    pseudo-arclength continuation of l_s(Ca), stiff sheet, c = 1e-5, n = 8, with stability
  family    branches for c = 0, 1e-5, 5e-5, 1e-4, 1e-3 on n = 8 (no stability), and c = 1e-5 on n = 6, 10
  ramps     quasi-static RK4 ramps in Ca (warpsheet.study.ramp), up from rest and down from a stretched state,
            branch ends bracketed by bisection; same mesh as `branch`
  passage   RK4 just past each fold: the passage time through the fold's ghost, fitted for Ca_c
  agree     Newton-Krylov from the end state of every steady ramp step: the same l_s?
  asym      RK4 with a small in-plane perturbation on the stretched branch, where it is stable and
            where continuation marks a mirror-breaking unstable mode
  speedup   Newton-Krylov against RK4 run to its steady test, from rest, at several Ca
  figure    the plots in docs/continuation/ and results.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

import warpsheet as ws
from warpsheet.analysis.continuation import plot_branch, save_branch, trace_sheet
from warpsheet.analysis.steady import SteadyProblem, compare_with_rk4, solve_steady, write_steady
from warpsheet.core.observables import half_length
from warpsheet.io.runfile import read_scene
from warpsheet.study.overlays import load_overlay

# Figures go under runs/ unless WARPSHEET_FIGURES names a folder (docs/continuation refreshes the docs).
DOCS = Path(os.environ.get("WARPSHEET_FIGURES", Path(__file__).resolve().parents[2] / "runs" / "continuation"))
C_S = 1e-5  # the hardening whose curve is S-shaped on the coarse mesh
N = 8  # the mesh of the comparison: 145 nodes, 256 triangles
RAMP_DT = 2.5e-3  # RK4 strain step of the ramps: steady states do not depend on it, and it is stable here
DEVICE = f"CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores, shared)"


def stiff(c=C_S, n=N, **kw):
    kw.setdefault("max_half_length", 15.0)
    kw.setdefault("integrator", "rk4")  # the ramps and passage times: fixed RK4 steps, as the study
    return ws.Scene(ca=0.25, c=c, kb=float("inf"), mesh=ws.MeshSpec(n=n), **kw)


def log(msg):
    print(msg, flush=True)


def fold_list(branch):
    return [{"ca": f.param, "error": f.error, "half_length": f.measure, "kind": f.kind} for f in branch.folds]


def stage_branch(out: Path, results: dict) -> None:
    branch, problem = trace_sheet(stiff(), "ca", 0.25, 0.45, ds=0.02, ds_max=0.05, progress=False, log=log)
    save_branch(out / "branch.h5", branch, problem=problem, scene=stiff(), overwrite=True)
    changes = [
        (
            float(branch.params[k]),
            float(branch.measures[k]),
            int(branch.n_unstable[k - 1]),
            int(branch.n_unstable[k]),
            int(branch.n_unstable_symmetric[k - 1]),
            int(branch.n_unstable_symmetric[k]),
        )
        for k in range(1, len(branch.params))
        if branch.n_unstable[k] != branch.n_unstable[k - 1]
    ]
    results["branch"] = {
        "mesh": f"n={N}",
        "nodes": problem.n_nodes,
        "c": C_S,
        "points": len(branch.params),
        "wall_time": branch.wall_time,
        "evaluations": branch.evaluations,
        "folds": fold_list(branch),
        "stability_changes": changes,
    }
    log(f"branch: {results['branch']}")


def stage_family(out: Path, results: dict) -> None:
    fam = []
    for c, n in [(0.0, N), (C_S, N), (5e-5, N), (1e-4, N), (1e-3, N), (C_S, 6), (C_S, 10)]:
        scene = stiff(c=c, n=n)
        branch, problem = trace_sheet(scene, "ca", 0.25, 0.45, ds=0.02, ds_max=0.05, stability=False, progress=False)
        save_branch(out / f"family-c{c:g}-n{n}.h5", branch, problem=problem, scene=scene, overwrite=True)
        fam.append(
            {
                "c": c,
                "n": n,
                "nodes": problem.n_nodes,
                "folds": fold_list(branch),
                "stop": branch.stop_reason,
                "wall_time": branch.wall_time,
                "l_max": float(branch.measures.max()),
            }
        )
        log(f"family: {fam[-1]}")
    results["family"] = fam


def stage_ramps(out: Path, results: dict) -> None:
    from warpsheet.study.ramp import RampSpec, run_ramp

    base = stiff(dt=RAMP_DT, strain=60.0, output_every=0.5)
    # Down ramp starts from the stretched steady state at Ca = 0.40 (Newton from the continuation's state there).
    branch_file = out / "branch.h5"
    import h5py

    with h5py.File(branch_file) as f:
        ca, hl, pos = f["branch/param"][:], f["branch/half_length"][:], f["branch/positions"][:]
    upper = np.where((hl > 8) & (ca > 0.39))[0]
    k = upper[np.argmin(np.abs(ca[upper] - 0.40))]
    scene = base.replace(ca=0.40)
    stretched = solve_steady(scene, guess=pos[k])
    write_steady(out / "stretched-0.40.h5", scene, SteadyProblem(scene), stretched, overwrite=True)
    ramps = {}
    t0 = time.perf_counter()
    up = RampSpec(parameter="ca", values=(0.30, 0.34, 0.355, 0.365, 0.37, 0.38), name="up", refine=4, jump=0.3)
    ramps["up"] = run_ramp(base, up, out / "ramp-up", log=log)
    down = RampSpec(parameter="ca", values=(0.40, 0.37, 0.35, 0.34, 0.335, 0.33, 0.32), name="down", refine=4, jump=0.3)
    ramps["down"] = run_ramp(base.replace(initial=str(out / "stretched-0.40.h5")), down, out / "ramp-down", log=log)
    results["ramps"] = {
        name: {
            "brackets": [[b.lo, b.hi, b.from_outcome, b.to_outcome] for b in r.brackets],
            "steps": [
                [
                    s.role,
                    s.value,
                    s.row.get("half_length"),
                    s.row.get("stop_reason"),
                    s.row.get("strain"),
                    s.row.get("wall_time"),
                ]
                for s in r.steps
            ],
        }
        for name, r in ramps.items()
    }
    results["ramps"]["wall_time"] = time.perf_counter() - t0
    results["ramps"]["dt"] = RAMP_DT
    log(f"ramps: {json.dumps(results['ramps'], default=str)}")


def _crossing(path, threshold: float, rising: bool) -> float:
    """First strain at which the half-length crosses `threshold` (linear interpolation)."""
    import h5py

    with h5py.File(path) as f:
        t, hl = f["observables/strain"][:], f["observables/half_length"][:]
    past = hl > threshold if rising else hl < threshold
    if not past.any():
        return float("nan")
    k = int(np.argmax(past))
    return float(t[k - 1] + (threshold - hl[k - 1]) * (t[k] - t[k - 1]) / (hl[k] - hl[k - 1]))


def stage_passage(out: Path, results: dict) -> None:
    """Time-stepping's own estimate of each fold: just past a saddle-node the state creeps
    through the fold's ghost for a strain T ~ A / sqrt(|Ca - Ca_c|) + B; fitting T(Ca)
    gives Ca_c without any steady-state solve."""
    from scipy.optimize import curve_fit

    cases = {
        # fold: (start state, Ca values past the fold, threshold on l, rising?)
        "max": (out / "ramp-up" / "step-003_ca=0.365.h5", (0.3725, 0.375, 0.38, 0.39), 6.0, True),
        "min": (out / "ramp-down" / "step-004_ca=0.335.h5", (0.329, 0.327, 0.324, 0.318), 4.5, False),
    }
    rows = {}
    for kind, (start, values, threshold, rising) in cases.items():
        times = []
        for ca in values:
            path = out / f"passage-{kind}-ca{ca:g}.h5"
            scene = stiff(
                dt=2 * RAMP_DT,
                strain=150.0,
                output_every=0.1,
                steady_tol=0.0,
                initial=str(start),
                max_half_length=threshold if rising else 15.0,
            ).replace(ca=ca)
            if not path.is_file():
                if not rising:
                    scene = scene.replace(steady_tol=1e-6)  # stops once collapsed, not in the slow creep
                ws.Simulation(scene, cpu_threads=1).run(out=path, progress=False, overwrite=True)
            times.append(_crossing(path, threshold, rising))
            log(f"passage {kind}: ca={ca} T={times[-1]:.3f}")
        v, t = np.array(values), np.array(times)
        sign = 1.0 if rising else -1.0
        model = lambda ca, a, b, cac: a / np.sqrt(np.maximum(sign * (ca - cac), 1e-12)) + b  # noqa: E731
        guess_c = v.min() - 2e-3 if rising else v.max() + 2e-3
        popt, pcov = curve_fit(model, v, t, p0=(1.0, 0.0, guess_c), maxfev=20000)
        rows[kind] = {
            "start": start.name,
            "ca": list(values),
            "strain": times,
            "threshold": threshold,
            "ca_c": float(popt[2]),
            "ca_c_std": float(np.sqrt(pcov[2, 2])),
            "A": float(popt[0]),
            "B": float(popt[1]),
        }
        log(f"passage {kind}: {rows[kind]}")
    results["passage"] = rows


def stage_agree(out: Path, results: dict) -> None:
    """Newton-Krylov from the final state of every steady ramp step: same l_s?"""
    import h5py

    rows = []
    for d in ("up", "down"):
        for path in sorted((out / f"ramp-{d}").glob("*.h5")):
            with h5py.File(path) as f:
                if f.attrs.get("stop_reason") != "steady":
                    continue
                x, l_rk4 = f["trajectory/positions"][-1], f["observables/half_length"][-1]
            scene = read_scene(path)
            res = solve_steady(scene, guess=x, retry_strain=0)
            rows.append(
                {
                    "ramp": d,
                    "ca": scene.ca,
                    "l_rk4": float(l_rk4),
                    "l_newton": res.half_length,
                    "diff": abs(res.half_length - float(l_rk4)),
                    "rk4_residual": res.residual_history[0],
                    "converged": res.converged,
                }
            )
            log(f"agree: {rows[-1]}")
    results["agree"] = rows


def stage_asym(out: Path, results: dict) -> None:
    """RK4 from a stretched steady state plus a small random in-plane perturbation, at a Ca
    where the branch is stable (0.35) and where it has a mirror-breaking unstable mode (0.40)."""
    rows = []
    for ca in (0.35, 0.40):
        scene = stiff(dt=2 * RAMP_DT, strain=40.0, output_every=0.5, steady_tol=0.0, perturb_inplane=1e-4, seed=3)
        scene = scene.replace(ca=ca)
        guess = solve_steady(
            scene.replace(perturb_inplane=0.0, initial="rest"), guess=_branch_state(out, ca, upper=True), retry_strain=0
        )
        start = out / f"stretched-{ca:g}.h5"
        write_steady(start, scene, SteadyProblem(scene.replace(perturb_inplane=0.0)), guess, overwrite=True)
        sim = ws.Simulation(scene.replace(initial=str(start)), cpu_threads=1)
        problem = SteadyProblem(scene.replace(perturb_inplane=0.0))
        asym = [_asymmetry(problem, sim.positions())]
        hl = [float(half_length(sim.positions(), scene.stretching_axis))]
        for _ in range(8):
            sim.advance_to(sim.strain + 5.0)
            asym.append(_asymmetry(problem, sim.positions()))
            hl.append(float(half_length(sim.positions(), scene.stretching_axis)))
        lam, lam_sym = problem.stability(guess.positions)
        rows.append(
            {
                "ca": ca,
                "l_s": guess.half_length,
                "asymmetry_every_5_strain": asym,
                "half_length": hl,
                "leading_growth": float(lam[0].real),
                "leading_symmetric_growth": float(lam_sym[0].real),
            }
        )
        log(f"asym: {rows[-1]}")
    results["asym"] = rows


def _branch_state(out: Path, ca: float, upper: bool) -> np.ndarray:
    import h5py

    with h5py.File(out / "branch.h5") as f:
        p, hl, pos = f["branch/param"][:], f["branch/half_length"][:], f["branch/positions"][:]
    pick = np.where(hl > 7.5 if upper else hl < 3)[0]
    return pos[pick[np.argmin(np.abs(p[pick] - ca))]]


def _asymmetry(problem: SteadyProblem, x: np.ndarray) -> float:
    xc = (x - x.mean(axis=0))[:, problem.free]
    return float(max(np.abs(xc[perm] * sign - xc).max() for perm, sign in problem.mirrors))


def stage_speedup(out: Path, results: dict) -> None:
    rows = []
    for ca in (0.15, 0.25, 0.32):
        scene = stiff(strain=200.0).replace(ca=ca)
        problem = SteadyProblem(scene)
        res = solve_steady(scene, problem=problem)
        rk4 = compare_with_rk4(scene, res)
        rows.append(
            {
                "ca": ca,
                "newton_time": res.wall_time,
                "newton_evaluations": res.evaluations,
                "newton_steps": len(res.residual_history) - 1,
                "newton_residual": res.residual,
                "half_length": res.half_length,
                "history": res.residual_history,
                **{f"rk4_{k}": v for k, v in rk4.items()},
            }
        )
        log(f"speedup: {rows[-1]}")
    results["speedup"] = rows


def stage_figure(out: Path, results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from warpsheet.analysis.continuation import Branch, Fold, load_branch

    DOCS.mkdir(parents=True, exist_ok=True)
    data = load_branch(out / "branch.h5")
    folds = [
        Fold(p, e, m, int(i), k.decode(), [])
        for p, e, m, i, k in zip(*(data["folds"][key] for key in ("param", "error", "half_length", "index", "kind")))
    ]
    branch = Branch(
        "ca",
        data["param"],
        data["half_length"],
        data["arclength"],
        np.zeros((len(data["param"]), 0)),
        data["n_unstable"],
        data["n_unstable_symmetric"],
        data["leading_growth_rate"],
        data["det_sign"],
        data["newton_steps"],
        folds,
        "",
        0.0,
        0,
    )
    overlays = [load_overlay(out / f"ramp-{d}", "ca") for d in ("up", "down") if (out / f"ramp-{d}").is_dir()]
    plot_branch(
        DOCS / "branch-c1e-5-n8.png",
        branch,
        overlays,
        title=f"stiff sheet, c = 1e-5, mesh n = {N} (145 nodes), {DEVICE}",
    )

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for entry in results.get("family", []):
        path = out / f"family-c{entry['c']:g}-n{entry['n']}.h5"
        if not path.is_file():
            continue
        d = load_branch(path)
        style = "-" if entry["n"] == N else ":"
        ax.plot(d["param"], d["half_length"], style, label=f"c = {entry['c']:g}, n = {entry['n']}")
        ax.plot(d["folds"]["param"], d["folds"]["half_length"], "kx")
    ax.set_xlabel("ca")
    ax.set_ylabel("steady half-length $l_s / a$")
    ax.set_ylim(1, 15)
    ax.set_title(f"stiff sheets, continuation (x = folds), {DEVICE}", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(DOCS / "family.png", dpi=130)
    plt.close(fig)

    if results.get("speedup"):
        fig, ax = plt.subplots(figsize=(5.2, 3.6))
        for row in results["speedup"]:
            ax.semilogy(row["history"], "o-", label=f"ca = {row['ca']}")
        ax.set_xlabel("Newton step")
        ax.set_ylabel("max |residual| (velocity per unit strain)")
        ax.set_title(f"Newton-Krylov from rest, stiff c = 1e-5, n = {N}, {DEVICE}", fontsize=8)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(DOCS / "newton-history.png", dpi=130)
        plt.close(fig)
    (DOCS / "results.json").write_text(json.dumps(results, indent=1, default=str))


STAGES = {
    "branch": stage_branch,
    "family": stage_family,
    "ramps": stage_ramps,
    "passage": stage_passage,
    "agree": stage_agree,
    "asym": stage_asym,
    "speedup": stage_speedup,
    "figure": stage_figure,
}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/continuation", help="directory for branch and run files")
    p.add_argument("--stages", default=",".join(STAGES), help="comma-separated stages to run")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    state = out / "results.json"
    results = json.loads(state.read_text()) if state.is_file() else {}
    results["device"] = DEVICE
    for name in args.stages.split(","):
        t0 = time.perf_counter()
        STAGES[name](out, results)
        results.setdefault("stage_time", {})[name] = time.perf_counter() - t0
        state.write_text(json.dumps(results, indent=1, default=str))
        log(f"stage {name}: {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
