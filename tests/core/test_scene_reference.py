"""Every scene field is documented as data (meaning, unit, default, range), the stated
ranges are the ones the validation enforces, and docs/scene-reference.md and
help(ws.Scene) are made from that data."""

import dataclasses
import math
import re
import tomllib
from pathlib import Path

import pytest

import warpsheet as ws
from warpsheet.core import scene_reference
from warpsheet.core.scene import Bounds, Described, MeshSpec, OneOf, Scene, SceneError

pytestmark = pytest.mark.quick

REPO = Path(__file__).resolve().parents[2]
CLASSES = (Scene, MeshSpec)


def all_fields():
    return [(cls, f) for cls in CLASSES for f in dataclasses.fields(cls)]


def build(cls, name, value):
    """The default scene with one field changed (a MeshSpec field through Scene's mesh)."""
    if cls is MeshSpec:
        return Scene(mesh=MeshSpec(**{name: value}))
    return Scene(**{name: value})


def label(cls, name):
    return f"mesh.{name}" if cls is MeshSpec else name


def refused(cls, name, value):
    """The SceneError message when the value is refused; None when it is accepted."""
    try:
        build(cls, name, value)
    except SceneError as exc:
        return str(exc)
    return None


def outside(b: Bounds):
    """Values just outside each end of a range (none past an infinite end)."""
    step = (lambda v: 1) if b.integer else (lambda v: 1e-9 * max(1.0, abs(v)))
    out = []
    if math.isfinite(b.lo):
        out.append(b.lo if b.lo_open else b.lo - step(b.lo))
    if math.isfinite(b.hi):
        out.append(b.hi if b.hi_open else b.hi + step(b.hi))
    return [int(v) if b.integer else float(v) for v in out]


def inside(b: Bounds):
    """Each end of a range, or the nearest value in it at an open end."""
    step = (lambda v: 1) if b.integer else (lambda v: 1e-9 * max(1.0, abs(v)))
    out = [b.lo + step(b.lo) if b.lo_open else b.lo]
    out.append(b.hi - step(b.hi) if b.hi_open and math.isfinite(b.hi) else b.hi)
    return [int(v) if b.integer else float(v) for v in out]


@pytest.mark.parametrize("cls,f", all_fields(), ids=lambda x: getattr(x, "name", getattr(x, "__name__", "")))
def test_every_field_has_its_doc_unit_default_and_range(cls, f):
    meta = f.metadata
    assert set(meta) >= {"doc", "unit", "range"}, f"{cls.__name__}.{f.name}: give it _field(default, doc, unit, range)"
    assert len(meta["doc"]) > 15 and meta["unit"], f"{cls.__name__}.{f.name}: doc and unit"
    assert isinstance(meta["range"], (Bounds, OneOf, Described)), f"{cls.__name__}.{f.name}: range"
    assert f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING


@pytest.mark.parametrize("cls,f", all_fields(), ids=lambda x: getattr(x, "name", getattr(x, "__name__", "")))
def test_the_stated_range_is_the_validated_one(cls, f):
    rng, name = f.metadata["range"], label(cls, f.name)
    if isinstance(rng, Bounds):
        accepted, rejected = inside(rng) + list(rng.also), outside(rng)
        if rng.integer:
            rejected.append(rng.lo + 0.5)  # a whole number, not just any number in the range
    elif isinstance(rng, OneOf):
        accepted, rejected = list(rng.values), ["no such value"]
    else:
        accepted, rejected = list(rng.valid), list(rng.invalid)
    assert rejected, f"{name}: the range names values it refuses"
    for value in accepted:
        assert refused(cls, f.name, value) is None, f"{name} = {value!r} is in the stated range {rng} but refused"
    for value in rejected:
        message = refused(cls, f.name, value)
        assert message is not None, f"{name} = {value!r} is outside the stated range {rng} but accepted"
        assert re.search(rf"\b{re.escape(name)}\b", message), (
            f"{name} = {value!r}: the message names no field: {message}"
        )


def test_help_lists_every_field_with_its_default():
    for cls in CLASSES:
        doc = cls.__doc__
        for row in scene_reference.field_docs(cls):
            assert f"    {row['name']} = {row['default']}    unit: {row['unit']}; range: {row['range']}" in doc
    assert "kb = inf" in ws.Scene.__doc__ and "rtol" in ws.Scene.__doc__


def test_the_reference_page_is_made_from_the_fields():
    page = (REPO / "docs" / "scene-reference.md").read_text()
    assert page == scene_reference.markdown(), (
        "docs/scene-reference.md is stale: python -m warpsheet.core.scene_reference"
    )
    for cls, f in all_fields():
        assert f"| `{label(cls, f.name)}` |" in page


def test_the_reference_pages_example_is_a_valid_scene():
    block = re.search(r"^```toml\n(.*?)^```", scene_reference.markdown(), flags=re.S | re.M).group(1)
    scene = Scene.from_dict(tomllib.loads(block))
    assert scene.kb == 1e-3 and scene.mesh.n == 20


def test_defaults_in_the_docs_are_the_fields_defaults():
    """A default changed in the code changes the page: the table shows the field's default."""
    rows = {r["name"]: r for r in scene_reference.field_docs(Scene)}
    assert rows["ca"]["default"] == f"{Scene().ca:g}"
    assert rows["kb"]["default"] == "inf"
    assert rows["integrator"]["default"] == f'"{Scene().integrator}"'
    assert rows["rtol"]["default"] == re.sub(r"e-0*", "e-", f"{Scene().rtol:g}")
