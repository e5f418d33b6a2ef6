"""Outputs that cannot be redirected: how every file warpsheet writes is opened.

On a shared machine (or in a directory someone else can write to) a name in the output
directory may already be a symbolic link, a FIFO or a device when the output is written.
So no output is opened by its final name: it is written to a temporary beside it with a
random name, created with O_CREAT | O_EXCL | O_NOFOLLOW (it cannot be a link or an existing
file someone planted) and mode 0600, given the mode it will have (the replaced file's, else
the usual 0666 less the umask), fsynced, and renamed over the final name. A rename replaces a
link itself and never writes through it. The final name may be nothing, or with `overwrite`
a regular file or a link to one (the link is replaced, its target left alone); anything else
(a dangling link, a directory, a FIFO, a device, a socket) is refused naming the path.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import stat
from pathlib import Path

from warpsheet.core.inputs import file_kind
from warpsheet.core.scene import SceneError
from warpsheet.io.errors import StorageError

NAME_MAX = 255  # bytes of one path component on the common file systems


def path_problem(path) -> str | None:
    """Why `path` cannot name a file at all (not UTF-8, a component over NAME_MAX bytes), or None."""
    text = os.fspath(path)
    try:
        data = text.encode("utf-8")
    except UnicodeEncodeError:
        return "is not valid UTF-8 (give the name in UTF-8)"
    longest = max((len(part) for part in data.split(b"/")), default=0)
    if longest > NAME_MAX:
        return f"has a name of {longest} bytes; at most {NAME_MAX} are allowed"
    return None


def shown(path) -> str:
    """The path as text that prints on any terminal (undecodable bytes escaped)."""
    return os.fspath(path).encode("utf-8", "backslashreplace").decode("utf-8")


def check_output(path, overwrite: bool, what: str = "output") -> None:
    """Refuse an output name that may not be written: see the module docstring. A SceneError
    (one line, exit 2) names the path and what is allowed."""
    path = Path(path)
    where = f"{what} '{shown(path)}'"
    problem = path_problem(path)
    if problem:
        raise SceneError(f"{where}: {problem}")
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise SceneError(f"{where}: cannot be checked ({exc.strerror})") from None
    if stat.S_ISLNK(info.st_mode):
        try:
            target = os.stat(path)
        except OSError:
            raise SceneError(
                f"{where}: is a symbolic link to nothing ({shown(os.readlink(path))}); "
                "warpsheet never writes through a link: remove it"
            ) from None
        if not stat.S_ISREG(target.st_mode):
            raise SceneError(
                f"{where}: is a symbolic link to {file_kind(target.st_mode)}; only a regular file "
                "(or nothing) may be replaced"
            )
        if not overwrite:
            raise SceneError(
                f"{where}: exists (a symbolic link); pass --overwrite to replace the link itself "
                "(its target is never written)"
            )
        return
    if not stat.S_ISREG(info.st_mode):
        raise SceneError(f"{where}: is {file_kind(info.st_mode)}; only a regular file (or nothing) may be replaced")
    if not overwrite:
        raise SceneError(f"{where}: exists; pass --overwrite to replace it")


def default_mode() -> int:
    """The mode a plain open(path, "w") would give a new file: 0666 less the umask."""
    try:
        with open("/proc/self/status", "rb") as f:
            for line in f:
                if line.startswith(b"Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def target_mode(path) -> int:
    """The mode an output replacing `path` gets: the regular file's there (so a private 0600
    file stays private), else `default_mode`."""
    try:
        info = os.stat(path)
    except OSError:
        return default_mode()
    return stat.S_IMODE(info.st_mode) & 0o777 if stat.S_ISREG(info.st_mode) else default_mode()


def temporary_name(path: Path, tag: str = "tmp") -> Path:
    """A hidden name beside `path` that nobody can guess (64 random bits)."""
    return path.with_name(f".{path.name}.{tag}-{os.getpid()}.{secrets.token_hex(8)}")


def create_exclusive(path) -> int:
    """A new file at `path`, opened for reading and writing, mode 0600; fails if anything
    (a file, a link, dangling or not) is already there."""
    flags = os.O_RDWR | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    return os.open(path, flags, 0o600)


def seal(fd: int, mode: int) -> None:
    """Give the temporary open as `fd` its final mode and put its data on disk."""
    os.fchmod(fd, mode)
    os.fsync(fd)


def replace(tmp: Path, path: Path) -> None:
    """Rename the sealed temporary over `path` (checked again: only a regular file, a link or
    nothing may be there) and fsync the directory, so that the new name is on disk too."""
    info = _lstat(path)
    if info is not None and not (stat.S_ISREG(info.st_mode) or stat.S_ISLNK(info.st_mode)):
        raise SceneError(
            f"output '{shown(path)}': is now {file_kind(info.st_mode)}; only a regular file "
            "(or nothing) may be replaced"
        )
    os.replace(tmp, path)
    fsync_directory(path.parent)


def fsync_directory(directory: Path) -> None:
    dir_fd = os.open(directory if str(directory) else ".", os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def _lstat(path):
    try:
        return os.lstat(path)
    except FileNotFoundError:
        return None


@contextlib.contextmanager
def atomic_output(path, overwrite: bool = True, what: str = "output"):
    """Yield a binary file object; when the block ends without an exception its bytes
    replace `path` (see the module docstring); otherwise nothing is left behind. `overwrite`
    False also refuses an existing file."""
    path = Path(path)
    check_output(path, overwrite, what)
    existed = _lstat(path) is not None
    mode = target_mode(path)
    tmp = temporary_name(path)
    try:
        handle = os.fdopen(create_exclusive(tmp), "w+b")
        try:
            with handle:
                yield handle
                handle.flush()
                seal(handle.fileno(), mode)
            replace(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
    except OSError as exc:  # disk full, quota, a directory we may not write: one line, the old file kept
        state = "it is as it was" if existed else "nothing was created"
        raise StorageError(f"{what} '{shown(path)}': could not be written ({exc.strerror or exc}); {state}") from None


def write_bytes(path, data, overwrite: bool = True, what: str = "output") -> Path:
    """`data` committed to `path` as `atomic_output` does."""
    with atomic_output(path, overwrite, what) as f:
        f.write(data)
    return Path(path)


def save_figure(fig, path, **savefig_args) -> Path:
    """A matplotlib figure saved as `atomic_output` commits a file (the format from the suffix)."""
    path = Path(path)
    with atomic_output(path, True, "picture") as f:
        fig.savefig(f, format=path.suffix.lower().lstrip(".") or "png", **savefig_args)
    return path


@contextlib.contextmanager
def hdf5_output(path, what: str = "output"):
    """Yield a new h5py.File that replaces `path` as `atomic_output` commits a file; HDF5
    writes through the temporary's descriptor, never by a name."""
    import h5py

    with atomic_output(path, True, what) as handle, h5py.File(handle, "w") as f:
        yield f


def publish(source, path, what: str = "output") -> Path:
    """Copy `source` (written by a library that saves by name, in a private directory) to
    `path` as `atomic_output` commits a file."""
    with open(source, "rb") as f, atomic_output(path, True, what) as out:
        shutil.copyfileobj(f, out, 2**22)
    return Path(path)
