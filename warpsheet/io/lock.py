"""One writer per run file: an exclusive lock a run, a resume or an overwrite holds for
the writer's whole life (`RunWriter`), so that two processes never commit over each
other's frames.

The lock is `flock` on a small side file that records the owner's pid and host (for the
error message). It lives in a lock directory, not beside the run file: a killed run must
leave nothing beside its run file but the commit temporary the next resume removes
(docs/reports/faults.md), and a lock beside it would outlive a SIGKILL. The lock file is named
after the run file's resolved path, so it is per machine; the directory is
`$WARPSHEET_LOCK_DIR` (point it at a shared filesystem whose flock works across hosts
to cover several machines and users) or a private `warpsheet-locks-UID` under the
temporary directory.

The kernel drops an flock when its process dies, so a killed writer's lock file blocks
no one: the next writer, of any user, takes it over and records its pid, host and user
there. So lock files are 0666 whatever the umask (anyone who may read one can hold its
flock anyway; what it holds is only who writes). A stale lock another user's umask or an
older version left unwritable to us is removed and made again, or, where the
directory's sticky bit forbids that, locked through a read-only descriptor. A lock held
by someone, one that cannot be read at all (0600, from an older version) and a lock
directory that cannot be written are one-line errors naming the lock and its owner.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import pwd
import socket
import stat
import tempfile
from pathlib import Path

from warpsheet.io.errors import RunFileError, RunFileLocked


def lock_directory() -> Path:
    configured = os.environ.get("WARPSHEET_LOCK_DIR")
    if configured:
        path = Path(configured)
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunFileError(
                f"lock directory '{_shown(path)}' (WARPSHEET_LOCK_DIR): cannot create it "
                f"({exc.strerror}); give a directory this user may write"
            ) from None
        return path
    path = Path(tempfile.gettempdir()) / f"warpsheet-locks-{os.getuid()}"
    with contextlib.suppress(FileExistsError):
        path.mkdir(mode=0o700)
    info = os.lstat(path)
    # A shared /tmp: someone else may have made this name first (as a symlink, or theirs).
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid():
        raise RunFileError(f"lock directory '{path}' is not a directory of this user; set WARPSHEET_LOCK_DIR")
    return path


def lock_path(run_file) -> Path:
    target = Path(run_file).resolve()
    digest = hashlib.sha256(str(target).encode()).hexdigest()[:24]
    return lock_directory() / f"{target.name[:80]}.{digest}.lock"


class RunLock:
    """An exclusive, non-blocking lock on `run_file`; `acquire` raises RunFileLocked naming
    the pid that holds it."""

    def __init__(self, run_file):
        self.run_file = Path(run_file)
        self.path = lock_path(self.run_file)
        self._fd: int | None = None
        self._ours = False

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> RunLock:
        if self._fd is not None:
            return self
        for _ in range(10):
            fd, ours = self._open()
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _holder(fd)
                os.close(fd)
                raise RunFileLocked(
                    f"run file '{self.run_file}': {holder} is writing it (lock {self.path}); "
                    "wait for it to end, or stop it first"
                ) from None
            except OSError as exc:
                os.close(fd)
                raise RunFileError(f"lock {self.path}: cannot lock it ({exc.strerror})") from None
            # The holder before us may have removed the file between our open and our flock:
            # then we hold a lock on a name nobody else sees, so try again.
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            if not ours:
                # Another user's lock, and no one holds it: its writer is gone. Make it ours;
                # a sticky directory keeps their name, and the flock on it is as good.
                try:
                    os.unlink(self.path)
                except OSError:
                    self._fd, self._ours = fd, False
                    return self
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n{self.run_file.resolve()}\n{socket.gethostname()}\n{os.geteuid()}\n".encode())
            self._fd, self._ours = fd, True
            return self
        raise RunFileLocked(f"run file '{self.run_file}': could not take its lock {self.path}")

    def _open(self) -> tuple[int, bool]:
        """The lock file, opened for writing (ours, or new), else read-only (another user's: an
        flock needs no write access); errors name the lock and its owner."""
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666)
            if os.fstat(fd).st_uid == os.geteuid():
                os.fchmod(fd, 0o666)  # whatever the umask: the next writer, any user, records itself
            return fd, True
        except PermissionError:
            pass
        except OSError as exc:
            raise RunFileError(f"lock {self.path}: cannot open it ({exc.strerror})") from None
        try:
            return os.open(self.path, os.O_RDONLY | os.O_NOFOLLOW), False
        except FileNotFoundError:
            raise RunFileError(
                f"lock directory '{_shown(self.path.parent)}': this user may not write it; "
                "set WARPSHEET_LOCK_DIR to a directory all writers may write"
            ) from None
        except OSError as exc:
            raise RunFileError(
                f"run file '{self.run_file}': its lock {self.path} belongs to {_owner(self.path)} "
                f"and cannot be read ({exc.strerror}); if no run of theirs writes this file, "
                "they can remove the lock"
            ) from None

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        if self._ours:
            with contextlib.suppress(OSError):
                os.unlink(self.path)  # while still holding it, so no one locks the old name after us
        os.close(fd)

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def _holder(fd: int) -> str:
    """Who holds the lock on `fd`, as its file says: pid, host and user."""
    try:
        lines = os.pread(fd, 4096, 0).decode(errors="replace").split("\n")
        pid = int(lines[0]) if lines[0].strip() else None
    except (OSError, ValueError):
        pid, lines = None, []
    host = lines[2].strip() if len(lines) > 2 and lines[2].strip() else None
    text = f"pid {pid}" if pid else "another process"
    if host and host != socket.gethostname():
        text += f" on {host}"
    try:
        uid = int(lines[3]) if len(lines) > 3 and lines[3].strip() else os.fstat(fd).st_uid
    except (OSError, ValueError):
        uid = os.geteuid()
    if uid != os.geteuid():
        text += f" of user {_user(uid)}"
    if pid and (host is None or host == socket.gethostname()) and not _alive(pid):
        # Its writer is gone: a child it started holds the flock, or someone took the lock over
        # without the right to record themselves.
        return f"another process (the lock names pid {pid}, which has ended)"
    return text


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # another user's process
    return True


def _owner(path: Path) -> str:
    try:
        return f"user {_user(os.lstat(path).st_uid)}"
    except OSError:
        return "another user"


def _user(uid: int) -> str:
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return f"uid {uid}"


def _shown(path: Path) -> str:
    return str(path).encode(errors="backslashreplace").decode()
