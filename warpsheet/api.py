"""Entry points for driver scripts that reach across layers: linear stability and
continuation of a scene, as one call each (the modules behind them have the options)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from warpsheet.analysis import continuation
from warpsheet.analysis import stability as _stability
from warpsheet.core.scene import Scene


def stability(source: Scene | str | Path, progress: bool = False, **options) -> _stability.StabilityResult:
    """Dominant out-of-plane eigenpairs of a flat steady state: of a flexible scene (its stiff
    twin run to steady gives the state) or of a run file's last frame. Options (k, tau, eps, ...)
    are those of `warpsheet.analysis.stability.analyse`."""
    if isinstance(source, Scene):
        return _stability.analyse_scene(source, progress=progress, **options)
    return _stability.analyse_run(source, progress=progress, **options)


def continue_branch(
    scene: Scene,
    parameter: str,
    start: float,
    stop: float,
    guess: np.ndarray | None = None,
    switch: bool = False,
    **options,
) -> continuation.Branch | list[continuation.Branch]:
    """Steady states of `scene` from `parameter` = start to stop (ca, c or kb) by pseudo-arclength
    continuation, with folds, branch points and stability marks (options: those of
    `continuation.trace`). With switch=True, a list: the branch, then the branches that leave
    its branch points (both halves of each)."""
    branch, _ = continuation.trace_sheet(scene, parameter, start, stop, guess=guess, switch=switch, **options)
    return branch
