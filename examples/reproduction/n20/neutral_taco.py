"""Is the taco mode of the compact n = 20 map neutral at KB = 1e-2, Ca = 0.3 by chance?

The map's spectrum there has the taco mode at growth -4.9e-6 per strain (its neighbours
in Ca: -0.0186 at 0.25, -0.0145 at 0.35), and the map run's thickness stays constant
from strain 4 to 20. A smooth maximum over Ca that lands within 1e-5 of zero would be
a coincidence; a taco growth pinned at zero over a range would not. This computes the
spectrum, with the map's settings (k = 8, tau = 0.0125, RK4 steps of at most 2e-3),
at neighbouring cells: KB = 1.2e-2 at Ca = 0.3 and KB = 1e-2 at Ca = 0.31.

    python examples/reproduction/n20/neutral_taco.py [--work runs/stability-n20]

Writes WORK/stability-compact-ca{CA}-kb{KB}-n20.h5 (resumable: a file already there is
read back) and prints each cell's first modes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # examples/reproduction/stability.py
from stability import FINE_STEP, FINE_TAU, Cache, flexible  # noqa: E402

CELLS = ((0.3, 1.2e-2), (0.31, 1e-2), (0.3, 1e-2))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", type=Path, default=Path("runs/stability-n20"))
    args = p.parse_args(argv)
    cache = Cache(args.work, "cpu")
    for ca, kb in CELLS:
        steady = cache.steady(ca, 0.0, 20)
        r = cache.stability(
            f"compact-ca{ca:g}-kb{kb:g}-n20", flexible(ca, kb, 0.0, 20, **FINE_STEP), steady, k=8, tau=FINE_TAU
        )
        modes = ", ".join(f"{g.real:+.6f} {name}" for g, name in zip(r.growth[:4], r.names[:4]))
        print(f"Ca = {ca:g}, KB = {kb:g}: {modes}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
