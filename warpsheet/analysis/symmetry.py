"""Symmetry sectors of a vector space under commuting involutions (mirrors).

Continuation uses them twice: a state invariant under mirrors S_1..S_k is traced
in the fixed-point subspace {z : S_i z = z} (there a mirror-breaking eigenvalue
of the Jacobian cannot touch the Newton solves), and the Jacobian at such a
state is block-diagonal in the 2^k isotypic sectors {z : S_i z = s_i z}, s_i = +-1,
so each sector's eigenvalues, determinant sign and null vector can be watched
apart. A real eigenvalue that crosses zero in a sector that is odd under S_i is a
branch point where the mirror S_i breaks.

Operators are matrices (dense or scipy.sparse). Signed permutations (each row one
entry +-1, the case of mesh mirrors) get an exact sparse orbit basis; anything
else an eigen-decomposition of the dense projector.

`mesh_mirror` and `mirror_image` take a run file's state to its mirror image across the
stretching axis, node labels mirrored too, so that the same seeded noise meets the other image.
"""

from __future__ import annotations

import itertools
import shutil
from pathlib import Path

import h5py
import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree


def sector_label(names: list[str], signs: tuple[int, ...]) -> str:
    """'all' without symmetries, 'even' in the fixed-point sector, else 'odd in NAME & NAME'."""
    if not names:
        return "all"
    odd = [n for n, s in zip(names, signs) if s < 0]
    return "even" if not odd else "odd in " + " & ".join(odd)


def broken_by(label: str) -> list[str]:
    """Names of the symmetries a sector's vectors are odd under."""
    return label[len("odd in ") :].split(" & ") if label.startswith("odd in ") else []


def _is_signed_permutation(op: sp.csr_matrix) -> bool:
    op = op.tocsr()
    op.eliminate_zeros()
    return bool(
        np.all(np.diff(op.indptr) == 1)
        and np.allclose(np.abs(op.data), 1.0)
        and len(np.unique(op.indices)) == op.shape[1]
    )


def isotypic_bases(ops: list, names: list[str], dim: int, sparse: bool = False) -> dict:
    """Orthonormal bases (dim x m_s) of every sector, keyed by `sector_label`.

    The ops must be commuting involutions (S^2 = I, S_i S_j = S_j S_i); sectors
    that are empty are left out. Without ops: {'all': identity}. With `sparse`, the
    bases of signed permutations are scipy.sparse (CSC) matrices: a column per orbit
    of at most 2^k entries, so applying one costs O(dim), not O(dim m_s)."""
    if not ops:
        return {"all": np.eye(dim)}
    mats = [sp.csr_matrix(op) for op in ops]
    eye = sp.identity(dim, format="csr")
    out = {}
    signed = all(_is_signed_permutation(m) for m in mats)
    if signed:
        # Orbit of each index under the group; one representative (its smallest index) per orbit.
        support = eye.copy()
        for m in mats:
            support = support + abs(m) @ support
        support = support.tocsc()
        reps = [j for j in range(dim) if support.indices[support.indptr[j] : support.indptr[j + 1]].min() == j]
    for signs in itertools.product((1, -1), repeat=len(mats)):
        proj = eye
        for s, m in zip(signs, mats):
            proj = (0.5 * (eye + s * m)) @ proj
        if signed:
            # Projections of distinct orbits are orthogonal: normalised, they are the basis.
            cols = sp.csc_matrix(proj[:, reps])
            cols.sort_indices()
            norms = np.sqrt(np.asarray(cols.multiply(cols).sum(axis=0)).ravel())
            keep = np.flatnonzero(norms > 1e-12)
            basis = sp.csc_matrix(cols[:, keep])
            basis.data /= np.repeat(norms[keep], np.diff(basis.indptr))
            if not sparse:
                basis = basis.toarray()
        else:
            w, vecs = np.linalg.eigh(proj.toarray())
            basis = vecs[:, w > 0.5]
        if basis.shape[1]:
            out[sector_label(names, signs)] = basis
    return out


def fixed_subspace(ops: list, dim: int):
    """Orthonormal basis of the vectors every op leaves unchanged: sparse (CSC) for signed
    permutations (a chart's every Newton step applies it twice), else dense."""
    names = [f"s{i}" for i in range(len(ops))]
    return isotypic_bases(ops, names, dim, sparse=True).get("even" if ops else "all", np.zeros((dim, 0)))


def is_invariant(op, z: np.ndarray, tol: float = 1e-7) -> bool:
    """|S z - z| small against |z| (max-norm)."""
    return float(np.abs(op @ z - z).max()) <= tol * max(1.0, float(np.abs(z).max()))


def mesh_mirror(reference: np.ndarray, triangles: np.ndarray, axis: int = 0, tol: float = 1e-12) -> np.ndarray:
    """The node permutation of the mirror `axis` -> -`axis` of a reference mesh: node i's mirror
    point is node perm[i]. ValueError where the mesh does not map onto itself (nodes or triangles)."""
    sign = np.ones(3)
    sign[axis] = -1.0
    distance, perm = cKDTree(reference).query(reference * sign)
    if (
        distance.max() > tol
        or len(set(perm.tolist())) != len(perm)
        or {tuple(sorted(t)) for t in triangles.tolist()} != {tuple(sorted(t)) for t in perm[triangles].tolist()}
    ):
        raise ValueError(f"the mesh is not mirror-symmetric across {'xyz'[axis]} = 0")
    return perm


def mirror_image(run_file: str | Path, out: str | Path, axis: int = 0) -> Path:
    """A copy of `run_file` whose positions (every trajectory frame and the checkpoint) are
    mirrored across `axis` = 0 (the stretching axis x by default) with node labels mirrored too:
    node i takes the mirrored position of the node at its mirror point in the reference disc.
    A plain reflection of the positions would mirror a later seeded perturbation with them."""
    with h5py.File(run_file, "r") as f:
        reference, triangles = f["mesh/reference"][...], f["mesh/triangles"][...]
    try:
        perm = mesh_mirror(reference, triangles, axis)
    except ValueError as exc:
        raise ValueError(f"{run_file}: {exc}") from None
    out = Path(out)
    shutil.copy(run_file, out)
    sign = np.ones(3)
    sign[axis] = -1.0
    with h5py.File(out, "r+") as f:
        for name in ("trajectory/positions", "checkpoint/positions"):
            if name in f:
                f[name][...] = f[name][...][..., perm, :] * sign
    return out
