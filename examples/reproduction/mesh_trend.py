"""Mesh trend of the points that decide the stiff sheet's bistable range, with Richardson
extrapolation to l_min -> 0: the discrete and extrapolated critical Ca of docs/reports/continuation.md.

    python examples/reproduction/mesh_trend.py --out out/branch_points --n 6 8 10 14 20 --c 0 1e-5 5e-5

Reads the NAME.json results of branch_points.py and writes out/branch_points/critical_ca.json
and critical_ca.md (or --table PATH.md, e.g. into docs/). Each point is matched across meshes
by its role:
  upper fold       the compact branch ends (largest-Ca fold of the traced symmetric branch)
  lower fold       the symmetric stretched branch ends (the min fold of largest l)
  middle-branch fold  any other fold of the traced branch
  BP <sector> #k   branch points of the symmetric branch, by increasing l, per symmetry sector
  asym fold        folds of the branches switched to (the asymmetric stretched branch's end)
  lowest stable stretched Ca  the smallest Ca of a stable state with l above the upper fold's l,
                   over every branch: the lower end of the bistable range
Fit: Ca(h) = Ca_0 + A h^p, h = l_min, by least squares (scipy.optimize.curve_fit) over the meshes
from n = 8 up; the uncertainty of Ca_0 and p is the fit's standard error, raised to the change
of Ca_0 when the coarsest mesh of the fit is dropped (when that leaves 3 meshes, the exact
three-point solution), whichever is larger.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from warpsheet.analysis.convergence import richardson


def roles(result: dict) -> dict[str, dict]:
    """Points of one (n, c) result by role."""
    out = {}
    main, switched = result["branches"][0], result["branches"][1:]
    folds = main["folds"]
    maxes = [f for f in folds if f["kind"] == "max"]
    mins = [f for f in folds if f["kind"] == "min"]
    if maxes:
        out["upper fold"] = min(maxes, key=lambda f: f["l"])
    if mins:
        out["lower fold"] = max(mins, key=lambda f: f["l"])
    # Folds in between (a wiggle of the middle branch, n = 14): named by kind and order in l.
    extra = sorted(
        (f for f in folds if f is not out.get("upper fold") and f is not out.get("lower fold")), key=lambda f: f["l"]
    )
    for k, f in enumerate(extra):
        out[f"middle-branch fold ({f['kind']}) #{k + 1}"] = f
    by_sector: dict[str, list] = {}
    for bp in main["branch_points"]:
        by_sector.setdefault(bp["sector"], []).append(bp)
    for sector, bps in by_sector.items():
        for k, bp in enumerate(sorted(bps, key=lambda b: b["l"])):
            out[f"BP {sector} #{k + 1}"] = bp
    asym = [f for b in switched for f in b["folds"]]
    for k, f in enumerate(sorted(asym, key=lambda f: f["l"])):
        out[f"asym fold #{k + 1}"] = f
    l_upper = out["upper fold"]["l"] if "upper fold" in out else None
    if l_upper is not None:
        stable = [
            s
            for b in result["branches"]
            for s in b["segments"]
            if s["stable"] and min(s["l_from"], s["l_to"]) > l_upper
        ]
        if stable:
            lowest = min(stable, key=lambda s: min(s["ca_from"], s["ca_to"]))
            ca = min(lowest["ca_from"], lowest["ca_to"])
            # At a fold the segment ends on a continuation point; the fold itself is the located end.
            ends = [f for f in list(out.values()) if "kind" in f and f["kind"] == "min" and f["l"] > l_upper]
            near = [f for f in ends if abs(f["ca"] - ca) < 5e-3]
            out["lowest stable stretched Ca"] = (
                min(near, key=lambda f: f["ca"]) if near else {"ca": ca, "error": float("nan"), "l": None}
            )
    return out


def fit_cells(ex: dict) -> list[str]:
    """The table's Ca_0 and order cells of a `richardson` result (empty where it has none)."""
    ca0 = "" if not math.isfinite(ex["ca0"]) else f"{ex['ca0']:.4f} +- {ex['ca0_err']:.1g}"
    pp = "" if not math.isfinite(ex["p"]) else f"{ex['p']:.2f} +- {ex['p_err']:.1g}"
    return [ca0, pp]


def from_log(path: Path, n: int) -> dict:
    """A result dict (folds and branch points of the traced branch only) from the parsed log of a
    trace that did not finish (branch_points.py --stages figures --from-log writes it)."""
    parsed = json.loads(path.read_text())[0]
    p = np.array(parsed["param"])
    folds = []
    for f in parsed["folds"]:
        k = int(np.argmin(np.abs(p - f["ca"]) + np.abs(np.array(parsed["half_length"]) - f["l"])))
        k = min(max(k, 1), len(p) - 2)
        kind = "max" if p[k] >= max(p[k - 1], p[k + 1]) else "min"
        folds.append({**f, "kind": kind})
    bps = [{**b, "breaks": []} for b in parsed["branch_points"]]
    return {
        "n": n,
        "l_min": 1.0 / n,
        "partial": True,
        "branches": [{"folds": folds, "branch_points": bps, "segments": []}],
    }


def write_table(out: Path, ns: list[int], cs: list[float], table: Path | None = None, min_n: int = 8) -> dict:
    results = {}
    for c in cs:
        for n in ns:
            path = out / f"n{n}-c{c:g}.json"
            partial = out / f"n{n}-c{c:g}-from-log.json"
            if path.is_file():
                results[(n, c)] = json.loads(path.read_text())
            elif partial.is_file():
                results[(n, c)] = from_log(partial, n)
    rows = []
    for c in cs:
        have = sorted(n for (n, cc) in results if cc == c)
        names: list[str] = []
        per_n = {n: roles(results[(n, c)]) for n in have}
        for n in have:
            names += [k for k in per_n[n] if k not in names]
        for role in names:
            pts = {n: per_n[n][role] for n in have if role in per_n[n]}
            h = np.array([results[(n, c)]["l_min"] for n in pts if n >= min_n])
            f = np.array([pts[n]["ca"] for n in pts if n >= min_n])
            rows.append(
                {
                    "c": c,
                    "role": role,
                    "partial_meshes": [n for n in pts if results[(n, c)].get("partial")],
                    "discrete": {
                        str(n): {"ca": p["ca"], "error": p.get("error"), "l": p.get("l")} for n, p in pts.items()
                    },
                    # Branch points are matched by sector and order only, and change branch with the
                    # mesh (stretched branch on n <= 10, middle branch on n >= 14): not extrapolated.
                    "extrapolated": richardson(h, f)
                    if role in ("upper fold", "lower fold")
                    else richardson(h[:0], f[:0]),
                }
            )
    doc = {"method": __doc__.split("\n\n")[0], "rows": rows}
    (out / "critical_ca.json").write_text(json.dumps(doc, indent=1))
    lines = [
        "| c | point | " + " | ".join(f"n = {n}" for n in ns) + " | Ca_0 (l_min -> 0) | order p |",
        "|---|---|" + "---|" * len(ns) + "---|---|",
    ]
    for r in rows:
        cells = []
        for n in ns:
            d = r["discrete"].get(str(n))
            mark = "*" if n in r["partial_meshes"] else ""
            cells.append("" if d is None else f"{d['ca']:.6f}{mark}")
        lines.append(f"| {r['c']:g} | {r['role']} | " + " | ".join(cells + fit_cells(r["extrapolated"])) + " |")
    lines.append("")
    lines.append("\\* from the log of a run that had not finished (folds and branch points of the traced branch only).")
    text = "\n".join(lines) + "\n"
    (table or out / "critical_ca.md").write_text(text)
    print(text)
    return doc


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/branch_points")
    p.add_argument("--n", type=int, nargs="+", default=[6, 8, 10, 14, 20])
    p.add_argument("--c", type=float, nargs="+", default=[0.0, 1e-5, 5e-5])
    p.add_argument("--table", default=None, help="markdown table path (default OUT/critical_ca.md)")
    args = p.parse_args(argv)
    write_table(Path(args.out), args.n, args.c, Path(args.table) if args.table else None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
