"""Scalar, vector and matrix types of one precision, shared by the kernel modules."""

import types

import warp as wp


def types_for(scalar) -> types.SimpleNamespace:
    """Warp vector and matrix types built on `scalar` (wp.float64 or wp.float32)."""
    if scalar not in (wp.float64, wp.float32):
        raise TypeError(f"precision must be wp.float64 or wp.float32, not {scalar}")
    return types.SimpleNamespace(
        scalar=scalar,
        vec3=wp.types.vector(3, scalar),
        mat22=wp.types.matrix((2, 2), scalar),
        mat33=wp.types.matrix((3, 3), scalar),
    )
