"""The S-shaped branch of steady states of a stiff sheet: pseudo-arclength continuation of
its half-length l_s in Ca, with the folds where the compact and stretched branches end and
the stability of each point.

    python examples/continuation.py                 # c = 1e-5 on the n = 8 disc (minutes on a CPU)
    python examples/continuation.py --n 4 --c 0     # a coarse disc, no hardening

The study behind docs/reports/continuation.md (families, ramps, passage times, branch points) is
examples/reproduction/continuation.py.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import warpsheet as ws
from warpsheet.analysis.continuation import plot_branch, save_branch, trace_sheet


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--c", type=float, default=1e-5, help="Yeoh hardening")
    p.add_argument("--n", type=int, default=8, help="disc mesh size")
    p.add_argument("--ca", type=float, nargs=2, default=(0.25, 0.45), metavar=("START", "STOP"))
    p.add_argument("--out", default="runs/continuation-example", help="directory for the branch file and plot")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    scene = ws.Scene(ca=args.ca[0], c=args.c, kb=math.inf, mesh=ws.MeshSpec(n=args.n), max_half_length=15.0)
    branch, problem = trace_sheet(scene, "ca", *args.ca, ds=0.02, ds_max=0.05, progress=False)
    save_branch(out / "branch.h5", branch, problem=problem, scene=scene, overwrite=True)
    plot_branch(out / "branch.png", branch, title=f"stiff sheet, c = {args.c:g}, n = {args.n}")
    print(f"{len(branch.params)} points, {branch.stop_reason}; folds:")
    for fold in branch.folds:
        print(f"  {fold.kind} at Ca = {fold.param:.5f} +- {fold.error:.1g}, l = {fold.measure:.4f}")
    print(f"wrote {out / 'branch.h5'} and {out / 'branch.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
