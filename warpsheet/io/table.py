"""Results tables (a sweep's or a ramp's `results.h5`, written by study/runs.py's
ResultsTable): read back without the engine, so `warpsheet info results.h5` answers fast.

Layout: groups /runs (one row per run) and /brackets (a ramp's branch ends), one dataset per
column, all of one length, group attribute `rows`: numbers as float64 or int64 (-1 or NaN
where a row has none), text as UTF-8, `dipole_eigenvalues` as an (R, 3) array.
"""

from __future__ import annotations

import h5py
import numpy as np

from warpsheet.io.safety import RunFileError, open_checked, unwritten_part

GROUPS = ("runs", "brackets")


def is_results_table(path) -> bool:
    """True for a readable HDF5 file laid out as a results table (no run file's scene, a
    /runs group with its row count); False for anything else, which the run-file reader then
    names (missing, not HDF5, not plain data, ...)."""
    try:
        with open_checked(path, "r") as f:
            runs = f.get("runs")  # open_checked has refused links
            return "scene" not in f.attrs and isinstance(runs, h5py.Group) and "rows" in runs.attrs
    except (OSError, RunFileError):
        return False


def read_table(path, group: str = "runs") -> dict[str, np.ndarray]:
    """Columns of a results table as NumPy arrays (text as str); {} if the group is empty.
    A table that is not readable HDF5, or whose columns are not datasets of one length, is a
    RunFileError naming it."""
    where = f"results table '{path}'"
    try:
        with open_checked(path, "r") as f:  # refuses links and external storage (RunFileError)
            if group not in f:
                return {}
            g = f[group]
            if not isinstance(g, h5py.Group):
                raise RunFileError(f"{where}: /{group} is not a group (the file is damaged)")
            out = {}
            for key, ds in g.items():
                if not isinstance(ds, h5py.Dataset) or ds.ndim == 0:
                    raise RunFileError(f"{where}: /{group}/{key} is not a column (the file is damaged)")
                problem = unwritten_part(ds)
                if problem:
                    raise RunFileError(f"{where}: /{group}/{key} {problem} (the file is damaged)")
                data = ds[()]
                if ds.dtype.kind in "OS":
                    data = np.array([v.decode() if isinstance(v, bytes) else str(v) for v in data], dtype=object)
                out[key] = data
    except OSError as exc:  # not HDF5, truncated, a damaged chunk
        raise RunFileError(f"{where}: not a readable HDF5 file ({str(exc).splitlines()[0][:160]})") from None
    lengths = {len(column) for column in out.values()}
    if len(lengths) > 1:
        raise RunFileError(
            f"{where}: the columns of /{group} have different lengths {sorted(lengths)} (the file is damaged)"
        )
    return out
