"""Run the wrinkling-shape scenes of examples/shapes/: for each, a run file, a USD movie
(coloured by out-of-plane displacement) and a snapshot PNG, and the classifier's name for the
final shape. A scene that starts from a run file ("folded.h5") runs after that scene.

    python examples/shapes.py                                      # every scene (minutes on a CPU)
    python examples/shapes.py --only taco S --device cuda          # some of them, on a GPU
    python examples/shapes.py --only taco --set mesh.n=4 --set strain=2   # a quick look
"""

from __future__ import annotations

import argparse
from pathlib import Path

import warpsheet as ws
from warpsheet.analysis.plots import snapshot
from warpsheet.io.usd import UsdWriter

SCENES = Path(__file__).resolve().parent / "shapes"
ORDER = ["stretched", "folded", "taco", "S", "M", "heart", "double-S", "roll", "roll-attempt"]


def with_starts(names: list[str]) -> list[str]:
    """`names` and the scenes they start from, in ORDER (each start comes before its users)."""
    wanted = set(names)
    for name in names:
        initial = ws.Scene.from_toml(SCENES / f"{name}.toml").initial
        if initial.endswith(".h5"):
            wanted.add(Path(initial.split("@")[0]).stem)
    return [n for n in ORDER if n in wanted]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", nargs="+", choices=ORDER, default=ORDER, help="scene names (file stems)")
    p.add_argument("--out", default="runs/shapes", help="directory for run files and USD movies")
    p.add_argument("--docs", default="runs/shapes", help="directory for the snapshots (docs/shapes refreshes the docs)")
    p.add_argument("--device", help="cpu, cuda or cuda:N (overrides the scenes)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a field of every scene")
    args = p.parse_args(argv)
    out, docs = Path(args.out), Path(args.docs)
    for folder in (out, docs):
        folder.mkdir(parents=True, exist_ok=True)
    for name in with_starts(args.only):
        scene = ws.Scene.from_toml(SCENES / f"{name}.toml", overrides=args.set)
        changes = {"device": args.device} if args.device else {}
        if scene.initial != "rest":
            # from_toml resolved the start against examples/shapes/; it is a run of --out
            changes["initial"] = str(out / Path(scene.initial).relative_to(SCENES))
        scene = scene.replace(**changes)
        sim = ws.Simulation(scene)
        usd = UsdWriter(
            out / f"{name}.usdc",
            sim.mesh.triangles,
            scene=scene,
            reference=sim.mesh.vertices,
            color="displacement",
            overwrite=True,
        )
        result = sim.run(out=out / f"{name}.h5", overwrite=True, observers=[usd], progress=False)
        snapshot(out / f"{name}.h5", docs / f"{name}.png", overwrite=True)
        shape, features = ws.classify(result.positions, axis=scene.stretching_axis, triangles=sim.mesh.triangles)
        print(
            f"{name:>12}: {shape!r} at strain {result.strain:.3g}, l = {result.half_length:.4f}, mirror symmetry "
            f"{features['mirror_symmetry']:.2f}; {sim.mesh.n_nodes} nodes on {sim.device}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
