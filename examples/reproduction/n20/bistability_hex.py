"""Is the stiff c = 1e-5 sheet bistable at Ca = 0.36 and 0.37 on the hexagonal-lattice disc
(n = 20, kappa on the node spacing)? Each Ca is time-stepped from rest and from a stretched
start (the rest disc stretched affinely to l = 8.5 along z, 1e-4 in-plane noise), with no
symmetry imposed; the final half-length says which state each start reached.

    python examples/reproduction/n20/bistability_hex.py --out runs/n20-bistability-hex.json
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

import numpy as np

import warpsheet as ws
from warpsheet.core.observables import half_length
from warpsheet.core.scene import MeshSpec, Scene


def stiff_scene(ca: float, strain: float, max_half_length: float = 20.0) -> Scene:
    """The stiff c = 1e-5 sheet on the hexagonal disc, n = 20, time-stepped to its steady test."""
    return Scene(
        ca=ca,
        kb=math.inf,
        c=1e-5,
        integrator="bs32",
        rtol=1e-6,
        strain=strain,
        steady_tol=1e-5,
        steady_window=2.0,
        max_half_length=max_half_length,
        kappa_rule="spacing",
        mesh=MeshSpec(n=20, family="hex"),
    )


def stretched_start(mesh) -> np.ndarray:
    """The rest disc stretched affinely to l = 8.5 along z (area kept), plus 1e-4 in-plane noise."""
    x = mesh.vertices.copy()
    x[:, 2] *= 8.5
    x[:, 0] /= math.sqrt(8.5)
    x[:, [0, 2]] += 1e-4 * np.random.default_rng(1).standard_normal((len(x), 2))
    return x


def run(ca: float, start: str, strain: float) -> dict:
    scene = stiff_scene(ca, strain)
    mesh = ws.build_disc("hex", 20)
    if start == "stretched":
        x = stretched_start(mesh)
    else:
        x = mesh.vertices.copy()
        x[:, [0, 2]] += 1e-4 * np.random.default_rng(1).standard_normal((len(x), 2))
    path = Path(tempfile.mkdtemp()) / "run.h5"
    result = ws.Simulation(scene, mesh=mesh, positions=x).run(out=path, progress=False)
    saved = ws.load_run(path)
    strains, lengths = saved.strain, saved.half_length
    tail = strains >= strains[-1] - 10.0
    drift = float(np.polyfit(strains[tail], lengths[tail], 1)[0]) if tail.sum() > 2 else float("nan")
    return {
        "ca": ca,
        "start": start,
        "stop_reason": result.stop_reason,
        "strain": result.strain,
        "l": half_length(result.positions, scene.stretching_axis),
        "dl_per_strain_last_10": drift,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--ca", nargs="+", type=float, default=[0.36, 0.37])
    p.add_argument("--strain", type=float, default=150.0)
    p.add_argument("--starts", nargs="+", choices=("rest", "stretched"), default=["rest", "stretched"])
    args = p.parse_args(argv)
    rows = [run(ca, start, args.strain) for ca in args.ca for start in args.starts]
    for r in rows:
        print(
            f"Ca = {r['ca']:g}, from {r['start']}: l = {r['l']:.4f} at strain {r['strain']:.4g} ({r['stop_reason']}), "
            f"dl/dstrain over the last 10 strain {r['dl_per_strain_last_10']:+.2e}"
        )
    Path(args.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
