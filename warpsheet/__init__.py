"""warpsheet: thin elastic sheets suspended in viscous flow, simulated with NVIDIA Warp.

    import warpsheet as ws
    scene = ws.Scene(ca=0.25, kb=1e-3, mesh=ws.MeshSpec(n=12), strain=5)
    result = ws.Simulation(scene).run(out="run.h5")
    run = ws.load_run("run.h5")                      # frames, observables, scene
    v = ws.stokeslet_velocity(points, forces, kappa)  # the engine's fast Stokeslet sum
    op = ws.StokesletOperator(len(points), kappa)     # ... built once for many calls: op(points, forces)
    mesh = ws.build_disc("hex", n=20, angle=15)      # a disc family, turned in its plane

Names are loaded on first use, so `import warpsheet` (and the command line's
--help) does not wait for Warp or SciPy.

Layers, each importing only those before it (enforced by import-linter,
`.importlinter`): kernels < core < io < runner < analysis < study < cli.
"""

from __future__ import annotations

import importlib

from warpsheet._version import __version__  # noqa: F401  (re-exported; one place for the version)

# public name -> module that defines it
_PUBLIC = {
    "Scene": "warpsheet.core.scene",
    "MeshSpec": "warpsheet.core.scene",
    "SceneError": "warpsheet.core.scene",
    "SheetMesh": "warpsheet.core.mesh",
    "disc": "warpsheet.core.mesh",
    "build_disc": "warpsheet.core.mesh",
    "load": "warpsheet.core.mesh",
    "Engine": "warpsheet.core.engine",
    "BlowUp": "warpsheet.core.engine",
    "Simulation": "warpsheet.runner",
    "RunResult": "warpsheet.runner",
    "load_run": "warpsheet.io.runfile",
    "stokeslet_velocity": "warpsheet.core.velocity",
    "StokesletOperator": "warpsheet.core.velocity",
    "classify": "warpsheet.analysis.classify",
    "stability": "warpsheet.api",
    "continue_branch": "warpsheet.api",
    "Ensemble": "warpsheet.study.ensemble",
}

__all__ = sorted(_PUBLIC)


def __getattr__(name: str):
    if name not in _PUBLIC:
        raise AttributeError(f"module 'warpsheet' has no attribute {name!r}")
    value = getattr(importlib.import_module(_PUBLIC[name]), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
