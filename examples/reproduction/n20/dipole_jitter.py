"""Where the jitter of a settled folded sheet's dipole comes from: the force-dipole eigenvalues
of the last frames of a run file, with every force term and with the repulsion left out
(phi0 = 0), at the same positions. The KB = 1e-4 n = 20 sheets fail the steady test on
their two small eigenvalues (docs/reports/reproduction.md, item 2); this tells whether the
contact (repulsion) forces carry the jitter.

    python examples/reproduction/n20/dipole_jitter.py out/n20/steady_rtol1e-5/seed=2_kb=0.0001__to440.h5 --frames 41
"""

from __future__ import annotations

import argparse
from pathlib import Path

import h5py
import numpy as np

import warpsheet as ws
from warpsheet.core.observables import dipole_eigenvalues, force_dipole
from warpsheet.io.runfile import read_scene


def eigenvalues(sim, frames: np.ndarray) -> np.ndarray:
    """Dipole eigenvalues (ascending) of each frame under `sim`'s forces."""
    out = []
    for x in frames:
        sim.x.assign(x)
        out.append(dipole_eigenvalues(force_dipole(x, sim.forces())))
    return np.array(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path)
    p.add_argument("--frames", type=int, default=41, help="the last this many saved frames")
    args = p.parse_args(argv)
    scene = read_scene(args.run)
    with h5py.File(args.run, "r") as f:
        frames = f["trajectory/positions"][-args.frames :]
        strain = f["trajectory/strain"][-args.frames :] if "trajectory/strain" in f else None
    span = f" (strain {strain[0]:g} to {strain[-1]:g})" if strain is not None else ""
    print(f"{args.run}: last {len(frames)} frames{span}, KB = {scene.kb:g}, n = {scene.mesh.n}")
    for label, sim in (("every term", ws.Simulation(scene)), ("no repulsion", ws.Simulation(scene.replace(phi0=0.0)))):
        e = eigenvalues(sim, frames)
        print(
            f"  {label:13s} eigenvalues mean {np.array2string(e.mean(axis=0), precision=5)}, "
            f"std {np.array2string(e.std(axis=0), precision=2)}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
