"""Names the conformation of a wrinkled sheet from one frame of node positions.

The shape is read, as in the literature, from a cut perpendicular to the
stretching axis through the sheet's centre: the cut of the triangle mesh by
that plane is an ordered polyline (the cross-section profile). Its signed
curvature, resampled at equal arc length and lightly smoothed, is split into
lobes of one curvature sign; the lobe count, their turning angles and the
symmetry of the curvature about the profile's midpoint name the shape:

    flat       the profile stays within `flat_tol` (relative) of a straight line
    taco       one lobe: a C-shaped fold (mirror-symmetric)
    S          two lobes of opposite sign (point-symmetric: antisymmetric curvature)
    M          three lobes, mirror-symmetric double fold, outer lobes turning < pi
    heart      three lobes, mirror-symmetric, outer lobes curled past pi
    double S   four lobes (point-symmetric)
    roll       a lobe that turns by more than `roll_turning` (1.8 pi: the profile
               wraps about once around itself; a C that only closes to a
               horseshoe stays a taco)
    other      anything else (more lobes, or a profile the rules above do not fit)

Mirror symmetry of the curve means kappa(s) = kappa(L - s) and point symmetry
(rotation by pi in the cut plane) kappa(s) = -kappa(L - s); the features report
the share of the curvature in the even and odd parts.

    name, features = classify(positions)              # reference disc mesh
    name, features = classify(positions, triangles=t, axis=(0, 0, 1))
    name, features = classify_cuts(positions)         # the most deformed of three cuts
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.ndimage import gaussian_filter1d

from warpsheet.core.mesh import disc

NAMES = ("flat", "taco", "S", "M", "heart", "double S", "roll", "other")


class Classification(NamedTuple):
    name: str
    features: dict


def classify(
    positions,
    axis=(0.0, 0.0, 1.0),
    triangles=None,
    station: float = 0.0,
    flat_tol: float = 0.03,
    min_lobe_turning: float = np.pi / 6,
    roll_turning: float = 1.8 * np.pi,
    samples: int = 96,
) -> Classification:
    """Conformation name of the sheet at `positions` (N,3) and the features used.

    `axis` is the stretching axis; `triangles` (M,3) the mesh (default: the
    reference disc with N nodes); `station` the cut's place along the axis, as
    a fraction of the half-length from the centre (0 = middle).
    """
    x = np.asarray(positions, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) < 3:
        raise ValueError(f"positions must be an (N,3) array, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("positions contain NaN or infinity")
    tris = _default_triangles(len(x)) if triangles is None else np.asarray(triangles, dtype=np.int64)
    e3 = np.asarray(axis, dtype=np.float64)
    if e3.shape != (3,) or not np.linalg.norm(e3) > 0:
        raise ValueError(f"axis must be a non-zero 3-vector, got {axis!r}")
    e3 = e3 / np.linalg.norm(e3)
    e1, e2 = _plane_basis(e3)

    centred = x - x.mean(axis=0)
    s = centred @ e3
    half_length = 0.5 * float(s.max() - s.min())
    level = 0.5 * (s.max() + s.min()) + station * half_length
    # A tiny offset keeps the cutting plane off nodes of a symmetric mesh.
    level += 1e-9 * max(half_length, 1e-12)
    cut = _longest_cut(centred, tris, s - level)
    if cut is None or len(cut) < 3:
        raise ValueError("the cutting plane does not cross the sheet")
    profile = np.stack([cut @ e1, cut @ e2], axis=1)

    curve, length = _resample(profile, samples)
    chord = curve[-1] - curve[0]
    # Flatness: largest distance from the best-fit line, relative to the cut length.
    centred_curve = curve - curve.mean(axis=0)
    _, sing, vt = np.linalg.svd(centred_curve, full_matrices=False)
    deviation = float(np.abs(centred_curve @ vt[1]).max()) / length

    ds = length / (samples - 1)
    tangent = np.diff(curve, axis=0)
    theta = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    theta = _smooth(theta, sigma=max(1.0, samples / 48))
    kappa = np.gradient(theta, ds)
    total_turning = float(theta[-1] - theta[0])
    lobes = _lobes(np.diff(theta), min_lobe_turning)

    reversed_kappa = kappa[::-1]
    norm = float(np.sum(kappa**2)) or 1.0
    mirror = float(np.sum((0.5 * (kappa + reversed_kappa)) ** 2)) / norm
    point = float(np.sum((0.5 * (kappa - reversed_kappa)) ** 2)) / norm

    features = {
        "profile": profile,
        "cut_length": length,
        "chord": float(np.linalg.norm(chord)),
        "deviation": deviation,
        "total_turning": total_turning,
        "lobes": lobes,
        "mirror_symmetry": mirror,
        "point_symmetry": point,
        "half_length": half_length,
        "station": station,
    }
    return Classification(_name(deviation, lobes, flat_tol, roll_turning), features)


def classify_cuts(positions, stations=(0.0, 0.5, -0.5), **options) -> Classification:
    """The classification of the most deformed of the cuts at `stations` (a non-flat one before
    a flat one, then the largest deviation): a long stretched sheet can wrinkle away from its
    middle, where the central cut alone would call it flat. `options` go to classify."""
    cuts = [classify(positions, station=station, **options) for station in stations]
    return max(cuts, key=lambda c: (c.name != "flat", c.features["deviation"]))


def _name(deviation, lobes, flat_tol, roll_turning) -> str:
    if deviation < flat_tol or not lobes:
        return "flat"
    turning = np.abs(np.asarray(lobes))
    if turning.max() >= roll_turning and len(lobes) <= 2:
        return "roll"
    if len(lobes) == 1:
        return "taco"
    if len(lobes) == 2:
        return "S"
    if len(lobes) == 3:
        return "heart" if 0.5 * (turning[0] + turning[2]) > np.pi else "M"
    if len(lobes) == 4:
        return "double S"
    return "other"


def _lobes(dtheta: np.ndarray, min_turning: float) -> list[float]:
    """Turning angles of runs of one curvature sign; weak runs merge into their neighbours."""
    runs: list[float] = []
    for d in dtheta:
        if runs and (runs[-1] == 0 or d == 0 or np.sign(d) == np.sign(runs[-1])):
            runs[-1] += float(d)
        else:
            runs.append(float(d))
    # Drop the weakest run below the threshold into its neighbours, until none is left.
    while len(runs) > 1:
        weakest = int(np.argmin(np.abs(runs)))
        if abs(runs[weakest]) >= min_turning:
            break
        left = runs[weakest - 1] if weakest > 0 else None
        right = runs[weakest + 1] if weakest + 1 < len(runs) else None
        merged = runs[weakest] + (left or 0.0) + (right or 0.0)
        lo = weakest - (left is not None)
        hi = weakest + (right is not None)
        runs[lo : hi + 1] = [merged]
    return [r for r in runs if abs(r) >= min_turning]


def _smooth(values: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing that keeps a linear trend at the ends (constant curvature stays constant)."""
    pad = int(np.ceil(4 * sigma))
    fit = max(2, min(len(values) // 4, pad))
    head_slope = (values[fit - 1] - values[0]) / (fit - 1)
    tail_slope = (values[-1] - values[-fit]) / (fit - 1)
    head = values[0] - head_slope * np.arange(pad, 0, -1)
    tail = values[-1] + tail_slope * np.arange(1, pad + 1)
    padded = np.concatenate([head, values, tail])
    return gaussian_filter1d(padded, sigma, mode="nearest")[pad : pad + len(values)]


def _resample(points: np.ndarray, samples: int) -> tuple[np.ndarray, float]:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-12])
    points = points[keep]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    length = float(arc[-1])
    if length <= 0:
        raise ValueError("the cross-section has zero length")
    grid = np.linspace(0.0, length, samples)
    return np.stack([np.interp(grid, arc, points[:, k]) for k in range(2)], axis=1), length


def _plane_basis(e3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane normal to e3 (x, y for e3 = z)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(e3[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = helper - (helper @ e3) * e3
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(e3, e1)


def _longest_cut(x: np.ndarray, triangles: np.ndarray, f: np.ndarray) -> np.ndarray | None:
    """Intersection of the mesh with the level set f = 0, as the longest ordered polyline."""
    above = f > 0
    segments = []
    for tri in triangles:
        crossing = []
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            if above[a] != above[b]:
                crossing.append((min(a, b), max(a, b)))
        if len(crossing) == 2:
            segments.append(crossing)
    if not segments:
        return None
    neighbours: dict[tuple, list[tuple]] = {}
    for p, q in segments:
        neighbours.setdefault(p, []).append(q)
        neighbours.setdefault(q, []).append(p)
    unvisited = set(neighbours)
    chains = []
    # Start open chains at their ends (edge points on one segment only), then any loops.
    starts = [k for k, v in neighbours.items() if len(v) == 1] + list(neighbours)
    for start in starts:
        if start not in unvisited:
            continue
        chain = [start]
        unvisited.discard(start)
        while True:
            nxt = [k for k in neighbours[chain[-1]] if k in unvisited]
            if not nxt:
                break
            chain.append(nxt[0])
            unvisited.discard(nxt[0])
        chains.append(chain)

    def point(edge):
        a, b = edge
        t = f[a] / (f[a] - f[b])
        return x[a] + t * (x[b] - x[a])

    polylines = [np.array([point(e) for e in chain]) for chain in chains]
    lengths = [np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in polylines]
    return polylines[int(np.argmax(lengths))]


def _default_triangles(n_nodes: int) -> np.ndarray:
    """Triangles of the reference disc with n_nodes = 2n^2 + 2n + 1 nodes."""
    n = int(round((-2 + np.sqrt(4 - 8 * (1 - n_nodes))) / 4))
    if 2 * n * n + 2 * n + 1 != n_nodes:
        raise ValueError(f"{n_nodes} nodes is not a reference disc (2n^2+2n+1 nodes); pass triangles= for other meshes")

    return disc(n).triangles.astype(np.int64)
