"""Tests of warpsheet/study/ensemble.py: B independent sheets advanced in one batch.

A batch must be a set of independent runs: each sheet ends where its own
Simulation would, whatever the other sheets do (different ca, kb, c, seed), and
the per-sheet stop logic must not let one sheet's fate leak into another's.
"""

import math

import numpy as np
import pytest

import warpsheet as ws
from warpsheet.study.ensemble import Ensemble
from warpsheet.core.batch import SHARED_FIELDS
from warpsheet.core.model import Model
from warpsheet.core.scene import SceneError

MESH = ws.MeshSpec(n=4)
DT = 2e-3  # one explicit step for every sheet, so single runs and the batch take the same steps


def flexible(**fields):
    return ws.Scene(mesh=MESH, dt=DT, strain=0.05, phi0=0.0, perturb=2e-3, **fields)


@pytest.mark.parametrize("make", [
    lambda: [ws.Scene(ca=ca, c=c, seed=s, mesh=MESH, dt=DT, strain=0.05, perturb_inplane=1e-3)
             for ca, c, s in [(0.1, 0.0, 1), (0.3, 0.2, 2), (0.6, 0.05, 3)]],
    lambda: [flexible(ca=0.2, kb=1e-2, seed=4), flexible(ca=0.4, kb=3e-2, c=0.1, seed=5)],
], ids=["stiff", "flexible"])
def test_batch_reproduces_independent_runs(cpu, make):
    scenes = make()
    batch = Ensemble(scenes, cpu_threads=1)
    steps = 20
    batch.step(steps)
    together = batch.positions()
    for b, scene in enumerate(scenes):
        alone = ws.Simulation(scene, cpu_threads=1)
        alone.step(steps)
        np.testing.assert_allclose(together[b], alone.positions(), rtol=0, atol=1e-13)
    # The sheets really differ (different rates, stiffness and seeds), so the check above means something.
    assert np.abs(together[0] - together[1]).max() > 1e-4


def test_step_is_the_smallest_any_scene_asks_for(cpu):
    scenes = [ws.Scene(ca=ca, mesh=MESH, dt_max=1.0) for ca in (0.05, 0.5)]
    batch = Ensemble(scenes, cpu_threads=1)
    l_min = batch.mesh.l_min
    assert batch.dt == pytest.approx(min(s.step_size(l_min) for s in scenes))
    assert batch.dt < max(s.step_size(l_min) for s in scenes)


def test_each_sheet_stops_on_its_own(cpu):
    """A sheet with a tiny max_half_length stops as unbounded early; the others carry on to
    the total strain and end where they would have alone."""
    base = dict(mesh=MESH, dt=DT, strain=0.1, steady_tol=0.0, output_every=0.02)
    scenes = [ws.Scene(ca=0.5, **base), ws.Scene(ca=0.5, max_half_length=1.0 + 1e-4, **base), ws.Scene(ca=0.2, **base)]
    result = Ensemble(scenes, cpu_threads=1).run(progress=False)
    assert result.stop_reasons == ["strain", "unbounded", "strain"]
    assert result.steps == math.ceil(0.1 / DT - 1e-9)
    assert result.half_length[1] < result.half_length[0]  # frozen when it stopped
    alone = ws.Simulation(scenes[2], cpu_threads=1)
    alone.step(result.steps)
    np.testing.assert_allclose(result.positions[2], alone.positions(), rtol=0, atol=1e-13)
    assert result.half_length.shape == (3,) and result.dipole_eigenvalues.shape == (3, 3)


def test_on_frame_sees_every_check_and_can_end_the_run(cpu):
    """The callback gets each output interval's observables and stop reasons, in order, and a
    true return ends the run at that frame with the positions of that frame."""
    base = dict(mesh=MESH, dt=DT, strain=0.1, steady_tol=0.0, output_every=0.02)
    scenes = [ws.Scene(ca=0.5, **base), ws.Scene(ca=0.5, max_half_length=1.0 + 1e-4, **base)]
    seen = []
    full = Ensemble(scenes, cpu_threads=1).run(progress=False, on_frame=lambda obs, r: seen.append((obs, r)) and False)
    assert len(seen) == math.ceil(0.1 / 0.02 - 1e-9)
    assert [o["strain"] for o, _ in seen] == pytest.approx([0.02 * (k + 1) for k in range(len(seen))])
    assert seen[-1][1] == ["", "unbounded"] and seen[0][1][0] == ""
    np.testing.assert_array_equal(seen[-1][0]["positions"][0], full.positions[0])
    frames = []
    cut = Ensemble(scenes, cpu_threads=1).run(progress=False, on_frame=lambda obs, r: frames.append(obs) or len(frames) == 2)
    assert len(frames) == 2 and cut.steps == round(0.04 / DT)
    np.testing.assert_array_equal(cut.positions[0], seen[1][0]["positions"][0])
    assert cut.stop_reasons[0] == "strain"


def test_batch_refuses_scenes_that_cannot_share_a_model(cpu):
    with pytest.raises(SceneError, match=r"scenes\[1\]\.mesh"):
        Ensemble([ws.Scene(mesh=MESH), ws.Scene(mesh=ws.MeshSpec(n=5))])
    with pytest.raises(SceneError, match=r"scenes\[1\]\.precision"):
        Ensemble([ws.Scene(mesh=MESH), ws.Scene(mesh=MESH, precision="float32")])
    with pytest.raises(SceneError, match="all stiff"):
        Ensemble([ws.Scene(mesh=MESH), ws.Scene(mesh=MESH, kb=1e-3)])
    with pytest.raises(SceneError, match="integrator"):
        Ensemble([ws.Scene(mesh=MESH, integrator="dopri5")])
    with pytest.raises(SceneError, match="at least one"):
        Ensemble([])


# A scene that differs from ws.Scene(mesh=MESH) in one shared field, for each field of the list.
ONE_FIELD_OFF = {
    "mesh": dict(mesh=ws.MeshSpec(n=5)), "precision": dict(precision="float32"), "device": dict(device="cuda"),
    "flow": dict(flow="planar"), "kappa_lmin": dict(kappa_lmin=2.0), "kappa_rule": dict(kappa_rule="spacing"),
    "sigma": dict(sigma=0.05), "exclusion_rings": dict(exclusion_rings=2), "deterministic": dict(deterministic=False),
    "integrator": dict(integrator="bs32"), "stiff": dict(kb=1e-3),
}


@pytest.mark.parametrize("field", sorted(ONE_FIELD_OFF))
def test_model_and_ensemble_refuse_the_same_fields(cpu, disc4, field):
    """One list of batch-shared fields: a Model and an Ensemble of two scenes that differ in
    one of them both refuse, naming the field (kb for stiff) and both values."""
    assert set(ONE_FIELD_OFF) == set(SHARED_FIELDS)
    scenes = [ws.Scene(mesh=MESH), ws.Scene(**{"mesh": MESH, **ONE_FIELD_OFF[field]})]
    name = "kb" if field == "stiff" else field
    values = [repr(getattr(sc, name)) for sc in scenes]
    for build in (lambda: Model(scenes, disc4, "cpu"), lambda: Ensemble(scenes, cpu_threads=1)):
        with pytest.raises(SceneError, match=rf"scenes\[1\]\.{name} = ") as caught:
            build()
        assert all(v in str(caught.value) for v in values)


def test_fields_a_batch_does_not_share_are_accepted(cpu, disc4):
    """The check can pass: sheets of one batch differ in ca, kb, c, phi0 and seed."""
    scenes = [ws.Scene(mesh=MESH, kb=1e-3), ws.Scene(mesh=MESH, ca=0.4, kb=3e-3, c=0.1, phi0=0.0, seed=7)]
    assert Model(scenes, disc4, "cpu").n_sheets == 2
