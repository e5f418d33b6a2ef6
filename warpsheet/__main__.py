"""The `warpsheet` command: `python -m warpsheet` and the installed script both run `entry`."""

import os
import signal
import sys

BROKEN_PIPE = 141  # 128 + SIGPIPE, as 130 is 128 + SIGINT


def _exit_interrupted(say_so: bool) -> None:
    # Everything is committed and the lock released by now. Leave without the interpreter's
    # shutdown, which exits by SIGINT (status -2, not 130) when the interrupt landed inside
    # code that Python ran through its own evaluation during imports.
    try:
        if say_so:  # a command that returns 130 has said so, naming its file
            print("warpsheet: interrupted", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
    except BrokenPipeError:  # `| tee` got the same Ctrl-C and is gone: the stop still exits 130
        pass
    os._exit(130)


def _silence_output() -> None:
    """Point stdout and stderr at /dev/null: their reader has gone (`| head`), and the
    interpreter's own flush at exit must not fail again with a traceback."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    for stream in (sys.stdout, sys.stderr):
        try:
            os.dup2(devnull, stream.fileno())
        except (OSError, ValueError):
            pass
    os.close(devnull)


def _during_a_stop(exc: BaseException) -> bool:
    """True when `exc` was raised while a Ctrl-C or SIGTERM was being handled."""
    from warpsheet.core import interrupts

    while exc is not None:
        if isinstance(exc, KeyboardInterrupt):
            return True
        exc = exc.__context__
    return interrupts.pending is not None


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
    except BrokenPipeError as exc:
        _silence_output()
        if _during_a_stop(exc):
            _exit_interrupted(say_so=False)
        return BROKEN_PIPE
    if code == 130:
        _exit_interrupted(say_so=False)
    if interrupts.pending is not None:  # a stop lost after the last check: the command was interrupted
        _exit_interrupted(say_so=True)
    try:
        sys.stdout.flush()  # here, not at the interpreter's exit, where a failure prints a traceback
    except BrokenPipeError:
        _silence_output()
        return BROKEN_PIPE
    return code


if __name__ == "__main__":
    raise SystemExit(entry())
