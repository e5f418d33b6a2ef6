"""Orientation and the loader: a mesh file of the built-in disc gives the same fold; a
disc turned off its mirrors is traced in a frame turning in its plane, whose rate is
odd under the mirror image (the lattice torque) and zero on a mirror-symmetric disc."""

import math

import pytest

import warpsheet as ws
from warpsheet.analysis.continuation import trace_sheet
from warpsheet.core.scene import MeshSpec, Scene


def stiff(mesh: MeshSpec, **extra) -> Scene:
    return Scene(ca=0.3, kb=math.inf, c=0.0, max_half_length=4.0, mesh=mesh, **extra)


def fold(scene: Scene, **kwargs):
    branch, problem = trace_sheet(
        scene, "ca", 0.3, 0.45, stability=False, branch_points=False, progress=False, max_points=80, **kwargs
    )
    top = [f for f in branch.folds if f.kind == "max"]
    assert top, branch.stop_reason
    return top[0], branch, problem


def test_the_disc_written_and_read_back_has_the_same_fold(tmp_path):
    path = tmp_path / "disc.obj"
    ws.disc(6).export(path)
    built, _, _ = fold(stiff(MeshSpec(n=6)))
    loaded, _, _ = fold(stiff(MeshSpec(file=str(path))))
    assert loaded.param == pytest.approx(built.param, abs=1e-9)
    assert loaded.measure == pytest.approx(built.measure, abs=1e-8)


def test_frame_rotation_changes_nothing_on_a_mirror_symmetric_disc():
    plain, _, _ = fold(stiff(MeshSpec(n=6)))
    framed, branch, problem = fold(stiff(MeshSpec(n=6)), frame_rotation=True)
    assert framed.param == pytest.approx(plain.param, abs=1e-8)
    assert all(problem.frame_rotation_rate(z) == 0.0 for z in branch.states)  # odd under both mirrors


def test_a_turned_disc_turns_back_at_a_rate_odd_in_the_angle():
    """The mirror image of a disc turned by +a is the disc turned by -a: the same fold, the
    opposite in-plane rotation rate. The rate turns the lattice back towards 0 degrees."""
    up, branch_up, problem_up = fold(stiff(MeshSpec(n=6, angle=22.5)), frame_rotation=True)
    down, branch_down, problem_down = fold(stiff(MeshSpec(n=6, angle=-22.5)), frame_rotation=True)
    assert up.param == pytest.approx(down.param, abs=1e-7)
    w_up = problem_up.frame_rotation_rate(branch_up.states[0])
    w_down = problem_down.frame_rotation_rate(branch_down.states[0])
    assert w_up == pytest.approx(-w_down, rel=1e-5)
    # omega about +y takes x towards -z: a positive rate turns a disc at +22.5 degrees back towards 0.
    assert w_up > 1e-4


def test_time_stepping_turns_the_disc_back_towards_its_mirror_orientation():
    from warpsheet.core.observables import material_rotation

    scene = stiff(MeshSpec(n=6, angle=22.5), integrator="bs32", rtol=1e-6, steady_tol=0.0, strain=6.0)
    sim = ws.Simulation(scene)
    sim.advance_to(6.0)
    turned = material_rotation(sim.mesh.vertices, sim.positions())
    assert -10.0 < turned < -0.1  # back towards 0 degrees, slowly
    mirror = ws.Simulation(scene.replace(mesh=MeshSpec(n=6, angle=45.0)))
    mirror.advance_to(6.0)
    assert abs(material_rotation(mirror.mesh.vertices, mirror.positions())) < 1e-9


def test_continue_from_rest_on_a_mesh_without_mirrors():
    """By default a stiff sheet on a mesh off its mirrors is traced in the turning frame; forced
    off, no steady state exists and the error says so instead of a traceback."""
    from warpsheet.analysis.continuation import ContinuationError

    turned = MeshSpec(n=6, angle=15.0)
    auto, branch, problem = fold(stiff(turned))
    assert problem.frame_axis is not None and problem.frame_rotation_rate(branch.states[0]) > 0
    with pytest.raises(ContinuationError, match="no steady state found"):
        fold(stiff(turned, strain=2.0), frame_rotation=False)
