"""USD movies: written during a real run (`warpsheet run --usd`) and exported from
the run file afterwards; both reopen with pxr and match the HDF5 trajectory."""

import h5py
import numpy as np
import pytest
from pxr import Usd, UsdGeom

import warpsheet as ws
from warpsheet import cli
from warpsheet.io.runfile import read_scene
from warpsheet.io.usd import UsdWriter, export_usd

RUN_SETTINGS = [
    "mesh.n=4",
    "ca=0.3",
    "kb=1e-3",
    "strain=0.6",
    "output_every=0.1",
    "dt_max=2e-3",
    "perturb=0.05",
    "steady_tol=0",
    "seed=3",
]


@pytest.fixture(scope="module")
def run(tmp_path_factory, cpu):
    """A short flexible run on the n = 4 disc, with a USD movie written as it goes."""
    d = tmp_path_factory.mktemp("usd")
    h5, usdc = d / "run.h5", d / "run.usdc"
    argv = ["run", "--out", str(h5), "--usd", str(usdc), "--quiet"]
    for item in RUN_SETTINGS:
        argv += ["--set", item]
    assert cli.main(argv) == 0
    with h5py.File(h5, "r") as f:
        data = {
            "strain": f["trajectory/strain"][:],
            "positions": f["trajectory/positions"][:],
            "triangles": f["mesh/triangles"][:],
            "reference": f["mesh/reference"][:],
        }
    return d, h5, usdc, data


def sheet(stage, b=0):
    return UsdGeom.Mesh(stage.GetPrimAtPath(f"/World/sheet_{b}"))


def validation_errors(path) -> list[str]:
    """Errors of UsdUtils.ComplianceChecker, or of its successor in usd-core >= 25.11
    (the UsdValidation framework, every registered validator, as `usdchecker` runs them)."""
    from pxr import UsdUtils

    if hasattr(UsdUtils, "ComplianceChecker"):
        checker = UsdUtils.ComplianceChecker()
        checker.CheckCompliance(str(path))
        return list(checker.GetErrors()) + list(checker.GetFailedChecks())
    from pxr import UsdValidation

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(Usd.Stage.Open(str(path)))
    return [e.GetErrorAsString() for e in errors if e.GetType() == UsdValidation.ValidationErrorType.Error]


def test_run_movie_matches_the_run_file(run):
    _, _, usdc, data = run
    stage = Usd.Stage.Open(str(usdc))
    mesh = sheet(stage)
    n_frames, n_nodes = data["positions"].shape[:2]
    assert n_frames == 7
    codes = mesh.GetPointsAttr().GetTimeSamples()
    assert len(codes) == n_frames
    # One time code per saved frame: time is strain / output_every.
    np.testing.assert_allclose(np.array(codes) * 0.1, data["strain"], atol=1e-7)
    assert stage.GetStartTimeCode() == pytest.approx(data["strain"][0] / 0.1)
    assert stage.GetEndTimeCode() == pytest.approx(data["strain"][-1] / 0.1)
    for code, x in zip(codes, data["positions"]):
        points = np.array(mesh.GetPointsAttr().Get(code))
        assert points.shape == (n_nodes, 3)
        np.testing.assert_array_equal(points, x.astype(np.float32))
        lo, hi = np.array(mesh.GetExtentAttr().Get(code))
        np.testing.assert_allclose(lo, x.min(axis=0), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(hi, x.max(axis=0), rtol=1e-6, atol=1e-7)
        normals = np.array(mesh.GetNormalsAttr().Get(code))
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, rtol=1e-5)
    # The sheet did bend: later frames differ from the first.
    assert np.abs(data["positions"][-1, :, 1]).max() > 1e-3


def test_topology_is_written_once(run):
    _, _, usdc, data = run
    stage = Usd.Stage.Open(str(usdc))  # keep the stage alive while its prims are used
    mesh = sheet(stage)
    assert mesh.GetFaceVertexIndicesAttr().GetNumTimeSamples() == 0
    assert mesh.GetFaceVertexCountsAttr().GetNumTimeSamples() == 0
    np.testing.assert_array_equal(np.array(mesh.GetFaceVertexIndicesAttr().Get()), data["triangles"].reshape(-1))
    assert set(mesh.GetFaceVertexCountsAttr().Get()) == {3}


def test_stage_metadata_and_scene_parameters(run):
    _, h5, usdc, _ = run
    stage = Usd.Stage.Open(str(usdc))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == 24.0
    assert stage.GetDefaultPrim().GetPath() == "/World"
    data = sheet(stage).GetPrim().GetCustomData()["warpsheet"]
    scene = data["scene"]
    assert scene["ca"] == 0.3 and scene["kb"] == 1e-3 and scene["mesh"] == "n = 4"
    assert ws.Scene.from_dict(ws.Scene.parse_toml_text(scene["toml"])) == read_scene(h5)
    assert data["stop_reason"] == "strain"


@pytest.mark.parametrize("suffix", [".usdc", ".usda", ".usdz"])
def test_files_pass_the_compliance_checks(run, suffix):
    d, h5, usdc, _ = run
    path = usdc if suffix == ".usdc" else export_usd(h5, d / f"checked{suffix}", color="displacement")
    assert path.stat().st_size > 0
    assert validation_errors(path) == []


def test_the_checks_do_catch_a_bad_stage(tmp_path):
    bad = tmp_path / "bad.usda"
    stage = Usd.Stage.CreateNew(str(bad))  # no upAxis, metersPerUnit or default prim
    UsdGeom.Mesh.Define(stage, "/sheet")
    stage.Save()
    assert validation_errors(bad)


def test_export_every_k_keeps_a_steady_strain_rate(run):
    d, h5, _, data = run
    out = export_usd(h5, d / "every2.usda", every=2)
    stage = Usd.Stage.Open(str(out))
    codes = np.array(sheet(stage).GetPointsAttr().GetTimeSamples())
    picks = [0, 2, 4, 6]
    np.testing.assert_allclose(codes * 0.2, data["strain"][picks], atol=1e-7)
    np.testing.assert_array_equal(np.diff(codes), 1.0)
    for code, k in zip(codes, picks):
        np.testing.assert_array_equal(
            np.array(sheet(stage).GetPointsAttr().Get(code)), data["positions"][k].astype(np.float32)
        )


def test_usdz_package_reopens(run):
    d, h5, _, data = run
    out = export_usd(h5, d / "movie.usdz")
    stage = Usd.Stage.Open(str(out))
    points = np.array(sheet(stage).GetPointsAttr().Get(stage.GetEndTimeCode()))
    np.testing.assert_array_equal(points, data["positions"][-1].astype(np.float32))


def test_displacement_colour_field(run):
    d, h5, _, data = run
    stage = Usd.Stage.Open(str(export_usd(h5, d / "disp.usdc", color="displacement")))
    mesh = sheet(stage)
    field = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar("warpsheet_displacement")
    colors = mesh.GetDisplayColorPrimvar()
    assert colors.GetInterpolation() == UsdGeom.Tokens.vertex
    for code, x in zip(mesh.GetPointsAttr().GetTimeSamples(), data["positions"]):
        # Reference: distance from the least-squares plane (normal = smallest covariance eigenvector).
        centred = x - x.mean(axis=0)
        normal = np.linalg.eigh(centred.T @ centred)[1][:, 0]
        expected = np.abs(centred @ normal)
        np.testing.assert_allclose(np.abs(np.array(field.Get(code))), expected, atol=1e-6)
        rgb = np.array(colors.Get(code))
        assert rgb.shape == (len(x), 3) and rgb.min() >= 0.0 and rgb.max() <= 1.0


def test_energy_density_of_a_homogeneous_stretch(tmp_path):
    mesh = ws.disc(4)
    c, l1, l2 = 0.1, 1.3, 0.9
    writer = UsdWriter(
        tmp_path / "energy.usda", mesh.triangles, scene=ws.Scene(c=c), reference=mesh.vertices, color="energy"
    )
    x = mesh.vertices * np.array([l1, 1.0, l2])
    writer.append({"strain": 0.0, "positions": x})
    writer.finish()
    i1 = l1**2 + l2**2 + 1.0 / (l1 * l2) ** 2
    expected = 0.5 * (i1 - 3.0) + c * (i1 - 3.0) ** 3
    stage = Usd.Stage.Open(str(tmp_path / "energy.usda"))
    values = np.array(UsdGeom.PrimvarsAPI(sheet(stage).GetPrim()).GetPrimvar("warpsheet_energy").Get(0.0))
    np.testing.assert_allclose(values, expected, rtol=1e-6)


def test_speed_of_a_translation_and_two_sheets(tmp_path):
    mesh = ws.disc(4)
    writer = UsdWriter(
        tmp_path / "speed.usda", mesh.triangles, reference=mesh.vertices, color="speed", strain_per_code=0.5
    )
    velocity = np.array([0.3, -0.4, 1.2])  # per strain unit
    for k in range(3):
        strain = 0.5 * k
        both = np.concatenate([mesh.vertices + strain * velocity, 2.0 * mesh.vertices])
        writer.append({"strain": strain, "positions": both})
    writer.finish()
    stage = Usd.Stage.Open(str(tmp_path / "speed.usda"))
    for code in (0.0, 1.0, 2.0):
        moving = np.array(UsdGeom.PrimvarsAPI(sheet(stage, 0).GetPrim()).GetPrimvar("warpsheet_speed").Get(code))
        still = np.array(UsdGeom.PrimvarsAPI(sheet(stage, 1).GetPrim()).GetPrimvar("warpsheet_speed").Get(code))
        np.testing.assert_allclose(moving, np.linalg.norm(velocity), rtol=1e-6)
        np.testing.assert_allclose(still, 0.0, atol=1e-7)


def test_bad_outputs_are_refused(run, tmp_path):
    _, h5, usdc, _ = run
    with pytest.raises(ws.SceneError, match="extension"):
        export_usd(h5, tmp_path / "movie.obj")
    with pytest.raises(ws.SceneError, match="exists"):
        export_usd(h5, usdc)
    with pytest.raises(ws.SceneError, match="every"):
        export_usd(h5, tmp_path / "x.usda", every=0)
    assert cli.main(["export", str(tmp_path / "missing.h5"), "--usd", str(tmp_path / "x.usda")]) == 2
    assert cli.main(["export", str(h5), "--usd", str(tmp_path / "cli.usda"), "--every", "3", "--quiet"]) == 0
    assert (tmp_path / "cli.usda").is_file()


def test_the_command_lines_colour_choices_are_the_writers():
    from warpsheet.cli.common import COLOR_CHOICES
    from warpsheet.io.usd import COLOR_FIELDS

    assert COLOR_CHOICES == COLOR_FIELDS
