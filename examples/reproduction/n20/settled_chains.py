"""Why settled folds miss the steady test: rim contact, and the steady test replayed on recorded chains.

For each chain of `steady_continue.py` (its OUT/steady_continue.json), this reads every leg's
saved frames and
- replays the steady test of `warpsheet.runner.SteadyState` (this checkout's), with the chain's own
  tolerance and window, to give the strain where it would have stopped and l there (the
  recorded stop is that of the rule the runs were made with);
- counts, in the last frame, the node pairs in contact: within 1 % of the repulsion's range s
  (r < 1.01 s) and not excluded from it (farther apart than `exclusion_rings` in the mesh
  graph). At r = s the truncated Lennard-Jones force jumps from 24 phi0 / s to zero, so pairs
  held there make the force dipole chatter;
- measures that chatter: the scatter (root mean square about the least-squares line) of the
  largest dipole eigenvalue over the last window, relative to it.

    python examples/reproduction/n20/settled_chains.py out/n20/map_low_kb0.001_seed1 \\
        out/n20/map_low_kb0.001_seeds23 --table docs/stability/n20/settled-chains.md
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import h5py
import numpy as np

from warpsheet.analysis.contacts import rms_about_line, touching_pairs
from warpsheet.core.mesh import SheetMesh
from warpsheet.io.runfile import read_scene
from warpsheet.runner import SteadyState


def chain_frames(chain: list[dict]):
    """(strain since rest, l, dipole eigenvalues, positions) of every saved frame, legs joined
    (each leg's first frame is the previous leg's last, so it is skipped)."""
    for index, leg in enumerate(chain):
        if leg.get("status") == "failed":
            continue
        with h5py.File(leg["file"], "r") as f:
            strain = f["observables/strain"][:]
            start = leg["total_strain"] - strain[-1]
            half_length = f["observables/half_length"][:]
            eigenvalues = f["observables/dipole_eigenvalues"][:]
            positions = f["trajectory/positions"]
            for k in range(0 if index == 0 else 1, len(strain)):
                yield start + strain[k], float(half_length[k]), eigenvalues[k], positions[k]


def chain_row(stem: str, entry: dict) -> dict:
    chain = entry["chain"]
    scene = read_scene(Path(chain[-1]["file"]))  # a leg's steady test (the first run may have none)
    window = max(1, round(scene.steady_window / scene.output_every))
    detector = SteadyState(scene.steady_tol, window)
    replayed = last = None
    for strain, half_length, eigenvalues, positions in chain_frames(chain):
        if detector.update(half_length, eigenvalues, positions) and replayed is None:
            replayed = (strain, half_length)
        last = positions
    recent = np.array(detector.history)[:, -1]  # the largest dipole eigenvalue over the last window
    with h5py.File(chain[-1]["file"], "r") as f:
        mesh = SheetMesh(f["mesh/reference"][:], f["mesh/triangles"][:])
    end = chain[-1]
    return {
        "stem": stem,
        "ca": scene.ca,
        "kb": scene.kb,
        "seed": scene.seed,
        "shape": end["shape"],
        "recorded": (end["stop_reason"], end["total_strain"]),
        "l_end": end["l"],
        "replayed": replayed,
        "touching": touching_pairs(last, mesh, scene.sigma, scene.exclusion_rings),
        "scatter": rms_about_line(recent) / abs(recent[-1]),
        "tol": scene.steady_tol,
    }


def table(rows: list[dict]) -> str:
    lines = [
        "| Ca | KB | seed | final shape | recorded stop, at strain | replayed (current rule): stop at strain, l there "
        "| l at the chain's end | pairs at contact (last frame) | scatter of the largest dipole eigenvalue / tol |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: (r["kb"], r["ca"], r["seed"])):
        replayed = "strain limit" if r["replayed"] is None else f"{r['replayed'][0]:.4g}, {r['replayed'][1]:.7f}"
        lines.append(
            f"| {r['ca']:g} | {r['kb']:g} | {r['seed']} | {r['shape']} | {r['recorded'][0]}, "
            f"{r['recorded'][1]:.4g} | {replayed} | {r['l_end']:.7f} | {r['touching']} | "
            f"{r['scatter'] / r['tol']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dirs", nargs="+", type=Path, help="steady_continue.py --out folders")
    p.add_argument("--table", type=Path, default=None, help="also write the markdown table here")
    args = p.parse_args(argv)
    missing = [str(d) for d in args.dirs if not (d / "steady_continue.json").is_file()]
    if missing:
        p.error(f"dirs: no steady_continue.json in {', '.join(missing)}")
    rows = []
    for folder in args.dirs:
        for stem, entry in json.loads((folder / "steady_continue.json").read_text()).items():
            rows.append(chain_row(stem, entry))
    text = (
        f"Written by `python examples/reproduction/n20/settled_chains.py {' '.join(str(d) for d in args.dirs)}`: "
        "each steady_continue.py chain's recorded stop, the steady test of `warpsheet.runner.SteadyState` of this "
        "checkout replayed over its saved frames (legs joined), the node pairs in rim contact in its last frame, "
        "and the scatter of its largest dipole eigenvalue over the last window.\n\n" + table(rows)
    )
    recorded = sum(r["recorded"][0] == "steady" for r in rows)
    replayed = sum(r["replayed"] is not None for r in rows)
    text += (
        f"\n{len(rows)} chains: {recorded} passed the steady test they ran with; replayed with the current "
        f"rule, {replayed} pass.\n"
    )
    print(text, end="")
    if args.table is not None:
        args.table.parent.mkdir(parents=True, exist_ok=True)
        args.table.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
