"""Numerical stability on stiff and extreme cases.

Part 1, `stability`: the largest stable fixed RK4 step against KB and Ca, found by
bracketing and bisection on real nonlinear runs (unstable = the blow-up guard
fires within a fixed number of steps), next to the linear prediction from the
eigenvalues of the right-hand side's Jacobian at rest, the elastic scale
ca * l_min and the bending scale ca * l_min^3 / KB (strain units), and the step
the automatic rule picks.

Part 3, `guard`: the step-doubling gap the blow-up guard tests, along fixed-step
runs below and above the stability limit (the guard switched off).

Part 2, `cases`: extreme scenes run to a meaningful status with the automatic
step rule (RK4) and with the adaptive dopri5: finished or not, stop reason,
steps, wall time, smallest and largest step, the smallest distance between
non-neighbour nodes (Model.repulsion_stats), the smallest triangle area
relative to its rest area, and the smallest cosine between adjacent triangle
normals (negative would mean a triangle folded over onto its neighbour).

    python benchmarks/extremes.py                 # both parts, about 10 minutes on 2 CPU cores
    python benchmarks/extremes.py --part cases --quick

Writes benchmarks/results/extremes-{stability,cases}.{json,md}; prints the tables.
Single-threaded runs (cpu_threads=1) on the CPU device; wall times on a shared
machine are indicative only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np
import warp as wp

import warpsheet as ws
from warpsheet.core.model import Model

RESULTS = Path(__file__).resolve().parent / "results"
RK4_REAL_BOUNDARY = 2.785  # |R(z)| = 1 on the negative real axis for classical RK4


# -- part 1: largest stable RK4 step --------------------------------------------------


def linear_rk4_limit(scene: ws.Scene, mesh: ws.SheetMesh) -> float:
    """Largest RK4 step (time units) keeping every fast mode of the rest-state Jacobian damped.
    Modes with |lambda| <= 3 (the flow itself has rate 1, one mode grows at it) are left out."""
    model = Model([scene.replace(phi0=0.0)], mesh, "cpu")
    n = mesh.n_nodes
    f = wp.zeros(n, dtype=model.types.vec3)
    v = wp.zeros(n, dtype=model.types.vec3)
    dofs = [0, 2] if scene.stiff else [0, 1, 2]

    def velocity(x):
        model.velocity(wp.array(x, dtype=model.types.vec3), f, v)
        return v.numpy()[:, dofs].ravel().copy()

    x0 = mesh.vertices.copy()
    cols = [(i, c) for i in range(n) for c in dofs]
    jac = np.empty((len(cols), len(cols)))
    eps = 1e-6
    for a, (i, c) in enumerate(cols):
        xp, xm = x0.copy(), x0.copy()
        xp[i, c] += eps
        xm[i, c] -= eps
        jac[:, a] = (velocity(xp) - velocity(xm)) / (2 * eps)
    lam = np.linalg.eigvals(jac)
    lam = lam[np.abs(lam) > 3.0]

    def amplification(h):
        z = h * lam
        return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24).max()

    lo, hi = 0.0, 2 * RK4_REAL_BOUNDARY / np.abs(lam).max()
    while amplification(hi) <= 1.0:
        hi *= 2
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if amplification(mid) <= 1.0 else (lo, mid)
    return lo


def survives(scene: ws.Scene, dt: float, steps: int) -> bool:
    """True if `steps` fixed RK4 steps of dt run without the blow-up guard firing."""
    trial = scene.replace(dt=dt, strain=steps * dt, output_every=steps * dt / 8, steady_tol=0.0, max_half_length=50.0)
    try:
        ws.Simulation(trial, cpu_threads=1).run(progress=False)
    except ws.BlowUp:
        return False
    return True


def largest_stable_step(scene: ws.Scene, guess: float, steps: int, bisections: int) -> tuple[float, float, int]:
    """Bracket [stable, unstable] by factors of 1.25 from `guess`, then bisect geometrically."""
    trials = 1
    if survives(scene, guess, steps):
        lo, hi = guess, guess * 1.25
        while survives(scene, hi, steps):
            lo, hi, trials = hi, hi * 1.25, trials + 1
    else:
        lo, hi = guess / 1.25, guess
        while not survives(scene, lo, steps):
            lo, hi, trials = lo / 1.25, lo, trials + 1
    trials += 1
    for _ in range(bisections):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if survives(scene, mid, steps) else (lo, mid)
        trials += 1
    return lo, hi, trials


def stability_part(quick: bool) -> list[dict]:
    kbs = [1e-5, 1e-3, 1e-1, 1.0] if quick else [1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0]
    cells = [(8, ca, kb) for ca in (0.02, 0.25) for kb in [math.inf, *kbs]]
    if not quick:
        cells += [(12, 0.1, kb) for kb in (math.inf, 1e-2, 1.0)]
    steps, bisections = (200, 3) if quick else (400, 4)
    rows = []
    for n, ca, kb in cells:
        mesh = ws.disc(n)
        l_min = mesh.l_min
        scene = ws.Scene(
            ca=ca, kb=kb, perturb=1e-3, perturb_inplane=1e-3, seed=3, integrator="rk4", mesh=ws.MeshSpec(n=n)
        )
        t0 = time.perf_counter()
        linear = linear_rk4_limit(scene, mesh) * ca  # strain units
        lo, hi, trials = largest_stable_step(scene, linear, steps, bisections)
        row = {
            "n": n,
            "l_min": l_min,
            "ca": ca,
            "kb": kb,
            "linear_limit": linear,
            "stable": lo,
            "unstable": hi,
            "elastic_scale": ca * l_min,
            "bending_scale": (ca * l_min**3 / kb) if math.isfinite(kb) else math.inf,
            "auto": scene.step_size(l_min),
            "trials": trials,
            "steps_per_trial": steps,
            "seconds": time.perf_counter() - t0,
        }
        rows.append(row)
        print(
            f"n={n} ca={ca:g} kb={kb:g}: stable {lo:.3g} < limit < {hi:.3g} strain (linear {linear:.3g}); "
            f"auto {row['auto']:.3g}; {row['seconds']:.0f} s",
            flush=True,
        )
    return rows


def stability_table(rows: list[dict]) -> str:
    lines = [
        "| n | ca | KB | largest stable RK4 dt (strain) | linear prediction | / (ca l_min) | / (ca l_min^3/KB) | auto dt | margin (limit / auto) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        bend = r["stable"] / r["bending_scale"] if math.isfinite(r["bending_scale"]) else math.nan
        lines.append(
            f"| {r['n']} | {r['ca']:g} | {r['kb']:g} | {r['stable']:.3g} to {r['unstable']:.3g} | {r['linear_limit']:.3g} | "
            f"{r['stable'] / r['elastic_scale']:.3g} | {_fmt(bend)} | {r['auto']:.3g} | {r['stable'] / r['auto']:.3g} |"
        )
    return "\n".join(lines)


# -- part 2: extreme cases ------------------------------------------------------------


def adjacent_triangles(triangles: np.ndarray) -> np.ndarray:
    """Pairs (a, b) of triangles sharing an edge."""
    owner = {}
    pairs = []
    for t, tri in enumerate(triangles):
        for a in range(3):
            edge = tuple(sorted((int(tri[a]), int(tri[(a + 1) % 3]))))
            if edge in owner:
                pairs.append((owner[edge], t))
            else:
                owner[edge] = t
    return np.array(pairs, dtype=np.int64)


class Watch:
    """Observer: per saved frame, the closest non-neighbour pair, the smallest area ratio,
    the smallest cosine between adjacent triangle normals (-1: two triangles folded flat
    onto each other at their shared edge, a crease) and the number of inverted triangles
    (a triangle whose normal points against every one of its neighbours': it went through
    zero area and came out flipped)."""

    def __init__(self, sim: ws.Simulation, radius: float = 0.2):
        self.sim, self.radius = sim, radius
        self.min_pair = math.inf
        self.min_area_ratio = math.inf
        self.min_hinge_cos = math.inf
        self.max_inverted = 0
        self.frames = 0
        mesh = sim.mesh
        self.area0 = mesh.reference_frames[1]
        self.pairs = adjacent_triangles(mesh.triangles)
        self.neighbours = np.bincount(self.pairs.ravel(), minlength=mesh.n_triangles)

    def append(self, obs):
        x = obs["positions"]
        self.frames += 1
        if not np.all(np.isfinite(x)):
            return
        m = self.sim.model
        t = self.sim.mesh.triangles
        normal = np.cross(x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]])
        area = 0.5 * np.linalg.norm(normal, axis=1)
        if self.frames > 1:  # the rest state (ratio 1) says nothing
            self.min_area_ratio = min(self.min_area_ratio, float((area / self.area0).min()))
        unit = normal / np.maximum(2 * area, 1e-300)[:, None]
        cos = np.einsum("ij,ij->i", unit[self.pairs[:, 0]], unit[self.pairs[:, 1]])
        self.min_hinge_cos = min(self.min_hinge_cos, float(cos.min()))
        against = np.bincount(self.pairs[cos < 0].ravel(), minlength=len(t))
        inverted = int(np.sum((self.neighbours >= 2) & (against == self.neighbours)))
        self.max_inverted = max(self.max_inverted, inverted)
        if m.term("repulsion") is not None:
            _, nearest = m.repulsion_stats(wp.array(x, dtype=m.types.vec3, device=m.device), radius=self.radius)
            self.min_pair = min(self.min_pair, float(nearest.min()))

    def finish(self, *args, **kwargs):
        pass


CASES = [
    # name, scene fields, what it probes
    ("neo-Hookean past critical Ca", dict(ca=0.5, kb=math.inf, c=0.0, strain=40.0), "stretches without bound"),
    ("very flexible, KB = 1e-5", dict(ca=0.25, kb=1e-5, strain=15.0, steady_tol=0.0), "folds; repulsion acts"),
    ("strong hardening, c = 1e-3", dict(ca=0.5, kb=math.inf, c=1e-3, strain=20.0), "stretched, bounded"),
    ("tiny Ca = 0.005", dict(ca=0.005, kb=math.inf, strain=3.0), "tiny elastic step"),
    ("large Ca = 1, c = 1e-5", dict(ca=1.0, kb=math.inf, c=1e-5, strain=40.0), "very stretched triangles"),
    (
        "large Ca = 1, c = 1e-5, length limit 40",
        dict(ca=1.0, kb=math.inf, c=1e-5, strain=40.0, max_half_length=40.0),
        "does hardening stop it?",
    ),
    ("float32, KB = 1e-5", dict(ca=0.25, kb=1e-5, strain=15.0, steady_tol=0.0, precision="float32"), "round-off"),
    ("stiff bending, KB = 1", dict(ca=0.25, kb=1.0, strain=0.5, steady_tol=0.0), "bending step limit"),
]


def run_case(fields: dict, integrator: str, n: int) -> dict:
    scene = ws.Scene(mesh=ws.MeshSpec(n=n), integrator=integrator, rtol=1e-6, seed=1, **fields)
    sim = ws.Simulation(scene, cpu_threads=1)
    watch = Watch(sim)
    t0, c0 = time.perf_counter(), time.process_time()
    row = {"integrator": integrator, "n": n, "auto_dt": sim.dt}
    try:
        result = sim.run(progress=False, observers=[watch])
        row.update(finished=True, stop=result.stop_reason, strain=result.strain, half_length=result.half_length)
    except ws.BlowUp as exc:
        row.update(finished=False, stop=f"blowup: {exc.cause}", strain=exc.strain, half_length=math.nan)
    row.update(
        steps=sim.steps,
        wall=time.perf_counter() - t0,
        cpu=time.process_time() - c0,
        step_min=sim.step_min,
        step_max=sim.step_max,
        max_inverted=watch.max_inverted,
        rejected=getattr(sim.integrator, "rejected", 0),
        min_pair=watch.min_pair,
        min_area_ratio=watch.min_area_ratio,
        min_hinge_cos=watch.min_hinge_cos if math.isfinite(watch.min_hinge_cos) else math.nan,
        repulsion=sim.model.term("repulsion") is not None,
    )
    return row


def cases_part(quick: bool) -> list[dict]:
    rows = []
    n = 6 if quick else 8
    for name, fields, probe in CASES:
        if quick:
            fields = {**fields, "strain": min(fields["strain"], 2.0 if fields.get("kb") != 1.0 else 0.1)}
        for integrator in ("rk4", "dopri5"):
            row = run_case(fields, integrator, n)
            row.update(case=name, probe=probe, scene={k: v for k, v in fields.items()})
            rows.append(row)
            print(
                f"{name} [{integrator}]: {row['stop']} at strain {row['strain']:.4g}, {row['steps']} steps, "
                f"{row['wall']:.1f} s, steps {row['step_min']:.3g}..{row['step_max']:.3g}, "
                f"min pair {_fmt(row['min_pair'])}, min A/A0 {row['min_area_ratio']:.3g}, "
                f"min cos {_fmt(row['min_hinge_cos'])}",
                flush=True,
            )
    return rows


def cases_table(rows: list[dict]) -> str:
    lines = [
        "| case | integrator | finished | stop reason | strain reached | l | steps (rejected) | wall s (CPU s) | smallest step | largest step | min pair distance | min A/A0 | min n1.n2 | inverted triangles |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        pair = _fmt(r["min_pair"]) if r["repulsion"] else "n/a (flat)"
        if r["repulsion"] and r["min_pair"] >= 0.2:
            pair = "> 0.2"
        steps = f"{r['steps']}" + (f" ({r['rejected']})" if r["integrator"] != "rk4" else "")
        lines.append(
            f"| {r['case']} | {r['integrator']} | {'yes' if r['finished'] else 'no'} | {r['stop']} | {r['strain']:.4g} | "
            f"{_fmt(r['half_length'])} | {steps} | {r['wall']:.1f} ({r['cpu']:.1f}) | {r['step_min']:.3g} | {r['step_max']:.3g} | "
            f"{pair} | {r['min_area_ratio']:.3g} | {_fmt(r['min_hinge_cos'])} | {r['max_inverted']} |"
        )
    return "\n".join(lines)


# -- part 3: what the step-doubling guard sees ----------------------------------------


def guard_part(quick: bool) -> list[dict]:
    """The step-doubling gap (in l_min) along fixed-step RK4 runs below and above the
    stability limit, every 50 steps, with the guard itself switched off."""
    from warpsheet.core import engine as simulation

    bending = dict(ca=0.02, kb=1.0, perturb=1e-3, perturb_inplane=1e-3, seed=3, integrator="rk4", mesh=ws.MeshSpec(n=8))
    stiff = dict(ca=0.1, kb=math.inf, perturb_inplane=1e-3, seed=3, integrator="rk4", mesh=ws.MeshSpec(n=8))
    bending_limit = 8.5e-6  # measured in part 1 (n = 8, ca = 0.02, KB = 1)
    stiff_limit = linear_rk4_limit(ws.Scene(**stiff), ws.disc(8)) * stiff["ca"]
    runs = [("KB = 1", bending, bending_limit, f) for f in (0.46, 0.94, 1.17, 3.5)]
    runs += [("stiff", stiff, stiff_limit, f) for f in (0.3, 0.6, 1.05)]
    rows = []
    saved = simulation.UNRESOLVED_STEP_GAP
    simulation.UNRESOLVED_STEP_GAP = math.inf
    try:
        for name, fields, limit, factor in runs[:3] if quick else runs:
            sim = ws.Simulation(ws.Scene(dt=factor * limit, steady_tol=0.0, **fields), cpu_threads=1)
            gaps = []
            for _ in range(8):
                sim.step(50)
                gaps.append(sim.step_doubling_gap())
            rows.append({"case": name, "dt_over_limit": factor, "dt": factor * limit, "gaps": gaps})
            print(f"{name}, dt = {factor:g} x limit: gaps " + " ".join(f"{g:.1e}" for g in gaps), flush=True)
    finally:
        simulation.UNRESOLVED_STEP_GAP = saved
    return rows


def guard_table(rows: list[dict]) -> str:
    lines = ["| case (n = 8) | dt / linear RK4 limit | step-doubling gap / l_min, every 50 steps |", "|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['dt_over_limit']:g} | " + " ".join(f"{g:.1e}" for g in r["gaps"]) + " |")
    return "\n".join(lines)


# -- driver ---------------------------------------------------------------------------


def _fmt(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.4g}"


def _header(command: str) -> str:
    return (
        f"Produced by `{command}` on {platform.processor() or platform.machine()} "
        f"({os.cpu_count()} cores, shared), warp {wp.__version__}, cpu_threads = 1."
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--part", choices=["stability", "cases", "guard", "all"], default="all")
    p.add_argument("--quick", action="store_true", help="fewer cells, coarser mesh, shorter runs (a smoke test)")
    p.add_argument("--outdir", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    wp.init()
    args.outdir.mkdir(parents=True, exist_ok=True)
    command = (
        "python benchmarks/extremes.py"
        + (f" --part {args.part}" if args.part != "all" else "")
        + (" --quick" if args.quick else "")
    )
    parts = ["stability", "cases", "guard"] if args.part == "all" else [args.part]
    run_part = {
        "stability": (stability_part, stability_table),
        "cases": (cases_part, cases_table),
        "guard": (guard_part, guard_table),
    }
    for part in parts:
        t0 = time.perf_counter()
        compute, tabulate = run_part[part]
        rows = compute(args.quick)
        table = tabulate(rows)
        text = f"{_header(command)} Total {time.perf_counter() - t0:.0f} s.\n\n{table}\n"
        (args.outdir / f"extremes-{part}.json").write_text(json.dumps(rows, indent=1, default=str))
        (args.outdir / f"extremes-{part}.md").write_text(text)
        print("\n" + text)


if __name__ == "__main__":
    main()
