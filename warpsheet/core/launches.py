"""Replaying kernel launches whose arguments repeat.

`wp.launch` packs every argument into C structures on each call: about 25 us of Python per
launch on this project's CPU when idle (70 us with the machine loaded), against 5 to 100 us of
work for a kernel on the main job's 145-node sheet, whose step launches about 80 kernels.
A `Launcher` records a launch the first time it sees a kernel with given arguments
(`wp.launch(..., record_cmd=True)`) and replays that command when the same kernel comes with
the same arguments again: the same kernel on the same data, so the same results bit for bit.

Arguments match when arrays have the same address, shape, strides and type, and plain or
Warp scalars the same type and bits; anything else (a matrix, a struct) matches only itself
(the same object). A recorded command keeps its arguments alive, so an address or object
cannot be reused by something else while the command is kept; the oldest commands are
dropped past `capacity`.

Only CPU launches are replayed: on CUDA a step is a captured graph already, and Warp's
deterministic (fixed-order scatter) launches keep per-launch state; there `Launcher` is
`wp.launch`.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import warp as wp

CAPACITY = 256


def _arg_key(a):
    if isinstance(a, wp.array):
        return ("array", a.ptr, a.shape, a.strides, a.dtype)
    if isinstance(a, bool | int):
        return (type(a), a)
    if isinstance(a, float):
        return (float, a.hex())  # hex: -0.0 and 0.0 differ, as they do to a kernel
    value = getattr(a, "value", None)
    if isinstance(value, float):  # a Warp scalar (wp.float64(...))
        return (type(a), value.hex())
    if isinstance(value, int):
        return (type(a), value)
    return ("object", id(a))


class Launcher:
    """`launcher(kernel, dim, inputs)` is `wp.launch(kernel, dim=dim, inputs=inputs, device=device)`,
    replayed from a recorded command when the same kernel and arguments come again.
    Safe to call from several threads (the pair-symmetric Stokeslet sum launches from two)."""

    def __init__(self, device, capacity: int = CAPACITY):
        self.device = wp.get_device(device)
        self.capacity = int(capacity)
        self._commands: OrderedDict = OrderedDict()
        self._lock = threading.Lock()
        self.recorded = 0  # commands recorded so far (tests and benchmarks read it)

    def __call__(self, kernel, dim, inputs) -> None:
        if not self.device.is_cpu:
            wp.launch(kernel, dim=dim, inputs=list(inputs), device=self.device)
            return
        dim = tuple(dim) if isinstance(dim, tuple | list) else (int(dim),)
        if 0 in dim:
            return  # wp.launch does nothing either
        key = (id(kernel), dim, tuple(_arg_key(a) for a in inputs))
        with self._lock:
            command = self._commands.get(key)
            if command is not None:
                self._commands.move_to_end(key)
        if command is None:
            command = wp.launch(kernel, dim=dim, inputs=list(inputs), device=self.device, record_cmd=True)
            with self._lock:
                # The command holds the kernel (its id cannot be reused while the entry is kept).
                self._commands[key] = command
                self.recorded += 1
                while len(self._commands) > self.capacity:
                    self._commands.popitem(last=False)
        command.launch()
