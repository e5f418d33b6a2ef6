"""Do the stretched n = 20 map's runs grow at their spectrum's leading rate while they are linear?

The map runs (20 strain from the stretched c = 1e-5 steady state + 0.02 out-of-plane noise)
thicken at 0.11 to 0.23 per strain whatever KB, while the leading rates of the cells'
spectra go from +0.26 (KB = 5e-4) to +2.9 (KB = 1e-4) at Ca = 0.45. Either the spectrum is
wrong or the 0.02 noise is already past the linear range of the fast, short modes. This
runs each cell twice from amplitude 1e-6 (the map's settings otherwise: bs32, here at
rtol 1e-6, atol 1e-12 so that the step error stays below the perturbation): seeded with
the leading mode, and with random noise. It fits the growth of the largest out-of-plane
displacement |w| and of the projection on the mode, and prints them beside the rate (where
the leading mode is one of a complex pair, |w| and the projection also oscillate at its
imaginary part, so their fitted slopes only approximate the real part).

    python examples/reproduction/n20/stretched_rate_check.py [--work runs/stability-n20]

Needs the map's steady states and spectra in WORK (examples/reproduction/stability.py stretched --map-mesh 20
--map-grid 6x6); writes WORK/ratecheck-*.h5 (resumable) and WORK/stretched_rate_check.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # examples/reproduction/stability.py
from stability import FINE_STEP, FINE_TAU, Cache, flexible  # noqa: E402

from warpsheet.analysis import stability as st  # noqa: E402

# (Ca, KB, strain): long enough to grow from 1e-6 to 1e-3 at the leading rate
CELLS = ((0.45, 1e-4, 6.0), (0.45, 3e-4, 20.0), (0.45, 5e-4, 25.0))
AMPLITUDE = 1e-6
C = 1e-5


def fitted_rate(strain, values, low: float, high: float):
    """Slope of log(values) against strain where low < values < high (after the first minimum)."""
    i0 = int(np.argmin(values[: max(2, len(values) // 2)]))
    keep = (np.arange(len(values)) >= i0) & (values > low) & (values < high)
    if keep.sum() < 5:
        return None
    return float(np.polyfit(strain[keep], np.log(values[keep]), 1)[0])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", type=Path, default=Path("runs/stability-n20"))
    args = p.parse_args(argv)
    cache = Cache(args.work, "cpu")
    rows = []
    for ca, kb, strain_limit in CELLS:
        steady = cache.steady(ca, C, 20, "stretched")
        tag = f"stretched-ca{ca:g}-kb{kb:g}-n20"  # the map's spectrum of this cell (k = 8, as the map)
        r = cache.stability(tag, flexible(ca, kb, C, 20, **FINE_STEP), steady, k=8, tau=FINE_TAU)
        lead = r.leading
        rate = float(r.growth[lead].real)
        mode = st.real_shape(r.modes[lead])
        stab_file = cache.root / f"stability-{tag}.h5"
        for start, initial in (("mode", f"mode:{stab_file}#{lead}"), ("noise", str(steady))):
            scene = flexible(
                ca,
                kb,
                C,
                20,
                initial=initial,
                perturb=AMPLITUDE,
                seed=1,
                strain=strain_limit,
                steady_tol=0.0,
                output_every=0.05,
                integrator="bs32",
                rtol=1e-6,
                atol=1e-12,
            )
            run = cache.run(f"ratecheck-{start}-ca{ca:g}-kb{kb:g}-n20", scene)
            with h5py.File(run) as f:
                strain, traj = f["trajectory/strain"][:], f["trajectory/positions"][:]
                steps, wall = int(f.attrs.get("steps", 0)), float(f.attrs.get("wall_time", np.nan))
            w = (traj - r.state.positions) @ r.state.normal
            height = np.abs(w - w.mean(axis=1, keepdims=True)).max(axis=1)
            projection = np.abs(w @ mode) / (mode @ mode)
            # the linear range: from 3x the smallest value to 1e-3 a (1e-3 of the sheet's 0.6 a width and less)
            row = dict(
                ca=ca,
                kb=kb,
                start=start,
                leading_rate=rate,
                leading_frequency=float(r.growth[lead].imag),
                leading_name=r.names[lead],
                height_rate=fitted_rate(strain, height, 3 * height.min(), 1e-3),
                projection_rate=fitted_rate(strain, projection, 3 * projection.min(), 1e-3),
                height_end=float(height[-1]),
                steps=steps,
                wall_s=wall,
            )
            rows.append(row)
            print(json.dumps(row), flush=True)
    (args.work / "stretched_rate_check.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
