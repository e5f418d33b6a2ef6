"""Self-repulsion between nodes that are not mesh neighbours: the pair laws.

Two laws of a node pair at distance r < s = sigma (0 beyond), summed over node pairs more
than `rings` edges apart in the reference mesh (the exclusion lists are built once, by the
driver):

- `lj`, truncated Lennard-Jones: E = 4 phi0 ((s/r)^12 - (s/r)^6). Zero energy at s, but a
  force that jumps from 24 phi0 / s to 0 there.
- `wca`, Weeks-Chandler-Andersen: Lennard-Jones of length s / 2^(1/6), shifted up by phi0
  and cut at its minimum, r = s: E = phi0 ((s/r)^6 - 1)^2. Energy and force go to 0
  smoothly at s; purely repulsive.

 `build(scalar)` returns each law as a `PairLaw`; kernels/assemble.py
builds the kernels from it (hash-grid candidates, O(N); every node of the sheet in parts, on a
GPU for small sheets far cheaper than the grid; each thread gathers the force on its own node:
no atomics). Needed by flexible sheets with phi0 > 0.
"""

import functools
import types

import warp as wp

from ._types import types_for
from .assemble import PairLaw


@functools.cache
def build(scalar) -> types.SimpleNamespace:
    """The repulsion laws of one precision, by the name `scene.repulsion` gives them."""

    @wp.struct
    class Params:
        exclusion_offsets: wp.array(
            dtype=wp.int32
        )  # node i's excluded nodes: exclusion_list[offsets[i]:offsets[i + 1]]
        exclusion_list: wp.array(dtype=wp.int32)
        sigma: scalar  # range: no force at r >= sigma
        phi0: wp.array(dtype=scalar)  # strength, per sheet

    @wp.func
    def lj_force_over_r(r2: scalar, p: Params, sheet: int) -> scalar:
        """-(dE/dr) / r of the truncated Lennard-Jones pair."""
        s2 = p.sigma * p.sigma / r2
        s6 = s2 * s2 * s2
        return scalar(24.0) * p.phi0[sheet] * (scalar(2.0) * s6 * s6 - s6) / r2

    @wp.func
    def lj_energy(r2: scalar, p: Params, sheet: int) -> scalar:
        s2 = p.sigma * p.sigma / r2
        s6 = s2 * s2 * s2
        return scalar(4.0) * p.phi0[sheet] * (s6 * s6 - s6)

    @wp.func
    def wca_force_over_r(r2: scalar, p: Params, sheet: int) -> scalar:
        """-(dE/dr) / r of the WCA pair: 12 phi0 q (q - 1) / r^2, q = (s/r)^6."""
        s2 = p.sigma * p.sigma / r2
        q = s2 * s2 * s2
        return scalar(12.0) * p.phi0[sheet] * q * (q - scalar(1.0)) / r2

    @wp.func
    def wca_energy(r2: scalar, p: Params, sheet: int) -> scalar:
        s2 = p.sigma * p.sigma / r2
        q = s2 * s2 * s2
        return p.phi0[sheet] * (q - scalar(1.0)) * (q - scalar(1.0))

    types_for(scalar)  # checks the precision
    return types.SimpleNamespace(
        Params=Params,
        lj=PairLaw(name="lj", scalar=scalar, Params=Params, force_over_r=lj_force_over_r, energy=lj_energy),
        wca=PairLaw(name="wca", scalar=scalar, Params=Params, force_over_r=wca_force_over_r, energy=wca_energy),
    )
