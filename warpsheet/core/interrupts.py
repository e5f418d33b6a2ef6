"""Ctrl-C and SIGTERM held back while code that would lose them runs.

Python raises KeyboardInterrupt wherever the main thread happens to be. When that is
the initialisation of a Cython extension module (NumPy's random, SciPy, h5py), it lands
in the module's ABC registration, which clears the error: the stop is lost and the run
goes on to the end. USD's C++ module loader prints such a stop as a traceback and leaves
pxr half loaded. Held back, the signal is raised again as soon as that code is done, in
warpsheet's own code, which turns it into exit 130.

A stop can also land in a weakref callback or a finaliser, which Python runs wherever
garbage is collected and whose exceptions it discards ("Exception ignored in ...").
The command's handler (`raise_interrupt`) therefore remembers each stop until the
command has handled it, and the run loop asks (`check_pending`) once per frame: a lost
stop is raised again there.

    hold_interrupts_in_extension_imports()   # the command line does this first
    signal.signal(signal.SIGTERM, raise_interrupt)
    with interrupts_held():
        import pxr.Usd
    check_pending()                          # in loops: raise a stop that was lost
"""

from __future__ import annotations

import contextlib
import signal
import threading
from importlib.machinery import ExtensionFileLoader

HELD_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_depth = 0  # nesting of interrupts_held() in the main thread
_held: list[int] = []  # signals that came while held, in order
pending: int | None = None  # the last stop raise_interrupt raised and nobody has handled yet


# Code whose exceptions Python discards with an "Exception ignored in ..." traceback on stderr:
# importlib's module-lock weakref callback (it runs when a lock is collected, mid-import).
DISCARDING_CODE = {("<frozen importlib._bootstrap>", "cb")}


def discards_exceptions(frame) -> bool:
    """True when `frame` runs where a raised exception would be printed and dropped: a
    finaliser (`__del__`) or one of DISCARDING_CODE."""
    if frame is None:
        return False
    code = frame.f_code
    return code.co_name == "__del__" or (code.co_filename, code.co_name) in DISCARDING_CODE


def raise_interrupt(signum, frame):
    """The command's SIGINT and SIGTERM handler: KeyboardInterrupt, remembered as `pending`
    until `handled()`, so that one discarded where it landed is raised again by `check_pending`.
    Where it would be discarded with a traceback on stderr, it is only remembered."""
    global pending
    pending = signum
    if discards_exceptions(frame):
        return  # the next check_pending raises it, in warpsheet's own code
    raise KeyboardInterrupt


def check_pending() -> None:
    """Raise KeyboardInterrupt for a stop that came and was lost (a no-op without one)."""
    global pending
    if pending is not None:
        pending = None
        raise KeyboardInterrupt


def handled() -> None:
    """The command has acted on the stop (exit 130 follows): nothing is pending any more."""
    global pending
    pending = None


def _hold(signum, frame):
    _held.append(signum)


@contextlib.contextmanager
def interrupts_held():
    """Run the body with SIGINT and SIGTERM recorded, not acted on; act on the first after it.

    Only signals with a Python handler are held: one ignored or left at the system default
    keeps that meaning. Nested uses hold until the outermost ends."""
    global _depth
    if threading.current_thread() is not threading.main_thread():
        yield  # Python runs signal handlers in the main thread only: no stop can land here
        return
    outermost = _depth == 0
    previous = {}
    if outermost:
        for signum in HELD_SIGNALS:
            if callable(signal.getsignal(signum)):
                previous[signum] = signal.signal(signum, _hold)
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if outermost:
            first = _held[0] if _held else None
            _held.clear()
            for signum, handler in previous.items():
                signal.signal(signum, handler)
            if first is not None:
                signal.raise_signal(first)


def hold_interrupts_in_extension_imports() -> None:
    """Make every later import of an extension module run its initialisation with interrupts
    held (for the whole process; calling it again changes nothing)."""
    if getattr(ExtensionFileLoader.create_module, "holds_interrupts", False):
        return
    create_module, exec_module = ExtensionFileLoader.create_module, ExtensionFileLoader.exec_module

    def create_module_held(self, spec):  # single-phase modules initialise here
        with interrupts_held():
            return create_module(self, spec)

    def exec_module_held(self, module):  # multi-phase ones (Cython 3) here
        with interrupts_held():
            exec_module(self, module)

    create_module_held.holds_interrupts = exec_module_held.holds_interrupts = True
    ExtensionFileLoader.create_module = create_module_held
    ExtensionFileLoader.exec_module = exec_module_held
