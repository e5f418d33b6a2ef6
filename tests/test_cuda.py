"""CUDA paths against the reference: `pytest -m cuda` runs every test here, and
without a GPU they skip (the CPU suite never needs one).

- each CUDA Stokeslet path (plain with the far-pair shortcut, shared-memory tiles of
  every width, the split source loop at every thread count) equals the plain kernel
  without the shortcut to round-off, and that kernel equals its CPU build;
- a captured graph step equals the same step launched kernel by kernel, bit for bit,
  with and without repulsion (its hash grid is rebuilt inside the graph);
- with `deterministic = true` a whole run repeats bit for bit;
- one scene in float64 on CUDA and on the CPU agrees to 1e-10 relative in l and in
  the force dipole D after strain 1 (stiff and flexible, RK4 and dopri5);
- a batched ensemble equals its sheets run one at a time;
- the pulled node forces (one launch for every term) equal the per-term kernels, and the
  fused RK4 step equals the unfused one; each batch size gets the paths measured fastest.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

import warpsheet as ws
from kernels import flow
from kernels._types import types_for
from warpsheet.core.model import Model
from warpsheet.core.stokeslet_sum import StokesletSum
from warpsheet.study.ensemble import Ensemble


def _cuda_available() -> bool:
    wp.init()
    return wp.is_cuda_available()


pytestmark = [pytest.mark.cuda, pytest.mark.skipif(not _cuda_available(), reason="needs a CUDA device")]

UNIAXIAL = np.diag([-0.5, -0.5, 1.0])
SCALAR = {"float64": wp.float64, "float32": wp.float32}
# Round-off of an 841-term sum relative to the largest velocity.
TOL = {"float64": 1e-13, "float32": 3e-5}
AGREE = 1e-10  # CUDA against CPU, float64, after strain 1


def velocities(summer: StokesletSum, x: np.ndarray, f: np.ndarray, rates, device: str, **kwargs) -> np.ndarray:
    t = types_for(summer.scalar)
    xw = wp.array(x, dtype=t.vec3, device=device)
    fw = wp.array(f, dtype=t.vec3, device=device)
    v = wp.array(np.full(x.shape, np.nan), dtype=t.vec3, device=device)  # poisoned: every node must be written
    rate = wp.array(rates, dtype=summer.scalar, device=device)
    summer(xw, fw, v, **kwargs)
    wp.launch(
        flow.build(summer.scalar).add_background_flow,
        dim=(summer.n_sheets, summer.n_nodes),
        inputs=[xw, t.mat33(*UNIAXIAL.flatten()), rate, 0, summer.n_nodes, v],
        device=device,
    )
    return v.numpy().astype(np.float64)


@pytest.fixture(scope="module")
def batch():
    """Two sheets of the n = 20 disc (841 nodes): one stretched and wrinkled, one folded
    onto itself (near pairs between nodes far apart in the mesh), random forces."""
    rng = np.random.default_rng(11)
    mesh = ws.disc(20)
    a = mesh.vertices * [1.4, 1.0, 0.7]
    a[:, 1] = 0.2 * np.cos(2.3 * a[:, 0]) * np.sin(1.3 * a[:, 2])
    b = mesh.vertices.copy()
    right = b[:, 0] > 0
    b[right, 0] *= -1.0
    b[right, 1] += 0.4 * mesh.l_min
    xs = [a + 0.1 * mesh.l_min * rng.standard_normal(a.shape), b + 0.05 * mesh.l_min * rng.standard_normal(b.shape)]
    x = np.concatenate(xs)
    f = rng.standard_normal(x.shape)
    return mesh, x, f


def summer(mesh, precision: str, device: str, method: str, **kwargs) -> StokesletSum:
    return StokesletSum(SCALAR[precision], 2, mesh.vertices, 2.1842 / mesh.l_min, device, method=method, **kwargs)


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_plain_cuda_kernel_equals_its_cpu_build(batch, precision):
    mesh, x, f = batch
    cpu = velocities(summer(mesh, precision, "cpu", "plain"), x, f, [0.3, 0.7], "cpu", far_cut=1e30)
    gpu = velocities(summer(mesh, precision, "cuda:0", "plain"), x, f, [0.3, 0.7], "cuda:0", far_cut=1e30)
    np.testing.assert_allclose(gpu, cpu, rtol=0, atol=TOL[precision] * np.abs(cpu).max())


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize(
    "path",
    [
        "plain",
        "tiled-64",
        "tiled-128",
        "tiled-256",
        "split-16",
        "split-32",
        "split-64",
        "split-128",
        "split-256",
        "auto",
    ],
)
def test_cuda_paths_equal_the_plain_kernel_without_shortcut(batch, precision, path):
    mesh, x, f = batch
    reference = velocities(summer(mesh, precision, "cuda:0", "plain"), x, f, [0.3, 0.7], "cuda:0", far_cut=1e30)
    method, _, width = path.partition("-")
    s = summer(mesh, precision, "cuda:0", method, **({"tile": int(width)} if method == "tiled" else {}))
    if method == "split":
        s.set_split_threads(int(width))
    fast = velocities(s, x, f, [0.3, 0.7], "cuda:0")
    assert np.all(np.isfinite(fast))
    np.testing.assert_allclose(fast, reference, rtol=0, atol=TOL[precision] * np.abs(reference).max())


def test_auto_picks_split_for_small_batches_and_tiles_for_large(batch):
    mesh = batch[0]
    assert summer(mesh, "float64", "cuda:0", "auto").method == "split"
    big = StokesletSum(wp.float64, 128, mesh.vertices, 2.1842 / mesh.l_min, "cuda:0")
    assert big.method == "tiled"


def run_scene(scene: ws.Scene, strain: float = 1.0) -> ws.Simulation:
    sim = ws.Simulation(scene.replace(strain=strain, steady_tol=0.0))
    sim.run(progress=False)
    return sim


# The study's fixed RK4 steps: graphs are captured for fixed steps, and ensembles take only RK4.
FLEXIBLE = dict(ca=0.25, kb=1e-3, mesh=ws.MeshSpec(n=8), seed=3, perturb=1e-2, integrator="rk4")


@pytest.mark.parametrize("phi0", [0.0, 4e-6], ids=["no-repulsion", "repulsion"])
def test_captured_graph_step_equals_launched_step(phi0):
    """The graph replays exactly the kernels a plain step launches (the hash grid of the
    repulsion is rebuilt inside the graph, from the current positions)."""
    scene = ws.Scene(**FLEXIBLE, phi0=phi0, device="cuda", output_every=0.05, strain=0.05)
    graph_sim, plain_sim = ws.Simulation(scene), ws.Simulation(scene)
    plain_sim.use_graph = False
    for _ in range(3):
        graph_sim.step(7)
        plain_sim.step(7)
        np.testing.assert_array_equal(graph_sim.positions(), plain_sim.positions())
    assert graph_sim._graph is not None and plain_sim._graph is None


@pytest.mark.parametrize(
    "phi0, integrator",
    [(0.0, "rk4"), (4e-6, "rk4"), (4e-6, "dopri5")],
    ids=["no-repulsion", "repulsion", "repulsion-dopri5"],
)
def test_deterministic_cuda_runs_repeat_exactly(phi0, integrator):
    scene = ws.Scene(
        **{**FLEXIBLE, "integrator": integrator},
        phi0=phi0,
        device="cuda",
        strain=0.5,
        output_every=0.1,
        deterministic=True,
    )
    a = ws.Simulation(scene).run(progress=False)
    b = ws.Simulation(scene).run(progress=False)
    assert a.steps == b.steps > 0
    np.testing.assert_array_equal(a.positions, b.positions)


def observed(sim: ws.Simulation) -> tuple[float, np.ndarray]:
    obs = sim.observe()
    return obs["half_length"], obs["dipole"]


@pytest.mark.parametrize(
    "case",
    [
        dict(ca=0.25, mesh=ws.MeshSpec(n=10), integrator="rk4"),  # stiff
        dict(FLEXIBLE),
        dict(FLEXIBLE, phi0=0.0, integrator="dopri5"),
        dict(ca=0.3, kb=3e-4, mesh=ws.MeshSpec(n=12), seed=1, perturb=2e-2, perturb_inplane=1e-3, integrator="rk4"),
    ],
    ids=["stiff", "flexible", "flexible-dopri5", "flexible-n12"],
)
def test_cuda_and_cpu_agree_after_strain_one(case):
    scene = ws.Scene(**case, precision="float64")
    l_cpu, d_cpu = observed(run_scene(scene.replace(device="cpu")))
    l_gpu, d_gpu = observed(run_scene(scene.replace(device="cuda")))
    assert abs(l_gpu - l_cpu) <= AGREE * abs(l_cpu)
    np.testing.assert_allclose(d_gpu, d_cpu, rtol=0, atol=AGREE * np.abs(d_cpu).max())


def test_float32_cuda_run_tracks_the_float64_one():
    scene = ws.Scene(**FLEXIBLE, device="cuda")
    l64, d64 = observed(run_scene(scene))
    l32, d32 = observed(run_scene(scene.replace(precision="float32")))
    assert abs(l32 - l64) <= 1e-4 * l64
    np.testing.assert_allclose(d32, d64, rtol=0, atol=1e-3 * np.abs(d64).max())


def test_cuda_ensemble_equals_its_sheets_run_alone():
    scenes = [
        ws.Scene(**{**FLEXIBLE, "kb": kb, "seed": seed}, device="cuda", strain=0.5, steady_tol=0.0)
        for kb, seed in ((5e-3, 1), (1e-3, 2), (3e-4, 3))
    ]
    ens = Ensemble(scenes)
    result = ens.run(progress=False)
    for b, sc in enumerate(scenes):
        alone = ws.Simulation(sc.replace(dt=ens.dt))
        alone.run(progress=False)
        x = alone.positions()
        np.testing.assert_allclose(result.positions[b], x, rtol=0, atol=1e-12 * np.abs(x).max())


def test_cuda_fixed_order_force_sums_equal_the_atomic_scatter():
    """deterministic = true sums element and hinge forces per node in a fixed order; false
    scatters them with atomic adds. Same forces to round-off, on a wrinkled 2-sheet batch."""
    rng = np.random.default_rng(4)
    scene = ws.Scene(**FLEXIBLE, device="cuda", c=1e-2)
    mesh = ws.disc(8)
    x_np = np.concatenate([mesh.vertices + 0.05 * rng.standard_normal(mesh.vertices.shape) for _ in range(2)])
    forces = []
    for deterministic in (True, False):
        model = Model([scene.replace(deterministic=deterministic, phi0=0.0)] * 2, mesh, force_path="terms")
        assert (model.force_sum is not None) == deterministic
        x = wp.array(x_np, dtype=model.types.vec3, device="cuda")
        f = wp.zeros_like(x)
        model.forces(x, f)
        forces.append(f.numpy())
    assert np.abs(forces[0]).max() > 0
    np.testing.assert_allclose(forces[0], forces[1], rtol=0, atol=1e-13 * np.abs(forces[1]).max())


def test_cuda_all_pairs_repulsion_equals_the_hash_grid_search():
    """Small sheets on CUDA try all node pairs instead of rebuilding the hash grid: the same
    forces, on the disc folded onto itself (many non-neighbour pairs within sigma)."""
    from test_repulsion import PHI0, SIGMA, folded

    mesh = ws.disc(6)
    model = Model(
        [ws.Scene(kb=1e-3, phi0=PHI0, sigma=SIGMA, device="cuda", mesh=ws.MeshSpec(n=6))], mesh, force_path="terms"
    )
    repulsion = model.term("repulsion")
    assert repulsion.all_pairs and repulsion.grid is None
    x = wp.array(folded(mesh, np.random.default_rng(2)), dtype=model.types.vec3, device="cuda")
    f_all, f_grid = wp.zeros_like(x), wp.zeros_like(x)
    model.force_sum.values.zero_()
    repulsion.write_slots(x, *model.force_sum.slots_of("repulsion"))
    model.force_sum.sum_into(f_all)  # the other terms' slots hold zeros
    grid = wp.HashGrid(32, 32, 32, device="cuda", dtype=model.scalar)
    grid.build(x, SIGMA, groups=repulsion.groups)
    wp.launch(
        repulsion.kernels.forces,
        dim=(1, model.n_nodes),
        inputs=[grid.id, x, repulsion.params, model.n_nodes, f_grid],
        device="cuda",
    )
    assert np.count_nonzero(np.abs(f_grid.numpy()).sum(axis=1)) >= 20
    np.testing.assert_allclose(f_all.numpy(), f_grid.numpy(), rtol=0, atol=1e-13 * np.abs(f_grid.numpy()).max())


@pytest.mark.parametrize("law", ["lj", "wca"])
@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_cuda_pulled_node_forces_equal_the_term_kernels(precision, law):
    """The CUDA default (one launch, a block of lanes per node) against one kernel per term with
    atomic adds, on two sheets of the folded disc with bending and repulsion (either law)."""
    from test_repulsion import PHI0, SIGMA, folded

    mesh = ws.disc(6)
    scene = ws.Scene(
        kb=1e-3,
        phi0=PHI0,
        sigma=SIGMA,
        c=1e-2,
        device="cuda",
        precision=precision,
        mesh=ws.MeshSpec(n=6),
        deterministic=False,
        repulsion=law,
    )
    pulled = Model([scene, scene.replace(kb=3e-4)], mesh)
    terms = Model([scene, scene.replace(kb=3e-4)], mesh, force_path="terms")
    assert pulled.force_path == "pull" and terms.force_sum is not None  # the repulsion's parts only
    rng = np.random.default_rng(3)
    x_np = np.concatenate([folded(mesh, rng) for _ in range(2)])
    out = []
    for model in (pulled, terms):
        x = wp.array(x_np, dtype=model.types.vec3, device="cuda")
        f = wp.array(np.full(x_np.shape, np.nan), dtype=model.types.vec3, device="cuda")
        model.forces(x, f)
        out.append(f.numpy().astype(np.float64))
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=TOL[precision] * np.abs(out[1]).max())


@pytest.mark.parametrize("phi0", [0.0, 4e-6], ids=["no-repulsion", "repulsion"])
def test_cuda_fused_rk4_equals_the_unfused_step(phi0):
    """The CUDA default RK4 (fused stages, pulled forces) against one kernel per term and per
    stage update, over 30 steps from the same perturbed start."""
    from warpsheet.core.integrators import RK4

    scene = ws.Scene(**FLEXIBLE, phi0=phi0, device="cuda")
    mesh = ws.disc(8)
    x0 = ws.Simulation(scene).positions()
    out = []
    for fused_stages, force_path in ((None, "auto"), (False, "terms")):
        model = Model([scene], mesh, force_path=force_path)
        rk4 = RK4(model, 1e-3, fused_stages=fused_stages)
        assert (rk4.fused is not None) == (fused_stages is None)
        x = wp.array(x0, dtype=model.types.vec3, device="cuda")
        for _ in range(30):
            rk4.step(x)
        out.append(x.numpy())
    assert np.abs(out[1] - x0).max() > 1e-4
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=1e-13 * np.abs(out[1]).max())


def test_cuda_batches_take_the_paths_measured_fastest():
    """One sheet and 4 x 841 pull their forces and fuse the stages (split Stokeslet); 16 x 841
    keep per-term force kernels but fuse the stages; 128 x 841 take the tiles, unfused."""
    from warpsheet.core.integrators import RK4

    mesh = ws.disc(20)
    scene = ws.Scene(**{**FLEXIBLE, "mesh": ws.MeshSpec(n=20)}, device="cuda")
    for sheets, force_path, method in (
        (1, "pull", "split"),
        (4, "pull", "split"),
        (16, "terms", "split"),
        (128, "terms", "tiled"),
    ):
        model = Model([scene] * sheets, mesh)
        assert (model.force_path, model.stokeslet_sum.method) == (force_path, method), sheets
        assert (RK4(model, 1e-3).fused is not None) == (method == "split")


@pytest.mark.parametrize("precision", [wp.float64, wp.float32])
def test_cuda_recentre_equals_the_numpy_centroid(precision):
    """`Recentre` on CUDA (one block per sheet, `fused.recentre`) moves each sheet of a batch
    to its NumPy centroid, for a node count that is no multiple of the block."""
    from test_integrators import recentre_matches_numpy

    recentre = recentre_matches_numpy("cuda:0", precision, n_nodes=845)
    assert len(recentre.kernels) == 1  # one launch on CUDA
