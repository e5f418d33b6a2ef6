"""Triangulated flat sheets: the built-in disc families, loading through trimesh,
mesh quality, and the connectivity the force terms need (hinges, rings of neighbours).

Every sheet lives in the x-z plane (normal along y) with its centroid at the
origin. A loaded mesh that already lies in a coordinate plane keeps its axes (it
is only translated, and permuted into x-z); any other flat mesh is turned by the
smallest rotation that takes its normal to y. Neither rule depends on round-off,
and the placement applied is kept on the mesh (`SheetMesh.rotation`,
`SheetMesh.translation`) and stored in run files.

Disc families (`build_disc`), all of radius 1 with 4n nodes on the rim:
- "diamond": the study's disc, a diamond of 4 fans split into n^2 triangles each
  and pushed radially onto the circle; its lattice has preferred directions.
- "hex": an equilateral (hexagonal-lattice) disc; the lattice is isotropic at
  leading order. Node count the nearest the lattice allows to the diamond disc's
  (within 3% at n = 10, 0.5% from n = 14 on).
- "delaunay": an unstructured quality mesh: seeded random interior nodes,
  Delaunay triangulation (SciPy's Qhull) and area-weighted centroid smoothing.
  The same node count as the diamond disc of the same n.
"""

from __future__ import annotations

import dataclasses
from functools import cached_property
from pathlib import Path

import numpy as np

from warpsheet.core.inputs import NotReadable, read_regular


class MeshError(ValueError):
    """A mesh that cannot be simulated; the message says what is wrong."""


@dataclasses.dataclass(frozen=True, eq=False)
class SheetMesh:
    """A flat triangulated sheet: vertices (N,3) in the x-z plane, triangles (M,3).

    `rotation` (3,3) and `translation` (3,) record how the vertices were placed:
    vertices = (source vertices - translation) @ rotation.T, where the source is the
    file (for a loaded mesh) or the unrotated built-in disc. `label` names the mesh."""

    vertices: np.ndarray
    triangles: np.ndarray
    rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    label: str = ""

    @property
    def n_nodes(self) -> int:
        return len(self.vertices)

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    @cached_property
    def edges(self) -> np.ndarray:
        """Unique undirected edges (E,2), i < j."""
        t = self.triangles
        e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
        return np.unique(np.sort(e, axis=1), axis=0)

    @cached_property
    def edge_lengths(self) -> np.ndarray:
        e = self.edges
        return np.linalg.norm(self.vertices[e[:, 0]] - self.vertices[e[:, 1]], axis=1)

    @property
    def l_min(self) -> float:
        """Shortest edge of the reference mesh."""
        return float(self.edge_lengths.min())

    @property
    def spacing(self) -> float:
        """Node spacing from the node count: R / n_eq, where R is the mean distance of the rim
        nodes from their centroid and n_eq solves 2 n^2 + 2 n + 1 = N (the diamond disc's count).
        For a diamond disc it is its l_min = 1/n (to round-off); unlike l_min it does not follow one short
        edge of a noisy mesh."""
        rim = self.vertices[self.boundary_nodes]
        radius = float(np.linalg.norm(rim - rim.mean(axis=0), axis=1).mean())
        n_eq = (np.sqrt(2.0 * self.n_nodes - 1.0) - 1.0) / 2.0
        return radius / max(n_eq, 1e-300)

    def regularisation_length(self, rule: str) -> float:
        """The length that kappa is set against: "l_min" (the study's rule) or "spacing"."""
        if rule == "l_min":
            return self.l_min
        if rule == "spacing":
            return self.spacing
        raise MeshError(f"kappa_rule = {rule!r}: must be l_min or spacing")

    @cached_property
    def quality(self) -> dict[str, float]:
        """Smallest and largest triangle angle (degrees), edge-length spread (largest over
        shortest; standard deviation over mean), l_min, spacing and node counts."""
        xz = self.vertices[:, [0, 2]]
        corners = xz[self.triangles]
        angles = []
        for k in range(3):
            a = corners[:, (k + 1) % 3] - corners[:, k]
            b = corners[:, (k + 2) % 3] - corners[:, k]
            cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
            angles.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
        angles = np.concatenate(angles)
        lengths = self.edge_lengths
        return {
            "min_angle": float(angles.min()),
            "max_angle": float(angles.max()),
            "edge_ratio": float(lengths.max() / lengths.min()),
            "edge_cv": float(lengths.std() / lengths.mean()),
            "l_min": self.l_min,
            "spacing": self.spacing,
            "nodes": self.n_nodes,
            "boundary_nodes": len(self.boundary_nodes),
        }

    def describe(self) -> str:
        """One line for logs: what the mesh is and its quality."""
        q = self.quality
        name = f"{self.label}: " if self.label else ""
        return (
            f"mesh {name}{self.n_nodes} nodes ({q['boundary_nodes']} on the rim), {self.n_triangles} triangles; "
            f"angles {q['min_angle']:.1f} to {q['max_angle']:.1f} deg, edges {q['edge_ratio']:.2f}:1 "
            f"(cv {q['edge_cv']:.3f}), l_min {q['l_min']:.4g}, spacing {q['spacing']:.4g}"
        )

    @cached_property
    def hinges(self) -> np.ndarray:
        """Interior edges as (i, j, k, l): triangles (i, j, k) and (j, i, l), same orientation."""
        directed = {}
        for tri in self.triangles:
            for a in range(3):
                i, j, k = tri[a], tri[(a + 1) % 3], tri[(a + 2) % 3]
                directed[(int(i), int(j))] = int(k)
        out = [(i, j, k, directed[(j, i)]) for (i, j), k in directed.items() if i < j and (j, i) in directed]
        return np.array(out, dtype=np.int32).reshape(-1, 4)

    @cached_property
    def boundary_nodes(self) -> np.ndarray:
        t = self.triangles
        e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
        uniq, counts = np.unique(e, axis=0, return_counts=True)
        return np.unique(uniq[counts == 1])

    def neighbours_within(self, rings: int) -> list[np.ndarray]:
        """For each node, the sorted nodes within `rings` edges of it (itself included)."""
        n = self.n_nodes
        adjacency = [[] for _ in range(n)]
        for i, j in self.edges:
            adjacency[i].append(j)
            adjacency[j].append(i)
        result = []
        for start in range(n):
            seen = {start}
            frontier = [start]
            for _ in range(rings):
                frontier = [m for v in frontier for m in adjacency[v] if m not in seen]
                seen.update(frontier)
            result.append(np.array(sorted(seen), dtype=np.int32))
        return result

    @cached_property
    def reference_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Per triangle: inverse reference edge matrix Dm^-1 (M,2,2) and reference area (M,)."""
        xz = self.vertices[:, [0, 2]]
        t = self.triangles
        dm = np.stack([xz[t[:, 1]] - xz[t[:, 0]], xz[t[:, 2]] - xz[t[:, 0]]], axis=2)  # columns = edges
        det = dm[:, 0, 0] * dm[:, 1, 1] - dm[:, 0, 1] * dm[:, 1, 0]
        return np.linalg.inv(dm), 0.5 * np.abs(det)

    def signed_areas(self, positions: np.ndarray) -> np.ndarray:
        """Signed triangle areas of `positions` projected on the x-z plane."""
        p = positions[..., [0, 2]]
        t = self.triangles
        a = p[..., t[:, 1], :] - p[..., t[:, 0], :]
        b = p[..., t[:, 2], :] - p[..., t[:, 0], :]
        return 0.5 * (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])

    def export(self, path: str | Path, positions: np.ndarray | None = None) -> None:
        """Write the sheet (or a deformed state of it) through trimesh, format by extension;
        text formats with 17 digits, so that a float64 mesh reads back exactly."""
        import trimesh  # only for mesh files

        verts = self.vertices if positions is None else positions
        digits = {"digits": 17} if Path(path).suffix.lower() in TEXT_FORMATS else {}
        trimesh.Trimesh(verts, self.triangles, process=False).export(str(path), **digits)

    def rotated(self, angle: float) -> SheetMesh:
        """The sheet turned in its plane by `angle` degrees (from x towards z) about its centroid."""
        if angle == 0:
            return self
        rot = in_plane_rotation(angle)
        centre = self.vertices.mean(axis=0)
        vertices = (self.vertices - centre) @ rot.T
        vertices[:, 1] = 0.0
        label = f"{self.label}, turned {angle:g} deg" if self.label else f"turned {angle:g} deg"
        return SheetMesh(
            vertices,
            self.triangles,
            rotation=rot @ self.rotation,
            translation=self.translation + np.linalg.solve(self.rotation, centre),
            label=label,
        )


def in_plane_rotation(angle: float) -> np.ndarray:
    """Rotation by `angle` degrees about y, taking x towards z (the sheet's plane is x-z)."""
    t = np.radians(angle)
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def disc(n: int = 20) -> SheetMesh:
    """The reference disc of radius 1: a diamond of 4 fan triangles, each split
    into n^2, with every node pushed radially so its L1 norm becomes its radius.
    n = 20 gives 841 nodes, 1600 triangles, 80 boundary nodes, shortest edge 0.05."""
    _check_n(n)
    index = {}
    points = []
    for i in range(-n, n + 1):
        for j in range(-n, n + 1):
            if abs(i) + abs(j) <= n:
                index[(i, j)] = len(points)
                points.append((i / n, j / n))
    triangles = []
    for sx, sz in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        for i in range(n):
            for j in range(n - i):
                p = lambda a, b: index[(sx * a, sz * b)]  # noqa: E731
                triangles.append((p(i, j), p(i + 1, j), p(i, j + 1)))
                if i + j + 2 <= n:
                    triangles.append((p(i + 1, j), p(i + 1, j + 1), p(i, j + 1)))
    xz = np.array(points, dtype=np.float64)
    l1 = np.abs(xz).sum(axis=1)
    l2 = np.linalg.norm(xz, axis=1)
    scale = np.divide(l1, l2, out=np.ones_like(l1), where=l2 > 0)
    xz *= scale[:, None]
    vertices = np.zeros((len(xz), 3))
    vertices[:, 0], vertices[:, 2] = xz[:, 0], xz[:, 1]
    tris = _orient_positive(vertices, np.array(triangles, dtype=np.int32))
    return SheetMesh(vertices, tris, label=f"diamond disc n = {n}")


FAMILIES = ("diamond", "hex", "delaunay")


def build_disc(family: str = "diamond", n: int = 20, angle: float = 0.0, seed: int = 0) -> SheetMesh:
    """A built-in disc of radius 1 at resolution n (4n rim nodes), turned by `angle` degrees."""
    if family == "diamond":
        mesh = disc(n)
    elif family == "hex":
        mesh = hex_disc(n)
    elif family == "delaunay":
        mesh = delaunay_disc(n, seed)
    else:
        raise MeshError(f"mesh.family = {family!r}: must be one of {', '.join(FAMILIES)}")
    return mesh.rotated(angle)


def from_spec(spec, max_nodes: int | None = None) -> SheetMesh:
    """The mesh of a scene's `[mesh]` table (a `MeshSpec`): a built-in disc or a loaded file."""
    if spec.file is None:
        return build_disc(spec.family, spec.n, spec.angle, spec.seed)
    return load(spec.file, max_nodes=max_nodes).rotated(spec.angle)


def _rim(n: int) -> np.ndarray:
    """4n points on the unit circle, one on each axis (so the rim keeps both mirrors)."""
    t = 2.0 * np.pi * np.arange(4 * n) / (4 * n)
    return np.stack([np.cos(t), np.sin(t)], axis=1)


def _hex_points(h: float, margin: float) -> np.ndarray:
    """Nodes of the triangular lattice of spacing h (one at 0, rows along x) with r <= 1 - margin."""
    k = int(np.ceil(1.5 / h)) + 2
    i, j = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1), indexing="ij")
    x = h * (i + 0.5 * j)
    z = h * (np.sqrt(3.0) / 2.0) * j
    p = np.stack([x.ravel(), z.ravel()], axis=1)
    return p[np.hypot(p[:, 0], p[:, 1]) <= 1.0 - margin]


def hex_disc(n: int = 20) -> SheetMesh:
    """An equilateral-lattice disc: the triangular lattice clipped inside the 4n-node rim,
    its spacing chosen so the node count is nearest the diamond disc's 2n^2 + 2n + 1, the
    two outermost lattice rings relaxed towards the rim. It keeps the mirrors x -> -x and z -> -z."""
    _check_n(n)
    target = 2 * n * n + 2 * n + 1 - 4 * n
    rim = _rim(n)
    if target <= 1:
        inner = np.zeros((1, 2))
        h = 1.0
    else:
        counts = {}
        lo, hi = 0.5 / n, 3.0 / n  # lattice spacing brackets
        for _ in range(60):
            h = 0.5 * (lo + hi)
            counts[h] = len(_hex_points(h, 0.5 * h))
            lo, hi = (h, hi) if counts[h] > target else (lo, h)
        h = min(counts, key=lambda v: (abs(counts[v] - target), v))
        inner = _hex_points(h, 0.5 * h)
    near_rim = np.hypot(inner[:, 0], inner[:, 1]) > 1.0 - 2.5 * h
    points = _smooth(
        np.concatenate([rim, inner]),
        np.concatenate([np.zeros(len(rim), bool), near_rim]),
        iterations=8,
        margin=0.35 * h,
    )
    return _from_points(points, f"hex disc n = {n}")


def delaunay_disc(n: int = 20, seed: int = 0) -> SheetMesh:
    """An unstructured disc: 2n^2 - 2n + 1 interior nodes drawn uniformly (NumPy's default
    generator, `seed`) inside the 4n-node rim, then 40 rounds of Delaunay triangulation and
    moving each interior node to the area-weighted centroid of its triangles."""
    _check_n(n)
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise MeshError(f"mesh.seed = {seed!r}: must be an integer >= 0")
    count = 2 * n * n + 2 * n + 1 - 4 * n
    h = np.sqrt(np.pi / (2.0 * n * n + 2 * n + 1))
    rng = np.random.default_rng(seed)
    r = (1.0 - 0.5 * h) * np.sqrt(rng.random(count))
    t = 2.0 * np.pi * rng.random(count)
    inner = np.stack([r * np.cos(t), r * np.sin(t)], axis=1)
    rim = _rim(n)
    points = _smooth(
        np.concatenate([rim, inner]), np.arange(len(rim) + count) >= len(rim), iterations=40, margin=0.35 * h
    )
    return _from_points(points, f"delaunay disc n = {n}, seed {seed}")


def _delaunay(points: np.ndarray) -> np.ndarray:
    from scipy.spatial import Delaunay  # only for the generated families

    return Delaunay(points).simplices.astype(np.int64)


def _smooth(points: np.ndarray, movable: np.ndarray, iterations: int, margin: float) -> np.ndarray:
    """Move the `movable` nodes to the area-weighted centroid of their triangles, re-triangulating
    each round (a node stays at least `margin` inside the unit circle)."""
    p = points.copy()
    for _ in range(iterations):
        tri = _delaunay(p)
        corners = p[tri]
        centroid = corners.mean(axis=1)
        a, b = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
        area = 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
        weighted = np.zeros_like(p)
        weight = np.zeros(len(p))
        for k in range(3):
            np.add.at(weighted, tri[:, k], area[:, None] * centroid)
            np.add.at(weight, tri[:, k], area)
        target = weighted / np.maximum(weight, 1e-300)[:, None]
        radius = np.hypot(target[:, 0], target[:, 1])
        target *= np.minimum(1.0, (1.0 - margin) / np.maximum(radius, 1e-300))[:, None]
        p[movable] = target[movable]
    return p


def _from_points(points: np.ndarray, label: str) -> SheetMesh:
    vertices = np.zeros((len(points), 3))
    vertices[:, 0], vertices[:, 2] = points[:, 0], points[:, 1]
    tris = _orient_positive(vertices, _delaunay(points).astype(np.int32))
    return SheetMesh(vertices, tris, label=label)


def _check_n(n) -> None:
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise MeshError(f"mesh.n = {n!r}: must be an integer >= 1")


def _orient_positive(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Flip triangles so all have positive signed area in the (x, z) plane."""
    mesh = SheetMesh(vertices, triangles)
    flip = mesh.signed_areas(vertices) < 0
    out = triangles.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out


# The finest reference disc (mesh.n = 400) has 320801 nodes: a mesh file may have as many
# (the all-pairs Stokeslet sum costs N^2 per stage; docs/reports/faults.md, "Cost refused up front").
MAX_NODES = 2 * 400 * 400 + 2 * 400 + 1
TEXT_FORMATS = (".obj", ".off")  # read as text by trimesh (decoded here, see `load`)
MESH_FORMATS = (".obj", ".off", ".ply", ".stl")  # those whose vertex count `count_vertices` reads
# The finest disc's node count as an ASCII STL (the most verbose format) is about 160 MB.
MAX_MESH_BYTES = 256 * 2**20
# Shape quality 4 sqrt(3) A / (a^2 + b^2 + c^2): 1 for an equilateral triangle, ~ sqrt(3) x the
# smallest angle (radians) for a thin one. Below 0.01 (an angle of about 0.3 degrees) the
# triangle's inverse reference matrix, and so its elastic stiffness, is ~100x that of a good one.
MIN_QUALITY = 0.01
# Lengths are in units of the disc radius a: a sheet far from size 1 was drawn in other units.
SIZE_RANGE = (1e-3, 1e3)


def count_vertices(data: bytes, suffix: str) -> int | None:
    """The vertex count a mesh file declares, read without parsing it (None: unknown format)."""
    if suffix == ".obj":
        return data.count(b"\nv ") + data.count(b"\nv\t") + int(data.startswith((b"v ", b"v\t")))
    if suffix == ".off":
        words = b" ".join(line.split(b"#")[0] for line in data[:4096].splitlines()).split()
        words = words[1:] if words[:1] == [b"OFF"] else words
        return int(words[0]) if words and words[0].isdigit() else None
    if suffix == ".ply":
        import re

        m = re.search(rb"element\s+vertex\s+(\d+)", data[:4096])
        return int(m.group(1)) if m else None
    if suffix == ".stl":
        if data[:5].lower() == b"solid" and b"facet" in data[:4096]:
            return 3 * data.count(b"facet normal")
        return 3 * int.from_bytes(data[80:84], "little") if len(data) >= 84 else None
    return None


def load(path: str | Path, flat_tolerance: float = 1e-8, max_nodes: int | None = MAX_NODES) -> SheetMesh:
    """Load a flat triangulated sheet through trimesh and check it can be simulated:
    one connected, edge-manifold piece, planar, no degenerate or sliver triangles, no
    duplicate vertices or triangles, a size of order 1. It is rotated into the x-z plane
    with its centroid at 0. A file declaring more than `max_nodes` vertices (None: no
    limit) is refused before it is parsed."""
    import io

    import trimesh  # only for mesh files

    path = Path(path)
    source = f"mesh.file = '{path}'"
    suffix = path.suffix.lower()
    if suffix not in MESH_FORMATS:  # trimesh would open archives (.zip) and scenes of any size
        raise MeshError(f"{source}: the extension must be one of {', '.join(MESH_FORMATS)}")
    try:
        data = read_regular(path, MAX_MESH_BYTES)  # a FIFO or a device is refused before any read
    except NotReadable as exc:
        raise MeshError(
            f"{source}: {exc} (a mesh file is a regular file of at most {MAX_MESH_BYTES // 2**20} MiB)"
        ) from None
    except FileNotFoundError:
        raise MeshError(f"{source}: no such file") from None
    except OSError as exc:
        raise MeshError(f"{source}: cannot be read ({exc.strerror})") from None
    declared = count_vertices(data, suffix)
    if max_nodes is not None and declared is not None and declared > max_nodes:
        raise MeshError(
            f"{source}: {declared} vertices, more than the {max_nodes} of the finest disc (mesh.n = 400); "
            f"the all-pairs Stokeslet sum would need {float(declared) ** 2:.2g} pair evaluations per stage "
            "(a coarser mesh, or warpsheet run --allow-costly)"
        )
    if suffix in TEXT_FORMATS:
        # Numbers and keywords are ASCII; a comment or name in Latin-1 (or another 8-bit
        # code) must not stop the load, and trimesh would need charset_normalizer to guess.
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            text = data.decode("latin-1")
        file_obj = io.StringIO(text)
    else:
        file_obj = io.BytesIO(data)
    try:
        loaded = trimesh.load(file_obj, file_type=suffix.lstrip("."), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds for unreadable files
        raise MeshError(f"{source}: trimesh could not read it ({type(exc).__name__}: {exc})"[:400]) from None
    if not hasattr(loaded, "faces") or len(getattr(loaded, "faces", ())) == 0:
        raise MeshError(f"{source}: holds no triangles")
    if suffix == ".stl":
        # STL stores every triangle's corners separately: share them before checking.
        loaded.merge_vertices()
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    triangles = np.asarray(loaded.faces, dtype=np.int64)
    if max_nodes is not None and len(vertices) > max_nodes:
        raise MeshError(
            f"{source}: {len(vertices)} vertices, more than the {max_nodes} of the finest disc "
            "(mesh.n = 400) (a coarser mesh, or warpsheet run --allow-costly)"
        )
    return from_arrays(vertices, triangles, source=source, flat_tolerance=flat_tolerance)


def from_arrays(vertices, triangles, source: str = "mesh", flat_tolerance: float = 1e-8) -> SheetMesh:
    """Check and normalise a flat sheet given as arrays (see `load`)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 3:
        raise MeshError(f"{source}: vertices must be an (N,3) array with N >= 3")
    if triangles.ndim != 2 or triangles.shape[1] != 3 or len(triangles) < 1 or triangles.dtype.kind not in "iu":
        raise MeshError(f"{source}: triangles must be an (M,3) integer array with M >= 1")
    if triangles.min() < 0 or triangles.max() >= len(vertices):
        raise MeshError(f"{source}: triangle indices out of range")
    if not np.all(np.isfinite(vertices)):
        raise MeshError(f"{source}: vertices contain NaN or infinity")
    _, first, counts = np.unique(vertices, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        raise MeshError(
            f"{source}: {int((counts > 1).sum())} duplicate vertices (e.g. vertex {int(first[counts > 1][0])})"
        )
    repeated = np.any(np.diff(np.sort(triangles, axis=1), axis=1) == 0, axis=1)
    if np.any(repeated):
        raise MeshError(
            f"{source}: {int(repeated.sum())} triangles use one vertex twice (e.g. triangle {int(np.argmax(repeated))})"
        )
    _, first_face, face_counts = np.unique(np.sort(triangles, axis=1), axis=0, return_index=True, return_counts=True)
    if np.any(face_counts > 1):
        raise MeshError(
            f"{source}: {int((face_counts > 1).sum())} duplicate triangles (the same three vertices twice, "
            f"e.g. triangle {int(first_face[face_counts > 1][0])})"
        )
    used = np.unique(triangles)
    if len(used) != len(vertices):
        raise MeshError(f"{source}: {len(vertices) - len(used)} vertices belong to no triangle")

    centred = vertices - vertices.mean(axis=0)
    size = float(np.abs(centred).max())
    if not SIZE_RANGE[0] <= size <= SIZE_RANGE[1]:
        raise MeshError(
            f"{source}: the sheet reaches {size:.3g} from its centroid; lengths are in units of the "
            f"disc radius a, so it must be between {SIZE_RANGE[0]:g} and {SIZE_RANGE[1]:g} (rescale the file)"
        )
    _, sing, vt = np.linalg.svd(centred, full_matrices=False)
    if sing[2] > flat_tolerance * max(sing[0], 1e-300):
        raise MeshError(f"{source}: not flat (out-of-plane extent {sing[2]:.3g} vs in-plane {sing[0]:.3g})")
    rotation = placement(centred, vt[2], flat_tolerance)
    planar = centred @ rotation.T
    planar[:, 1] = 0.0

    a = planar[triangles[:, 1]] - planar[triangles[:, 0]]
    b = planar[triangles[:, 2]] - planar[triangles[:, 0]]
    area = 0.5 * np.abs(a[:, 0] * b[:, 2] - a[:, 2] * b[:, 0])
    scale = np.median(area)
    if np.any(area <= 1e-10 * scale) or scale <= 0:
        raise MeshError(f"{source}: {int((area <= 1e-10 * scale).sum())} degenerate (zero-area) triangles")
    squared_edges = (
        np.sum(a * a, axis=1)
        + np.sum(b * b, axis=1)
        + np.sum((planar[triangles[:, 2]] - planar[triangles[:, 1]]) ** 2, axis=1)
    )
    quality = 4.0 * np.sqrt(3.0) * area / squared_edges
    if np.any(quality < MIN_QUALITY):
        worst = int(np.argmin(quality))
        raise MeshError(
            f"{source}: {int((quality < MIN_QUALITY).sum())} sliver triangles (shape quality "
            f"4*sqrt(3)*area/sum(edge^2) below {MIN_QUALITY:g}; worst {quality[worst]:.2g} at triangle {worst}, "
            "1 is equilateral): remesh them"
        )

    e = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    _, edge_counts = np.unique(e, axis=0, return_counts=True)
    if np.any(edge_counts > 2):
        raise MeshError(
            f"{source}: not manifold ({int((edge_counts > 2).sum())} edges shared by more than 2 triangles)"
        )

    # Imported here, for connectivity only: its import cost stays off --help, whose cli imports
    # MeshError (docs/performance.md#start-up-and-the-main-job).
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    # Pieces of the sheet: triangles joined through shared edges (a bowtie, two triangles that
    # meet at one vertex only, is two pieces: nothing holds them together but a point).
    _, edge_of = np.unique(e, axis=0, return_inverse=True)
    m = len(triangles)
    tri_of = np.tile(np.arange(m), 3)
    incidence = sp.coo_matrix((np.ones(3 * m), (tri_of, edge_of.ravel())), shape=(m, edge_of.max() + 1)).tocsr()
    pieces, _ = connected_components(incidence @ incidence.T, directed=False)
    if pieces != 1:
        raise MeshError(
            f"{source}: the mesh has {pieces} separate pieces (triangles joined through shared edges); "
            "one connected sheet is needed"
        )

    return SheetMesh(
        planar,
        _orient_positive(planar, triangles.astype(np.int32)),
        rotation=rotation,
        translation=vertices.mean(axis=0),
        label=source,
    )


# A flat mesh in a coordinate plane keeps its axes: the rotation (a signed permutation) that
# takes the plane's normal to y and keeps the other two axes, in order, as x and z.
COORDINATE_PLANES = {
    0: np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),  # y-z plane: y -> x, z -> z, x -> -y
    1: np.eye(3),  # x-z plane: translation only
    2: np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),  # x-y plane: x -> x, y -> z, z -> -y
}


def placement(centred: np.ndarray, normal: np.ndarray, flat_tolerance: float) -> np.ndarray:
    """The rotation that puts a flat, centred sheet into the x-z plane, by a rule that does not
    depend on round-off: a sheet in a coordinate plane keeps its axes (`COORDINATE_PLANES`);
    any other is turned by the smallest rotation taking its normal to +y, the normal's sign
    chosen so that its largest component is positive. (The in-plane axes of an SVD are
    degenerate for a disc, so round-off would pick its angle.)"""
    extent = np.ptp(centred, axis=0)
    flat = np.flatnonzero(extent <= flat_tolerance * max(float(extent.max()), 1e-300))
    if len(flat) == 1:
        return COORDINATE_PLANES[int(flat[0])].copy()
    n = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    n = n * np.sign(n[np.argmax(np.abs(n))])
    y = np.array([0.0, 1.0, 0.0])
    axis = np.cross(n, y)
    s, c = np.linalg.norm(axis), float(n @ y)
    if s < 1e-15:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)  # Rodrigues: rotates n onto y
