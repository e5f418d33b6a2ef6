"""Pictures of a run file with matplotlib (Agg, no display needed).

    plot(run, out)              half-length and largest dipole eigenvalue against strain
    snapshot(run, out, strain)  top view (x-y plane, looking down the stretching axis z)
                                and front view (x-z plane) side by side, for a paper
    movie(run, out)             the same two views over time (.gif with Pillow,
                                .mp4 with ffmpeg when it is installed), with a progress bar

The sheet is drawn as its triangles, projected on the view plane and painted
back to front, coloured by their displacement normal to the rest plane (y minus
the sheet's mean y: the reference sheet lies in the x-z plane) and shaded by an
oblique light, so that a triangle seen edge-on stays readable. The top view also traces the central cross-section
that the shape classifier reads, and the title names the shape it found.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from warpsheet.analysis.classify import classify
from warpsheet.core.scene import SceneError
from warpsheet.io.runfile import RunFileError, check_writable, open_run, read_scene
from warpsheet.io.safeopen import publish, save_figure
from warpsheet.io.usd import out_of_plane_displacement

# Colour scale of the displacement from the rest plane (units of a): the run's largest,
# the same for every frame of a movie and for a snapshot, never below DISPLACEMENT_FLOOR, so
# that round-off on a flat sheet is not painted as a wrinkle.
DISPLACEMENT_FLOOR = 0.05
# A frame whose largest distance from its own best-fit plane is below this (a) is called flat in its title.
FLAT_WITHIN = 0.01
# Image sizes in pixels (width, height).
PLOT_SIZE = (1600, 700)
SNAPSHOT_SIZE = (1600, 800)
MOVIE_SIZE = (960, 480)


def _figure(size, dpi):
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # optional and slow to load: only for pictures
    from matplotlib.figure import Figure  # optional and slow to load: only for pictures

    width, height = size
    if not (isinstance(width, int) and isinstance(height, int) and width >= 100 and height >= 100):
        raise SceneError(f"picture size {size!r}: must be two integers >= 100 (pixels)")
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _check_out(out, overwrite: bool, suffixes: tuple[str, ...]) -> Path:
    out = Path(out)
    if out.suffix.lower() not in suffixes:
        raise SceneError(f"output '{out}': the extension must be one of {', '.join(suffixes)}")
    check_writable(out, overwrite)
    return out


def _read(run, strain: float | None = None):
    """(strains, frame index, positions of that frame, triangles, half-lengths) of a run file."""
    with open_run(run) as f:
        strains = f["trajectory/strain"][:]
        if len(strains) == 0:
            raise RunFileError(f"run file '{run}': has no frames")
        if strain is None:
            k = len(strains) - 1
        else:
            if not strains[0] - 1e-9 <= strain <= strains[-1] + 1e-9:
                raise SceneError(f"--strain {strain}: the run has frames from {strains[0]:.4g} to {strains[-1]:.4g}")
            k = int(np.argmin(np.abs(strains - strain)))
        return (
            strains,
            k,
            f["trajectory/positions"][k].astype(np.float64),
            f["mesh/triangles"][:],
            f["observables/half_length"][:],
        )


def plot(run, out, size=PLOT_SIZE, dpi: int = 200, overwrite: bool = False) -> Path:
    """Half-length l and the largest dipole eigenvalue against strain, side by side."""
    out = _check_out(out, overwrite, (".png", ".pdf", ".svg"))
    with open_run(run) as f:
        strain = f["observables/strain"][:]
        half = f["observables/half_length"][:]
        eig = f["observables/dipole_eigenvalues"][:]
    scene = read_scene(run)
    fig = _figure(size, dpi)
    ax_l, ax_d = fig.subplots(1, 2)
    ax_l.plot(strain, half, color="C0")
    ax_l.set_xlabel("strain")
    ax_l.set_ylabel("half-length $l/a$")
    ax_d.plot(strain, eig[:, -1], color="C3")
    ax_d.set_xlabel("strain")
    ax_d.set_ylabel(r"largest dipole eigenvalue $D_{max}/(G a^3)$")
    for ax in (ax_l, ax_d):
        ax.grid(alpha=0.3)
    fig.suptitle(_scene_title(scene), fontsize="medium")
    fig.tight_layout()
    return save_figure(fig, out, dpi=dpi)


def snapshot(
    run, out, strain: float | None = None, size=SNAPSHOT_SIZE, dpi: int = 200, overwrite: bool = False
) -> Path:
    """Top view (x-y) and front view (x-z) of the frame nearest `strain` (default: the last)."""
    out = _check_out(out, overwrite, (".png", ".pdf", ".svg"))
    strains, k, x, triangles, half = _read(run, strain)
    scene = read_scene(run)
    scale = displacement_scale(run)
    fig = _figure(size, dpi)
    axes = fig.subplots(1, 2)
    draw_views(axes, x, triangles, _limits(x[None]), axis=scene.stretching_axis, scale=scale)
    fig.suptitle(_frame_title(scene, strains[k], half[k], x, triangles), fontsize="medium")
    fig.tight_layout()
    colour_bar(fig, axes, scale)
    return save_figure(fig, out, dpi=dpi)


def movie(
    run,
    out,
    every: int = 1,
    fps: float = 10.0,
    size=MOVIE_SIZE,
    dpi: int = 100,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Both views over the run, one picture per `every` saved frames; .gif or .mp4."""
    from matplotlib import animation  # optional and slow to load: only for pictures

    out = _check_out(out, overwrite, (".gif", ".mp4"))
    if not isinstance(every, int) or isinstance(every, bool) or every < 1:
        raise SceneError(f"--every {every!r}: must be an integer >= 1")
    if not fps > 0:
        raise SceneError(f"--fps {fps!r}: must be > 0")
    if out.suffix.lower() == ".mp4":
        if not animation.writers.is_available("ffmpeg"):
            raise SceneError(
                f"movie '{out}': writing .mp4 needs ffmpeg, which is not on PATH; "
                "install ffmpeg or write a .gif instead"
            )
        writer = animation.FFMpegWriter(fps=fps)
    else:
        writer = animation.PillowWriter(fps=fps)
    scene = read_scene(run)
    with open_run(run) as f:
        strains = f["trajectory/strain"][:]
        picks = list(range(0, len(strains), every))
        if not picks:
            raise RunFileError(f"run file '{run}': has no frames")
        frames = f["trajectory/positions"][picks].astype(np.float64)
        triangles = f["mesh/triangles"][:]
        half = f["observables/half_length"][picks]
    limits = _limits(frames)
    scale = displacement_scale(run)
    fig = _figure(size, dpi)
    axes = fig.subplots(1, 2)

    def draw(i):
        for ax in axes:
            ax.clear()
        draw_views(axes, frames[i], triangles, limits, axis=scene.stretching_axis, scale=scale)
        fig.suptitle(_frame_title(scene, strains[picks[i]], half[i], frames[i], triangles), fontsize="medium")
        return []

    draw(0)
    fig.tight_layout()
    colour_bar(fig, axes, scale)
    anim = animation.FuncAnimation(fig, draw, frames=len(picks), blit=False, repeat=False)
    # The writers save by name (ffmpeg too): into a private directory, then published like every output.
    with (
        tempfile.TemporaryDirectory(prefix="warpsheet-movie-") as private,
        tqdm(total=len(picks), desc="movie frames", disable=not progress, leave=False) as bar,
    ):
        movie_file = Path(private) / f"movie{out.suffix.lower()}"
        anim.save(str(movie_file), writer=writer, dpi=dpi, progress_callback=lambda i, n: bar.update(1))
        publish(movie_file, out, "movie")
    return out


# -- drawing ---------------------------------------------------------------------


COLOURMAP = "RdYlBu_r"  # diverging, light in the middle: a flat sheet is pale, not grey
COLOUR_LABEL = "displacement from the rest plane x-z: y - mean(y), in a"


def rest_plane_displacement(x: np.ndarray) -> np.ndarray:
    """Each node's displacement normal to the rest plane (x-z): y less the sheet's mean y.
    A fold shows its depth (a taco: rim and bottom), not two halves about its own mid-plane."""
    y = np.asarray(x, dtype=np.float64)[:, 1]
    return y - y.mean()


def displacement_scale(run) -> float:
    """The colour scale of a run's pictures: its largest displacement from the rest plane over
    every saved frame (units of a), at least DISPLACEMENT_FLOOR."""
    with open_run(run) as f:
        positions = f["trajectory/positions"]
        largest = max(
            (float(np.abs(rest_plane_displacement(positions[k])).max()) for k in range(positions.shape[0])), default=0.0
        )
    return max(largest, DISPLACEMENT_FLOOR)


def colour_bar(fig, axes, scale: float) -> None:
    """The labelled colour bar of draw_views' colouring (-scale to +scale, units of a)."""
    import matplotlib  # optional and slow to load: only for pictures
    from matplotlib.cm import ScalarMappable  # optional and slow to load: only for pictures

    mappable = ScalarMappable(norm=matplotlib.colors.Normalize(-scale, scale), cmap=COLOURMAP)
    bar = fig.colorbar(mappable, ax=list(axes), shrink=0.8, pad=0.02)
    bar.set_label(COLOUR_LABEL, fontsize="small")
    bar.ax.tick_params(labelsize="small")


def draw_views(
    axes, x: np.ndarray, triangles: np.ndarray, limits: dict, axis=(0.0, 0.0, 1.0), scale: float = DISPLACEMENT_FLOOR
) -> None:
    """Top view (x-y, seen from +z) into axes[0], front view (x-z, seen from -y) into axes[1],
    triangles coloured by their displacement from the rest plane (`rest_plane_displacement`)
    on a fixed scale of +-`scale` (units of a)."""
    displacement = rest_plane_displacement(x)
    face_value = displacement[triangles].mean(axis=1) / scale
    top, front = axes
    _draw_projected(top, x, triangles, face_value, dims=(0, 1), depth=2, toward_viewer=+1)
    _draw_projected(front, x, triangles, face_value, dims=(0, 2), depth=1, toward_viewer=-1)
    _draw_profile(top, x, triangles, axis)
    top.set(
        xlim=limits["x"], ylim=limits["y"], xlabel="$x/a$", ylabel="$y/a$", title="top view (down the stretching axis)"
    )
    front.set(xlim=limits["x"], ylim=limits["z"], xlabel="$x/a$", ylabel="$z/a$", title="front view")
    for ax in axes:
        ax.set_aspect("equal")
        ax.tick_params(labelsize="small")


def _draw_projected(ax, x, triangles, face_value, dims, depth, toward_viewer) -> None:
    import matplotlib  # optional and slow to load: only for pictures
    from matplotlib.collections import PolyCollection  # optional and slow to load: only for pictures

    corners = x[triangles]  # (M,3,3)
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    # Double-sided Lambert shading from a light off the line of sight (up and to the right of the
    # viewer): triangles seen edge-on, most of a folded sheet down its stretching axis, stay lit.
    light = np.zeros(3)
    light[depth], light[dims[0]], light[dims[1]] = 0.7, 0.4, 0.6
    facing = np.abs(normal @ (light / np.linalg.norm(light)))
    # Painter's algorithm: the farthest triangles first.
    order = np.argsort(toward_viewer * corners[:, :, depth].mean(axis=1))
    rgba = matplotlib.colormaps[COLOURMAP](0.5 + 0.5 * np.clip(face_value, -1, 1))
    rgba[:, :3] *= (0.6 + 0.4 * facing)[:, None]
    polys = PolyCollection(
        corners[order][:, :, list(dims)], facecolors=rgba[order], edgecolors=(0, 0, 0, 0.15), linewidths=0.2
    )
    ax.add_collection(polys)


def _draw_profile(ax, x, triangles, axis) -> None:
    try:
        _, features = classify(x, axis=axis, triangles=triangles)
    except ValueError:
        return
    # The profile is in the plane basis of the classifier; for axis z that is (x, y).
    if np.allclose(np.asarray(axis, dtype=float), [0.0, 0.0, 1.0]):
        p = features["profile"]
        ax.plot(p[:, 0], p[:, 1], color="k", lw=1.2, label="central cut")


def _limits(frames: np.ndarray, margin: float = 0.08) -> dict:
    """Axis ranges holding every frame, with a margin; the top view is kept square."""
    lo = frames.reshape(-1, 3).min(axis=0)
    hi = frames.reshape(-1, 3).max(axis=0)
    pad = margin * float((hi - lo).max())
    half_top = 0.5 * max(hi[0] - lo[0], hi[1] - lo[1]) + pad
    cx, cy = 0.5 * (hi[0] + lo[0]), 0.5 * (hi[1] + lo[1])
    return {
        "x": (cx - half_top, cx + half_top),
        "y": (cy - half_top, cy + half_top),
        "z": (lo[2] - pad, hi[2] + pad),
    }


def _scene_title(scene) -> str:
    kb = "inf (stiff)" if scene.stiff else f"{scene.kb:.3g}"
    mesh = f"n = {scene.mesh.n}" if scene.mesh.n is not None else Path(scene.mesh.file).name
    return f"Ca = {scene.ca:.3g}, KB = {kb}, c = {scene.c:.3g}, {scene.flow if isinstance(scene.flow, str) else 'custom'} flow, mesh {mesh}"


def _frame_title(scene, strain, half_length, x, triangles) -> str:
    try:
        shape = classify(x, axis=scene.stretching_axis, triangles=triangles).name
    except ValueError:
        shape = "?"
    largest = float(np.abs(out_of_plane_displacement(x)).max())
    if largest < FLAT_WITHIN:
        shape = f"flat to within {FLAT_WITHIN:g} a (largest distance from its best-fit plane {largest:.2g} a)"
    return f"{_scene_title(scene)}\nstrain {strain:.3g}, l = {half_length:.4g}, shape: {shape}"
