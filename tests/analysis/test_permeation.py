"""Permeation error n . (v_interp - v_stokeslet) at triangle centres: exactly zero
for a planar state in a flow without a normal component (in any orientation),
non-zero for a curved one; the shape carried to other meshes is the same surface."""

from __future__ import annotations

import numpy as np
import pytest

import warpsheet as ws
from warpsheet.analysis.permeation import permeation, trend
from warpsheet.core import mesh as meshes
from warpsheet.core.scene import FLOWS


def rotation_matrix(seed):
    q, r = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def stretched_disc(n):
    mesh = meshes.disc(n)
    x = mesh.vertices * [0.8, 1.0, 1.35]
    x[:, 2] += 0.1 * x[:, 0] ** 2  # in-plane shear-like distortion: uneven forces
    return mesh, x


@pytest.mark.parametrize("seed", [None, 3])
def test_planar_state_in_a_flow_without_normal_component_has_no_permeation(seed):
    mesh, x = stretched_disc(5)
    gradient = FLOWS["uniaxial"]
    if seed is not None:  # the same physics turned into a general orientation
        rot = rotation_matrix(seed)
        x, gradient = x @ rot.T, rot @ gradient @ rot.T
    # Flexible scene: no in-plane constraint helps; bending and repulsion are active but give nothing here.
    scene = ws.Scene(ca=0.3, kb=1e-3, flow=gradient.tolist(), mesh=ws.MeshSpec(n=5))
    p = permeation(scene, mesh, x)
    speed = scene.ca * np.abs(x).max()
    assert np.abs(p.w).max() <= 1e-13 * speed
    assert p.mean_abs <= 1e-14 * speed


def test_curved_state_permeates():
    mesh, x = stretched_disc(5)
    x[:, 1] = 0.3 * x[:, 0] ** 2
    p = permeation(ws.Scene(ca=0.3, kb=1e-3, mesh=ws.MeshSpec(n=5)), mesh, x)
    assert p.mean_abs > 1e-5 * 0.3
    assert p.area_weighted > 0 and p.w.shape == (mesh.n_triangles,)


def test_trend_rows_cover_the_sizes(tmp_path):
    path = tmp_path / "r.h5"
    ws.Simulation(
        ws.Scene(ca=0.3, kb=1e-3, strain=0.1, output_every=0.1, perturb=0.05, steady_tol=0.0, mesh=ws.MeshSpec(n=4))
    ).run(out=path, progress=False)
    from warpsheet.analysis.field import load_state

    state = load_state(path)
    rows = trend(state, sizes=(4, 6))
    assert [r["n"] for r in rows] == [4, 6] and [r["nodes"] for r in rows] == [41, 85]
    assert all(r["mean_abs"] > 0 for r in rows)
    relaxed = trend(state, sizes=(4,), relax_strain=0.02)  # advanced by the engine before measuring
    assert relaxed[0]["relax_strain"] == 0.02 and relaxed[0]["mean_abs"] != rows[0]["mean_abs"]
