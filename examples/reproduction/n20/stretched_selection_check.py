"""Does the integrator pick the shape of a stretched map run, where modes of nearly equal rate compete?

The stretched n = 20 map's runs at KB <= 2e-4 (20 strain from the c = 1e-5 stretched steady
state + 0.02 random noise) end at strain 20 as a different shape on the GPU (fixed RK4,
`gpu_ensemble.py --map stretched --dt 2e-3`) than on the CPU (bs32, rtol 1e-4) in 24 of 96
runs, with the same seed, so the same noise. This runs such cells on the CPU with each
integrator setting and prints the shape at strain 20 (`classify_final`, the map's namer) and
the thickness: if fixed RK4 on the CPU gives the GPU's shape and bs32 the CPU map's, the
integrator's error picks the shape; a tighter rtol shows which one the accurate solution takes.

The last setting starts from the mirror image of the steady state instead. The stiff stretched
state breaks its mirror symmetry (the half-turn branch) from rounding error at Ca = 0.5, where
every map state descends from, so which of the two mirror images a machine reaches is chance.
The mirror image is taken with the mesh's labels mirrored too (node i gets the mirrored position
of its mirror node), so that the same noise meets the other image; a plain reflection of the
positions would mirror the noise with them and change nothing.

    python examples/reproduction/n20/stretched_selection_check.py --work runs/stability-n20

Needs the stretched steady states in WORK (examples/reproduction/stability.py stretched --map-mesh 20
--map-grid 6x6); writes WORK/selection-*.h5 (resumable) and prints a table.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import h5py

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # examples/reproduction/stability.py
from stability import FINE_STEP, MAP_C, classify_final, flexible, map_run  # noqa: E402

import warpsheet as ws  # noqa: E402
from warpsheet.analysis.symmetry import mirror_image  # noqa: E402
from warpsheet.io.runfile import read_frame  # noqa: E402
from warpsheet.runner import sheet_thickness  # noqa: E402

# (Ca, KB, seed): at strain 20 the CPU map has an M and a taco, the GPU map a double S and an S
CELLS = ((0.47, 1e-4, 1), (0.45, 2e-4, 1))
CPU_MAP = {"integrator": "bs32", "rtol": 1e-4, "atol": 1e-8}
MIRRORED = "bs32 rtol 1e-4, from the mirror image"
SETTINGS = {  # name -> the scene's stepping fields
    "bs32 rtol 1e-4 (the CPU map's)": CPU_MAP,
    "rk4 dt 2e-3 (the GPU map's)": {"integrator": "rk4", "dt": 2e-3},
    "rk4 dt 1e-3": {"integrator": "rk4", "dt": 1e-3},
    "bs32 rtol 1e-6": {"integrator": "bs32", "rtol": 1e-6, "atol": 1e-10},
    MIRRORED: CPU_MAP,
}
C = MAP_C["stretched"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("runs/stability-n20"))
    ap.add_argument("--n", type=int, default=20)
    args = ap.parse_args()
    rows = [
        "| Ca | KB | seed | stepping | shape at strain 20 | thickness (a) | steps | wall (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for ca, kb, seed in CELLS:
        steady = args.work / f"steady-stretched-ca{ca:g}-c{C:g}-n{args.n}.h5"
        if not steady.is_file():
            raise SystemExit(
                f"--work: no {steady} (examples/reproduction/stability.py stretched --map-mesh {args.n} makes it)"
            )
        for i, (name, stepping) in enumerate(SETTINGS.items()):
            path = args.work / f"selection-ca{ca:g}-kb{kb:g}-seed{seed}-{i}.h5"
            if not path.exists():
                start = (
                    steady
                    if name != MIRRORED
                    else mirror_image(steady, args.work / f"selection-mirrored-{steady.name}")
                )
                scene = map_run(flexible(ca, kb, C, args.n, **{**FINE_STEP, **stepping}), start, seed)
                t0 = time.perf_counter()
                part = path.with_suffix(".part.h5")
                ws.Simulation(scene).run(out=part, progress=False, overwrite=True)
                part.rename(path)
                print(f"  {path.name}: {time.perf_counter() - t0:.0f} s", flush=True)
            with h5py.File(path) as f:
                steps, wall = int(f.attrs.get("steps", 0)), float(f.attrs.get("wall_time", float("nan")))
            thickness = sheet_thickness(read_frame(path))
            rows.append(
                f"| {ca:g} | {kb:g} | {seed} | {name} | {classify_final(path)} | {thickness:.4f} | "
                f"{steps} | {wall:.0f} |"
            )
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
