"""Stability files as initial states: the steady state of a `warpsheet stability`
file plus one of its modes (`initial = "mode:FILE.h5#K"`)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from warpsheet.core.scene import SceneError
from warpsheet.io.safety import open_plain, unwritten_part

MODE_FILE_KIND = "warpsheet stability"


def real_shape(mode: np.ndarray) -> np.ndarray:
    """A real picture of a (possibly complex) mode: phase turned to the largest real part, max |w| = 1."""
    mode = np.asarray(mode, dtype=np.complex128)
    # The phase maximising |Re(e^{i a} w)| is half the angle of sum(w^2).
    phase = -0.5 * np.angle(np.sum(mode * mode))
    w = np.real(mode * np.exp(1j * phase))
    big = np.abs(w).max()
    w = w / big if big > 0 else w
    return w * np.sign(w[np.argmax(np.abs(w))])


def seeded_state(path, k: int, amplitude: float, n_nodes: int, field: str = "initial") -> np.ndarray:
    """Steady state of a stability file plus its mode k, scaled to a largest out-of-plane displacement `amplitude`."""
    path = Path(path)
    where = f"scene.{field} = 'mode:{path}#{k}'"
    with open_plain(path, where, SceneError) as f:  # checked as plain data before anything is read
        if f.attrs.get("kind") != MODE_FILE_KIND or "stability/modes" not in f:
            raise SceneError(f"{where}: not a file written by `warpsheet stability`")
        modes = _dataset(f, "stability/modes", where)
        steady = _dataset(f, "steady/positions", where)
        if modes.ndim != 2 or steady.ndim != 2 or steady.shape[1] != 3:
            raise SceneError(
                f"{where}: datasets /stability/modes {modes.shape} and /steady/positions {steady.shape} "
                "must have shapes (K, N) and (N, 3)"
            )
        if not 0 <= k < modes.shape[0]:
            raise SceneError(f"{where}: the file has modes 0 to {modes.shape[0] - 1}")
        if steady.shape[0] != n_nodes or modes.shape[1] != n_nodes:
            raise SceneError(f"{where}: has {steady.shape[0]} nodes but the mesh has {n_nodes}")
        steady, mode = steady[()], modes[k]
        normal = np.asarray(f["steady"].attrs.get("normal", np.zeros(0)), dtype=np.float64)
    if normal.shape != (3,):
        raise SceneError(f"{where}: attribute normal of /steady must be a 3-vector")
    x = steady + amplitude * np.outer(real_shape(mode), normal)
    if not np.all(np.isfinite(x)):
        raise SceneError(f"{where}: /steady/positions, mode {k} or the normal hold NaN or infinity")
    return x


def _dataset(f, name: str, where: str):
    """Dataset `name`, or a SceneError naming it when it is missing or not fully stored."""
    ds = f.get(name)
    if not isinstance(ds, h5py.Dataset):
        raise SceneError(f"{where}: dataset /{name} is missing (the file is damaged)")
    problem = unwritten_part(ds)
    if problem:
        raise SceneError(f"{where}: dataset /{name} {problem} (the file is damaged)")
    return ds
