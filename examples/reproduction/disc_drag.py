"""The regularized Stokeslet sum against an exact solution: the drag on a rigid elliptic
disc moving in its own plane, on every mesh family, orientation, resolution and
regularisation (docs/reports/meshes.md#the-fluid-alone-a-rigid-disc).

    python examples/reproduction/disc_drag.py run --out out/drag.jsonl \
        --meshes diamond:0 diamond:45 hex:0/spacing --n 10 14 20 28 40 --kappa 1.5 2.1842 3 \
        --shapes 1,1 3,0.577 7,0.378
    python examples/reproduction/disc_drag.py report --drag out/drag.jsonl \
        --table docs/meshes/drag.md --plot docs/meshes/drag.png

The reference disc is mapped affinely onto the ellipse of semi-axes (A, B), A along the
stretching axis x: the shapes of the stiff sheet at its folds are close to such maps
(stretch about 3 at Ca_c, about 7 at the stretched end). The nodes are then held rigid
and moved at unit speed along x and along z; the forces that do so solve
G_kappa F = U (conjugate gradients on the engine's own Stokeslet sum). Their sum is the
discrete drag, compared with the exact drag on an infinitely thin elliptic disc
(Oberbeck's ellipsoid with one axis zero, eta = 1):

    F_i = 16 pi U / (chi + a_i^2 alpha_i),   chi = int dl / D,   alpha_i = int dl / ((a_i^2 + l) D),
    D(l) = sqrt((A^2 + l) (B^2 + l) l),      (A = B = 1: F_x = 32/3)

A mesh is written as for mesh_families.py (FAMILY:ANGLE[@SEED][/spacing]); each case is
one JSON line, appended as it finishes, and a case already in the file is skipped.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy import integrate
from scipy.sparse.linalg import LinearOperator, cg

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mesh_families import append, deformation, done_keys, load, machine, mesh_key, parse_mesh  # noqa: E402

CG_RTOL = 1e-10


def exact_drag(a: float, b: float) -> tuple[float, float]:
    """Drag (eta = 1, unit speed) on a thin elliptic disc of semi-axes a (x) and b (z),
    moving along x and along z in its plane. With l = t^2 the integrands are smooth at 0."""

    def d(t):  # D(l) / t with l = t^2, so that dl / D = 2 dt / (D / t)
        return math.sqrt((a * a + t * t) * (b * b + t * t))

    chi = integrate.quad(lambda t: 2.0 / d(t), 0.0, math.inf, epsabs=0, epsrel=1e-13, limit=400)[0]
    alpha = [
        integrate.quad(lambda t, s=s: 2.0 / ((s * s + t * t) * d(t)), 0.0, math.inf, epsabs=0, epsrel=1e-13, limit=400)[
            0
        ]
        for s in (a, b)
    ]
    return tuple(16.0 * math.pi / (chi + s * s * al) for s, al in zip((a, b), alpha))


def drag_case(mesh: dict, n: int, kappa_lmin: float, shape: tuple[float, float], device: str) -> dict:
    import warp as wp

    from warpsheet.core.mesh import build_disc
    from warpsheet.core.velocity import StokesletOperator

    sheet = build_disc(mesh["family"], n, mesh["angle"], mesh["seed"])
    kappa = kappa_lmin / sheet.regularisation_length(mesh["kappa_rule"])
    x = sheet.vertices - sheet.vertices.mean(axis=0)
    x = x * np.array([shape[0], 0.0, shape[1]])  # the rest disc lies in x-z with y = 0
    nodes = len(x)
    op = StokesletOperator(nodes, kappa, device=device, reference=x)

    def apply(flat):  # in-plane forces (x, z) to in-plane velocities: y decouples on a flat sheet
        f = np.zeros((nodes, 3))
        f[:, [0, 2]] = flat.reshape(nodes, 2)
        return op(x, f)[:, [0, 2]].ravel()

    g = LinearOperator((2 * nodes, 2 * nodes), matvec=apply, dtype=np.float64)
    t0 = time.perf_counter()
    drags, iterations = [], []
    for axis in (0, 1):
        u = np.zeros((nodes, 2))
        u[:, axis] = 1.0
        count = [0]
        forces, info = cg(
            g, u.ravel(), rtol=CG_RTOL, atol=0.0, maxiter=5000, callback=lambda _: count.__setitem__(0, count[0] + 1)
        )
        if info != 0:
            raise RuntimeError(f"conjugate gradients did not converge ({info})")
        drags.append(float(forces.reshape(nodes, 2)[:, axis].sum()))
        iterations.append(count[0])
    exact = exact_drag(*shape)
    return {
        "mesh": mesh,
        "n": n,
        "kappa_lmin": kappa_lmin,
        "shape": list(shape),
        "nodes": nodes,
        "drag": drags,
        "exact": list(exact),
        "error": [d / e - 1.0 for d, e in zip(drags, exact)],
        "max_edge_kappa": deformation(sheet, x, kappa)["max_edge_kappa"],
        "cg_iterations": iterations,
        "wall_s": time.perf_counter() - t0,
        "device": machine(device),
        "warp": wp.__version__,
    }


def case_key(mesh: dict, n: int, kappa_lmin: float, shape) -> str:
    return f"drag {mesh_key(mesh)} n={n} k={kappa_lmin:g} shape={shape[0]:g},{shape[1]:g}"


def run(args) -> int:
    out = Path(args.out)
    done = done_keys(out)
    shapes = [tuple(float(v) for v in s.split(",")) for s in args.shapes]
    for n in args.n:
        for text in args.meshes:
            mesh = parse_mesh(text)
            for kappa_lmin in args.kappa:
                for shape in shapes:
                    key = case_key(mesh, n, kappa_lmin, shape)
                    if key in done:
                        continue
                    row = drag_case(mesh, n, kappa_lmin, shape, args.device)
                    row["key"] = key
                    append(out, row)
                    print(key, "error along x, z:", " ".join(f"{e:+.2e}" for e in row["error"]), flush=True)
    return 0


def report(args) -> int:
    rows = load(args.drag)
    ns = sorted({r["n"] for r in rows})
    lines = [
        "# Drag on a rigid elliptic disc: the Stokeslet sum against the exact value",
        "",
        "Written by `python examples/reproduction/disc_drag.py report`; explained in",
        "[the meshes report](../reports/meshes.md#the-fluid-alone-a-rigid-disc). Relative error of the",
        "discrete drag, in percent, moving along the long axis x (and, after the slash, along z).",
        "Devices: " + "; ".join(sorted({f"{r['device']} (Warp {r['warp']})" for r in rows})) + ".",
    ]
    for shape in sorted({tuple(r["shape"]) for r in rows}):
        lines += ["", f"**Ellipse {shape[0]:g} x {shape[1]:g}**", ""]
        lines += ["| mesh | kappa l | " + " | ".join(f"n = {n}" for n in ns) + " |", "|---|---|" + "---|" * len(ns)]
        sub = [r for r in rows if tuple(r["shape"]) == shape]
        for key in sorted({(mesh_key(r["mesh"]), r["kappa_lmin"]) for r in sub}):
            by_n = {r["n"]: r for r in sub if (mesh_key(r["mesh"]), r["kappa_lmin"]) == key}
            cells = [
                f"{100 * by_n[n]['error'][0]:+.2f} / {100 * by_n[n]['error'][1]:+.2f}" if n in by_n else "" for n in ns
            ]
            lines.append(f"| {key[0]} | {key[1]:g} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.table:
        Path(args.table).write_text(text)
    if args.plot:
        plot(args.plot, rows)
    return 0


def plot(path, rows) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shapes = sorted({tuple(r["shape"]) for r in rows})
    fig, axes = plt.subplots(1, len(shapes), figsize=(5.5 * len(shapes), 4.6), squeeze=False)
    keys = sorted({(mesh_key(r["mesh"]), r["kappa_lmin"]) for r in rows})
    colours = {m: plt.get_cmap("tab10")(i % 10) for i, m in enumerate(sorted({k[0] for k in keys}))}
    styles = {k: s for k, s in zip(sorted({k[1] for k in keys}), ("o:", "o-", "o--", "o-."))}
    for ax, shape in zip(axes[0], shapes):
        for key in keys:
            sub = sorted(
                (r for r in rows if tuple(r["shape"]) == shape and (mesh_key(r["mesh"]), r["kappa_lmin"]) == key),
                key=lambda r: r["n"],
            )
            if sub:
                ax.plot(
                    [1 / r["n"] for r in sub],
                    [100 * r["error"][0] for r in sub],
                    styles[key[1]],
                    ms=3,
                    color=colours[key[0]],
                    label=f"{key[0]}, kappa l = {key[1]:g}",
                )
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_xlabel("1/n")
        ax.set_ylabel("drag error along x (%)")
        ax.set_title(f"rigid ellipse {shape[0]:g} x {shape[1]:g}")
        ax.set_xlim(left=0)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run")
    r.add_argument("--out", required=True)
    r.add_argument("--meshes", nargs="+", default=["diamond:0", "diamond:45", "hex:0/spacing"])
    r.add_argument("--n", nargs="+", type=int, default=[10, 14, 20, 28, 40])
    r.add_argument("--kappa", nargs="+", type=float, default=[2.1842], help="kappa times the regularisation length")
    r.add_argument("--shapes", nargs="+", default=["1,1"], metavar="A,B", help="semi-axes along x and z")
    r.add_argument("--device", default="cpu")
    q = sub.add_parser("report")
    q.add_argument("--drag", required=True)
    q.add_argument("--table")
    q.add_argument("--plot")
    args = p.parse_args(argv)
    return run(args) if args.command == "run" else report(args)


if __name__ == "__main__":
    raise SystemExit(main())
