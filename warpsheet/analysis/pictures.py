"""The pictures a run leaves beside its run file: a USD movie of every saved frame
(RUN.usdc) and a snapshot of the last frame (RUN.png), both made from the run file.

They are made from the file when the run ends, however it ends (finished, steady,
blown up, interrupted), so that they show exactly what the file holds: the frames
so far of an interrupted run, every frame of a resumed one (those before the stop
too), the frames up to a blow-up. `warpsheet run` and the points of `warpsheet sweep`
use them; `--no-pictures` skips them.
"""

from __future__ import annotations

from pathlib import Path

from warpsheet.core.scene import Scene
from warpsheet.io.runfile import read_scene
from warpsheet.io.usd import export_usd

MOVIE_SUFFIX = ".usdc"
SNAPSHOT_SUFFIX = ".png"


def picture_paths(run_file: str | Path) -> tuple[Path, Path]:
    """(movie, snapshot) beside `run_file`, of the same name: RUN.usdc and RUN.png."""
    run_file = Path(run_file)
    return run_file.with_suffix(MOVIE_SUFFIX), run_file.with_suffix(SNAPSHOT_SUFFIX)


def movie_color(scene: Scene) -> str:
    """The movie's colour field: out-of-plane displacement for a flexible sheet; the strain
    energy density for a stiff one, which stays in its plane (its displacement is round-off)."""
    return "energy" if scene.stiff else "displacement"


def write_pictures(
    run_file: str | Path,
    movie: str | Path | None,
    snapshot_path: str | Path | None,
    color: str | None = None,
    overwrite: bool = True,
) -> list[Path]:
    """Write the movie (`movie`, any USD extension) and the snapshot of the last frame
    (`snapshot_path`) of `run_file`; either may be None (not written). `color`: the movie's
    colour field (default `movie_color`). Returns the paths written. A run file without
    frames raises RunFileError."""
    from warpsheet.analysis.plots import snapshot  # matplotlib: only for the picture

    written = []
    if movie is not None:
        color = color or movie_color(read_scene(run_file))
        written.append(export_usd(run_file, movie, color=color, overwrite=overwrite))
    if snapshot_path is not None:
        written.append(snapshot(run_file, snapshot_path, overwrite=overwrite))
    return written
