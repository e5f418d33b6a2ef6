"""Dihedral bending: E = k_b (1 - n1 . n2) per interior edge (flat rest shape).

A hinge (i, j, k, l) joins triangles (i, j, k) and (j, i, l). The gradient of
n1 . n2 is taken directly (no acos), so it stays finite when flat.
k_b = (3 sqrt 3 / 2) KB is passed per sheet. Needed by flexible sheets only.
`forces` scatters with atomic adds; `corner_forces` writes each hinge's four corner
forces to slots of their own, for the fixed-order sum (kernels/gather.py) that makes
CUDA runs repeat exactly.
"""

import functools
import types

import warp as wp

from ._types import types_for


@functools.cache
def build(scalar) -> types.SimpleNamespace:
    t = types_for(scalar)
    vec3 = t.vec3

    @wp.func
    def hinge_normals(xi: vec3, xj: vec3, xk: vec3, xl: vec3):
        """Unnormalised normals of triangles (i, j, k) and (j, i, l)."""
        return wp.cross(xj - xi, xk - xi), wp.cross(xi - xj, xl - xj)

    @wp.func
    def hinge_gradients(xi: vec3, xj: vec3, xk: vec3, xl: vec3):
        """d(n1 . n2)/dx at i, j, k, l (zero for a degenerate triangle)."""
        m1, m2 = hinge_normals(xi, xj, xk, xl)
        len1 = wp.length(m1)
        len2 = wp.length(m2)
        if len1 == scalar(0.0) or len2 == scalar(0.0):
            return vec3(), vec3(), vec3(), vec3()
        n1 = m1 / len1
        n2 = m2 / len2
        cos_theta = wp.dot(n1, n2)
        # d(n1.n2)/dm1 and d(n1.n2)/dm2
        w1 = (n2 - cos_theta * n1) / len1
        w2 = (n1 - cos_theta * n2) / len2
        # m1 = (xj - xi) x (xk - xi);  m2 = (xi - xj) x (xl - xj)
        gj1 = wp.cross(xk - xi, w1)
        gk = wp.cross(w1, xj - xi)
        gi2 = wp.cross(xl - xj, w2)
        gl = wp.cross(w2, xi - xj)
        return gi2 - gj1 - gk, gj1 - gi2 - gl, gk, gl

    @wp.kernel(enable_backward=False, module="unique")
    def forces(
        x: wp.array(dtype=vec3),
        hinges: wp.array2d(dtype=wp.int32),
        k_b: wp.array(dtype=scalar),
        n_nodes: int,
        f: wp.array(dtype=vec3),
    ):
        sheet, h = wp.tid()
        base = sheet * n_nodes
        i = base + hinges[h, 0]
        j = base + hinges[h, 1]
        k = base + hinges[h, 2]
        l = base + hinges[h, 3]
        gi, gj, gk, gl = hinge_gradients(x[i], x[j], x[k], x[l])
        kb = k_b[sheet]
        # force = -dE/dx = +k_b d(n1.n2)/dx
        wp.atomic_add(f, i, kb * gi)
        wp.atomic_add(f, j, kb * gj)
        wp.atomic_add(f, k, kb * gk)
        wp.atomic_add(f, l, kb * gl)

    @wp.kernel(enable_backward=False, module="unique")
    def corner_forces(
        x: wp.array(dtype=vec3),
        hinges: wp.array2d(dtype=wp.int32),
        k_b: wp.array(dtype=scalar),
        n_nodes: int,
        corners: wp.array(dtype=vec3),
        slot_base: int,
        stride: int,
    ):
        """The force on corner c of hinge h of each sheet, at slot sheet * stride + slot_base + 4 h + c."""
        sheet, h = wp.tid()
        base = sheet * n_nodes
        gi, gj, gk, gl = hinge_gradients(x[base + hinges[h, 0]], x[base + hinges[h, 1]],
                                         x[base + hinges[h, 2]], x[base + hinges[h, 3]])
        kb = k_b[sheet]
        slot = sheet * stride + slot_base + h * 4
        corners[slot] = kb * gi
        corners[slot + 1] = kb * gj
        corners[slot + 2] = kb * gk
        corners[slot + 3] = kb * gl

    @wp.kernel(enable_backward=False, module="unique")
    def energy(
        x: wp.array(dtype=vec3),
        hinges: wp.array2d(dtype=wp.int32),
        k_b: wp.array(dtype=scalar),
        n_nodes: int,
        hinge_energy: wp.array2d(dtype=scalar),
    ):
        sheet, h = wp.tid()
        base = sheet * n_nodes
        m1, m2 = hinge_normals(
            x[base + hinges[h, 0]], x[base + hinges[h, 1]], x[base + hinges[h, 2]], x[base + hinges[h, 3]]
        )
        hinge_energy[sheet, h] = k_b[sheet] * (scalar(1.0) - wp.dot(wp.normalize(m1), wp.normalize(m2)))

    return types.SimpleNamespace(hinge_gradients=hinge_gradients, forces=forces, corner_forces=corner_forces, energy=energy)
