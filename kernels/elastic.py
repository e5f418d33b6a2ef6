"""In-plane elasticity: Yeoh / neo-Hookean strain energy of linear triangles.

W = 1/2 (I1 - 3) + c (I1 - 3)^3 per reference area (G = 1), with
I1 = tr C + 1/det C, C = F^T F, F = Ds Dm^-1 (3x2). c = 0 is neo-Hookean.
Forces are -dE/dx: `forces` scatters them to the three nodes with atomic adds;
`corner_forces` writes each triangle's three corner forces to slots of their own, for the
fixed-order sum (kernels/gather.py) that makes CUDA runs repeat exactly.
Needed by every scene.
"""

import functools
import types

import warp as wp

from ._types import types_for


@functools.cache
def build(scalar) -> types.SimpleNamespace:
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

    @wp.kernel(enable_backward=False, module="unique")
    def forces(
        x: wp.array(dtype=vec3),
        triangles: wp.array2d(dtype=wp.int32),
        dm_inv: wp.array(dtype=mat22),
        area0: wp.array(dtype=scalar),
        yeoh_c: wp.array(dtype=scalar),
        n_nodes: int,
        f: wp.array(dtype=vec3),
    ):
        sheet, tri = wp.tid()
        base = sheet * n_nodes
        i0 = base + triangles[tri, 0]
        i1 = base + triangles[tri, 1]
        i2 = base + triangles[tri, 2]
        g1, g2 = corner_gradients(x[i0], x[i1], x[i2], dm_inv[tri], area0[tri], yeoh_c[sheet])
        wp.atomic_add(f, i1, -g1)
        wp.atomic_add(f, i2, -g2)
        wp.atomic_add(f, i0, g1 + g2)

    @wp.kernel(enable_backward=False, module="unique")
    def corner_forces(
        x: wp.array(dtype=vec3),
        triangles: wp.array2d(dtype=wp.int32),
        dm_inv: wp.array(dtype=mat22),
        area0: wp.array(dtype=scalar),
        yeoh_c: wp.array(dtype=scalar),
        n_nodes: int,
        corners: wp.array(dtype=vec3),
        slot_base: int,
        stride: int,
    ):
        """The force on corner k of triangle t of each sheet, at slot sheet * stride + slot_base + 3 t + k."""
        sheet, tri = wp.tid()
        base = sheet * n_nodes
        g1, g2 = corner_gradients(x[base + triangles[tri, 0]], x[base + triangles[tri, 1]], x[base + triangles[tri, 2]],
                                  dm_inv[tri], area0[tri], yeoh_c[sheet])
        slot = sheet * stride + slot_base + tri * 3
        corners[slot] = g1 + g2
        corners[slot + 1] = -g1
        corners[slot + 2] = -g2

    @wp.kernel(enable_backward=False, module="unique")
    def energy(
        x: wp.array(dtype=vec3),
        triangles: wp.array2d(dtype=wp.int32),
        dm_inv: wp.array(dtype=mat22),
        area0: wp.array(dtype=scalar),
        yeoh_c: wp.array(dtype=scalar),
        n_nodes: int,
        element_energy: wp.array2d(dtype=scalar),
    ):
        sheet, tri = wp.tid()
        base = sheet * n_nodes
        i0 = base + triangles[tri, 0]
        a, b = deformation_columns(x[base + triangles[tri, 1]] - x[i0], x[base + triangles[tri, 2]] - x[i0], dm_inv[tri])
        caa = wp.dot(a, a)
        cab = wp.dot(a, b)
        cbb = wp.dot(b, b)
        det_c = caa * cbb - cab * cab
        i1 = caa + cbb + scalar(1.0) / det_c
        element_energy[sheet, tri] = area0[tri] * yeoh_energy_density(i1, yeoh_c[sheet])

    return types.SimpleNamespace(corner_gradients=corner_gradients, forces=forces, corner_forces=corner_forces, energy=energy)
