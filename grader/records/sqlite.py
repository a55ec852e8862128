"""One SQLite file as rlgrade uses it: connections, transactions, retries, error messages, schemas.

The gradebook (:mod:`~grader.records.gradebook`), manual grading's tables (:mod:`~grader.records.manual_tables`,
:mod:`~grader.records.manual_store`) and the portal's (:mod:`~grader.records.portal_store`) all live in one
file and reach it through :class:`SqliteFile`, so that every one of them

- opens the file the same way (its folder created, WAL mode, a busy timeout, foreign keys on),
- begins transactions explicitly (``BEGIN IMMEDIATE`` for writes, so a writer never fails half-way for
  want of a lock) and retries a statement the file is locked for, with a growing pause,
- turns an ``sqlite3`` error into a :class:`~grader.core.errors.GradebookError` that says what to do
  (locked, disk full, not a gradebook, corrupt, read-only, ...),
- and brings its tables to its :class:`Schema`'s version, refusing a file written by a newer rlgrade.
"""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

from grader.core.errors import GradebookError

__all__ = ["Schema", "SqliteFile"]

_T = TypeVar("_T")

# SQLite primary result codes (``sqlite3.Error.sqlite_errorcode & 0xFF``).
_SQLITE_BUSY = 5
_SQLITE_LOCKED = 6
_SQLITE_READONLY = 8
_SQLITE_IOERR = 10
_SQLITE_CORRUPT = 11
_SQLITE_FULL = 13
_SQLITE_CANTOPEN = 14
_SQLITE_NOTADB = 26


@dataclass(frozen=True)
class Schema:
    """The tables one module keeps in the file, and how to bring them to its version.

    ``migrations[v]`` takes the tables from version ``v`` to ``v + 1`` (version 0: not there yet). To change a
    schema, append a step and bump ``version``; never edit a step that has shipped. The version is stored
    under ``version_key`` in ``meta_table``, which the first step creates.
    """

    name: str
    """What the tables are, for messages (``the portal tables``)."""
    version: int
    migrations: tuple[tuple[str, ...], ...]
    meta_table: str
    version_key: str

    def __post_init__(self) -> None:
        if len(self.migrations) != self.version:
            raise RuntimeError(f"{self.name}: one migration step is needed per schema version")

    def stored_version(self, conn: sqlite3.Connection) -> int:
        """The version of these tables in the file (0 when they are not there)."""
        if conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?",
                        (self.meta_table,)).fetchone() is None:
            return 0
        row = conn.execute(f"SELECT value FROM {self.meta_table} WHERE key = ?",  # noqa: S608 - a constant name
                           (self.version_key,)).fetchone()
        return 0 if row is None else int(row[0])

    def migrate(self, conn: sqlite3.Connection, path: Path) -> None:
        """Apply the steps the file lacks, in the caller's write transaction."""
        version = self.stored_version(conn)
        if version > self.version:
            raise GradebookError(f"{self.name} in {path} have schema version {version}, newer than this rlgrade "
                                 f"understands ({self.version}); upgrade rlgrade or pass --db to use another file")
        for step in self.migrations[version:]:
            for statement in step:
                conn.execute(statement)
        conn.execute(f"INSERT OR REPLACE INTO {self.meta_table} (key, value) VALUES (?, ?)",  # noqa: S608
                     (self.version_key, str(self.version)))


class SqliteFile:
    """Connections to one SQLite file, with the transactions, retries and messages of the module docstring.

    Args:
        path: the file; it and its folder are created if missing.
        timeout_s: how long one statement waits for another process's lock.
        retries: how many more times a statement still locked after ``timeout_s`` is tried.
        per_thread: one connection per thread (readers run beside the one writer, in WAL mode) rather than one
            connection shared under a lock.

    Raises:
        GradebookError: the file cannot be opened or created (its folder, a folder in its place, ...).
    """

    def __init__(self, path: Path, *, timeout_s: float = 10.0, retries: int = 2, per_thread: bool = False) -> None:
        self.path = Path(path)
        self.timeout_s = timeout_s
        self.retries = retries
        self.per_thread = per_thread
        self._lock = threading.RLock()
        self._local = threading.local()
        self._all: list[sqlite3.Connection] = []
        self._closed = False
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise GradebookError(f"cannot create the folder of the gradebook {self.path}: {exc}") from exc
        if self.path.is_dir():
            raise GradebookError(f"the gradebook {self.path} is a folder; pass --db with a file name such as grades.db")
        # WAL lets readers (reports, the portal's pages) go on while a batch writes. The mode is stored in the
        # file, so this takes a lock only on a file's first opening.
        self.retrying(lambda: self._connection().execute("PRAGMA journal_mode = WAL").fetchone())

    # -- lifecycle ---------------------------------------------------------

    def close(self) -> None:
        """Close every connection; later transactions raise ``GradebookError``. Closing twice is fine."""
        with self._lock:
            self._closed = True
            for conn in self._all:
                with suppress(sqlite3.Error):
                    conn.close()
            self._all.clear()

    @property
    def closed(self) -> bool:
        return self._closed

    # -- transactions ------------------------------------------------------

    def read(self, fn: Callable[[sqlite3.Connection], _T]) -> _T:
        """``fn(conn)`` in one deferred transaction: one consistent snapshot for several queries."""
        return self.retrying(lambda: self._transaction(fn, "BEGIN"))

    def write(self, fn: Callable[[sqlite3.Connection], _T]) -> _T:
        """``fn(conn)`` in one write transaction (``BEGIN IMMEDIATE``), retried while the file is locked."""
        return self.retrying(lambda: self._transaction(fn, "BEGIN IMMEDIATE"))

    def read_one(self, fn: Callable[[sqlite3.Connection], _T]) -> _T:
        """``fn(conn)`` for a single statement, atomic by itself: no ``BEGIN`` and ``COMMIT`` around it."""
        return self.retrying(lambda: self._transaction(fn, None))

    def migrate(self, *schemas: Schema) -> None:
        """Bring ``schemas`` to their versions (one write transaction, taken only when one is behind)."""
        behind = self.read(lambda conn: [s for s in schemas if s.stored_version(conn) != s.version])
        if not behind:
            return  # the usual case: no write lock needed to open the file

        def migrate(conn: sqlite3.Connection) -> None:
            for schema in behind:
                schema.migrate(conn, self.path)

        self.write(migrate)

    def retrying(self, fn: Callable[[], _T]) -> _T:
        """``fn()``, tried again while the file is locked; any other ``sqlite3`` error as a ``GradebookError``."""
        start = time.monotonic()
        pause = 0.05
        attempt = 0
        while True:
            try:
                return fn()
            except sqlite3.Error as exc:
                if _primary_code(exc) not in (_SQLITE_BUSY, _SQLITE_LOCKED) or attempt >= self.retries:
                    raise self.error(exc, waited_s=time.monotonic() - start) from exc
            attempt += 1
            time.sleep(pause)  # outside the lock: other threads may go on reading
            pause *= 4

    def error(self, exc: sqlite3.Error, waited_s: float | None = None) -> GradebookError:
        """An ``sqlite3`` error as a message that says what to do."""
        code = _primary_code(exc)
        where = f"the gradebook {self.path}"
        if code in (_SQLITE_BUSY, _SQLITE_LOCKED):
            waited = "" if waited_s is None else f" (waited {waited_s:.1f} s)"
            return GradebookError(f"{where} is locked by another process (another rlgrade run?){waited}; "
                                  "wait for it to finish or pass --db to use another file")
        if code == _SQLITE_FULL:
            return GradebookError(f"the disk holding {where} is full; free some space (or pass --db to use a file "
                                  "on another disk) and run again: results recorded so far are kept")
        if code == _SQLITE_NOTADB:
            return GradebookError(f"{self.path} is not an SQLite gradebook ({exc}); pass --db with the right file, "
                                  "or move this file away to start a new gradebook")
        if code == _SQLITE_CORRUPT:
            return GradebookError(f"{where} is corrupt ({exc}); restore it from a backup or move it away")
        if code == _SQLITE_READONLY:
            return GradebookError(f"{where} is read-only ({exc}); make it and its folder writable (SQLite writes "
                                  "-wal and -shm files beside it) or pass --db to use another file")
        if code == _SQLITE_CANTOPEN:
            return GradebookError(f"cannot open {where} ({exc}); check that its folder exists and is writable")
        if code == _SQLITE_IOERR:
            return GradebookError(f"input/output error on {where} ({exc}); check the disk it is on")
        return GradebookError(f"{where}: {exc}")

    def connection(self) -> sqlite3.Connection:
        """This thread's connection (the shared one without ``per_thread``), outside any transaction: for a
        reader that streams rows one at a time, and for tests that trace the statements run."""
        return self._connection()

    # -- plumbing ----------------------------------------------------------

    def _transaction(self, fn: Callable[[sqlite3.Connection], _T], begin: str | None) -> _T:
        with self._using() as conn:
            if begin is None:
                return fn(conn)
            conn.execute(begin)
            try:
                value = fn(conn)
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    with suppress(sqlite3.Error):
                        conn.execute("ROLLBACK")
                raise
            return value

    @contextmanager
    def _using(self) -> Iterator[sqlite3.Connection]:
        if self.per_thread:
            yield self._connection()
            return
        with self._lock:
            yield self._connection()

    def _connection(self) -> sqlite3.Connection:
        conn: sqlite3.Connection | None = getattr(self._local, "conn", None) if self.per_thread else \
            (self._all[0] if self._all else None)
        if conn is not None and not self._closed:
            return conn
        with self._lock:
            if self._closed:
                raise GradebookError(f"the gradebook {self.path} is closed")
            # Autocommit mode: transactions are begun explicitly (see the module docstring).
            conn = sqlite3.connect(self.path, timeout=self.timeout_s, isolation_level=None, check_same_thread=False)
            try:
                conn.execute(f"PRAGMA busy_timeout = {int(self.timeout_s * 1000)}")
                conn.execute("PRAGMA foreign_keys = ON")
            except BaseException:
                conn.close()
                raise
            self._all.append(conn)
        if self.per_thread:
            self._local.conn = conn
        return conn


def _primary_code(exc: sqlite3.Error) -> int | None:
    code = getattr(exc, "sqlite_errorcode", None)
    if isinstance(code, int):
        return code & 0xFF
    text = str(exc).lower()  # errors raised by the sqlite3 module itself carry no code
    for needle, guess in (("locked", _SQLITE_BUSY), ("busy", _SQLITE_BUSY), ("disk is full", _SQLITE_FULL),
                          ("not a database", _SQLITE_NOTADB), ("malformed", _SQLITE_CORRUPT)):
        if needle in text:
            return guess
    return None
