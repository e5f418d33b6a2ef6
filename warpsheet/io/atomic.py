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
import os
import re
import shutil
from pathlib import Path

import h5py

from warpsheet.io.errors import StorageError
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


@contextlib.contextmanager
def atomic_update(path, create: bool = False):
    """Yield an h5py.File holding a copy of the run file (a new, empty file if `create`);
    when the block ends without an exception, it replaces the run file atomically.
    On an exception the run file is untouched and the copy removed; an OSError of the file
    system (disk full, quota, file-size limit) comes out as a StorageError that says so."""
    path = Path(path)
    tmp = _temporary(path)
    try:
        if create:
            f = h5py.File(tmp, "w")
        else:
            shutil.copyfile(path, tmp)
            f = h5py.File(tmp, "r+")
            try:
                check_plain_hdf5(f, str(path))
            except BaseException:
                f.close()
                raise
        with f:
            yield f
        _fsync(tmp)  # the data must be on disk before the name points at it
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


def storage_error(path: Path, exc: OSError, create: bool = False) -> StorageError:
    reason = exc.strerror or str(exc) or type(exc).__name__
    state = "was not created" if create else "is intact at its last commit"
    return StorageError(f"run file '{path}': a commit failed ({reason}); the file {state} "
                        "(free some space, then continue with warpsheet run --resume)" if not create else
                        f"run file '{path}': could not be written ({reason}); the file {state}")
