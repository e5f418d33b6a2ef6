"""Every branch of the stiff sheet's l_s(Ca), with folds and branch points (issue 17).

    python examples/reproduction/branch_points.py --n 20 --c 1e-5            # one case
    python examples/reproduction/branch_points.py --n 20 --c 0 1e-5 5e-5 --stages trace,rk4
    python examples/reproduction/branch_points.py --n 10 14 20 --c 1e-5 --stages table
    python examples/reproduction/branch_points.py --n 20 --c 0 1e-5 5e-5 --stages figures --figures docs/figures

Resumable: a case whose result file exists is skipped (delete it to redo it).
Results go under --out (default out/branch_points): NAME.h5 (every branch, as
`warpsheet continue --switch` writes it) and NAME.json (folds, branch points, the
stability of each segment, cost). Figures are written only by the `figures`
stage, into --figures (default: --out).

Stages:
  trace    continuation from rest at Ca = 0.30 to 0.42 (or l = max_half_length), in the
           mirror-symmetric subspace, with the spectrum per symmetry sector at every
           point; at each branch point the leaving branch is traced (one half: the other
           is its mirror image, same l_s and spectrum)
  rk4      RK4 from a compact start (rest) and a stretched start (the symmetric stretched
           state plus a random in-plane perturbation 1e-4) at a few Ca: which state is reached
  table    folds and branch points for every n given, Richardson extrapolation in l_min
  figures  one figure per (n, c) with every branch
  transients  l(t) and the mirror asymmetry of the rk4 stage's runs, with a table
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
from warpsheet.analysis.continuation import load_branches, plot_branches, save_branch, trace_sheet
from warpsheet.core.observables import half_length

CA_RANGE = (0.30, 0.42)
MAX_HALF_LENGTH = 12.0
DS_MAX = 0.08  # largest arclength step (the range has length 1)
STRIDE = 3  # spectra at every 3rd point, then by bisection wherever the sector signature changed
RK4_CA = {1e-5: (0.34, 0.36, 0.39)}  # below, inside and above the bistable range (n = 20: fold 0.3798)
RK4_DT = 4e-3


def log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def name(n: int, c: float) -> str:
    return f"n{n}-c{c:g}"


def scene_for(n: int, c: float) -> ws.Scene:
    return ws.Scene(ca=CA_RANGE[0], c=c, kb=float("inf"), mesh=ws.MeshSpec(n=n), max_half_length=MAX_HALF_LENGTH)


def segments(branch) -> list[dict]:
    """Runs of points with the same unstable counts per sector."""
    out = []
    if branch.sector_unstable is None:
        return out
    key = [tuple(int(v) for v in row) for row in branch.sector_unstable]
    start = 0
    for k in range(1, len(key) + 1):
        if k == len(key) or key[k] != key[start]:
            out.append({"ca_from": float(branch.params[start]), "ca_to": float(branch.params[k - 1]),
                        "l_from": float(branch.measures[start]), "l_to": float(branch.measures[k - 1]),
                        "unstable_by_sector": dict(zip(branch.sectors, key[start])),
                        "stable": sum(key[start]) == 0, "points": k - start})
            start = k
    return out


def summary(branch) -> dict:
    return {
        "origin": branch.origin, "symmetries": branch.symmetries, "stop_reason": branch.stop_reason,
        "stop_detail": branch.stop_detail, "points": len(branch.params), "corrector_solves": branch.steps_tried,
        "evaluations": branch.evaluations, "wall_time_s": branch.wall_time,
        "ca_range": [float(branch.params.min()), float(branch.params.max())],
        "l_range": [float(branch.measures.min()), float(branch.measures.max())],
        "folds": [{"ca": f.param, "error": f.error, "l": f.measure, "kind": f.kind} for f in branch.folds],
        "branch_points": [{"ca": b.param, "error": b.error, "l": b.measure, "sector": b.sector, "breaks": b.broken,
                           "eigenvalue_bracket": list(b.bracket_eigenvalues), "evaluations": b.evaluations}
                          for b in branch.branch_points],
        "segments": segments(branch),
    }


def stage_trace(out: Path, n: int, c: float, threads: int, differences: str) -> None:
    path = out / f"{name(n, c)}.json"
    if path.is_file():
        log(f"trace {name(n, c)}: done before, skipped")
        return
    scene = scene_for(n, c)
    t0, load0 = time.perf_counter(), os.getloadavg()
    branches, problem = trace_sheet(scene, "ca", *CA_RANGE, ds=0.02, ds_max=DS_MAX, cpu_threads=threads,
                                    stability_stride=STRIDE,
                                    progress=False, switch=True, directions=(1,), log=log, log_points=True,
                                    jacobian_differences=differences)
    save_branch(out / f"{name(n, c)}.h5", branches, problem=problem, scene=scene, overwrite=True)
    result = {"n": n, "c": c, "nodes": problem.n_nodes, "unknowns": problem.n_unknowns,
              "l_min": float(problem.mesh.l_min),
              "jacobian_differences": differences, "ds_max": DS_MAX, "stability_stride": STRIDE,
              "spectra_computed": [int(np.sum(b.spectrum_computed)) for b in branches], "wall_time_s": time.perf_counter() - t0,
              "load_before": load0, "load_after": os.getloadavg(), "cpu": cpu_name(), "threads": threads,
              "warp": __import__("warp").__version__, "ca_range": CA_RANGE, "max_half_length": MAX_HALF_LENGTH,
              "other_half": "the mirror image of each switched branch (same l_s and spectrum), not traced",
              "branches": [summary(b) for b in branches]}
    path.write_text(json.dumps(result, indent=1))
    log(f"trace {name(n, c)}: {result['wall_time_s']:.0f} s, "
        f"{sum(b['points'] for b in result['branches'])} points; wrote {path}")


def _asymmetry(problem, x: np.ndarray) -> dict:
    xc = (x - x.mean(axis=0))[:, problem.free]
    return {nm: float(np.abs(xc[perm] * sign[problem.free] - xc).max()) for nm, perm, sign in problem._mirror_maps}


def stage_rk4(out: Path, n: int, c: float, threads: int, strain: float, integrator: str = "rk4") -> None:
    """RK4 from a compact and a stretched start at a few Ca; the stretched start is the
    symmetric stretched state nearest that Ca (l largest) plus an in-plane perturbation."""
    from warpsheet.analysis.steady import SteadyProblem

    path = out / f"{name(n, c)}-rk4.json"
    rows = json.loads(path.read_text()) if path.is_file() else []
    done = {(r["ca"], r["start"]) for r in rows}
    scene0 = scene_for(n, c)
    problem = SteadyProblem(scene0)
    branch_file = out / f"{name(n, c)}.h5"
    if branch_file.is_file():
        import h5py

        main = load_branches(branch_file)[0]
        with h5py.File(branch_file) as f:
            positions = f["branch/positions"][:]
        starts = ("stretched", "compact")
    else:
        # No branch yet: the stretched start is the rest disc stretched affinely (area kept) to l = 8.5.
        main, starts = None, ("stretched-affine", "compact")
    for ca in RK4_CA.get(c, ()):
        for start in starts:
            if (ca, start) in done:
                continue
            t0 = time.perf_counter()
            # A fixed step well inside RK4's stability limit (2.8 / the fastest decay rate, about 0.01 at n = 20);
            # steady states do not depend on it.
            scene = scene0.replace(ca=ca, strain=strain, steady_tol=0.0, dt=RK4_DT, max_half_length=14.0)
            if integrator != "rk4":  # adaptive (--rk4-integrator): long runs whose elements are squeezed as l grows
                scene = scene.replace(dt="auto", integrator=integrator, rtol=1e-6, atol=1e-9)
            if start == "stretched-affine":
                # The affine stretch squeezes the elements across the flow 8.5-fold: far below the fixed
                # step's stability limit at first (NaN within a strain at n = 20), so adaptive steps.
                scene = scene.replace(dt="auto", integrator="bs32", rtol=1e-6, atol=1e-9)
                x0 = problem.sim.positions().copy()
                stretch = 8.5 / float(half_length(x0, scene.stretching_axis))
                x0[:, 2] *= stretch
                x0[:, 0] /= stretch
                x0[:, [0, 2]] += 1e-4 * np.random.default_rng(3).standard_normal((len(x0), 2))
                sim = ws.Simulation(scene, cpu_threads=threads, positions=x0)
            elif start == "stretched":
                upper = np.where(main["half_length"] > 7.0)[0]
                if not len(upper):
                    continue
                k = upper[np.argmin(np.abs(main["param"][upper] - ca))]
                x0 = positions[k].copy()
                x0[:, [0, 2]] += 1e-4 * np.random.default_rng(3).standard_normal((len(x0), 2))
                sim = ws.Simulation(scene, cpu_threads=threads, positions=x0)
            else:
                sim = ws.Simulation(scene, cpu_threads=threads)
            traj = []
            x = sim.positions()
            traj.append([0.0, float(half_length(x, scene.stretching_axis)), _asymmetry(problem, x)])
            steady = False
            while sim.strain < strain - 1e-9:
                before = sim.positions()
                sim.advance_to(min(sim.strain + 1.0, strain))
                x = sim.positions()
                l_now = float(half_length(x, scene.stretching_axis))
                if not np.isfinite(x).all():
                    raise SystemExit(f"rk4 {name(n, c)} ca={ca} {start}: the state is not finite at strain "
                                     f"{sim.strain:.3g} (dt {sim.dt:.3g}): a smaller step is needed")
                traj.append([sim.strain, l_now, _asymmetry(problem, x)])
                log(f"rk4 {name(n, c)} ca={ca} {start}: strain {sim.strain:.1f}, l = {l_now:.4f}, "
                    f"asymmetry {traj[-1][2]}")
                change = abs(l_now - float(half_length(before, scene.stretching_axis)))
                asym_change = max(abs(a - b) for a, b in zip(traj[-1][2].values(), traj[-2][2].values()))
                # Steady only when neither l nor the asymmetry moves: a growing asymmetry can leave l still.
                if change < 1e-4 and asym_change < 1e-5 and sim.strain > 5:
                    steady = True
                    break
                if l_now > 14.0:
                    break
            # Newton from where RK4 stopped: the steady state it was heading for, and its symmetry.
            from warpsheet.analysis.steady import solve_steady

            try:
                polished = solve_steady(scene0.replace(ca=ca), guess=x, retry_strain=0, cpu_threads=threads)
                newton = {"converged": polished.converged, "l": polished.half_length,
                          "asymmetry": _asymmetry(problem, polished.positions), "message": polished.message}
            except (np.linalg.LinAlgError, FloatingPointError, ValueError) as exc:
                newton = {"converged": False, "message": f"Newton from the RK4 end failed: {exc}"}
            row = {"ca": ca, "start": start, "integrator": scene.integrator, "final_l": traj[-1][1],
                   "final_asymmetry": traj[-1][2],
                   "newton_from_end": newton,
                   "strain": sim.strain, "steady": steady, "dt": sim.dt, "steps": sim.steps,
                   "wall_time_s": time.perf_counter() - t0, "load": os.getloadavg(), "trajectory": traj}
            rows.append(row)
            path.write_text(json.dumps(rows, indent=1))
            log(f"rk4 {name(n, c)} ca={ca} {start}: l={row['final_l']:.4f} asym={row['final_asymmetry']} "
                f"strain {row['strain']:.1f} ({row['steps']} steps, dt {row['dt']:.3g}) in {row['wall_time_s']:.0f} s")


def parse_log(path: Path) -> list[dict]:
    """Branches as far as a trace's log got (for a run stopped before it wrote its files):
    every accepted point, the leading eigenvalue per sector where the spectrum was computed,
    the folds and branch points it located. Spectra come after all points of a branch."""
    import ast
    import re

    branches, cur = [], None
    for line in path.read_text().splitlines():
        msg = line.split("] ", 1)[-1]
        if msg.startswith("continuation: the start keeps") or msg.startswith("switched at"):
            keeps = (msg.split("keeps ", 1)[1].split(";")[0] if "keeps " in msg else "").replace(", ", ",")
            cur = {"origin": "traced" if msg.startswith("continuation") else msg.split(";")[0], "param": [],
                   "symmetries": "" if keeps == "no symmetry" else keeps,
                   "half_length": [], "leading": {}, "folds": [], "branch_points": []}
            branches.append(cur)
        elif cur is None:
            continue
        elif m := re.match(r"point (\d+): ca = ([-\d.e]+), measure ([-\d.e]+)", msg):
            cur["param"].append(float(m.group(2)))
            cur["half_length"].append(float(m.group(3)))
        elif m := re.match(r"spectrum at point (\d+)/(\d+): leading by sector (\{.*\})", msg):
            cur["leading"][int(m.group(1))] = {k: float(v) for k, v in ast.literal_eval(m.group(3)).items()}
        elif m := re.match(r"fold at ca = ([-\d.e]+) \+- ([-\d.e]+) \(l = ([-\d.e]+)\)", msg):
            cur["folds"].append({"ca": float(m.group(1)), "error": float(m.group(2)), "l": float(m.group(3))})
        elif m := re.match(r"branch point at ca = ([-\d.e]+) \+- ([-\d.e]+) \(l = ([-\d.e]+)\), (.*), tracked", msg):
            cur["branch_points"].append({"ca": float(m.group(1)), "error": float(m.group(2)), "l": float(m.group(3)),
                                         "sector": m.group(4)})
    return branches


def _log_as_branches(parsed: list[dict]) -> list[dict]:
    """parse_log output in the layout plot_branches draws (points 0 and 1 of each branch are not
    logged; unstable where a computed spectrum had a positive leading eigenvalue, else unknown)."""
    out = []
    for b in parsed:
        k0 = 2
        nu = np.full(len(b["param"]), -1)
        for k, lead in b["leading"].items():
            if 0 <= k - k0 < len(nu):
                nu[k - k0] = int(sum(v > 1e-8 for v in lead.values()))
        # Fill between computed spectra that agree (what the stride does).
        known = np.flatnonzero(nu >= 0)
        for i, j in zip(known[:-1], known[1:]):
            if nu[i] == nu[j]:
                nu[i:j] = nu[i]
        out.append({"param": np.array(b["param"]), "half_length": np.array(b["half_length"]), "n_unstable": nu,
                    "origin": b["origin"], "asymmetry": None, "symmetries": b["symmetries"],
                    "folds": {"param": [f["ca"] for f in b["folds"]], "half_length": [f["l"] for f in b["folds"]]},
                    "branch_points": {"param": [p["ca"] for p in b["branch_points"]],
                                      "half_length": [p["l"] for p in b["branch_points"]],
                                      "sector": [p["sector"] for p in b["branch_points"]]},
                    "param_name": "ca"})
    return out


def stage_transients(out: Path, figures: Path, n: int, c: float) -> None:
    """l(strain) and the mirror asymmetry of every run of the rk4 stage, with the steady state
    Newton reached from each run's end: one figure and one Markdown table."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = out / f"{name(n, c)}-rk4.json"
    if not path.is_file():
        log(f"transients {name(n, c)}: no rk4 results, skipped")
        return
    rows = sorted(json.loads(path.read_text()), key=lambda r: (r["ca"], r["start"]))
    figures.mkdir(parents=True, exist_ok=True)
    fig, (ax_l, ax_a) = plt.subplots(1, 2, figsize=(10, 3.8))
    cas = sorted({r["ca"] for r in rows})
    lines = ["| Ca | start | time-stepping | strain | l at the end | asymmetry x, z at the end | Newton from the end: l_s, "
             "asymmetry x, z | wall time |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        traj = r["trajectory"]
        strain = [t[0] for t in traj]
        colour = f"C{cas.index(r['ca'])}"
        style = "-" if r["start"] == "compact" else "--"
        ax_l.plot(strain, [t[1] for t in traj], style, color=colour, label=f"Ca = {r['ca']:g}, {r['start']} start")
        asym = [max(t[2]["mirror x"], 1e-16) for t in traj]
        ax_a.semilogy(strain, asym, style, color=colour)
        newton = r["newton_from_end"]
        if newton.get("converged"):
            polished = (f"{newton['l']:.6f}, {newton['asymmetry']['mirror x']:.2g}, "
                        f"{newton['asymmetry']['mirror z']:.2g}")
            ax_l.plot([strain[-1]], [newton["l"]], "o", color=colour, mfc="none")
        else:
            polished = f"not converged ({newton.get('message', '')})"
        fa = r["final_asymmetry"]
        lines.append(f"| {r['ca']:g} | {r['start']} | {r.get('integrator', 'rk4')} | {r['strain']:.0f} "
                     f"| {r['final_l']:.5f} | {fa['mirror x']:.2g}, {fa['mirror z']:.2g} | {polished} "
                     f"| {r['wall_time_s']:.0f} s |")
    ax_l.set_xlabel("strain")
    ax_l.set_ylabel("half-length l (a)")
    ax_l.legend(fontsize=7)
    ax_l.set_title(f"stiff sheet, c = {c:g}, n = {n}: l(t); circles: Newton from the end", fontsize=9)
    ax_a.set_xlabel("strain")
    ax_a.set_ylabel("asymmetry under the fore-aft mirror x -> -x")
    ax_a.set_title(f"CPU {cpu_name()}, Warp {__import__('warp').__version__}, float64", fontsize=8)
    fig.tight_layout()
    target = figures / f"transients-{name(n, c)}.png"
    fig.savefig(target, dpi=130)
    plt.close(fig)
    (out / f"transients-{name(n, c)}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    log(f"transients: wrote {target}")


def stage_figures(out: Path, figures: Path, n: int, c: float, from_log: Path | None = None) -> None:
    path = out / f"{name(n, c)}.h5"
    if from_log is not None:
        figures.mkdir(parents=True, exist_ok=True)
        target = figures / f"branch_points-{name(n, c)}.png"
        parsed = parse_log(from_log)
        (out / f"{name(n, c)}-from-log.json").write_text(json.dumps(parsed, indent=1))
        plot_branches(target, _log_as_branches(parsed),
                      title=f"stiff sheet, c = {c:g}, n = {n}: PARTIAL (from the run log {from_log.name}; "
                            f"dash-dot: spectrum not computed); CPU {cpu_name()}, Warp {__import__('warp').__version__}")
        log(f"figures: wrote {target} from {from_log}")
        return
    if not path.is_file():
        log(f"figures {name(n, c)}: no result file, skipped")
        return
    info = json.loads((out / f"{name(n, c)}.json").read_text())
    rk4_path = out / f"{name(n, c)}-rk4.json"
    rk4 = json.loads(rk4_path.read_text()) if rk4_path.is_file() else []
    figures.mkdir(parents=True, exist_ok=True)
    target = figures / f"branch_points-{name(n, c)}.png"
    title = (f"stiff sheet, c = {c:g}, n = {n} ({info['nodes']} nodes); continuation + branch switching; "
             f"CPU {info['cpu']}, Warp {info['warp']}, {info['wall_time_s'] / 60:.0f} min")
    overlays = [{"param": [r["ca"]], "half_length": [r["final_l"]],
                 "label": f"RK4 from {r['start']} start" + ("" if r["steady"] else " (not steady)"),
                 "kind": "run"} for r in rk4]
    plot_branches(target, load_branches(path), overlays=overlays, title=title)
    log(f"figures: wrote {target}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, nargs="+", default=[20])
    p.add_argument("--c", type=float, nargs="+", default=[1e-5])
    p.add_argument("--stages", default="trace")
    p.add_argument("--out", default="out/branch_points")
    p.add_argument("--figures", default=None, help="folder for the figures (default: --out)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--differences", default="forward", choices=("forward", "central"),
                   help="finite differences of the dense stability Jacobian (forward: half the cost)")
    p.add_argument("--rk4-strain", type=float, default=15.0)
    p.add_argument("--rk4-integrator", default="rk4", choices=("rk4", "bs32", "dopri5"),
                   help="rk4 stage: fixed-step RK4 (RK4_DT) or an adaptive pair for every start")
    p.add_argument("--from-log", default=None, help="figures stage: draw a run that did not finish from its log")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stages = args.stages.split(",")
    for n in args.n:
        for c in args.c:
            if "trace" in stages:
                stage_trace(out, n, c, args.threads, args.differences)
            if "rk4" in stages:
                stage_rk4(out, n, c, args.threads, args.rk4_strain, args.rk4_integrator)
            if "figures" in stages:
                stage_figures(out, Path(args.figures or out), n, c, Path(args.from_log) if args.from_log else None)
            if "transients" in stages:
                stage_transients(out, Path(args.figures or out), n, c)
    if "table" in stages:
        from mesh_trend import write_table  # noqa: E402  (sibling script)

        write_table(out, args.n, args.c)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
