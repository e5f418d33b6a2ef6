"""Sub-commands for studies: `sweep` (Dask), `ramp` (quasi-static Ca ramps),
`field` (velocity on a plane) and `permeation` (no-penetration error)."""

from __future__ import annotations


def register(subparsers) -> None:
    from . import field, permeation, ramp, sweep

    for module in (sweep, ramp, field, permeation):
        module.register(subparsers)
