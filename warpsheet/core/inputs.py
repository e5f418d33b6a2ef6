"""Reading an input file without trusting what it is: a FIFO would block the read forever and
/dev/zero would never end, so an input is opened without blocking, must be a regular file,
and is read only up to a size limit."""

from __future__ import annotations

import os
import stat

KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def file_kind(mode: int) -> str:
    """What a file that is not a regular file is, from its st_mode ("a FIFO (named pipe)", ...)."""
    return next((name for test, name in KINDS if test(mode)), "not a regular file")


class NotReadable(ValueError):
    """An input that is not a regular file, or is larger than allowed (the message says which)."""


def read_regular(path, limit: int) -> bytes:
    """The bytes of the regular file `path`, at most `limit` of them, else NotReadable; a
    missing or unreadable file is the OSError of the open."""
    # O_NONBLOCK: opening a FIFO for reading returns at once instead of waiting for a writer.
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(path, flags)
    try:
        info = os.fstat(fd)  # of what was opened, not of a name that may have changed since
        if not stat.S_ISREG(info.st_mode):
            raise NotReadable(f"is {file_kind(info.st_mode)}, not a regular file")
        if info.st_size > limit:
            raise NotReadable(f"{info.st_size} bytes, more than the {_size(limit)} allowed")
        chunks, left = [], limit + 1
        while left > 0:
            chunk = os.read(fd, min(left, 2**24))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        data = b"".join(chunks)
        if len(data) > limit:  # grew while we read
            raise NotReadable(f"more than the {_size(limit)} allowed")
        return data
    finally:
        os.close(fd)


def _size(n: int) -> str:
    return f"{n // 2**20} MiB" if n >= 2**20 else f"{n} bytes"
