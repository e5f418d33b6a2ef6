"""What a branch plot draws over the continuation: time-stepping results read from run
files, ramp directories (`warpsheet ramp`) or other branch files."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from warpsheet.core.scene import Scene, SceneError
from warpsheet.io.runfile import RunFileError
from warpsheet.io.safety import open_plain
from warpsheet.study.ramp import load_manifest


def load_overlay(path, name: str) -> dict:
    """Time-stepping results to draw over a branch, from any of:
    a warpsheet run file (one point: its scene's `name` and final half-length);
    a ramp file with datasets `name` (or `param`) and `half_length`, at the root
    or under /ramp, optional `direction` attribute; or another branch file."""
    path = Path(path)
    if path.is_dir() or path.name.endswith(".json"):
        return _ramp_overlay(path)
    if not path.is_file():
        raise SceneError(f"--overlay '{path}': no such file")
    with open_plain(path, f"--overlay '{path}'") as f:  # checked as plain data before anything is read
        if "scene" in f.attrs and "observables/half_length" in f and "branch" not in f:
            scene = Scene.from_dict(Scene.parse_toml_text(f.attrs["scene"], str(path)))
            hl = f["observables/half_length"][-1]
            return {
                "label": f"RK4 run {path.name} ({f.attrs.get('stop_reason', '?')})",
                "param": np.array([getattr(scene, name)]),
                "half_length": np.array([hl]),
                "kind": "run",
            }
        for group in (f.get("ramp"), f):
            if group is None:
                continue
            key = name if name in group else "param" if "param" in group else None
            if key is not None and "half_length" in group and isinstance(group[key], h5py.Dataset):
                direction = group.attrs.get("direction", "")
                return {
                    "label": f"RK4 ramp {direction}".strip() + f" ({path.name})",
                    "param": group[key][()],
                    "half_length": group["half_length"][()],
                    "kind": f"ramp {direction}".strip(),
                }
        if "branch" in f:
            return {
                "label": f"branch {path.name}",
                "param": f["branch/param"][()],
                "half_length": f["branch/half_length"][()],
                "kind": "branch",
            }
    raise RunFileError(
        f"--overlay '{path}': neither a run file, a ramp (datasets {name}/param and half_length) nor a branch file"
    )


def _ramp_overlay(path: Path) -> dict:
    """The bounded steady states of a `warpsheet ramp` directory (or its ramp.json)."""
    directory = path.parent if path.name.endswith(".json") else path
    result = load_manifest(directory)
    if result is None:
        raise SceneError(f"--overlay '{path}': no readable ramp.json (a `warpsheet ramp` output directory) there")
    steps = [s for s in result.steps if s.role in ("step", "refine") and s.outcome == "bounded"]
    values = result.spec.values
    direction = "up" if values[-1] >= values[0] else "down"
    return {
        "label": f"RK4 ramp {direction} ({result.spec.name})",
        "param": np.array([s.value for s in steps]),
        "half_length": np.array([s.row["half_length"] for s in steps]),
        "kind": f"ramp {direction}",
        "brackets": [(b.lo, b.hi) for b in result.brackets],
    }
