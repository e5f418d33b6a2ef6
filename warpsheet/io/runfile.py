"""Run files (HDF5 through h5py).

Layout of RUN.h5:
    /mesh/triangles            (M,3) int32
    /mesh/reference            (N,3) float64, the rest shape
    /trajectory/strain         (T,)
    /trajectory/positions      (T,N,3)
    /observables/strain        (T,)
    /observables/half_length   (T,)
    /observables/dipole        (T,3,3)
    /observables/dipole_eigenvalues (T,3), ascending
    /observables/steps         (T,) int64, the step count at each frame (files from before it lack it)
    /last_good/positions       (N,3), only after a blow-up
    /checkpoint                the state to resume from (see warpsheet/io/checkpoint.py)
    attrs: scene (TOML text), mesh_sha256 (see mesh_digest), mesh_label, mesh_rotation (3,3) and
           mesh_translation (3,) (the placement applied), mesh_quality (JSON: angles, edge spread, l_min,
           spacing), warpsheet_version, warp_version, device, precision,
           active_terms, left_out, stop_reason, steps, wall_time, dt,
           status (running | interrupted | finished | blew up), resumed (count),
           provenance (warpsheet/io/provenance.py): started_utc, command_line, git_commit, python_version,
           device_name; resumes (JSON list of the same for each resume)

The file on disk is replaced whole at each commit, never edited in place, so a
killed run leaves a readable file (see warpsheet/io/atomic.py). One process writes a
run file at a time (warpsheet/io/lock.py), and every file is checked to hold plain
data before it is read or written (warpsheet/io/safety.py, docs/security.md).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import tempfile
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _package_version
from pathlib import Path

import h5py
import numpy as np

from warpsheet._version import __version__
from warpsheet.core.scene import Scene, SceneError
from warpsheet.io import provenance
from warpsheet.io.atomic import atomic_update, stale_temporaries
from warpsheet.io.lock import RunFileLocked, RunLock  # noqa: F401  (re-exported: callers catch them with the other run-file errors)
from warpsheet.io.safeopen import check_output, shown
from warpsheet.io.safety import RunFileError, load_json, open_plain, unwritten_part, utf8_problem


def mesh_attributes(mesh) -> dict:
    """What the run file says of its mesh: its name, how the loader placed it (the rotation
    and translation applied: vertices = (source - translation) @ rotation.T) and its quality."""
    out = {
        "mesh_label": str(getattr(mesh, "label", "") or ""),
        "mesh_quality": json.dumps(getattr(mesh, "quality", {})),
    }
    if getattr(mesh, "rotation", None) is not None:
        out["mesh_rotation"] = np.asarray(mesh.rotation, dtype=np.float64)
        out["mesh_translation"] = np.asarray(mesh.translation, dtype=np.float64)
    return out


def mesh_digest(vertices, triangles) -> str:
    """SHA-256 of a mesh's rest positions (float64) and triangles (int32), shapes included:
    what a resume compares, so a mesh file edited since the start is noticed."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    t = np.ascontiguousarray(triangles, dtype=np.int32)
    h = hashlib.sha256(f"vertices {v.shape} triangles {t.shape}\n".encode())
    h.update(v.astype("<f8").tobytes())
    h.update(t.astype("<i4").tobytes())
    return h.hexdigest()


def _warp_version() -> str:
    try:
        return _package_version("warp-lang")
    except PackageNotFoundError:  # Warp on PYTHONPATH, not installed
        return "unknown"


class RunWriter:
    """Writes a run file. The file on disk is only ever replaced whole, by an atomic
    commit (`checkpoint.atomic_update`): saved frames collect in memory and reach the
    disk with each checkpoint, at an interrupt and at the end. A killed run therefore
    leaves its last commit, a complete file that `warpsheet run --resume` continues.

    `resume` (a Checkpoint read from `path`) reopens an existing run instead: frames
    after the checkpoint are dropped and new ones are appended after them.

    The writer holds the run file's lock (`RunLock`) from here to `finish` or `close`:
    a second writer of the same file is refused with RunFileLocked naming our pid."""

    def __init__(self, path, scene: Scene, mesh, model, overwrite: bool = False, checkpoint=None, resume=None):
        self.path = Path(path)
        self._pending: list[tuple[int, dict]] = []  # (frame index, observation) not yet on disk
        self.lock = RunLock(self.path).acquire()
        try:
            self._open(scene, mesh, model, overwrite, checkpoint, resume)
        except BaseException:
            self.lock.release()
            raise

    def _open(self, scene, mesh, model, overwrite, checkpoint, resume) -> None:
        if resume is not None:
            for stale in stale_temporaries(self.path):
                stale.unlink(missing_ok=True)
            self.frames = resume.frames
            with atomic_update(self.path) as f:
                # The checkpoint was read before we held the lock: another writer may have moved on since.
                on_file = f["checkpoint"].attrs.get("checksums") if "checkpoint" in f else None
                if (
                    on_file is not None
                    and hasattr(resume, "checksums")
                    and _json(on_file, "checkpoint attribute checksums", self.path) != resume.checksums()
                ):
                    raise RunFileError(
                        f"run file '{self.path}': its checkpoint changed since it was read "
                        "(another writer?); run the resume again"
                    )
                if f["mesh/reference"].shape != mesh.vertices.shape:
                    raise RunFileError(
                        f"run file '{self.path}': its mesh has {f['mesh/reference'].shape[0]} nodes, "
                        f"the scene's {mesh.n_nodes}"
                    )
                # The same node count is not the same mesh: compare contents (a mesh file may have been edited).
                # Files from before mesh_sha256 are compared with the mesh they store.
                stored = f.attrs.get("mesh_sha256")
                if stored is None:
                    stored = mesh_digest(f["mesh/reference"][()], f["mesh/triangles"][()])
                if str(stored) != mesh_digest(mesh.vertices, mesh.triangles):
                    source = f"mesh.file '{scene.mesh.file}'" if scene.mesh.file else "the scene's mesh"
                    raise RunFileError(
                        f"run file '{self.path}': {source} differs from the mesh the run started with "
                        f"(attribute mesh_sha256); a resume needs the same mesh"
                    )
                for key in FRAME_DATASETS:
                    f[key].resize(self.frames, axis=0)
                self.counts_steps = isinstance(f.get(STEPS), h5py.Dataset)  # files from before it go on without
                if self.counts_steps:
                    f[STEPS].resize(self.frames, axis=0)
                resumes = _json_list(f.attrs.get("resumes"))
                resumes.append(
                    {
                        **provenance.record(model.device),
                        "warpsheet_version": __version__,
                        "warp_version": _warp_version(),
                    }
                )
                resumed = _plain_attr(f.attrs.get("resumed", 0))
                if isinstance(resumed, (bool, np.bool_)) or not isinstance(resumed, (int, np.integer)) or resumed < 0:
                    raise RunFileError(
                        f"run file '{self.path}': attribute resumed = {resumed!r}: must be a count "
                        "of resumes (an integer >= 0; the file is damaged)"[:300]
                    )
                f.attrs.update(status="running", resumed=int(resumed) + 1, resumes=json.dumps(resumes))
                # What the run loop needs to carry on as if never stopped (steady-state history, last good frame).
                self.saved = {key: f[key][: self.frames] for key in FRAME_DATASETS}
            return
        check_writable(self.path, overwrite)
        self.frames = 0
        n = mesh.n_nodes
        with atomic_update(self.path, create=True) as f:
            f.attrs.update(
                scene=scene.to_toml(),
                warpsheet_version=__version__,
                warp_version=_warp_version(),
                device=str(model.device),
                precision=scene.precision,
                active_terms=model.active,
                left_out=[f"{name}: {why}" for name, why in model.left_out] or [""],
                status="running",
                mesh_sha256=mesh_digest(mesh.vertices, mesh.triangles),
                **provenance.record(model.device),
                **mesh_attributes(mesh),
            )
            # Fletcher-32 on every dataset: a flipped bit in stored data is an error on read, not a
            # silently different number (benchmarks/faults.py --bitflips measured 2 in 40 before).
            f.create_dataset("mesh/triangles", data=mesh.triangles.astype(np.int32), fletcher32=True)
            f.create_dataset("mesh/reference", data=mesh.vertices, fletcher32=True)
            for key, shape in FRAME_DATASETS.items():
                dims = tuple(n if d == "N" else d for d in shape)
                chunks = (1, *dims) if key == "trajectory/positions" else True
                f.create_dataset(key, (0, *dims), maxshape=(None, *dims), dtype="f8", chunks=chunks, fletcher32=True)
            f.create_dataset(STEPS, (0,), maxshape=(None,), dtype="i8", chunks=True, fletcher32=True)
            self.counts_steps = True
            if checkpoint is not None:
                checkpoint.write(f)

    def append(self, obs: dict) -> None:
        """Keep a saved frame; it reaches the file with the next commit."""
        self._pending.append((self.frames, obs))
        self.frames += 1
        if len(self._pending) * np.asarray(obs["positions"]).nbytes > MAX_PENDING_BYTES:
            self.commit()  # bound the memory when checkpoints are rare or off (a resume drops these frames)

    def commit(self, checkpoint=None, extra=None, **attrs) -> None:
        """Atomically add the frames kept since the last commit, a new checkpoint (if given),
        root attributes and whatever `extra(file)` writes."""
        pending = sum(np.asarray(obs["positions"]).nbytes for _, obs in self._pending)
        with atomic_update(
            self.path, new_bytes=pending + (0 if checkpoint is None else 4 * checkpoint.positions.nbytes)
        ) as f:
            on_disk = f["trajectory/strain"].shape[0]
            new = [obs for index, obs in self._pending if index >= on_disk]  # an interrupted commit may have landed
            if new:
                for key in FRAME_DATASETS:
                    ds = f[key]
                    ds.resize(on_disk + len(new), axis=0)
                    ds[on_disk:] = np.stack([np.asarray(obs[key.split("/")[1]], dtype=np.float64) for obs in new])
                if self.counts_steps:
                    f[STEPS].resize(on_disk + len(new), axis=0)
                    f[STEPS][on_disk:] = [int(obs.get("steps", -1)) for obs in new]  # -1: not counted
            if checkpoint is not None:
                checkpoint.write(f)
            f.attrs.update(attrs)
            if extra is not None:
                extra(f)
        self._pending.clear()

    def finish(self, stop_reason: str, steps: int, wall_time: float, blowup=None, extra=None) -> None:
        """The last commit (with whatever `extra(file)` adds); releases the lock."""
        attrs = dict(stop_reason=stop_reason, steps=steps, wall_time=wall_time, status="finished")

        def last(f):
            if blowup is not None and blowup.last_good is not None:
                f["last_good/positions"] = blowup.last_good
                f["last_good"].attrs["strain"] = blowup.last_good_strain
            if extra is not None:
                extra(f)

        if blowup is not None:
            attrs.update(
                status="blew up", blowup_cause=blowup.cause, blowup_strain=blowup.strain, blowup_knob=blowup.knob
            )
        try:
            self.commit(extra=last, **attrs)
        finally:
            self.close()

    def close(self) -> None:
        """Release the run file's lock (what is not committed stays uncommitted)."""
        self.lock.release()


MAX_PENDING_BYTES = 256 * 2**20  # frames kept in memory between commits

# Per-frame datasets and their shape after the frame axis ("N": nodes). `trajectory/positions`
# and `observables/strain` are filled from obs["positions"] and obs["strain"], and so on.
FRAME_DATASETS = {
    "trajectory/strain": (),
    "trajectory/positions": ("N", 3),
    "observables/strain": (),
    "observables/half_length": (),
    "observables/dipole": (3, 3),
    "observables/dipole_eigenvalues": (3,),
}
STEPS = "observables/steps"  # per frame too, int64; written from obs["steps"]


def _json_list(value) -> list:
    """A JSON list attribute (absent, or not a list: an empty one)."""
    try:
        parsed = load_json(_plain_attr(value)) if value is not None else []
    except (TypeError, ValueError):
        return []
    return parsed if isinstance(parsed, list) else []


def check_writable(path: Path, overwrite: bool) -> None:
    """Refuse an output that may not be written (`safeopen.check_output`: an existing file
    without overwrite, a link to nothing, a directory, FIFO or device, a name that is not
    UTF-8 or too long) or a directory we cannot write to."""
    path = Path(path)
    check_output(path, overwrite)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise SceneError(f"output '{shown(path)}': directory '{shown(parent)}' does not exist")
    if not os.access(parent, os.W_OK):
        raise SceneError(f"output '{shown(path)}': directory '{shown(parent)}' is not writable")
    # os.access says yes to root everywhere; creating a file is the real test.
    try:
        with tempfile.TemporaryFile(dir=parent, prefix=".warpsheet-probe-"):
            pass
    except OSError as exc:
        raise SceneError(
            f"output '{shown(path)}': directory '{shown(parent)}' is not writable ({exc.strerror})"
        ) from None


@contextlib.contextmanager
def reading(path):
    """Turn an HDF5 read error (a Fletcher-32 mismatch, a damaged chunk) into a RunFileError."""
    try:
        yield
    except OSError as exc:
        raise RunFileError(f"run file '{path}': damaged data ({str(exc).splitlines()[0][:160]})") from None


def open_run(path) -> h5py.File:
    """Open a run file for reading, with a clear error for missing, corrupt, foreign or
    damaged files (`check_layout`)."""
    f = open_plain(path, f"run file '{path}'")  # no links, external storage or plugins: checked before any read
    try:
        if "scene" not in f.attrs or "trajectory/positions" not in f:
            raise RunFileError(f"run file '{path}': not a warpsheet run (no scene or trajectory)")
        with reading(path):
            check_layout(f, str(path))
    except BaseException:
        f.close()
        raise
    return f


# Root attributes that are numbers (True: counts), checked by every reader.
NUMBER_ATTRIBUTES = {"steps": True, "resumed": True, "wall_time": False}


def check_layout(f: h5py.File, source: str) -> None:
    """The run file's datasets as RunWriter writes them, or a RunFileError naming the first
    one that is missing, of the wrong kind or shape, claims rows it does not store (a resize
    to 10^13 rows would otherwise be read into memory), or indexes nodes that do not exist."""
    where = f"run file '{source}'"
    if not isinstance(_plain_attr(f.attrs["scene"]), str):
        raise RunFileError(f"{where}: attribute scene must be TOML text (the file is damaged)")
    for key, value in f.attrs.items():  # every text attribute: `info` prints them all
        problem = utf8_problem(value) if isinstance(value, str) else None
        if problem:
            raise RunFileError(f"{where}: attribute {key} {problem} (the file is damaged)")
    for key, count in NUMBER_ATTRIBUTES.items():
        value = _plain_attr(f.attrs.get(key, 0))
        number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
        if not number or (count and not (math.isfinite(value) and int(value) == value and value >= 0)):
            raise RunFileError(
                f"{where}: attribute {key} = {value!r}: must be "
                f"{'an integer >= 0' if count else 'a number'} (the file is damaged)"[:300]
            )
    sets = {}
    for name in ("mesh/reference", "mesh/triangles", *FRAME_DATASETS):
        ds = f.get(name)
        if not isinstance(ds, h5py.Dataset):
            raise RunFileError(f"{where}: dataset /{name} is missing (the file is damaged)")
        kind = "iu" if name == "mesh/triangles" else "f"
        if ds.dtype.kind not in kind:
            raise RunFileError(
                f"{where}: dataset /{name} holds {ds.dtype}, not {'integers' if kind == 'iu' else 'floats'}"
            )
        problem = unwritten_part(ds)
        if problem:
            raise RunFileError(f"{where}: dataset /{name} {problem} (the file is damaged)")
        sets[name] = ds
    ref, tri = sets["mesh/reference"], sets["mesh/triangles"]
    n = ref.shape[0] if ref.ndim == 2 else 0
    if ref.ndim != 2 or ref.shape[1] != 3 or n < 3:
        raise RunFileError(f"{where}: dataset /mesh/reference must have shape (N, 3), N >= 3; has {ref.shape}")
    if tri.ndim != 2 or tri.shape[1] != 3 or tri.shape[0] < 1:
        raise RunFileError(f"{where}: dataset /mesh/triangles must have shape (M, 3); has {tri.shape}")
    frames = sets["trajectory/strain"].shape[0] if sets["trajectory/strain"].ndim == 1 else -1
    for name, dims in FRAME_DATASETS.items():
        want = (frames, *(n if d == "N" else d for d in dims))
        if sets[name].shape != want:
            raise RunFileError(
                f"{where}: dataset /{name} has shape {sets[name].shape}; "
                f"the run's {max(frames, 0)} frames of {n} nodes need {want}"
            )
    steps = f.get(STEPS)
    if steps is not None and not (
        isinstance(steps, h5py.Dataset)
        and steps.dtype.kind in "iu"
        and steps.shape == (max(frames, 0),)
        and not unwritten_part(steps)
    ):
        raise RunFileError(f"{where}: dataset /{STEPS} must hold one integer per frame (the file is damaged)")
    triangles = tri[()]
    if triangles.min() < 0 or triangles.max() >= n:
        raise RunFileError(
            f"{where}: dataset /mesh/triangles indexes node {int(triangles.max() if triangles.max() >= n else triangles.min())}, "
            f"outside the {n} nodes of /mesh/reference"
        )
    if not np.all(np.isfinite(ref[()])):
        raise RunFileError(f"{where}: dataset /mesh/reference holds NaN or infinity")
    if not np.all(np.isfinite(sets["trajectory/strain"][()])):
        raise RunFileError(f"{where}: dataset /trajectory/strain holds NaN or infinity")


def _json(value, name: str, path) -> object:
    try:
        return load_json(_plain_attr(value))
    except (TypeError, ValueError) as exc:
        raise RunFileError(f"run file '{path}': {name} is unreadable ({exc})") from None


def _plain_attr(value):
    return value.decode() if isinstance(value, bytes) else value


def frame_index(f: h5py.File, source: str, strain: float | None) -> int:
    """The last frame (strain None) or the frame nearest `strain`, which must lie within the
    run's strain range (a strain outside it has no frame: the nearest would be a different state)."""
    strains = f["trajectory/strain"][()]
    if len(strains) == 0:
        raise RunFileError(f"run file '{source}': has no frames")
    if strain is None:
        return len(strains) - 1
    lo, hi = float(strains.min()), float(strains.max())
    slack = 1e-9 * max(1.0, abs(hi))
    if not lo - slack <= strain <= hi + slack:
        raise RunFileError(
            f"run file '{source}': no frame at strain {strain:g}; its frames cover strain {lo:g} to {hi:g}"
        )
    return int(np.argmin(np.abs(strains - strain)))


def frame_positions(f: h5py.File, source: str, index: int) -> np.ndarray:
    """Positions of frame `index`, refused if they hold NaN or infinity (a damaged file)."""
    x = f["trajectory/positions"][index].astype(np.float64)
    if not np.all(np.isfinite(x)):
        raise RunFileError(f"run file '{source}': frame {index} of /trajectory/positions holds NaN or infinity")
    return x


def read_frame(path, strain: float | None = None, field: str = "initial") -> np.ndarray:
    """Positions of the last frame, or of the frame nearest `strain` (within the run's range)."""
    try:
        with open_run(path) as f, reading(path):
            return frame_positions(f, str(path), frame_index(f, str(path), strain))
    except RunFileError as exc:
        raise SceneError(f"scene.{field}: {exc}") from None


def read_scene(path) -> Scene:
    with open_run(path) as f:
        text = f.attrs["scene"]
    return Scene.from_dict(Scene.parse_toml_text(text, source=str(path)))


@dataclasses.dataclass
class Run:
    """A run file read into memory (`load_run`): the scene, the saved frames and observables."""

    path: Path
    scene: Scene
    status: str  # running | interrupted | finished | blew up
    stop_reason: str | None
    strain: np.ndarray  # (T,) strain of each saved frame
    positions: np.ndarray  # (T, N, 3)
    half_length: np.ndarray  # (T,)
    dipole: np.ndarray  # (T, 3, 3)
    dipole_eigenvalues: np.ndarray  # (T, 3), ascending
    triangles: np.ndarray  # (M, 3)
    reference: np.ndarray  # (N, 3) rest shape
    attrs: dict  # every root attribute (versions, device, active and left-out terms, provenance, ...)
    steps: np.ndarray | None = None  # (T,) step count at each frame; None in files from before it


def load_run(path) -> Run:
    """Everything a run file holds that a script needs, as NumPy arrays."""
    with open_run(path) as f, reading(path):
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        positions = f["trajectory/positions"][()]
        if not np.all(np.isfinite(positions)):
            raise RunFileError(f"run file '{path}': dataset /trajectory/positions holds NaN or infinity")
        try:
            return Run(
                path=Path(path),
                scene=Scene.from_dict(Scene.parse_toml_text(str(attrs["scene"]), str(path))),
                status=str(attrs.get("status", "?")),
                stop_reason=attrs.get("stop_reason"),
                strain=f["trajectory/strain"][:],
                positions=positions,
                half_length=f["observables/half_length"][:],
                dipole=f["observables/dipole"][:],
                dipole_eigenvalues=f["observables/dipole_eigenvalues"][:],
                triangles=f["mesh/triangles"][:],
                reference=f["mesh/reference"][:],
                attrs=attrs,
                steps=f[STEPS][:] if STEPS in f else None,
            )
        except KeyError as exc:
            raise RunFileError(f"run file '{path}': missing dataset ({exc})") from None
