"""What the sheets of one batch share: one mesh, one kernel build, one flow, one integrator.

A batch (`Model`, `Engine`, `warpsheet.Ensemble`) keeps its sheets in flat arrays and
launches every kernel over all of them, so these fields must agree across its scenes;
each sheet keeps its own ca, kb, c, phi0, seed and perturbations.
"""

from __future__ import annotations

from warpsheet.core.scene import SceneError

# `stiff` (kb = inf) is derived from kb: stiff and flexible sheets take different terms.
SHARED_FIELDS = (
    "mesh",
    "precision",
    "device",
    "flow",
    "kappa_lmin",
    "kappa_rule",
    "sigma",
    "exclusion_rings",
    "deterministic",
    "integrator",
    "repulsion",
    "stiff",
)


def check_shared(scenes, who: str = "batch") -> None:
    """Raise SceneError naming the first field of SHARED_FIELDS that `scenes` do not share,
    with both values; `who` opens the message ("ensemble", ...)."""
    first = scenes[0]
    for i, sc in enumerate(scenes):
        for field in SHARED_FIELDS:
            if field == "stiff":
                if sc.stiff != first.stiff:
                    raise SceneError(
                        f"{who}: scenes[{i}].kb = {sc.kb!r}: a batch is all stiff (kb = inf) "
                        f"or all flexible (scenes[0].kb = {first.kb!r})"
                    )
            elif getattr(sc, field) != getattr(first, field):
                raise SceneError(
                    f"{who}: scenes[{i}].{field} = {getattr(sc, field)!r} differs from "
                    f"scenes[0].{field} = {getattr(first, field)!r}; a batch shares {field}"
                )
