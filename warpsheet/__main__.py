"""`python -m warpsheet` is the `warpsheet` command."""

import os
import signal
import sys


def _interrupt(signum, frame):
    raise KeyboardInterrupt


# SIGTERM from the very first line (cli.main installs the same for the command itself), and
# Ctrl-C or SIGTERM while the command line's modules load: exit 130 without a traceback.
signal.signal(signal.SIGTERM, _interrupt)
try:
    from warpsheet.cli import main
except KeyboardInterrupt:
    print("warpsheet: interrupted", file=sys.stderr)
    raise SystemExit(130) from None

try:
    code = main()
except KeyboardInterrupt:  # a second stop while the first was being handled
    print("warpsheet: interrupted", file=sys.stderr)
    code = 130
if code == 130:
    # Interrupted: everything is committed and the lock released by now. Leave without the
    # interpreter's shutdown, which exits by SIGINT (status -2, not 130) when the interrupt
    # landed inside code that Python ran through its own evaluation during imports.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(130)
raise SystemExit(code)
