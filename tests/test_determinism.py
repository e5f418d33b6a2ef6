"""Determinism on the CPU: the same scene and seed give identical output arrays,
whatever the number of CPU threads of the Stokeslet sum, in both precisions.

(On CUDA, floating-point atomic adds in the element and hinge force kernels land
in a varying order; that needs Warp's deterministic mode or a gather, see
docs/faults.md. These tests run on the CPU, where the launches are serial.)"""

from __future__ import annotations

import h5py
import numpy as np
import pytest

import warpsheet as ws
import warpsheet.core.model

DATASETS = ("trajectory/strain", "trajectory/positions", "observables/half_length", "observables/dipole",
            "observables/dipole_eigenvalues")
# Flexible sheet: elastic, bending, repulsion, and both random perturbations of the start.
SCENE = ws.Scene(ca=0.3, kb=1e-2, strain=0.1, output_every=0.02, steady_tol=0.0, seed=11, perturb=1e-2,
                 perturb_inplane=1e-3, mesh=ws.MeshSpec(n=5))


def run_arrays(path, scene=SCENE, cpu_threads=1) -> dict[str, np.ndarray]:
    sim = ws.Simulation(scene, cpu_threads=cpu_threads)
    sim.run(out=path, progress=False)
    with h5py.File(path, "r") as f:
        out = {key: f[key][()] for key in DATASETS}
    out["threads"] = sim.model.cpu_threads
    return out


def assert_identical(a, b):
    for key in DATASETS:
        assert a[key].shape == b[key].shape
        assert np.array_equal(a[key], b[key]), key


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_two_identical_runs_give_identical_arrays(tmp_path, precision):
    scene = SCENE.replace(precision=precision)
    first = run_arrays(tmp_path / "a.h5", scene)
    second = run_arrays(tmp_path / "b.h5", scene)
    assert first["trajectory/positions"].shape[0] == 6
    assert_identical(first, second)


def test_two_cpu_threads_give_the_arrays_of_one(tmp_path, monkeypatch):
    one = run_arrays(tmp_path / "one.h5", cpu_threads=1)
    # The tiny test mesh is below the size where threads pay; lower that bar so two are used.
    monkeypatch.setattr(warpsheet.core.model, "MIN_NODES_PER_THREAD", 1)
    two = run_arrays(tmp_path / "two.h5", cpu_threads=2)
    again = run_arrays(tmp_path / "again.h5", cpu_threads=2)
    assert (one["threads"], two["threads"]) == (1, 2)
    assert_identical(one, two)
    assert_identical(two, again)


def test_the_seed_is_what_decides_the_perturbation(tmp_path):
    """The comparison above can fail: another seed gives another start and trajectory."""
    a = run_arrays(tmp_path / "a.h5", SCENE.replace(strain=0.02))
    b = run_arrays(tmp_path / "b.h5", SCENE.replace(strain=0.02, seed=12))
    assert not np.array_equal(a["trajectory/positions"][0], b["trajectory/positions"][0])
    assert not np.array_equal(a["trajectory/positions"][-1], b["trajectory/positions"][-1])


def test_deterministic_scatter_kernels_give_the_same_forces_on_the_cpu():
    """The fixed-order (deterministic-mode) force kernels used on CUDA compute the same
    forces as the plain atomic scatter; on the CPU both are serial, so bit for bit."""
    import warp as wp

    from kernels import bending, elastic
    from warpsheet.core.model import BENDING_PREFACTOR

    mesh = ws.disc(6)
    rng = np.random.default_rng(3)
    x_np = mesh.vertices + 0.05 * rng.standard_normal(mesh.vertices.shape)
    dm_inv, area0 = mesh.reference_frames
    vec3, mat22 = wp.types.vector(3, wp.float64), wp.types.matrix((2, 2), wp.float64)
    x = wp.array(x_np, dtype=vec3, device="cpu")
    tris = wp.array(mesh.triangles, dtype=wp.int32, device="cpu")
    hinges = wp.array(mesh.hinges, dtype=wp.int32, device="cpu")
    results = []
    for deterministic in (False, True):
        f = wp.zeros(mesh.n_nodes, dtype=vec3, device="cpu")
        wp.launch(elastic.build(wp.float64, deterministic).forces, dim=(1, mesh.n_triangles),
                  inputs=[x, tris, wp.array(dm_inv, dtype=mat22), wp.array(area0, dtype=wp.float64),
                          wp.array([1e-2], dtype=wp.float64), mesh.n_nodes, f], device="cpu")
        wp.launch(bending.build(wp.float64, deterministic).forces, dim=(1, len(mesh.hinges)),
                  inputs=[x, hinges, wp.array([BENDING_PREFACTOR * 1e-3], dtype=wp.float64), mesh.n_nodes, f],
                  device="cpu")
        results.append(f.numpy())
    assert np.abs(results[0]).max() > 0
    np.testing.assert_array_equal(results[0], results[1])
