"""Does a neo-Hookean (c = 0) stiff sheet at n = 20 have a stretched steady state inside its
compact range? The stretched start of branch_points.py (affine stretch to l = 8.5 plus
in-plane noise 1e-4, bs32 rtol 1e-6) at Ca = 0.36, below the c = 0 upper fold 0.3787:
l after every unit of strain, until strain 15 or l > 25 (no stretched state: it runs away).

    python examples/reproduction/stretched_start_c0.py
"""

from __future__ import annotations

import time

from branch_points import affine_stretched_start, scene_for  # noqa: E402  (sibling script)

import warpsheet as ws
from warpsheet.core.observables import half_length

CA, STRAIN, RUNAWAY = 0.36, 15, 25.0


def main() -> int:
    scene = scene_for(20, 0.0).replace(
        ca=CA,
        strain=float(STRAIN),
        steady_tol=0.0,
        dt="auto",
        integrator="bs32",
        rtol=1e-6,
        atol=1e-9,
        max_half_length=30.0,
    )
    x0 = affine_stretched_start(ws.Simulation(scene).positions(), scene.stretching_axis)
    sim = ws.Simulation(scene, positions=x0)
    t0 = time.perf_counter()
    for strain in range(1, STRAIN + 1):
        sim.advance_to(float(strain))
        l_now = float(half_length(sim.positions(), scene.stretching_axis))
        print(f"Ca {CA}, strain {strain}: l = {l_now:.4f}", flush=True)
        if l_now > RUNAWAY:
            print(f"runs away (l > {RUNAWAY:g}): no stretched steady state at Ca {CA}")
            break
    print(f"{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
