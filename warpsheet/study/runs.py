"""The runs of a study: one scene into one run file (skipped when finished, resumed when
killed), its row for the results table, and the table itself (HDF5, one dataset per column).
Sweeps and ramps both build on it."""

from __future__ import annotations

import io
import json
import math
import time
import traceback
from pathlib import Path

import h5py
import numpy as np

from warpsheet.analysis.classify import classify
from warpsheet.analysis.viscosity import intrinsic_viscosity
from warpsheet.core.scene import Scene
from warpsheet.io.runfile import RunFileLocked, open_run, read_scene
from warpsheet.io.safeopen import write_bytes
from warpsheet.io.safety import RunFileError, open_checked
from warpsheet.io.table import read_table  # noqa: F401  (the table's reader, kept importable from here)
from warpsheet.runner import BlowUp, Simulation

FINISHED = ("finished", "blew up")  # run-file statuses that are final (a blow-up repeats if rerun)
# Scene fields that become table columns.
SCENE_COLUMNS = ("ca", "kb", "c", "seed", "mesh.n", "perturb", "initial")


def is_finished(path) -> bool:
    """A run file that exists and was closed by a finished run (or a recorded blow-up)."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        with open_checked(path, "r") as f:
            return str(f.attrs.get("status", "")) in FINISHED
    except (OSError, RunFileError):  # not plain data: not finished (run_scene refuses it)
        return False


def classify_state(positions: np.ndarray, axis, triangles) -> tuple[str, dict]:
    """Shape name and features from warpsheet.analysis.classify; "unclassified" (with the error) if it fails."""
    try:
        name, features = classify(positions, axis=axis, triangles=triangles)
    except Exception as exc:  # a classifier bug must not lose the run's row
        return "unclassified", {"error": f"{type(exc).__name__}: {exc}"}
    return str(name), dict(features)


def summarize_run(path) -> dict:
    """The table row of a run file: final l_s, dipole eigenvalues, shape, stop reason, ..."""
    with open_run(path) as f:
        a = f.attrs
        hl = f["observables/half_length"][:]
        eig = f["observables/dipole_eigenvalues"][:]
        dipole = f["observables/dipole"][-1] if f["observables/dipole"].shape[0] else None
        strain = f["observables/strain"][:]
        positions = f["trajectory/positions"][-1] if f["trajectory/positions"].shape[0] else None
        triangles = f["mesh/triangles"][:]
        status = str(a.get("status", "running"))
        row = dict(
            status=status,
            stop_reason=str(a.get("stop_reason", "")),
            error=str(a.get("blowup_cause", "")),
            wall_time=float(a.get("wall_time", math.nan)),
            steps=int(a.get("steps", 0)),
        )
    scene = read_scene(path)
    row.update(_scene_columns(scene))
    row.update(
        half_length=float(hl[-1]) if len(hl) else math.nan,
        strain=float(strain[-1]) if len(strain) else math.nan,
        dipole_eigenvalues=np.asarray(eig[-1] if len(eig) else [math.nan] * 3, dtype=np.float64),
        intrinsic_viscosity=final_viscosity(dipole, scene),
        l_spread=last_window_spread(strain, hl, scene.steady_window),
        steady_tol=scene.steady_tol,
        run_file=str(Path(path).resolve()),
    )
    shape, features = ("", {}) if positions is None else classify_state(positions, scene.stretching_axis, triangles)
    row.update(shape=shape, shape_features=json.dumps(features, default=_json_default))
    return row


def last_window_spread(strain, half_length, window: float) -> float:
    """Spread of l over the last `window` strain, relative to the final l: the steady test's
    measure (warpsheet.runner.SteadyState), so a run that stopped at its strain limit can
    be told settled or still moving. NaN for a run shorter than one window."""
    if len(strain) < 2 or strain[-1] - strain[0] < window:
        return math.nan
    tail = half_length[np.searchsorted(strain, strain[-1] - window * (1 + 1e-9)) :]
    return float((tail.max() - tail.min()) / abs(tail[-1]))


def final_viscosity(dipole, scene: Scene) -> float:
    """[eta] of the sheet in its flow (warpsheet.analysis.viscosity); NaN without a finite dipole."""
    if dipole is None or not np.all(np.isfinite(dipole)):
        return math.nan
    return float(intrinsic_viscosity(dipole, scene.velocity_gradient, scene.ca))


def _scene_columns(scene: Scene) -> dict:
    return {
        "ca": scene.ca,
        "kb": scene.kb,
        "c": scene.c,
        "seed": scene.seed,
        "mesh.n": -1 if scene.mesh.n is None else scene.mesh.n,
        "perturb": scene.perturb,
        "initial": scene.initial,
    }


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    return str(value)


def failed_row(scene: Scene | None, error: BaseException | str, path, wall_time: float) -> dict:
    text = error if isinstance(error, str) else "".join(traceback.format_exception_only(type(error), error)).strip()
    row = dict(
        status="failed",
        stop_reason="failed",
        error=text,
        wall_time=wall_time,
        steps=0,
        half_length=math.nan,
        strain=math.nan,
        dipole_eigenvalues=np.full(3, math.nan),
        intrinsic_viscosity=math.nan,
        run_file=str(path),
        shape="",
        shape_features="{}",
    )
    if scene is not None:
        row.update(_scene_columns(scene))
    return row


ELSEWHERE = "elsewhere"  # the status of a run whose file another process is writing (another sweep)


def elsewhere_row(scene: Scene, error: RunFileLocked, path) -> dict:
    """The row of a run another process is writing: not a failure of this one."""
    return {**failed_row(scene, error, path, 0.0), "status": ELSEWHERE, "stop_reason": ELSEWHERE}


def run_scene(scene: Scene, path, threads: int = 1, allow_costly: bool = False) -> dict:
    """Run one scene into `path` unless that file is already finished; returns its row.
    `allow_costly` lifts core/budget.py's step and pair limits.

    An unfinished file (a run killed mid-way) continues from its last checkpoint, or
    starts again where it cannot; a finished file is never touched. A file another process
    is writing (another sweep on the same output) is left to it: status ELSEWHERE."""
    path = Path(path)
    if is_finished(path):
        return summarize_run(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if path.is_file():
        try:
            open_checked(path, "r").close()
        except RunFileError as exc:  # links or external storage: refused, and kept for a look (not run over)
            return failed_row(scene, exc, path, 0.0)
        except OSError:
            pass  # not readable HDF5 (a run killed while creating it): run it again below
        try:
            Simulation(scene, cpu_threads=threads, allow_costly=allow_costly).run(out=path, progress=False, resume=True)
            return summarize_run(path)
        except BlowUp:
            return summarize_run(path)
        except RunFileLocked as exc:
            return elsewhere_row(scene, exc, path)
        except Exception:  # no usable checkpoint (or another scene): run it again from the start
            pass
    try:
        Simulation(scene, cpu_threads=threads, allow_costly=allow_costly).run(out=path, progress=False, overwrite=True)
    except BlowUp:
        pass  # the run file records the blow-up and the last good state
    except RunFileLocked as exc:
        return elsewhere_row(scene, exc, path)
    except Exception as exc:
        return failed_row(scene, exc, path, time.perf_counter() - t0)
    return summarize_run(path)


def ramp_rows(result, common: dict) -> dict:
    """Table rows of a finished ramp: one per step (and per bisection run), one per bracket."""
    runs = []
    for step in result.steps:
        runs.append(
            {
                **step.row,
                **common,
                "kind": f"ramp-{step.role}",
                "ramp": result.spec.name,
                "step": step.index,
                "run_id": f"{common['job_id']}-{step.role}-{step.index}-{step.value:.9g}",
            }
        )
    brackets = [{**common, **_bracket_row(b, result.spec)} for b in result.brackets]
    return {"runs": runs, "brackets": brackets}


def _bracket_row(b, spec) -> dict:
    return dict(
        ramp=spec.name,
        parameter=spec.parameter,
        below=b.lo,
        above=b.hi,
        from_value=b.from_value,
        to_value=b.to_value,
        from_outcome=b.from_outcome,
        to_outcome=b.to_outcome,
        bisections=b.bisections,
        unsettled=int(b.unsettled),
    )  # 1: the on-branch end was still moving (not sure)


def param_columns(params: dict) -> dict:
    """Grid values that are not already scene columns, as table columns (prefixed grid.)."""
    out = {}
    for key, value in params.items():
        if key in SCENE_COLUMNS or key == "ramp":
            continue
        out[f"grid.{key}"] = (
            value if isinstance(value, (int, float, str)) and not isinstance(value, bool) else json.dumps(value)
        )
    return out


# -- the results table -------------------------------------------------------------


class ResultsTable:
    """Rows keyed by run id (`/runs`) and by bracket (`/brackets`) in one HDF5 file.

    Each column is one dataset (numbers as float64/int64, text as UTF-8,
    dipole eigenvalues as an (R,3) array); read it back with `read_table`."""

    def __init__(self, path, rebuild: bool = False):
        """The table at `path` (empty if there is none). With `rebuild`, a damaged table is
        started again empty instead of refused (`damaged` says why): its rows are read back
        from the run files, which a sweep or ramp does for every finished run anyway."""
        self.path = Path(path)
        self.groups: dict[str, dict[str, dict]] = {"runs": {}, "brackets": {}}
        self.damaged: str | None = None
        if self.path.is_file():
            try:
                for group in self.groups:
                    columns = read_table(self.path, group)
                    if columns:
                        keys = list(columns)
                        for i in range(len(columns[keys[0]])):
                            row = {k: _py(columns[k][i]) for k in keys}
                            self.groups[group][self._key(group, row)] = row
            except (RunFileError, KeyError, TypeError, ValueError) as exc:  # KeyError: a row without its key columns
                if not rebuild:
                    raise RunFileError(
                        str(exc)
                        if isinstance(exc, RunFileError)
                        else f"results table '{self.path}': damaged ({type(exc).__name__}: {exc})"
                    ) from None
                self.damaged = str(exc)
                self.groups = {"runs": {}, "brackets": {}}

    @staticmethod
    def _key(group: str, row: dict) -> str:
        if group == "runs":
            return str(row["run_id"])
        return f"{row['job_id']}:{row['ramp']}:{row['from_value']:.9g}:{row['to_value']:.9g}"

    def upsert(self, result: dict) -> None:
        """Add a job's rows, replacing every earlier row of the same job (a ramp run again with
        other bisections keeps no stale rows)."""
        jobs = {row.get("job_id") for group in self.groups for row in result.get(group, [])} - {None}
        for group, rows in self.groups.items():
            for key in [k for k, row in rows.items() if row.get("job_id") in jobs]:
                del rows[key]
            for row in result.get(group, []):
                rows[self._key(group, row)] = row

    @property
    def runs(self) -> list[dict]:
        return list(self.groups["runs"].values())

    def save(self, attrs: dict | None = None) -> None:
        """Write atomically (built in memory, then committed as every output is: io/safeopen.py);
        a full disk is a StorageError and the table keeps its last version."""
        buffer = io.BytesIO()
        with h5py.File(buffer, "w") as f:
            for group, rows in self.groups.items():
                g = f.create_group(group)
                _write_columns(g, list(rows.values()))
            for key, value in (attrs or {}).items():
                f.attrs[key] = value
        write_bytes(self.path, buffer.getbuffer(), what="results table")


def _py(value):
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _write_columns(group, rows: list[dict]) -> None:
    group.attrs["rows"] = len(rows)
    if not rows:
        return
    keys = []
    for row in rows:
        keys.extend(k for k in row if k not in keys)
    for key in keys:
        values = [row.get(key) for row in rows]
        present = [v for v in values if v is not None]
        if key == "dipole_eigenvalues" or any(isinstance(v, np.ndarray) for v in present):
            data = np.array([np.full(3, np.nan) if v is None else np.asarray(v, dtype=np.float64) for v in values])
            group.create_dataset(key, data=data)
        elif present and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in present):
            group.create_dataset(key, data=np.array([-1 if v is None else v for v in values], dtype=np.int64))
        elif present and all(
            isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) for v in present
        ):
            group.create_dataset(key, data=np.array([np.nan if v is None else v for v in values], dtype=np.float64))
        else:
            group.create_dataset(key, data=["" if v is None else str(v) for v in values], dtype=h5py.string_dtype())
