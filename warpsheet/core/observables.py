"""What users measure on a state: half-length along the stretching axis, the
force dipole D = -sum_i F_i X_i^T (F_i the force on the fluid) with its eigenvalues,
the in-plane material rotation of a sheet against its reference mesh, and the
principal stretches of its triangles."""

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


def deformation_gradients(
    reference: np.ndarray, triangles: np.ndarray, positions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per linear triangle: the deformation gradient F = Ds Dm^-1 (M, 3, 2) against the flat
    reference (x, z), and the reference area (M,)."""
    ref = reference[:, [0, 2]]
    t = triangles
    dm = np.stack([ref[t[:, 1]] - ref[t[:, 0]], ref[t[:, 2]] - ref[t[:, 0]]], axis=2)
    ds = np.stack([positions[t[:, 1]] - positions[t[:, 0]], positions[t[:, 2]] - positions[t[:, 0]]], axis=2)
    return ds @ np.linalg.inv(dm), 0.5 * np.abs(np.linalg.det(dm))


def principal_stretches(reference: np.ndarray, triangles: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """(M, 2) principal stretches of each linear triangle, largest first: the square roots of
    the eigenvalues of C = F^T F (`deformation_gradients`). A rigid motion gives 1, 1; a
    stretch by a along x and b along z gives a, b."""
    f, _ = deformation_gradients(reference, triangles, positions)
    eig = np.linalg.eigvalsh(np.swapaxes(f, 1, 2) @ f)
    return np.sqrt(np.clip(eig[:, ::-1], 0.0, None))
