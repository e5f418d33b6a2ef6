"""In-plane elasticity: Yeoh / neo-Hookean strain energy of linear triangles.

W = 1/2 (I1 - 3) + c (I1 - 3)^3 per reference area (G = 1), with
I1 = tr C + 1/det C, C = F^T F, F = Ds Dm^-1 (3x2). c = 0 is neo-Hookean.
`build(scalar)` returns the law of one triangle (kernels/assemble.py builds the kernels
from it): `forces`, the force -dE/dx on each corner, and `energy`. Needed by every scene.
"""

import functools

import warp as wp

from ._types import types_for
from .assemble import ElementLaw


@functools.cache
def build(scalar) -> ElementLaw:
    t = types_for(scalar)
    vec3, mat22 = t.vec3, t.mat22

    @wp.func
    def deformation_columns(e1: vec3, e2: vec3, dm_inv: mat22):
        """Columns of F = [e1 e2] Dm^-1."""
        a = e1 * dm_inv[0, 0] + e2 * dm_inv[1, 0]
        b = e1 * dm_inv[0, 1] + e2 * dm_inv[1, 1]
        return a, b

    @wp.func
    def yeoh_energy_density(i1: scalar, c: scalar) -> scalar:
        d = i1 - scalar(3.0)
        return scalar(0.5) * d + c * d * d * d

    @wp.func
    def yeoh_dw_di1(i1: scalar, c: scalar) -> scalar:
        d = i1 - scalar(3.0)
        return scalar(0.5) + scalar(3.0) * c * d * d

    @wp.func
    def corner_gradients(x0: vec3, x1: vec3, x2: vec3, d: mat22, area: scalar, c: scalar):
        """dE/dx at corners 1 and 2 of one triangle (corner 0 takes minus their sum)."""
        a, b = deformation_columns(x1 - x0, x2 - x0, d)
        caa = wp.dot(a, a)
        cab = wp.dot(a, b)
        cbb = wp.dot(b, b)
        det_c = caa * cbb - cab * cab
        inv_det2 = scalar(1.0) / (det_c * det_c)
        two_w1 = scalar(2.0) * yeoh_dw_di1(caa + cbb + scalar(1.0) / det_c, c)
        # First Piola stress P = dW/dF, columns p0, p1: W'(2F - 2 F C^-1 / det C).
        p0 = two_w1 * (a - (a * cbb - b * cab) * inv_det2)
        p1 = two_w1 * (b - (b * caa - a * cab) * inv_det2)
        g1 = area * (p0 * d[0, 0] + p1 * d[0, 1])
        g2 = area * (p0 * d[1, 0] + p1 * d[1, 1])
        return g1, g2

    @wp.struct
    class Params:
        elements: wp.array2d(dtype=wp.int32)  # the triangles' corner nodes
        dm_inv: wp.array(dtype=mat22)  # per triangle: Dm^-1 of its reference shape
        area0: wp.array(dtype=scalar)  # per triangle: reference area
        yeoh_c: wp.array(dtype=scalar)  # per sheet

    @wp.func
    def forces(x: wp.array(dtype=vec3), base: int, p: Params, sheet: int, tri: int):
        """Force -dE/dx on corners 0, 1, 2 of triangle `tri` of the sheet whose nodes start at `base`."""
        g1, g2 = corner_gradients(
            x[base + p.elements[tri, 0]],
            x[base + p.elements[tri, 1]],
            x[base + p.elements[tri, 2]],
            p.dm_inv[tri],
            p.area0[tri],
            p.yeoh_c[sheet],
        )
        return wp.matrix_from_rows(g1 + g2, -g1, -g2)

    @wp.func
    def energy(x: wp.array(dtype=vec3), base: int, p: Params, sheet: int, tri: int) -> scalar:
        """Strain energy of triangle `tri` (reference area times W)."""
        i0 = base + p.elements[tri, 0]
        a, b = deformation_columns(
            x[base + p.elements[tri, 1]] - x[i0], x[base + p.elements[tri, 2]] - x[i0], p.dm_inv[tri]
        )
        caa = wp.dot(a, a)
        cab = wp.dot(a, b)
        cbb = wp.dot(b, b)
        det_c = caa * cbb - cab * cab
        i1 = caa + cbb + scalar(1.0) / det_c
        return p.area0[tri] * yeoh_energy_density(i1, p.yeoh_c[sheet])

    return ElementLaw(name="elastic", scalar=scalar, corners=3, Params=Params, forces=forces, energy=energy)
