"""Ctrl-C and SIGTERM held back (warpsheet/core/interrupts.py): a stop that comes while code
that would swallow it runs is acted on right after, never lost."""

import signal
import sys
from importlib.machinery import ExtensionFileLoader

import pytest

from warpsheet.core import interrupts
from warpsheet.core.interrupts import hold_interrupts_in_extension_imports, interrupts_held


def _swallowing_code(sig=signal.SIGINT):
    """What a Cython module's ABC registration does with an exception: clears it."""
    try:
        signal.raise_signal(sig)
        sum(range(100))  # the handler has run by the end of this Python code
    except BaseException:
        pass
    return "done"


@pytest.fixture(autouse=True)
def python_handlers():
    """SIGINT raises KeyboardInterrupt and SIGTERM too, as under the command line."""

    def term(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, signal.default_int_handler), signal.signal(signal.SIGTERM, term)
    yield
    signal.signal(signal.SIGINT, previous[0])
    signal.signal(signal.SIGTERM, previous[1])
    assert interrupts._depth == 0 and interrupts._held == []
    interrupts.handled()


def test_unheld_the_swallowing_code_loses_the_stop():
    assert _swallowing_code() == "done"  # the reason this module exists


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_held_stop_is_raised_when_the_body_ends(sig):
    reached = []
    with pytest.raises(KeyboardInterrupt):
        with interrupts_held():
            reached.append(_swallowing_code(sig))
            reached.append("after")
    assert reached == ["done", "after"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers put back


def test_nested_holds_raise_once_at_the_outermost_end():
    order = []
    with pytest.raises(KeyboardInterrupt):
        with interrupts_held():
            with interrupts_held():
                signal.raise_signal(signal.SIGINT)
                signal.raise_signal(signal.SIGTERM)
            order.append("inner ended, still held")
    assert order == ["inner ended, still held"]


def test_without_a_stop_the_body_runs_and_nothing_is_raised():
    with interrupts_held():
        value = sum(range(10))
    assert value == 45


def test_an_ignored_signal_stays_ignored():
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with interrupts_held():
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_extension_module_initialisation_runs_held(monkeypatch):
    """The loader's two initialisation steps are wrapped: a stop that the module's own init
    would swallow comes out after it, once; a second call wraps nothing twice."""
    calls = []

    def swallowing_create(self, spec):
        calls.append("create")
        return _swallowing_code()

    def swallowing_exec(self, module):
        calls.append("exec")
        _swallowing_code()

    monkeypatch.setattr(ExtensionFileLoader, "create_module", swallowing_create)
    monkeypatch.setattr(ExtensionFileLoader, "exec_module", swallowing_exec)
    hold_interrupts_in_extension_imports()
    wrapped = ExtensionFileLoader.exec_module
    hold_interrupts_in_extension_imports()
    assert ExtensionFileLoader.exec_module is wrapped
    loader = ExtensionFileLoader("fake", "/nonexistent/fake.so")
    with pytest.raises(KeyboardInterrupt):
        loader.create_module(None)
    with pytest.raises(KeyboardInterrupt):
        loader.exec_module(None)
    assert calls == ["create", "exec"]


def test_a_stop_lost_in_a_weakref_callback_is_raised_at_the_next_check(monkeypatch):
    """A Ctrl-C that lands in a WeakValueDictionary callback is printed by Python as "Exception
    ignored" and discarded, so the run would go on to the end: the command's handler remembers
    the stop, and the run loop's check raises it."""
    import gc
    import weakref

    from warpsheet.core.interrupts import check_pending, handled, raise_interrupt

    signal.signal(signal.SIGINT, raise_interrupt)
    discarded = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: discarded.append(u.exc_type))  # "Exception ignored"

    class Thing:
        pass

    def callback(ref):
        signal.raise_signal(signal.SIGINT)
        sum(range(100))  # the handler runs here, inside the callback

    thing = Thing()
    ref = weakref.ref(thing, callback)
    del thing
    gc.collect()  # the callback ran; its KeyboardInterrupt was discarded
    assert ref() is None
    assert discarded == [KeyboardInterrupt]
    assert interrupts.pending == signal.SIGINT
    with pytest.raises(KeyboardInterrupt):
        check_pending()
    assert interrupts.pending is None
    check_pending()  # raised once only

    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)
    handled()  # the command acted on it: nothing is left to raise
    check_pending()


# -- a stop that lands where Python would print it and drop it ------------------------------


def _raise_signal_in(name: str, filename: str):
    """A function `name` compiled as if from `filename` that gets a SIGINT mid-way and returns."""
    namespace = {"signal": signal}
    source = f"def {name}():\n    signal.raise_signal(signal.SIGINT)\n    sum(range(100))\n    return 'done'\n"
    exec(compile(source, filename, "exec"), namespace)
    return namespace[name]


def test_importlibs_module_lock_callback_is_the_code_named_as_discarding():
    """The weakref callback that Python runs when a module lock is collected, mid-import (where a
    stop at start-up printed "Exception ignored in ... cb"), is the code DISCARDING_CODE names."""
    import importlib._bootstrap as bootstrap

    callbacks = {
        (c.co_filename, c.co_name)
        for c in bootstrap._get_module_lock.__code__.co_consts
        if hasattr(c, "co_name") and c.co_name == "cb"
    }
    assert callbacks and callbacks <= interrupts.DISCARDING_CODE


@pytest.mark.parametrize("name, filename", [("cb", "<frozen importlib._bootstrap>"), ("__del__", __file__)])
def test_a_stop_in_code_that_discards_exceptions_is_kept_for_the_next_check(name, filename):
    signal.signal(signal.SIGINT, interrupts.raise_interrupt)
    assert _raise_signal_in(name, filename)() == "done"  # not raised there (it would be printed and lost)
    assert interrupts.pending == signal.SIGINT
    with pytest.raises(KeyboardInterrupt):
        interrupts.check_pending()
    assert interrupts.pending is None


@pytest.mark.parametrize("name, filename", [("cb", __file__), ("run", "<frozen importlib._bootstrap>")])
def test_a_stop_anywhere_else_is_raised_where_it_lands(name, filename):
    signal.signal(signal.SIGINT, interrupts.raise_interrupt)
    with pytest.raises(KeyboardInterrupt):
        _raise_signal_in(name, filename)()
    assert interrupts.pending == signal.SIGINT
