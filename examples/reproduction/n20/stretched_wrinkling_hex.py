"""Do stretched sheets stop wrinkling at large Ca (the study's item 15) on the hexagonal-lattice
disc (n = 20, kappa on the node spacing)? For each Ca the stiff c = 1e-5 sheet is time-stepped
from the rest disc stretched to l = 8.5 to its steady stretched state, then `warpsheet
stability` counts the unstable out-of-plane modes of that flat state at each KB.

    python examples/reproduction/n20/stretched_wrinkling_hex.py --work runs/n20-hex-stretched --ca 0.4 0.45 0.5
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
from bistability_hex import stiff_scene, stretched_start  # the sibling script in this directory

import warpsheet as ws


def stretched_state(ca: float, work: Path) -> Path:
    out = work / f"stretched-ca{ca:g}.h5"
    if out.exists():
        return out
    scene = stiff_scene(ca, 150.0, max_half_length=30.0)
    mesh = ws.build_disc("hex", 20)
    x = stretched_start(mesh)
    ws.Simulation(scene, mesh=mesh, positions=x).run(out=out, progress=False)
    return out


def spectrum(state: Path, kb: float, work: Path) -> dict:
    out = work / f"{state.stem}-kb{kb:g}-stability.h5"
    if not out.exists():
        subprocess.run(
            [
                sys.executable,
                "-m",
                "warpsheet",
                "stability",
                str(state),
                "--set",
                f"kb={kb:g}",
                "--k",
                "6",
                "--no-pictures",
                "--quiet",
                "--out",
                str(out),
            ],
            check=True,
        )
    with h5py.File(out, "r") as f:
        rates = np.sort(np.real(f["stability/growth_rates"][()]))[::-1]
    # The neutral rotation about the stretching axis has a rate of order 1e-7: not an instability.
    return {"kb": kb, "unstable": int((rates > 1e-5).sum()), "leading": float(rates[0]), "rates": rates.tolist()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", required=True)
    p.add_argument("--ca", nargs="+", type=float, default=[0.4, 0.45, 0.5])
    p.add_argument("--kb", nargs="+", type=float, default=[1e-3, 3e-4])
    args = p.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for ca in args.ca:
        state = stretched_state(ca, work)
        run = ws.load_run(state)
        for kb in args.kb:
            row = {
                "ca": ca,
                "l": float(run.half_length[-1]),
                "stop_reason": run.stop_reason,
                **spectrum(state, kb, work),
            }
            rows.append(row)
            print(
                f"Ca = {ca:g} (l = {row['l']:.3f}, {row['stop_reason']}), KB = {kb:g}: {row['unstable']} unstable, "
                f"leading rate {row['leading']:+.4f} per strain",
                flush=True,
            )
    (work / "summary.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
