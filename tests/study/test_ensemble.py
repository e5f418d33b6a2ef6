"""Tests of warpsheet/study/ensemble.py: B independent sheets advanced in one batch.

A batch must be a set of independent runs: each sheet ends where its own
Simulation would, whatever the other sheets do (different ca, kb, c, seed), and
the per-sheet stop logic must not let one sheet's fate leak into another's.
"""

import math

import numpy as np
import pytest

import warpsheet as ws
from warpsheet.core.batch import SHARED_FIELDS
from warpsheet.core.model import Model
from warpsheet.core.scene import SceneError
from warpsheet.study.ensemble import Ensemble

MESH = ws.MeshSpec(n=4)
DT = 2e-3  # one explicit step for every sheet, so single runs and the batch take the same steps
# Ensembles step fixed RK4 (integrator = "rk4"); the scene default (adaptive) is refused.


def flexible(**fields):
    return ws.Scene(mesh=MESH, integrator="rk4", dt=DT, strain=0.05, phi0=0.0, perturb=2e-3, **fields)


@pytest.mark.parametrize(
    "make",
    [
        lambda: [
            ws.Scene(ca=ca, c=c, seed=s, mesh=MESH, integrator="rk4", dt=DT, strain=0.05, perturb_inplane=1e-3)
            for ca, c, s in [(0.1, 0.0, 1), (0.3, 0.2, 2), (0.6, 0.05, 3)]
        ],
        lambda: [flexible(ca=0.2, kb=1e-2, seed=4), flexible(ca=0.4, kb=3e-2, c=0.1, seed=5)],
    ],
    ids=["stiff", "flexible"],
)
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
    scenes = [ws.Scene(ca=ca, mesh=MESH, integrator="rk4", dt_max=1.0) for ca in (0.05, 0.5)]
    batch = Ensemble(scenes, cpu_threads=1)
    l_min = batch.mesh.l_min
    assert batch.dt == pytest.approx(min(s.step_size(l_min) for s in scenes))
    assert batch.dt < max(s.step_size(l_min) for s in scenes)


def test_each_sheet_stops_on_its_own(cpu):
    """A sheet with a tiny max_half_length stops as unbounded early; the others carry on to
    the total strain and end where they would have alone."""
    base = dict(mesh=MESH, integrator="rk4", dt=DT, strain=0.1, steady_tol=0.0, output_every=0.02)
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
    base = dict(mesh=MESH, integrator="rk4", dt=DT, strain=0.1, steady_tol=0.0, output_every=0.02)
    scenes = [ws.Scene(ca=0.5, **base), ws.Scene(ca=0.5, max_half_length=1.0 + 1e-4, **base)]
    seen = []
    full = Ensemble(scenes, cpu_threads=1).run(progress=False, on_frame=lambda obs, r: seen.append((obs, r)) and False)
    assert len(seen) == math.ceil(0.1 / 0.02 - 1e-9)
    assert [o["strain"] for o, _ in seen] == pytest.approx([0.02 * (k + 1) for k in range(len(seen))])
    assert seen[-1][1] == ["", "unbounded"] and seen[0][1][0] == ""
    np.testing.assert_array_equal(seen[-1][0]["positions"][0], full.positions[0])
    frames = []
    cut = Ensemble(scenes, cpu_threads=1).run(
        progress=False, on_frame=lambda obs, r: frames.append(obs) or len(frames) == 2
    )
    assert len(frames) == 2 and cut.steps == round(0.04 / DT)
    np.testing.assert_array_equal(cut.positions[0], seen[1][0]["positions"][0])
    assert cut.stop_reasons[0] == "strain"


def test_a_batch_of_default_scenes_is_refused_naming_the_integrator(cpu):
    """The scene default is adaptive and a batch takes one fixed RK4 step for every sheet: a batch
    left at the default is refused before any kernel loads, with the field and the value to set."""
    default = ws.Scene().integrator
    assert default != "rk4"
    with pytest.raises(SceneError, match=rf"integrator = '{default}'.*\(integrator = \"rk4\"\)"):
        Ensemble([ws.Scene(mesh=MESH), ws.Scene(ca=0.3, mesh=MESH)])
    assert Ensemble([ws.Scene(mesh=MESH, integrator="rk4")], cpu_threads=1).n_sheets == 1  # the one setting it needs


def test_batch_refuses_scenes_that_cannot_share_a_model(cpu):
    with pytest.raises(SceneError, match=r"scenes\[1\]\.mesh"):
        Ensemble([ws.Scene(mesh=MESH, integrator="rk4"), ws.Scene(mesh=ws.MeshSpec(n=5))])
    with pytest.raises(SceneError, match=r"scenes\[1\]\.precision"):
        Ensemble([ws.Scene(mesh=MESH, integrator="rk4"), ws.Scene(mesh=MESH, integrator="rk4", precision="float32")])
    with pytest.raises(SceneError, match="all stiff"):
        Ensemble([ws.Scene(mesh=MESH, integrator="rk4"), ws.Scene(mesh=MESH, integrator="rk4", kb=1e-3)])
    with pytest.raises(SceneError, match="integrator"):
        Ensemble([ws.Scene(mesh=MESH, integrator="dopri5")])
    with pytest.raises(SceneError, match="at least one"):
        Ensemble([])


# A scene that differs from ws.Scene(mesh=MESH, integrator="rk4") in one shared field, for each field of the list.
ONE_FIELD_OFF = {
    "mesh": dict(mesh=ws.MeshSpec(n=5)),
    "precision": dict(precision="float32"),
    "device": dict(device="cuda"),
    "flow": dict(flow="planar"),
    "kappa_lmin": dict(kappa_lmin=2.0),
    "kappa_rule": dict(kappa_rule="spacing"),
    "sigma": dict(sigma=0.05),
    "exclusion_rings": dict(exclusion_rings=2),
    "deterministic": dict(deterministic=False),
    "integrator": dict(integrator="bs32"),
    "repulsion": dict(repulsion="wca"),
    "stiff": dict(kb=1e-3),
}


@pytest.mark.parametrize("field", sorted(ONE_FIELD_OFF))
def test_model_and_ensemble_refuse_the_same_fields(cpu, disc4, field):
    """One list of batch-shared fields: a Model and an Ensemble of two scenes that differ in
    one of them both refuse, naming the field (kb for stiff) and both values."""
    assert set(ONE_FIELD_OFF) == set(SHARED_FIELDS)
    scenes = [
        ws.Scene(mesh=MESH, integrator="rk4"),
        ws.Scene(**{"mesh": MESH, "integrator": "rk4", **ONE_FIELD_OFF[field]}),
    ]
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


def test_an_ensemble_of_one_is_the_engine(cpu):
    """The ensemble is the engine with B = 1: the same positions, bit for bit, step by step."""
    scene = ws.Scene(
        mesh=MESH,
        integrator="rk4",
        dt=DT,
        ca=0.3,
        kb=1e-2,
        seed=6,
        perturb=2e-3,
        phi0=1e-7,
        sigma=0.3,
        exclusion_rings=1,
    )
    batch, engine = Ensemble([scene], cpu_threads=1), ws.Engine(scene, cpu_threads=1)
    batch.step(15)
    engine.step(15)
    assert batch.positions().shape == (1, engine.mesh.n_nodes, 3)
    np.testing.assert_array_equal(batch.positions()[0], engine.positions())
    assert batch.strain == engine.strain and batch.steps == engine.steps


# A stiff n = 4 disc at 0.06 strain a step: stable at ca >= 0.2 (0.3 time units or less a
# step), not at ca = 0.05 (1.2). Alone, these end unbounded, blowup, steady and at the strain.
STOPPING = dict(
    kb=math.inf, integrator="rk4", dt=0.06, strain=6.0, output_every=0.18, steady_tol=1e-3, steady_window=0.9, mesh=MESH
)
STOPPING_SCENES = [
    ws.Scene(ca=1.0, **STOPPING),
    ws.Scene(ca=0.05, **STOPPING),
    ws.Scene(ca=0.2, **STOPPING),
    ws.Scene(ca=0.3, **STOPPING),
]


def alone(scene) -> tuple[str, float | None]:
    """A Simulation's stop reason and final half-length (None after a blow-up)."""
    try:
        result = ws.Simulation(scene, cpu_threads=1).run(progress=False)
    except ws.BlowUp:
        return "blowup", None
    return result.stop_reason, result.half_length


def test_each_sheet_stops_as_its_own_run_would(cpu):
    """Every stop reason, one sheet each: the ensemble checks each sheet with the run's guard
    and stop tests, so each ends as its Simulation does (a blow-up included), at that run's
    half-length, and the sheet that blows up does not stop the others."""
    result = Ensemble(STOPPING_SCENES, cpu_threads=1).run(progress=False)
    runs = [alone(sc) for sc in STOPPING_SCENES]
    assert [reason for reason, _ in runs] == ["unbounded", "blowup", "steady", "strain"]
    assert result.stop_reasons == [reason for reason, _ in runs]
    for b, (_, hl) in enumerate(runs):
        if hl is not None:
            assert result.half_length[b] == pytest.approx(hl, rel=1e-12)
    assert result.steps == math.ceil(STOPPING["strain"] / STOPPING["dt"] - 1e-9)


def test_one_sheet_ensemble_run_is_the_simulation_run(cpu):
    """Same engine, same checks: an ensemble of one sheet stops where its Simulation stops,
    with the same positions bit for bit."""
    scene = STOPPING_SCENES[2]
    run = ws.Simulation(scene, cpu_threads=1).run(progress=False)
    result = Ensemble([scene], cpu_threads=1).run(progress=False)
    assert result.stop_reasons == [run.stop_reason] == ["steady"]
    assert result.steps == run.steps and result.strain == run.strain
    np.testing.assert_array_equal(result.positions[0], run.positions)


def test_health_problems_are_per_sheet(cpu):
    """The blow-up guard of a batch names the sheet that failed and leaves the others alone."""
    engine = ws.Engine(STOPPING_SCENES[2:], cpu_threads=1)
    engine.step(2)
    assert engine.health_problems() == [None, None]
    x = engine.positions()
    x[engine.mesh.n_nodes + 3] = np.nan  # a node of sheet 1
    assert engine.health_problems(x)[0] is None and "NaN" in engine.health_problems(x)[1]
    assert engine.health_problems(x, sheets=[0]) == [None, None]
    with pytest.raises(ws.BlowUp, match="sheet 1: positions became NaN"):
        engine.check_health(x, None, 0.0)
    with pytest.raises(ValueError, match="observe_sheets"):
        engine.observe()
