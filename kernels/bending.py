"""Dihedral bending: E = k_b (1 - n1 . n2) per interior edge (flat rest shape).

A hinge (i, j, k, l) joins triangles (i, j, k) and (j, i, l). The gradient of
n1 . n2 is taken directly (no acos), so it stays finite when flat.
k_b = (3 sqrt 3 / 2) KB is passed per sheet. Needed by flexible sheets only.
`build(scalar)` returns the law of one hinge (kernels/assemble.py builds the kernels from
it): `forces`, the force -dE/dx on each of its four nodes, and `energy`.
"""

import functools

import warp as wp

from ._types import types_for
from .assemble import ElementLaw


@functools.cache
def build(scalar) -> ElementLaw:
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

    @wp.struct
    class Params:
        elements: wp.array2d(dtype=wp.int32)  # the hinges (i, j, k, l)
        k_b: wp.array(dtype=scalar)  # per sheet

    @wp.func
    def forces(x: wp.array(dtype=vec3), base: int, p: Params, sheet: int, h: int):
        """Force -dE/dx = +k_b d(n1.n2)/dx on corners i, j, k, l of hinge h."""
        gi, gj, gk, gl = hinge_gradients(
            x[base + p.elements[h, 0]],
            x[base + p.elements[h, 1]],
            x[base + p.elements[h, 2]],
            x[base + p.elements[h, 3]],
        )
        kb = p.k_b[sheet]
        return wp.matrix_from_rows(kb * gi, kb * gj, kb * gk, kb * gl)

    @wp.func
    def energy(x: wp.array(dtype=vec3), base: int, p: Params, sheet: int, h: int) -> scalar:
        m1, m2 = hinge_normals(
            x[base + p.elements[h, 0]],
            x[base + p.elements[h, 1]],
            x[base + p.elements[h, 2]],
            x[base + p.elements[h, 3]],
        )
        return p.k_b[sheet] * (scalar(1.0) - wp.dot(wp.normalize(m1), wp.normalize(m2)))

    return ElementLaw(name="bending", scalar=scalar, corners=4, Params=Params, forces=forces, energy=energy)
