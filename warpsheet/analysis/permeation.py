"""Permeation error: how well the discrete sheet keeps fluid from crossing it.

Nodes move with the fluid, but between nodes the sheet moves with the linear
interpolation of the nodal velocities while the fluid there moves with the
Stokeslet sum. At each triangle centre c,

    w = n . (v_interp(c) - v_stokeslet(c)),   v_interp(c) = mean of the 3 nodal velocities,

n the triangle's unit normal and v_stokeslet(c) the background flow plus the
regularized Stokeslet sum at c. The mean |w| is the discretisation error of the
no-penetration condition (the background flow is linear, so it cancels exactly).

    warpsheet permeation RUN.h5 [--strain S] [--trend 8,12,16,20,28]

`--trend` carries the saved shape over to reference discs of other sizes n (its
displacement field interpolated smoothly over the reference disc, so every n
discretises the same surface) and reports mean |w| against n with the fitted
power law. A carried shape is not a state the engine would reach on that disc:
its nodal forces carry mesh-scale noise (measured: mean |w| then does not fall
with n). `--relax S` first advances each carried shape by S strain with the
engine, which removes that noise; the trend is then measured on comparable
physical states.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import warp as wp
from tqdm import tqdm

from warpsheet.core import mesh as meshes
from warpsheet.core.mesh_transfer import carry_shape
from warpsheet.core.model import Model
from warpsheet.core.scene import MeshSpec, Scene, SceneError
from warpsheet.core.velocity import stokeslet_velocity
from warpsheet.io.safeopen import hdf5_output, save_figure
from warpsheet.runner import Simulation

TREND_SIZES = (8, 12, 16, 20, 28)


@dataclasses.dataclass
class Permeation:
    w: np.ndarray  # (M,) normal velocity mismatch at triangle centres (time units)
    areas: np.ndarray  # (M,) current triangle areas
    rate: float

    @property
    def mean_abs(self) -> float:
        return float(np.mean(np.abs(self.w)))

    @property
    def area_weighted(self) -> float:
        return float(np.sum(np.abs(self.w) * self.areas) / np.sum(self.areas))


def permeation(
    scene: Scene, mesh, positions: np.ndarray, forces: np.ndarray | None = None, device: str = "cpu"
) -> Permeation:
    """w = n . (v_interp - v_stokeslet) at every triangle centre of the state `positions`."""

    x = np.asarray(positions, dtype=np.float64)
    # One model serves both the forces (when not given) and the nodal velocities.
    model = Model([scene.replace(precision="float64", device=device)], mesh, device)
    xw = wp.array(x, dtype=model.types.vec3, device=model.device)
    if forces is None:
        fw = wp.zeros_like(xw)
        model.forces(xw, fw)
        f = fw.numpy().astype(np.float64)
    else:
        f = np.asarray(forces, dtype=np.float64)
        fw = wp.array(f, dtype=model.types.vec3, device=model.device)
    vw = wp.zeros_like(xw)
    model.node_velocity(xw, fw, vw)  # what the nodes do in the simulation (stiff sheets: in-plane)
    v_nodes = vw.numpy().astype(np.float64)
    t = mesh.triangles
    centres = x[t].mean(axis=1)
    v_interp = v_nodes[t].mean(axis=1)
    v_fluid = stokeslet_velocity(x, f, scene.kappa_for(mesh), targets=centres, device=device)
    v_fluid += scene.ca * centres @ scene.velocity_gradient.T
    normal = np.cross(x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]])
    double_area = np.linalg.norm(normal, axis=1)
    normal /= double_area[:, None]
    w = np.einsum("ij,ij->i", normal, v_interp - v_fluid)
    return Permeation(w, 0.5 * double_area, scene.ca)


def relax(scene: Scene, mesh, positions: np.ndarray, strain: float, device: str = "cpu") -> np.ndarray:
    """Advance a state by `strain` with the engine (no perturbation): a carried shape's
    mesh-scale force noise relaxes within a small fraction of a strain unit."""
    run_scene = scene.replace(
        initial="rest", perturb=0.0, perturb_inplane=0.0, strain=max(strain, 1e-9), steady_tol=0.0, device=device
    )
    sim = Simulation(run_scene, cpu_threads=1, mesh=mesh, positions=positions - positions.mean(axis=0))
    sim.advance_to(strain)
    return sim.positions()


def trend(
    state, sizes=TREND_SIZES, device: str = "cpu", relax_strain: float = 0.0, progress: bool = False
) -> list[dict]:
    """Mean |w| of the saved state carried to discs of its mesh family with n in `sizes`
    (then advanced by `relax_strain` on each disc, if > 0)."""
    if state.scene.mesh.n is None:
        raise SceneError("--trend: needs a run on the reference disc (mesh.n), not a mesh file")
    rows = []
    for n in tqdm(sizes, unit="mesh", disable=not progress, desc="permeation trend"):
        spec = state.scene.mesh
        scene = state.scene.replace(mesh=MeshSpec(n=int(n), family=spec.family, angle=spec.angle, seed=spec.seed))
        mesh = meshes.from_spec(scene.mesh)
        x = carry_shape(state.mesh.vertices, state.positions, mesh.vertices)
        if state.scene.stiff:
            x[:, 1] = 0.0
        if relax_strain > 0:
            x = relax(scene, mesh, x, relax_strain, device)
        p = permeation(scene, mesh, x, device=device)
        rows.append(
            dict(
                n=int(n),
                nodes=mesh.n_nodes,
                mean_abs=p.mean_abs,
                area_weighted=p.area_weighted,
                max_abs=float(np.abs(p.w).max()),
                rate=p.rate,
                relax_strain=relax_strain,
            )
        )
    return rows


def fitted_order(rows: list[dict]) -> float:
    """Slope of log(mean |w|) against log(n) (negative when the error falls with n)."""
    n = np.array([r["n"] for r in rows], dtype=float)
    e = np.array([r["mean_abs"] for r in rows])
    ok = e > 0
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(n[ok]), np.log(e[ok]), 1)[0])


def write_trend(rows: list[dict], state, prefix, device: str = "cpu") -> tuple[Path, Path]:
    import matplotlib  # optional and slow to load: only for pictures

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # optional and slow to load: only for pictures

    prefix = Path(prefix)
    h5_path, png_path = prefix.with_suffix(".h5"), prefix.with_suffix(".png")
    with hdf5_output(h5_path, "permeation file") as f:
        for key in rows[0]:
            f[key] = np.array([r[key] for r in rows])
        f.attrs.update(
            run_file=str(state.path.resolve()),
            strain=state.strain,
            scene=state.scene.to_toml(),
            device=device,
            order=fitted_order(rows),
            units="mean |w| in a * rate / rate (divided by ca)",
        )
    n = [r["n"] for r in rows]
    fig, ax = plt.subplots(figsize=(4.6, 3.4), dpi=150)
    ax.loglog(n, [r["mean_abs"] / r["rate"] for r in rows], "o-", label="mean |w|")
    ax.loglog(n, [r["area_weighted"] / r["rate"] for r in rows], "s--", ms=4, label="area-weighted")
    ax.set_xlabel("mesh n (reference disc)")
    ax.set_ylabel("permeation |n.(v_interp - v_S)| / (rate a)")
    ax.set_xticks(n, [str(k) for k in n])
    ax.legend(fontsize=7)
    relaxed = rows[0].get("relax_strain", 0.0)
    ax.set_title(
        f"{state.path.name} @ strain {state.strain:.3g} (run mesh n={state.scene.mesh.n})"
        f"{f', relaxed {relaxed:g} strain' if relaxed else ''}; slope "
        f"{fitted_order(rows):.2f}; {device}",
        fontsize=7,
    )
    fig.tight_layout()
    save_figure(fig, png_path)
    plt.close(fig)
    return h5_path, png_path
