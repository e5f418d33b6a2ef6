"""Parameter sweeps on Dask distributed: one simulation (or one Ca ramp) per task,
one results table, resumable.

A sweep file is a scene (the same keys as `warpsheet run`) plus

    [grid]                      # lists over any scene fields; every combination runs
    ca = [0.1, 0.2, 0.3]
    kb = [1e-3, 3e-4]
    "mesh.n" = [8, 10]          # or a [grid.mesh] table with n = [...]

    [[ramp]]                    # optional: a list of quasi-static ramps (see warpsheet.study.ramp);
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
import logging
import os
import re
import shutil
import sys
import time
from pathlib import Path

from tqdm import tqdm

from warpsheet.analysis.pictures import movie_color, picture_paths, write_pictures
from warpsheet.core import budget
from warpsheet.core.scene import Scene, SceneError, apply_overrides, read_text, resolve_initial, resolve_paths  # noqa: F401 (resolve_initial: re-exported)
from warpsheet.io.safeopen import path_problem, shown
from warpsheet.study.ramp import RampSpec, check_name, check_ramp_cost, load_manifest, run_ramp
from warpsheet.study.runs import (  # noqa: F401
    ELSEWHERE,
    ResultsTable,
    failed_row,
    is_finished,
    param_columns,
    ramp_rows,
    read_table,
    run_scene,
    summarize_run,
)

TABLE_NAME = "results.h5"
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
    path = Path(path)
    text = read_text(path, "sweep file")
    data = Scene.parse_toml_text(text, source=str(path))
    grid = _flatten_grid(data.pop("grid", {}))
    ramps = data.pop("ramp", [])
    if isinstance(ramps, dict):
        ramps = [ramps]
    if not isinstance(ramps, list) or not all(isinstance(r, dict) for r in ramps):
        raise SceneError("sweep.ramp: must be a table or a list of tables ([[ramp]])")
    options = data.pop("sweep", {})
    if not isinstance(options, dict):
        raise SceneError("sweep.sweep: must be a table ([sweep] workers = 2)")
    unknown = sorted(set(options) - set(SWEEP_OPTIONS))
    if unknown:
        raise SceneError(f"sweep.{unknown[0]}: unknown option; allowed: {', '.join(SWEEP_OPTIONS)}")
    for key, value in options.items():
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 1024:
            raise SceneError(f"sweep.{key} = {value!r}: must be an integer from 1 to 1024")
    base = resolve_paths(data, path.parent)
    base = resolve_paths(apply_overrides(base, overrides or []), Path.cwd())  # --set paths: relative to here
    if device is not None:
        base["device"] = device
    Scene.from_dict(base)  # the base scene alone must be valid
    fields = {f.name for f in dataclasses.fields(Scene)}
    for key, values in grid.items():
        if key not in fields and key not in ("mesh.n", "mesh.file"):
            raise SceneError(
                f"grid.{key}: not a scene field; allowed keys are {', '.join(sorted(fields))}, mesh.n, mesh.file"
            )
        if not isinstance(values, list) or not values:
            raise SceneError(f"grid.{key} = {values!r}: must be a non-empty list of values")

    names = []
    for i, r in enumerate(ramps):
        spec = RampSpec.from_dict(r, field=f"ramp[{i}]")  # checks the name: it becomes a directory under --out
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
            value = (
                resolve_initial(value, spec.source.parent)
                if key == "initial"
                else str((spec.source.parent / value).resolve())
            )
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
        text = (
            Path(value).stem
            if isinstance(value, str) and value.endswith(".h5")
            else f"{value:.6g}"
            if isinstance(value, float)
            else str(value)
        )
        parts.append(f"{key.replace('mesh.', '')}={text}")
    return re.sub(r"[^A-Za-z0-9=._+-]", "-", "_".join(parts))[:120]


def run_id_for(scene_toml: str, ramp: dict | None = None) -> str:
    text = scene_toml + ("" if ramp is None else json.dumps(ramp, sort_keys=True))
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def plan(spec: SweepSpec, out: Path) -> list[dict]:
    """One job per grid point (or per grid point and ramp): plain dicts, cheap to ship to workers.
    Every output path is checked to lie inside `out`."""
    jobs = []
    for point in spec.points():
        scene = scene_for(spec, point)
        toml = scene.to_toml()
        label = check_name(label_for(point), "sweep run label")
        if not spec.ramps:
            rid = run_id_for(toml)
            jobs.append(
                dict(
                    kind="run",
                    job_id=rid,
                    label=label,
                    params=point,
                    scene_toml=toml,
                    path=_existing(out / "runs", rid, ".h5") or str(out / "runs" / f"{label}__{rid}.h5"),
                )
            )
        for ramp in spec.ramps:
            rid = run_id_for(toml, ramp)
            name = check_name(ramp.get("name", "ramp"), "ramp name")
            jobs.append(
                dict(
                    kind="ramp",
                    job_id=rid,
                    label=f"{name}_{label}",
                    params={**point, "ramp": name},
                    scene_toml=toml,
                    ramp=ramp,
                    path=_existing(out / "ramps", rid, "") or str(out / "ramps" / f"{name}_{label}__{rid}"),
                )
            )
    root = out.resolve()
    for job in jobs:
        if not Path(job["path"]).resolve().is_relative_to(root):
            raise SceneError(f"sweep {job['label']!r}: its output {job['path']} would lie outside --out {out}")
    return jobs


def check_costs(jobs: list[dict], allow_costly: bool = False) -> str:
    """The runs' cost estimates (core/budget.py) before any worker starts: a SceneError naming
    the first run beyond the limits, and how many are, unless `allow_costly`; else one line with
    the total. Disc meshes only (a mesh file is checked by each run once it is loaded); a ramp
    counts as all the runs it makes (study/ramp.py check_ramp_cost)."""
    total_steps = total_pairs = 0.0
    refused, counted = [], 0
    for job in jobs:
        scene = _scene_from_toml(job["scene_toml"])
        nodes, l_min = scene.mesh.estimated_nodes(), scene.mesh.estimated_l_min()
        if nodes is None:
            continue
        try:
            if job["kind"] == "run":
                est = budget.check(scene, nodes, l_min, allow_costly)
            else:
                est = check_ramp_cost(scene, RampSpec.from_dict(job["ramp"]), allow_costly)
        except SceneError as exc:
            refused.append((job["label"], str(exc).removeprefix("scene: ")))
            continue
        if est is None:
            continue
        counted += 1
        total_steps += est.steps
        total_pairs += est.pair_evaluations
    if refused:
        label, why = refused[0]
        more = f" ({len(refused)} of the {counted + len(refused)} runs are)" if len(refused) > 1 else ""
        raise SceneError(f"sweep run {label!r}{more}: {why}")
    if not counted:
        return ""
    return (
        f"sweep: the {counted} runs to do need about {budget.count_text(total_steps)} steps and "
        f"{total_pairs:.3g} Stokeslet pair evaluations in all (estimate, core/budget.py)"
    )


def _existing(directory: Path, run_id: str, suffix: str) -> str | None:
    """The output of this exact scene from an earlier invocation, whatever its label was then
    (a grid axis added to the sweep file renames the files, not the runs)."""
    found = sorted(directory.glob(f"*__{run_id}{suffix}")) if directory.is_dir() else []
    return str(found[0]) if found else None


def _scene_from_toml(text: str) -> Scene:
    return Scene.from_dict(Scene.parse_toml_text(text))


def run_job(job: dict) -> dict:
    """A Dask task: run one job; returns {"runs": [rows], "brackets": [rows]}. Never raises."""
    t0 = time.perf_counter()
    common = dict(job_id=job["job_id"], label=job["label"], **param_columns(job["params"]))
    threads = int(job.get("threads", 1))
    try:
        scene = _scene_from_toml(job["scene_toml"])
    except Exception as exc:
        return {
            "runs": [
                {**failed_row(None, exc, job["path"], 0.0), **common, "kind": job["kind"], "run_id": job["job_id"]}
            ],
            "brackets": [],
        }
    if job["kind"] == "run":
        ran = not is_finished(job["path"])
        row = run_scene(scene, job["path"], threads=threads, allow_costly=bool(job.get("allow_costly")))
        if job.get("pictures") and row.get("status") != ELSEWHERE:  # another process's run: its pictures too
            point_pictures(job["path"], scene, again=ran)
        return {
            "runs": [{**row, **common, "kind": "run", "ramp": "", "step": -1, "run_id": job["job_id"]}],
            "brackets": [],
        }

    try:
        spec = RampSpec.from_dict(job["ramp"])
        result = run_ramp(scene, spec, job["path"], threads=threads, allow_costly=bool(job.get("allow_costly")))
    except Exception as exc:
        return {
            "runs": [
                {
                    **failed_row(scene, exc, job["path"], time.perf_counter() - t0),
                    **common,
                    "kind": "ramp",
                    "ramp": job["params"].get("ramp", ""),
                    "step": -1,
                    "run_id": job["job_id"],
                }
            ],
            "brackets": [],
        }
    return ramp_rows(result, common)


def point_pictures(run_file, scene: Scene, again: bool) -> None:
    """A grid point's movie and snapshot beside its run file (OUT/runs/RUN.usdc, RUN.png), made
    from the file: again when the run has just run or resumed, else only the one that is missing
    (a sweep stopped between a run's end and its pictures). A run file without frames (a run that
    failed before its first) gets none; a picture that cannot be made is a warning, not a failed run."""
    movie, png = picture_paths(run_file)
    if not again:
        movie, png = (None if movie.exists() else movie), (None if png.exists() else png)
    if not Path(run_file).is_file() or (movie is None and png is None):
        return
    try:
        write_pictures(run_file, movie, png, color=movie_color(scene), overwrite=True)
    except Exception as exc:  # the row stays that of the run: its pictures are extras
        logging.getLogger("warpsheet.sweep").warning("sweep: no pictures of %s: %s", run_file, exc)


def finished_result(job: dict) -> dict | None:
    """The rows of a job whose runs are all finished (read back from files), else None."""
    if job["kind"] == "run":
        if not is_finished(job["path"]):
            return None
        return run_job(job)  # reads the finished file; runs nothing

    manifest = load_manifest(job["path"])
    if manifest is None or not manifest.complete:
        return None
    common = dict(job_id=job["job_id"], label=job["label"], **param_columns(job["params"]))
    return ramp_rows(manifest, common)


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
    from dask.distributed import WorkerPlugin  # Dask loads in seconds: only for sweeps

    class PrivateWarpCache(WorkerPlugin):
        name = "warpsheet-private-warp-cache"

        def setup(self, worker):
            # Imported here: this class travels to the workers by value (cloudpickle), and a
            # module-level Warp would travel with it and fail to pickle.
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
                try:
                    shutil.copytree(base, private, ignore=shutil.ignore_patterns("dask-worker-*"))
                except OSError:
                    pass  # a partial copy only means some modules compile again
            os.environ["WARP_CACHE_PATH"] = private

    return PrivateWarpCache()


def default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, 8))


def run_sweep(
    sweep_path,
    out,
    scheduler: str | None = None,
    workers: int | None = None,
    processes: bool = True,
    overrides: list[str] | None = None,
    device: str | None = None,
    progress: bool = True,
    log=None,
    dashboard: str | None = None,
    allow_costly: bool = False,
    pictures: bool = True,
) -> SweepSummary:
    """Plan the sweep, skip finished runs, run the rest as Dask tasks, keep the table current.
    Runs whose cost estimate is beyond core/budget.py's limits are refused before any starts,
    unless `allow_costly`. `pictures`: a movie and a snapshot beside each grid point's run file
    (`point_pictures`; ramp steps get none)."""
    log = log or (lambda msg: print(msg, file=sys.stderr))
    spec = load_sweep(sweep_path, overrides, device)
    out = Path(out).resolve()
    check_out_dir(out)
    jobs = plan(spec, out)
    threads = int(spec.options.get("threads_per_run", 1))
    for job in jobs:
        job["threads"] = threads
        job["allow_costly"] = allow_costly
        job["pictures"] = pictures
    # Read what earlier invocations finished and check the cost of the rest before anything is
    # created: a refused sweep leaves no --out and no table behind.
    table = ResultsTable(out / TABLE_NAME, rebuild=True)
    todo = []
    for job in jobs:
        done = finished_result(job)
        if done is None:
            todo.append(job)
        else:
            table.upsert(done)
    skipped = len(jobs) - len(todo)
    cost = check_costs(todo, allow_costly)
    check_parallelism(spec, workers, scheduler)
    client = cluster = None
    if scheduler:  # an unreachable scheduler is refused before anything is created
        client, cluster = _connect(scheduler, 0, processes, log)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        if client is not None:
            client.close()
        raise SceneError(f"sweep --out {out}: cannot create it ({exc.strerror})") from None
    attrs = {"sweep_file": str(Path(sweep_path).resolve()), "sweep": read_text(Path(sweep_path), "sweep file")}
    table.save(attrs)
    if table.damaged:
        log(f"sweep: {table.damaged}; rebuilt it from the run files")
    log(
        f"sweep: {len(jobs)} tasks planned, {skipped} already finished (skipped), {len(todo)} to run; table {out / TABLE_NAME}"
    )
    if cost:
        log(cost)
    t0 = time.perf_counter()
    failed = 0
    if todo:
        workers = workers or int(spec.options.get("workers", 0)) or default_workers()
        if client is None:
            client, cluster = _connect(scheduler, min(workers, len(todo)), processes, log, dashboard=dashboard)
        futures = []
        try:
            from dask.distributed import as_completed  # Dask loads in seconds: only for sweeps

            futures = client.map(run_job, todo, pure=False, key=[f"warpsheet-{j['label']}-{j['job_id']}" for j in todo])
            job_of = {f.key: j for f, j in zip(futures, todo)}
            bar = tqdm(total=len(futures), unit="task", disable=not progress, desc="sweep")
            for future in as_completed(futures):
                try:
                    result = future.result()
                except Exception as exc:  # the worker died or the task could not be shipped
                    job = job_of[future.key]
                    row = failed_row(None, exc, job["path"], 0.0)
                    result = {
                        "runs": [
                            {
                                **row,
                                "job_id": job["job_id"],
                                "label": job["label"],
                                "run_id": job["job_id"],
                                "kind": job["kind"],
                                **param_columns(job["params"]),
                            }
                        ]
                    }
                result = _left_to_others(result, job_of[future.key], log)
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
    elif client is not None:
        client.close()
    wall = time.perf_counter() - t0
    log(f"sweep: ran {len(todo)} tasks ({failed} failed) in {wall:.1f} s; table {out / TABLE_NAME}")
    return SweepSummary(out / TABLE_NAME, len(jobs), skipped, len(todo), failed, wall)


# More processes (or threads) than this many per core only wait for each other and share
# the memory: 1024 workers on 2 cores start 1024 Python processes before the first run ends.
PER_CORE = 4


def check_parallelism(spec: SweepSpec, workers: int | None, scheduler: str | None) -> None:
    """LocalCluster workers and threads per run: at most PER_CORE per core of this machine
    (a SceneError naming the field). A --scheduler's workers run on its machines."""
    if scheduler:
        return
    limit = PER_CORE * (os.cpu_count() or 1)
    given = [
        ("--workers", workers),
        ("sweep.workers", None if workers else spec.options.get("workers")),
        ("sweep.threads_per_run", spec.options.get("threads_per_run")),
    ]
    for field, value in given:
        if value is not None and value > limit:
            raise SceneError(
                f"{field} = {value}: more than {PER_CORE} per core of this machine's "
                f"{os.cpu_count() or 1} (at most {limit})"
            )


def _left_to_others(result: dict, job: dict, log) -> dict:
    """A job's rows without those of runs another process was writing (another sweep on this
    --out): that process reports them. If it has finished the job meanwhile, its rows."""
    runs = result.get("runs", [])
    if not any(r.get("status") == ELSEWHERE for r in runs):
        return result
    done = finished_result(job)
    if done is not None:
        return done
    for r in runs:
        if r.get("status") == ELSEWHERE:
            log(
                f"sweep: {r.get('label')}: {str(r.get('error')).removeprefix('warpsheet.io.errors.RunFileLocked: ')}; "
                "left to that process"
            )
    return {**result, "runs": [r for r in runs if r.get("status") != ELSEWHERE]}


def check_out_dir(out: Path) -> None:
    """--out is a directory or will be one: not a file, and under a directory that exists."""
    problem = path_problem(out)
    if problem:
        raise SceneError(f"sweep --out {shown(out)}: {problem}")
    if out.exists() and not out.is_dir():
        raise SceneError(f"sweep --out {out}: is a file, not a directory")
    parent = next((p for p in out.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise SceneError(f"sweep --out {out}: {parent} is a file, not a directory")


LOOPBACK = "127.0.0.1"
CONNECT_SECONDS = 20.0  # for --scheduler: the connection, Dask's handshake and the first reply, in all
SCHEMES = ("tcp", "tls", "ws", "wss")  # inproc:// is one process's own; ucx:// needs UCX-Py
_HOST_PORT = re.compile(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9][A-Za-z0-9._-]*)(?::([0-9]{1,5}))?")


def check_scheduler_address(address: str) -> str:
    """`--scheduler` as Dask will take it (SCHEME://HOST:PORT, tcp:// when no scheme is given),
    or a SceneError saying what is allowed: malformed addresses made Dask raise ValueError
    or TypeError from deep inside. tls:// and wss:// need TLS in Dask's configuration."""
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    allowed = "give SCHEME://HOST:PORT with SCHEME tcp, tls, ws or wss (e.g. tls://node1:8786)"
    if scheme == "inproc" and _in_this_process(rest):
        return address  # a scheduler of this very process (the Python API, tests)
    if scheme not in SCHEMES:
        why = {
            "inproc": "inproc:// reaches only a scheduler in this same process",
            "ucx": "ucx:// is not supported",
        }.get(scheme, f"unknown scheme {scheme!r}")
        raise SceneError(f"--scheduler {address!r}: {why}; {allowed}")
    match = _HOST_PORT.fullmatch(rest)
    if not match or (match.group(2) is not None and not 0 < int(match.group(2)) < 65536):
        raise SceneError(
            f"--scheduler {address!r}: {rest!r} is not HOST:PORT (a name, an IPv4 address or "
            f"[IPv6], and a port from 1 to 65535); {allowed}"
        )
    if scheme in ("tls", "wss") and _tls_args().get("ssl_context") is None:
        raise SceneError(
            f"--scheduler {address!r}: {scheme}:// needs Dask's TLS settings (distributed.comm.tls."
            "ca-file, client.cert, client.key; docs/commands.md, sweeps), and there are none"
        )
    return address


def _in_this_process(location: str) -> bool:
    from distributed.comm.inproc import global_manager

    try:
        return bool(location) and global_manager.get_listener_for(location) is not None
    except ValueError:  # another process's or host's inproc address
        return False


def _tls_args() -> dict:
    from distributed.security import Security

    try:
        return Security().get_connection_args("client")
    except (OSError, ValueError, TypeError) as exc:  # a certificate file that is missing or not one
        raise SceneError(f"--scheduler: Dask's TLS settings cannot be used ({exc})") from None


def _probe_scheduler(address: str, seconds: float) -> None:
    """Connect, handshake and ask the scheduler who it is, all within `seconds`: Dask's own
    timeout covers the connection only, and a listener that never answers its handshake
    (or a service that is not Dask) held the client past it."""
    import asyncio

    from distributed.comm import connect

    async def ask():
        comm = await connect(address, timeout=seconds, **_tls_args())
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    try:
        reply = asyncio.run(asyncio.wait_for(ask(), seconds))
    except TimeoutError:
        raise SceneError(
            f"--scheduler {address}: cannot connect (no answer within {seconds:g} s: not a Dask "
            "scheduler, or not reachable)"
        ) from None
    except Exception as exc:  # refused, reset, garbage from another service: whatever Dask raises
        raise SceneError(
            f"--scheduler {address}: cannot connect ({type(exc).__name__}: "
            f"{str(exc).splitlines()[0] if str(exc) else 'no detail'})"[:400]
        ) from None
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        raise SceneError(f"--scheduler {address}: answered, but not as a Dask scheduler")


def _connect(scheduler: str | None, workers: int, processes: bool, log, dashboard: str | None = None):
    """A client of `scheduler`, or of a LocalCluster that listens on loopback only (its
    scheduler runs whatever a connecting client sends, so it must not face the network)
    with no dashboard unless `dashboard` ("127.0.0.1:8787") asks for one."""
    from dask.distributed import Client, LocalCluster  # Dask loads in seconds: only for sweeps

    if scheduler:
        deadline = time.monotonic() + CONNECT_SECONDS
        if not check_scheduler_address(scheduler).startswith("inproc://"):
            _probe_scheduler(scheduler, CONNECT_SECONDS)
        try:
            client = Client(scheduler, timeout=f"{max(1.0, deadline - time.monotonic()):.3f}s")
        except (OSError, ValueError, TypeError) as exc:
            raise SceneError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        client.register_plugin(_private_warp_cache_plugin())
        log(f"sweep: connected to {scheduler} ({len(client.scheduler_info()['workers'])} workers)")
        return client, None
    # dashboard_address=None alone still serves the dashboard on :8787; the scheduler's own switch turns it off.
    # Its HTTP server (/health, /info) starts anyway: bind it to loopback too (in-process clusters would
    # otherwise put it on every interface). Threads talk inproc://, which takes no host.
    cluster = LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=processes,
        host=LOOPBACK if processes else None,
        dashboard_address=dashboard or f"{LOOPBACK}:0",
        scheduler_kwargs={"dashboard": dashboard is not None},
        silence_logs=logging.ERROR,
    )
    client = Client(cluster)
    if processes:
        client.register_plugin(_private_warp_cache_plugin())
    log(
        f"sweep: LocalCluster with {workers} worker{'s' if workers > 1 else ''} ({'processes' if processes else 'threads'}) "
        f"on {LOOPBACK if processes else 'inproc:// (no socket)'}"
        + (f", {dashboard_line(cluster)}" if dashboard else "")
    )
    return client, cluster


def dashboard_line(cluster) -> str:
    """Where the dashboard really listens (the address Dask bound, not the one asked for), and
    a warning when that is more than loopback."""
    import ipaddress

    from distributed.comm.utils import get_tcp_server_addresses

    bound = sorted(set(get_tcp_server_addresses(cluster.scheduler.http_server)))
    text = ", ".join(f"[{host}]:{port}" if ":" in host else f"{host}:{port}" for host, port in bound)

    def loopback(host: str) -> bool:
        try:
            return ipaddress.ip_address(host).is_loopback
        except ValueError:
            return host == "localhost"

    if all(loopback(host) for host, _ in bound):
        return f"dashboard listening on {text} (this machine only): http://{text.split(', ')[0]}/status"
    return (
        f"dashboard listening on {text}: every host that can reach this machine can open it "
        "(give 127.0.0.1:PORT to keep it on this machine)"
    )


__all__ = [
    "ResultsTable",
    "SweepSpec",
    "SweepSummary",
    "load_sweep",
    "plan",
    "read_table",
    "run_scene",
    "run_sweep",
    "summarize_run",
]
