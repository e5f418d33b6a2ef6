"""Parameter sweeps on Dask distributed: one simulation (or one Ca ramp) per task,
one results table, resumable.

A sweep file is a scene (the same keys as `warpsheet run`) plus

    [grid]                      # lists over any scene fields; every combination runs
    ca = [0.1, 0.2, 0.3]
    kb = [1e-3, 3e-4]
    "mesh.n" = [8, 10]          # or a [grid.mesh] table with n = [...]

    [[ramp]]                    # optional: a list of quasi-static ramps (see warpsheet.ramp);
    name = "up"                 # with a grid, every grid point runs every ramp
    ca = [0.1, 0.2, 0.3]

    [sweep]                     # optional: workers = 2

Every run writes its own run file under OUT/runs (ramps under OUT/ramps/NAME),
named by its parameters and a hash of its full scene. OUT/results.h5 holds the
table `/runs` (one dataset per column: parameters, final half-length l_s, dipole
eigenvalues, classified shape, stop reason, status, error, run time, run file)
and `/brackets` (branch ends found by ramps). A run whose file is finished is
never run again (nor overwritten): its row is read back from the file, so a
sweep that was stopped resumes where it was, and a deleted table is rebuilt.
A run that fails is recorded with its error and the others go on; failed runs
are tried again by the next invocation.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from .scene import Scene, SceneError

TABLE_NAME = "results.h5"
FINISHED = ("finished", "blew up")  # run-file statuses that are final (a blow-up repeats if rerun)
# Columns every run row has, from the run's own scene (grid keys beyond these get their own column).
SCENE_COLUMNS = ("ca", "kb", "c", "seed", "mesh.n", "perturb", "initial")
SWEEP_OPTIONS = ("workers", "threads_per_run")


# -- the sweep file --------------------------------------------------------------


@dataclasses.dataclass
class SweepSpec:
    """A parsed sweep file: base scene data, grid axes, ramps and options."""

    base: dict
    grid: dict[str, list]
    ramps: list[dict]
    options: dict
    source: Path

    def points(self) -> list[dict]:
        """Every combination of the grid values, in file order ([{}] without a grid)."""
        keys = list(self.grid)
        return [dict(zip(keys, combo)) for combo in itertools.product(*(self.grid[k] for k in keys))]


def load_sweep(path, overrides: list[str] | None = None, device: str | None = None) -> SweepSpec:
    """Read and check a sweep file; errors name the field (SceneError)."""
    from .scene import apply_overrides

    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SceneError(f"sweep file '{path}': no such file") from None
    data = Scene.parse_toml_text(text, source=str(path))
    grid = _flatten_grid(data.pop("grid", {}))
    ramps = data.pop("ramp", [])
    if isinstance(ramps, dict):
        ramps = [ramps]
    if not isinstance(ramps, list) or not all(isinstance(r, dict) for r in ramps):
        raise SceneError("sweep.ramp: must be a table or a list of tables ([[ramp]])")
    options = data.pop("sweep", {})
    unknown = sorted(set(options) - set(SWEEP_OPTIONS))
    if unknown:
        raise SceneError(f"sweep.{unknown[0]}: unknown option; allowed: {', '.join(SWEEP_OPTIONS)}")
    base = _resolve_paths(data, path.parent)
    base = _resolve_paths(apply_overrides(base, overrides or []), Path.cwd())  # --set paths: relative to here
    if device is not None:
        base["device"] = device
    Scene.from_dict(base)  # the base scene alone must be valid
    fields = {f.name for f in dataclasses.fields(Scene)}
    for key, values in grid.items():
        if key not in fields and key not in ("mesh.n", "mesh.file"):
            raise SceneError(f"grid.{key}: not a scene field; allowed keys are {', '.join(sorted(fields))}, mesh.n, mesh.file")
        if not isinstance(values, list) or not values:
            raise SceneError(f"grid.{key} = {values!r}: must be a non-empty list of values")
    from .ramp import RampSpec

    names = []
    for i, r in enumerate(ramps):
        spec = RampSpec.from_dict(r, field=f"ramp[{i}]")
        names.append(spec.name)
    if len(set(names)) != len(names):
        raise SceneError(f"sweep.ramp: ramp names must differ (got {names})")
    spec = SweepSpec(base, grid, ramps, options, path)
    for point in spec.points():  # validate every grid point before anything runs
        scene_for(spec, point)
    return spec


def _flatten_grid(grid, prefix="") -> dict:
    if not isinstance(grid, dict):
        raise SceneError("sweep.grid: must be a table of lists")
    flat = {}
    for key, value in grid.items():
        if isinstance(value, dict):
            flat.update(_flatten_grid(value, prefix=f"{prefix}{key}."))
        else:
            flat[prefix + key] = value
    return flat


def _resolve_paths(data: dict, root: Path) -> dict:
    """Paths in a sweep file (initial run files, mesh files) are relative to that file."""
    data = dict(data)
    initial = data.get("initial")
    if isinstance(initial, str):
        data["initial"] = resolve_initial(initial, root)
    mesh = data.get("mesh")
    if isinstance(mesh, dict) and isinstance(mesh.get("file"), str) and not Path(mesh["file"]).is_absolute():
        data["mesh"] = {**mesh, "file": str((root / mesh["file"]).resolve())}
    return data


def resolve_initial(initial: str, root: Path) -> str:
    """Make the run-file part of an `initial` value (RUN.h5, RUN.h5@S, mode:RUN.h5#k) absolute."""
    m = re.fullmatch(r"((?:[a-z]+:)?)(.+?\.h5)(.*)", initial)
    if not m or Path(m.group(2)).is_absolute():
        return initial
    return f"{m.group(1)}{(root / m.group(2)).resolve()}{m.group(3)}"


def with_value(data: dict, key: str, value) -> dict:
    """Scene data with one (possibly mesh.*) field replaced."""
    data = dict(data)
    if key.startswith("mesh."):
        data["mesh"] = {key.split(".", 1)[1]: value}
    else:
        data[key] = value
    return data


def scene_for(spec: SweepSpec, point: dict) -> Scene:
    data = spec.base
    for key, value in point.items():
        if key in ("initial", "mesh.file") and isinstance(value, str):
            value = resolve_initial(value, spec.source.parent) if key == "initial" else str((spec.source.parent / value).resolve())
        data = with_value(data, key, value)
    try:
        return Scene.from_dict(data)
    except SceneError as exc:
        where = ", ".join(f"{k}={v!r}" for k, v in point.items())
        raise SceneError(f"sweep grid point ({where}): {exc}") from None


# -- planning -------------------------------------------------------------------


def label_for(point: dict) -> str:
    """A readable file-name stem from grid values (key=value joined by _)."""
    if not point:
        return "base"
    parts = []
    for key, value in point.items():
        text = Path(value).stem if isinstance(value, str) and value.endswith(".h5") else f"{value:.6g}" if isinstance(value, float) else str(value)
        parts.append(f"{key.replace('mesh.', '')}={text}")
    return re.sub(r"[^A-Za-z0-9=._+-]", "-", "_".join(parts))[:120]


def run_id_for(scene_toml: str, ramp: dict | None = None) -> str:
    text = scene_toml + ("" if ramp is None else json.dumps(ramp, sort_keys=True))
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def plan(spec: SweepSpec, out: Path) -> list[dict]:
    """One job per grid point (or per grid point and ramp): plain dicts, cheap to ship to workers."""
    jobs = []
    for point in spec.points():
        scene = scene_for(spec, point)
        toml = scene.to_toml()
        label = label_for(point)
        if not spec.ramps:
            rid = run_id_for(toml)
            jobs.append(dict(kind="run", job_id=rid, label=label, params=point, scene_toml=toml,
                             path=_existing(out / "runs", rid, ".h5") or str(out / "runs" / f"{label}__{rid}.h5")))
        for ramp in spec.ramps:
            rid = run_id_for(toml, ramp)
            name = ramp.get("name", "ramp")
            jobs.append(dict(kind="ramp", job_id=rid, label=f"{name}_{label}", params={**point, "ramp": name},
                             scene_toml=toml, ramp=ramp,
                             path=_existing(out / "ramps", rid, "") or str(out / "ramps" / f"{name}_{label}__{rid}")))
    return jobs


def _existing(directory: Path, run_id: str, suffix: str) -> str | None:
    """The output of this exact scene from an earlier invocation, whatever its label was then
    (a grid axis added to the sweep file renames the files, not the runs)."""
    found = sorted(directory.glob(f"*__{run_id}{suffix}")) if directory.is_dir() else []
    return str(found[0]) if found else None


# -- one run ----------------------------------------------------------------------


def is_finished(path) -> bool:
    """A run file that exists and was closed by a finished run (or a recorded blow-up)."""
    import h5py

    path = Path(path)
    if not path.is_file():
        return False
    try:
        with h5py.File(path, "r") as f:
            return str(f.attrs.get("status", "")) in FINISHED
    except OSError:
        return False


def classify_state(positions: np.ndarray, axis, triangles) -> tuple[str, dict]:
    """Shape name and features from warpsheet.classify; "unclassified" (with the error) if it fails."""
    from .classify import classify

    try:
        name, features = classify(positions, axis=axis, triangles=triangles)
    except Exception as exc:  # a classifier bug must not lose the run's row
        return "unclassified", {"error": f"{type(exc).__name__}: {exc}"}
    return str(name), dict(features)


def summarize_run(path) -> dict:
    """The table row of a run file: final l_s, dipole eigenvalues, shape, stop reason, ..."""
    from .io import open_run, read_scene

    with open_run(path) as f:
        a = f.attrs
        hl = f["observables/half_length"][:]
        eig = f["observables/dipole_eigenvalues"][:]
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
        run_file=str(Path(path).resolve()),
    )
    shape, features = ("", {}) if positions is None else classify_state(positions, scene.stretching_axis, triangles)
    row.update(shape=shape, shape_features=json.dumps(features, default=_json_default))
    return row


def _scene_columns(scene: Scene) -> dict:
    return {"ca": scene.ca, "kb": scene.kb, "c": scene.c, "seed": scene.seed,
            "mesh.n": -1 if scene.mesh.n is None else scene.mesh.n, "perturb": scene.perturb, "initial": scene.initial}


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    return str(value)


def failed_row(scene: Scene | None, error: BaseException | str, path, wall_time: float) -> dict:
    text = error if isinstance(error, str) else "".join(traceback.format_exception_only(type(error), error)).strip()
    row = dict(status="failed", stop_reason="failed", error=text, wall_time=wall_time, steps=0, half_length=math.nan,
               strain=math.nan, dipole_eigenvalues=np.full(3, math.nan), run_file=str(path), shape="", shape_features="{}")
    if scene is not None:
        row.update(_scene_columns(scene))
    return row


def run_scene(scene: Scene, path, threads: int = 1) -> dict:
    """Run one scene into `path` unless that file is already finished; returns its row.

    An unfinished file (a run killed mid-way) continues from its last checkpoint, or
    starts again where it cannot; a finished file is never touched."""
    from .simulation import BlowUp, Simulation

    path = Path(path)
    if is_finished(path):
        return summarize_run(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if path.is_file():
        try:
            Simulation(scene, cpu_threads=threads).run(out=path, progress=False, resume=True)
            return summarize_run(path)
        except BlowUp:
            return summarize_run(path)
        except Exception:  # no usable checkpoint (or another scene): run it again from the start
            pass
    try:
        Simulation(scene, cpu_threads=threads).run(out=path, progress=False, overwrite=True)
    except BlowUp:
        pass  # the run file records the blow-up and the last good state
    except Exception as exc:
        return failed_row(scene, exc, path, time.perf_counter() - t0)
    return summarize_run(path)


def _scene_from_toml(text: str) -> Scene:
    return Scene.from_dict(Scene.parse_toml_text(text))


def run_job(job: dict) -> dict:
    """A Dask task: run one job; returns {"runs": [rows], "brackets": [rows]}. Never raises."""
    t0 = time.perf_counter()
    common = dict(job_id=job["job_id"], label=job["label"], **_param_columns(job["params"]))
    threads = int(job.get("threads", 1))
    try:
        scene = _scene_from_toml(job["scene_toml"])
    except Exception as exc:
        return {"runs": [{**failed_row(None, exc, job["path"], 0.0), **common, "kind": job["kind"], "run_id": job["job_id"]}],
                "brackets": []}
    if job["kind"] == "run":
        row = run_scene(scene, job["path"], threads=threads)
        return {"runs": [{**row, **common, "kind": "run", "ramp": "", "step": -1, "run_id": job["job_id"]}], "brackets": []}
    from .ramp import RampSpec, run_ramp

    try:
        spec = RampSpec.from_dict(job["ramp"])
        result = run_ramp(scene, spec, job["path"], threads=threads)
    except Exception as exc:
        return {"runs": [{**failed_row(scene, exc, job["path"], time.perf_counter() - t0), **common,
                          "kind": "ramp", "ramp": job["params"].get("ramp", ""), "step": -1, "run_id": job["job_id"]}],
                "brackets": []}
    return ramp_rows(result, common)


def ramp_rows(result, common: dict) -> dict:
    """Table rows of a finished ramp: one per step (and per bisection run), one per bracket."""
    runs = []
    for step in result.steps:
        runs.append({**step.row, **common, "kind": f"ramp-{step.role}", "ramp": result.spec.name, "step": step.index,
                     "run_id": f"{common['job_id']}-{step.role}-{step.index}-{step.value:.9g}"})
    brackets = [{**common, **_bracket_row(b, result.spec)} for b in result.brackets]
    return {"runs": runs, "brackets": brackets}


def _bracket_row(b, spec) -> dict:
    return dict(ramp=spec.name, parameter=spec.parameter, below=b.lo, above=b.hi, from_value=b.from_value,
                to_value=b.to_value, from_outcome=b.from_outcome, to_outcome=b.to_outcome, bisections=b.bisections)


def _param_columns(params: dict) -> dict:
    """Grid values that are not already scene columns, as table columns (prefixed grid.)."""
    out = {}
    for key, value in params.items():
        if key in SCENE_COLUMNS or key == "ramp":
            continue
        out[f"grid.{key}"] = value if isinstance(value, (int, float, str)) and not isinstance(value, bool) else json.dumps(value)
    return out


def finished_result(job: dict) -> dict | None:
    """The rows of a job whose runs are all finished (read back from files), else None."""
    if job["kind"] == "run":
        if not is_finished(job["path"]):
            return None
        return run_job(job)  # reads the finished file; runs nothing
    from .ramp import load_manifest

    manifest = load_manifest(job["path"])
    if manifest is None or not manifest.complete:
        return None
    common = dict(job_id=job["job_id"], label=job["label"], **_param_columns(job["params"]))
    return ramp_rows(manifest, common)


# -- the results table -------------------------------------------------------------


class ResultsTable:
    """Rows keyed by run id (`/runs`) and by bracket (`/brackets`) in one HDF5 file.

    Each column is one dataset (numbers as float64/int64, text as UTF-8,
    dipole eigenvalues as an (R,3) array); read it back with `read_table`."""

    def __init__(self, path):
        self.path = Path(path)
        self.groups: dict[str, dict[str, dict]] = {"runs": {}, "brackets": {}}
        if self.path.is_file():
            for group in self.groups:
                columns = read_table(self.path, group)
                if columns:
                    keys = list(columns)
                    for i in range(len(columns[keys[0]])):
                        row = {k: _py(columns[k][i]) for k in keys}
                        self.groups[group][self._key(group, row)] = row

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
        """Write atomically (a temporary file renamed over the table)."""
        import h5py

        tmp = self.path.with_suffix(".h5.tmp")
        with h5py.File(tmp, "w") as f:
            for group, rows in self.groups.items():
                g = f.create_group(group)
                _write_columns(g, list(rows.values()))
            for key, value in (attrs or {}).items():
                f.attrs[key] = value
        os.replace(tmp, self.path)


def _py(value):
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _write_columns(group, rows: list[dict]) -> None:
    import h5py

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
        elif present and all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) for v in present):
            group.create_dataset(key, data=np.array([np.nan if v is None else v for v in values], dtype=np.float64))
        else:
            group.create_dataset(key, data=["" if v is None else str(v) for v in values], dtype=h5py.string_dtype())


def read_table(path, group: str = "runs") -> dict[str, np.ndarray]:
    """Columns of a results table as NumPy arrays (text as str); {} if the group is empty."""
    import h5py

    with h5py.File(path, "r") as f:
        if group not in f:
            return {}
        g = f[group]
        out = {}
        for key, ds in g.items():
            data = ds[()]
            if ds.dtype.kind in "OS":
                data = np.array([v.decode() if isinstance(v, bytes) else str(v) for v in data], dtype=object)
            out[key] = data
        return out


# -- running a sweep on Dask -------------------------------------------------------


@dataclasses.dataclass
class SweepSummary:
    table: Path
    planned: int
    skipped: int
    ran: int
    failed: int
    wall_time: float


def _private_warp_cache_plugin():
    """A Dask worker plugin: each worker compiles into its own Warp cache directory
    (named after the worker, so it is reused next time), because processes compiling
    into one cache at the same moment can race."""
    from dask.distributed import WorkerPlugin

    class PrivateWarpCache(WorkerPlugin):
        name = "warpsheet-private-warp-cache"

        def setup(self, worker):
            import warp

            if warp.config.kernel_cache_dir is not None:
                return  # Warp already runs in this process (an in-process worker): its cache is fixed
            base = os.environ.get("WARP_CACHE_PATH") or os.path.expanduser("~/.cache/warpsheet-warp")
            if os.path.basename(base).startswith("dask-worker-"):
                base = os.path.dirname(base)
            name = re.sub(r"[^A-Za-z0-9_.-]", "_", str(worker.name))
            private = os.path.join(base, f"dask-worker-{name}")
            if not os.path.exists(private) and os.path.isdir(base):
                # Start from what the shared cache already compiled (copying is race-free for us).
                import shutil

                try:
                    shutil.copytree(base, private, ignore=shutil.ignore_patterns("dask-worker-*"))
                except OSError:
                    pass  # a partial copy only means some modules compile again
            os.environ["WARP_CACHE_PATH"] = private

    return PrivateWarpCache()


def default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, 8))


def run_sweep(sweep_path, out, scheduler: str | None = None, workers: int | None = None, processes: bool = True,
              overrides: list[str] | None = None, device: str | None = None, progress: bool = True,
              log=None) -> SweepSummary:
    """Plan the sweep, skip finished runs, run the rest as Dask tasks, keep the table current."""
    from tqdm import tqdm

    log = log or (lambda msg: print(msg, file=sys.stderr))
    spec = load_sweep(sweep_path, overrides, device)
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    jobs = plan(spec, out)
    threads = int(spec.options.get("threads_per_run", 1))
    for job in jobs:
        job["threads"] = threads
    table = ResultsTable(out / TABLE_NAME)
    attrs = {"sweep_file": str(Path(sweep_path).resolve()), "sweep": Path(sweep_path).read_text()}
    todo = []
    for job in jobs:
        done = finished_result(job)
        if done is None:
            todo.append(job)
        else:
            table.upsert(done)
    table.save(attrs)
    skipped = len(jobs) - len(todo)
    log(f"sweep: {len(jobs)} tasks planned, {skipped} already finished (skipped), {len(todo)} to run; table {out / TABLE_NAME}")
    t0 = time.perf_counter()
    failed = 0
    if todo:
        workers = workers or int(spec.options.get("workers", 0)) or default_workers()
        client, cluster = _connect(scheduler, min(workers, len(todo)), processes, log)
        futures = []
        try:
            from dask.distributed import as_completed

            futures = client.map(run_job, todo, pure=False, key=[f"warpsheet-{j['label']}-{j['job_id']}" for j in todo])
            job_of = {f.key: j for f, j in zip(futures, todo)}
            bar = tqdm(total=len(futures), unit="task", disable=not progress, desc="sweep")
            for future in as_completed(futures):
                try:
                    result = future.result()
                except Exception as exc:  # the worker died or the task could not be shipped
                    job = job_of[future.key]
                    row = failed_row(None, exc, job["path"], 0.0)
                    result = {"runs": [{**row, "job_id": job["job_id"], "label": job["label"], "run_id": job["job_id"],
                                        "kind": job["kind"], **_param_columns(job["params"])}]}
                bad = [r for r in result.get("runs", []) if r.get("status") == "failed"]
                failed += bool(bad)
                for r in bad:
                    log(f"sweep: {r.get('label')} failed: {r.get('error')}")
                table.upsert(result)
                table.save(attrs)
                bar.update(1)
                bar.set_postfix_str(f"failed {failed}", refresh=False)
            bar.close()
        finally:
            for f in futures:
                f.cancel()
            client.close()
            if cluster is not None:
                cluster.close()
    wall = time.perf_counter() - t0
    log(f"sweep: ran {len(todo)} tasks ({failed} failed) in {wall:.1f} s; table {out / TABLE_NAME}")
    return SweepSummary(out / TABLE_NAME, len(jobs), skipped, len(todo), failed, wall)


def _connect(scheduler: str | None, workers: int, processes: bool, log):
    import logging

    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except OSError as exc:
            raise SceneError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        client.register_plugin(_private_warp_cache_plugin())
        log(f"sweep: connected to {scheduler} ({len(client.scheduler_info()['workers'])} workers)")
        return client, None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes, dashboard_address=":0",
                           silence_logs=logging.ERROR)
    client = Client(cluster)
    if processes:
        client.register_plugin(_private_warp_cache_plugin())
    log(f"sweep: LocalCluster with {workers} worker{'s' if workers > 1 else ''} ({'processes' if processes else 'threads'})")
    return client, cluster


def sweep_command(args) -> int:
    summary = run_sweep(args.sweep, args.out, scheduler=args.scheduler, workers=args.workers,
                        processes=not args.in_process, overrides=args.set, device=args.device, progress=not args.quiet)
    return 1 if summary.failed else 0


def register(subparsers) -> None:
    p = subparsers.add_parser("sweep", help="run a parameter sweep (grid or ramps) on Dask distributed")
    p.add_argument("sweep", help="sweep TOML: a base scene plus [grid] lists and/or [[ramp]] tables")
    p.add_argument("--out", required=True, help="output directory (results.h5, runs/, ramps/)")
    p.add_argument("--scheduler", help="address of a running Dask scheduler (default: start a LocalCluster)")
    p.add_argument("--workers", type=int, help="LocalCluster workers (default: [sweep] workers, else the core count)")
    p.add_argument("--in-process", action="store_true", help="LocalCluster workers as threads of this process")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a base scene field")
    p.add_argument("--device", help="cpu, cuda or cuda:N for every run")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=sweep_command)


__all__ = ["ResultsTable", "SweepSpec", "SweepSummary", "load_sweep", "plan", "read_table", "run_scene", "run_sweep",
           "summarize_run"]
