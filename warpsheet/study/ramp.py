"""Quasi-static ramps of a scene parameter (the capillary number Ca, usually), up or
down, each step starting from the previous step's final (steady) state.

Going up from rest follows the compact branch until it ends (the sheet jumps to
a stretched state or stretches without bound); going down from a stretched state
follows the stretched branch until it collapses. Where the outcome of two
neighbouring steps differs (one bounded and one not, or steady half-lengths l_s
that differ by more than `jump`, relative) the ramp records a *bracket* of the
critical value, optionally narrowed by bisection: each bisection run starts from
the same state as the step that left the branch, and is put on the side whose
outcome it resembles. A jump in l_s that shrinks below `jump` while the bracket
narrows was a steep but continuous stretch of one branch, and is dropped (without
bisection, `refine = 0`, such a stretch counts as a branch end).

A step that stopped at its strain limit while l still changed by more than the steady
test allows over its last window (`steady_tol` over `steady_window`) is *unsettled*: it
may itself be leaving its branch, as near a fold, where a sheet slows down before it
goes. A bracket whose on-branch end is such a step is not sure: its `unsettled` is
True, and the ramp logs a warning, so it says "run that step longer" instead of
giving a bracket that may be wrong without a word. (Bisection goes on as before, so a
ramp run again reuses its files and finds the same brackets.)

    spec = RampSpec(parameter="ca", values=(0.2, 0.25, 0.3, 0.35), refine=2)
    result = run_ramp(scene, spec, "ramp-dir")
    for b in result.brackets: print(b.lo, b.hi, b.from_outcome, "->", b.to_outcome)

A ramp from a stretched state: `stretch_to = L` first runs the scene at
`stretch_ca` until the half-length passes L (or the sheet settles below it); that
state starts the ramp. `on_unbounded = "restart"` starts the step after an
unbounded one from that state again (the down ramp), "stop" ends the ramp there
(the up ramp: past the branch end every step runs away).

Every step is a run file in the ramp's directory, and `ramp.json` lists them; a
ramp that is run again reuses finished step files (resumable, never clobbered).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
from tqdm import tqdm

from warpsheet.core import budget
from warpsheet.core.scene import Scene, SceneError
from warpsheet.io.safeopen import path_problem, shown, write_bytes
from warpsheet.io.safety import load_json
from warpsheet.study.runs import is_finished, run_scene, summarize_run

MANIFEST = "ramp.json"
OPTION_KEYS = ("name", "parameter", "values", "refine", "jump", "stretch_to", "stretch_ca", "on_unbounded")
ON_UNBOUNDED = ("stop", "restart")
MAX_NAME = 100
MAX_VALUES = 10000  # each value is at least one run
UNSETTLED_TOL = 1e-4  # the steady test's default tol, for steps run with the test off


def check_name(name, field: str) -> str:
    """A name that becomes part of a file or directory name under the output directory:
    one plain path component, so it can never point outside it (SceneError naming `field`)."""
    if not isinstance(name, str) or not name:
        raise SceneError(f"{field} = {name!r}: must be non-empty text")
    bad = (
        "contains '/'"
        if "/" in name
        else "contains '\\'"
        if "\\" in name
        else "contains NUL"
        if "\0" in name
        else "contains control characters"
        if any(ord(ch) < 32 or ord(ch) == 127 for ch in name)
        else "starts with '.'"
        if name.startswith(".")
        else f"is longer than {MAX_NAME} characters"
        if len(name) > MAX_NAME
        else None
    )
    if bad:
        raise SceneError(
            f"{field} = {name!r}: {bad}; a name becomes a file name under the output "
            "directory (letters, digits, -, _, = ...; no path)"
        )
    return name


@dataclasses.dataclass(frozen=True)
class RampSpec:
    """One ramp: the parameter, its values in ramp order, and how branch ends are handled."""

    parameter: str
    values: tuple
    name: str = "ramp"
    refine: int = 0  # bisection runs per bracket
    jump: float = 0.15  # relative change of l_s between neighbouring steps that counts as leaving a branch
    stretch_to: float | None = None  # start from a state stretched to this half-length
    stretch_ca: float | None = None  # ... reached at this Ca (default: the largest ramp value)
    on_unbounded: str = "stop"  # after an unbounded step: stop | restart (from the ramp's start state)
    overrides: dict = dataclasses.field(default_factory=dict)  # scene fields set for every step

    def __post_init__(self):
        check_name(self.name, "ramp name")
        fields = {f.name for f in dataclasses.fields(Scene)} - {"mesh", "initial"}
        where = f"ramp {self.name!r}"
        if self.parameter not in fields:
            raise SceneError(f"{where}: parameter {self.parameter!r} is not a numeric scene field")
        if not self.values or not all(_is_number(v) for v in self.values):
            raise SceneError(f"{where}: {self.parameter} values must be a non-empty list of numbers")
        if not isinstance(self.refine, int) or isinstance(self.refine, bool) or not 0 <= self.refine <= 20:
            raise SceneError(f"{where}: refine = {self.refine!r}: must be an integer from 0 to 20")
        if not _is_number(self.jump) or not 0 < self.jump < 10:
            raise SceneError(f"{where}: jump = {self.jump!r}: must be a number in (0, 10)")
        if self.stretch_to is not None and (not _is_number(self.stretch_to) or self.stretch_to <= 1):
            raise SceneError(f"{where}: stretch_to = {self.stretch_to!r}: must be a half-length > 1")
        if self.stretch_ca is not None and (not _is_number(self.stretch_ca) or self.stretch_ca <= 0):
            raise SceneError(f"{where}: stretch_ca = {self.stretch_ca!r}: must be a capillary number > 0")
        if self.on_unbounded not in ON_UNBOUNDED:
            raise SceneError(f"{where}: on_unbounded = {self.on_unbounded!r}: must be stop or restart")
        bad = sorted(set(self.overrides) - fields)
        if bad:
            raise SceneError(f"{where}: {bad[0]!r} is not a scene field a ramp may set")

    @classmethod
    def from_dict(cls, d: dict, field: str = "ramp") -> RampSpec:
        """From a [[ramp]] table: options, one scene field given as a list (or a
        {start, stop, step} table) that is ramped, and scalar scene fields to set."""
        if not isinstance(d, dict):
            raise SceneError(f"{field}: must be a table")
        d = dict(d)
        options = {k: d.pop(k) for k in OPTION_KEYS if k in d}
        if "name" in options:
            check_name(options["name"], f"{field}.name")
        ramped = {k: v for k, v in d.items() if isinstance(v, (list, dict))}
        if "values" in options:
            parameter = options.pop("parameter", "ca")
            values = options.pop("values")
            if ramped:
                raise SceneError(
                    f"{field}: give the values either as values = [...] or as {next(iter(ramped))} = [...]"
                )
        else:
            options.pop("parameter", None)
            if len(ramped) != 1:
                raise SceneError(
                    f"{field}: exactly one scene field must be a list of values to ramp (e.g. ca = [0.1, 0.2]); "
                    f"got {sorted(ramped) or 'none'}"
                )
            parameter, values = next(iter(ramped.items()))
            d.pop(parameter)
        values = expand_values(values, f"{field}.{parameter}")
        overrides = {k: v for k, v in d.items() if k != parameter}
        try:
            return cls(parameter=parameter, values=tuple(values), overrides=overrides, **options)
        except TypeError as exc:
            raise SceneError(f"{field}: {exc}") from None

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["values"] = list(self.values)
        return d


def expand_values(values, field: str) -> list[float]:
    """A list of numbers, a {start, stop, step} table (stop included) or 'a:b:step' text."""
    if isinstance(values, str):
        parts = values.split(":")
        if "," in values:
            return expand_values([_float(v, field) for v in values.split(",")], field)
        if len(parts) != 3:
            raise SceneError(f"{field} = {values!r}: expected v1,v2,... or start:stop:step")
        values = dict(zip(("start", "stop", "step"), (_float(v, field) for v in parts)))
    if isinstance(values, dict):
        if set(values) != {"start", "stop", "step"}:
            raise SceneError(f"{field}: a range table needs exactly start, stop and step")
        for key in ("start", "stop", "step"):
            if not _is_number(values[key]):
                raise SceneError(f"{field}: {key} = {values[key]!r}: must be a finite number")
        start, stop, step = (float(values[k]) for k in ("start", "stop", "step"))
        if not step > 0:
            raise SceneError(f"{field}: step = {step!r}: must be > 0 (the direction comes from start and stop)")
        count = abs(stop - start) / step + 1  # a float: a tiny step must not become a huge integer first
        if not count <= MAX_VALUES:
            raise SceneError(
                f"{field}: {start:g} to {stop:g} in steps of {step:g} gives {count:.3g} values; "
                f"a ramp has at most {MAX_VALUES}"
            )
        return [float(v) for v in np.round(np.linspace(start, stop, int(round(count - 1)) + 1), 12)]
    if not isinstance(values, list) or not values or not all(_is_number(v) for v in values):
        raise SceneError(f"{field} = {values!r}: must be a non-empty list of finite numbers"[:300])
    if len(values) > MAX_VALUES:
        raise SceneError(f"{field}: {len(values)} values; a ramp has at most {MAX_VALUES}")
    return [float(v) for v in values]


def _float(text, field):
    try:
        return float(text)
    except ValueError:
        raise SceneError(f"{field}: {text!r} is not a number") from None


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v)


# -- results -----------------------------------------------------------------------


@dataclasses.dataclass
class Step:
    """One run of a ramp: the pre-stretch, a ramp step or a bisection run."""

    role: str  # prestretch | step | refine
    index: int
    value: float
    path: str
    initial: str
    row: dict  # warpsheet.study.runs.summarize_run of its run file (or a failed row)

    @property
    def settled(self) -> bool:
        """False for a bounded step that hit its strain limit with l still moving (see the
        module docstring); True otherwise, and where a run is too short to tell."""
        if self.outcome != "bounded" or self.row.get("stop_reason") != "strain":
            return True
        tol = self.row.get("steady_tol") or UNSETTLED_TOL
        return not self.row.get("l_spread", 0.0) > tol  # (NaN: too short to tell)

    @property
    def outcome(self) -> str:
        if self.row.get("status") in ("failed", "elsewhere"):  # elsewhere: another process writes it
            return "failed"
        return {"unbounded": "unbounded", "blowup": "blowup"}.get(self.row.get("stop_reason"), "bounded")

    def describe(self) -> str:
        if self.outcome != "bounded":
            return self.outcome
        moving = "" if self.settled else f", still moving: l spread {self.row['l_spread']:.2g} over the last window"
        return (
            f"l_s={self.row['half_length']:.4g} ({self.row.get('shape') or '?'}, {self.row.get('stop_reason')}{moving})"
        )


@dataclasses.dataclass
class Bracket:
    """A critical value lies between from_value (still on the branch) and to_value (left it)."""

    from_value: float
    to_value: float
    from_outcome: str
    to_outcome: str
    bisections: int
    unsettled: bool = False  # the on-branch end (from_value) hit its strain limit still moving

    @property
    def lo(self) -> float:
        return min(self.from_value, self.to_value)

    @property
    def hi(self) -> float:
        return max(self.from_value, self.to_value)


@dataclasses.dataclass
class RampResult:
    spec: RampSpec
    steps: list[Step]
    brackets: list[Bracket]
    complete: bool
    directory: Path

    def ramp_steps(self) -> list[Step]:
        return [s for s in self.steps if s.role == "step"]

    def to_json(self) -> str:
        return json.dumps(
            {
                "spec": self.spec.to_dict(),
                "complete": self.complete,
                "steps": [
                    {k: getattr(s, k) for k in ("role", "index", "value", "path", "initial")}
                    | ({"row": _jsonable(s.row)} if s.outcome == "failed" else {})
                    for s in self.steps
                ],
                "brackets": [dataclasses.asdict(b) for b in self.brackets],
            },
            indent=1,
        )


def _jsonable(row: dict) -> dict:
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in row.items()}


def load_manifest(directory) -> RampResult | None:
    """The ramp recorded in DIRECTORY/ramp.json, rows re-read from its run files; None if absent or broken."""
    path = Path(directory) / MANIFEST
    if not path.is_file():
        return None
    try:
        data = load_json(path.read_text())
        spec = RampSpec(**{**data["spec"], "values": tuple(data["spec"]["values"])})
        steps = []
        for s in data["steps"]:
            if "row" in s:
                row = s.pop("row")
                row["dipole_eigenvalues"] = np.asarray(row["dipole_eigenvalues"], dtype=np.float64)
            elif is_finished(s["path"]):
                row = summarize_run(s["path"])
            else:
                return None
            steps.append(Step(row=row, **s))
        brackets = [Bracket(**b) for b in data["brackets"]]
        for b, raw in zip(brackets, data["brackets"]):
            if "unsettled" not in raw:  # a manifest from before the flag: judge its end steps now
                end = _step_at(steps, b.from_value)
                b.unsettled = end is not None and not end.settled
    except (KeyError, TypeError, ValueError, SceneError):
        return None
    return RampResult(spec, steps, brackets, bool(data.get("complete")), Path(directory))


def _step_at(steps: list[Step], value: float) -> Step | None:
    """The last ramp step or bisection run at `value` (a bracket end); None if there is none."""
    found = [s for s in steps if s.role != "prestretch" and math.isclose(s.value, value, rel_tol=0, abs_tol=1e-12)]
    return found[-1] if found else None


# -- running -----------------------------------------------------------------------


def _distance(a: Step, b: Step) -> float:
    """How far apart two outcomes are: 0 for two runaways, inf across kinds, else relative |dl_s|."""
    if a.outcome != b.outcome:
        return math.inf
    if a.outcome != "bounded":
        return 0.0
    la, lb = a.row["half_length"], b.row["half_length"]
    return abs(la - lb) / min(la, lb)


def ramp_scenes(base: Scene, spec: RampSpec) -> list[Scene]:
    """The scenes a ramp runs at least: the prestretch, every value, and one bracket's bisections
    (more brackets add `refine` runs each; a ramp stopped at a runaway runs fewer values)."""
    base = Scene.from_dict({**base.to_dict(), **spec.overrides})
    scenes = [base.replace(**{spec.parameter: v}) for v in spec.values]
    if spec.stretch_to is not None:
        scenes.append(
            base.replace(
                max_half_length=spec.stretch_to,
                ca=spec.stretch_ca or (max(spec.values) if spec.parameter == "ca" else base.ca),
            )
        )
    if len(spec.values) > 1:
        scenes += [scenes[-1]] * spec.refine
    return scenes


def check_ramp_cost(base: Scene, spec: RampSpec, allow_costly: bool = False) -> budget.Estimate | None:
    """The whole ramp against core/budget.py's limits before its first step: every step may
    pass them alone and the ramp still run for weeks. A SceneError naming the ramp and the
    total, unless `allow_costly`; None for a mesh file (each step is checked once it is loaded)."""
    total_steps = total_pairs = 0.0
    for scene in ramp_scenes(base, spec):
        nodes, l_min = scene.mesh.estimated_nodes(), scene.mesh.estimated_l_min()
        if nodes is None:
            return None
        try:
            est = budget.check(scene, nodes, l_min, allow_costly)
        except SceneError as exc:
            raise SceneError(
                f"ramp {spec.name!r} at {spec.parameter} = {getattr(scene, spec.parameter)!r}: "
                f"{str(exc).removeprefix('scene: ')}"
            ) from None
        total_steps += est.steps
        total_pairs += est.pair_evaluations
    why = (
        f"{budget.count_text(total_steps)} steps in all is more than {budget.MAX_STEPS:.0e}"
        if total_steps > budget.MAX_STEPS
        else f"{total_pairs:.3g} Stokeslet pair evaluations in all is more than {budget.MAX_PAIR_EVALUATIONS:.0e}"
        if total_pairs > budget.MAX_PAIR_EVALUATIONS
        else None
    )
    if why and not allow_costly:
        raise SceneError(
            f"ramp {spec.name!r}: refused before start, {why} ({len(spec.values)} values, "
            f"refine {spec.refine}) (docs/reports/faults.md, 'Cost refused up front'); "
            "pass --allow-costly to run it anyway"
        )
    return budget.Estimate(
        nodes=nodes, steps=total_steps, pair_evaluations=total_pairs, frames=0.0, file_bytes=0.0, memory_bytes=0.0
    )


def run_ramp(
    base: Scene,
    spec: RampSpec,
    directory,
    threads: int = 1,
    progress: bool = False,
    log=None,
    allow_costly: bool = False,
) -> RampResult:
    """Run the ramp into `directory` (reusing finished step files); see the module docstring.
    Its total cost is checked first (`check_ramp_cost`), unless `allow_costly`."""
    log = log or (lambda msg: None)
    directory = Path(directory).resolve()
    problem = path_problem(directory)
    if problem:
        raise SceneError(f"ramp directory '{shown(directory)}': {problem}")
    try:
        base = Scene.from_dict({**base.to_dict(), **spec.overrides})
        for v in spec.values:
            base.replace(**{spec.parameter: v})
    except SceneError as exc:
        raise SceneError(f"ramp {spec.name!r}: {exc}") from None
    check_ramp_cost(base, spec, allow_costly)  # before the directory exists
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SceneError(f"ramp directory '{shown(directory)}': cannot create it ({exc.strerror})") from None
    result = RampResult(spec, [], [], False, directory)

    def save():
        write_bytes(directory / MANIFEST, result.to_json().encode())

    def run(role, index, value, initial, path, **changes) -> Step:
        scene = base.replace(**{spec.parameter: value, "initial": initial, **changes})
        step = Step(
            role, index, value, str(path), initial, run_scene(scene, path, threads=threads, allow_costly=allow_costly)
        )
        result.steps.append(step)
        save()
        log(f"ramp {spec.name}: {role} {spec.parameter}={value:.6g} -> {step.describe()}")
        return step

    start = base.initial
    if spec.stretch_to is not None:
        if spec.stretch_to >= base.max_half_length:
            raise SceneError(
                f"ramp {spec.name!r}: stretch_to = {spec.stretch_to} must be below max_half_length = "
                f"{base.max_half_length} (past it a step counts as unbounded)"
            )
        ca = spec.stretch_ca or (max(spec.values) if spec.parameter == "ca" else base.ca)
        value = spec.values[0]
        changes = (
            {"max_half_length": spec.stretch_to, "ca": ca}
            if spec.parameter != "ca"
            else {"max_half_length": spec.stretch_to}
        )
        pre = run(
            "prestretch", -1, ca if spec.parameter == "ca" else value, start, directory / "prestretch.h5", **changes
        )
        if pre.outcome in ("failed", "blowup"):
            return result
        start = pre.path

    state, previous = start, None
    bar = tqdm(total=len(spec.values), unit="step", disable=not progress, desc=f"ramp {spec.name}")
    try:
        for i, value in enumerate(spec.values):
            step = run("step", i, value, state, directory / f"step-{i:03d}_{spec.parameter}={value:.6g}.h5")
            bar.update(1)
            bar.set_postfix_str(f"{spec.parameter}={value:.4g}: {step.describe()}", refresh=False)
            if step.outcome == "failed":
                return result
            if previous is not None and _distance(previous, step) > spec.jump:
                bracket = _bisect(previous, step, spec, directory, run)
                if bracket is not None and bracket.unsettled:
                    log(
                        f"ramp {spec.name}: warning: the bracket [{bracket.lo:.6g}, {bracket.hi:.6g}] is not sure: its "
                        f"on-branch end {spec.parameter} = {bracket.from_value:.6g} was still moving at its strain "
                        "limit and may be leaving the branch too; run that step longer (a larger strain)"
                    )
                if bracket is None:
                    log(
                        f"ramp {spec.name}: {spec.parameter} {previous.value:.6g} -> {value:.6g} is a steep but continuous change"
                    )
                else:
                    result.brackets.append(bracket)
                save()
            if step.outcome == "bounded":
                state = step.path
            elif spec.on_unbounded == "stop":
                break
            else:
                state = start
            previous = step
    finally:
        bar.close()
    result.complete = True
    save()
    return result


def _bisect(on_branch: Step, off_branch: Step, spec: RampSpec, directory: Path, run) -> Bracket | None:
    """Narrow [on_branch.value, off_branch.value] by runs started where off_branch started.

    A jump that shrinks below `jump` as the bracket narrows was a steep stretch of one
    continuous branch, not a branch end: then None. A bracket whose on-branch end is
    unsettled says so (see the module docstring)."""
    lo, hi = on_branch, off_branch
    done = 0
    for k in range(spec.refine):
        mid = 0.5 * (lo.value + hi.value)
        step = run(
            "refine",
            off_branch.index,
            mid,
            off_branch.initial,
            directory / f"refine-{off_branch.index:03d}-{k}_{spec.parameter}={mid:.6g}.h5",
        )
        if step.outcome == "failed":
            break
        done += 1
        if _distance(step, lo) <= _distance(step, hi):
            lo = step
        else:
            hi = step
        if _distance(lo, hi) <= spec.jump:
            return None
    # (an off-branch end still moving is only on its way: it has left already)
    return Bracket(lo.value, hi.value, lo.describe(), hi.describe(), done, not lo.settled)


# -- plotting ----------------------------------------------------------------------


def plot_branches(
    ax, results: list[RampResult], labels: list[str] | None = None, colors=None, show_refine: bool = True
):
    """Draw l_s against the ramp parameter for each ramp: steady states as filled markers
    (open where the strain limit came first), runaways as triangles along the top edge, brackets shaded."""
    import matplotlib.pyplot as plt  # optional and slow to load: only for pictures

    colors = colors or plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, res in enumerate(results):
        color = colors[k % len(colors)]
        label = labels[k] if labels else res.spec.name
        pts = [s for s in res.ramp_steps() if s.outcome == "bounded"]
        ax.plot([s.value for s in pts], [s.row["half_length"] for s in pts], "-", color=color, lw=1, alpha=0.6)
        steady = [s for s in pts if s.row.get("stop_reason") == "steady"]
        unsettled = [s for s in pts if s.row.get("stop_reason") != "steady"]
        ax.plot([s.value for s in steady], [s.row["half_length"] for s in steady], "o", color=color, label=label, ms=5)
        ax.plot(
            [s.value for s in unsettled], [s.row["half_length"] for s in unsettled], "o", mfc="none", color=color, ms=5
        )
        runaway = [s for s in res.ramp_steps() if s.outcome == "unbounded"]
        if runaway:  # (an empty unclipped line counts at the figure's origin in tight_layout)
            ax.plot(
                [s.value for s in runaway],
                [0.97] * len(runaway),
                "^",
                color=color,
                ms=6,
                transform=ax.get_xaxis_transform(),
                clip_on=False,
            )
        if show_refine:
            ref = [s for s in res.steps if s.role == "refine" and s.outcome == "bounded"]
            ax.plot([s.value for s in ref], [s.row["half_length"] for s in ref], ".", color=color, ms=4)
        for b in res.brackets:  # hatched: the on-branch end was still moving, so the bracket is not sure
            ax.axvspan(b.lo, b.hi, color=color, alpha=0.15, lw=0, hatch="//" if b.unsettled else None)
    ax.set_xlabel(results[0].spec.parameter if results else "ca")
    ax.set_ylabel("steady half-length $l_s$")
