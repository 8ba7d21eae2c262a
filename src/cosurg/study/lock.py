"""One process per study folder: an exclusive ``fcntl`` lock on ``DIR/.lock``.

The lock is taken before anything expensive (IRL) and held until the run ends. The
kernel drops it when the process dies, however it dies (``kill -9`` included), so a
stale lock file never blocks a later run. The file holds the holder's pid, so a
second process can say which one holds the folder.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from types import TracebackType

from cosurg.errors import StoreError

__all__ = ["LOCK_NAME", "FolderLock"]

LOCK_NAME = ".lock"


class FolderLock:
    """Exclusive, non-blocking lock of a study folder (a context manager).

    Args:
        folder: the study folder (created if missing).

    Raises:
        StoreError: on :meth:`acquire`, when another process holds the folder; the
            message names its pid.
    """

    def __init__(self, folder: str | Path) -> None:
        self.path = Path(folder) / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> FolderLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.read(fd, 32).decode("ascii", "replace").strip() or "unknown"
            finally:
                os.close(fd)
            raise StoreError(
                f"{self.path.parent}: another cosurg process (pid {holder}) is running a study "
                "in this folder; wait for it to finish or choose another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode("ascii"))
        os.fsync(fd)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()
