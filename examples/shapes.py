"""Run the wrinkling-shape scenes in examples/shapes/ and write, for each, the run
file, a USD movie (coloured by out-of-plane displacement) and a snapshot PNG, then
name the final shape with the classifier.

    python examples/shapes.py                      # every scene, outputs in runs/shapes/
    python examples/shapes.py --only taco S roll   # some of them
    python examples/shapes.py --device cuda        # on a GPU

Scenes whose `initial` is a run file (e.g. "stretched.h5") start from a run of
the same directory: `stretched.toml` (a stiff sheet stretched at high Ca) runs
first when another scene needs it. Snapshots go to runs/shapes/NAME.png (--docs docs/shapes refreshes the docs).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import warpsheet as ws  # noqa: E402
from warpsheet.analysis.plots import snapshot  # noqa: E402
from warpsheet.io.usd import UsdWriter  # noqa: E402

SCENES = HERE / "shapes"
ORDER = ["stretched", "folded", "taco", "S", "M", "heart", "double-S", "roll", "roll-attempt"]


def scene_paths(only: list[str] | None) -> list[Path]:
    available = {p.stem: p for p in SCENES.glob("*.toml")}
    names = [n for n in ORDER if n in available] + sorted(set(available) - set(ORDER))
    if only:
        unknown = sorted(set(only) - set(available))
        if unknown:
            raise SystemExit(f"unknown scene(s) {', '.join(unknown)}; available: {', '.join(names)}")
        wanted = set(only)
        # Pull in the runs that the chosen scenes start from.
        for name in only:
            initial = ws.Scene.from_toml(available[name]).initial
            if initial.endswith(".h5"):
                wanted.add(Path(initial.split("@")[0]).stem)
        names = [n for n in names if n in wanted]
    return [available[n] for n in names]


def run_one(path: Path, out_dir: Path, docs_dir: Path, device: str | None) -> dict:
    scene = ws.Scene.from_toml(path)
    changes = {}
    if scene.initial != "rest":
        # Initial run files are named relative to the output directory.
        changes["initial"] = str(out_dir / scene.initial)
    if device:
        changes["device"] = device
    scene = scene.replace(**changes) if changes else scene
    name = path.stem
    h5, usd, png = out_dir / f"{name}.h5", out_dir / f"{name}.usdc", docs_dir / f"{name}.png"
    sim = ws.Simulation(scene, log=lambda msg: print(f"  {msg}", file=sys.stderr))
    writer = UsdWriter(usd, sim.mesh.triangles, scene=scene, reference=sim.mesh.vertices, color="displacement",
                       overwrite=True)
    t0 = time.perf_counter()
    result = sim.run(out=h5, overwrite=True, observers=[writer])
    wall = time.perf_counter() - t0
    snapshot(h5, png, overwrite=True)
    shape, features = ws.classify(result.positions, axis=scene.stretching_axis, triangles=sim.mesh.triangles)
    return {
        "scene": name, "shape": shape, "strain": result.strain, "l": result.half_length, "wall_s": wall,
        "lobes": [round(x, 2) for x in features["lobes"]], "mirror": features["mirror_symmetry"],
        "device": sim.device, "nodes": sim.mesh.n_nodes, "h5": h5, "usd": usd, "png": png,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", nargs="+", help="scene names (file stems in examples/shapes/)")
    p.add_argument("--out", default="runs/shapes", help="directory for run files and USD movies")
    p.add_argument("--docs", default=str(HERE.parent / "runs" / "shapes"), help="directory for snapshot PNGs (docs/shapes to refresh the docs)")
    p.add_argument("--device", help="cpu, cuda or cuda:N (overrides the scenes)")
    args = p.parse_args(argv)
    out_dir, docs_dir = Path(args.out), Path(args.docs)
    out_dir.mkdir(parents=True, exist_ok=True)
    docs_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for path in scene_paths(args.only):
        print(f"{path.stem}: running {path}", file=sys.stderr)
        row = run_one(path, out_dir, docs_dir, args.device)
        rows.append(row)
        print(f"{row['scene']:>10}: classified {row['shape']!r} at strain {row['strain']:.3g}, l = {row['l']:.4f}, "
              f"lobes {row['lobes']}, mirror symmetry {row['mirror']:.2f}; {row['nodes']} nodes on {row['device']}, "
              f"{row['wall_s']:.0f} s; wrote {row['usd']} and {row['png']}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
