"""Replaying kernel launches whose arguments repeat.

`wp.launch` packs every argument into C structures on each call, which costs about as much
as a kernel's work on the main job's 145-node sheet, whose step launches about 80 kernels
(docs/performance.md#the-main-jobs-step-on-the-cpu-launch-overhead).
A `Launcher` records a launch the first time it sees a kernel with given arguments
(`wp.launch(..., record_cmd=True)`) and replays that command when the same kernel comes with
the same arguments again: the same kernel on the same data, so the same results bit for bit.

Arguments match when arrays have the same address, shape, strides and type, and plain or
Warp scalars the same type and bits; anything else (a matrix, a struct) matches only itself
(the same object). A recorded command keeps its arguments alive, so an address or object
cannot be reused by something else while the command is kept; the oldest commands are
dropped past `capacity`.

A replay calls the kernel's entry point with the argument structure packed once. Warp's own
`Launch.launch()` re-packs that structure on each call (slower); it is used instead wherever
this shortcut's preconditions (Warp 1.20's CPU `Launch` layout, no CPU graph capture, one
thread per block) do not hold.

Only CPU launches are replayed: on CUDA a step is a captured graph already, and Warp's
deterministic (fixed-order scatter) launches keep per-launch state; there `Launcher` is
`wp.launch`.
"""

from __future__ import annotations

import ctypes
import threading

import warp as wp

CAPACITY = 256


def _array_key(a):
    return (a.ptr, a.shape, a.strides, id(a.dtype))  # dtypes are long-lived classes; id: a cheap hash


def _float_key(a):
    return a.hex()  # -0.0 and 0.0 differ, as they do to a kernel


def _scalar_key(a):
    value = a.value
    return (id(type(a)), value.hex() if isinstance(value, float) else value)


_KEYS = {
    wp.array: _array_key,
    int: lambda a: a,
    bool: lambda a: a,
    float: _float_key,
    **{t: _scalar_key for t in (wp.float64, wp.float32, wp.float16, wp.int32, wp.int64, wp.uint32, wp.uint64)},
}


def _arg_key(a):
    """What identifies an argument's value for a kernel: see the module docstring."""
    key = _KEYS.get(type(a))
    return key(a) if key is not None else ("object", id(a))


def _direct_replay(command):
    """A callable that runs the recorded CPU `command` with its argument structure packed once,
    or None where the command's layout is not the one this relies on (then `command.launch()`)."""
    try:
        from warp._src.context import _get_apic_capture_for_device

        kernel, params, hooks = command.kernel, command.params, command.hooks
        if command.block_dim != 1 or command.adjoint or len(params) != len(kernel.adj.args) + 1:
            return None
        fields = [(arg.label, type(value)) for arg, value in zip(kernel.adj.args, params[1:])]
        args = type("ReplayArgs", (ctypes.Structure,), {"_fields_": fields})()
        for (name, _), value in zip(fields, params[1:]):
            setattr(args, name, value)
        forward, bounds_ref, args_ref, device = (
            hooks.forward,
            ctypes.byref(params[0]),
            ctypes.byref(args),
            command.device,
        )
    except (AttributeError, ImportError, TypeError, ValueError):
        return None

    def replay():
        if _get_apic_capture_for_device(device) is not None:
            command.launch()  # a CPU graph capture records the launch instead
        else:
            forward(bounds_ref, args_ref)

    replay.keep = (command, args)  # the structure points into these
    return replay


class Launcher:
    """`launcher(kernel, dim, inputs)` is `wp.launch(kernel, dim=dim, inputs=inputs, device=device)`,
    replayed from a recorded command when the same kernel and arguments come again.
    Safe to call from several threads (the pair-symmetric Stokeslet sum launches from two)."""

    def __init__(self, device, capacity: int = CAPACITY):
        self.device = wp.get_device(device)
        self.capacity = int(capacity)
        self._replay_here = self.device.is_cpu
        self._commands: dict = {}
        self._lock = threading.Lock()  # for recording; a lookup is one dict.get (atomic)
        self.recorded = 0  # commands recorded so far (tests and benchmarks read it)

    def __call__(self, kernel, dim, inputs) -> None:
        if not self._replay_here:
            wp.launch(kernel, dim=dim, inputs=list(inputs), device=self.device)
            return
        if type(dim) is list:
            dim = tuple(dim)
        key = (id(kernel), dim, *map(_arg_key, inputs))
        replay = self._commands.get(key)
        if replay is None:
            replay = self._record(key, kernel, dim, inputs)
        replay()

    def _record(self, key, kernel, dim, inputs):
        command = wp.launch(kernel, dim=dim, inputs=list(inputs), device=self.device, record_cmd=True)
        # A launch of size 0 records nothing (and runs nothing).
        replay = _nothing if command is None else (_direct_replay(command) or command.launch)
        with self._lock:
            # The command holds the kernel and the arguments: their ids and addresses cannot be
            # reused by other objects while the entry is kept. Past capacity the oldest goes.
            self._commands[key] = replay
            self.recorded += 1
            while len(self._commands) > self.capacity:
                del self._commands[next(iter(self._commands))]
        return replay


def _nothing():
    pass
