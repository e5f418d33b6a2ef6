"""What users measure on a state: half-length along the stretching axis and the
force dipole D = -sum_i F_i X_i^T (F_i the force on the fluid) with its eigenvalues."""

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


def net_force_and_torque(positions: np.ndarray, forces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sum of forces and of torques about the centroid (both vanish for internal forces)."""
    centred = positions - positions.mean(axis=0)
    return forces.sum(axis=0), np.cross(centred, forces).sum(axis=0)
