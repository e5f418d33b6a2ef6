"""Every branch of the stiff sheet's l_s(Ca), with folds and branch points.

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
  asymmetric  continuation of the mirror-asymmetric stretched branch that time-stepping
           reaches (ASYM_CA: the stretched start settles there), down through its fold
           and up to l = max_half_length, with spectra; the start is made as in the rk4
           stage (affine stretch, bs32 to strain 15, Newton) and kept in NAME-asym-start.npz
  asym-spectra  spectra at the start and either side of the fold of a down leg traced without them
  carried  the n = 20 half-turn stretched branch carried to another mesh (Newton there), traced down
           through its fold, folds only
  confirm  each stable switched branch's state at CONFIRM_CA, perturbed by 1e-4 in every free coordinate and
           time-stepped (bs32, no symmetry imposed): does it come back?
  asym-figure  l_s and the fore-aft asymmetry along those legs, with the rk4 stage's ends
  viscosity  [eta]_E at every steady state of the trace and asymmetric stages' branches, with
           its figure: the hysteresis of a suspension's extensional viscosity
  upper    the upper fold alone (compact branch from rest, no spectra: cheap on fine meshes)
  trend    both ends of the bistable range against the mesh (the upper stage's fold and the
           asymmetric stage's fold for every n given), extrapolated to l_min -> 0; table in
           --table (default OUT/bistable_trend.md)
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
from warpsheet.analysis.continuation import load_branches, plot_branches, save_branch, style_runs, trace_sheet
from warpsheet.core.observables import half_length

CA_RANGE = (0.30, 0.42)
MAX_HALF_LENGTH = 12.0
DS_MAX = 0.08  # largest arclength step (the range has length 1)
STRIDE = 3  # spectra at every 3rd point, then by bisection wherever the sector signature changed
# Below, inside and above the bistable range (n = 20, c = 1e-5: 0.3458 to 0.3798); for c = 0 either side
# of the fold 0.3787; for c = 5e-5 (no fold) either side of the branch point 0.3955.
RK4_CA = {1e-5: (0.34, 0.36, 0.39), 0.0: (0.34, 0.36, 0.39), 5e-5: (0.36, 0.41)}
RK4_DT = 4e-3
# The rk4 stage's stretched start ends on an asymmetric branch there (n = 20): for c = 1e-5 one that
# keeps z -> -z, for c = 5e-5 one that keeps only the half-turn (x, z) -> (-x, -z).
ASYM_CA = {1e-5: 0.36, 5e-5: 0.41}
# The figure's zoom panel (Ca0, Ca1, l0, l1): where folds and branch points crowd together.
ZOOM = {1e-5: (0.343, 0.3565, 5.3, 7.6), 0.0: (0.3270, 0.3345, 5.55, 6.3)}
UPPER_POINTS = 26  # enough to pass the upper fold from Ca 0.30 on every mesh up to n = 28
# On the stretched branches Newton takes 10-13 corrector steps whatever the step length (inexact
# Newton on a stiff Jacobian), so the default budget of 14 (grow the step below 10, shrink at 13)
# keeps shrinking the step: at n = 20 the up leg crawled 0.003 in Ca over 40 points. 20 lets it grow.
ASYM_CORRECTOR_ITER = 20
ASYM_LEGS = (("down", 0.33, 60), ("up", CA_RANGE[1], 40))  # (name, Ca to trace towards, most points)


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
            out.append(
                {
                    "ca_from": float(branch.params[start]),
                    "ca_to": float(branch.params[k - 1]),
                    "l_from": float(branch.measures[start]),
                    "l_to": float(branch.measures[k - 1]),
                    "unstable_by_sector": dict(zip(branch.sectors, key[start])),
                    "stable": sum(key[start]) == 0,
                    "points": k - start,
                }
            )
            start = k
    return out


def summary(branch) -> dict:
    return {
        "origin": branch.origin,
        "symmetries": branch.symmetries,
        "stop_reason": branch.stop_reason,
        "stop_detail": branch.stop_detail,
        "points": len(branch.params),
        "corrector_solves": branch.steps_tried,
        "evaluations": branch.evaluations,
        "wall_time_s": branch.wall_time,
        "ca_range": [float(branch.params.min()), float(branch.params.max())],
        "l_range": [float(branch.measures.min()), float(branch.measures.max())],
        "folds": [{"ca": f.param, "error": f.error, "l": f.measure, "kind": f.kind} for f in branch.folds],
        "branch_points": [
            {
                "ca": b.param,
                "error": b.error,
                "l": b.measure,
                "sector": b.sector,
                "breaks": b.broken,
                "eigenvalue_bracket": list(b.bracket_eigenvalues),
                "evaluations": b.evaluations,
            }
            for b in branch.branch_points
        ],
        "segments": segments(branch),
    }


def stage_trace(out: Path, n: int, c: float, threads: int, differences: str, corrector_iter: int = 14) -> None:
    path = out / f"{name(n, c)}.json"
    if path.is_file() and json.loads(path.read_text()).get("complete", True):
        log(f"trace {name(n, c)}: done before, skipped")
        return
    scene = scene_for(n, c)
    t0, load0 = time.perf_counter(), os.getloadavg()
    problem = None

    def write(branches, complete):
        # After every branch, so that a trace stopped while switching keeps the branches it finished.
        save_branch(out / f"{name(n, c)}.h5", branches, problem=problem, scene=scene, overwrite=True)
        result = {
            "n": n,
            "c": c,
            "complete": complete,
            "nodes": problem.n_nodes,
            "unknowns": problem.n_unknowns,
            "l_min": float(problem.mesh.l_min),
            "corrector_iter": corrector_iter,
            "jacobian_differences": differences,
            "ds_max": DS_MAX,
            "stability_stride": STRIDE,
            "spectra_computed": [int(np.sum(b.spectrum_computed)) for b in branches],
            "wall_time_s": time.perf_counter() - t0,
            "load_before": load0,
            "load_after": os.getloadavg(),
            "cpu": cpu_name(),
            "threads": threads,
            "warp": __import__("warp").__version__,
            "ca_range": CA_RANGE,
            "max_half_length": MAX_HALF_LENGTH,
            "other_half": "the mirror image of each switched branch (same l_s and spectrum), not traced",
            "branches": [summary(b) for b in branches],
        }
        path.write_text(json.dumps(result, indent=1))
        return result

    def on_branch(branches, traced_problem):
        nonlocal problem
        problem = traced_problem
        write(branches, complete=False)
        log(f"trace {name(n, c)}: {len(branches)} branch(es) saved so far")

    branches, problem = trace_sheet(
        scene,
        "ca",
        *CA_RANGE,
        ds=0.02,
        ds_max=DS_MAX,
        cpu_threads=threads,
        stability_stride=STRIDE,
        corrector_iter=corrector_iter,
        progress=False,
        switch=True,
        directions=(1,),
        log=log,
        log_points=True,
        jacobian_differences=differences,
        on_branch=on_branch,
    )
    result = write(branches, complete=True)
    log(
        f"trace {name(n, c)}: {result['wall_time_s']:.0f} s, "
        f"{sum(b['points'] for b in result['branches'])} points; wrote {path}"
    )


def _asymmetry(problem, x: np.ndarray) -> dict:
    xc = (x - x.mean(axis=0))[:, problem.free]
    return {nm: float(np.abs(xc[perm] * sign[problem.free] - xc).max()) for nm, perm, sign in problem._mirror_maps}


def bs32_scene(scene, strain: float):
    """`scene` for a plain adaptive run to `strain`: bs32 at rtol 1e-6, no steady stop, stopped
    only past l = 14 (the settings of every stretched start here)."""
    return scene.replace(
        strain=strain, steady_tol=0.0, dt="auto", integrator="bs32", rtol=1e-6, atol=1e-9, max_half_length=14.0
    )


def affine_stretched_start(x_rest: np.ndarray, axis, target: float = 8.5) -> np.ndarray:
    """The rest disc stretched affinely along the flow (z) to half-length `target`, area kept,
    plus a random in-plane perturbation of 1e-4 (seed 3): the stretched start of every stage."""
    x0 = np.array(x_rest, dtype=np.float64)
    stretch = target / float(half_length(x0, axis))
    x0[:, 2] *= stretch
    x0[:, 0] /= stretch
    x0[:, [0, 2]] += 1e-4 * np.random.default_rng(3).standard_normal((len(x0), 2))
    return x0


def stage_rk4(
    out: Path, n: int, c: float, threads: int, strain: float, integrator: str = "rk4", redo_unsettled: bool = False
) -> None:
    """RK4 from a compact and a stretched start at a few Ca; the stretched start is the
    symmetric stretched state (l > 7) within 0.01 of that Ca plus an in-plane perturbation, or,
    where the traced branch has none there, the affine stretch of the rest disc. With
    `redo_unsettled`, the rows whose run neither settled (Newton from its end failed) nor ran
    away (l <= 14) move to NAME-rk4-unsettled.json and run again with this call's strain and
    integrator (a longer, adaptive run)."""
    from warpsheet.analysis.steady import SteadyProblem

    path = out / f"{name(n, c)}-rk4.json"
    rows = json.loads(path.read_text()) if path.is_file() else []
    if redo_unsettled:
        unsettled = [r for r in rows if not r["newton_from_end"]["converged"] and r["final_l"] <= 14.0]
        if unsettled:
            kept = out / f"{name(n, c)}-rk4-unsettled.json"
            earlier = json.loads(kept.read_text()) if kept.is_file() else []
            kept.write_text(json.dumps(earlier + unsettled, indent=1))
            rows = [r for r in rows if r not in unsettled]
            path.write_text(json.dumps(rows, indent=1))
            log(
                f"rk4 {name(n, c)}: again with {integrator} to strain {strain:g}: "
                f"{[(r['ca'], r['start']) for r in unsettled]} (the first runs kept in {kept.name})"
            )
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
        if not np.any(main["half_length"] > 7.0):  # no stretched state on the symmetric branch (c = 5e-5)
            main, starts = None, ("stretched-affine", "compact")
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
            scene = scene0.replace(
                ca=ca, strain=strain, steady_tol=0.0, integrator="rk4", dt=RK4_DT, max_half_length=14.0
            )
            if integrator != "rk4":  # adaptive (--rk4-integrator): long runs whose elements are squeezed as l grows
                scene = scene.replace(dt="auto", integrator=integrator, rtol=1e-6, atol=1e-9)
            if start == "stretched-affine":
                # The affine stretch squeezes the elements across the flow 8.5-fold: far below the fixed
                # step's stability limit at first (NaN within a strain at n = 20), so adaptive steps.
                scene = scene.replace(dt="auto", integrator="bs32", rtol=1e-6, atol=1e-9)
                x0 = affine_stretched_start(problem.sim.positions(), scene.stretching_axis)
                sim = ws.Simulation(scene, cpu_threads=threads, positions=x0)
            elif start == "stretched":
                upper = np.where((main["half_length"] > 7.0) & (np.abs(main["param"] - ca) < 0.01))[0]
                if not len(upper):  # no stretched state near this Ca (c = 0 runs back below 0.30): stretch the disc
                    start = "stretched-affine"
                    if (ca, start) in done:
                        continue
                    scene = scene.replace(dt="auto", integrator="bs32", rtol=1e-6, atol=1e-9)
                    x0 = affine_stretched_start(problem.sim.positions(), scene.stretching_axis)
                    sim = ws.Simulation(scene, cpu_threads=threads, positions=x0)
                else:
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
                    raise SystemExit(
                        f"rk4 {name(n, c)} ca={ca} {start}: the state is not finite at strain "
                        f"{sim.strain:.3g} (dt {sim.dt:.3g}): a smaller step is needed"
                    )
                traj.append([sim.strain, l_now, _asymmetry(problem, x)])
                log(
                    f"rk4 {name(n, c)} ca={ca} {start}: strain {sim.strain:.1f}, l = {l_now:.4f}, "
                    f"asymmetry {traj[-1][2]}"
                )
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
                newton = {
                    "converged": polished.converged,
                    "l": polished.half_length,
                    "asymmetry": _asymmetry(problem, polished.positions),
                    "message": polished.message,
                }
            except (np.linalg.LinAlgError, FloatingPointError, ValueError) as exc:
                newton = {"converged": False, "message": f"Newton from the RK4 end failed: {exc}"}
            row = {
                "ca": ca,
                "start": start,
                "integrator": scene.integrator,
                "final_l": traj[-1][1],
                "final_asymmetry": traj[-1][2],
                "newton_from_end": newton,
                "strain": sim.strain,
                "steady": steady,
                "dt": sim.dt,
                "steps": sim.steps,
                "wall_time_s": time.perf_counter() - t0,
                "load": os.getloadavg(),
                "trajectory": traj,
            }
            rows.append(row)
            path.write_text(json.dumps(rows, indent=1))
            log(
                f"rk4 {name(n, c)} ca={ca} {start}: l={row['final_l']:.4f} asym={row['final_asymmetry']} "
                f"strain {row['strain']:.1f} ({row['steps']} steps, dt {row['dt']:.3g}) in {row['wall_time_s']:.0f} s"
            )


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
            cur = {
                "origin": "traced" if msg.startswith("continuation") else msg.split(";")[0],
                "param": [],
                "symmetries": "" if keeps == "no symmetry" else keeps,
                "half_length": [],
                "leading": {},
                "folds": [],
                "branch_points": [],
            }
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
            cur["branch_points"].append(
                {"ca": float(m.group(1)), "error": float(m.group(2)), "l": float(m.group(3)), "sector": m.group(4)}
            )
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
        out.append(
            {
                "param": np.array(b["param"]),
                "half_length": np.array(b["half_length"]),
                "n_unstable": nu,
                "origin": b["origin"],
                "asymmetry": None,
                "symmetries": b["symmetries"],
                "folds": {"param": [f["ca"] for f in b["folds"]], "half_length": [f["l"] for f in b["folds"]]},
                "branch_points": {
                    "param": [p["ca"] for p in b["branch_points"]],
                    "half_length": [p["l"] for p in b["branch_points"]],
                    "sector": [p["sector"] for p in b["branch_points"]],
                },
                "param_name": "ca",
            }
        )
    return out


def _asymmetric_start(out: Path, n: int, c: float, ca: float, threads: int, strain: float = 15.0) -> np.ndarray:
    """The mirror-asymmetric stretched steady state at `ca`: the rest disc stretched affinely
    to l = 8.5, bs32 to `strain` (15 as the rk4 stage), then Newton; cached in a .npz."""
    from warpsheet.analysis.steady import SteadyProblem, solve_steady

    cache = out / f"{name(n, c)}-asym-start.npz"
    if cache.is_file():
        return np.load(cache)["positions"]
    scene0 = scene_for(n, c).replace(ca=ca)
    problem = SteadyProblem(scene0)
    scene = bs32_scene(scene0, strain)
    x0 = affine_stretched_start(problem.sim.positions(), scene.stretching_axis)
    t0 = time.perf_counter()
    sim = ws.Simulation(scene, cpu_threads=threads, positions=x0)
    sim.advance_to(strain)
    x = sim.positions()
    if not np.isfinite(x).all():
        raise SystemExit(f"asymmetric {name(n, c)}: the stretched start went non-finite by strain {sim.strain:.3g}")
    polished = solve_steady(scene0, guess=x, retry_strain=0, cpu_threads=threads)
    if not polished.converged:
        raise SystemExit(f"asymmetric {name(n, c)}: Newton from the bs32 end did not converge: {polished.message}")
    asym = _asymmetry(problem, polished.positions)
    log(
        f"asymmetric {name(n, c)}: start at Ca {ca}: l_s = {polished.half_length:.6f}, asymmetry {asym}, "
        f"{sim.steps} bs32 steps + Newton in {time.perf_counter() - t0:.0f} s"
    )
    np.savez(
        cache,
        positions=polished.positions,
        half_length=polished.half_length,
        ca=ca,
        asymmetry=json.dumps(asym),
        seconds=time.perf_counter() - t0,
    )
    return polished.positions


def stage_asymmetric(
    out: Path,
    n: int,
    c: float,
    threads: int,
    differences: str,
    legs=("down", "up"),
    stability: bool = True,
    start_strain: float = 15.0,
) -> None:
    """Continue the asymmetric stretched branch both ways from ASYM_CA, one leg at a time
    (each leg's result is written as soon as it ends, so a stopped stage resumes at the next);
    without `stability`, folds only (no spectra: the fine meshes of the mesh trend)."""
    if c not in ASYM_CA:
        log(f"asymmetric {name(n, c)}: no start Ca known for c = {c:g}, skipped")
        return
    path = out / f"{name(n, c)}-asym.json"
    result = json.loads(path.read_text()) if path.is_file() else {"n": n, "c": c, "start_ca": ASYM_CA[c], "legs": {}}
    x_start = _asymmetric_start(out, n, c, ASYM_CA[c], threads, start_strain)
    scene = scene_for(n, c)
    for leg, stop, max_points in ASYM_LEGS:
        if leg not in legs:
            continue
        if leg in result["legs"]:
            log(f"asymmetric {name(n, c)} {leg}: done before, skipped")
            continue
        t0, load0 = time.perf_counter(), os.getloadavg()
        branch, problem = trace_sheet(
            scene,
            "ca",
            ASYM_CA[c],
            stop,
            guess=x_start,
            ds=0.02,
            ds_max=DS_MAX,
            max_points=max_points,
            cpu_threads=threads,
            stability_stride=STRIDE,
            stability=stability,
            branch_points=stability,
            corrector_iter=ASYM_CORRECTOR_ITER,
            progress=False,
            log=lambda m: log(f"[{leg}] {m}"),
            log_points=True,
            jacobian_differences=differences,
        )
        save_branch(out / f"{name(n, c)}-asym-{leg}.h5", branch, problem=problem, scene=scene, overwrite=True)
        result["legs"][leg] = {
            **summary(branch),
            "stop": stop,
            "max_points": max_points,
            "wall_time_s": time.perf_counter() - t0,
            "load_before": load0,
            "load_after": os.getloadavg(),
            "unknowns": problem.n_unknowns,
            "spectra": stability,
            "corrector_iter": ASYM_CORRECTOR_ITER,
        }
        result.update(
            cpu=cpu_name(),
            threads=threads,
            warp=__import__("warp").__version__,
            jacobian_differences=differences,
            ds_max=DS_MAX,
            stability_stride=STRIDE,
        )
        path.write_text(json.dumps(result, indent=1))
        log(
            f"asymmetric {name(n, c)} {leg}: {len(branch.params)} points, folds "
            f"{[(round(f.param, 7), f.error) for f in branch.folds]}, {result['legs'][leg]['wall_time_s']:.0f} s"
        )


CARRY_FROM = (20, "switched/1", 0.36)  # (mesh, branch group, Ca): the n = 20 c = 1e-5 half-turn branch


def stage_carried(
    out: Path, n: int, c: float, threads: int, relax_strain: float = 5.0, corrector_iter: int = ASYM_CORRECTOR_ITER
) -> None:
    """The n = 20 half-turn stretched branch on another mesh, whose own stretched start lands on
    the z-kept branch instead: the n = 20 state at Ca 0.36 carried to this mesh's disc
    (mesh_transfer.carry_shape: a thin-plate spline of the displacement), relaxed by `relax_strain`
    of time-stepping (n = 28: 30, as for its asymmetric start), Newton there, and the
    leg traced down through its fold, folds only (no spectra): NAME-carried.json, -carried-down.h5."""
    import h5py

    from warpsheet.analysis.steady import SteadyProblem, solve_steady
    from warpsheet.core.mesh import disc
    from warpsheet.core.mesh_transfer import carry_shape

    source_n, group, ca = CARRY_FROM
    source = out / f"{name(source_n, c)}.h5"
    path = out / f"{name(n, c)}-carried.json"
    if path.is_file() or not source.is_file():
        log(f"carried {name(n, c)}: {'done before' if path.is_file() else f'no {source.name}'}, skipped")
        return
    t0, load0 = time.perf_counter(), os.getloadavg()
    with h5py.File(source) as f:
        params, states = f[f"{group}/param"][:], f[f"{group}/positions"][:]
        origin, kept = str(f[group].attrs.get("origin", "")), str(f[group].attrs.get("symmetries", ""))
    scene_src = scene_for(source_n, c).replace(ca=ca)
    k = int(np.argmin(np.abs(params - ca)))
    at_ca = solve_steady(scene_src, guess=states[k], retry_strain=0, cpu_threads=threads)
    scene = scene_for(n, c)
    cache = out / f"{name(n, c)}-carried-start.npz"
    if cache.is_file():
        start_x, start_l, message = (np.load(cache)[key] for key in ("positions", "half_length", "message"))
        start_l, message = float(start_l), str(message)
    else:
        x = carry_shape(disc(source_n).vertices, at_ca.positions, disc(n).vertices)
        x[:, 1] = 0.0  # a stiff sheet stays in its plane
        # The carried shape has mesh-scale force noise that Newton alone does not get past (n = 14:
        # stalled at max |r| 0.7): relax it by time-stepping first (the branch is stable).
        sim = ws.Simulation(
            bs32_scene(scene.replace(ca=ca), relax_strain), cpu_threads=threads, positions=x - x.mean(axis=0)
        )
        sim.advance_to(relax_strain)
        start = solve_steady(scene.replace(ca=ca), guess=sim.positions(), retry_strain=0, cpu_threads=threads)
        if not start.converged:
            raise SystemExit(f"carried {name(n, c)}: Newton from the carried state did not converge: {start.message}")
        start_x, start_l, message = start.positions, start.half_length, start.message
        np.savez(cache, positions=start_x, half_length=start_l, message=message)
    problem = SteadyProblem(scene.replace(ca=ca))
    asym = _asymmetry_all(problem, start_x)
    log(
        f"carried {name(n, c)}: {origin} (keeps {kept}) carried from n = {source_n} at Ca {ca}: l_s "
        f"{start_l:.6f} (n = {source_n}: {at_ca.half_length:.6f}), asymmetry {asym}, "
        f"{time.perf_counter() - t0:.0f} s"
    )
    leg, stop, max_points = ASYM_LEGS[0]
    branch, problem = trace_sheet(
        scene,
        "ca",
        ca,
        stop,
        guess=start_x,
        ds=0.02,
        ds_max=DS_MAX,
        max_points=max_points,
        cpu_threads=threads,
        stability=False,
        branch_points=False,
        corrector_iter=corrector_iter,
        progress=False,
        log=lambda m: log(f"[carried {leg}] {m}"),
        log_points=True,
    )
    save_branch(out / f"{name(n, c)}-carried-{leg}.h5", branch, problem=problem, scene=scene, overwrite=True)
    result = {
        "n": n,
        "c": c,
        "from": {"n": source_n, "group": group, "origin": origin, "kept": kept, "ca": ca, "l_s": at_ca.half_length},
        "relax_strain": relax_strain,
        "start": {"l_s": start_l, "asymmetry": asym, "newton": message},
        "corrector_iter": corrector_iter,
        "legs": {leg: {**summary(branch), "stop": stop, "max_points": max_points, "spectra": False}},
        "wall_time_s": time.perf_counter() - t0,
        "load_before": load0,
        "load_after": os.getloadavg(),
        "cpu": cpu_name(),
        "threads": threads,
        "warp": __import__("warp").__version__,
    }
    path.write_text(json.dumps(result, indent=1))
    log(
        f"carried {name(n, c)} {leg}: {len(branch.params)} points, folds "
        f"{[(round(f.param, 7), f.error, round(f.measure, 4)) for f in branch.folds]}, {result['wall_time_s']:.0f} s"
    )


CONFIRM_CA = {1e-5: 0.36, 5e-5: 0.41}  # inside the stable stretch of every stable switched branch (n = 20)
CONFIRM_STRAIN = 15.0


def _asymmetry_all(problem, x: np.ndarray) -> dict:
    """_asymmetry plus the half-turn about the normal, (x, z) -> (-x, -z): the product of the mirrors."""
    out = _asymmetry(problem, x)
    xc = (x - x.mean(axis=0))[:, problem.free]
    (_, p1, s1), (_, p2, s2) = problem._mirror_maps[:2]
    turned = (xc[p1] * s1[problem.free])[p2] * s2[problem.free]
    out["half-turn"] = float(np.abs(turned - xc).max())
    return out


def stage_confirm(out: Path, n: int, c: float, threads: int) -> None:
    """Time-stepping check of each stable switched branch: its steady state at CONFIRM_CA (Newton
    from the nearest traced point), perturbed by 1e-4 in every free coordinate (which breaks every
    symmetry, the kept one too), bs32 for CONFIRM_STRAIN with no symmetry imposed, then Newton
    from the end. A stable state comes back to itself: NAME-confirm.json."""
    import h5py

    from warpsheet.analysis.steady import SteadyProblem, solve_steady

    branch_file = out / f"{name(n, c)}.h5"
    if c not in CONFIRM_CA or not branch_file.is_file():
        log(f"confirm {name(n, c)}: no branch file or no Ca for c = {c:g}, skipped")
        return
    ca = CONFIRM_CA[c]
    path = out / f"{name(n, c)}-confirm.json"
    rows = json.loads(path.read_text()) if path.is_file() else []
    done = {r["group"] for r in rows}
    scene0 = scene_for(n, c).replace(ca=ca)
    problem = SteadyProblem(scene0)
    with h5py.File(branch_file) as f:
        groups = [f"switched/{k}" for k in sorted(f.get("switched", {}), key=int)]
        for g in groups:
            if g in done:
                continue
            params, nu = f[f"{g}/param"][:], _fill_stability(f[f"{g}/n_unstable"][:])
            near = np.where(nu == 0)[0]
            if not len(near) or not (params[near].min() <= ca <= params[near].max()):
                log(f"confirm {name(n, c)} {g}: no stable stretch through Ca {ca}, skipped")
                continue
            k = int(near[np.argmin(np.abs(params[near] - ca))])
            origin, kept = str(f[g].attrs.get("origin", "")), str(f[g].attrs.get("symmetries", ""))
            t0 = time.perf_counter()
            state = solve_steady(scene0, guess=f[f"{g}/positions"][k], retry_strain=0, cpu_threads=threads)
            if not state.converged:
                log(f"confirm {name(n, c)} {g}: Newton at Ca {ca} from point {k} failed: {state.message}")
                continue
            x_branch = state.positions - state.positions.mean(axis=0)
            x0 = x_branch.copy()
            x0[:, problem.free] += 1e-4 * np.random.default_rng(5).standard_normal((len(x0), len(problem.free)))
            scene = bs32_scene(scene0, CONFIRM_STRAIN)
            sim = ws.Simulation(scene, cpu_threads=threads, positions=x0)

            def away(x):
                """Largest distance from the branch state over the free components (a stiff sheet
                stays in its plane: y is not a degree of freedom)."""
                return float(np.abs((x - x.mean(axis=0) - x_branch)[:, problem.free]).max())

            traj = [[0.0, float(half_length(x0, scene.stretching_axis)), away(x0), _asymmetry_all(problem, x0)]]
            while sim.strain < CONFIRM_STRAIN - 1e-9:
                sim.advance_to(min(sim.strain + 1.0, CONFIRM_STRAIN))
                x = sim.positions()
                if not np.isfinite(x).all():
                    raise SystemExit(f"confirm {name(n, c)} {g}: not finite at strain {sim.strain:.3g}")
                traj.append(
                    [sim.strain, float(half_length(x, scene.stretching_axis)), away(x), _asymmetry_all(problem, x)]
                )
            end = solve_steady(scene0, guess=x, retry_strain=0, cpu_threads=threads)
            end_away = away(end.positions)
            row = {
                "group": g,
                "origin": origin,
                "kept": kept,
                "ca": ca,
                "from_point": k,
                "branch_state": {"l": state.half_length, "asymmetry": _asymmetry_all(problem, state.positions)},
                "perturbation": 1e-4,
                "strain": sim.strain,
                "steps": sim.steps,
                "end": {"l": traj[-1][1], "distance_to_branch_state": traj[-1][2], "asymmetry": traj[-1][3]},
                "newton_from_end": {
                    "converged": end.converged,
                    "l": end.half_length,
                    "message": end.message,
                    "distance_to_branch_state": end_away,
                    "asymmetry": _asymmetry_all(problem, end.positions),
                },
                "trajectory": traj,
                "wall_time_s": time.perf_counter() - t0,
                "load": os.getloadavg(),
                "cpu": cpu_name(),
                "warp": __import__("warp").__version__,
            }
            rows.append(row)
            path.write_text(json.dumps(rows, indent=1))
            log(
                f"confirm {name(n, c)} {g} ({origin}, keeps {kept}): branch l_s {state.half_length:.6f}; "
                f"after {sim.strain:g} strain from 1e-4 off it: {traj[-1][2]:.2e} away, Newton l_s "
                f"{end.half_length:.6f} ({end_away:.1e} from the branch state), {row['wall_time_s']:.0f} s"
            )


ASYM_SPECTRA_OFFSETS = (-2, 0, 1, 3)  # points around the fold (index k: the last point before it), plus the start


def stage_asym_spectra(out: Path, n: int, c: float, threads: int, differences: str) -> None:
    """Spectra at a few points of an asymmetric leg traced without them (the fine meshes): the
    start and the points either side of each fold, each Newton-polished in the leg's symmetry
    chart first. Added to NAME-asym.json under legs.down.spectra_at."""
    import h5py

    from warpsheet.analysis.continuation import DEFAULT_TOL, make_tracer
    from warpsheet.analysis.steady import SteadyProblem

    path = out / f"{name(n, c)}-asym.json"
    leg_file = out / f"{name(n, c)}-asym-down.h5"
    if not (path.is_file() and leg_file.is_file()):
        log(f"asym spectra {name(n, c)}: no down leg, skipped")
        return
    result = json.loads(path.read_text())
    leg = result["legs"]["down"]
    done = {round(r["ca"], 12) for r in leg.get("spectra_at", [])}
    with h5py.File(leg_file) as f:
        params, measures, positions = f["branch/param"][:], f["branch/half_length"][:], f["branch/positions"][:]
        fold_index = f["branch/folds/index"][:]
        kept = [k for k in str(f["branch"].attrs["symmetries"]).split(",") if k]
    picks = sorted(
        {0} | {int(k) + d for k in fold_index for d in ASYM_SPECTRA_OFFSETS if 0 <= int(k) + d < len(params)}
    )
    x_start = np.load(out / f"{name(n, c)}-asym-start.npz")["positions"]
    scene = scene_for(n, c).replace(ca=float(params[0]))
    problem = SteadyProblem(scene, cpu_threads=threads)
    problem.jacobian_differences = differences
    problem.set_reference(x_start - x_start.mean(axis=0))  # as trace_sheet did for the leg
    tracer = make_tracer(problem, "ca", float(params[0]), ASYM_LEGS[0][1], DEFAULT_TOL[scene.precision], {})
    tracer.use_chart(kept)
    rows = leg.setdefault("spectra_at", [])
    for k in picks:
        if round(float(params[k]), 12) in done:
            continue
        t0 = time.perf_counter()
        x = positions[k] - positions[k].mean(axis=0)
        point = tracer.solve_at(problem.pack(x), float(params[k]))
        if point is None:
            log(f"asym spectra {name(n, c)}: Newton failed at point {k} (Ca {params[k]:.7f}), skipped")
            continue
        spectrum = tracer.spectrum(point)
        row = {
            "index": k,
            "ca": float(params[k]),
            "l": float(measures[k]),
            "side": "start" if k == 0 else ("before the fold" if k <= int(fold_index[0]) else "after the fold"),
            "leading_by_sector": {lab: [float(v.real) for v in lam[:3]] for lab, lam in spectrum.items()},
            "unstable_by_sector": {lab: int(np.sum(lam.real > 0)) for lab, lam in spectrum.items()},
            "seconds": time.perf_counter() - t0,
            "load": os.getloadavg(),
        }
        rows.append(row)
        path.write_text(json.dumps(result, indent=1))
        log(
            f"asym spectra {name(n, c)}: point {k}, Ca {row['ca']:.7f}, l {row['l']:.4f}: "
            f"unstable {row['unstable_by_sector']}, leading {row['leading_by_sector']} ({row['seconds']:.0f} s)"
        )


def stage_asym_figure(out: Path, figures: Path, n: int, c: float) -> None:
    """l_s and the fore-aft asymmetry along the asymmetric stage's legs, with the rk4 stage's
    end states: figures/branch_points-NAME-asym.png."""
    import h5py
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from warpsheet.analysis.steady import SteadyProblem

    info_path = out / f"{name(n, c)}-asym.json"
    if not info_path.is_file():
        log(f"asym figure {name(n, c)}: no result, skipped")
        return
    info = json.loads(info_path.read_text())
    problem = SteadyProblem(scene_for(n, c))
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11.5, 4.6))
    colours = {"down": "tab:blue", "up": "tab:green"}
    for leg in info["legs"]:
        with h5py.File(out / f"{name(n, c)}-asym-{leg}.h5") as f:
            ca, ls = f["branch/param"][:], f["branch/half_length"][:]
            nu = f["branch/n_unstable"][:]
            asym = np.array([_asymmetry(problem, x)["mirror x"] for x in f["branch/positions"][:]])
        styles = _stability_styles(nu)
        for j, (k0, k1, style) in enumerate(style_runs(styles)):
            kw = {"label": f"{leg} from Ca {info['start_ca']}"} if j == 0 else {}
            ax.plot(ca[k0 : k1 + 1], ls[k0 : k1 + 1], style, color=colours.get(leg, "k"), lw=1.8, **kw)
            ax2.plot(ca[k0 : k1 + 1], asym[k0 : k1 + 1], style, color=colours.get(leg, "k"), lw=1.8)
        for fold in info["legs"][leg]["folds"]:
            ax.plot([fold["ca"]], [fold["l"]], "kx", ms=9)
            ax.annotate(
                f"fold {fold['ca']:.7f}",
                (fold["ca"], fold["l"]),
                textcoords="offset points",
                xytext=(6, -4),
                fontsize=7,
            )
    rk4_path = out / f"{name(n, c)}-rk4.json"
    ends = [
        r["newton_from_end"] | {"ca": r["ca"]}
        for r in (json.loads(rk4_path.read_text()) if rk4_path.is_file() else [])
        if r.get("newton_from_end", {}).get("converged")
    ]
    for e in ends:
        ax.plot([e["ca"]], [e["l"]], "o", mfc="none", ms=7, color="tab:red")
        ax2.plot([e["ca"]], [e["asymmetry"]["mirror x"]], "o", mfc="none", ms=7, color="tab:red")
    if ends:
        ax.plot([], [], "o", mfc="none", color="tab:red", label="time-stepping end states (Newton-polished)")
    ax.plot([], [], "k-", label="stable")
    ax.plot([], [], "k--", label="unstable")
    ax.plot([], [], "k:", label="spectrum not computed")
    ax.set_xlabel("Ca")
    ax.set_ylabel("steady half-length $l_s / a$")
    ax2.set_xlabel("Ca")
    ax2.set_ylabel("fore-aft asymmetry (a)")
    ax.legend(fontsize=7)
    for a_ in (ax, ax2):
        a_.grid(alpha=0.3)
    start = np.load(out / f"{name(n, c)}-asym-start.npz")["positions"]
    kept = [k for k, v in _asymmetry_all(problem, start).items() if v < 1e-6]
    fig.suptitle(
        f"stiff sheet, c = {c:g}, n = {n}: the mirror-asymmetric stretched branch "
        f"(keeps {', '.join(kept) or 'no symmetry'}); "
        f"CPU {info.get('cpu', '')}, Warp {info.get('warp', '')}",
        fontsize=9,
    )
    fig.tight_layout()
    figures.mkdir(parents=True, exist_ok=True)
    target = figures / f"branch_points-{name(n, c)}-asym.png"
    fig.savefig(target, dpi=130)
    plt.close(fig)
    log(f"asym figure: wrote {target}")


def _fill_stability(n_unstable: np.ndarray) -> np.ndarray:
    """Unstable counts at every point: a point without a spectrum takes the count of the computed
    points on both sides where they agree (the step control brackets every change by bisection),
    and stays -1 (unknown) where they differ or one side has none."""
    nu = np.asarray(n_unstable, dtype=int).copy()
    known = np.where(nu >= 0)[0]
    for k in np.where(nu < 0)[0]:
        before, after = known[known < k], known[known > k]
        if len(before) and len(after) and nu[before[-1]] == nu[after[0]]:
            nu[k] = nu[before[-1]]
    return nu


def _stability_styles(n_unstable) -> list[str]:
    """Line style of each segment k -> k+1: solid if both ends are stable, dashed if both are
    unstable, dotted otherwise (a change of stability, or a point without a spectrum)."""
    nu = n_unstable
    return [
        "-" if nu[k] == 0 and nu[k + 1] == 0 else ("--" if min(nu[k], nu[k + 1]) > 0 else ":")
        for k in range(len(nu) - 1)
    ]


VISCOSITY_CA = (0.30, 0.32, 0.34, 0.35, 0.36, 0.37, 0.38, 0.39, 0.40, 0.42)


def _stable_viscosity_rows(curves: list[dict]) -> list[dict]:
    """l_s and [eta]_E at VISCOSITY_CA and at both ends of every stable stretch (maximal run of
    points with no unstable mode), interpolated linearly in Ca within the stretch."""
    rows = []
    for cv in curves:
        ca, l, eta, nu = (np.asarray(cv[k], dtype=float) for k in ("ca", "l", "viscosity", "n_unstable"))
        stable = nu == 0
        k = 0
        while k < len(ca):
            if not stable[k]:
                k += 1
                continue
            j = k
            while j + 1 < len(ca) and stable[j + 1]:
                j += 1
            if j > k:
                order = np.argsort(ca[k : j + 1])
                x, yl, ye = ca[k : j + 1][order], l[k : j + 1][order], eta[k : j + 1][order]
                at = sorted({float(x[0]), float(x[-1])} | {v for v in VISCOSITY_CA if x[0] <= v <= x[-1]})
                rows += [
                    {
                        "curve": cv["label"],
                        "ca": v,
                        "l": float(np.interp(v, x, yl)),
                        "viscosity": float(np.interp(v, x, ye)),
                        "end": v in (float(x[0]), float(x[-1])),
                    }
                    for v in at
                ]
            k = j + 1
    return rows


def stage_viscosity(out: Path, figures: Path, n: int, c: float) -> None:
    """The intrinsic extensional viscosity [eta]_E (warpsheet.analysis.viscosity) at every steady
    state of the traced branches (NAME.h5: symmetric and switched) and of the asymmetric stage's
    legs: NAME-viscosity.json and figures/branch_points-NAME-viscosity.png. The stable
    segments on both sides of the bistable range show the hysteresis of a suspension's viscosity."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from warpsheet.analysis.steady import SteadyProblem
    from warpsheet.analysis.viscosity import intrinsic_viscosity

    sources = [(out / f"{name(n, c)}.h5", "traced")] + [
        (out / f"{name(n, c)}-asym-{leg}.h5", f"asymmetric {leg}") for leg in ("down", "up")
    ]
    sources = [(path, label) for path, label in sources if path.is_file()]
    if not sources:
        log(f"viscosity {name(n, c)}: no branch file, skipped")
        return
    import h5py

    scene = scene_for(n, c)
    problem = SteadyProblem(scene)
    t0 = time.perf_counter()
    curves = []
    for path, label in sources:
        with h5py.File(path) as f:
            groups = ["branch"] + [f"switched/{k}" for k in sorted(f.get("switched", {}), key=int)]
            for g in groups:
                ca, ls = f[f"{g}/param"][:], f[f"{g}/half_length"][:]
                nu = _fill_stability(f[f"{g}/n_unstable"][:])
                eta = [
                    float(intrinsic_viscosity(problem.dipole(x), scene.velocity_gradient, float(p)))
                    for x, p in zip(f[f"{g}/positions"][:], ca)
                ]
                origin = str(f[g].attrs.get("origin", ""))
                curves.append(
                    {
                        "source": path.name,
                        "group": g,
                        "label": label if g == "branch" else origin,
                        "symmetries": str(f[g].attrs.get("symmetries", "")),
                        "ca": ca.tolist(),
                        "l": ls.tolist(),
                        "viscosity": eta,
                        "n_unstable": nu.tolist(),
                    }
                )
    result = {
        "n": n,
        "c": c,
        "cpu": cpu_name(),
        "warp": __import__("warp").__version__,
        "wall_time_s": time.perf_counter() - t0,
        "definition": "[eta]_E = S:E / (2 eta a^3 E:E), S the stresslet (warpsheet.analysis.viscosity)",
        "curves": curves,
    }
    result["stable_table"] = _stable_viscosity_rows(curves)
    (out / f"{name(n, c)}-viscosity.json").write_text(json.dumps(result, indent=1))

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11.5, 5.8))
    colours = ["tab:blue", "tab:green", "tab:purple", "tab:brown", "tab:olive", "tab:cyan", "tab:orange"]
    for i, cv in enumerate(curves):
        ca, eta, ls, nu = (np.asarray(cv[k]) for k in ("ca", "viscosity", "l", "n_unstable"))
        colour = colours[i % len(colours)]
        styles = _stability_styles(nu)
        for j, (k0, k1, style) in enumerate(style_runs(styles)):
            kw = {"label": f"{cv['label']} (keeps {cv['symmetries'] or 'no mirror'})"} if j == 0 else {}
            ax.plot(ca[k0 : k1 + 1], eta[k0 : k1 + 1], style, color=colour, lw=1.8, **kw)
            ax2.plot(ls[k0 : k1 + 1], eta[k0 : k1 + 1], style, color=colour, lw=1.8)
    from warpsheet.analysis.viscosity import RIGID_DISC_IN_PLANE

    for a_ in (ax, ax2):
        a_.axhline(RIGID_DISC_IN_PLANE, color="0.5", lw=0.8)
        a_.set_yscale("log")
        a_.set_ylabel(r"intrinsic extensional viscosity $[\eta]_E$")
        a_.grid(alpha=0.3, which="both")
    ax2.text(ax2.get_xlim()[0], RIGID_DISC_IN_PLANE * 1.08, " rigid disc 28/9", fontsize=7, color="0.4")
    ax.plot([], [], "k-", label="stable")
    ax.plot([], [], "k--", label="unstable")
    ax.plot([], [], "k:", label="stability not known")
    ax.set_xlabel("Ca")
    ax2.set_xlabel("steady half-length $l_s / a$")
    handles, labels = ax.get_legend_handles_labels()  # below the panels: the S-curve fills every corner
    fig.legend(handles, labels, fontsize=7, loc="lower center", ncol=2, frameon=False)
    fig.suptitle(
        f"stiff sheet, c = {c:g}, n = {n}: viscosity along every steady branch; "
        f"CPU {result['cpu']}, Warp {result['warp']}",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0.035 * ((len(labels) + 1) // 2) + 0.02, 1, 1))
    figures.mkdir(parents=True, exist_ok=True)
    target = figures / f"branch_points-{name(n, c)}-viscosity.png"
    fig.savefig(target, dpi=130)
    plt.close(fig)
    log(
        f"viscosity {name(n, c)}: {sum(len(cv['ca']) for cv in curves)} states in {result['wall_time_s']:.0f} s; "
        f"wrote {target}"
    )


def stage_upper(out: Path, n: int, c: float, threads: int) -> None:
    """The upper fold (where the compact branch ends) from rest, without spectra."""
    path = out / f"{name(n, c)}-upper.json"
    if path.is_file():
        log(f"upper {name(n, c)}: done before, skipped")
        return
    t0, load0 = time.perf_counter(), os.getloadavg()
    branch, problem = trace_sheet(
        scene_for(n, c),
        "ca",
        *CA_RANGE,
        ds=0.02,
        ds_max=DS_MAX,
        max_points=UPPER_POINTS,
        cpu_threads=threads,
        stability=False,
        branch_points=False,
        progress=False,
        log=log,
    )
    maxes = [f for f in branch.folds if f.kind == "max"]
    if not maxes:
        raise SystemExit(
            f"upper {name(n, c)}: no fold within {UPPER_POINTS} points "
            f"(Ca {branch.params.min():.4f} to {branch.params.max():.4f}); raise UPPER_POINTS"
        )
    fold = min(maxes, key=lambda f: f.measure)
    result = {
        "n": n,
        "c": c,
        "nodes": problem.n_nodes,
        "l_min": float(problem.mesh.l_min),
        "upper_fold": {"ca": fold.param, "error": fold.error, "l": fold.measure},
        "points": len(branch.params),
        "evaluations": branch.evaluations,
        "wall_time_s": time.perf_counter() - t0,
        "load_before": load0,
        "load_after": os.getloadavg(),
        "cpu": cpu_name(),
        "threads": threads,
        "warp": __import__("warp").__version__,
    }
    path.write_text(json.dumps(result, indent=1))
    log(
        f"upper {name(n, c)}: fold {fold.param:.7f} +- {fold.error:.1g} (l {fold.measure:.4f}), "
        f"{result['wall_time_s']:.0f} s"
    )


def stage_trend(out: Path, ns: list[int], cs: list[float], table: Path | None) -> None:
    """Both ends of the bistable range per mesh, and their extrapolation to l_min -> 0."""
    from mesh_trend import fit_cells, richardson  # noqa: E402  (sibling script)

    from warpsheet.core.mesh import disc

    rows = []
    for c in cs:
        for role, suffix in (
            ("upper fold (the compact branch ends)", "upper"),
            ("fold of the asymmetric stretched branch (the stretched state ends)", "asym"),
        ):
            pts = {}
            for n in ns:
                path = out / f"{name(n, c)}-{suffix}.json"
                if not path.is_file():
                    continue
                r = json.loads(path.read_text())
                if suffix == "upper":
                    pts[n] = r["upper_fold"]
                elif r["legs"].get("down", {}).get("folds"):
                    f = r["legs"]["down"]["folds"][0]
                    pts[n] = {"ca": f["ca"], "error": f["error"], "l": f["l"], "keeps": r["legs"]["down"]["symmetries"]}
            if not pts:
                continue
            fit_n = [n for n in sorted(pts) if n >= 8]
            h = np.array([disc(n).l_min for n in fit_n])
            ex = richardson(h, np.array([pts[n]["ca"] for n in fit_n]))
            rows.append({"c": c, "role": role, "discrete": {str(n): pts[n] for n in sorted(pts)}, "extrapolated": ex})
    doc = {"method": "Ca(h) = Ca_0 + A h^p, h = l_min (mesh_trend.richardson), meshes n >= 8", "rows": rows}
    (out / "bistable_trend.json").write_text(json.dumps(doc, indent=1))
    lines = [
        "| c | point | " + " | ".join(f"n = {n}" for n in ns) + " | Ca_0 (l_min -> 0) | order p |",
        "|---|---|" + "---|" * len(ns) + "---|---|",
    ]
    for r in rows:
        cells = [f"{r['discrete'][str(n)]['ca']:.6f}" if str(n) in r["discrete"] else "" for n in ns]
        lines.append(f"| {r['c']:g} | {r['role']} | " + " | ".join(cells + fit_cells(r["extrapolated"])) + " |")
    text = "\n".join(lines) + "\n"
    (table or out / "bistable_trend.md").write_text(text)
    print(text)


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
    lines = [
        "| Ca | start | time-stepping | strain | l at the end | asymmetry x, z at the end | Newton from the end: l_s, "
        "asymmetry x, z | wall time |",
        "|---|---|---|---|---|---|---|---|",
    ]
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
            polished = (
                f"{newton['l']:.6f}, {newton['asymmetry']['mirror x']:.2g}, {newton['asymmetry']['mirror z']:.2g}"
            )
            ax_l.plot([strain[-1]], [newton["l"]], "o", color=colour, mfc="none")
        else:
            polished = f"not converged ({newton.get('message', '')})"
        fa = r["final_asymmetry"]
        lines.append(
            f"| {r['ca']:g} | {r['start']} | {r.get('integrator', 'rk4')} | {r['strain']:.0f} "
            f"| {r['final_l']:.5f} | {fa['mirror x']:.2g}, {fa['mirror z']:.2g} | {polished} "
            f"| {r['wall_time_s']:.0f} s |"
        )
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
        plot_branches(
            target,
            _log_as_branches(parsed),
            title=f"stiff sheet, c = {c:g}, n = {n}: PARTIAL (from the run log {from_log.name}; "
            f"dash-dot: spectrum not computed); CPU {cpu_name()}, Warp {__import__('warp').__version__}",
        )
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
    title = (
        f"stiff sheet, c = {c:g}, n = {n} ({info['nodes']} nodes); continuation + branch switching; "
        f"CPU {info['cpu']}, Warp {info['warp']}, {info['wall_time_s'] / 60:.0f} min"
    )
    top = info["max_half_length"]
    overlays = [
        {
            "param": [r["ca"]],
            "half_length": [r["final_l"]],
            "label": f"time-stepping from the {r['start']} start at Ca {r['ca']:g}"
            + ("" if r["steady"] else " (not steady)"),
            "kind": "run",
        }
        for r in rk4
        if r["final_l"] <= top
    ]
    ran_away = [r for r in rk4 if r["final_l"] > top]
    if ran_away:  # drawn at the top edge, not at their l of 15 to 20
        overlays.append(
            {
                "param": [r["ca"] for r in ran_away],
                "half_length": [top] * len(ran_away),
                "label": f"time-stepping that ran away (l > {top:g}): "
                + ", ".join(f"{r['start']} at {r['ca']:g}" for r in ran_away),
                "kind": "ramp up",
            }
        )
    plot_branches(target, load_branches(path), overlays=overlays, title=title, zoom=ZOOM.get(c))
    log(f"figures: wrote {target}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, nargs="+", default=[20])
    p.add_argument("--c", type=float, nargs="+", default=[1e-5])
    p.add_argument("--stages", default="trace")
    p.add_argument("--out", default="out/branch_points")
    p.add_argument("--figures", default=None, help="folder for the figures (default: --out)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument(
        "--differences",
        default="forward",
        choices=("forward", "central"),
        help="finite differences of the dense stability Jacobian (forward: half the cost)",
    )
    p.add_argument(
        "--trace-corrector-iter",
        type=int,
        default=14,
        help="trace stage: Newton corrector budget per step (14, the library default; the asymmetric "
        f"stage uses {ASYM_CORRECTOR_ITER}: see ASYM_CORRECTOR_ITER)",
    )
    p.add_argument("--rk4-strain", type=float, default=15.0)
    p.add_argument(
        "--rk4-integrator",
        default="rk4",
        choices=("rk4", "bs32", "dopri5"),
        help="rk4 stage: fixed-step RK4 (RK4_DT) or an adaptive pair for every start",
    )
    p.add_argument("--asym-legs", default="down,up", help="asymmetric stage: which legs (down, up)")
    p.add_argument(
        "--rk4-redo-unsettled",
        action="store_true",
        help="rk4 stage: run again (with --rk4-strain, --rk4-integrator) the runs that neither settled nor ran away",
    )
    p.add_argument(
        "--carry-corrector-iter",
        type=int,
        default=ASYM_CORRECTOR_ITER,
        help="carried stage: Newton steps per continuation step (n = 28 needs 15 or more: 30)",
    )
    p.add_argument(
        "--carry-relax-strain",
        type=float,
        default=5.0,
        help="carried stage: strain of time-stepping before Newton (n = 28: 30)",
    )
    p.add_argument(
        "--asym-start-strain",
        type=float,
        default=15.0,
        help="asymmetric stage: bs32 strain from the affine stretch before Newton",
    )
    p.add_argument(
        "--asym-no-stability", action="store_true", help="asymmetric stage: folds only, no spectra (fine meshes)"
    )
    p.add_argument("--table", default=None, help="trend stage: the markdown table to write")
    p.add_argument("--from-log", default=None, help="figures stage: draw a run that did not finish from its log")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stages = args.stages.split(",")
    for n in args.n:
        for c in args.c:
            if "trace" in stages:
                stage_trace(out, n, c, args.threads, args.differences, args.trace_corrector_iter)
            if "rk4" in stages:
                stage_rk4(out, n, c, args.threads, args.rk4_strain, args.rk4_integrator, args.rk4_redo_unsettled)
            if "figures" in stages:
                stage_figures(out, Path(args.figures or out), n, c, Path(args.from_log) if args.from_log else None)
            if "transients" in stages:
                stage_transients(out, Path(args.figures or out), n, c)
            if "upper" in stages:
                stage_upper(out, n, c, args.threads)
            if "viscosity" in stages:
                stage_viscosity(out, Path(args.figures or out), n, c)
            if "carried" in stages:
                stage_carried(out, n, c, args.threads, args.carry_relax_strain, args.carry_corrector_iter)
            if "confirm" in stages:
                stage_confirm(out, n, c, args.threads)
            if "asym-spectra" in stages:
                stage_asym_spectra(out, n, c, args.threads, args.differences)
            if "asym-figure" in stages:
                stage_asym_figure(out, Path(args.figures or out), n, c)
            if "asymmetric" in stages:
                stage_asymmetric(
                    out,
                    n,
                    c,
                    args.threads,
                    args.differences,
                    args.asym_legs.split(","),
                    not args.asym_no_stability,
                    args.asym_start_strain,
                )
    if "trend" in stages:
        stage_trend(out, args.n, args.c, Path(args.table) if args.table else None)
    if "table" in stages:
        from mesh_trend import write_table  # noqa: E402  (sibling script)

        write_table(out, args.n, args.c)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
