"""Tests of warpsheet/core/scene.py: validation that names the field, TOML round trips,
`--set` overrides and the derived quantities (step rule, kappa, stretching axis)."""

import math

import numpy as np
import pytest

from warpsheet.core.scene import MeshSpec, Scene, SceneError, apply_overrides

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick

BAD_VALUES = [
    ("ca", -1.0),
    ("ca", 0.0),
    ("ca", math.inf),
    ("ca", "fast"),
    ("ca", True),
    ("kb", 0.0),
    ("kb", -1e-3),
    ("kb", math.nan),
    ("kb", "stiff"),
    ("c", 2.0),
    ("c", -0.1),
    ("flow", "swirl"),
    ("flow", [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
    ("flow", [[0.0, 1.0], [1.0, 0.0]]),
    ("phi0", -1e-6),
    ("sigma", 0.0),
    ("exclusion_rings", 1.5),
    ("kappa_lmin", 0.0),
    ("dt", 0.0),
    ("dt", "big"),
    ("dt_max", -1.0),
    ("strain", -1.0),
    ("integrator", "euler"),
    ("initial", "positions.txt"),
    ("perturb", -0.1),
    ("seed", -1),
    ("seed", 1.5),
    ("output_every", 0.0),
    ("steady_tol", 2.0),
    ("max_half_length", 0.5),
    ("precision", "float16"),
    ("device", "tpu"),
]


@pytest.mark.parametrize("field, value", BAD_VALUES, ids=[f"{f}={v!r}" for f, v in BAD_VALUES])
def test_bad_value_names_the_field(field, value):
    with pytest.raises(SceneError, match=rf"^scene\.{field} = .*: must be "):
        Scene(**{field: value})


@pytest.mark.parametrize("mesh", [{"n": 0}, {"n": 2.5}, {"n": 1000}, {"file": ""}])
def test_bad_mesh_names_the_field(mesh):
    with pytest.raises(SceneError, match=r"scene\.mesh\.(n|file)"):
        Scene.from_dict({"mesh": mesh})


def test_unknown_keys_and_mixed_mesh_tables_are_refused():
    with pytest.raises(SceneError, match="unknown key 'cax'"):
        Scene.from_dict({"cax": 0.2})
    with pytest.raises(SceneError, match="unknown key 'size'"):
        Scene.from_dict({"mesh": {"size": 3}})
    with pytest.raises(SceneError, match="either n .* or file"):
        Scene.from_dict({"mesh": {"n": 4, "file": "a.obj"}})


ROUND_TRIP = [
    Scene(),
    Scene(ca=0.25, kb=1e-3, c=0.05, strain=3.0, seed=7, precision="float32", mesh=MeshSpec(n=8)),
    Scene(kb=math.inf, flow=[[0.0, 0.4, 0.0], [0.3, -0.5, 0.2], [0.0, 0.1, 0.5]], dt=1e-4, phi0=0.0),
    Scene(flow="shear", initial="earlier.h5@2.5", mesh=MeshSpec(file="/data/sheet.obj"), steady_tol=0.0),
]


@pytest.mark.parametrize("scene", ROUND_TRIP)
def test_toml_round_trip(scene):
    text = scene.to_toml()
    again = Scene.from_dict(Scene.parse_toml_text(text))
    assert again == scene
    assert again.to_toml() == text


def test_kb_inf_is_valid_toml(tmp_path):
    path = tmp_path / "stiff.toml"
    path.write_text("ca = 0.1\nkb = inf\n[mesh]\nn = 6\n")
    scene = Scene.from_toml(path)
    assert scene.stiff and math.isinf(scene.kb) and scene.mesh.n == 6
    assert not Scene(kb=1e-3).stiff


def test_set_overrides(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text('ca = 0.1\nkb = 1e-3\nflow = "uniaxial"\n[mesh]\nfile = "sheet.obj"\n')
    scene = Scene.from_toml(path, ["kb=inf", "mesh.n=8", "flow=planar", "c=0.1", "dt=2e-4"])
    assert scene.stiff and scene.flow == "planar" and scene.c == 0.1 and scene.dt == 2e-4
    assert scene.mesh == MeshSpec(n=8)  # mesh.n replaces mesh.file
    assert scene.ca == 0.1  # untouched keys keep the file's value


def test_mesh_file_is_relative_to_the_scene_file(tmp_path):
    (tmp_path / "sub").mkdir()
    path = tmp_path / "sub" / "scene.toml"
    path.write_text('[mesh]\nfile = "sheet.obj"\n')
    assert Scene.from_toml(path).mesh.file == str((tmp_path / "sub" / "sheet.obj").resolve())


@pytest.mark.parametrize(
    "override, match",
    [
        ("kb", "expected key=value"),
        ("flux.n=3", "only the mesh table"),
        ("ca=-2", r"scene\.ca"),
        ("mesh.n=0", r"scene\.mesh\.n"),
    ],
)
def test_bad_overrides(override, match):
    with pytest.raises(SceneError, match=match):
        Scene.from_dict(apply_overrides({}, [override]))


def test_bad_files(tmp_path):
    with pytest.raises(SceneError, match="no such file"):
        Scene.from_toml(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("ca = = 1\n")
    with pytest.raises(SceneError, match="TOML syntax error"):
        Scene.from_toml(broken)


def test_step_rule_and_regularisation():
    # dt = min(0.1 ca l_min, 5e-4) in strain units
    assert Scene(ca=0.2).step_size(0.05) == pytest.approx(5e-4)  # capped
    assert Scene(ca=0.02).step_size(0.05) == pytest.approx(1e-4)
    assert Scene(ca=0.02, dt_factor=0.05).step_size(0.05) == pytest.approx(5e-5)
    assert Scene(ca=0.2, dt=3e-5).step_size(0.05) == 3e-5
    assert Scene().kappa(0.05) == pytest.approx(2.1842 / 0.05)


@pytest.mark.parametrize("flow", ["uniaxial", "planar", "biaxial"])
def test_extensional_flows_stretch_along_z(flow):
    np.testing.assert_allclose(Scene(flow=flow).stretching_axis, [0.0, 0.0, 1.0])


def test_the_main_job_a_scene_file_and_the_api_share_one_set_of_integrator_defaults(tmp_path):
    """Scene(), a scene file that names no integrator and the main job (`warpsheet run` with
    no file) step alike; the study's fixed-step RK4 is the one setting `integrator = "rk4"`."""
    from warpsheet.cli.common import load_scene

    keys = ("integrator", "rtol", "atol", "dt", "dt_factor", "dt_max", "dt_bending_factor")
    api = Scene()
    (tmp_path / "s.toml").write_text("ca = 0.25\nkb = 1e-3\n")
    from_file = Scene.from_toml(tmp_path / "s.toml")
    main_job = load_scene(None, [], None)
    assert api.integrator in ("dopri5", "bs32")  # adaptive
    for key in keys:
        assert getattr(from_file, key) == getattr(main_job, key) == getattr(api, key), key
    rk4 = Scene.from_toml(tmp_path / "s.toml", ["integrator=rk4"])
    assert rk4.integrator == "rk4" and rk4.step_size(0.05) == pytest.approx(5e-4)  # the study's step at n = 20
