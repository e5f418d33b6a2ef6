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
    /last_good/positions       (N,3), only after a blow-up
    attrs: scene (TOML text), warpsheet_version, warp_version, device, precision,
           active_terms, left_out, stop_reason, steps, wall_time, dt, status
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from .scene import Scene, SceneError


class RunFileError(ValueError):
    """A run file that is missing, unreadable or not a warpsheet run."""


def _version() -> str:
    from . import __version__

    return __version__


class RunWriter:
    """Writes a run file frame by frame, flushing after each so a killed run keeps what it had."""

    def __init__(self, path, scene: Scene, mesh, model, overwrite: bool = False):
        import warp as wp

        self.path = Path(path)
        check_writable(self.path, overwrite)
        self.file = h5py.File(self.path, "w")
        f = self.file
        f.attrs.update(
            scene=scene.to_toml(),
            warpsheet_version=_version(),
            warp_version=wp.__version__,
            device=str(model.device),
            precision=scene.precision,
            active_terms=model.active,
            left_out=[f"{name}: {why}" for name, why in model.left_out] or [""],
            status="running",
        )
        f["mesh/triangles"] = mesh.triangles.astype(np.int32)
        f["mesh/reference"] = mesh.vertices
        n = mesh.n_nodes
        self._sets = {
            "trajectory/strain": f.create_dataset("trajectory/strain", (0,), maxshape=(None,), dtype="f8"),
            "trajectory/positions": f.create_dataset(
                "trajectory/positions", (0, n, 3), maxshape=(None, n, 3), dtype="f8", chunks=(1, n, 3)
            ),
            "observables/strain": f.create_dataset("observables/strain", (0,), maxshape=(None,), dtype="f8"),
            "observables/half_length": f.create_dataset("observables/half_length", (0,), maxshape=(None,), dtype="f8"),
            "observables/dipole": f.create_dataset("observables/dipole", (0, 3, 3), maxshape=(None, 3, 3), dtype="f8"),
            "observables/dipole_eigenvalues": f.create_dataset(
                "observables/dipole_eigenvalues", (0, 3), maxshape=(None, 3), dtype="f8"
            ),
        }

    def append(self, obs: dict) -> None:
        values = {
            "trajectory/strain": obs["strain"],
            "trajectory/positions": obs["positions"],
            "observables/strain": obs["strain"],
            "observables/half_length": obs["half_length"],
            "observables/dipole": obs["dipole"],
            "observables/dipole_eigenvalues": obs["dipole_eigenvalues"],
        }
        for key, value in values.items():
            ds = self._sets[key]
            ds.resize(ds.shape[0] + 1, axis=0)
            ds[-1] = value
        self.file.flush()

    def finish(self, stop_reason: str, steps: int, wall_time: float, blowup=None) -> None:
        a = self.file.attrs
        a.update(stop_reason=stop_reason, steps=steps, wall_time=wall_time, status="finished")
        if blowup is not None:
            a.update(status="blew up", blowup_cause=blowup.cause, blowup_strain=blowup.strain, blowup_knob=blowup.knob)
            if blowup.last_good is not None:
                self.file["last_good/positions"] = blowup.last_good
                self.file["last_good"].attrs["strain"] = blowup.last_good_strain
        self.file.close()


def check_writable(path: Path, overwrite: bool) -> None:
    """Refuse an existing output (unless overwrite) or a directory we cannot write to."""
    import os

    if path.exists() and not overwrite:
        raise SceneError(f"output '{path}' exists; pass --overwrite to replace it")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise SceneError(f"output '{path}': directory '{parent}' does not exist")
    if not os.access(parent, os.W_OK):
        raise SceneError(f"output '{path}': directory '{parent}' is not writable")


def open_run(path) -> h5py.File:
    """Open a run file for reading, with a clear error for missing or corrupt files."""
    path = Path(path)
    if not path.is_file():
        raise RunFileError(f"run file '{path}': no such file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise RunFileError(f"run file '{path}': not a readable HDF5 file ({exc})") from None
    if "scene" not in f.attrs or "trajectory/positions" not in f:
        f.close()
        raise RunFileError(f"run file '{path}': not a warpsheet run (no scene or trajectory)")
    return f


def read_frame(path, strain: float | None = None, field: str = "initial") -> np.ndarray:
    """Positions of the last frame, or of the frame nearest `strain`."""
    try:
        with open_run(path) as f:
            traj = f["trajectory/positions"]
            if traj.shape[0] == 0:
                raise RunFileError(f"run file '{path}': has no frames")
            if strain is None:
                return traj[-1].astype(np.float64)
            strains = f["trajectory/strain"][:]
            return traj[int(np.argmin(np.abs(strains - strain)))].astype(np.float64)
    except RunFileError as exc:
        raise SceneError(f"scene.{field}: {exc}") from None


def read_scene(path) -> Scene:
    with open_run(path) as f:
        text = f.attrs["scene"]
    return Scene.from_dict(Scene.parse_toml_text(text, source=str(path)))


def summary(path) -> str:
    """Human-readable description of a run file (for `warpsheet info`)."""
    with open_run(path) as f:
        a = dict(f.attrs)
        strain = f["observables/strain"][:]
        hl = f["observables/half_length"][:]
        eig = f["observables/dipole_eigenvalues"][:]
        n = f["mesh/reference"].shape[0]
        m = f["mesh/triangles"].shape[0]
        frames = f["trajectory/positions"].shape[0]
        last = f["trajectory/positions"][-1] if frames else None
        lines = [
            f"run file: {path}",
            f"status: {a.get('status', '?')}, stop reason: {a.get('stop_reason', '?')}, steps: {a.get('steps', '?')}, "
            f"wall time: {float(a.get('wall_time', float('nan'))):.2f} s",
            f"mesh: {n} nodes, {m} triangles; device {a.get('device')}, {a.get('precision')}; "
            f"warpsheet {a.get('warpsheet_version')}, warp {a.get('warp_version')}",
            f"frames: {frames}, strain {strain[0] if len(strain) else 0:.4g} to {strain[-1] if len(strain) else 0:.4g}",
        ]
        if len(hl):
            lines.append(f"final half-length l = {hl[-1]:.6g}; dipole eigenvalues = {np.array2string(eig[-1], precision=5)}")
        if "blowup_cause" in a:
            lines.append(f"blew up at strain {a['blowup_strain']:.4g}: {a['blowup_cause']}")
        lines.append("active terms: " + "; ".join(a.get("active_terms", [])))
        lines.extend(f"left out: {s}" for s in a.get("left_out", []) if s)
        lines.append("scene:")
        lines.extend("  " + s for s in str(a["scene"]).strip().splitlines())
    return "\n".join(lines)
