"""`warpsheet info results.h5`: a sweep's or ramp's results table (warpsheet/io/table.py) as
text, one row per run, or as CSV (`--csv`). Reads the table only: no run file is opened."""

from __future__ import annotations

import csv
import math

import numpy as np

from warpsheet.io.table import read_table

# Scene fields stored as columns (= study/runs.py's SCENE_COLUMNS), and the grid's others (grid.*).
PARAMETERS = ("ca", "kb", "c", "mesh.n", "seed", "perturb", "initial")
# The text table's result columns: (column, heading).
RESULTS = (
    ("status", "status"),
    ("stop_reason", "stop"),
    ("strain", "strain"),
    ("half_length", "l"),
    ("l_spread", "l spread"),
    ("shape", "shape"),
    ("intrinsic_viscosity", "[eta]"),
    ("wall_time", "wall s"),
)
RAMP = (("ramp", "ramp"), ("step", "step"), ("kind", "kind"))
BRACKETS = (
    "ramp",
    "parameter",
    "below",
    "above",
    "from_value",
    "from_outcome",
    "to_value",
    "to_outcome",
    "bisections",
    "unsettled",
)


def _cell(value) -> str:
    if isinstance(value, (float, np.floating)):
        return "-" if math.isnan(value) else f"{float(value):.6g}"
    return str(value)


def _key(value):
    if isinstance(value, (int, float, np.integer, np.floating)):
        return (1, 0.0) if math.isnan(value) else (0, float(value))
    return (0, str(value))


def _parameters(columns: dict) -> list[str]:
    return [k for k in PARAMETERS if k in columns] + sorted(k for k in columns if k.startswith("grid."))


def _order(columns: dict, keys: list[str]) -> list[int]:
    rows = len(next(iter(columns.values())))
    return sorted(range(rows), key=lambda i: tuple(_key(columns[k][i]) for k in keys))


def _varies(column) -> bool:
    return len({_cell(v) for v in column}) > 1


def _aligned(headings: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(h), *(len(r[j]) for r in rows)) for j, h in enumerate(headings)]
    return ["  ".join(text.ljust(w) for text, w in zip(line, widths)).rstrip() for line in [headings, *rows]]


def table_text(path) -> str:
    """The runs (parameters that differ between rows, then status, stop reason, final strain,
    l, its spread over the last steady window, shape, [eta], wall time), the parameters that
    all rows share, each failure's error, and a ramp's branch ends."""
    runs = read_table(path, "runs")
    lines = [f"results table: {path}"]
    if not runs:
        return "\n".join(lines + ["runs: none"])
    params = _parameters(runs)
    shown = [k for k in params if _varies(runs[k])] or params[:1]
    same = [k for k in params if k not in shown]
    ramp = [(k, h) for k, h in RAMP if k in runs and _varies(runs[k])]
    result = [(k, h) for k, h in RESULTS if k in runs]
    order = _order(runs, shown + [k for k, _ in ramp])
    status = [str(s) for s in runs.get("status", [])]
    counts = {s: status.count(s) for s in dict.fromkeys(status)}
    lines.append(f"runs: {len(order)} (" + ", ".join(f"{n} {s}" for s, n in counts.items()) + ")")
    if same:
        lines.append("in every row: " + ", ".join(f"{k} = {_cell(runs[k][0])}" for k in same))
    headings = [*shown, *(h for _, h in ramp), *(h for _, h in result)]
    keys = [*shown, *(k for k, _ in ramp), *(k for k, _ in result)]
    lines.extend(_aligned(headings, [[_cell(runs[k][i]) for k in keys] for i in order]))
    for i in order:
        if "error" in runs and str(runs["error"][i]):
            error = " ".join(str(runs["error"][i]).split())  # one line per failure
            lines.append(f"error ({', '.join(f'{k} = {_cell(runs[k][i])}' for k in shown)}): {error}")
    brackets = read_table(path, "brackets")
    if brackets:
        keys = [k for k in BRACKETS if k in brackets]
        lines.append(f"branch ends: {len(next(iter(brackets.values())))}")
        order = _order(brackets, [k for k in ("ramp", "below") if k in brackets])
        lines.extend(_aligned(keys, [[_cell(brackets[k][i]) for k in keys] for i in order]))
    return "\n".join(lines)


def table_csv(path, stream) -> None:
    """Every column of /runs as CSV on `stream`, one row per run in the order of `table_text`:
    the parameters first, `dipole_eigenvalues` as dipole_eigenvalue_1..3; numbers in full
    (they read back exactly), NaN as empty."""
    runs = read_table(path, "runs")
    writer = csv.writer(stream, lineterminator="\n")
    if not runs:
        return
    params = _parameters(runs)
    keys = params + [k for k in runs if k not in params]
    headings = []
    for k in keys:
        stem = "dipole_eigenvalue" if k == "dipole_eigenvalues" else k  # as in a run's observables CSV
        headings += [f"{stem}_{j + 1}" for j in range(runs[k].shape[1])] if runs[k].ndim == 2 else [k]
    writer.writerow(headings)
    shown = [k for k in params if _varies(runs[k])] or params[:1]
    for i in _order(runs, shown + [k for k, _ in RAMP if k in runs and _varies(runs[k])]):
        row = []
        for k in keys:
            row += [_full(v) for v in runs[k][i]] if runs[k].ndim == 2 else [_full(runs[k][i])]
        writer.writerow(row)


def _full(value) -> str:
    if isinstance(value, (float, np.floating)):
        return "" if math.isnan(value) else repr(float(value))
    if isinstance(value, np.integer):
        return str(int(value))
    return str(value)
