"""`warpsheet field`: the velocity on a plane around a saved state. Far from a
force-free sheet the flow approaches the background flow, the disturbance
decaying like a force dipole (1/r^2); at the nodes it is the engine's own velocity."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

import warpsheet as ws
from warpsheet.analysis.field import flow_velocity, load_state, parse_plane, plane_trace
from warpsheet.cli import main
from warpsheet.io.runfile import read_scene


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("field") / "tiny.h5"
    scene = ws.Scene(ca=0.3, kb=float("inf"), strain=0.4, output_every=0.2, steady_tol=0.0, mesh=ws.MeshSpec(n=4))
    sim = ws.Simulation(scene)
    sim.run(out=path, progress=False)
    return path, sim


def test_far_field_approaches_the_background_flow(tiny_run, tmp_path):
    path, _ = tiny_run
    prefix = tmp_path / "far"
    assert (
        main(["field", str(path), "--plane", "y=0", "--extent", "32", "--resolution", "33", "--out", str(prefix)]) == 0
    )
    with h5py.File(prefix.with_suffix(".h5")) as f:
        points, velocity, disturbance = f["points"][:], f["velocity"][:], f["disturbance"][:]
        assert f.attrs["plane"] == "y=0"
    scene = read_scene(path)
    background = scene.ca * points @ scene.velocity_gradient.T
    np.testing.assert_allclose(velocity - background, disturbance, atol=1e-14)
    r = np.linalg.norm(points, axis=-1)
    far = r > 20
    rel = np.linalg.norm(disturbance[far], axis=-1) / np.linalg.norm(background[far], axis=-1)
    assert rel.max() < 1e-3  # the flow far away is the background flow
    # Force-free sheet: the disturbance falls like a dipole, 1/r^2 (grid point p versus 2p, same direction).
    c = points.shape[0] // 2
    ratios = []
    for i in range(points.shape[0]):
        for j in range(points.shape[1]):
            di, dj = i - c, j - c
            if 4 <= max(abs(di), abs(dj)) <= 8:
                u1 = np.linalg.norm(disturbance[i, j])
                u2 = np.linalg.norm(disturbance[c + 2 * di, c + 2 * dj])
                ratios.append(u2 / u1)
    assert np.median(ratios) == pytest.approx(0.25, rel=0.08)


def test_field_at_the_nodes_is_the_engine_velocity_and_the_trace_cuts_the_sheet(tiny_run, tmp_path):
    path, sim = tiny_run
    state = load_state(path)
    np.testing.assert_allclose(flow_velocity(state, state.positions), sim.velocities(), rtol=1e-10, atol=1e-12)
    prefix = tmp_path / "cut"
    assert main(["field", str(path), "--plane", "x=0.1", "--resolution", "25", "--out", str(prefix)]) == 0
    assert prefix.with_suffix(".png").stat().st_size > 1000
    with h5py.File(prefix.with_suffix(".h5")) as f:
        trace, magnitude = f["trace"][:], f["magnitude"][:]
    assert len(trace) > 0 and np.allclose(trace[..., 0], 0.1)  # the cut lies in the plane ...
    z = state.positions[:, 2]
    assert trace[..., 2].min() >= z.min() - 1e-12 and trace[..., 2].max() <= z.max() + 1e-12  # ... across the sheet
    assert magnitude.shape == (25, 25) and np.all(np.isfinite(magnitude))


def test_plane_parsing_and_trace_of_a_single_triangle():
    assert parse_plane("z=-0.5") == (2, -0.5)
    with pytest.raises(ws.SceneError, match="--plane"):
        parse_plane("w=1")
    x = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 2.0]])
    (segment,) = plane_trace(x, np.array([[0, 1, 2]]), axis=0, offset=0.0)
    np.testing.assert_allclose(sorted(segment[:, 2]), [0.0, 1.0])
