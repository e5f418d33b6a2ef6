"""The `warpsheet` command: `python -m warpsheet` and the installed script both run `entry`."""

import os
import signal
import sys


def _interrupt(signum, frame):
    raise KeyboardInterrupt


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
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        from warpsheet.core.interrupts import hold_interrupts_in_extension_imports

        hold_interrupts_in_extension_imports()  # else a stop during SciPy's or h5py's load can be lost
        from warpsheet.cli import main
    except KeyboardInterrupt:
        _exit_interrupted(say_so=True)
    try:
        code = main()
    except KeyboardInterrupt:  # a second stop while the first was being handled
        _exit_interrupted(say_so=True)
    if code == 130:
        _exit_interrupted(say_so=False)
    return code


if __name__ == "__main__":
    raise SystemExit(entry())
