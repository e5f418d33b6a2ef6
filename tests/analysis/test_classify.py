"""The shape classifier names analytic surfaces built on the reference disc.

Each surface bends the disc's cross-direction X (arc length kept) into a planar
curve with a prescribed curvature kappa(X), uniform along the stretching axis z,
so the shape of the central cut is known exactly. Rigid rotations about the
axis, a stretch along it and small noise must not change the name.
"""

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from warpsheet import classify, disc
from warpsheet.analysis.classify import classify_cuts

pytestmark = pytest.mark.quick  # the edit-test tier: pytest -m quick

MESH = disc(12)


def bent_sheet(curvature, stretch=1.5, roll_angle=0.0, noise=0.0, seed=0):
    """Node positions of the disc with its cross-section bent by curvature(X), X in [-1, 1]."""
    s = np.linspace(-1.0, 1.0, 2001)
    theta = cumulative_trapezoid(curvature(s), s, initial=0.0)
    theta -= np.interp(0.0, s, theta)  # tangent along +x at the middle
    cx = cumulative_trapezoid(np.cos(theta), s, initial=0.0)
    cy = cumulative_trapezoid(np.sin(theta), s, initial=0.0)
    cx -= np.interp(0.0, s, cx)
    cy -= np.interp(0.0, s, cy)
    X, Z = MESH.vertices[:, 0], MESH.vertices[:, 2]
    # Contract across, stretch along the axis, as the flow does (area kept).
    u = X / np.sqrt(stretch)
    x, y = np.interp(u, s, cx), np.interp(u, s, cy)
    c, sn = np.cos(roll_angle), np.sin(roll_angle)
    pos = np.stack([c * x - sn * y, sn * x + c * y, stretch * Z], axis=1)
    if noise:
        pos += noise * np.random.default_rng(seed).standard_normal(pos.shape)
    return pos


def spiral_sheet(turns=1.6, gap=0.06):
    """The cross-section wound into an Archimedean spiral with `gap` between layers."""
    phi = np.linspace(0.0, 2 * np.pi * turns, 4000)
    r = 0.08 + gap * phi / (2 * np.pi)
    pts = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    X, Z = MESH.vertices[:, 0], MESH.vertices[:, 2]
    u = (X + 1.0) / 2.0 * arc[-1]
    return np.stack([np.interp(u, arc, pts[:, 0]), np.interp(u, arc, pts[:, 1]), 2.0 * Z], axis=1)


SHAPES = {
    "flat": lambda s: 0.0 * s,
    "taco": lambda s: 2.0 + 0.0 * s,  # a circular arc turning by about 2.6 rad
    "S": lambda s: 4.0 * np.sin(np.pi * s),
    "M": lambda s: 6.0 * np.cos(1.5 * np.pi * s),  # (-, +, -): a mirror-symmetric double fold
    # A dip in the middle, the two halves curled past pi (the cut spans |s| < 0.82).
    "heart": lambda s: np.where(np.abs(s) < 0.2, 12.0, -7.0),
    "double S": lambda s: 6.0 * np.sin(2 * np.pi * s),
}


@pytest.mark.parametrize("expected", list(SHAPES))
@pytest.mark.parametrize("roll_angle, noise", [(0.0, 0.0), (1.1, 2e-3)])
def test_names_bent_sheets(expected, roll_angle, noise):
    name, features = classify(bent_sheet(SHAPES[expected], roll_angle=roll_angle, noise=noise))
    assert name == expected, features["lobes"]


def test_rolled_sheet_is_a_roll():
    name, features = classify(spiral_sheet())
    assert name == "roll"
    assert abs(features["total_turning"]) > 2 * np.pi


def test_horseshoe_is_a_taco_not_a_roll():
    # A C closing to 1.6 pi (the edges not yet wrapped past each other) is still a taco.
    cut_length = 2.0 / np.sqrt(1.5)
    name, features = classify(bent_sheet(lambda s: 1.6 * np.pi / cut_length + 0.0 * s))
    assert name == "taco"
    assert abs(features["total_turning"]) > 1.5 * np.pi


def test_symmetry_features():
    _, taco = classify(bent_sheet(SHAPES["taco"]))
    _, s_shape = classify(bent_sheet(SHAPES["S"]))
    assert taco["mirror_symmetry"] > 0.95 and taco["point_symmetry"] < 0.05
    assert s_shape["point_symmetry"] > 0.95 and s_shape["mirror_symmetry"] < 0.05
    # The C-arc turns by its curvature times the cut length (contracted by the stretch),
    # less half a polyline segment at each end, where the chord tangents start.
    segments = np.linalg.norm(np.diff(taco["profile"], axis=0), axis=1)
    assert taco["cut_length"] == pytest.approx(2.0 / np.sqrt(1.5), rel=0.01)
    expected = 2.0 * (taco["cut_length"] - 0.5 * (segments[0] + segments[-1]))
    assert abs(taco["total_turning"]) == pytest.approx(expected, rel=0.02)


def test_profile_lies_in_the_cut_plane():
    pos = bent_sheet(SHAPES["S"], roll_angle=0.4)
    _, features = classify(pos)
    profile = features["profile"]
    # Every profile point is on the surface's central cross-section (z = 0 there).
    dist = np.min(np.linalg.norm(profile[:, None, :] - pos[None, np.abs(pos[:, 2]) < 0.2, :2], axis=2), axis=1)
    assert dist.max() < 0.1


def test_other_axis_and_explicit_triangles():
    pos = bent_sheet(SHAPES["S"])
    # Same sheet with the stretching axis along x: permute coordinates.
    rotated = pos[:, [2, 0, 1]]
    name, _ = classify(rotated, axis=(1.0, 0.0, 0.0), triangles=MESH.triangles)
    assert name == "S"


def test_bad_input():
    with pytest.raises(ValueError, match="not a reference disc"):
        classify(np.zeros((10, 3)))
    with pytest.raises(ValueError, match="axis"):
        classify(MESH.vertices, axis=(0.0, 0.0, 0.0))


def test_classify_cuts_names_a_sheet_wrinkled_away_from_its_middle():
    """Flat through the middle, a taco towards one end: the central cut says flat, the cuts
    half-way to either end find the taco on its side only."""
    flat, taco = bent_sheet(SHAPES["flat"]), bent_sheet(SHAPES["taco"])
    weight = np.clip((MESH.vertices[:, 2] - 0.2) / 0.2, 0.0, 1.0)[:, None]  # 0 up to Z = 0.2, 1 from 0.4
    pos = flat + weight * (taco - flat)
    assert classify(pos).name == "flat"
    name, features = classify_cuts(pos)
    assert name == "taco" and features["station"] == 0.5, (name, features["station"])
    mirrored = pos * np.array([1.0, 1.0, -1.0])
    assert classify_cuts(mirrored).features["station"] == -0.5
    assert classify_cuts(flat).name == "flat"
