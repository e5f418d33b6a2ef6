"""The `warpsheet` command line: one module per command group, flags they share in common.py.

Exit codes: 0 success, 2 bad input (one line, no traceback), 3 the run blew up,
130 interrupted (the run file keeps every frame written so far), 141 the reader of
stdout went away (`warpsheet info RUN.h5 | head`: no traceback).

Each handler imports the engine when it runs: the parser and the input checks
answer before Warp, SciPy, h5py's users or matplotlib load.
"""

from __future__ import annotations

import argparse
import signal
import threading

from warpsheet._version import __version__
from warpsheet.cli import continuation, pictures, run, stability, study, warmup
from warpsheet.cli.common import BAD_INPUT, log
from warpsheet.core import interrupts

COMMAND_GROUPS = (run, stability, pictures, study, continuation, warmup)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="warpsheet", description="Elastic sheets in viscous flow, on NVIDIA Warp.")
    p.add_argument("--version", action="version", version=f"warpsheet {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for group in COMMAND_GROUPS:
        group.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    # SIGTERM (a batch scheduler's stop) ends any command like Ctrl-C, from the first line on:
    # during start-up (imports, kernel compiles) too, exit 130 without a traceback.
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, interrupts.raise_interrupt) if main_thread else None
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except BAD_INPUT as exc:
        # A path given in bytes that are not UTF-8 must still print (escaped), not raise.
        log(f"warpsheet: error: {exc}".encode("utf-8", "backslashreplace").decode("utf-8"))
        return 2
    except KeyboardInterrupt:
        interrupts.handled()
        log("warpsheet: interrupted")  # `run` names its file and how to continue
        return 130
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
