"""The `warpsheet` command: `python -m warpsheet` and the installed script both run `entry`."""

import os
import signal
import sys


def _exit_interrupted(say_so: bool) -> None:
    # Everything is committed and the lock released by now. Leave without the interpreter's
    # shutdown, which exits by SIGINT (status -2, not 130) when the interrupt landed inside
    # code that Python ran through its own evaluation during imports.
    if say_so:  # a command that returns 130 has said so, naming its file
        print("warpsheet: interrupted", file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(130)


def entry() -> int:
    # SIGTERM from the very first line (cli.main installs the same for the command itself), and
    # Ctrl-C or SIGTERM while the command line's modules load: exit 130 without a traceback.
    from warpsheet.core import interrupts  # light: signal, threading, importlib

    signal.signal(signal.SIGTERM, interrupts.raise_interrupt)
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # an ignored Ctrl-C stays ignored
        signal.signal(signal.SIGINT, interrupts.raise_interrupt)
    try:
        interrupts.hold_interrupts_in_extension_imports()  # else a stop during SciPy's or h5py's load can be lost
        from warpsheet.cli import main
        interrupts.check_pending()
    except KeyboardInterrupt:
        _exit_interrupted(say_so=True)
    try:
        code = main()
    except KeyboardInterrupt:  # a second stop while the first was being handled
        _exit_interrupted(say_so=True)
    if code == 130:
        _exit_interrupted(say_so=False)
    if interrupts.pending is not None:  # a stop lost after the last check: the command was interrupted
        _exit_interrupted(say_so=True)
    return code


if __name__ == "__main__":
    raise SystemExit(entry())
