"""kernels/fused.py on the CPU (one thread per block): the pulled node forces equal the
per-term kernels, the fused RK4 step equals the unfused one, and the one-launch recentring
moves the centroid to the origin. The CUDA versions are in test_cuda.py."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from test_repulsion import PHI0, SIGMA, folded

import warpsheet as ws
from kernels import fused
from kernels._types import types_for
from warpsheet.core.engine import perturbed
from warpsheet.core.integrators import RK4
from warpsheet.core.model import Model

TOL = {"float64": 1e-13, "float32": 2e-5}


def _model(scene: ws.Scene, mesh, sheets: int, **kwargs) -> Model:
    return Model([scene.replace(c=1e-2 * (b + 1)) for b in range(sheets)], mesh, **kwargs)


CASES = {
    "stiff": dict(ca=0.3),
    "bending": dict(ca=0.3, kb=1e-3, phi0=0.0),
    "bending+repulsion": dict(ca=0.3, kb=1e-3, phi0=PHI0, sigma=SIGMA),
    "bending+wca": dict(ca=0.3, kb=1e-3, phi0=PHI0, sigma=SIGMA, repulsion="wca"),
}


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("case", list(CASES))
def test_pulled_node_forces_equal_the_term_kernels(case, precision):
    """Two sheets of the disc folded onto itself (so repulsion pairs are within sigma), each
    with its own Yeoh c: one pulled launch gives the forces of the per-term kernels."""
    mesh = ws.disc(6)
    scene = ws.Scene(**CASES[case], precision=precision, mesh=ws.MeshSpec(n=6))
    pulled, terms = _model(scene, mesh, 2, force_path="pull"), _model(scene, mesh, 2, force_path="terms")
    assert pulled.node_forces is not None and terms.node_forces is None
    rng = np.random.default_rng(5)
    x_np = np.concatenate([folded(mesh, rng) for _ in range(2)])
    if scene.stiff:
        x_np[:, 1] = 0.0
    out = []
    for model in (pulled, terms):
        x = wp.array(x_np, dtype=model.types.vec3, device="cpu")
        f = wp.array(np.full(x_np.shape, np.nan), dtype=model.types.vec3, device="cpu")  # every node written
        model.forces(x, f)
        out.append(f.numpy().astype(np.float64))
    scale = np.abs(out[1]).max()
    assert scale > 0 and np.isfinite(out[0]).all()
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=TOL[precision] * scale)
    if "repulsion" in case or "wca" in case:  # the repulsion is in the sum, not left out
        no_rep = _model(scene.replace(phi0=0.0), mesh, 2, force_path="pull")
        f = wp.zeros(len(x_np), dtype=no_rep.types.vec3, device="cpu")
        no_rep.forces(wp.array(x_np, dtype=no_rep.types.vec3, device="cpu"), f)
        assert np.abs(f.numpy() - out[0]).max() > 1e3 * TOL[precision] * scale


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("case", ["stiff", "bending+repulsion"])
def test_fused_rk4_steps_equal_the_unfused_ones(case, precision):
    """Ten steps of a 2-sheet batch (different rates), split Stokeslet path on both."""
    mesh = ws.disc(6)
    scene = ws.Scene(**CASES[case], precision=precision, mesh=ws.MeshSpec(n=6), perturb=2e-2, seed=4)
    scenes = [scene, scene.replace(ca=0.2, c=1e-2)]
    x0 = np.concatenate([perturbed(sc, mesh.vertices) for sc in scenes])
    out = []
    for fused_stages in (True, False):
        model = Model(scenes, mesh, stokeslet_method="split")
        rk4 = RK4(model, 2e-3, fused_stages=fused_stages)
        assert (rk4.fused is not None) == fused_stages
        x = wp.array(x0 + [0.3, -0.2, 0.1], dtype=model.types.vec3, device="cpu")  # off-centre: recentring moves it
        for _ in range(10):
            assert rk4.step(x) == 2e-3
        out.append(x.numpy().reshape(2, mesh.n_nodes, 3).astype(np.float64))
    moved = np.abs(out[1] - x0.reshape(out[1].shape)).max()
    assert moved > 1e-4
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=TOL[precision] * np.abs(out[1]).max())
    np.testing.assert_allclose(out[0].mean(axis=1), 0.0, atol=10 * TOL[precision])


def test_fused_recentre_moves_each_centroid_to_the_origin():
    rng = np.random.default_rng(1)
    n_sheets, n_nodes = 3, 97
    x_np = rng.standard_normal((n_sheets, n_nodes, 3)) + rng.standard_normal((n_sheets, 1, 3))
    vec3 = types_for(wp.float64).vec3
    x = wp.array(x_np.reshape(-1, 3), dtype=vec3, device="cpu")
    centre = wp.zeros(n_sheets, dtype=vec3, device="cpu")
    wp.launch_tiled(
        fused.build(wp.float64).recentre(64), dim=(n_sheets,), inputs=[x, n_nodes, centre], device="cpu", block_dim=64
    )
    np.testing.assert_allclose(centre.numpy(), x_np.mean(axis=1), rtol=0, atol=1e-14)
    np.testing.assert_allclose(
        x.numpy().reshape(x_np.shape), x_np - x_np.mean(axis=1, keepdims=True), rtol=0, atol=1e-14
    )
