"""One writer per run file: an exclusive lock a run, a resume or an overwrite holds for
the writer's whole life (`RunWriter`), so that two processes never commit over each
other's frames.

The lock is `flock` on a small side file that holds the owner's pid (for the error
message). It lives in a lock directory, not beside the run file: a killed run must
leave nothing beside its run file but the commit temporary the next resume removes
(docs/faults.md), and a lock beside it would outlive a SIGKILL. The lock file is named
after the run file's resolved path, so it is per machine; the directory is
`$WARPSHEET_LOCK_DIR` (point it at a shared filesystem whose flock works across hosts
to cover several machines) or a private `warpsheet-locks-UID` under the temporary
directory. The kernel drops an flock when its process dies, so a stale lock never
blocks anyone.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import stat
import tempfile
from pathlib import Path

from warpsheet.io.errors import RunFileError, RunFileLocked


def lock_directory() -> Path:
    configured = os.environ.get("WARPSHEET_LOCK_DIR")
    if configured:
        path = Path(configured)
        path.mkdir(parents=True, exist_ok=True)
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

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> "RunLock":
        if self._fd is not None:
            return self
        for _ in range(10):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_pid(fd)
                os.close(fd)
                who = f"pid {holder}" if holder else "another process"
                raise RunFileLocked(f"run file '{self.run_file}': {who} is writing it (lock {self.path}); "
                                    "wait for it to end, or stop it first") from None
            # The holder before us may have removed the file between our open and our flock:
            # then we hold a lock on a name nobody else sees, so try again.
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n{self.run_file.resolve()}\n".encode())
                self._fd = fd
                return self
            os.close(fd)
        raise RunFileLocked(f"run file '{self.run_file}': could not take its lock {self.path}")

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        with contextlib.suppress(OSError):
            os.unlink(self.path)  # while still holding it, so no one locks the old name after us
        os.close(fd)

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 64, 0).decode(errors="replace").split("\n", 1)[0].strip()
        return int(text) if text else None
    except (OSError, ValueError):
        return None
