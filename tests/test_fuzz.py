"""Property-based fuzzing of the command line's input checks (robustness, docs/security.md).

Random mutations of a valid scene file, of `--set` items, of a valid sweep file, of a
valid OBJ mesh and of a valid run file (its datasets, and its attributes set to crafted
values: bytes that are not UTF-8, deeply nested JSON, text where a number belongs) go
through `warpsheet` in-process. For every example: the exit code is 0 or 2; no exception
escapes (a traceback would be a bug); a refusal (2) is one `warpsheet: error:` line and
creates or changes nothing; no file outside the working directory is touched; and it
ends within the deadline (DEADLINE). Accepted input stops where the engine or the Dask
cluster would be started (`Reached`), so no example computes.

Profiles: `ci` (the default: a few hundred examples in all, derandomised, so CI is
repeatable) and `long` (WARPSHEET_FUZZ=long, thousands, random; benchmarks/fuzz.py runs it).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import math
import os
import re
import shutil
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, event, given, settings
from hypothesis import strategies as st
from hypothesis.errors import InvalidArgument
from run_observers import StopAfter

import warpsheet as ws
from warpsheet import cli

# One command may take this long (an input that makes a check hang or crawl fails the test);
# generous, for 2 shared cores. Timed around the command only: building an example (an HDF5
# resize to 10^13 rows) may take longer, and is not what is tested.
DEADLINE = 10.0
# ci does not shrink a failure (its time has no bound: every try rebuilds an example); the
# failing example is reported as found, and `long` shrinks.
settings.register_profile(
    "ci",
    max_examples=80,
    deadline=None,
    derandomize=True,
    print_blob=True,
    phases=(Phase.explicit, Phase.reuse, Phase.generate),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.register_profile(
    "long",
    max_examples=2000,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
PROFILE = settings.get_profile(os.environ.get("WARPSHEET_FUZZ", "ci"))
EXPECTED_CODES = (0, 2)


class Reached(BaseException):
    """The input passed every up-front check; the engine would be built now."""


@pytest.fixture(scope="module", autouse=True)
def no_engine():
    import warpsheet.runner
    import warpsheet.study.sweep

    def stop(self, *args, **kwargs):
        raise Reached

    def no_cluster(*args, **kwargs):
        raise Reached

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(warpsheet.runner.Simulation, "__init__", stop)
        mp.setattr(warpsheet.study.sweep, "_connect", no_cluster)
        yield


def snapshot(directory: Path) -> dict[str, str]:
    return {
        str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(directory.rglob("*"))
        if p.is_file()
    }


@contextlib.contextmanager
def workspace():
    """A fresh working directory and, beside it, a directory nothing may touch."""
    with tempfile.TemporaryDirectory(prefix="warpsheet-fuzz-") as root:
        work, outside = Path(root) / "work", Path(root) / "outside"
        work.mkdir()
        outside.mkdir()
        (outside / "keep.h5").write_bytes(b"not to be touched")
        with contextlib.chdir(work):
            yield work, outside


def _event(text: str) -> None:
    """A hypothesis event (shown by --hypothesis-show-statistics); nothing outside a @given test."""
    with contextlib.suppress(InvalidArgument):
        event(text)


def check(argv: list[str], work: Path, outside: Path) -> int:
    """Run `warpsheet ARGV` and assert the properties of the module docstring; the exit code."""
    before, beside = snapshot(work), snapshot(outside)
    err = io.StringIO()
    start = time.monotonic()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = cli.main(argv)
        except Reached:
            code = 0
        except SystemExit as stop:  # the parser's refusal of a flag
            code = stop.code
            _event("exit 2 (parser)")
            assert code == 2 and "error: argument" in err.getvalue(), err.getvalue()
            assert snapshot(work) == before
            return code
    text = err.getvalue()
    took = time.monotonic() - start
    assert took < DEADLINE, f"{argv} took {took:.1f} s"
    _event(f"exit {code}")
    if code == 2:  # which check refused it: the message's start, paths and values left out
        last = text.strip().splitlines()[-1].removeprefix("warpsheet: error: ")
        _event("refused by: " + re.sub(r"'[^']*'|\"[^\"]*\"|= \S+", "_", last).split(":")[0][:40])
    assert code in EXPECTED_CODES, text
    assert "Traceback" not in text
    if code == 2:
        lines = [line for line in text.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("warpsheet: error: "), text
        assert snapshot(work) == before, text
    assert snapshot(outside) == beside
    return code


# -- values that parse but may not run ------------------------------------------------

WEIRD_FLOATS = st.sampled_from(
    [
        0.0,
        -0.0,
        5e-324,
        -5e-324,
        2.2e-308,
        1e-300,
        1e-12,
        1e308,
        1.7976931348623157e308,
        -1e308,
        math.inf,
        -math.inf,
        math.nan,
        1.0,
        -1.0,
        0.5,
        400.0,
        401.0,
        2.0**63,
    ]
)


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return "{x = 1}"


PLAIN_VALUES = st.one_of(
    WEIRD_FLOATS,
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**70), 2**70),
    st.booleans(),
    st.text(max_size=12),
    st.sampled_from(
        [
            "rest",
            "run.h5",
            "run.h5@1",
            "mode:run.h5#0",
            "auto",
            "rk4",
            "cuda:0",
            "uniaxial",
            "shear",
            "../outside/keep.h5",
            "/etc/passwd",
        ]
    ),
)
VALUES = st.one_of(
    PLAIN_VALUES,
    st.lists(st.one_of(WEIRD_FLOATS, st.integers(-3, 3)), max_size=4),
    st.lists(st.lists(WEIRD_FLOATS, min_size=3, max_size=3), min_size=3, max_size=3),
)
FIELDS = [f.name for f in __import__("dataclasses").fields(ws.Scene)]
KEYS = st.one_of(
    st.sampled_from(FIELDS + ["mesh.n", "mesh.file", "mesh.x", "grid", "x"]), st.text(min_size=1, max_size=8)
)

VALID_SCENE = """ca = 0.3
kb = 0.001
c = 0.0
flow = "uniaxial"
strain = 0.1
integrator = "rk4"
output_every = 0.05
perturb = 0.001
seed = 1
steady_tol = 0.0

[mesh]
n = 3
"""


@st.composite
def mutated_text(draw, text: str, keys=KEYS, values=VALUES) -> bytes:
    """`text` after 1 to 4 random edits: a value replaced, a line deleted, duplicated or added,
    or bytes flipped, inserted or cut off."""
    lines = text.splitlines()
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["value", "value", "delete", "duplicate", "insert", "bytes"]))
        i = draw(st.integers(0, len(lines) - 1)) if lines else 0
        if op == "value" and lines and "=" in lines[i]:
            lines[i] = lines[i].split("=", 1)[0] + "= " + toml_value(draw(values))
        elif op == "delete" and lines:
            del lines[i]
        elif op == "duplicate" and lines:
            lines.insert(i, lines[i])
        elif op == "insert":
            key = draw(keys)
            lines.insert(i, f"{key} = {toml_value(draw(values))}")
    data = ("\n".join(lines) + "\n").encode("utf-8", errors="surrogatepass")
    if draw(st.integers(0, 1)) == 0:  # byte-level damage: flips, insertions, truncation
        data = bytearray(data)
        for _ in range(draw(st.integers(1, 3))):
            kind = draw(st.sampled_from(["flip", "insert", "cut"]))
            at = draw(st.integers(0, max(len(data) - 1, 0)))
            if kind == "flip" and data:
                data[at] ^= 1 << draw(st.integers(0, 7))
            elif kind == "insert":
                data[at:at] = bytes(draw(st.lists(st.integers(0, 255), min_size=1, max_size=4)))
            else:
                del data[at:]
        data = bytes(data)
    return data


@PROFILE
@given(data=mutated_text(VALID_SCENE))
def test_fuzz_scene_files(data):
    with workspace() as (work, outside):
        (work / "scene.toml").write_bytes(data)
        check(["run", "--quiet", "scene.toml", "--out", "out.h5"], work, outside)


@PROFILE
@given(items=st.lists(st.tuples(KEYS, st.one_of(VALUES.map(toml_value), st.text(max_size=16))), min_size=1, max_size=3))
def test_fuzz_set_items(items):
    with workspace() as (work, outside):
        (work / "scene.toml").write_text(VALID_SCENE)
        argv = [a for key, value in items for a in ("--set", f"{key}={value}")]
        check(["run", "--quiet", "scene.toml", *argv, "--out", "out.h5"], work, outside)


# -- sweep files ------------------------------------------------------------------------

VALID_SWEEP = (
    VALID_SCENE.replace("[mesh]\nn = 3\n", "")
    + """
[mesh]
n = 3

[grid]
ca = [0.2, 0.3]
seed = [1, 2]

[[ramp]]
name = "up"
kb = [0.001, 0.002]
refine = 1

[sweep]
workers = 2
threads_per_run = 1
"""
)
SWEEP_KEYS = st.one_of(
    KEYS,
    st.sampled_from(
        [
            "workers",
            "threads_per_run",
            "name",
            "values",
            "refine",
            "jump",
            "stretch_to",
            "on_unbounded",
            "ca",
            "kb",
            "parameter",
        ]
    ),
)
SWEEP_VALUES = st.one_of(
    VALUES,
    st.integers(0, 5000),
    st.lists(st.integers(0, 4), max_size=3),
    st.sampled_from(["up", "../x", ".hidden", "a/b", "0:1:1e-9"]),
)


@PROFILE
@given(data=mutated_text(VALID_SWEEP, keys=SWEEP_KEYS, values=SWEEP_VALUES))
def test_fuzz_sweep_files(data):
    with workspace() as (work, outside):
        (work / "sweep.toml").write_bytes(data)
        check(["sweep", "sweep.toml", "--out", "out", "--quiet", "--in-process"], work, outside)


# -- meshes ---------------------------------------------------------------------------


def obj_text(mesh: ws.SheetMesh) -> str:
    return "".join(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in mesh.vertices) + "".join(
        f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in mesh.triangles
    )


VALID_OBJ = obj_text(ws.disc(2))
OBJ_NUMBERS = st.one_of(WEIRD_FLOATS.map(toml_value), st.integers(-30, 30).map(str), st.text(max_size=6))


def _scaled(word: str, factor: float) -> str:
    try:
        return repr(float(word) * factor)
    except ValueError:  # an earlier edit put a non-number here
        return word


@st.composite
def mutated_obj(draw) -> bytes:
    lines = VALID_OBJ.splitlines()
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["number", "number", "delete", "duplicate", "scale", "comment"]))
        i = draw(st.integers(0, len(lines) - 1)) if lines else 0
        if op == "number" and lines:
            words = lines[i].split()
            if len(words) > 1:
                words[draw(st.integers(1, len(words) - 1))] = draw(OBJ_NUMBERS)
            lines[i] = " ".join(words)
        elif op == "delete" and lines:
            del lines[i]
        elif op == "duplicate" and lines:
            lines.insert(i, lines[i])
        elif op == "scale":
            factor = 10.0 ** draw(st.integers(-12, 12))
            lines = [
                " ".join(["v", *(_scaled(w, factor) for w in line.split()[1:])]) if line.startswith("v ") else line
                for line in lines
            ]
        else:
            lines.insert(i, "# " + draw(st.text(max_size=10)))
    data = ("\n".join(lines) + "\n").encode("utf-8", errors="surrogatepass")
    if draw(st.integers(0, 3)) == 0:
        data = bytearray(data)
        at = draw(st.integers(0, len(data) - 1))
        data[at] = draw(st.integers(0, 255))
        data = bytes(data)
    return data


@PROFILE
@given(data=mutated_obj())
def test_fuzz_mesh_files(data):
    with workspace() as (work, outside):
        (work / "sheet.obj").write_bytes(data)
        (work / "scene.toml").write_text('ca = 0.3\nstrain = 0.1\nintegrator = "rk4"\n[mesh]\nfile = "sheet.obj"\n')
        check(["run", "--quiet", "scene.toml", "--out", "out.h5"], work, outside)


# -- run files --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def valid_run(tmp_path_factory) -> Path:
    """A run interrupted after 3 frames: a checkpoint to resume and frames to read."""
    import warpsheet.runner

    path = tmp_path_factory.mktemp("fuzz-run") / "run.h5"
    scene = ws.Scene(
        ca=0.3,
        kb=1e-2,
        strain=0.02,
        output_every=0.005,
        steady_tol=0.0,
        checkpoint_every=5,
        integrator="rk4",
        mesh=ws.MeshSpec(n=3),
    )
    with pytest.MonkeyPatch.context() as mp:
        init = warpsheet.runner.Engine.__init__  # the real engine for this one run
        mp.setattr(warpsheet.runner.Simulation, "__init__", init)
        with pytest.raises(KeyboardInterrupt):
            ws.Simulation(scene).run(out=path, progress=False, observers=[StopAfter(4, KeyboardInterrupt)])
    return path


def _datasets(f: h5py.File) -> list[str]:
    names = []
    f.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
    return sorted(names)


def _attributes(f: h5py.File) -> list[tuple[str, str]]:
    found = [("/", k) for k in f.attrs]
    f.visititems(lambda name, obj: found.extend((name, k) for k in obj.attrs) or None)
    return sorted(found)


RUN_EDITS = st.lists(
    st.tuples(
        st.sampled_from(["delete", "resize", "element", "retype", "attribute", "drop-attribute"]),
        st.integers(0, 10**6),
        st.one_of(WEIRD_FLOATS, st.integers(-(10**13), 10**13), st.text(max_size=8)),
    ),
    min_size=1,
    max_size=3,
)


def apply_edit(f: h5py.File, op: str, pick: int, value) -> None:
    datasets, attrs = _datasets(f), _attributes(f)
    if op in ("delete", "resize", "element", "retype") and datasets:
        name = datasets[pick % len(datasets)]
        ds = f[name]
        if op == "delete":
            del f[name]
        elif op == "resize" and ds.chunks is not None and ds.ndim:
            rows = int(abs(value)) % (10**13) if isinstance(value, (int, float)) and math.isfinite(value) else 10**13
            ds.resize(min(rows, ds.maxshape[0] or rows), axis=0)
        elif op == "element" and 0 < ds.size <= 10**6 and ds.dtype.kind in "fiu":  # not one resized above
            data = ds[()]
            flat = data.reshape(-1)
            try:
                flat[pick % flat.size] = value if isinstance(value, (int, float)) else 0
            except (OverflowError, ValueError):
                flat[pick % flat.size] = -1
            ds[...] = data
        elif op == "retype" and ds.size <= 10**6 and ds.dtype.kind in "fiu":
            data = ds[()]
            del f[name]
            f[name] = data.astype("f4" if data.dtype.kind != "f" else "i8")
    elif op == "attribute" and attrs:
        where, key = attrs[pick % len(attrs)]
        f[where].attrs[key] = value if not isinstance(value, int) or abs(value) < 2**63 else str(value)
    elif op == "drop-attribute" and attrs:
        where, key = attrs[pick % len(attrs)]
        del f[where].attrs[key]


COMMANDS = {
    "resume": lambda p: ["run", "--quiet", "--resume", p],
    "info": lambda p: ["info", p],
    "initial": lambda p: ["run", "--quiet", "--set", f'initial="{p}"', "--set", "mesh.n=3", "--out", "out.h5"],
    "initial-strain": lambda p: [
        "run",
        "--quiet",
        "--set",
        f'initial="{p}@0.01"',
        "--set",
        "mesh.n=3",
        "--out",
        "o.h5",
    ],
}


@PROFILE
@given(edits=RUN_EDITS, command=st.sampled_from(sorted(COMMANDS)))
def test_fuzz_run_files(valid_run, edits, command):
    with workspace() as (work, outside):
        path = work / "run.h5"
        shutil.copyfile(valid_run, path)
        with h5py.File(path, "r+") as f:
            for op, pick, value in edits:
                apply_edit(f, op, pick, value)
        check(COMMANDS[command]("run.h5"), work, outside)


CRAFTED = st.one_of(
    st.binary(max_size=16).map(lambda b: b"\xff" + b.replace(b"\0", b"")),  # not UTF-8 (HDF5 stores no NUL)
    st.integers(1, 100000).map(lambda n: "[" * n + "]" * n),  # nested JSON, up to far past any parser's stack
    st.integers(1, 2000).map(lambda n: '{"a": ' * n + "1" + "}" * n),
    st.sampled_from(
        [
            "ten",
            "1e5",
            "nan",
            "-1",
            "",
            "{}",
            "[]",
            "null",
            '{"/checkpoint attributes": 1}',
            "ca = 0.3\n[mesh]\nn = 3\n",
        ]
    ),
    st.one_of(st.integers(-(2**62), 2**62), WEIRD_FLOATS, st.booleans()),
)


@PROFILE
@given(pick=st.integers(0, 10**6), value=CRAFTED, command=st.sampled_from(["resume", "info"]))
def test_fuzz_run_file_attributes(valid_run, pick, value, command):
    with workspace() as (work, outside):
        path = work / "run.h5"
        shutil.copyfile(valid_run, path)
        with h5py.File(path, "r+") as f:
            where, key = _attributes(f)[pick % len(_attributes(f))]
            f[where].attrs[key] = value
        _event(f"attribute {where.strip('/') or 'root'}.{key}")
        check(COMMANDS[command]("run.h5"), work, outside)


def test_the_valid_inputs_are_accepted(valid_run):
    """The fuzzer's starting points pass every check (else it would only test one refusal)."""
    with workspace() as (work, outside):
        (work / "scene.toml").write_text(VALID_SCENE)
        (work / "sheet.obj").write_text(VALID_OBJ)
        (work / "mesh.toml").write_text('ca = 0.3\nstrain = 0.1\nintegrator = "rk4"\n[mesh]\nfile = "sheet.obj"\n')
        (work / "sweep.toml").write_text(VALID_SWEEP)
        shutil.copyfile(valid_run, work / "run.h5")
        assert check(["run", "--quiet", "scene.toml", "--out", "out.h5"], work, outside) == 0
        assert check(["sweep", "sweep.toml", "--out", "out", "--quiet", "--in-process"], work, outside) == 0
        assert check(["run", "--quiet", "mesh.toml", "--out", "out.h5"], work, outside) == 0
        for command in COMMANDS.values():
            assert check(command("run.h5"), work, outside) == 0
    assert np.isfinite(h5py.File(valid_run, "r")["trajectory/positions"][()]).all()
