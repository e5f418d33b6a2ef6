"""`python -m warpsheet` is the `warpsheet` command."""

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

raise SystemExit(main())
