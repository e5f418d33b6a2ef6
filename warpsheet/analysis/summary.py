"""`warpsheet info`: a human-readable description of a run file, with the shape of its last frame."""

from __future__ import annotations

import h5py
import numpy as np

from warpsheet.analysis.classify import classify
from warpsheet.analysis.viscosity import RIGID_DISC_IN_PLANE, intrinsic_viscosity
from warpsheet.core.scene import Scene, SceneError
from warpsheet.io.runfile import STEPS, open_run, reading
from warpsheet.io.safety import load_json


def summary(path) -> str:
    """Human-readable description of a run file (for `warpsheet info`). The datasets were checked
    by `open_run`; attributes are shown as found, a damaged one as `?` (never a traceback)."""
    with open_run(path) as f, reading(path):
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
            f"status: {_text(a, 'status')}, stop reason: {_text(a, 'stop_reason')}, steps: {_text(a, 'steps')}, "
            f"wall time: {_number(a, 'wall_time', '.2f')} s",
            f"mesh: {n} nodes, {m} triangles; {_text(a, 'precision')}",
            *mesh_lines(a),
            *provenance_lines(a),
            f"frames: {frames}, strain {strain[0] if len(strain) else 0:.4g} to {strain[-1] if len(strain) else 0:.4g}",
        ]
        if len(hl):
            lines.append(
                f"final half-length l = {hl[-1]:.6g}; dipole eigenvalues = {np.array2string(eig[-1], precision=5)}"
            )
        if dipole is not None:
            lines.append(viscosity_line(dipole, str(a["scene"])))
        if last is not None:
            lines.append(shape_line(last, f["mesh/triangles"][:], str(a["scene"])))
        if "blowup_cause" in a:
            lines.append(f"blew up at strain {_number(a, 'blowup_strain', '.4g')}: {_text(a, 'blowup_cause')}")
        if _text(a, "status") == "finished":  # its checkpoint is an older state, never resumed
            lines.append("checkpoint: none to resume (the run has finished)")
        elif isinstance(f.get("checkpoint"), h5py.Group):
            c = dict(f["checkpoint"].attrs)
            resume = (
                "; continue with: warpsheet run --resume " + str(path)
                if _text(a, "status") in ("running", "interrupted")
                else ""
            )
            lines.append(
                f"checkpoint: step {_text(c, 'step')}, strain {_number(c, 'strain', '.4g')}, "
                f"{_text(c, 'frames')} frames{resume}"
            )
        lines.append("active terms: " + "; ".join(_texts(a, "active_terms")))
        lines.extend(f"left out: {s}" for s in _texts(a, "left_out") if s)
        lines.append("scene:")
        lines.extend("  " + s for s in str(a["scene"]).strip().splitlines())
    return "\n".join(lines)


def mesh_lines(a: dict) -> list[str]:
    """The mesh's name, quality and placement (files from before these attributes show none)."""
    lines = []
    try:
        q = load_json(str(_plain(a["mesh_quality"]))) if "mesh_quality" in a else {}
    except ValueError:
        q = {}
    label = _text(a, "mesh_label") if "mesh_label" in a else ""
    if isinstance(q, dict) and q:

        def num(key, fmt):
            value = q.get(key)
            return format(value, fmt) if isinstance(value, (int, float)) else "?"

        lines.append(
            f"  {label + ': ' if label else ''}angles {num('min_angle', '.1f')} to {num('max_angle', '.1f')} deg, "
            f"edges {num('edge_ratio', '.2f')}:1, l_min {num('l_min', '.4g')}, spacing {num('spacing', '.4g')}"
        )
    if "mesh_rotation" in a:
        rot = np.asarray(a["mesh_rotation"], dtype=np.float64)
        shift = np.asarray(a.get("mesh_translation", np.zeros(3)), dtype=np.float64)
        if rot.shape == (3, 3) and np.all(np.isfinite(rot)):
            if np.allclose(rot, np.eye(3), atol=0):
                how = "translation only"
            else:
                turn = np.degrees(np.arctan2(rot[2, 0], rot[0, 0])) if np.allclose(rot[1], [0, 1, 0]) else None
                how = (
                    f"turned {turn:.6g} deg in its plane"
                    if turn is not None
                    else "rotation " + np.array2string(rot, precision=6, separator=", ").replace("\n", "")
                )
            lines.append(f"  placed: {how}; translation {np.array2string(shift, precision=6, separator=', ')}")
    return lines


def provenance_lines(a: dict) -> list[str]:
    """Where the run came from (warpsheet/io/provenance.py); fields a file lacks are left out
    or shown as `?` (files from before provenance have only the versions and the device)."""
    git = f" (git {_text(a, 'git_commit')})" if "git_commit" in a else ""
    python = f", Python {_text(a, 'python_version')}" if "python_version" in a else ""
    model = f" ({_text(a, 'device_name')})" if "device_name" in a else ""
    lines = [
        f"software: warpsheet {_text(a, 'warpsheet_version')}{git}, warp {_text(a, 'warp_version')}{python}; "
        f"device {_text(a, 'device')}{model}"
    ]
    if "started_utc" in a or "command_line" in a:
        lines.append(f"started: {_text(a, 'started_utc')} (UTC) by: {_text(a, 'command_line')}")
    for k, r in enumerate(_resumes(a), 1):
        git = f" (git {r['git_commit']})" if r.get("git_commit") else ""
        lines.append(
            f"resume {k}: {r.get('started_utc', '?')} (UTC) by: {r.get('command_line', '?')}; warpsheet "
            f"{r.get('warpsheet_version', '?')}{git}, warp {r.get('warp_version', '?')}; device {r.get('device_name', '?')}"
        )
    return lines


def _resumes(a: dict) -> list[dict]:
    try:
        value = load_json(str(_plain(a["resumes"]))) if "resumes" in a else []
    except ValueError:
        return []
    return [r for r in value if isinstance(r, dict)] if isinstance(value, list) else []


CSV_COLUMNS = ("frame", "strain", "half_length", "dipole_eigenvalue_1", "dipole_eigenvalue_2", "dipole_eigenvalue_3")
CSV_STEP_COLUMNS = ("steps", "mean_step")


def observables_csv(path, stream, energies: bool = True) -> None:
    """The run's observables per saved frame as CSV on `stream` (`warpsheet info RUN.h5 --csv`):
    frame, strain, half_length (l / a), the three dipole eigenvalues (ascending, G a^3); in
    files that count steps, the step count and the mean strain step since the frame before
    (empty for the first frame); with `energies`, the energy of each active term
    (energy_elastic, energy_bending, energy_repulsion; G a^2), recomputed from the frame's
    positions (analysis/frames.py). Numbers are written in full (they read back exactly)."""
    import csv

    with open_run(path) as f, reading(path):
        strain = f["observables/strain"][:]
        hl = f["observables/half_length"][:]
        eig = f["observables/dipole_eigenvalues"][:]
        steps = f[STEPS][:] if STEPS in f else None
        positions = f["trajectory/positions"][:] if energies else None
    terms = None
    if energies and len(strain):
        from warpsheet.analysis.frames import FrameTerms  # loads Warp: only for this table

        terms = FrameTerms(path)
    writer = csv.writer(stream, lineterminator="\n")
    writer.writerow(
        CSV_COLUMNS
        + (CSV_STEP_COLUMNS if steps is not None else ())
        + (tuple(f"energy_{t}" for t in terms.terms) if terms is not None else ())
    )
    for k in range(len(strain)):
        row = [k, repr(float(strain[k])), repr(float(hl[k])), *(repr(float(e)) for e in eig[k])]
        if steps is not None:
            counted = steps[k] >= 0
            taken = int(steps[k] - steps[k - 1]) if k > 0 and counted and steps[k - 1] >= 0 else 0
            mean = repr(float((strain[k] - strain[k - 1]) / taken)) if taken > 0 else ""
            row += [int(steps[k]) if counted else "", mean]
        if terms is not None:
            e = terms.energies(positions[k])
            row += [repr(e[t]) for t in terms.terms]
        writer.writerow(row)


def _plain(value):
    if isinstance(value, bytes):
        return value.decode(errors="replace")
    return value.item() if isinstance(value, np.generic) else value


def _text(attrs: dict, key: str) -> str:
    return str(_plain(attrs[key])) if key in attrs else "?"


def _number(attrs: dict, key: str, spec: str) -> str:
    value = _plain(attrs.get(key))
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return format(float(value), spec)
    return "?"


def _texts(attrs: dict, key: str) -> list[str]:
    value = attrs.get(key, [])
    if isinstance(value, (str, bytes)) or np.ndim(value) == 0:
        return [str(_plain(value))]
    return [str(_plain(v)) for v in np.ravel(value)]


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
    return (
        f"shape of the last frame: {name} (central cut: {_count(len(feat['lobes']), 'curvature lobe')}, turning "
        f"{feat['total_turning']:.2f} rad, mirror symmetry {feat['mirror_symmetry']:.2f}, "
        f"fold depth {fold_depth(feat['profile']):.3f} a, deviation from flat {feat['deviation']:.3f})"
    )


def viscosity_line(dipole, scene) -> str:
    """The sheet's intrinsic viscosity in its flow, per n a^3 (warpsheet/analysis/viscosity.py)."""
    if not np.all(np.isfinite(dipole)):
        return "intrinsic viscosity: not defined (non-finite dipole)"
    if not isinstance(scene, Scene):
        scene = Scene.from_dict(Scene.parse_toml_text(scene))
    value = float(intrinsic_viscosity(dipole, scene.velocity_gradient, scene.ca))
    what = (
        "extensional viscosity"
        if isinstance(scene.flow, str) and scene.flow == "uniaxial"
        else "viscosity in the scene's flow"
    )
    return (
        f"intrinsic {what} [eta] = {value:.5g} per n a^3 (eta_eff = eta (1 + [eta] n a^3); "
        f"a rigid disc in the stretching plane: 28/9 = {RIGID_DISC_IN_PLANE:.4f})"
    )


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
