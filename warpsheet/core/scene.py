"""A scene: every input of a run, as validated data.

Scenes load from TOML (`Scene.from_toml`), from dicts, or are built directly.
Every field is checked; a bad value raises `SceneError` naming the field, the
value and what is allowed. `Scene.to_toml()` writes a file that loads back to
the same scene, and that text is what run files store.
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
import textwrap
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from warpsheet.core.inputs import NotReadable, read_regular

FLOWS = {
    "uniaxial": np.diag([-0.5, -0.5, 1.0]),
    "planar": np.diag([0.0, -1.0, 1.0]),
    "biaxial": np.diag([0.5, -1.0, 0.5]),
    # Simple shear in the sheet's plane: v_x = rate * z.
    "shear": np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
}
PRECISIONS = ("float64", "float32")
# Largest |entry| of a flow tensor and largest ca: beyond them velocities overflow long before a step
# is resolved (ca = 1e3 is already 1e4 times the critical Ca of a neo-Hookean disc).
MAX_RATE = 1e3
# Strain-valued fields (strain, output_every, steady_window) share the bound of `strain`.
MAX_STRAIN = 1e6
INTEGRATORS = ("rk4", "dopri5", "bs32")


class SceneError(ValueError):
    """A scene field with a value that is not allowed; the message names it."""


MESH_FAMILIES = ("diamond", "hex", "delaunay")
KAPPA_RULES = ("l_min", "spacing")
REPULSION_LAWS = ("lj", "wca")  # the laws of kernels/repulsion.py (core/terms.REPULSION_LAWS)


# -- each field's documentation, as data ---------------------------------------
# Every field of Scene and MeshSpec carries metadata {"doc", "unit", "range"}: the class
# docstrings (help(ws.Scene)) and docs/scene-reference.md are made from it, and
# tests/core/test_scene_reference.py checks each stated range against the validation below.


@dataclasses.dataclass(frozen=True)
class Bounds:
    """A numeric range: lo to hi, each end open or closed; `integer` for whole numbers,
    `also` for non-numeric values allowed besides (dt's "auto")."""

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    also: tuple = ()

    def __str__(self) -> str:
        def num(v):
            return "2^63" if v == 2**63 else _toml_value(float(v))

        text = f"{'(' if self.lo_open else '['}{num(self.lo)}, {num(self.hi)}{')' if self.hi_open else ']'}"
        if self.integer:
            text = f"integer in {text}"
        return " or ".join([*(f'"{v}"' for v in self.also), text])


@dataclasses.dataclass(frozen=True)
class OneOf:
    """One of a fixed list of values."""

    values: tuple

    def __str__(self) -> str:
        return " | ".join(_toml_value(v) for v in self.values)


@dataclasses.dataclass(frozen=True)
class Described:
    """A range said in words, with values it accepts (`valid`) and refuses (`invalid`),
    which the tests try."""

    text: str
    valid: tuple = ()
    invalid: tuple = ()

    def __str__(self) -> str:
        return self.text


def _field(default, doc: str, unit: str, range_, *, factory=None):
    """A dataclass field with its documentation: meaning, unit ("1": dimensionless) and range."""
    metadata = {"doc": doc, "unit": unit, "range": range_}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def _toml_value(value) -> str:
    """A default as a scene file writes it."""
    if value is None:
        return "(none)"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float) and math.isinf(value):
        return "inf"
    if isinstance(value, float):  # 4e-6 and 1e6 as people write them, not 4e-06 and 1e+06
        return re.sub(r"e\+?(-?)0*(\d)", r"e\1\2", f"{value:g}")
    return str(value)


def field_docs(cls) -> list[dict]:
    """Name, meaning, unit, default (as TOML) and range of each field of Scene or MeshSpec,
    in their order; the mesh table's fields follow as mesh.n, mesh.file, ..."""
    rows = []
    for f in dataclasses.fields(cls):
        table = f.default_factory is not dataclasses.MISSING  # the [mesh] table, whose rows follow
        rows.append(
            {
                "name": f.name,
                "doc": f.metadata["doc"],
                "unit": f.metadata["unit"],
                "default": "[mesh] table" if table else _toml_value(f.default),
                "range": str(f.metadata["range"]),
            }
        )
    return rows


def _fields_docstring(cls, intro: str) -> str:
    """A class docstring: `intro`, then every field with its meaning, unit, default and range."""
    lines = [intro.strip(), "", "Fields, in order (unit 1: dimensionless):", ""]
    for row in field_docs(cls):
        lines.append(f"    {row['name']} = {row['default']}    unit: {row['unit']}; range: {row['range']}")
        lines.append(textwrap.fill(row["doc"], 88, initial_indent=" " * 8, subsequent_indent=" " * 8))
    return "\n".join(lines) + "\n"


@dataclasses.dataclass(frozen=True)
class MeshSpec:
    # The docstring (help(ws.MeshSpec)) is made from the fields' metadata below the class.

    n: int | None = _field(
        20,
        "resolution of a built-in disc: 4n nodes on the rim; the diamond disc has 2n^2 + 2n + 1 "
        "nodes (n = 20: 841), the other families about as many; none when `file` is given",
        "1",
        Bounds(1, 400, integer=True),
    )
    file: str | None = _field(
        None,
        "a flat triangulated sheet that trimesh reads (OBJ, PLY, STL, ...), in units of a, "
        "instead of a built-in disc; relative to the scene file",
        "path",
        Described("a path to a mesh file", valid=("sheet.obj",), invalid=("",)),
    )
    family: str = _field(
        "diamond",
        "the built-in disc: diamond (the study's disc), hex (equilateral lattice, "
        "isotropic at leading order) or delaunay (unstructured, from `seed`)",
        "1",
        OneOf(MESH_FAMILIES),
    )
    angle: float = _field(
        0.0,
        "in-plane rotation of the disc or file about its centroid, from x towards z",
        "degrees",
        Bounds(-360.0, 360.0),
    )
    seed: int = _field(
        0,
        "random interior nodes of the delaunay family (the others ignore it)",
        "1",
        Bounds(0, 2**63, hi_open=True, integer=True),
    )

    def __post_init__(self):
        if self.file is not None:
            if not isinstance(self.file, str) or not self.file:
                _fail("mesh.file", self.file, "a path to a mesh file that trimesh reads")
            object.__setattr__(self, "n", None)
        elif not _is_int(self.n) or not 1 <= self.n <= 400:
            _fail("mesh.n", self.n, "an integer from 1 to 400 (n = 20 gives 841 nodes)")
        if self.family not in MESH_FAMILIES:
            _fail("mesh.family", self.family, " or ".join(MESH_FAMILIES))
        _check_number("mesh.angle", self.angle, lo=-360.0, hi=360.0, allowed="an angle in degrees from -360 to 360")
        if not _is_int(self.seed) or not 0 <= self.seed < 2**63:
            _fail("mesh.seed", self.seed, "an integer >= 0")
        if self.file is not None and (self.family != "diamond" or self.seed != 0):
            raise SceneError("mesh: family and seed describe a built-in disc; a mesh file takes only angle")

    def estimated_nodes(self) -> int | None:
        return None if self.n is None else 2 * self.n * self.n + 2 * self.n + 1

    def estimated_l_min(self) -> float | None:
        """Shortest edge of a built-in disc, from below: 1/n for the diamond disc (its edges
        along the axes; tests/test_bad_input.py checks), 0.25/n for the other families."""
        if self.n is None:
            return None
        return 1.0 / self.n if self.family == "diamond" else 0.25 / self.n

    def to_dict(self) -> dict:
        """The table as written to TOML: defaults left out, so that old scenes read the same."""
        d = {"n": self.n} if self.file is None else {"file": self.file}
        for key, default in (("family", "diamond"), ("angle", 0.0), ("seed", 0)):
            if getattr(self, key) != default:
                d[key] = getattr(self, key)
        return d


@dataclasses.dataclass(frozen=True)
class Scene:
    # The docstring (help(ws.Scene)) is made from the fields' metadata below the class.

    ca: float = _field(
        0.2,
        "capillary number Ca = eta rate a / G, which in these units is the strain rate",
        "1",
        Bounds(0.0, MAX_RATE, lo_open=True),
    )
    kb: float = _field(
        math.inf,
        "bending parameter K_B / (a^2 G); inf is a stiff sheet, kept exactly in its plane (no bending, no repulsion)",
        "1",
        Bounds(0.0, math.inf, lo_open=True),
    )
    c: float = _field(
        0.0, "Yeoh strain hardening: W = G/2 (I1 - 3) + c G (I1 - 3)^3; 0 is neo-Hookean", "1", Bounds(0.0, 1.0)
    )
    flow: Any = _field(
        "uniaxial",
        "background flow v = ca E x: a named E (uniaxial stretches along z; shear is "
        "v_x = ca z) or a 3x3 velocity gradient E",
        "1",
        Described(
            f"{OneOf(tuple(FLOWS))}, or a traceless, non-zero 3x3 tensor with entries of at most "
            f"{MAX_RATE:g} in magnitude",
            valid=("planar", ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))),
            invalid=(
                "extension",
                ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
                ((0.0, 0.0), (0.0, 0.0)),
                ((0.0,) * 3,) * 3,
            ),
        ),
    )
    phi0: float = _field(
        4e-6,
        "Lennard-Jones strength, E = 4 phi0 ((sigma/r)^12 - (sigma/r)^6) for r < sigma; 0 turns repulsion off",
        "G a^2",
        Bounds(0.0, 1e-2),
    )
    sigma: float = _field(
        0.06, "Lennard-Jones range, where the truncated potential is cut off", "a", Bounds(0.0, 0.5, lo_open=True)
    )
    exclusion_rings: int = _field(
        3, "node pairs at most this many mesh edges apart do not repel", "mesh rings", Bounds(0, 10, integer=True)
    )
    repulsion: str = _field(
        "lj",
        "the repulsion law: lj (the truncated Lennard-Jones of phi0 and sigma) or wca "
        "(E = phi0 ((sigma/r)^6 - 1)^2 for r < sigma: force and energy reach 0 at sigma)",
        "1",
        OneOf(REPULSION_LAWS),
    )
    kappa_lmin: float = _field(
        2.1842,
        "Stokeslet regularisation: kappa times the length that `kappa_rule` names",
        "1",
        Bounds(0.0, 100.0, lo_open=True),
    )
    kappa_rule: str = _field(
        "l_min",
        "the length kappa is set against: l_min (the shortest reference edge, the study's "
        "rule) or spacing (from the node count); fixed for the run",
        "1",
        OneOf(KAPPA_RULES),
    )
    dt: Any = _field(
        "auto",
        "strain per step; auto = min(dt_factor ca l_min, dt_max, dt_bending_factor "
        "ca l_min^3 / kb); for the adaptive integrators the first step",
        "strain",
        Bounds(0.0, 1.0, lo_open=True, also=("auto",)),
    )
    dt_factor: float = _field(
        0.1,
        "the auto step's elastic limit, dt <= dt_factor ca l_min (l_min in a)",
        "1",
        Bounds(0.0, 10.0, lo_open=True),
    )
    dt_max: float = _field(5e-4, "the auto step's cap", "strain", Bounds(0.0, 1.0, lo_open=True))
    # Bending limit of the auto rule: dt <= dt_bending_factor * ca * l_min^3 / kb (strain).
    # Linear RK4 stability is 0.22 l_min^3 / kb in time units (docs/accuracy.md); 0.1 halves it.
    dt_bending_factor: float = _field(
        0.1,
        "the auto step's bending limit, dt <= dt_bending_factor ca l_min^3 / kb (flexible "
        "sheets; linear RK4 is stable to 0.22)",
        "1",
        Bounds(0.0, 10.0, lo_open=True),
    )
    strain: float = _field(
        10.0, "total strain to run (time t times rate)", "strain", Bounds(0.0, MAX_STRAIN, lo_open=True)
    )
    # dopri5 at rtol 1e-5: errors of 1e-8 or less in l, and several times cheaper than RK4
    # (docs/accuracy.md); "rk4" is the study's rule: fixed steps of dt (auto: step_size).
    integrator: str = _field(
        "dopri5",
        "dopri5 (Dormand-Prince 5(4)) or bs32 (Bogacki-Shampine 3(2)), both adaptive and "
        "error-controlled; or rk4, the study's rule: classical RK4 at the fixed step dt",
        "1",
        OneOf(INTEGRATORS),
    )
    rtol: float = _field(
        1e-5,
        "adaptive integrators: relative tolerance, per node and step, of atol + rtol |x| "
        "(floored at 100 machine epsilons)",
        "1",
        Bounds(0.0, 0.1, lo_open=True),
    )
    atol: float = _field(1e-8, "adaptive integrators: absolute tolerance of atol + rtol |x|", "a", Bounds(0.0, 0.1))
    initial: str = _field(
        "rest",
        "initial state: rest (the flat disc), RUN.h5 (its last frame), RUN.h5@STRAIN, or "
        "mode:STABILITY.h5#K (mode K of `warpsheet stability` added to its steady state, largest "
        "displacement `perturb`; flexible sheets)",
        "1",
        Described(
            '"rest", "RUN.h5", "RUN.h5@STRAIN" or "mode:STABILITY.h5#K"',
            valid=("rest", "run.h5", "run.h5@2.5"),
            invalid=("start", "run.h5@x", "run.txt"),
        ),
    )
    perturb: float = _field(
        1e-3,
        "standard deviation of the random out-of-plane displacement added to the initial "
        "state (flexible sheets); with a mode initial state, the mode's largest displacement",
        "a",
        Bounds(0.0, 1.0),
    )
    perturb_inplane: float = _field(
        0.0,
        "standard deviation of a random in-plane displacement (tests symmetric states against asymmetric disturbances)",
        "a",
        Bounds(0.0, 1.0),
    )
    seed: int = _field(
        0,
        "random seed of the perturbations (drawn once, at the start)",
        "1",
        Bounds(0, 2**63, hi_open=True, integer=True),
    )
    output_every: float = _field(0.1, "strain between saved frames", "strain", Bounds(0.0, MAX_STRAIN, lo_open=True))
    checkpoint_every: int = _field(
        10000,
        "steps between checkpoints in the run file; 0 = off",
        "steps",
        Bounds(0, 2**63, hi_open=True, integer=True),
    )
    checkpoint_seconds: float = _field(120.0, "wall-clock time between checkpoints; 0 = off", "s", Bounds(0.0, 1e9))
    steady_tol: float = _field(
        1e-4,
        "steady test: stop when l, the thickness and the dipole eigenvalues change by less "
        "than this (relative) over `steady_window`; 0 = off",
        "1",
        Bounds(0.0, 1.0),
    )
    steady_window: float = _field(
        1.0, "strain window of the steady test", "strain", Bounds(0.0, MAX_STRAIN, lo_open=True)
    )
    max_half_length: float = _field(
        10.0, "stop as unbounded when the half-length l passes this", "a", Bounds(1.0, 1e6, lo_open=True)
    )
    precision: str = _field("float64", "floating-point precision of every array and kernel", "1", OneOf(PRECISIONS))
    deterministic: bool = _field(
        True,
        "CUDA: reduce element, hinge and repulsion forces in a fixed order, so runs repeat "
        "exactly (false: atomic adds); no effect on the CPU, nor on CUDA sheets of up to 4096 nodes "
        "(their one-launch forces are fixed-order anyway)",
        "1",
        OneOf((True, False)),
    )
    device: str = _field(
        "cpu",
        "the Warp device that runs every stage",
        "1",
        Described('"cpu", "cuda" or "cuda:N"', valid=("cpu", "cuda", "cuda:1"), invalid=("gpu", "cuda:x", "")),
    )
    mesh: MeshSpec = _field(
        None,
        "the sheet: a built-in disc or a mesh file (the mesh.* rows)",
        "table",
        Described("a [mesh] table with n or file", valid=({"n": 8},), invalid=(3, {"m": 8})),
        factory=MeshSpec,
    )

    def __post_init__(self):
        _check_number(
            "ca", self.ca, lo=0.0, hi=MAX_RATE, lo_open=True, allowed=f"a finite number > 0 and <= {MAX_RATE:g}"
        )
        if isinstance(self.kb, bool) or not isinstance(self.kb, (int, float)) or math.isnan(self.kb) or self.kb <= 0:
            _fail("kb", self.kb, "a number > 0, or inf for a stiff sheet")
        _check_normal("kb", self.kb)
        _check_number("c", self.c, lo=0.0, hi=1.0, allowed="a number from 0 to 1")
        object.__setattr__(self, "flow", _check_flow(self.flow))
        _check_number("phi0", self.phi0, lo=0.0, hi=1e-2, allowed="a number from 0 to 1e-2")
        _check_number("sigma", self.sigma, lo=0.0, hi=0.5, lo_open=True, allowed="a number in (0, 0.5]")
        if not _is_int(self.exclusion_rings) or not 0 <= self.exclusion_rings <= 10:
            _fail("exclusion_rings", self.exclusion_rings, "an integer from 0 to 10")
        if self.repulsion not in REPULSION_LAWS:
            _fail("repulsion", self.repulsion, " or ".join(REPULSION_LAWS))
        _check_number("kappa_lmin", self.kappa_lmin, lo=0.0, hi=100.0, lo_open=True, allowed="a number in (0, 100]")
        if self.kappa_rule not in KAPPA_RULES:
            _fail("kappa_rule", self.kappa_rule, " or ".join(KAPPA_RULES))
        if self.dt != "auto":
            _check_number("dt", self.dt, lo=0.0, hi=1.0, lo_open=True, allowed='"auto" or a strain step in (0, 1]')
        _check_number("dt_factor", self.dt_factor, lo=0.0, hi=10.0, lo_open=True, allowed="a number in (0, 10]")
        _check_number("dt_max", self.dt_max, lo=0.0, hi=1.0, lo_open=True, allowed="a number in (0, 1]")
        _check_number(
            "dt_bending_factor", self.dt_bending_factor, lo=0.0, hi=10.0, lo_open=True, allowed="a number in (0, 10]"
        )
        _check_number("strain", self.strain, lo=0.0, hi=MAX_STRAIN, lo_open=True, allowed="a number in (0, 1e6]")
        if self.integrator not in INTEGRATORS:
            _fail("integrator", self.integrator, " or ".join(INTEGRATORS))
        _check_number("rtol", self.rtol, lo=0.0, hi=0.1, lo_open=True, allowed="a relative tolerance in (0, 0.1]")
        _check_number("atol", self.atol, lo=0.0, hi=0.1, allowed="an absolute tolerance in [0, 0.1]")
        if not isinstance(self.initial, str) or not (
            self.initial == "rest" or _initial_file(self.initial) or _initial_mode(self.initial)
        ):
            _fail("initial", self.initial, '"rest", "RUN.h5", "RUN.h5@STRAIN" or "mode:STABILITY.h5#K"')
        if _initial_mode(self.initial) and self.stiff:
            _fail(
                "initial", self.initial, "a run file or rest for a stiff sheet (an out-of-plane mode needs finite kb)"
            )
        _check_number("perturb", self.perturb, lo=0.0, hi=1.0, allowed="a number from 0 to 1")
        _check_number("perturb_inplane", self.perturb_inplane, lo=0.0, hi=1.0, allowed="a number from 0 to 1")
        if not _is_int(self.seed) or not 0 <= self.seed < 2**63:
            _fail("seed", self.seed, "an integer >= 0")
        _check_number(
            "output_every",
            self.output_every,
            lo=0.0,
            hi=MAX_STRAIN,
            lo_open=True,
            allowed="a strain interval in (0, 1e6]",
        )
        if not _is_int(self.checkpoint_every) or not 0 <= self.checkpoint_every < 2**63:
            _fail("checkpoint_every", self.checkpoint_every, "a number of steps >= 0 (0 = off)")
        _check_number(
            "checkpoint_seconds",
            self.checkpoint_seconds,
            lo=0.0,
            hi=1e9,
            allowed="a number of seconds from 0 (off) to 1e9",
        )
        _check_number("steady_tol", self.steady_tol, lo=0.0, hi=1.0, allowed="a number from 0 (off) to 1")
        _check_number(
            "steady_window",
            self.steady_window,
            lo=0.0,
            hi=MAX_STRAIN,
            lo_open=True,
            allowed="a strain window in (0, 1e6]",
        )
        _check_number(
            "max_half_length", self.max_half_length, lo=1.0, hi=1e6, lo_open=True, allowed="a length in (1, 1e6]"
        )
        if not isinstance(self.deterministic, bool):
            _fail("deterministic", self.deterministic, "true or false")
        if self.precision not in PRECISIONS:
            _fail("precision", self.precision, " or ".join(PRECISIONS))
        if not isinstance(self.device, str) or not re.fullmatch(r"cpu|cuda(:\d+)?", self.device):
            _fail("device", self.device, '"cpu", "cuda" or "cuda:N"')
        if isinstance(self.mesh, dict):
            object.__setattr__(self, "mesh", _mesh_from_dict(self.mesh))
        elif not isinstance(self.mesh, MeshSpec):
            _fail("mesh", self.mesh, "a table with n or file")

    # -- derived quantities -------------------------------------------------

    @property
    def stiff(self) -> bool:
        """A stiff sheet (kb = inf) stays exactly in its plane."""
        return math.isinf(self.kb)

    @property
    def velocity_gradient(self) -> np.ndarray:
        return np.array(FLOWS[self.flow] if isinstance(self.flow, str) else self.flow, dtype=np.float64)

    @property
    def stretching_axis(self) -> np.ndarray:
        """Unit eigenvector of the largest strain-rate eigenvalue (z for the extensional flows)."""
        sym = 0.5 * (self.velocity_gradient + self.velocity_gradient.T)
        w, v = np.linalg.eigh(sym)
        # eigh sorts ascending; the last column breaks ties (biaxial: x and z) towards z.
        axis = v[:, -1]
        return axis * np.sign(axis[np.argmax(np.abs(axis))])

    def step_size(self, l_min: float) -> float:
        """Strain per RK4 step: explicit dt, else the smallest of the elastic scale
        dt_factor * ca * l_min, the cap dt_max and, for flexible sheets, the bending
        scale dt_bending_factor * ca * l_min^3 / kb (time scales times ca = strain)."""
        if self.dt != "auto":
            return float(self.dt)
        dt = min(self.dt_factor * self.ca * l_min, self.dt_max)
        if not self.stiff:
            dt = min(dt, self.dt_bending_factor * self.ca * l_min**3 / self.kb)
        return dt

    def kappa(self, length: float) -> float:
        """The Stokeslet regularisation kappa for the length of `kappa_rule`."""
        return self.kappa_lmin / length

    def kappa_for(self, mesh) -> float:
        """kappa on `mesh` (a SheetMesh), by `kappa_rule`."""
        return self.kappa(mesh.regularisation_length(self.kappa_rule))

    def initial_source(self) -> tuple[Path, float | None] | None:
        """(run file, strain or None for the last frame) of a file initial state; None for rest."""
        return _initial_file(self.initial)

    def initial_mode(self) -> tuple[Path, int] | None:
        """(stability file, mode index) of a mode-seeded initial state (`mode:FILE.h5#K`); else None."""
        return _initial_mode(self.initial)

    # -- (de)serialisation --------------------------------------------------

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["mesh"] = self.mesh.to_dict()
        if isinstance(d["flow"], np.ndarray):
            d["flow"] = d["flow"].tolist()
        return d

    def to_toml(self) -> str:
        import tomli_w  # only when a scene is written

        d = self.to_dict()
        lines = []
        for key, value in d.items():
            if key == "mesh" or (key == "repulsion" and value == "lj"):  # old scenes read the same
                continue
            if isinstance(value, float) and math.isinf(value):
                lines.append(f"{key} = inf")
            else:
                lines.append(tomli_w.dumps({key: value}).strip())
        lines.append("")
        lines.append(tomli_w.dumps({"mesh": d["mesh"]}).strip())
        return "\n".join(lines) + "\n"

    @classmethod
    def from_dict(cls, data: dict) -> Scene:
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - fields)
        if unknown:
            raise SceneError(f"scene: unknown key {unknown[0]!r}; allowed keys are {', '.join(sorted(fields))}")
        return cls(**data)

    @classmethod
    def from_toml(cls, path: str | Path, overrides: list[str] | None = None) -> Scene:
        """A scene file with `--set` overrides. Relative paths (`mesh.file`, the file of `initial`)
        in the file are relative to the file; in overrides, to the working directory."""
        path = Path(path)
        data = cls.parse_toml_text(read_text(path, "scene file"), source=str(path))
        data = resolve_paths(data, path.parent)
        return cls.from_dict(resolve_paths(apply_overrides(data, overrides or []), Path.cwd()))

    @staticmethod
    def parse_toml_text(text: str, source: str = "scene") -> dict:
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise SceneError(f"scene file '{source}': TOML syntax error: {exc}") from None
        except RecursionError:
            raise SceneError(f"scene file '{source}': TOML nested too deeply to read") from None

    def replace(self, **changes) -> Scene:
        return dataclasses.replace(self, **changes)


# Text files (scenes, sweeps) are read whole; a real one is a few KiB.
MAX_TEXT_BYTES = 4 * 2**20


def read_text(path: Path, what: str) -> str:
    """The UTF-8 text of a scene or sweep file (TOML is UTF-8 by definition); a missing,
    unreadable, oversized or non-UTF-8 file is a SceneError naming the file and the byte."""
    try:
        data = read_regular(path, MAX_TEXT_BYTES)  # a FIFO or /dev/zero is refused before any read
    except NotReadable as exc:
        raise SceneError(
            f"{what} '{path}': {exc} (a scene or sweep file is a regular file of at most {MAX_TEXT_BYTES // 2**20} MiB)"
        ) from None
    except FileNotFoundError:
        raise SceneError(f"{what} '{path}': no such file") from None
    except IsADirectoryError:
        raise SceneError(f"{what} '{path}': is a directory, not a file") from None
    except OSError as exc:
        raise SceneError(f"{what} '{path}': cannot be read ({exc.strerror})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise SceneError(
            f"{what} '{path}': not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line}); "
            "TOML files must be UTF-8 (re-save it as UTF-8)"
        ) from None
    return text.removeprefix("\ufeff")  # a byte-order mark some editors write


def resolve_paths(data: dict, root: Path) -> dict:
    """Scene data with a relative `mesh.file` and the file of a relative `initial` made
    absolute against `root`: one rule for runs and sweeps (docs/reports/faults.md, "Relative paths")."""
    data = dict(data)
    initial = data.get("initial")
    if isinstance(initial, str) and initial != "rest":
        data["initial"] = resolve_initial(initial, root)
    mesh = data.get("mesh")
    if (
        isinstance(mesh, dict)
        and isinstance(mesh.get("file"), str)
        and mesh["file"]
        and not Path(mesh["file"]).is_absolute()
    ):
        data["mesh"] = {**mesh, "file": str((root / mesh["file"]).resolve())}
    return data


def resolve_initial(initial: str, root: Path) -> str:
    """Make the run-file part of an `initial` value (RUN.h5, RUN.h5@S, mode:RUN.h5#k) absolute."""
    m = re.fullmatch(r"((?:[a-z]+:)?)(.+?\.h5)(.*)", initial)
    if not m or Path(m.group(2)).is_absolute():
        return initial
    return f"{m.group(1)}{(root / m.group(2)).resolve()}{m.group(3)}"


OVERRIDE_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)?")


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply `key=value` strings (values in TOML syntax, bare words as strings; `mesh.n=8`)."""
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    for item in overrides:
        if any(ord(ch) < 32 or ord(ch) == 127 for ch in item):
            # A newline would let one --set smuggle a second key past its own parse.
            raise SceneError(f"--set {item!r}: contains a control character (newline, tab, ...)")
        if "=" not in item:
            raise SceneError(f"--set {item!r}: expected key=value")
        key, raw = (s.strip() for s in item.split("=", 1))
        if not OVERRIDE_KEY.fullmatch(key):
            raise SceneError(f"--set {item!r}: {key!r} is not a field name (e.g. ca, mesh.n)")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except (tomllib.TOMLDecodeError, RecursionError):
            value = raw
        if "." in key:
            table, sub = key.split(".", 1)
            if table != "mesh":
                raise SceneError(f"--set {key}: only the mesh table has sub-keys (mesh.n, mesh.file, mesh.family, ...)")
            mesh = dict(data.get("mesh", {}))
            if sub in ("n", "file"):
                mesh.pop("n", None)
                mesh.pop("file", None)
            mesh[sub] = value
            data["mesh"] = mesh
        else:
            data[key] = value
    return data


def _mesh_from_dict(d: dict) -> MeshSpec:
    allowed = ("angle", "family", "file", "n", "seed")
    unknown = sorted(set(d) - set(allowed))
    if unknown:
        raise SceneError(f"mesh: unknown key {unknown[0]!r}; allowed keys are {', '.join(allowed)}")
    if "n" in d and "file" in d:
        raise SceneError("mesh: give either n (a built-in disc) or file, not both")
    extra = {k: d[k] for k in ("family", "angle", "seed") if k in d}
    if "file" in d:
        return MeshSpec(n=None, file=d["file"], **extra)
    return MeshSpec(n=d.get("n", 20), **extra)


def _check_flow(flow):
    if isinstance(flow, str):
        if flow not in FLOWS:
            _fail("flow", flow, f"one of {', '.join(FLOWS)} or a 3x3 velocity-gradient tensor")
        return flow
    try:
        grad = np.array(flow, dtype=np.float64)
    except (TypeError, ValueError):
        grad = None
    if grad is None or grad.shape != (3, 3) or not np.all(np.isfinite(grad)):
        _fail("flow", flow, f"one of {', '.join(FLOWS)} or a 3x3 velocity-gradient tensor")
    size = float(np.abs(grad).max())
    if size == 0:
        _fail("flow", flow, "a non-zero tensor")
    if size > MAX_RATE:
        _fail("flow", flow, f"a tensor with entries of at most {MAX_RATE:g} in magnitude (ca sets the rate)")
    if np.any((grad != 0) & (np.abs(grad) < sys.float_info.min)):
        _fail("flow", flow, "a tensor without subnormal entries (below 2.2e-308)")
    # Relative to the tensor's size: a tiny gradient is no more incompressible than a large one.
    if abs(float(np.trace(grad / size))) > 1e-12:
        _fail("flow", flow, "a traceless tensor (the fluid is incompressible)")
    return tuple(tuple(float(v) for v in row) for row in grad)


def _initial_file(value: str):
    m = re.fullmatch(r"(.+\.h5)(?:@([-+0-9.eE]+))?", value)
    if not m:
        return None
    try:
        strain = None if m.group(2) is None else float(m.group(2))
    except ValueError:
        return None
    if strain is not None and not math.isfinite(strain):
        return None
    return Path(m.group(1)), strain


def _initial_mode(value: str):
    m = re.fullmatch(r"mode:(.+\.h5)#(\d+)", value) if isinstance(value, str) else None
    return None if m is None else (Path(m.group(1)), int(m.group(2)))


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _check_number(name, value, lo=None, hi=None, lo_open=False, allowed=""):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        _fail(name, value, allowed)
    try:
        v = float(value)
    except OverflowError:  # an integer beyond any float
        _fail(name, value, allowed)
    if not math.isfinite(v) or (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and v > hi):
        _fail(name, value, allowed)
    _check_normal(name, v)


def _check_normal(name, value) -> None:
    """Refuse subnormal numbers (0 < |v| < 2.2e-308): they lose precision and every operation
    on them runs on the CPU's slow path; no field means anything at that scale."""
    v = float(value)
    if v != 0.0 and abs(v) < sys.float_info.min:
        raise SceneError(
            f"scene.{name} = {value!r}: a subnormal number (below {sys.float_info.min:.3g}); use 0 or a normal number"
        )


def _fail(name, value, allowed):
    raise SceneError(f"scene.{name} = {value!r}: must be {allowed}")


# The docstrings are made last, from the fields and the helpers above.

MeshSpec.__doc__ = _fields_docstring(
    MeshSpec,
    """
The `[mesh]` table: a built-in disc of radius 1 (`family`, `n`, `seed`) or a `file`,
turned in its plane by `angle` degrees (from x towards z) about its centroid;
docs/reports/meshes.md compares the families.
""",
)


Scene.__doc__ = _fields_docstring(
    Scene,
    """
Inputs of one run, in units of the disc radius a, the in-plane modulus G and the viscosity
eta. Times are strains (t * rate); rate = ca in these units. Every field is validated:
a value outside its range raises SceneError naming the field. docs/scene-reference.md
is made from the same data.
""",
)
