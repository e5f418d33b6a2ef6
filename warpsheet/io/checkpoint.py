"""Checkpoints: everything a run needs to continue exactly, kept in its run file.

Each commit of the run file (`warpsheet/io/atomic.py`: copy, write, fsync, rename)
carries the frames saved since the last commit and the new `/checkpoint`. Frames
between commits stay in memory: a killed run loses them, and the resume
computes them again, bit for bit. A commit costs a copy of the file and two
fsyncs (docs/reports/faults.md#result-of-the-fault-test), so commits come at a cadence
(`Cadence`), not per frame.

Layout (in the run file, beside /trajectory and /observables):

    /checkpoint                 attrs: step, strain, frames, wall_time, integrator,
                                scene (TOML), rng, written (unix time)
    /checkpoint/positions       (N,3) node positions in the run's precision
    /checkpoint/integrator      attrs: the integrator's scalar state (dt, ...);
                                datasets: its array state, if any
    /checkpoint/driver          attrs: the run loop's counters (last_step, step_min, ...)
    /checkpoint attrs checksums (JSON: part -> SHA-256, see `checksums`) and checksum_algorithm

Reading validates every value by a fixed schema (`from_file`: types, ranges, known
integrator state names) and compares the checksums, so a crafted or damaged file is
refused with a CheckpointError naming the attribute or dataset. A checkpoint from
before checksums is accepted with a warning (UnverifiedCheckpointWarning). The
checksums catch corruption and accidental edits, not forgery: anyone who can write
the file can recompute them (docs/security.md).

`frames` is the number of saved frames that belong to the checkpointed state
(all at or before `step`); a resume drops any frame after them.

Random numbers: the perturbations of the initial state are drawn once from
`scene.seed` before the first step; nothing random happens after the start, so
there is no generator state to keep (the `rng` attribute says so).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
import warnings

import h5py
import numpy as np

from warpsheet.core.scene import INTEGRATORS, Scene, SceneError
from warpsheet.core.snapshot import DRIVER_COUNTERS
from warpsheet.io.errors import CheckpointError  # noqa: F401  (raised here; importable from here)
from warpsheet.io.runfile import open_run
from warpsheet.io.safety import load_json, utf8_problem

GROUP = "checkpoint"
RNG_NOTE = "none used after the start (initial perturbations come from scene.seed)"
# Scene fields that may differ on a resume: they change how often state is saved, not the trajectory.
RESUME_MAY_CHANGE = ("checkpoint_every", "checkpoint_seconds")


class UnverifiedCheckpointWarning(UserWarning):
    """A checkpoint written before checksums: read, but its data could not be verified."""


# The integrator state a checkpoint may hold: scalars (name -> kind) and (N,3) arrays.
STATE_SCALARS = {"dt": "positive", "err_prev": "nonnegative", "accepted": "count", "rejected": "count"}
# fsal_velocity: the carried-over stage in time units, as older files hold it (read, not reused).
STATE_ARRAYS = ("fsal_strain_velocity", "fsal_positions", "fsal_velocity")
CHECKSUM_ALGORITHM = "sha256"


@dataclasses.dataclass
class Checkpoint:
    """The state of a run at a step boundary."""

    step: int
    strain: float
    frames: int
    wall_time: float
    positions: np.ndarray
    integrator: dict
    integrator_name: str
    scene: str  # the scene as TOML
    driver: dict = dataclasses.field(default_factory=dict)  # the run loop's own counters (last step, ...)
    status: str = "running"  # the run file's status when read

    def write(self, f: h5py.File) -> None:
        """Write (or overwrite in place) /checkpoint in an open run file."""
        g = f.require_group(GROUP)
        _put(g, "positions", self.positions)
        g.attrs.update(
            step=int(self.step),
            strain=float(self.strain),
            frames=int(self.frames),
            wall_time=float(self.wall_time),
            integrator=self.integrator_name,
            scene=self.scene,
            rng=RNG_NOTE,
            written=time.time(),
        )
        state = g.require_group("integrator")
        arrays = {
            k: np.asarray(v.numpy() if hasattr(v, "numpy") else v) for k, v in self.integrator.items() if _is_array(v)
        }
        scalars = {k: v for k, v in self.integrator.items() if k not in arrays}
        for key in set(state.attrs) - set(scalars):
            del state.attrs[key]
        for key in set(state) - set(arrays):
            del state[key]
        state.attrs.update(scalars)
        for key, value in arrays.items():
            _put(state, key, value)
        g.require_group("driver").attrs.update(self.driver)
        # From what was just written, read back: exactly what a resume will check.
        stored = Checkpoint.from_file(f, "(being written)", verify=False, check_frames=False)
        g.attrs.update(checksums=json.dumps(stored.checksums(), sort_keys=True), checksum_algorithm=CHECKSUM_ALGORITHM)

    def checksums(self) -> dict[str, str]:
        """SHA-256 of each part in a canonical order: /checkpoint/positions, each integrator
        array, the integrator scalars, the driver counters, and the checkpoint's own attributes
        (step, strain, frames, wall_time, integrator, scene)."""
        parts = {"/checkpoint/positions": _array_digest(self.positions)}
        scalars = {}
        for key in sorted(self.integrator):
            value = self.integrator[key]
            if isinstance(value, np.ndarray) and value.ndim > 0:
                parts[f"/checkpoint/integrator/{key}"] = _array_digest(value)
            else:
                scalars[key] = value
        parts["/checkpoint/integrator attributes"] = _scalars_digest(scalars)
        parts["/checkpoint/driver attributes"] = _scalars_digest(self.driver)
        parts["/checkpoint attributes"] = _scalars_digest(
            dict(
                step=self.step,
                strain=self.strain,
                frames=self.frames,
                wall_time=self.wall_time,
                integrator=self.integrator_name,
                scene=self.scene,
            )
        )
        return parts

    @classmethod
    def from_file(cls, f: h5py.File, source: str, verify: bool = True, check_frames: bool = True) -> Checkpoint:
        """Read /checkpoint by a fixed schema: every value is checked for type and range and
        (`verify`) against the checksums written with it; anything else is a CheckpointError
        naming the attribute or dataset."""
        if GROUP not in f:
            raise CheckpointError(f"run file '{source}': has no checkpoint (not written by a resumable warpsheet run)")
        where = f"run file '{source}': checkpoint"
        try:
            g = f[GROUP]
            if not isinstance(g, h5py.Group) or not isinstance(g.get("integrator"), h5py.Group):
                raise CheckpointError(f"{where}: /checkpoint/integrator is missing")
            a, state = g.attrs, g["integrator"]
            name = _text(a, "integrator", where)
            if name not in INTEGRATORS:
                raise CheckpointError(
                    f"{where}: attribute integrator = {name!r}: must be one of {', '.join(INTEGRATORS)}"
                )
            positions = _array(g, "positions", where, None)
            n = positions.shape[0]
            integrator = {}
            for key in state.attrs:
                if key not in STATE_SCALARS:
                    raise CheckpointError(
                        f"{where}: integrator attribute {key!r} is not part of any integrator's state "
                        f"(known: {', '.join(STATE_SCALARS)})"
                    )
                integrator[key] = _number(state.attrs, key, where + " integrator", STATE_SCALARS[key])
            if "dt" not in integrator:
                raise CheckpointError(f"{where}: integrator attribute 'dt' is missing")
            for key in state:
                if key not in STATE_ARRAYS:
                    raise CheckpointError(
                        f"{where}: dataset /checkpoint/integrator/{key} is not part of any "
                        f"integrator's state (known: {', '.join(STATE_ARRAYS)})"
                    )
                integrator[key] = _array(state, key, where, n)
            carried = "fsal_strain_velocity" in integrator or "fsal_velocity" in integrator
            if carried != ("fsal_positions" in integrator):
                raise CheckpointError(
                    f"{where}: /checkpoint/integrator needs both or neither of a carried velocity "
                    f"({STATE_ARRAYS[0]}) and {STATE_ARRAYS[1]}"
                )
            driver = {}
            if "driver" in g:
                for key in g["driver"].attrs:
                    if key not in DRIVER_COUNTERS:
                        raise CheckpointError(
                            f"{where}: driver attribute {key!r} is not a counter of the run loop "
                            f"(known: {', '.join(DRIVER_COUNTERS)})"
                        )
                    driver[key] = _number(g["driver"].attrs, key, where + " driver", "real")
            ckpt = cls(
                step=_number(a, "step", where, "count"),
                strain=_number(a, "strain", where, "nonnegative"),
                frames=_number(a, "frames", where, "count"),
                wall_time=_number(a, "wall_time", where, "nonnegative"),
                positions=positions,
                integrator=integrator,
                integrator_name=name,
                scene=_text(a, "scene", where),
                driver=driver,
                status=str(_plain(f.attrs.get("status", "running"))),
            )
            if verify:
                ckpt._verify(a, where)
        except (KeyError, OSError) as exc:
            raise CheckpointError(f"{where}: incomplete or corrupt ({exc})") from None
        frames_on_file = f["trajectory/strain"].shape[0] if "trajectory/strain" in f else 0
        if check_frames and ckpt.frames > frames_on_file:
            raise CheckpointError(
                f"run file '{source}': the checkpoint needs {ckpt.frames} frames, the file has {frames_on_file}"
            )
        return ckpt

    def _verify(self, attrs, where: str) -> None:
        if "checksums" not in attrs:
            warnings.warn(
                f"{where} predates checksums (written before warpsheet stored them): its data is not verified",
                UnverifiedCheckpointWarning,
                stacklevel=3,
            )
            return
        try:
            stored = load_json(_text(attrs, "checksums", where))
            if not isinstance(stored, dict):
                raise ValueError("not a table")
        except ValueError as exc:
            raise CheckpointError(f"{where}: attribute checksums is unreadable ({exc})") from None
        if _plain(attrs.get("checksum_algorithm", CHECKSUM_ALGORITHM)) != CHECKSUM_ALGORITHM:
            raise CheckpointError(f"{where}: attribute checksum_algorithm must be {CHECKSUM_ALGORITHM}")
        actual = self.checksums()
        for part in sorted(set(stored) | set(actual)):
            if stored.get(part) != actual.get(part):
                raise CheckpointError(
                    f"{where}: {part} does not match its checksum (the file was damaged or edited "
                    "after it was written); refusing to resume from it"
                )


def read(path) -> Checkpoint:
    """The checkpoint of a run file, with a clear error for a missing, corrupt or foreign file."""
    with open_run(path) as f:
        try:
            return Checkpoint.from_file(f, str(path))
        except OSError as exc:  # a file that opens but whose contents are damaged
            raise CheckpointError(f"run file '{path}': unreadable ({exc})") from None


def scene_differences(stored, given) -> list[str]:
    """Fields in which `given` differs from the `stored` scene ("ca: stored 0.25, given 0.3")."""
    a, b = stored.to_dict(), given.to_dict()
    return [
        f"{key}: stored {a.get(key)!r}, given {b.get(key)!r}"
        for key in a
        if key not in RESUME_MAY_CHANGE and a.get(key) != b.get(key)
    ]


class Cadence:
    """When to commit a checkpoint: every `every_steps` steps and every `seconds` of wall time
    (0 turns either off)."""

    def __init__(self, every_steps: int, seconds: float, step: int = 0, clock=time.monotonic):
        self.every_steps, self.seconds, self.clock = int(every_steps), float(seconds), clock
        self.mark(step)

    def mark(self, step: int) -> None:
        """A checkpoint was just written at `step`."""
        self.last_step, self.last_time = step, self.clock()

    def due(self, step: int) -> bool:
        by_steps = self.every_steps > 0 and step - self.last_step >= self.every_steps
        by_time = self.seconds > 0 and self.clock() - self.last_time >= self.seconds
        return by_steps or by_time


# -- helpers ---------------------------------------------------------------------


def _is_array(value) -> bool:
    return hasattr(value, "numpy") or (isinstance(value, np.ndarray) and value.ndim > 0)


def _put(group: h5py.Group, name: str, value: np.ndarray) -> None:
    """Write a dataset, in place when its shape and type are unchanged (no space leaks)."""
    value = np.asarray(value)
    if name in group and group[name].shape == value.shape and group[name].dtype == value.dtype:
        group[name][...] = value
    else:
        if name in group:
            del group[name]
        group.create_dataset(name, data=value)  # contiguous: the checkpoint's SHA-256 checksums cover it


def _array_digest(value) -> str:
    value = np.ascontiguousarray(value)
    h = hashlib.sha256(f"{value.dtype.str} {value.shape}\n".encode())
    h.update(value.tobytes())
    return h.hexdigest()


def _canonical(value) -> str:
    """One text per value, whatever Python or NumPy type carried it (floats exactly, as hex)."""
    if isinstance(value, (bool, np.bool_)):
        return f"bool:{bool(value)}"
    if isinstance(value, (int, np.integer)):
        return f"int:{int(value)}"
    if isinstance(value, (float, np.floating)):
        return f"float:{float(value).hex()}"
    if isinstance(value, (str, bytes)):
        return "str:" + (value.decode() if isinstance(value, bytes) else value)
    raise TypeError(f"no canonical form for {type(value).__name__}")


def _scalars_digest(values: dict) -> str:
    text = "\n".join(f"{key}={_canonical(values[key])}" for key in sorted(values))
    return hashlib.sha256(text.encode()).hexdigest()


def _text(attrs, key: str, where: str) -> str:
    if key not in attrs:
        raise CheckpointError(f"{where}: attribute {key!r} is missing")
    value = _plain(attrs[key])
    if not isinstance(value, str):
        raise CheckpointError(f"{where}: attribute {key} = {value!r}: must be text"[:300])
    problem = utf8_problem(value)
    if problem:
        raise CheckpointError(f"{where}: attribute {key} {problem}")
    return value


def _number(attrs, key: str, where: str, kind: str):
    """A scalar attribute of `kind`: count (int >= 0), positive, nonnegative (finite floats)
    or real (any float, NaN and infinity included: counters start at NaN)."""
    if key not in attrs:
        raise CheckpointError(f"{where}: attribute {key!r} is missing")
    value = _plain(attrs[key])
    if kind == "count":
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise CheckpointError(f"{where}: attribute {key} = {value!r}: must be an integer >= 0")
        return value
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise CheckpointError(f"{where}: attribute {key} = {value!r}: must be a number")
    value = float(value)
    if kind == "real":
        return value
    if not math.isfinite(value) or value < 0 or (kind == "positive" and value == 0):
        raise CheckpointError(
            f"{where}: attribute {key} = {value!r}: must be a finite number {'> 0' if kind == 'positive' else '>= 0'}"
        )
    return value


def _array(group, key: str, where: str, n: int | None) -> np.ndarray:
    """A finite (N,3) float dataset (N = n, when given)."""
    full = f"{group.name.rstrip('/')}/{key}"
    if key not in group or not isinstance(group[key], h5py.Dataset):
        raise CheckpointError(f"{where}: dataset {full} is missing")
    ds = group[key]
    if (
        ds.dtype not in (np.float32, np.float64)
        or ds.ndim != 2
        or ds.shape[1] != 3
        or ds.shape[0] == 0
        or (n is not None and ds.shape[0] != n)
    ):
        raise CheckpointError(
            f"{where}: dataset {full} must be a float32/float64 array of shape "
            f"({'N' if n is None else n}, 3), is {ds.dtype} {ds.shape}"
        )
    value = ds[()]
    if not np.all(np.isfinite(value)):
        raise CheckpointError(f"{where}: dataset {full} holds non-finite values")
    return value


def _plain(value):
    """An HDF5 attribute as a plain Python value (np.float64 -> float, bytes -> str)."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def resume_point(path, scene, ckpt: Checkpoint | None = None) -> Checkpoint:
    """The checkpoint to continue run file `path` from (`ckpt`, if already read from it),
    checked against `scene`: a changed scene, or a run that finished or blew up, is refused
    with a SceneError."""
    ckpt = read(path) if ckpt is None else ckpt
    stored = Scene.from_dict(Scene.parse_toml_text(ckpt.scene, source=f"{path}:/checkpoint"))
    changed = scene_differences(stored, scene)
    if changed:
        raise SceneError(
            f"resume '{path}': the scene differs from the one the run was started with "
            f"({'; '.join(changed)}); a resume continues the stored scene unchanged "
            f'(start a new run with initial = "{path}" to change it)'
        )
    if ckpt.status in ("finished", "blew up"):
        done = "has finished" if ckpt.status == "finished" else "blew up (a resume would repeat it)"
        raise SceneError(f"resume '{path}': the run {done}; there is nothing to continue")
    return ckpt
