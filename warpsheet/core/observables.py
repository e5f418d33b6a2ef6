"""What users measure on a state: half-length along the stretching axis, the
force dipole D = -sum_i F_i X_i^T (F_i the force on the fluid) with its eigenvalues,
and the in-plane material rotation of a sheet against its reference mesh."""

from __future__ import annotations

import numpy as np


def half_length(positions: np.ndarray, axis: np.ndarray) -> float:
    """Half the extent of the sheet along `axis` (1 for the disc at rest)."""
    s = positions @ axis
    return 0.5 * float(s.max() - s.min())


def force_dipole(positions: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """D = -sum_i F_i X_i^T, positions taken about the centroid."""
    centred = positions - positions.mean(axis=0)
    return -np.einsum("ni,nj->ij", forces, centred)


def dipole_eigenvalues(dipole: np.ndarray) -> np.ndarray:
    """Eigenvalues of the symmetric part of D, in ascending order."""
    return np.linalg.eigvalsh(0.5 * (dipole + dipole.T))


def material_rotation(reference: np.ndarray, positions: np.ndarray) -> float:
    """In-plane rotation (degrees, from x towards z) of the material against the reference:
    the rotation factor of the polar decomposition of the least-squares linear map taking
    the centred reference (x, z) to the centred state. A stretch along any axis does not
    enter it (S R = R (R^T S R)), so it follows the lattice, not the shape."""
    a = reference[:, [0, 2]] - reference[:, [0, 2]].mean(axis=0)
    b = positions[:, [0, 2]] - positions[:, [0, 2]].mean(axis=0)
    linear = (b.T @ a) @ np.linalg.inv(a.T @ a)
    u, _, vt = np.linalg.svd(linear)
    rot = u @ vt
    return float(np.degrees(np.arctan2(rot[1, 0], rot[0, 0])))
