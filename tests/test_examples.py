"""The user examples of examples/ run as a user runs them, on small meshes: each writes what
it says and prints a result that follows from the physics it shows."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name: str, *args: str) -> str:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args], capture_output=True, text=True, env=env, timeout=600
    )
    assert done.returncode == 0, f"{name}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"
    return done.stdout


def test_the_stability_example_finds_the_unstable_modes_of_a_flexible_sheet(tmp_path):
    text = run_example("stability.py", "--n", "4", "--k", "4", "--out", str(tmp_path))
    rates = [float(m) for m in re.findall(r"^\s+\d+ \S+\s+([+-]\d\.\d+)", text, flags=re.M)]
    assert len(rates) == 4 and rates == sorted(rates, reverse=True)
    assert rates[0] > 0  # Ca = 0.2, KB = 1e-3 wrinkles: its flat state is unstable
    assert (tmp_path / "stability.h5").is_file() and (tmp_path / "modes.png").is_file()


def test_the_continuation_example_finds_both_folds_of_the_s_curve(tmp_path):
    text = run_example("continuation.py", "--n", "3", "--ca", "0.3", "0.4", "--out", str(tmp_path))
    folds = {
        kind: (float(ca), float(l))
        for kind, ca, l in re.findall(r"^\s+(max|min) at Ca = (\S+) \+- \S+, l = (\S+)$", text, flags=re.M)
    }
    assert set(folds) == {"max", "min"}
    assert folds["min"][0] < folds["max"][0]  # bistable between the folds
    assert folds["min"][1] > folds["max"][1]  # the compact branch ends below the stretched one
    assert (tmp_path / "branch.h5").is_file() and (tmp_path / "branch.png").is_file()


def test_the_shapes_example_runs_every_scene_and_chains_the_starts(tmp_path):
    text = run_example(
        "shapes.py", "--set", "mesh.n=3", "--set", "strain=0.3", "--out", str(tmp_path), "--docs", str(tmp_path)
    )
    scenes = sorted(p.stem for p in (EXAMPLES / "shapes").glob("*.toml"))
    assert sorted(line.split(":")[0].strip() for line in text.splitlines()) == scenes
    for name in scenes:
        assert all((tmp_path / f"{name}{suffix}").is_file() for suffix in (".h5", ".usdc", ".png"))
    for start, scene in (("folded", "roll"), ("stretched", "roll-attempt")):  # each starts from the other's end
        with h5py.File(tmp_path / f"{start}.h5") as f, h5py.File(tmp_path / f"{scene}.h5") as g:
            end, first = f["trajectory/positions"][-1], g["trajectory/positions"][0]
        first, end = first - first.mean(axis=0), end - end.mean(axis=0)
        np.testing.assert_allclose(first[:, [0, 2]], end[:, [0, 2]], rtol=0, atol=1e-12)  # in-plane: the same
        assert 0 < np.abs(first[:, 1] - end[:, 1]).max() < 0.05  # out of plane: the scene's own small noise added
