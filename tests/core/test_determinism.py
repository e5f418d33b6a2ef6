"""Determinism on the CPU: the same scene and seed give identical output arrays,
whatever the number of CPU threads of the Stokeslet sum, in both precisions.

(On CUDA, float atomic adds land in a varying order, so there the forces are summed
in a fixed order instead, `kernels/gather.py`; tests/test_cuda.py checks those runs, and
the CPU test below that the fixed-order sum gives the atomic scatter's forces.)"""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
import warp as wp

import warpsheet as ws
import warpsheet.core.model

DATASETS = (
    "trajectory/strain",
    "trajectory/positions",
    "observables/half_length",
    "observables/dipole",
    "observables/dipole_eigenvalues",
)
# Flexible sheet: elastic, bending, repulsion, and both random perturbations of the start.
SCENE = ws.Scene(
    ca=0.3,
    kb=1e-2,
    strain=0.1,
    output_every=0.02,
    steady_tol=0.0,
    seed=11,
    perturb=1e-2,
    perturb_inplane=1e-3,
    mesh=ws.MeshSpec(n=5),
)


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


def test_fixed_order_force_sum_gives_the_atomic_scatters_forces_on_the_cpu():
    """The model's fixed-order force sum (used on CUDA with scene.deterministic) gives the
    forces of the atomic scatter: the elastic term bit for bit (each node adds its triangles
    in the same order either way), elastic plus bending to round-off."""
    from warpsheet.core.model import ForceSum

    mesh = ws.disc(6)
    rng = np.random.default_rng(3)
    x_np = mesh.vertices + 0.05 * rng.standard_normal(mesh.vertices.shape)
    for stiff in (True, False):
        scenes = [ws.Scene(mesh=ws.MeshSpec(n=6), kb=math.inf if stiff else 1e-3, c=1e-2, phi0=0.0, device="cpu")] * 2
        model = warpsheet.core.model.Model(scenes, mesh)
        assert model.force_sum is None
        x = wp.array(np.concatenate([x_np, 1.1 * x_np]), dtype=model.types.vec3, device="cpu")
        f = wp.zeros_like(x)
        model.forces(x, f)
        atomic = f.numpy()
        regions = {"elastic": mesh.triangles.ravel()}
        if not stiff:
            regions["bending"] = mesh.hinges.ravel()
        model.force_sum = ForceSum(regions, model)
        f = wp.array(np.full(atomic.shape, np.nan), dtype=model.types.vec3, device="cpu")  # overwritten whole
        model.forces(x, f)
        gathered = f.numpy()
        assert np.abs(atomic).max() > 0 and not np.allclose(atomic[: mesh.n_nodes], atomic[mesh.n_nodes :])
        if stiff:
            np.testing.assert_array_equal(gathered, atomic)
        else:
            np.testing.assert_allclose(gathered, atomic, rtol=0, atol=1e-13 * np.abs(atomic).max())
