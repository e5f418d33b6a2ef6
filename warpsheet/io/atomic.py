"""The atomic commit that makes a killed run leave a readable run file.

HDF5 is not crash-safe: a process killed while the library writes metadata (a
dataset resize, an attribute) can leave a file that no longer opens. So a run
file is never modified in place: `atomic_update` copies the committed file to a
hidden temporary beside it, makes the changes there, closes and fsyncs it, and
`os.replace`s it over the run file, which is atomic on POSIX. A kill at any
moment leaves either the previous commit or the new one; a stale temporary is
removed by the next resume (`stale_temporaries`). The copy is checked to hold plain
data (`safety.check_plain_hdf5`) before anything is written to it: a dataset with
external storage would otherwise write into whatever file it names.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import re
import shutil
from pathlib import Path

import h5py

from warpsheet.io.errors import RunFileError, StorageError
from warpsheet.io.safety import check_plain_hdf5


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.name}.commit-{os.getpid()}.h5")


def stale_temporaries(path: Path) -> list[Path]:
    """Temporaries of `path` left by commits that were killed (their process is gone)."""
    pattern = re.compile(rf"\.{re.escape(path.name)}\.commit-(\d+)\.h5")
    stale = []
    for entry in path.parent.iterdir() if path.parent.is_dir() else []:
        m = pattern.fullmatch(entry.name)
        if m and not _alive(int(m.group(1))):
            stale.append(entry)
    return stale


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# Run files up to this size are committed through memory: HDF5 edits an in-memory copy and
# the result is written out with plain os.write, so a full disk is a clean OSError before the
# rename. (HDF5 writing to a full disk itself fails on close, leaves its library in a state
# that crashed the interpreter at exit: measured, docs/faults.md.) Larger files are edited in
# an on-disk copy after a free-space check.
IN_MEMORY_BYTES = 512 * 2**20
# Room a commit asks for beyond the file and its new data (HDF5 metadata, a checkpoint).
COMMIT_SLACK_BYTES = 2**20


@contextlib.contextmanager
def atomic_update(path, create: bool = False, new_bytes: int = 0):
    """Yield an h5py.File holding a copy of the run file (a new, empty file if `create`);
    when the block ends without an exception, it replaces the run file atomically.
    On an exception the run file is untouched and the copy removed. A commit that the file
    system cannot take (too little free space for the copy and `new_bytes` more, disk full,
    quota, file-size limit) is a StorageError saying so, with the file as it was."""
    path = Path(path)
    tmp = _temporary(path)
    size = 0 if create else path.stat().st_size
    try:
        _check_room(path, size + new_bytes + COMMIT_SLACK_BYTES)
        if size + new_bytes <= IN_MEMORY_BYTES:
            buffer = io.BytesIO() if create else io.BytesIO(path.read_bytes())
            f = h5py.File(buffer, "w" if create else "r+")
        else:
            buffer = None
            shutil.copyfile(path, tmp)
            f = h5py.File(tmp, "r+")
        if not create:
            try:
                check_plain_hdf5(f, str(path))
            except BaseException:
                f.close()
                raise
        with f:
            yield f
        if buffer is not None:
            _write_file(tmp, buffer.getbuffer())  # fsyncs: the data must be on disk before the name points at it
        else:
            _fsync(tmp)
        os.replace(tmp, path)
        dir_fd = os.open(path.parent if str(path.parent) else ".", os.O_RDONLY)
        try:
            os.fsync(dir_fd)  # ... and the new name too
        finally:
            os.close(dir_fd)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError):
            raise storage_error(path, exc, create) from None
        raise


def _check_room(path: Path, need: int) -> None:
    free = shutil.disk_usage(path.parent if str(path.parent) else ".").free
    if free < need:
        raise OSError(errno.ENOSPC, f"No space left on device (the commit needs about {need / 2**20:.1f} MiB, "
                                    f"{free / 2**20:.1f} MiB are free)")


def _write_file(tmp: Path, data) -> None:
    """Write `data` to a new file `tmp` and fsync it; any failure is the file system's OSError."""
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)


def storage_error(path: Path, exc: OSError, create: bool = False) -> RunFileError:
    if "checksum" in str(exc).lower():  # a Fletcher-32 mismatch reading the copy: damage, not storage
        return RunFileError(f"run file '{path}': damaged data ({str(exc).splitlines()[0][:160]}); "
                            "the file is unchanged")
    reason = exc.strerror or str(exc) or type(exc).__name__
    state = "was not created" if create else "is intact at its last commit"
    return StorageError(f"run file '{path}': a commit failed ({reason}); the file {state} "
                        "(free some space, then continue with warpsheet run --resume)" if not create else
                        f"run file '{path}': could not be written ({reason}); the file {state}")
