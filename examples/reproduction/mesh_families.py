"""The stiff sheet's critical capillary numbers on every mesh family, orientation and
resolution, extrapolated to the continuum (docs/reports/meshes.md).

    python examples/reproduction/mesh_families.py trace --out out/meshes/folds.jsonl \
        --meshes diamond:0 diamond:45 hex:0 --n 10 14 20 --c 0 1e-5 [--device cuda:0]
    python examples/reproduction/mesh_families.py torque --out out/meshes/torque.jsonl \
        --meshes diamond:22.5 delaunay:0@1 --n 10 14 20
    python examples/reproduction/mesh_families.py quality --n 10 14 20 28 40
    python examples/reproduction/mesh_families.py report --folds out/meshes/folds.jsonl \
        --torque out/meshes/torque.jsonl --table docs/meshes/critical_ca.md --plot docs/meshes/critical_ca.png

A mesh is FAMILY:ANGLE[@SEED][/spacing][~KAPPA]. `trace` follows the stiff sheet's branch from rest at
Ca = 0.3 up (`warpsheet continue`, frame rotation on, no stability) and records its
folds: for c = 0 the compact branch's end Ca_c; for c = 1e-5 also the stretched
branch's end Ca_s (the lower fold of largest l). `torque` time-steps Ca = 0.3, c = 0
and records the material rotation against strain (the lattice torque). Each case is
one JSON line, appended as it finishes; a case already in the file is skipped, so an
interrupted call resumes. `report` fits Ca(h) = Ca_0 + A h^p per mesh (h = 1/n) and
writes the table and figure.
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

from warpsheet.analysis.continuation import branch_ends
from warpsheet.analysis.convergence import bracket, monotone_limit

CA_START, CA_STOP = 0.3, 0.45
# Where a trace stops along l: past the c = 0 fold (l about 3) and past the c = 1e-5
# stretched branch's end (l about 9 to 10 at n = 20).
MAX_L = {0.0: 4.0, 1e-5: 13.0}
MAX_POINTS = 160
# Newton steps per corrector: a mesh off its mirrors is solved in all unknowns, with a slow
# in-plane mode, and needs more than the default 14 to hold its step length.
CORRECTOR_ITER = 30
TORQUE_STRAINS = (5.0, 10.0, 15.0, 20.0)
# The continuum values that docs/reports/meshes.md concludes from these tables, drawn as bands.
CONTINUUM = {("Ca_c", 0.0): (0.390, 0.003), ("Ca_c", 1e-5): (0.392, 0.003), ("Ca_s", 1e-5): (0.36, 0.04)}


def parse_mesh(text: str) -> dict:
    """FAMILY:ANGLE[@SEED][/spacing][~KAPPA]: /spacing sets kappa on the node spacing
    (kappa_rule); ~KAPPA replaces the scene's kappa_lmin (the regularisation study)."""
    text, _, kappa = text.partition("~")
    text, _, rule = text.partition("/")
    family, _, rest = text.partition(":")
    angle, _, seed = rest.partition("@")
    mesh = {"family": family, "angle": float(angle or 0), "seed": int(seed or 0), "kappa_rule": rule or "l_min"}
    if kappa:
        mesh["kappa_lmin"] = float(kappa)
    return mesh


def mesh_key(m: dict) -> str:
    return (
        f"{m['family']}:{m['angle']:g}"
        + (f"@{m['seed']}" if m["family"] == "delaunay" else "")
        + ("/spacing" if m.get("kappa_rule", "l_min") == "spacing" else "")
        + (f"~{m['kappa_lmin']:g}" if "kappa_lmin" in m else "")
    )


def scene_for(mesh: dict, n: int, c: float, device: str, **extra):
    from warpsheet.core.scene import MeshSpec, Scene

    fields = {
        "ca": CA_START,
        "kb": math.inf,
        "c": c,
        "device": device,
        "strain": 20.0,
        "kappa_rule": mesh.get("kappa_rule", "l_min"),
        **({"kappa_lmin": mesh["kappa_lmin"]} if "kappa_lmin" in mesh else {}),
        **extra,
    }
    return Scene(mesh=MeshSpec(n=n, family=mesh["family"], angle=mesh["angle"], seed=mesh["seed"]), **fields)


def done_keys(path: Path) -> set[str]:
    if not path.exists():
        return set()
    return {json.loads(line)["key"] for line in path.read_text().splitlines() if line.strip()}


def append(path: Path, row: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(row) + "\n")


def machine(device: str) -> str:
    """The GPU's name for a CUDA device, the CPU model otherwise (as run files record it)."""
    from warpsheet.io.provenance import device_name

    return device_name(device)


def deformation(sheet, x: np.ndarray, kappa: float) -> dict:
    """How far a state strains the mesh: the largest principal stretch of each triangle
    (max and median over triangles), and the longest current edge in units of the
    regularisation length 1/kappa (the Stokeslet sum resolves the sheet while this is small)."""
    from warpsheet.core.observables import principal_stretches

    stretch = principal_stretches(sheet.vertices, sheet.triangles, x)[:, 0]
    e = sheet.edges
    edge = np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
    return {
        "max_stretch": float(stretch.max()),
        "median_stretch": float(np.median(stretch)),
        "max_edge_kappa": float(kappa * edge.max()),
    }


def trace_case(
    mesh: dict, n: int, c: float, device: str, tol: float = 1e-9, ca_start: float = CA_START, upper_only: bool = False
) -> dict:
    import warp as wp

    from warpsheet.analysis.continuation import trace_sheet

    scene = scene_for(mesh, n, c, device, ca=ca_start, max_half_length=MAX_L[0.0 if upper_only else c])
    t0 = time.perf_counter()
    started = time.perf_counter()

    def log(message: str) -> None:  # to the worker's log: where a long case spends its time
        print(
            f"[{mesh_key(mesh)} n={n} c={c:g} {time.perf_counter() - started:7.1f} s] {message}",
            file=sys.stderr,
            flush=True,
        )

    branch, problem = trace_sheet(
        scene,
        "ca",
        ca_start,
        CA_STOP,
        frame_rotation=True,
        stability=False,
        log=log,
        branch_points=False,
        progress=False,
        max_points=MAX_POINTS,
        tol=tol,
        corrector_iter=CORRECTOR_ITER,
    )
    wall = time.perf_counter() - t0
    folds = []
    for fold in branch.folds:
        z = branch.states[fold.index]
        folds.append(
            {
                "kind": fold.kind,
                "ca": fold.param,
                "error": fold.error,
                "l": fold.measure,
                "frame_rotation_rate": problem.frame_rotation_rate(z),
                **deformation(problem.mesh, problem.positions(z), problem.model.kappa),
            }
        )
    ca_c, ca_s = branch_ends(folds)
    return {
        "mesh": mesh,
        "n": n,
        "c": c,
        "nodes": problem.n_nodes,
        "quality": problem.mesh.quality,
        "symmetries": branch.symmetries,
        "folds": folds,
        "ca_c": ca_c,
        "ca_s": ca_s,
        "l_start": float(branch.measures[0]),
        "omega_start": problem.frame_rotation_rate(branch.states[0]),
        "stop_reason": branch.stop_reason,
        "points": len(branch.params),
        "evaluations": branch.evaluations,
        "tol": tol,
        "ca_start": ca_start,
        "wall_s": wall,
        "device": machine(device),
        "warp": wp.__version__,
    }


def torque_case(mesh: dict, n: int, device: str) -> dict:
    import warp as wp

    from warpsheet.core.observables import half_length, material_rotation
    from warpsheet.runner import Simulation

    scene = scene_for(mesh, n, 0.0, device, integrator="bs32", rtol=1e-6, steady_tol=0.0, strain=max(TORQUE_STRAINS))
    sim = Simulation(scene)
    t0 = time.perf_counter()
    rows = []
    for strain in TORQUE_STRAINS:
        sim.advance_to(strain)
        x = sim.positions()
        rows.append(
            {
                "strain": strain,
                "rotation_deg": material_rotation(sim.mesh.vertices, x),
                "l": half_length(x, scene.stretching_axis),
            }
        )
    s = np.array([r["strain"] for r in rows])
    a = np.array([r["rotation_deg"] for r in rows])
    rate = float(np.polyfit(s[1:], a[1:], 1)[0])  # after the first 5 strain of start-up
    return {
        "mesh": mesh,
        "n": n,
        "rows": rows,
        "rate_deg_per_strain": rate,
        "wall_s": time.perf_counter() - t0,
        "device": machine(device),
        "warp": wp.__version__,
    }


def run_cases(args, kind: str) -> None:
    out = Path(args.out)
    done = done_keys(out)
    cs = args.c if kind == "trace" else [0.0]
    for n in args.n:
        for mesh in map(parse_mesh, args.meshes):
            for c in cs:
                key = f"{kind} {mesh_key(mesh)} n={n}" + (f" c={c:g}" if kind == "trace" else "")
                key += " upper" if kind == "trace" and args.upper_only and c > 0 else ""
                if key in done or not claimed(args.claims, key):
                    continue
                try:
                    row = (
                        trace_case(mesh, n, c, args.device, args.tol, args.ca_start, args.upper_only)
                        if kind == "trace"
                        else torque_case(mesh, n, args.device)
                    )
                except Exception as exc:  # one failed case is recorded, the others go on
                    row = {"mesh": mesh, "n": n, "c": c, "error": f"{type(exc).__name__}: {exc}"[:500]}
                row["key"] = key
                append(out, row)
                brief = {
                    k: row.get(k)
                    for k in ("ca_c", "ca_s", "omega_start", "rate_deg_per_strain", "wall_s", "error")
                    if row.get(k) is not None
                }
                print(key, json.dumps(brief), flush=True)


def claimed(claims: str | None, key: str) -> bool:
    """Take a case for this process (several processes share one list through --claims DIR)."""
    if not claims:
        return True
    Path(claims).mkdir(parents=True, exist_ok=True)
    try:
        os.close(os.open(Path(claims) / key.replace(" ", "_").replace("/", "%"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        return True
    except FileExistsError:
        return False


def load(path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()] if path else []


def series(folds: list[dict], key: str, quantity: str, c: float) -> dict[int, float]:
    rows = [r for r in folds if mesh_key(r["mesh"]) == key and r["c"] == c]
    out = {r["n"]: branch_ends(r["folds"])[0 if quantity == "Ca_c" else 1] for r in rows}
    return {n: v for n, v in out.items() if v is not None}


def derived(folds: list[dict], quantity: str, c: float) -> dict[str, dict[int, float]]:
    """Orientation average of the diamond disc (0 and 45 deg: cancels the lattice's cos 4 theta
    term), for each regularisation in the rows, and the mean over the unstructured seeds (spacing rule)."""
    out = {}
    kappas = sorted({mesh_key(r["mesh"]).partition("~")[2] for r in folds if r["mesh"]["family"] == "diamond"})
    for k in kappas:
        suffix = f"~{k}" if k else ""
        d0, d45 = series(folds, "diamond:0" + suffix, quantity, c), series(folds, "diamond:45" + suffix, quantity, c)
        name = "diamond, mean of 0 and 45 deg" + (f", kappa l_min = {k}" if k else "")
        out[name] = {n: 0.5 * (d0[n] + d45[n]) for n in d0 if n in d45}
    seeds = [series(folds, f"delaunay:0@{s}/spacing", quantity, c) for s in (1, 2, 3)]
    common = {n for n in seeds[0] if all(n in s for s in seeds)}
    out["delaunay (spacing), mean of 3 seeds"] = {n: float(np.mean([s[n] for s in seeds])) for n in common}
    out["delaunay (spacing), seed spread (std)"] = {n: float(np.std([s[n] for s in seeds], ddof=1)) for n in common}
    return out


def consistent_rule(key: str) -> bool:
    """A mesh whose regularisation length shrinks as its spacing: the diamond disc (l_min is
    its spacing) and the others on the spacing rule. On hex and delaunay discs l_min is set by
    one short edge and shrinks faster than the spacing, so that rule is left out of the bounds.
    Derived rows (means, spreads) are left out too."""
    return ":" in key and " " not in key and (key.startswith("diamond:") or "/spacing" in key)


def bounds_line(b: dict) -> str:
    def part(bound, word):
        return f"{word} {bound[0]:.4f} ({bound[1]}, n = {bound[2]})" if bound else f"no {word} bound"

    text = (
        "Bounds from the meshes whose last three values are monotone: "
        + part(b["lower"], "at least")
        + "; "
        + part(b["upper"], "at most")
    )
    return text + ("." if b["consistent"] else ". **These cross**: some sequence is not yet monotone to its limit.")


def report(args) -> int:
    folds = [r for path in args.folds or [] for r in load(path) if "error" not in r]
    if args.only:
        folds = [r for r in folds if mesh_key(r["mesh"]).partition("~")[0] in args.only]
    torque = [r for r in load(args.torque) if "error" not in r]
    head = "| mesh | " + " | ".join(f"n = {n}" for n in args.n) + f" | fit Ca_0 (n >= {args.fit_from}) | order p |"
    rule = "|---|" + "---|" * len(args.n) + "---|---|"
    lines = []
    fits = {}
    meshes = sorted({mesh_key(r["mesh"]) for r in folds}, key=lambda k: (k.split(":")[0], k))
    for quantity, c in (("Ca_c", 0.0), ("Ca_c", 1e-5), ("Ca_s", 1e-5)):
        lines += ["", f"**{quantity}, c = {c:g}**", "", head, rule]
        rows = [(key, series(folds, key, quantity, c)) for key in meshes]
        rows += [(name, v) for name, v in derived(folds, quantity, c).items()]
        for key, values in rows:
            if not values:
                continue
            spread = "spread" in key
            ex = None if spread else monotone_limit(values, args.fit_from)
            fits[(quantity, c, key)] = (ex, values)
            cells = [(f"{values[n]:.1g}" if spread else f"{values[n]:.4f}") if n in values else "" for n in args.n]
            fit = f"{ex['ca0']:.4f} +- {ex['ca0_err']:.1g}" if ex else ""
            order = f"{ex['p']:.2f} +- {ex['p_err']:.1g}" if ex else ""
            lines.append(f"| {key} | " + " | ".join(cells) + f" | {fit} | {order} |")
        bounds = bracket({key: values for key, values in rows if values and consistent_rule(key)})
        lines += ["", bounds_line(bounds)]
    omega = {}
    for r in folds:
        if (
            r["c"] == 0.0
            and r.get("omega_start") is not None
            and r["mesh"]["family"] + str(r["mesh"]["angle"]) not in ("diamond0.0", "diamond45.0", "hex0.0")
        ):
            omega.setdefault(mesh_key(r["mesh"]), {})[r["n"]] = r["omega_start"]
    if omega:
        lines += [
            "",
            "**In-plane rotation rate of the frame, Ca = 0.3, c = 0 (rad per strain)**",
            "",
            "| mesh | " + " | ".join(f"n = {n}" for n in args.n) + " |",
            "|---|" + "---|" * len(args.n),
        ]
        for key in sorted(omega):
            lines.append(
                f"| {key} | " + " | ".join(f"{omega[key][n]:+.2e}" if n in omega[key] else "" for n in args.n) + " |"
            )
    if torque:
        lines += [
            "",
            "**Material rotation by time-stepping, Ca = 0.3, c = 0 (deg per strain, strain 5 to 20)**",
            "",
            "| mesh | " + " | ".join(f"n = {n}" for n in args.n) + " |",
            "|---|" + "---|" * len(args.n),
        ]
        for key in sorted({mesh_key(r["mesh"]) for r in torque}):
            rows = {r["n"]: r for r in torque if mesh_key(r["mesh"]) == key}
            lines.append(
                f"| {key} | "
                + " | ".join(f"{rows[n]['rate_deg_per_strain']:+.4f}" if n in rows else "" for n in args.n)
                + " |"
            )
    devices = sorted({f"{r.get('device')} (Warp {r.get('warp')})" for r in folds + torque if r.get("device")})
    title = [
        "# " + (args.title or "The stiff sheet's folds on every mesh family, orientation and resolution"),
        "",
        "Written by `python examples/reproduction/mesh_families.py report`; explained in",
        "[the meshes report](../reports/meshes.md). A mesh is `FAMILY:ANGLE[@SEED][/spacing][~KAPPA]` (`/spacing`:",
        "kappa on the node spacing; `~KAPPA`: kappa times that length, 2.1842 when not given).",
        "Devices: " + "; ".join(devices) + ".",
    ]
    text = "\n".join(title + lines).strip() + "\n"
    print(text)
    if args.table:
        Path(args.table).parent.mkdir(parents=True, exist_ok=True)
        Path(args.table).write_text(text)
    if args.json:
        Path(args.json).write_text(
            json.dumps({f"{q} c={c:g} {k}": {"fit": ex, "values": v} for (q, c, k), (ex, v) in fits.items()}, indent=1)
        )
    if args.plot:
        plot(args.plot, fits, omega)
    return 0


def plot(path, fits, omega) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def base(key: str) -> str:  # one colour per mesh; the regularisation constant sets the line style
        return key.partition("~")[0].partition(", kappa")[0]

    keys = sorted({base(k) for (_, _, k) in fits if "spread" not in k} | set(omega))
    colours = {k: plt.get_cmap("tab20")(i % 20) for i, k in enumerate(keys)}
    panels = [("Ca_c", 0.0), ("Ca_c", 1e-5), ("Ca_s", 1e-5)]
    fig, axes = plt.subplots(1, 4, figsize=(21, 5.2))
    for ax, (q, c) in zip(axes, panels):
        for (qq, cc, key), (ex, values) in sorted(fits.items()):
            if (
                (qq, cc) != (q, c)
                or "spread" in key
                or (key.split(":")[0] in ("delaunay", "hex") and "spacing" not in key)
            ):
                continue
            ns = np.array(sorted(values))
            mean = "mean" in key
            constant = key.partition("~")[2] or key.partition("kappa l_min = ")[2]
            line = "--" if mean else {"": "-", "1.5": ":", "3": "-."}.get(constant, (0, (5, 1, 1, 1)))
            ax.plot(
                1.0 / ns,
                [values[n] for n in ns],
                ("s" if mean else "o"),
                ls=line,
                ms=4,
                lw=1.6 if mean else 0.8,
                color=colours[base(key)],
                label=key,
            )
            if ex:
                ax.errorbar(
                    [0.0], [ex["ca0"]], yerr=[ex["ca0_err"]], fmt="s", color=colours[base(key)], ms=4, capsize=3
                )
        if (q, c) in CONTINUUM:
            value, error = CONTINUUM[(q, c)]
            ax.axhspan(
                value - error, value + error, color="0.85", zorder=0, label="continuum value (docs/reports/meshes.md)"
            )
        ax.set_xlabel("1/n (mesh spacing)")
        ax.set_ylabel(q)
        ax.set_title(f"{q}, c = {c:g}")
        ax.set_xlim(left=-0.004)
        ax.grid(alpha=0.3)
    ax = axes[3]
    for key in sorted(omega):
        ns = np.array(sorted(omega[key]))
        ax.loglog(ns, [abs(omega[key][n]) for n in ns], "o-", ms=4, lw=0.8, color=colours[key], label=key)
    ax.set_xlabel("n")
    ax.set_ylabel("|frame rotation rate| (rad per strain)")
    ax.set_title("lattice torque: Ca = 0.3, c = 0")
    ax.grid(alpha=0.3, which="both")
    handles = {}
    for a in axes:
        for h, label in zip(*a.get_legend_handles_labels()):
            handles.setdefault(label, h)
    fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=6, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.13, 1, 1))
    fig.savefig(path, dpi=100)


def quality(args) -> int:
    """Mesh quality of every family at the given resolutions, as a markdown table."""
    from warpsheet.core.mesh import build_disc

    lines = [
        "| mesh | n | nodes | rim nodes | smallest angle (deg) | largest angle (deg) | longest / shortest edge "
        "| edge cv | l_min | spacing |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for text in args.meshes:
        m = parse_mesh(text)
        for n in args.n:
            q = build_disc(m["family"], n, m["angle"], m["seed"]).quality
            lines.append(
                f"| {mesh_key(m)} | {n} | {q['nodes']} | {q['boundary_nodes']} | {q['min_angle']:.1f} | "
                f"{q['max_angle']:.1f} | {q['edge_ratio']:.2f} | {q['edge_cv']:.3f} | {q['l_min']:.4f} | "
                f"{q['spacing']:.4f} |"
            )
    print("\n".join(lines))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    for name in ("trace", "torque"):
        s = sub.add_parser(name)
        s.add_argument("--out", required=True)
        s.add_argument("--meshes", nargs="+", required=True, metavar="FAMILY:ANGLE[@SEED][/spacing][~KAPPA]")
        s.add_argument("--n", nargs="+", type=int, required=True)
        s.add_argument("--device", default="cpu")
        s.add_argument("--claims", metavar="DIR", help="share the cases with other processes (one claim file each)")
        if name == "trace":
            s.add_argument("--c", nargs="+", type=float, default=[0.0, 1e-5])
            s.add_argument("--tol", type=float, default=1e-9, help="max |residual| of each point (default 1e-9)")
            s.add_argument(
                "--ca-start",
                type=float,
                default=CA_START,
                help=f"Ca of the first point, from rest (default {CA_START})",
            )
            s.add_argument(
                "--upper-only",
                action="store_true",
                help="stop past the compact branch's fold (as for c = 0): the upper fold without Ca_s",
            )
    r = sub.add_parser("report")
    r.add_argument("--folds", nargs="+", help="one or more JSON-lines files of traced cases")
    r.add_argument("--only", nargs="+", metavar="MESH", help="only these meshes (any regularisation)")
    r.add_argument("--title", help="the table's heading")
    r.add_argument("--torque")
    r.add_argument("--n", nargs="+", type=int, default=[10, 14, 20, 28, 40, 56, 80])
    r.add_argument("--fit-from", type=int, default=14, help="smallest n of the fits (default 14)")
    r.add_argument("--table")
    r.add_argument("--json")
    r.add_argument("--plot")
    qp = sub.add_parser("quality")
    qp.add_argument(
        "--meshes", nargs="+", default=["diamond:0", "hex:0", "delaunay:0@1", "delaunay:0@2", "delaunay:0@3"]
    )
    qp.add_argument("--n", nargs="+", type=int, default=[10, 14, 20, 28, 40])
    args = p.parse_args(argv)
    if args.command == "quality":
        return quality(args)
    if args.command == "report":
        return report(args)
    run_cases(args, args.command)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
