"""Bit-identity of the CPU numbers across a refactor: run five small scenes and save, or
compare against a saved file, every final position (np.array_equal, not a tolerance).

    python benchmarks/bit_identity.py --save before.npz      # on the old code
    python benchmarks/bit_identity.py --compare before.npz   # on the new code: exit 1 if any differs

The scenes cover each path a refactor of the force terms or the stepping could move:
a stiff sheet (RK4), a flexible sheet whose repulsion acts from the first step, an
adaptive integrator, an ensemble of three sheets, and a full `Simulation` run with its
frames and steady test. Same machine, same Warp version on both sides: bits are not
portable across either.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

import warpsheet as ws

N = 8  # 145 nodes: seconds per scene on one CPU thread


def scene(**fields) -> ws.Scene:
    base = dict(ca=0.25, kb=1e-3, perturb=1e-2, seed=3, integrator="rk4", mesh=ws.MeshSpec(n=N))
    base.update(fields)
    return ws.Scene(**base)


def stiff() -> np.ndarray:
    engine = ws.Engine(scene(kb=math.inf, ca=0.35, c=1e-5, perturb=0.0, perturb_inplane=1e-3))
    engine.advance_to(1.0)
    return engine.positions()


# sigma spans two rings at n = 8 (edges 1/8 to 0.18), so pairs repel at the rest shape.
REPELLING = dict(phi0=1e-7, sigma=0.3, exclusion_rings=1)


def flexible_with_repulsion() -> np.ndarray:
    engine = ws.Engine(scene(**REPELLING))
    energy = engine.model.energies(engine.x).get("repulsion", np.zeros(1))[0]
    if not energy > 0:
        raise SystemExit(f"the repulsion scene does not repel (energy {energy!r}): fix REPELLING")
    engine.advance_to(0.5)
    return engine.positions()


def adaptive() -> np.ndarray:
    engine = ws.Engine(scene(integrator="dopri5", rtol=1e-5, atol=1e-8))
    engine.advance_to(2.0)
    return np.concatenate([engine.positions().ravel(), [engine.strain, engine.steps]])


def ensemble() -> np.ndarray:
    shared = dict(sigma=REPELLING["sigma"], exclusion_rings=REPELLING["exclusion_rings"])
    scenes = [
        scene(ca=0.2, seed=1, phi0=0.0, **shared),
        scene(ca=0.3, kb=3e-4, seed=2, phi0=4e-8, **shared),
        scene(ca=0.25, c=0.1, seed=3, **REPELLING),
    ]
    batch = ws.Ensemble(scenes, cpu_threads=1)
    batch.step(400)
    return batch.positions()


def simulation() -> np.ndarray:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.h5"
        ws.Simulation(scene(strain=1.0, output_every=0.25, integrator="bs32", rtol=1e-4)).run(out=out, progress=False)
        run = ws.load_run(out)
        return np.concatenate([np.asarray(run.positions).ravel(), np.asarray(run.half_length).ravel()])


CASES = {
    "stiff": stiff,
    "flexible_with_repulsion": flexible_with_repulsion,
    "adaptive": adaptive,
    "ensemble": ensemble,
    "simulation": simulation,
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", type=Path, help="write the positions of every case here (.npz)")
    group.add_argument("--compare", type=Path, help="compare against a file written by --save")
    args = parser.parse_args(argv)
    results = {}
    for name, case in CASES.items():
        results[name] = case()
        print(f"{name}: {results[name].size} numbers", flush=True)
    if args.save:
        np.savez(args.save, **results)
        print(f"saved {args.save}")
        return 0
    saved = np.load(args.compare)
    failed = 0
    for name, value in results.items():
        old = saved[name] if name in saved.files else None
        same = old is not None and old.shape == value.shape and np.array_equal(old, value)
        gap = (
            ""
            if same or old is None or old.shape != value.shape
            else f", largest gap {np.max(np.abs(old - value)):.3g}"
        )
        print(f"{name}: {'bit-identical' if same else 'DIFFERS'}{gap}")
        failed += not same
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
