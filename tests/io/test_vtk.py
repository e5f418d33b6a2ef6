"""ParaView output (`warpsheet export RUN.h5 --vtk DIR`): read back with meshio, it holds every
saved frame with the run file's displacement, a finite-difference velocity and the node forces; outputs are
refused or replaced as every output is."""

from __future__ import annotations

import os
from xml.etree import ElementTree

import h5py
import meshio
import numpy as np
import pytest

from warpsheet import cli

RUN_SETTINGS = ["kb=inf", "mesh.n=3", "strain=0.3", "output_every=0.1", "steady_tol=0"]


@pytest.fixture(scope="module")
def run(tmp_path_factory, cpu):
    """A short stiff run on the n = 3 disc: four saved frames."""
    d = tmp_path_factory.mktemp("vtk")
    h5 = d / "run.h5"
    argv = ["run", "--out", str(h5), "--no-pictures", "--quiet"]
    for item in RUN_SETTINGS:
        argv += ["--set", item]
    assert cli.main(argv) == 0
    with h5py.File(h5, "r") as f:
        data = {
            key: f[path][()]
            for key, path in (
                ("strain", "trajectory/strain"),
                ("positions", "trajectory/positions"),
                ("triangles", "mesh/triangles"),
                ("reference", "mesh/reference"),
                ("dipole", "observables/dipole"),
            )
        }
    return h5, data


def series(pvd) -> list[tuple[float, str]]:
    root = ElementTree.parse(pvd).getroot()
    return [(float(e.get("timestep")), e.get("file")) for e in root.iter("DataSet")]


def test_every_frame_reads_back_with_the_run_files_values(run, tmp_path, capsys):
    h5, data = run
    assert cli.main(["export", str(h5), "--vtk", str(tmp_path / "pv"), "--quiet"]) == 0
    assert "run.pvd" in capsys.readouterr().err
    frames = series(tmp_path / "pv" / "run.pvd")
    assert len(frames) == len(data["strain"]) == 4
    assert [t for t, _ in frames] == data["strain"].tolist()  # time = strain, exactly
    velocity = np.gradient(data["positions"], data["strain"], axis=0)
    for k, (_, name) in enumerate(frames):
        mesh = meshio.read(tmp_path / "pv" / name)
        assert set(mesh.point_data) == {"displacement", "velocity", "force"}
        np.testing.assert_array_equal(mesh.points, data["positions"][k])
        # The force recomputed for the export gives the run's own force dipole D = -sum F X^T,
        # and, internal to the sheet, sums to zero.
        force = mesh.point_data["force"]
        np.testing.assert_allclose(
            -force.T @ data["positions"][k],
            data["dipole"][k],
            atol=1e-12 * max(np.abs(data["dipole"][k]).max(), 1e-300),
        )
        np.testing.assert_allclose(force.sum(axis=0), 0.0, atol=1e-12 * max(np.abs(force).max(), 1e-300))
        np.testing.assert_array_equal(mesh.point_data["displacement"], data["positions"][k] - data["reference"])
        np.testing.assert_allclose(mesh.point_data["velocity"], velocity[k], rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(mesh.cells_dict["triangle"], data["triangles"])
    # The stiff sheet stretches along the stretching axis (z) and narrows across it (x).
    v = meshio.read(tmp_path / "pv" / frames[-1][1]).point_data["velocity"]
    x = data["positions"][-1]
    assert np.polyfit(x[:, 2], v[:, 2], 1)[0] > 0 > np.polyfit(x[:, 0], v[:, 0], 1)[0]


def test_every_k_keeps_the_last_frame(run, tmp_path):
    h5, data = run
    assert cli.main(["export", str(h5), "--vtk", str(tmp_path / "pv"), "--every", "2", "--quiet"]) == 0
    assert [t for t, _ in series(tmp_path / "pv" / "run.pvd")] == data["strain"][[0, 2, 3]].tolist()


def test_a_run_of_one_frame_has_no_velocity_and_a_damaged_strain_is_refused(run, tmp_path, capsys):
    h5, _ = run
    one = tmp_path / "one.h5"
    one.write_bytes(h5.read_bytes())
    with h5py.File(one, "r+") as f:
        for key in (
            "trajectory/strain",
            "trajectory/positions",
            "observables/strain",
            "observables/half_length",
            "observables/dipole",
            "observables/dipole_eigenvalues",
            "observables/steps",
        ):
            f[key].resize(1, axis=0)
    assert cli.main(["export", str(one), "--vtk", str(tmp_path / "pv"), "--quiet"]) == 0
    ((_, name),) = series(tmp_path / "pv" / "one.pvd")
    assert set(meshio.read(tmp_path / "pv" / name).point_data) == {"displacement", "force"}
    with h5py.File(one, "r+") as f:
        for key in (
            "trajectory/strain",
            "trajectory/positions",
            "observables/strain",
            "observables/half_length",
            "observables/dipole",
            "observables/dipole_eigenvalues",
            "observables/steps",
        ):
            f[key].resize(2, axis=0)
        f["trajectory/strain"][1] = f["trajectory/strain"][0]
        f["trajectory/positions"][1] = f["trajectory/positions"][0]
    assert cli.main(["export", str(one), "--vtk", str(tmp_path / "pv2"), "--quiet"]) == 2
    assert "does not increase" in capsys.readouterr().err and not (tmp_path / "pv2").exists()


def test_outputs_are_refused_or_replaced_as_every_output_is(run, tmp_path, capsys):
    h5, _ = run
    out = tmp_path / "pv"
    argv = ["export", str(h5), "--vtk", str(out), "--quiet"]
    assert cli.main(argv) == 0
    capsys.readouterr()
    assert cli.main(argv) == 2  # an existing output without --overwrite
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists; pass --overwrite" in err and "Traceback" not in err

    # A link planted at a frame's name is replaced, its target never written.
    target = tmp_path / "victim.txt"
    target.write_text("keep")
    frame = out / "run_00001.vtu"
    frame.unlink()
    os.symlink(target, frame)
    assert cli.main(argv + ["--overwrite"]) == 0
    assert target.read_text() == "keep" and not frame.is_symlink() and meshio.read(frame).points.shape[1] == 3

    os.symlink(out, tmp_path / "linked")
    assert cli.main(["export", str(h5), "--vtk", str(tmp_path / "linked"), "--overwrite", "--quiet"]) == 2
    assert "symbolic link" in capsys.readouterr().err
    assert cli.main(["export", str(h5), "--vtk", str(tmp_path / "no" / "such"), "--quiet"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert cli.main(["export", str(h5), "--vtk", str(tmp_path / "c"), "--color", "speed"]) == 2
    assert "--color: a USD setting" in capsys.readouterr().err and not (tmp_path / "c").exists()
