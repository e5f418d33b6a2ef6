"""The Warp device a run uses: checked against what Warp has, and the CPU thread count.

Importing this module loads Warp and sets its log level (module-load chatter off)."""

from __future__ import annotations

import os
import sys
import tempfile

import warp as wp

wp.config.log_level = wp.LOG_WARNING

from warpsheet.core.scene import SceneError  # noqa: E402

# Warp's native start-up prints this when a machine has no GPU driver; a CPU run did not ask for one.
NO_DRIVER_WARNING = b"Could not find or load the NVIDIA CUDA driver"


def init_warp(device: str = "cpu") -> None:
    """Start Warp. For a CPU device, the native line about a missing CUDA driver is dropped (it is
    printed by C code, so stderr is caught at the file descriptor); everything else passes through."""
    if device.startswith("cuda"):
        wp.init()
        return
    with tempfile.TemporaryFile() as caught:
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            os.dup2(caught.fileno(), 2)
            wp.init()  # a no-op (and silent) once Warp has started
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
        caught.seek(0)
        kept = [line for line in caught.read().splitlines(keepends=True) if NO_DRIVER_WARNING not in line]
    if kept:
        sys.stderr.write(b"".join(kept).decode(errors="replace"))


def check_device(name: str) -> str:
    """Refuse a device Warp does not have, naming what is there."""
    init_warp(name)
    available = [d.alias for d in wp.get_devices()]
    alias = "cuda:0" if name == "cuda" else name
    if alias not in available:
        raise SceneError(f"scene.device = {name!r}: not available here; available devices: {', '.join(available)}")
    return alias


def default_cpu_threads() -> int:
    return max(1, min(os.cpu_count() or 1, 8))
