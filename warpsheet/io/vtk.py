"""ParaView output: a run file's saved frames as VTK files through meshio.

    DIR/RUN.pvd           the time series (open this one): one entry per frame, time = strain
    DIR/RUN_00000.vtu ... one unstructured grid per frame: the triangles at their positions

Point data of each frame:
    displacement   positions minus the rest shape (/mesh/reference), in units of a
    velocity       d positions / d strain, in units of a per unit strain (v / (rate a)): a
                   finite difference of the saved frames (second order in the interior,
                   first order at the first and last frame). Run files store no velocity;
                   a run of one frame has none to difference, so it gets no velocity.
    force          the force on each node (units G a), which it passes to the fluid: run
                   files store none, so it is written when the caller recomputes it
                   (`node_forces`; `warpsheet export --vtk` does, analysis/frames.py).

meshio writes by name, so each file is written in a private directory and published to
DIR as every output is (io/safeopen.py): never through a link planted in DIR.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from tqdm import tqdm

from warpsheet.core.scene import SceneError
from warpsheet.io.runfile import frame_positions, open_run, reading
from warpsheet.io.safeopen import check_output, publish, shown, write_bytes
from warpsheet.io.safety import RunFileError

POINT_DATA = ("displacement", "velocity", "force")


def frame_names(stem: str, frames: int) -> list[str]:
    return [f"{stem}_{k:05d}.vtu" for k in range(frames)]


def velocity(strain: np.ndarray, positions, k: int) -> np.ndarray:
    """d x / d strain at frame k from its saved neighbours (np.gradient on at most three frames:
    the same central formula for uneven strain steps, one-sided at the ends)."""
    lo, hi = max(k - 1, 0), min(k + 2, len(strain))
    x = np.asarray(positions[lo:hi], dtype=np.float64)
    return np.gradient(x, strain[lo:hi], axis=0)[k - lo]


def check_out_dir(out: Path) -> None:
    """DIR may be missing (created, its parent must exist) or a real directory: not a link to one."""
    where = f"--vtk '{shown(out)}'"
    try:
        info = os.lstat(out)
    except FileNotFoundError:
        parent = out.parent if str(out.parent) else Path(".")
        if not parent.is_dir():
            raise SceneError(f"{where}: directory '{shown(parent)}' does not exist") from None
        return
    if stat.S_ISLNK(info.st_mode):
        raise SceneError(
            f"{where}: is a symbolic link; give the directory itself (warpsheet never writes through a link)"
        )
    if not stat.S_ISDIR(info.st_mode):
        raise SceneError(f"{where}: is not a directory")


def export_vtk(run, out, every: int = 1, overwrite: bool = False, progress: bool = False, node_forces=None) -> Path:
    """Write every `every`-th saved frame of run file `run` (and its last) to directory `out`
    as VTU files with a PVD time series; returns the .pvd's path. Every output name is checked
    before any is written (an existing one needs `overwrite`). `node_forces(x)`: the (N, 3)
    force on each node at positions x, written as the point array `force`."""
    import meshio  # only for this export

    if not isinstance(every, int) or isinstance(every, bool) or every < 1:
        raise SceneError(f"--every {every!r}: must be an integer >= 1")
    out, stem = Path(out), Path(run).stem
    check_out_dir(out)
    with open_run(run) as f, reading(run):
        strain = f["trajectory/strain"][()]
        if len(strain) == 0:
            raise RunFileError(f"run file '{run}': has no frames")
        if len(strain) > 1 and not np.all(np.diff(strain) > 0):
            raise RunFileError(f"run file '{run}': /trajectory/strain does not increase (the file is damaged)")
        picks = list(range(0, len(strain), every))
        if picks[-1] != len(strain) - 1:
            picks.append(len(strain) - 1)
        names = frame_names(stem, len(strain))
        pvd = out / f"{stem}.pvd"
        for path in [pvd, *(out / names[k] for k in picks)]:
            check_output(path, overwrite, "ParaView output")
        out.mkdir(exist_ok=True)
        reference = f["mesh/reference"][()].astype(np.float64)
        cells = [("triangle", f["mesh/triangles"][()].astype(np.int64))]
        positions = f["trajectory/positions"]
        with tempfile.TemporaryDirectory(prefix="warpsheet-vtk-") as private:  # 0700, a random name
            for k in tqdm(picks, desc="VTK frames", disable=not progress, leave=False):
                x = frame_positions(f, str(run), k)
                data = {"displacement": x - reference}
                if len(strain) > 1:
                    data["velocity"] = velocity(strain, positions, k)
                if node_forces is not None:
                    data["force"] = np.asarray(node_forces(x), dtype=np.float64)
                source = Path(private) / names[k]
                meshio.write(source, meshio.Mesh(x, cells, point_data=data), file_format="vtu")
                publish(source, out / names[k], "ParaView output")
                source.unlink()
    entries = "\n".join(
        f'    <DataSet timestep="{float(strain[k])!r}" group="" part="0" file={quoteattr(names[k])}/>' for k in picks
    )
    text = (
        '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
        f"  <Collection>\n{entries}\n  </Collection>\n</VTKFile>\n"
    )
    return write_bytes(pvd, text.encode(), what="ParaView output")


__all__ = ["POINT_DATA", "export_vtk"]
