"""Continue the stiff-ramp runs next to the critical capillary numbers that had
not settled by the ramp's strain limit (critical slowing down), so that each
bracket says what the sheet finally does there.

Every ramp step or bisection run of `stiff_ramps` that stopped on the strain
limit with Ca within `--window` of a bracket is continued from its last state
for `--strain` more strain (same scene otherwise), one Dask task each, into
OUT/stiff_extensions; the table is OUT/stiff_extensions/results.h5.

    python examples/reproduction/extend_critical.py --data out/reproduction --workers 2
"""

from __future__ import annotations

import argparse
import glob
import sys
from pathlib import Path

from warpsheet.io.runfile import read_scene
from warpsheet.study.ramp import load_manifest
from warpsheet.study.runs import ResultsTable, run_scene


def unsettled_near_brackets(data: Path, window: float) -> list[tuple[str, str]]:
    """(run file, label) of strain-limited runs next to a bracket."""
    found = []
    for d in sorted(glob.glob(str(data / "stiff_ramps" / "ramps" / "*"))):
        res = load_manifest(d)
        if res is None:
            continue
        for s in res.steps:
            near = any(b.lo - window <= s.value <= b.hi + window for b in res.brackets)
            if near and s.row.get("stop_reason") == "strain":
                found.append((s.path, f"{Path(d).name.split('__')[0]}_ca={s.value:.6g}"))
    return found


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="out/reproduction")
    p.add_argument("--strain", type=float, default=40.0)
    p.add_argument(
        "--window", type=float, default=1e-9, help="Ca distance from a bracket end that counts as next to it"
    )
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    data = Path(args.data).resolve()
    out = data / "stiff_extensions"
    out.mkdir(parents=True, exist_ok=True)
    todo = unsettled_near_brackets(data, args.window)
    print(f"{len(todo)} unsettled runs next to brackets", file=sys.stderr)
    scenes, paths = [], []
    for path, label in todo:
        scenes.append(read_scene(path).replace(initial=path, strain=args.strain))
        paths.append(str(out / f"{label}.h5"))
    from dask.distributed import as_completed
    from tqdm import tqdm

    from warpsheet.study.sweep import _connect  # a LocalCluster whose workers have private Warp caches

    table = ResultsTable(out / "results.h5")
    client, cluster = _connect(None, args.workers, True, lambda msg: print(msg, file=sys.stderr))
    with cluster, client:
        futures = client.map(run_scene, scenes, paths, pure=False)
        source = {f.key: src for f, (src, _) in zip(futures, todo)}
        for future in tqdm(as_completed(futures), total=len(futures), unit="run"):
            row = future.result()
            row.update(run_id=Path(row["run_file"]).stem, continued_from=source[future.key], kind="extension")
            table.upsert({"runs": [row]})
            table.save()
            print(
                f"{Path(row['run_file']).stem}: {row['stop_reason']} at +{row['strain']:.3g} strain, "
                f"l={row['half_length']:.4f}",
                file=sys.stderr,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
