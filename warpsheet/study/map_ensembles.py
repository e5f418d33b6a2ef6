"""Result files of ensemble runs of the stability maps' nonlinear runs.

A map ensemble (examples/reproduction/n20/gpu_ensemble.py --map) writes OUT.json: its step,
steps, wall time, machine and, per sheet (Ca, KB, seed), its trajectory, stop reason, strain,
half-length and final shape; a later leg carries every sheet on from the last one. This module
joins the legs of several such files (`map_finals`), describes them (`step_text`, `stems`) and
makes them smaller without changing their numbers (`thin_trajectories`, `trim_steady`).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import h5py

MAP_RUN_STRAIN = 20.0  # the strain of the maps' nonlinear runs: each sheet's shape there is kept too

Cell = tuple[float, float, int]  # (Ca, KB, seed)


def shape_key(strain: float = MAP_RUN_STRAIN) -> str:
    """The field of OUT.json that holds a sheet's shape at `strain`."""
    return f"shape_at_strain_{strain:g}"


def map_finals(paths, shape_at: float = MAP_RUN_STRAIN) -> tuple[dict[Cell, dict], list[dict]]:
    """The sheets of map OUT.json files given first to last (several ensembles, and the legs of
    each): (Ca, KB, seed) -> its row of the last file that has it (final shape, stop, strain, l)
    with `file` (that file's name), its shape at strain `shape_at` from the first file that has
    it, and `first_steady`, the strain where it first passed the steady test (a later leg starts
    it again and passes a window later), or None; and the files' reports, for their steps, wall
    time and device. ValueError for a file that is not of a map ensemble."""
    at = shape_key(shape_at)
    reports = [json.loads(Path(path).read_text()) for path in paths]
    finals: dict[Cell, dict] = {}
    for path, report in zip(paths, reports):
        if not report.get("map"):
            raise ValueError(f"{path}: not a --map run of gpu_ensemble.py")
        for row in report["results"]:
            key = (float(row["ca"]), float(row["kb"]), int(row["seed"]))
            early = finals.get(key, {**row, "first_steady": None})
            first = early["first_steady"]
            if first is None and row["stop"] == "steady":
                first = float(row["strain"])
            finals[key] = {**row, "file": Path(path).name, at: early.get(at), "first_steady": first}
    return finals, reports


def step_text(reports: list[dict]) -> str:
    """The RK4 step of OUT.json reports: one value, or their range."""
    low, high = min(r["dt"] for r in reports), max(r["dt"] for r in reports)
    return f"{low:.3g}" if math.isclose(low, high, rel_tol=1e-9) else f"{low:.3g} to {high:.3g}"


def stems(paths) -> str:
    """The files' stems, their common start written once: 'run{, _more, _more2}'; else 'a + b'."""
    names = [Path(path).stem for path in paths]
    common = os.path.commonprefix(names) if len(names) > 1 else ""
    return f"{common}{{{', '.join(name[len(common) :] for name in names)}}}" if common else " + ".join(names)


def thin_trajectories(every: float, src: str | Path, dst: str | Path) -> Path:
    """Copy OUT.json `src` to `dst` keeping about one trajectory point per `every` strain, and
    each sheet's last point (where it stopped): the numbers of its results are unchanged."""
    src, dst = Path(src), Path(dst)
    report = json.loads(src.read_text())
    for row in report["results"]:
        points = row["trajectory"]
        if len(points) > 1:
            spacing = (points[-1][0] - points[0][0]) / (len(points) - 1)
            stride = max(1, round(every / spacing)) if spacing > 0 else 1
            row["trajectory"] = points[:-1:stride] + points[-1:]
    report["trajectory_thinned_to_strain"] = every
    dst.write_text(json.dumps(report, indent=1, default=float))
    return dst


def trim_steady(src: str | Path, dst: str | Path) -> list[Path]:
    """Copy every steady-*.h5 run file of folder `src` into folder `dst` with its mesh,
    attributes and last frame only: a map run starts from that frame (`read_frame`), and the
    copy is a small fraction of the size. FileNotFoundError where `src` has none."""
    src, dst = Path(src), Path(dst)
    paths = sorted(src.glob("steady-*.h5"))
    if not paths:
        raise FileNotFoundError(f"no steady-*.h5 in {src}")
    dst.mkdir(parents=True, exist_ok=True)
    written = []
    for path in paths:
        with h5py.File(path) as f, h5py.File(dst / path.name, "w") as g:
            g.attrs.update(dict(f.attrs))
            f.copy("mesh", g)
            for group in ("observables", "trajectory"):
                for name, data in f[group].items():
                    g.create_dataset(f"{group}/{name}", data=data[-1:])
        written.append(dst / path.name)
    return written
