"""Who may use a gradebook file: one ``rlgrade serve`` at a time, and no server while a backup is restored."""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from grader.core.errors import UsageError


@contextlib.contextmanager
def server_lock(db_path: Path, busy: str = "") -> Iterator[None]:
    """Hold ``DB.serve.lock`` for the life of one server; a second server on the same gradebook is refused.

    The lock is an ``flock``: the kernel drops it when the process dies, however it dies. ``rlgrade
    restore`` holds it too, so that no server starts while the file is replaced.

    Args:
        db_path: the gradebook.
        busy: what to tell the user when a server holds it (default: stop it, or pass another --db).

    Raises:
        UsageError: a running ``rlgrade serve`` holds the lock.
    """
    path = Path(f"{db_path}.serve.lock")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            raise UsageError(f"another `rlgrade serve` (pid {other}) is using the gradebook {db_path}; "
                             + (busy or "stop it first, or pass another --db")) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)
