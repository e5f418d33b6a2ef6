"""Shared fixtures of the test suite: the CPU device, small reference discs, and a
`kit` of helpers that build models, evaluate single force terms and their energies,
and make random deformed or rigidly moved states."""

from __future__ import annotations

import types

import numpy as np
import pytest
import warp as wp
from scipy.spatial.transform import Rotation

import warpsheet as ws
from warpsheet.core.model import Model


@pytest.fixture(scope="session")
def cpu() -> str:
    wp.init()
    return "cpu"


@pytest.fixture(scope="session")
def disc4() -> ws.SheetMesh:
    return ws.disc(4)  # 41 nodes, 64 triangles


@pytest.fixture(scope="session")
def disc6() -> ws.SheetMesh:
    return ws.disc(6)  # 85 nodes, 144 triangles


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240531)


def make_model(mesh, device="cpu", **scene_fields) -> Model:
    """A one-sheet model of `mesh` for a scene with the given fields."""
    return Model([ws.Scene(**scene_fields)], mesh, device)


def to_device(model: Model, x: np.ndarray) -> wp.array:
    return wp.array(np.asarray(x, dtype=np.float64).reshape(-1, 3), dtype=model.types.vec3, device=model.device)


def term_forces(model: Model, term: str, x: np.ndarray) -> np.ndarray:
    """Force of one term ('elastic', 'bending', 'repulsion', or 'repulsion-all-pairs': the
    repulsion without the hash grid, as on CUDA for small sheets) on every node, (B*N,3)."""
    xw = to_device(model, x)
    if term == "repulsion-all-pairs":
        n_parts = 7  # the node count is no multiple of it
        parts = wp.zeros(len(xw) * n_parts, dtype=model.types.vec3, device=model.device)
        model.term("repulsion").write_slots(xw, parts, 0, model.n_nodes * n_parts, parts=n_parts)
        return parts.numpy().astype(np.float64).reshape(len(xw), n_parts, 3).sum(axis=1)
    f = wp.zeros(len(xw), dtype=model.types.vec3, device=model.device)
    model.term(term).add_forces(xw, f)
    return f.numpy().astype(np.float64)


def term_energy(model: Model, term: str, x: np.ndarray) -> np.ndarray:
    """Energy of one term per sheet, from Model.energies."""
    return model.energies(to_device(model, x))[term]


def fd_gradient(energy, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Central finite-difference gradient of the scalar function `energy` at x (N,3)."""
    x = np.array(x, dtype=np.float64)
    grad = np.zeros_like(x)
    for idx in np.ndindex(x.shape):
        saved = x[idx]
        x[idx] = saved + eps
        e_plus = energy(x)
        x[idx] = saved - eps
        e_minus = energy(x)
        x[idx] = saved
        grad[idx] = (e_plus - e_minus) / (2 * eps)
    return grad


def deformed(mesh, rng, stretch=(1.3, 0.8), noise=0.2, lift=0.3) -> np.ndarray:
    """A random 3-D deformed state: a homogeneous in-plane stretch, node noise of
    `noise` * l_min in every direction, and a smooth out-of-plane bump of height `lift`."""
    x = mesh.vertices.copy()
    x[:, 0] *= stretch[0]
    x[:, 2] *= stretch[1]
    x[:, 1] += lift * np.cos(1.7 * x[:, 0]) * np.sin(1.1 * x[:, 2] + 0.4)
    return x + noise * mesh.l_min * rng.standard_normal(x.shape)


def rigid_motion(x: np.ndarray, rng) -> np.ndarray:
    """x rotated by a random rotation and translated by a random vector."""
    return Rotation.random(random_state=rng.integers(2**31)).apply(x) + rng.normal(size=3)


@pytest.fixture
def kit(cpu):
    """Helpers shared by the kernel tests (needs Warp initialised on the CPU)."""
    return types.SimpleNamespace(
        model=make_model,
        to_device=to_device,
        forces=term_forces,
        energy=term_energy,
        fd_gradient=fd_gradient,
        deformed=deformed,
        rigid_motion=rigid_motion,
    )
