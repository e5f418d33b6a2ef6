"""Stability files as initial states: the steady state of a `warpsheet stability`
file plus one of its modes (`initial = "mode:FILE.h5#K"`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from warpsheet.core.scene import SceneError
from warpsheet.io.safety import open_plain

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
        modes = f["stability/modes"]
        if not 0 <= k < modes.shape[0]:
            raise SceneError(f"{where}: the file has modes 0 to {modes.shape[0] - 1}")
        steady = f["steady/positions"][:]
        if len(steady) != n_nodes:
            raise SceneError(f"{where}: has {len(steady)} nodes but the mesh has {n_nodes}")
        mode = modes[k]
        normal = f["steady"].attrs["normal"]
    return steady + amplitude * np.outer(real_shape(mode), normal)
