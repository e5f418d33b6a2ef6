"""Fixed-order force reduction: each node adds up the force contributions written to its
slots (triangle and hinge corners, parts of its repulsion), one thread per node, no atomics.

Each sheet owns `slots_per_sheet` consecutive slots; a term's kernel writes its
contributions at a base of its own within them. `slots[offsets[i]:offsets[i + 1]]` lists
the slots of node i in a fixed order. The sum is the same on every run and device, which
is what `scene.deterministic` asks of CUDA (atomic adds land in a varying order there).
"""

import functools
import types

import warp as wp

from ._types import types_for


@functools.cache
def build(scalar) -> types.SimpleNamespace:
    vec3 = types_for(scalar).vec3

    @wp.kernel(enable_backward=False, module="unique")
    def add_corner_sums(
        corners: wp.array(dtype=vec3),
        offsets: wp.array(dtype=wp.int32),
        slots: wp.array(dtype=wp.int32),
        n_nodes: int,
        slots_per_sheet: int,
        overwrite: int,
        f: wp.array(dtype=vec3),
    ):
        """f += each node's corner sum; f = it where `overwrite` is 1 (the first term: no zeroing launch)."""
        sheet, i = wp.tid()
        base = sheet * slots_per_sheet
        acc = vec3()
        for s in range(offsets[i], offsets[i + 1]):
            acc = acc + corners[base + slots[s]]
        gi = sheet * n_nodes + i
        if overwrite == 1:
            f[gi] = acc
        else:
            f[gi] = f[gi] + acc

    return types.SimpleNamespace(add_corner_sums=add_corner_sums)
