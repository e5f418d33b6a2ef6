"""`warpsheet info`: a human-readable description of a run file, with the shape of its last frame."""

from __future__ import annotations

import numpy as np

from warpsheet.analysis.classify import classify
from warpsheet.analysis.viscosity import RIGID_DISC_IN_PLANE, intrinsic_viscosity
from warpsheet.core.scene import Scene, SceneError
from warpsheet.io.runfile import open_run


def summary(path) -> str:
    """Human-readable description of a run file (for `warpsheet info`)."""
    with open_run(path) as f:
        a = dict(f.attrs)
        strain = f["observables/strain"][:]
        hl = f["observables/half_length"][:]
        eig = f["observables/dipole_eigenvalues"][:]
        dipole = f["observables/dipole"][-1] if f["observables/dipole"].shape[0] else None
        n = f["mesh/reference"].shape[0]
        m = f["mesh/triangles"].shape[0]
        frames = f["trajectory/positions"].shape[0]
        last = f["trajectory/positions"][-1] if frames else None
        lines = [
            f"run file: {path}",
            f"status: {a.get('status', '?')}, stop reason: {a.get('stop_reason', '?')}, steps: {a.get('steps', '?')}, "
            f"wall time: {float(a.get('wall_time', float('nan'))):.2f} s",
            f"mesh: {n} nodes, {m} triangles; device {a.get('device')}, {a.get('precision')}; "
            f"warpsheet {a.get('warpsheet_version')}, warp {a.get('warp_version')}",
            f"frames: {frames}, strain {strain[0] if len(strain) else 0:.4g} to {strain[-1] if len(strain) else 0:.4g}",
        ]
        if len(hl):
            lines.append(f"final half-length l = {hl[-1]:.6g}; dipole eigenvalues = {np.array2string(eig[-1], precision=5)}")
        if dipole is not None:
            lines.append(viscosity_line(dipole, str(a["scene"])))
        if last is not None:
            lines.append(shape_line(last, f["mesh/triangles"][:], str(a["scene"])))
        if "blowup_cause" in a:
            lines.append(f"blew up at strain {a['blowup_strain']:.4g}: {a['blowup_cause']}")
        if "checkpoint" in f:
            c = f["checkpoint"].attrs
            resume = "; continue with: warpsheet run --resume " + str(path) if a.get("status") in ("running", "interrupted") else ""
            lines.append(f"checkpoint: step {c['step']}, strain {c['strain']:.4g}, {c['frames']} frames{resume}")
        lines.append("active terms: " + "; ".join(a.get("active_terms", [])))
        lines.extend(f"left out: {s}" for s in a.get("left_out", []) if s)
        lines.append("scene:")
        lines.extend("  " + s for s in str(a["scene"]).strip().splitlines())
    return "\n".join(lines)


def shape_line(positions, triangles, scene) -> str:
    """The classifier's name for a frame's shape, with the features behind it (`scene`: a Scene
    or its TOML text; see warpsheet/analysis/classify.py)."""
    try:
        if not isinstance(scene, Scene):
            scene = Scene.from_dict(Scene.parse_toml_text(scene))
        axis = scene.stretching_axis
        name, feat = classify(positions, axis=axis, triangles=triangles)
    except (ValueError, SceneError) as exc:
        return f"shape of the last frame: not classified ({exc})"
    return (f"shape of the last frame: {name} (central cut: {_count(len(feat['lobes']), 'curvature lobe')}, turning "
            f"{feat['total_turning']:.2f} rad, mirror symmetry {feat['mirror_symmetry']:.2f}, "
            f"fold depth {fold_depth(feat['profile']):.3f} a, deviation from flat {feat['deviation']:.3f})")


def viscosity_line(dipole, scene) -> str:
    """The sheet's intrinsic viscosity in its flow, per n a^3 (warpsheet/analysis/viscosity.py)."""
    if not np.all(np.isfinite(dipole)):
        return "intrinsic viscosity: not defined (non-finite dipole)"
    if not isinstance(scene, Scene):
        scene = Scene.from_dict(Scene.parse_toml_text(scene))
    value = float(intrinsic_viscosity(dipole, scene.velocity_gradient, scene.ca))
    what = "extensional viscosity" if isinstance(scene.flow, str) and scene.flow == "uniaxial" else "viscosity in the scene's flow"
    return (f"intrinsic {what} [eta] = {value:.5g} per n a^3 (eta_eff = eta (1 + [eta] n a^3); "
            f"a rigid disc in the stretching plane: 28/9 = {RIGID_DISC_IN_PLANE:.4f})")


def fold_depth(profile: np.ndarray) -> float:
    """Largest distance of the central cut from the chord joining its ends (units of a)."""
    p = np.asarray(profile, dtype=np.float64)
    chord = p[-1] - p[0]
    length = float(np.linalg.norm(chord))
    if length == 0.0:
        return 0.0
    d = p - p[0]
    return float(np.abs(chord[0] * d[:, 1] - chord[1] * d[:, 0]).max()) / length


def _count(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")
