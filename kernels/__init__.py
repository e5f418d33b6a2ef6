"""Warp kernels of warpsheet, one module per physical term.

Each module has a ``build(scalar)`` function, cached per precision, returning a
namespace of kernels written once for ``wp.float64`` and ``wp.float32``.
Arrays of sheets are flat: node ``i`` of sheet ``b`` sits at ``b * n_nodes + i``,
so one launch of dimension (sheets, elements) advances a whole batch.

This package never imports ``warpsheet``.
"""
