"""The flow around a saved state: velocity on a grid in a plane through the sheet.

    warpsheet field RUN.h5 --plane x=0 [--strain S] [--extent 2] [--resolution 121]

The velocity at a point is the background flow plus the regularized Stokeslet
sum of the sheet's elastic nodal forces (the same sum that moves the nodes,
evaluated at target points). Writes PREFIX.png (a heat map of |v| with the
sheet's trace, where the plane cuts the triangles) and PREFIX.h5 (grid, velocity,
magnitude, disturbance v - v_inf, trace segments). Low |v| inside a fold is the
hydrodynamic screening the sheet's layers give each other.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import warp as wp

from warpsheet.core import mesh as meshes
from warpsheet.core.model import Model
from warpsheet.core.scene import Scene, SceneError
from warpsheet.core.velocity import stokeslet_velocity
from warpsheet.io.runfile import frame_index, frame_positions, open_run, read_scene, reading
from warpsheet.io.safeopen import hdf5_output, save_figure

AXES = "xyz"


@dataclasses.dataclass
class SavedState:
    """One frame of a run file with what is needed to evaluate the flow around it."""

    scene: Scene
    mesh: object  # SheetMesh
    positions: np.ndarray
    forces: np.ndarray
    strain: float
    path: Path

    @property
    def kappa(self) -> float:
        return self.scene.kappa_for(self.mesh)

    def background(self, points: np.ndarray) -> np.ndarray:
        """v_inf = ca * L x (time units)."""
        return self.scene.ca * points @ self.scene.velocity_gradient.T


def elastic_forces(scene: Scene, mesh, positions: np.ndarray, device: str = "cpu") -> np.ndarray:
    """Force each node passes to the fluid at `positions`, from the scene's active terms (float64)."""

    model = Model([scene.replace(precision="float64", device=device)], mesh, device)
    x = wp.array(np.asarray(positions, dtype=np.float64), dtype=model.types.vec3, device=model.device)
    f = wp.zeros_like(x)
    model.forces(x, f)
    return f.numpy().astype(np.float64)


def load_state(path, strain: float | None = None, device: str = "cpu") -> SavedState:
    """The frame nearest `strain` (default: the last) of a run file, with its forces."""
    with open_run(path) as f, reading(path):
        strains = f["trajectory/strain"][:]
        frame = frame_index(f, str(path), strain)
        positions = frame_positions(f, str(path), frame)
        reference = f["mesh/reference"][:]
        triangles = f["mesh/triangles"][:]
    scene = read_scene(path)
    mesh = meshes.SheetMesh(reference, triangles.astype(np.int32))
    return SavedState(
        scene, mesh, positions, elastic_forces(scene, mesh, positions, device), float(strains[frame]), Path(path)
    )


def parse_plane(text: str) -> tuple[int, float]:
    """'x=0' -> (axis index 0, offset 0.0)."""
    m = re.fullmatch(r"\s*([xyzXYZ])\s*=\s*([-+0-9.eE]+)\s*", text or "")
    try:
        return AXES.index(m.group(1).lower()), float(m.group(2))
    except (AttributeError, ValueError):
        raise SceneError(f"--plane {text!r}: expected AXIS=OFFSET with AXIS x, y or z (e.g. x=0)") from None


def plane_grid(axis: int, offset: float, extent: tuple[float, float], resolution: int):
    """Points of a regular grid in the plane x[axis] = offset: (u values, v values, points (nv,nu,3)), with
    (u, v) the other two axes in order."""
    u_axis, v_axis = [a for a in range(3) if a != axis]
    u = np.linspace(-extent[0], extent[0], resolution)
    v = np.linspace(-extent[1], extent[1], resolution)
    uu, vv = np.meshgrid(u, v)
    points = np.zeros(uu.shape + (3,))
    points[..., axis] = offset
    points[..., u_axis] = uu
    points[..., v_axis] = vv
    return u, v, points


def flow_velocity(state: SavedState, points: np.ndarray, device: str = "cpu") -> np.ndarray:
    """Background flow plus the regularized Stokeslet sum of the nodal forces at `points` (...,3)."""
    flat = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    v = stokeslet_velocity(state.positions, state.forces, state.kappa, targets=flat, device=device) + state.background(
        flat
    )
    return v.reshape(np.shape(points))


def plane_trace(positions: np.ndarray, triangles: np.ndarray, axis: int, offset: float) -> np.ndarray:
    """Segments (K,2,3) where the plane x[axis] = offset cuts the triangles."""
    d = positions[:, axis] - offset
    segments = []
    for tri in triangles:
        ends = []
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            da, db = d[a], d[b]
            if da == 0.0 and db == 0.0:
                segments.append((positions[a], positions[b]))  # an edge lying in the plane
            elif (da <= 0.0 < db) or (db <= 0.0 < da):
                t = da / (da - db)
                ends.append(positions[a] + t * (positions[b] - positions[a]))
        if len(ends) == 2:
            segments.append(tuple(ends))
    return np.array(segments, dtype=np.float64).reshape(-1, 2, 3)


@dataclasses.dataclass
class PlaneField:
    axis: int
    offset: float
    u: np.ndarray
    v: np.ndarray
    points: np.ndarray  # (nv, nu, 3)
    velocity: np.ndarray  # (nv, nu, 3), time units
    disturbance: np.ndarray  # velocity minus the background flow
    trace: np.ndarray  # (K, 2, 3)

    @property
    def magnitude(self) -> np.ndarray:
        return np.linalg.norm(self.velocity, axis=-1)


def plane_field(
    state: SavedState, axis: int, offset: float, extent=None, resolution: int = 121, device: str = "cpu"
) -> PlaneField:
    """Velocity on a resolution x resolution grid of the plane x[axis] = offset.
    extent: half-widths along the plane's two axes (default: 1.3 x the sheet's extent, at least 1.2)."""
    if not isinstance(resolution, int) or resolution < 2:
        raise SceneError(f"--resolution {resolution!r}: must be an integer >= 2")
    u_axis, v_axis = [a for a in range(3) if a != axis]
    if extent is None:
        span = np.abs(state.positions).max(axis=0)
        extent = (max(1.3 * span[u_axis], 1.2), max(1.3 * span[v_axis], 1.2))
    elif np.isscalar(extent):
        extent = (float(extent), float(extent))
    if not all(e > 0 for e in extent):
        raise SceneError(f"--extent {extent!r}: must be > 0")
    u, v, points = plane_grid(axis, offset, extent, resolution)
    velocity = flow_velocity(state, points, device)
    disturbance = velocity - state.background(points.reshape(-1, 3)).reshape(points.shape)
    trace = plane_trace(state.positions, state.mesh.triangles, axis, offset)
    return PlaneField(axis, offset, u, v, points, velocity, disturbance, trace)


def write_field(
    field: PlaneField, state: SavedState, prefix, what: str = "velocity", device: str = "cpu"
) -> tuple[Path, Path]:
    """PREFIX.h5 (the data) and PREFIX.png (heat map of |v|, or of |v - v_inf| with what="disturbance")."""
    import matplotlib  # optional and slow to load: only for pictures

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # optional and slow to load: only for pictures
    from matplotlib.collections import LineCollection  # optional and slow to load: only for pictures

    prefix = Path(prefix)
    h5_path, png_path = prefix.with_suffix(".h5"), prefix.with_suffix(".png")
    u_axis, v_axis = [a for a in range(3) if a != field.axis]
    names = AXES[u_axis], AXES[v_axis]
    n = state.scene.mesh.n if state.scene.mesh.n is not None else Path(state.scene.mesh.file).name
    with hdf5_output(h5_path, "field file") as f:
        f["u"], f["v"] = field.u, field.v
        f["points"] = field.points
        f["velocity"] = field.velocity
        f["magnitude"] = field.magnitude
        f["disturbance"] = field.disturbance
        f["trace"] = field.trace
        f.attrs.update(
            plane=f"{AXES[field.axis]}={field.offset:g}",
            u_axis=names[0],
            v_axis=names[1],
            strain=state.strain,
            run_file=str(state.path.resolve()),
            scene=state.scene.to_toml(),
            device=device,
            velocity_units="a * rate (the strain rate is ca)",
        )
    values = field.magnitude if what == "velocity" else np.linalg.norm(field.disturbance, axis=-1)
    fig, ax = plt.subplots(figsize=(5.2, 4.4), dpi=150)
    im = ax.imshow(
        values / state.scene.ca,
        origin="lower",
        cmap="viridis",
        extent=(field.u[0], field.u[-1], field.v[0], field.v[-1]),
        interpolation="bilinear",
    )
    fig.colorbar(im, ax=ax, label=("|v|" if what == "velocity" else "|v - v_inf|") + " / (rate a)")
    if len(field.trace):
        ax.add_collection(LineCollection(field.trace[:, :, [u_axis, v_axis]], colors="white", linewidths=1.6))
        ax.add_collection(LineCollection(field.trace[:, :, [u_axis, v_axis]], colors="black", linewidths=0.7))
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.set_aspect("equal")
    ax.set_title(
        f"{state.path.name} at strain {state.strain:.3g}: plane {AXES[field.axis]}={field.offset:g}\n"
        f"ca={state.scene.ca:g}, kb={state.scene.kb:g}, c={state.scene.c:g}, mesh n={n}, {device}",
        fontsize=8,
    )
    fig.tight_layout()
    save_figure(fig, png_path)
    plt.close(fig)
    return h5_path, png_path
