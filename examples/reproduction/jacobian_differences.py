"""Forward against central differences for the n = 20 stability Jacobian, at two steady states of
the c = 5e-5 branch that branch_points.py wrote (out/branch_points/n20-c5e-05.h5):

    python examples/reproduction/jacobian_differences.py
"""

import os
import time

import h5py
import numpy as np

import warpsheet as ws
from warpsheet.analysis.continuation import Tracer
from warpsheet.analysis.steady import SteadyProblem

with h5py.File("out/branch_points/n20-c5e-05.h5") as f:
    ca = f["branch/param"][:]
    hl = f["branch/half_length"][:]
    pos = f["branch/positions"][:]
scene = ws.Scene(ca=0.3, c=5e-5, mesh=ws.MeshSpec(n=20), max_half_length=12)
p = SteadyProblem(scene)
for k in (len(ca) - 1, len(ca) - 8):
    x = pos[k] - pos[k].mean(axis=0)
    p.set_reference(x)
    z = p.pack(x)
    tr = Tracer(p, "ca", 0.1)
    tr.use_chart(["mirror x", "mirror z"])
    # the frame velocity is zero by symmetry; re-solve to be steady to tolerance
    pt = tr.solve_at(tr.symmetrise(z), float(ca[k]), maxiter=20)
    print(
        "state",
        k,
        ca[k],
        hl[k],
        "steady",
        pt is not None,
        "max|r|",
        np.abs(p.residual(pt.z, ("ca", float(ca[k])))).max(),
        flush=True,
    )
    sec = tr.sectors(pt.z)["odd in mirror x"]
    for scheme in ("forward", "central"):
        p.jacobian_differences = scheme
        t = time.perf_counter()
        lam = np.linalg.eigvals(tr.sector_matrix(pt, sec))
        lam = lam[np.argsort(-lam.real)]
        print(
            " ",
            scheme,
            "odd in mirror x:",
            np.round(lam[:4], 4),
            f"{time.perf_counter() - t:.0f} s, load {os.getloadavg()[0]:.1f}",
            flush=True,
        )
