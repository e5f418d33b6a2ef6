"""What a run file's frames imply but do not store: the energy of each force term and the
force on each node, recomputed from the saved positions with the run's own model.

A run file keeps positions and the observables of the steady test (l, the force dipole).
`warpsheet info RUN.h5 --csv` adds the energies from here, and `warpsheet export --vtk`
the node forces. The model is the run's (its scene and reference mesh as stored, in its
precision) on the CPU, whatever device ran it, so a GPU run's file reads on a laptop.

    terms = FrameTerms("run.h5")
    terms.energies(x)   # {"elastic": E, "bending": E, "repulsion": E}, the active terms
    terms.forces(x)     # (N, 3): the force each node passes to the fluid
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from warpsheet.core.mesh import SheetMesh
from warpsheet.io.runfile import open_run, read_scene, reading


class FrameTerms:
    """The force terms of run file `run` (its scene and reference mesh), for any of its frames."""

    def __init__(self, run: str | Path):
        import warp as wp  # only when energies or forces are asked for

        from warpsheet.core.model import Model

        scene = read_scene(run).replace(device="cpu")
        with open_run(run) as f, reading(run):
            mesh = SheetMesh(f["mesh/reference"][()].astype(np.float64), f["mesh/triangles"][()].astype(np.int64))
        self._wp = wp
        self.model = Model([scene], mesh, "cpu")
        self.terms = [term.name for term in self.model.terms]

    def _array(self, x):
        return self._wp.array(np.asarray(x, dtype=np.float64), dtype=self.model.types.vec3, device=self.model.device)

    def energies(self, x) -> dict[str, float]:
        """Energy of each active term (units G a^2) at positions `x` (N, 3)."""
        return {term: float(value[0]) for term, value in self.model.energies(self._array(x)).items()}

    def forces(self, x) -> np.ndarray:
        """(N, 3) force on each node at positions `x`: the sum of the active terms' forces,
        which each node passes to the fluid (units G a)."""
        xa = self._array(x)
        f = self._wp.zeros_like(xa)
        self.model.forces(xa, f)
        return f.numpy().astype(np.float64)
