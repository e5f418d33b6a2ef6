"""Compiling ahead: warpsheet.core.kernel_loading (which modules a cache lacks, the parallel
load) and the `warpsheet warmup` command, each on a fresh Warp kernel cache."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time

import pytest
import warp as wp
from warp._src import build as warp_build

import warpsheet as ws
from warpsheet.cli import main
from warpsheet.core import kernel_loading
from warpsheet.core.model import Model
from warpsheet.core.scene import Scene


@contextlib.contextmanager
def fresh_kernel_cache(path):
    """Point Warp's kernel cache at `path` for the block (modules loaded before stay loaded)."""
    saved = wp.config.kernel_cache_dir
    warp_build.init_kernel_cache(str(path))
    try:
        yield wp.config.kernel_cache_dir
    finally:
        warp_build.init_kernel_cache(saved)


def fresh_kernels(salt: float) -> list:
    """Three small kernels whose modules this process has never loaded (the salt is part of
    their code, so of their module hashes): a module loaded already would not compile again."""

    def make(scale):
        @wp.kernel(enable_backward=False, module="unique")
        def shifted(x: wp.array(dtype=wp.float64)):
            i = wp.tid()
            x[i] = x[i] * wp.float64(scale) + wp.float64(salt)

        return shifted

    return [make(scale) for scale in (1.0, 2.0, 3.0)]


def test_uncached_lists_what_compiles_and_load_compiles_it(cpu, tmp_path):
    salt = time.time_ns() % 1_000_003 + 0.5
    kernels = fresh_kernels(salt)
    modules = kernel_loading.modules_of(kernels)
    assert len(modules) == 3
    with fresh_kernel_cache(tmp_path) as cache:
        assert kernel_loading.uncached(modules, cpu) == modules
        loaded = []
        kernel_loading.load(modules, cpu, workers=2, on_loaded=loaded.append)
        assert sorted(map(id, loaded)) == sorted(map(id, modules))  # each reported once
        assert kernel_loading.uncached(modules, cpu) == []
        assert len([d for d in os.listdir(cache) if d.startswith("wp_")]) == len(modules)
    x = wp.array([1.0, 2.0], dtype=wp.float64)
    wp.launch(kernels[1], dim=2, inputs=[x])  # the loaded module runs
    assert list(x.numpy()) == [2.0 + salt, 4.0 + salt]


def test_model_kernels_are_only_the_scenes_terms(cpu):
    def kernels(model):
        return {id(k): k for k in model.kernels()}

    stiff = Model([Scene()], ws.disc(2), cpu, load=False)
    no_lj = Model([Scene(kb=1e-3, phi0=0.0)], ws.disc(2), cpu, load=False)
    full = Model([Scene(kb=1e-3)], ws.disc(2), cpu, load=False)
    assert set(kernels(no_lj)) - set(kernels(stiff)) == {id(no_lj.term("bending").kernels.forces)}
    assert set(kernels(full)) - set(kernels(no_lj)) == {id(full.term("repulsion").kernels.forces)}
    names = {k.key for k in kernels(full).values()}
    assert not any("energy" in n or "stats" in n for n in names)  # no diagnostics
    f32 = Model([Scene(kb=1e-3, precision="float32")], ws.disc(2), cpu, load=False)
    assert not set(map(id, f32.kernels())) & set(
        map(id, Model([Scene(kb=1e-3)], ws.disc(2), cpu, load=False).kernels())
    )


def warmup(argv, cache, cwd):
    """`python -m warpsheet warmup ARGV` with its own kernel cache (a process of its own: modules
    this test process loaded already would not be compiled into the fresh cache)."""
    return subprocess.run(
        [sys.executable, "-m", "warpsheet", "warmup", *argv],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, "WARP_CACHE_PATH": str(cache), "PYTHONPATH": os.getcwd()},
    )


def test_warmup_compiles_a_scene_once_and_then_only_counts(tmp_path):
    scene = tmp_path / "small.toml"
    scene.write_text('kb = 1e-3\nphi0 = 0.0\nintegrator = "rk4"\n[mesh]\nn = 3\n')
    first = warmup([str(scene), "--quiet"], tmp_path / "cache", tmp_path)
    second = warmup([str(scene), "--quiet"], tmp_path / "cache", tmp_path)
    assert first.returncode == 0 and second.returncode == 0, first.stderr + second.stderr
    # flexible sheet without repulsion, RK4: 4 Stokeslet, flow, elastic, bending, 4 integrator modules
    assert "11 kernel modules" in first.stderr and "0 already cached, 11 to compile" in first.stderr
    assert "11 already cached, 0 to compile" in second.stderr
    cache = tmp_path / "cache" / wp.config.version
    assert f"kernel cache: {cache}" in second.stderr
    assert len([d for d in os.listdir(cache) if d.startswith("wp_")]) == 11


@pytest.mark.parametrize(
    "argv",
    [
        ["warmup", "--precision", "float16"],
        ["warmup", "--workers", "-1"],
        ["warmup", "--no-such-flag"],
    ],
)
def test_warmup_refuses_bad_flags(argv, capsys):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    assert "warmup" in capsys.readouterr().err


def test_warmup_refuses_bad_flags_before_warp_loads(tmp_path):
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from warpsheet.cli import main; rc = main(['warmup', "
            "'--set', 'ca=1']); print('warp' in sys.modules); sys.exit(rc)",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": os.getcwd()},
    )
    assert done.returncode == 2
    assert "--set: give scene files" in done.stderr
    assert done.stdout.strip() == "False"  # refused without loading Warp (a speed claim: benchmarks/first_hour.py)
