"""The atomic commit that makes a killed run leave a readable run file.

HDF5 is not crash-safe: a process killed while the library writes metadata (a
dataset resize, an attribute) can leave a file that no longer opens. So a run
file is never modified in place: `atomic_update` copies the committed file to a
hidden temporary beside it, makes the changes there, closes and fsyncs it, and
`os.replace`s it over the run file, which is atomic on POSIX. A kill at any
moment leaves either the previous commit or the new one; a stale temporary is
removed by the next resume (`stale_temporaries`). The copy is checked to hold plain
data (`safety.check_plain_hdf5`) before anything is written to it: a dataset with
external storage would otherwise write into whatever file it names. The temporary has a
random name and is created as `safeopen` creates every output (never through a link); the
committed file keeps the mode of the file it replaces.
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

from warpsheet.io import safeopen
from warpsheet.io.errors import RunFileError, StorageError
from warpsheet.io.safety import check_plain_hdf5


def _temporary(path: Path) -> Path:
    # The pid tells a resume whose temporary it is; the random part makes the name unguessable.
    tmp = safeopen.temporary_name(path, "commit")
    return tmp.with_name(tmp.name + ".h5")


def stale_temporaries(path: Path) -> list[Path]:
    """Temporaries of `path` left by commits that were killed (their process is gone)."""
    pattern = re.compile(rf"\.{re.escape(path.name)}\.commit-(\d+)(?:\.[0-9a-f]+)?\.h5")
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


# Run files up to this size are committed through memory: HDF5 edits an in-memory copy and
# the result is written out with plain os.write, so a full disk is a clean OSError before the
# rename. (HDF5 writing to a full disk itself fails on close, leaves its library in a state
# that crashed the interpreter at exit: measured, docs/reports/faults.md.) Larger files are edited in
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
    mode = safeopen.target_mode(path)  # a private (0600) run file stays private
    handle = fd = None
    try:
        _check_room(path, size + new_bytes + COMMIT_SLACK_BYTES)
        if size + new_bytes <= IN_MEMORY_BYTES:
            buffer = io.BytesIO() if create else io.BytesIO(path.read_bytes())
            f = h5py.File(buffer, "w" if create else "r+")
        else:
            # HDF5 edits the temporary through the descriptor we created, never by its name: a name
            # can be swapped for a link between two opens, a descriptor cannot.
            buffer = None
            fd = safeopen.create_exclusive(tmp)
            handle = os.fdopen(fd, "r+b")
            with open(path, "rb") as source:
                shutil.copyfileobj(source, handle, 2**22)
            handle.flush()
            f = h5py.File(handle, "r+")
        if not create:
            try:
                check_plain_hdf5(f, str(path))
            except BaseException:
                f.close()
                raise
        with f:
            yield f
        if buffer is not None:
            # Created by this process alone (O_EXCL | O_NOFOLLOW): nothing planted at its name is written.
            fd = safeopen.create_exclusive(tmp)
            try:
                _write_file(
                    fd, buffer.getbuffer(), mode
                )  # fsyncs: the data must be on disk before the name points at it
            finally:
                os.close(fd)
        else:
            handle.flush()
            safeopen.seal(handle.fileno(), mode)
            handle.close()
        safeopen.replace(tmp, path)  # ... and the new name too
    except BaseException as exc:
        if handle is not None:
            with contextlib.suppress(OSError):
                handle.close()
        if fd is not None:  # ours to remove; a name we could not create is someone else's
            with contextlib.suppress(OSError):
                tmp.unlink()
        if isinstance(exc, OSError):
            raise storage_error(path, exc, create) from None
        raise


def _check_room(path: Path, need: int) -> None:
    free = shutil.disk_usage(path.parent if str(path.parent) else ".").free
    if free < need:
        raise OSError(
            errno.ENOSPC,
            f"No space left on device (the commit needs about {need / 2**20:.1f} MiB, {free / 2**20:.1f} MiB are free)",
        )


def _write_file(fd: int, data, mode: int) -> None:
    """Write `data` to the new file open as `fd`, give it `mode` and fsync it; any failure is
    the file system's OSError."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]
    safeopen.seal(fd, mode)


def storage_error(path: Path, exc: OSError, create: bool = False) -> RunFileError:
    if "checksum" in str(exc).lower():  # a Fletcher-32 mismatch reading the copy: damage, not storage
        return RunFileError(
            f"run file '{path}': damaged data ({str(exc).splitlines()[0][:160]}); the file is unchanged"
        )
    reason = exc.strerror or str(exc) or type(exc).__name__
    state = "was not created" if create else "is intact at its last commit"
    return StorageError(
        f"run file '{path}': a commit failed ({reason}); the file {state} "
        "(free some space, then continue with warpsheet run --resume)"
        if not create
        else f"run file '{path}': could not be written ({reason}); the file {state}"
    )
