"""Backups of a gradebook file (grades, overrides and the portal's tables), taken while it is in use.

:func:`backup` uses SQLite's online backup API in one step: it reads one
consistent snapshot of the database (WAL mode lets the portal and a batch go
on writing meanwhile; their later writes are simply not in the copy), writes
it to a temporary file beside the destination, checks it, makes it a single
self-contained file (no ``-wal``) readable by its owner only, and renames it
into place, so a backup file is always whole.

:func:`restore` puts a backup back: it refuses while a portal serves the
database (its lock file) or while any other process holds a write
transaction on it, keeps what the database held before in a file beside it,
and copies the backup in with the same backup API, so SQLite itself takes
care of the ``-wal`` and ``-shm`` files.

>>> import tempfile
>>> from grader.records.gradebook import Gradebook
>>> with tempfile.TemporaryDirectory() as tmp:
...     Gradebook(Path(tmp) / "grades.db").close()
...     info = backup(Path(tmp) / "grades.db", Path(tmp) / "copy.db")
...     (info.path.name, info.counts["graded submissions"])
('copy.db', 0)
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from grader.core.errors import GradebookError, UsageError
from grader.records.locks import server_lock

__all__ = ["BackupInfo", "backup", "describe", "restore"]

_COUNTS = {
    "graded submissions": "SELECT COUNT(*) FROM submissions",
    "overrides": "SELECT COUNT(*) FROM overrides",
    "portal users": "SELECT COUNT(*) FROM portal_users",
    "portal uploads": "SELECT COUNT(*) FROM portal_submissions",
    "queued or running uploads": "SELECT COUNT(*) FROM portal_submissions WHERE state IN ('queued', 'running')",
}
_BACKUP_KEYS = ("backup_taken_at", "backup_of")


@dataclass(frozen=True)
class BackupInfo:
    """What a backup file holds."""

    path: Path
    taken_at: str | None
    """When the snapshot was read (ISO 8601, UTC), if the file was made by :func:`backup`."""
    source: str | None
    """The database it was taken from."""
    size: int
    """Bytes."""
    counts: dict[str, int]
    """Rows of interest (graded submissions, overrides, portal users and uploads); 0 for a missing table."""

    def summary(self) -> str:
        """One line for a person: what is in it."""
        parts = ", ".join(f"{what} {n}" for what, n in self.counts.items())
        when = f", taken {self.taken_at}" if self.taken_at else ""
        return f"{self.path} ({self.size / 1e6:.1f} MB{when}): {parts}"


def backup(db: Path, out: Path | str) -> BackupInfo:
    """Copy the gradebook ``db`` to ``out`` while it is in use; return what the copy holds.

    Args:
        db: the gradebook file (of ``rlgrade grade`` or ``rlgrade serve``).
        out: the backup file, or a folder (existing, or ending with ``/``): then ``DBNAME-YYYYmmdd-HHMMSS.db``
            in it, so that a cron line makes a new file each time.

    Raises:
        UsageError: ``db`` does not exist, or ``out`` is ``db`` itself.
        GradebookError: ``db`` is not a gradebook, is corrupt, or the copy cannot be written.
    """
    db = Path(db)
    if not db.is_file():
        raise UsageError(f"no gradebook at {db}: pass the database file (for the portal, its --db)")
    as_folder = str(out).endswith(("/", os.sep)) or Path(out).is_dir()
    out = Path(out)
    if as_folder:
        out.mkdir(parents=True, exist_ok=True)
        out = out / f"{db.stem}-{datetime.now(UTC):%Y%m%d-%H%M%S}.db"
    elif not out.parent.is_dir():
        raise UsageError(f"the folder {out.parent} does not exist; create it, or end OUT with / to have it created")
    if out.exists() and out.resolve() == db.resolve():
        raise UsageError(f"the backup {out} would overwrite the gradebook itself; choose another file")
    partial = out.with_name(f".{out.name}.partial-{os.getpid()}")
    taken_at = datetime.now(UTC).isoformat(timespec="seconds")
    try:
        with contextlib.closing(_open(db, readonly=True)) as src:
            _require_gradebook(src, db)
            with _fresh(partial) as dst:
                # pages=-1: the whole snapshot in one step. A stepwise copy starts over whenever another
                # connection writes, so under a steady stream of gradings it might never finish.
                src.backup(dst, pages=-1)
                dst.execute("PRAGMA journal_mode = DELETE").fetchone()  # one self-contained file
                dst.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
                dst.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                                [("backup_taken_at", taken_at), ("backup_of", str(db.resolve()))])
                dst.commit()
                _check_integrity(dst, partial)
        _fsync(partial)
        os.replace(partial, out)
        _fsync_dir(out.parent)
    except sqlite3.Error as exc:
        raise GradebookError(f"the backup of {db} to {out} failed: {exc}") from exc
    except OSError as exc:
        raise GradebookError(f"cannot write the backup {out}: {exc.strerror or exc}; free some space or choose "
                             "another destination") from exc
    finally:
        with contextlib.suppress(OSError):
            partial.unlink()
    return describe(out)


def restore(backup_file: Path, db: Path) -> tuple[BackupInfo, Path | None]:
    """Replace the content of ``db`` with ``backup_file``; return what was restored and where the old content went.

    The database's previous content is kept in ``DB.before-restore-YYYYmmdd-HHMMSS.db`` beside it
    (``None`` when there was no database). Stop the portal first: it holds the database.

    Raises:
        UsageError: the backup is missing, a portal serves ``db``, or another process is writing to it.
        GradebookError: the backup is not a gradebook or is corrupt.
    """
    backup_file, db = Path(backup_file), Path(db)
    if not backup_file.is_file():
        raise UsageError(f"no backup at {backup_file}")
    if db.exists() and db.resolve() == backup_file.resolve():
        raise UsageError("the backup and the gradebook are the same file")
    info = describe(backup_file)
    kept: Path | None = None
    with server_lock(db, busy="stop the portal, restore, then start it again"):
        try:
            with contextlib.closing(_open(backup_file, readonly=True)) as src:
                _check_integrity(src, backup_file)
                if db.exists():
                    kept = db.with_name(f"{db.name}.before-restore-{datetime.now(UTC):%Y%m%d-%H%M%S}.db")
                    with contextlib.closing(_open(db, readonly=False)) as old:
                        _exclusive(old, db)
                        with _fresh(kept) as copy:
                            old.backup(copy, pages=-1)
                if not db.exists():
                    db.parent.mkdir(parents=True, exist_ok=True)
                    os.close(os.open(db, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))  # it holds credentials
                with contextlib.closing(_open(db, readonly=False)) as dst:
                    _exclusive(dst, db)
                    src.backup(dst, pages=-1)
                    # Keep the live file in WAL mode, as the gradebook opens it, and drop the backup's own marks.
                    dst.execute("PRAGMA journal_mode = WAL").fetchone()
                    marks = ", ".join("?" for _ in _BACKUP_KEYS)  # placeholders only: the keys are bound
                    dst.execute(f"DELETE FROM meta WHERE key IN ({marks})",  # noqa: S608
                                _BACKUP_KEYS)
                    dst.commit()
        except sqlite3.Error as exc:
            raise GradebookError(f"restoring {backup_file} into {db} failed: {exc}; the previous content is "
                                 f"{'in ' + str(kept) if kept else 'unchanged'}") from exc
    return info, kept


def describe(path: Path) -> BackupInfo:
    """What a backup (or any gradebook file) holds, read without changing it.

    Raises:
        GradebookError: it is not a gradebook, or is damaged.
    """
    path = Path(path)
    try:
        with contextlib.closing(_open(path, readonly=True)) as conn:
            _require_gradebook(conn, path)
            tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            counts = {}
            for what, sql in _COUNTS.items():
                table = sql.split(" FROM ")[1].split()[0]
                counts[what] = int(conn.execute(sql).fetchone()[0]) if table in tables else 0
            marks = ", ".join("?" for _ in _BACKUP_KEYS)
            meta = dict(conn.execute(f"SELECT key, value FROM meta WHERE key IN ({marks})",  # noqa: S608
                                     _BACKUP_KEYS).fetchall())
    except sqlite3.Error as exc:
        raise GradebookError(f"{path} cannot be read as a gradebook: {exc}") from exc
    return BackupInfo(path, meta.get("backup_taken_at"), meta.get("backup_of"), path.stat().st_size, counts)


# --------------------------------------------------------------------- plumbing


def _open(path: Path, *, readonly: bool) -> sqlite3.Connection:
    uri = f"file:{path.resolve()}?mode={'ro' if readonly else 'rwc'}"
    conn = sqlite3.connect(uri, uri=True, timeout=30, isolation_level=None if not readonly else "DEFERRED")
    conn.execute("PRAGMA busy_timeout = 30000")
    return conn


@contextlib.contextmanager
def _fresh(path: Path) -> Iterator[sqlite3.Connection]:
    """A new, empty database file only its owner can read (a backup holds credentials and every student's work)."""
    with contextlib.suppress(FileNotFoundError):
        path.unlink()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    os.close(fd)
    conn = sqlite3.connect(path, timeout=30)
    try:
        yield conn
    finally:
        conn.close()


def _require_gradebook(conn: sqlite3.Connection, path: Path) -> None:
    try:
        row = conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
    except sqlite3.DatabaseError as exc:
        raise GradebookError(f"{path} is not an rlgrade gradebook ({exc})") from exc
    if row is None:
        raise GradebookError(f"{path} is not an rlgrade gradebook (no schema version)")


def _check_integrity(conn: sqlite3.Connection, path: Path) -> None:
    problems = [r[0] for r in conn.execute("PRAGMA quick_check").fetchall()]
    if problems != ["ok"]:
        raise GradebookError(f"{path} is damaged: {'; '.join(problems[:5])}")


def _exclusive(conn: sqlite3.Connection, db: Path) -> None:
    """Make sure no other process is in the middle of writing (a running `rlgrade grade`, say)."""
    try:
        conn.execute("PRAGMA busy_timeout = 2000")
        conn.execute("BEGIN IMMEDIATE")
        conn.execute("ROLLBACK")
    except sqlite3.OperationalError as exc:
        raise UsageError(f"another process is writing to {db} ({exc}); stop it (rlgrade grade, rlgrade serve) "
                         "and restore again") from exc


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        _fsync(path)
