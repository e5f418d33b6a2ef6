"""USD movies of sheets (usd-core, plain pxr), written during a run or from a run file.

One `UsdGeom.Mesh` per sheet under /World. The topology is written once (not
time-sampled); points, vertex normals and the extent are time-sampled at each
saved frame. Time codes are proportional to strain (one time code per
`strain_per_code` strain, the run's `output_every` by default), so the movie
plays at a steady rate in strain whatever the frame spacing. The stage has
timeCodesPerSecond, start/end time codes, upAxis = Y (the sheet's rest normal,
so the default camera looks down the stretching axis z at the cross-section)
and metersPerUnit (1 unit = the disc radius a). The scene's parameters are in
the prim's customData under "warpsheet". The format follows the extension:
.usda, .usdc, .usd (crate) or .usdz (a package made by UsdUtils at the end).

Optional per-vertex displayColor from a field:
    displacement  signed distance from the sheet's best-fit plane
    energy        strain energy density W (per reference area), triangle values averaged to nodes
    speed         |dX/dstrain| between saved frames (frame 0 takes frame 1's value)
The raw field is also stored, time-sampled, as primvars:warpsheet_<field>; the
colours use one range for the whole movie (symmetric for displacement, up to the
99th percentile), fixed when the movie is finished.

    writer = UsdWriter("run.usdc", mesh.triangles, scene=scene, reference=mesh.vertices)
    Simulation(scene).run(observers=[writer])
    export_usd("run.h5", "run.usdz", every=2, color="displacement")
"""

from __future__ import annotations

import importlib
import math
import shutil
import tempfile
import time
import weakref
from pathlib import Path

import numpy as np
from tqdm import tqdm

from warpsheet.core.interrupts import interrupts_held
from warpsheet.core.observables import deformation_gradients
from warpsheet.core.scene import Scene, SceneError
from warpsheet.io.runfile import RunFileError, check_writable, open_run, read_scene
from warpsheet.io.safeopen import publish

FORMATS = (".usda", ".usdc", ".usd", ".usdz")
COLOR_FIELDS = ("displacement", "energy", "speed")


def _load_pxr() -> None:
    """Import usd-core's modules with SIGINT and SIGTERM held back until they are loaded.

    usd-core loads in seconds, so it is imported only for USD output. A stop that lands
    inside USD's C++ module loader is printed by USD as a traceback and leaves pxr half
    loaded; held back, it is raised again right after the import, where warpsheet handles it."""
    with interrupts_held():
        _import_pxr()


def _import_pxr() -> None:
    for name in ("Gf", "Sdf", "Usd", "UsdGeom", "UsdUtils", "Vt"):
        importlib.import_module(f"pxr.{name}")


class UsdWriter:
    """Observer for `Simulation.run(observers=[...])` that writes a time-sampled USD mesh.

    Positions may hold several sheets back to back ((B*N,3) with N = reference nodes);
    each gets its own mesh prim /World/sheet_b.
    """

    def __init__(
        self,
        path,
        triangles,
        scene: Scene | None = None,
        reference=None,
        color: str | None = None,
        strain_per_code: float | None = None,
        codes_per_second: float = 24.0,
        meters_per_unit: float = 1.0,
        overwrite: bool = False,
        save_interval_s: float = 10.0,
    ):
        _load_pxr()
        from pxr import Sdf, Usd, UsdGeom

        self.path = Path(path)
        check_usd_path(self.path, overwrite)
        if color is not None and color not in COLOR_FIELDS:
            raise SceneError(f"USD colour field {color!r}: must be one of {', '.join(COLOR_FIELDS)}")
        if color == "energy" and reference is None:
            raise SceneError("USD colour field 'energy' needs the reference mesh")
        self.triangles = np.asarray(triangles, dtype=np.int32)
        self.reference = None if reference is None else np.asarray(reference, dtype=np.float64)
        self.scene = scene
        self.color = color
        self.strain_per_code = float(
            strain_per_code if strain_per_code is not None else (scene.output_every if scene is not None else 0.1)
        )
        if not self.strain_per_code > 0:
            raise SceneError(f"USD strain per time code {self.strain_per_code!r}: must be > 0")
        if not codes_per_second > 0:
            raise SceneError(f"USD time codes per second {codes_per_second!r}: must be > 0")
        self.n_nodes = int(self.triangles.max()) + 1 if self.reference is None else len(self.reference)
        self.save_interval_s = save_interval_s

        # USD saves by name and follows a link there, so the layer lives in a private directory
        # (0700, random name) and each save is published to `path` as every output is (io/safeopen.py).
        # A .usdz is a package of that layer, made at the end.
        self._tmpdir = tempfile.mkdtemp(prefix="warpsheet-usd-")
        self._cleanup = weakref.finalize(self, shutil.rmtree, self._tmpdir, True)
        self.layer_path = Path(self._tmpdir) / (
            self.path.stem + (".usdc" if self.path.suffix == ".usdz" else self.path.suffix)
        )
        self.stage = Usd.Stage.CreateNew(str(self.layer_path))
        stage = self.stage
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))
        stage.SetTimeCodesPerSecond(float(codes_per_second))
        stage.SetFramesPerSecond(float(codes_per_second))
        world = UsdGeom.Xform.Define(stage, "/World")
        stage.SetDefaultPrim(world.GetPrim())
        self._sdf = Sdf
        self._usd_geom = UsdGeom
        self.meshes: list = []
        self.codes: list[float] = []
        self.strains: list[float] = []
        self._fields: list[np.ndarray] = []
        self._previous: tuple[float, np.ndarray] | None = None
        self._last_save = time.perf_counter()
        self._closed = False

    # -- observer interface ---------------------------------------------------

    def append(self, obs: dict) -> None:
        """Write one frame: obs['strain'] and obs['positions'] ((N,3) or (B*N,3))."""
        x = np.asarray(obs["positions"], dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3 or len(x) % self.n_nodes:
            raise ValueError(f"positions of shape {x.shape} do not fit a mesh of {self.n_nodes} nodes")
        sheets = x.reshape(-1, self.n_nodes, 3)
        if not self.meshes:
            self._define_meshes(len(sheets))
        elif len(sheets) != len(self.meshes):
            raise ValueError(f"frame has {len(sheets)} sheets, the movie {len(self.meshes)}")
        strain = float(obs["strain"])
        # Rounded so that regular frames land on whole time codes despite float strain sums.
        code = round(strain / self.strain_per_code, 6)
        if self.codes and code <= self.codes[-1]:
            raise ValueError(f"frame at strain {strain} is not after the previous one ({self.strains[-1]})")
        for mesh, pts in zip(self.meshes, sheets):
            mesh.GetPointsAttr().Set(_vec3f_array(pts), code)
            mesh.GetNormalsAttr().Set(_vec3f_array(vertex_normals(pts, self.triangles)), code)
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            mesh.GetExtentAttr().Set(_vec3f_array(np.stack([lo, hi])), code)
        if self.color is not None:
            field = self._field(strain, sheets)
            self._fields.append(field)
            for mesh, values in zip(self.meshes, field):
                self._field_primvar(mesh).Set(_float_array(values), code)
            if len(self._fields) == 2 and self.color == "speed":
                # Frame 0 has no earlier frame: give it frame 1's speed.
                self._fields[0] = self._fields[1]
                for mesh, values in zip(self.meshes, self._fields[0]):
                    self._field_primvar(mesh).Set(_float_array(values), self.codes[0])
        self.codes.append(code)
        self.strains.append(strain)
        self._previous = (strain, sheets)
        self._update_range()
        if time.perf_counter() - self._last_save > self.save_interval_s:
            self._save()
            self._last_save = time.perf_counter()

    def finish(self, stop_reason: str = "strain", steps: int = 0, wall_time: float = 0.0, blowup=None) -> None:
        """Write the colours (one range for the whole movie), the run's end state, and save."""
        if self._closed:
            return
        self._closed = True
        if not self.meshes:
            self._define_meshes(1)
        if self.color is not None and self._fields:
            self._write_colors()
        for mesh in self.meshes:
            prim = mesh.GetPrim()
            prim.SetCustomDataByKey("warpsheet:stop_reason", str(stop_reason))
            prim.SetCustomDataByKey("warpsheet:steps", int(steps))
            prim.SetCustomDataByKey("warpsheet:wall_time", float(wall_time))
            if blowup is not None:
                prim.SetCustomDataByKey("warpsheet:blowup", str(blowup))
        self._update_range()
        if self.path.suffix == ".usdz":
            self.stage.GetRootLayer().Save()
            _load_pxr()
            from pxr import UsdUtils

            package = Path(self._tmpdir) / self.path.name
            if not UsdUtils.CreateNewUsdzPackage(str(self.layer_path), str(package)):
                raise RuntimeError(f"UsdUtils could not package {self.path}")
            self._publish(package)
        else:
            self._save()
        self.stage = None
        self._cleanup()

    def _save(self) -> None:
        """Save the layer and publish it (a .usdz only at the end: a package is made once)."""
        self.stage.GetRootLayer().Save()
        if self.path.suffix != ".usdz":
            self._publish(self.layer_path)

    def _publish(self, source: Path) -> None:
        publish(source, self.path, "USD output")

    # -- internals ------------------------------------------------------------

    def _define_meshes(self, count: int) -> None:
        UsdGeom = self._usd_geom
        for b in range(count):
            mesh = UsdGeom.Mesh.Define(self.stage, f"/World/sheet_{b}")
            mesh.GetFaceVertexCountsAttr().Set([3] * len(self.triangles))
            mesh.GetFaceVertexIndicesAttr().Set(self.triangles.reshape(-1).tolist())
            mesh.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
            mesh.GetDoubleSidedAttr().Set(True)
            mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
            prim = mesh.GetPrim()
            prim.SetCustomDataByKey("warpsheet:sheet", b)
            prim.SetCustomDataByKey("warpsheet:strain_per_time_code", self.strain_per_code)
            prim.SetCustomDataByKey("warpsheet:length_unit", "disc radius a")
            if self.scene is not None:
                for key, value in scene_custom_data(self.scene, b).items():
                    prim.SetCustomDataByKey(f"warpsheet:scene:{key}", value)
            if self.color is not None:
                prim.SetCustomDataByKey("warpsheet:color_field", self.color)
            self.meshes.append(mesh)

    def _field_primvar(self, mesh):
        api = self._usd_geom.PrimvarsAPI(mesh.GetPrim())
        name = f"warpsheet_{self.color}"
        pv = api.GetPrimvar(name)
        if not pv:
            pv = api.CreatePrimvar(name, self._sdf.ValueTypeNames.FloatArray, self._usd_geom.Tokens.vertex)
        return pv

    def _field(self, strain: float, sheets: np.ndarray) -> np.ndarray:
        if self.color == "displacement":
            return np.stack([out_of_plane_displacement(p) for p in sheets])
        if self.color == "energy":
            c = 0.0 if self.scene is None else self.scene.c
            return np.stack([node_energy_density(p, self.reference, self.triangles, c) for p in sheets])
        if self._previous is None:
            return np.zeros(sheets.shape[:2])
        s0, x0 = self._previous
        return np.linalg.norm(sheets - x0, axis=2) / (strain - s0)

    def _write_colors(self) -> None:
        import matplotlib  # optional and slow to load: only for pictures

        _load_pxr()
        from pxr import Gf

        values = np.stack(self._fields)  # (T, B, N)
        if self.color == "displacement":
            scale = float(np.percentile(np.abs(values), 99)) or 1.0
            lo, hi, cmap = -scale, scale, matplotlib.colormaps["coolwarm"]
        else:
            lo, hi = float(values.min()), float(np.percentile(values, 99))
            hi = hi if hi > lo else lo + 1.0
            cmap = matplotlib.colormaps["viridis"]
        for b, mesh in enumerate(self.meshes):
            pv = mesh.CreateDisplayColorPrimvar(self._usd_geom.Tokens.vertex)
            for code, frame in zip(self.codes, values):
                rgb = cmap(np.clip((frame[b] - lo) / (hi - lo), 0.0, 1.0))[:, :3]
                pv.Set(_vec3f_array(rgb), code)
            mesh.GetPrim().SetCustomDataByKey("warpsheet:color_range", Gf.Vec2d(lo, hi))

    def _update_range(self) -> None:
        if self.codes:
            self.stage.SetStartTimeCode(self.codes[0])
            self.stage.SetEndTimeCode(self.codes[-1])


def export_usd(
    run,
    out,
    every: int = 1,
    color: str | None = None,
    codes_per_second: float = 24.0,
    meters_per_unit: float = 1.0,
    overwrite: bool = False,
    progress: bool = False,
) -> Path:
    """Write every `every`-th frame of run file `run` (and its last frame) to the USD file `out`."""
    if not isinstance(every, int) or isinstance(every, bool) or every < 1:
        raise SceneError(f"--every {every!r}: must be an integer >= 1")
    scene = read_scene(run)
    with open_run(run) as f:
        strains = f["trajectory/strain"][:]
        if len(strains) == 0:
            raise RunFileError(f"run file '{run}': has no frames")
        picks = list(range(0, len(strains), every))
        if picks[-1] != len(strains) - 1:
            picks.append(len(strains) - 1)
        writer = UsdWriter(
            out,
            f["mesh/triangles"][:],
            scene=scene,
            reference=f["mesh/reference"][:],
            color=color,
            strain_per_code=scene.output_every * every,
            codes_per_second=codes_per_second,
            meters_per_unit=meters_per_unit,
            overwrite=overwrite,
            save_interval_s=math.inf,
        )
        positions = f["trajectory/positions"]
        for k in tqdm(picks, desc="USD frames", disable=not progress, leave=False):
            writer.append({"strain": float(strains[k]), "positions": positions[k]})
        a = f.attrs
        writer.finish(str(a.get("stop_reason", "unknown")), int(a.get("steps", 0)), float(a.get("wall_time", 0.0)))
    return Path(out)


def check_usd_path(path: Path, overwrite: bool) -> None:
    """A known USD extension, and a place we may write (see io.check_writable)."""
    if path.suffix not in FORMATS:
        raise SceneError(f"USD output '{path}': the extension must be one of {', '.join(FORMATS)}")
    check_writable(path, overwrite)


def scene_custom_data(scene: Scene, sheet: int = 0) -> dict:
    """Scene parameters as USD-friendly scalars (flow and mesh as text, inf as a float)."""
    out = {}
    for key, value in scene.to_dict().items():
        if key == "mesh":
            out["mesh"] = ", ".join(f"{k} = {v}" for k, v in value.items())
        elif isinstance(value, bool):
            out[key] = value
        elif isinstance(value, (int, float)):
            out[key] = float(value) if isinstance(value, float) else int(value)
        else:
            out[key] = str(value)
    out["toml"] = scene.to_toml()
    return out


def vertex_normals(x: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, oriented with the triangles' winding."""
    t = triangles
    face = np.cross(x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]])
    normals = np.zeros_like(x)
    for k in range(3):
        np.add.at(normals, t[:, k], face)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(length > 0, length, 1.0)


def out_of_plane_displacement(x: np.ndarray) -> np.ndarray:
    """Signed distance of each node from the sheet's least-squares plane."""
    centred = x - x.mean(axis=0)
    normal = np.linalg.svd(centred, full_matrices=False)[2][2]
    normal = normal * (np.sign(normal[np.argmax(np.abs(normal))]) or 1.0)
    return centred @ normal


def node_energy_density(x: np.ndarray, reference: np.ndarray, triangles: np.ndarray, c: float) -> np.ndarray:
    """Yeoh strain energy density W = (I1-3)/2 + c (I1-3)^3 per triangle, reference-area averaged to nodes."""
    t = triangles
    F, area0 = deformation_gradients(reference, t, x)  # the reference sheet lies in the x-z plane
    C = np.swapaxes(F, 1, 2) @ F
    i1 = np.trace(C, axis1=1, axis2=2) + 1.0 / np.linalg.det(C)
    w = 0.5 * (i1 - 3.0) + c * (i1 - 3.0) ** 3
    num = np.zeros(len(x))
    den = np.zeros(len(x))
    for k in range(3):
        np.add.at(num, t[:, k], w * area0)
        np.add.at(den, t[:, k], area0)
    return num / np.where(den > 0, den, 1.0)


def _vec3f_array(a: np.ndarray):
    _load_pxr()
    from pxr import Vt

    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, dtype=np.float32))


def _float_array(a: np.ndarray):
    _load_pxr()
    from pxr import Vt

    return Vt.FloatArray.FromNumpy(np.ascontiguousarray(a, dtype=np.float32))
