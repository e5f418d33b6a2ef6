"""Linear stability of a flat flexible sheet in uniaxial extension: the flat steady state
(its stiff twin run to steady), the leading eigenvalues of out-of-plane perturbations about
it, and a picture of their modes.

    python examples/stability.py                        # Ca = 0.2, KB = 1e-3, n = 8 (minutes on a CPU)
    python examples/stability.py --kb 3e-3 --n 6 --k 4  # another sheet

The study behind docs/reports/stability.md (spectra, maps over Ca and KB, mode-seeded runs) is
examples/reproduction/stability.py.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import warpsheet as ws


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ca", type=float, default=0.2, help="capillary number")
    p.add_argument("--kb", type=float, default=1e-3, help="bending stiffness")
    p.add_argument("--n", type=int, default=8, help="disc mesh size")
    p.add_argument("--k", type=int, default=6, help="eigenvalues to find")
    p.add_argument("--out", default="runs/stability-example", help="directory for the result and its picture")
    p.add_argument("--device", default="cpu")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    scene = ws.Scene(ca=args.ca, kb=args.kb, mesh=ws.MeshSpec(n=args.n), device=args.device)
    result = ws.stability(scene, k=args.k)
    print(result.table())
    print(result.summary())
    result.save(out / "stability.h5", overwrite=True)
    result.plot(out / "modes.png")
    print(f"wrote {out / 'stability.h5'} and {out / 'modes.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
