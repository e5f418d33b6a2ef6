"""warpsheet: thin elastic sheets suspended in viscous flow, simulated with NVIDIA Warp.

    import warpsheet
    scene = warpsheet.Scene(ca=0.25, kb=1e-3, mesh=warpsheet.MeshSpec(n=12), strain=5)
    result = warpsheet.Simulation(scene).run(out="run.h5")
"""

__version__ = "0.1.0"

import warp as _wp

_wp.config.log_level = _wp.LOG_WARNING

from .api import stokeslet_velocity  # noqa: E402
from .classify import classify  # noqa: E402  (the function; the module stays importable as warpsheet.classify)
from .mesh import SheetMesh, disc, load  # noqa: E402
from .scene import MeshSpec, Scene, SceneError  # noqa: E402
from .simulation import BlowUp, RunResult, Simulation  # noqa: E402

__all__ = [
    "BlowUp",
    "MeshSpec",
    "RunResult",
    "Scene",
    "SceneError",
    "SheetMesh",
    "Simulation",
    "classify",
    "disc",
    "load",
    "stokeslet_velocity",
]
