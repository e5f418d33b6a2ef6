"""The public API of driver scripts (README "Python API"): names load from `warpsheet` on
first use, `import warpsheet` does not load Warp, and each entry point does what it says."""

import subprocess
import sys

import numpy as np
import pytest

import warpsheet as ws
from warpsheet.core.stokeslet_sum import StokesletSum

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick


def test_import_is_light_and_names_load_on_use():
    code = (
        "import sys, warpsheet as ws; assert 'warp' not in sys.modules and 'scipy' not in sys.modules; "
        "ws.Scene(); assert 'warp' not in sys.modules; ws.Simulation; assert 'warp' in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    assert set(ws.__all__) >= {
        "Scene",
        "Simulation",
        "load_run",
        "stokeslet_velocity",
        "StokesletOperator",
        "stability",
        "continue_branch",
    }
    with pytest.raises(AttributeError):
        ws.no_such_name  # noqa: B018 (the attribute access is the test)


def test_load_run_returns_what_the_run_wrote(tmp_path, cpu):
    scene = ws.Scene(ca=0.3, kb=1e-3, strain=0.02, output_every=0.01, mesh=ws.MeshSpec(n=4))
    result = ws.Simulation(scene).run(out=tmp_path / "run.h5", progress=False)
    run = ws.load_run(tmp_path / "run.h5")
    assert run.scene == scene and run.status == "finished" and run.stop_reason == result.stop_reason
    assert run.positions.shape == (len(run.strain), 41, 3) and len(run.strain) == 3
    np.testing.assert_array_equal(run.positions[-1], result.positions)
    assert run.half_length[-1] == result.half_length


def test_stokeslet_velocity_takes_the_engine_fast_path_and_matches_the_plain_kernel(cpu, monkeypatch):
    rng = np.random.default_rng(3)
    points = ws.disc(12).vertices * [1.2, 1.0, 0.8]
    points[:, 1] = 0.1 * np.sin(3 * points[:, 0])
    forces = rng.normal(size=points.shape)
    kappa = 2.1842 / ws.disc(12).l_min
    methods = []
    init = StokesletSum.__init__

    def spy(self, *args, **kwargs):
        init(self, *args, **kwargs)
        methods.append(self.method)

    monkeypatch.setattr(StokesletSum, "__init__", spy)
    fast = ws.stokeslet_velocity(points, forces, kappa)
    assert methods == ["pairs"]
    plain = ws.stokeslet_velocity(points, forces, kappa, targets=points, far_cut=1e30)  # the target kernel, no shortcut
    np.testing.assert_allclose(fast, plain, rtol=0, atol=1e-13 * np.abs(plain).max())


def test_stability_and_continuation_entry_points(cpu):
    scene = ws.Scene(ca=0.2, kb=1e-2, mesh=ws.MeshSpec(n=4), strain=40.0, dt_max=5e-3)  # the stiff twin settles fast
    modes = ws.stability(scene, k=3, progress=False)
    assert len(modes.growth) == 3 and modes.n_unstable == 0  # a stiff-ish small disc stays flat
    branch = ws.continue_branch(
        ws.Scene(ca=0.1, mesh=ws.MeshSpec(n=4)), "ca", 0.1, 0.15, progress=False, stability=False
    )
    assert branch.params[0] == pytest.approx(0.1) and branch.params.max() >= 0.15 - 1e-9
    assert np.all(np.diff(branch.measures) > 0)  # the compact branch lengthens with Ca


def test_help_and_bad_input_answer_before_warp_scipy_or_matplotlib_load(tmp_path):
    """The command line parses and validates before the engine loads (README: instant commands)."""
    code = (
        "import sys; from warpsheet.cli import build_parser, main; build_parser(); "
        f"rc = main(['run', '--set', 'ca=-1', '--out', {str(tmp_path / 'x.h5')!r}]); assert rc == 2, rc; "
        "heavy = {'warp', 'scipy', 'matplotlib'} & set(sys.modules); assert not heavy, heavy"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "scene.ca = -1" in done.stderr and not (tmp_path / "x.h5").exists()
