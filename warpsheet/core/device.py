"""The Warp device a run uses: checked against what Warp has, and the CPU thread count.

Importing this module loads Warp and sets its log level (module-load chatter off)."""

from __future__ import annotations

import os

import warp as wp

wp.config.log_level = wp.LOG_WARNING

from warpsheet.core.scene import SceneError  # noqa: E402


def check_device(name: str) -> str:
    """Refuse a device Warp does not have, naming what is there."""
    wp.init()
    available = [d.alias for d in wp.get_devices()]
    alias = "cuda:0" if name == "cuda" else name
    if alias not in available:
        raise SceneError(f"scene.device = {name!r}: not available here; available devices: {', '.join(available)}")
    return alias


def default_cpu_threads() -> int:
    return max(1, min(os.cpu_count() or 1, 8))
