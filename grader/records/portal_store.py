"""The portal's own tables, in the gradebook's SQLite file: people, sign-in tokens, the queue, releases.

The gradebook (:mod:`grader.records.gradebook`) keeps the grades; this module keeps
what only the web portal needs, in tables whose names start with ``portal_``.
It never writes the gradebook's tables. Both share one file, so one
``sqlite3 .backup`` (or ``VACUUM INTO``) saves everything.

The grading queue is a table, not a list in memory, so a restart loses
nothing. A submission is *claimed* by one grading worker with a conditional
update (``... WHERE id = ? AND state = 'queued'``), so two workers never grade
the same one, and it is *finished* only by the worker that claimed it
(``... AND claimed_by = ?``). A server that starts puts back in the queue every
submission a dead server left ``running`` (:meth:`PortalStore.requeue_running`).

Sign-in tokens are random (:func:`secrets.token_urlsafe`, 256 bits) and only
their SHA-256 is stored: a stolen database does not give the tokens away, and
a token is shown once, when it is issued.

>>> import tempfile
>>> with tempfile.TemporaryDirectory() as tmp:
...     store = PortalStore(Path(tmp) / "portal.db")
...     token = store.add_user("ana", "Ana", "ana@example.edu", "student")
...     sid = store.enqueue("hw1", "ana", "hw1.ipynb", b"{}", max_per_hour=6)
...     job = store.claim("worker-1")
...     (store.user_by_token(token).id, job.submission.id == sid, store.submission(sid).state)
...     store.close()
('ana', True, 'running')
"""

from __future__ import annotations

import hashlib
import secrets
import sqlite3
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any, TypeVar

from grader.core.errors import GraderError, UsageError
from grader.records.gradebook import Gradebook
from grader.records.sqlite import Schema, SqliteFile

__all__ = ["ROLES", "STATES", "Job", "PortalStore", "PortalSubmission", "RateLimited", "Release", "User",
           "hash_token", "new_token"]

PORTAL_SCHEMA_VERSION = 2
ROLES = ("student", "staff")
STATES = ("queued", "running", "graded", "failed")
"""A submission waits (``queued``), is graded (``running``), then is ``graded`` or ``failed`` (the grader,
not the student, could not finish it: staff can regrade it)."""

# ``_MIGRATIONS[v]`` takes the portal tables from version ``v`` to ``v + 1``, as in grader.records.gradebook.
# Never edit a step that has shipped; append one and bump PORTAL_SCHEMA_VERSION.
_MIGRATIONS: tuple[tuple[str, ...], ...] = (
    (
        """CREATE TABLE IF NOT EXISTS portal_meta (
            key TEXT PRIMARY KEY,
            value TEXT NOT NULL
        )""",
        """CREATE TABLE portal_users (
            id TEXT PRIMARY KEY,
            name TEXT NOT NULL,
            email TEXT NOT NULL DEFAULT '',
            role TEXT NOT NULL CHECK (role IN ('student', 'staff')),
            token_hash TEXT UNIQUE,
            session_epoch INTEGER NOT NULL DEFAULT 0,
            created_at TEXT NOT NULL,
            token_issued_at TEXT,
            last_login_at TEXT
        )""",
        """CREATE TABLE portal_submissions (
            id INTEGER PRIMARY KEY,
            assignment TEXT NOT NULL,
            student TEXT NOT NULL REFERENCES portal_users (id),
            filename TEXT NOT NULL,
            sha256 TEXT NOT NULL,
            size INTEGER NOT NULL,
            submitted_at TEXT NOT NULL,
            queued_at TEXT NOT NULL,
            requested_by TEXT NOT NULL,
            state TEXT NOT NULL CHECK (state IN ('queued', 'running', 'graded', 'failed')),
            claimed_by TEXT,
            claimed_at TEXT,
            finished_at TEXT,
            attempts INTEGER NOT NULL DEFAULT 0,
            score REAL,
            max_score REAL,
            visible_score REAL,
            visible_max REAL,
            error TEXT,
            internal_error TEXT,
            gradebook_id INTEGER
        )""",
        "CREATE INDEX portal_submissions_by_state ON portal_submissions (state, id)",
        "CREATE INDEX portal_submissions_by_student ON portal_submissions (student, submitted_at)",
        "CREATE INDEX portal_submissions_by_assignment ON portal_submissions (assignment, student, id)",
        """CREATE TABLE portal_uploads (
            submission_id INTEGER PRIMARY KEY REFERENCES portal_submissions (id) ON DELETE CASCADE,
            data BLOB NOT NULL
        )""",
        """CREATE TABLE portal_gradings (
            id INTEGER PRIMARY KEY,
            submission_id INTEGER NOT NULL REFERENCES portal_submissions (id) ON DELETE CASCADE,
            worker TEXT NOT NULL,
            started_at TEXT NOT NULL,
            finished_at TEXT NOT NULL,
            state TEXT NOT NULL,
            score REAL
        )""",
        "CREATE INDEX portal_gradings_by_submission ON portal_gradings (submission_id)",
        """CREATE TABLE portal_releases (
            assignment TEXT PRIMARY KEY,
            released_at TEXT NOT NULL,
            released_by TEXT NOT NULL
        )""",
    ),
    (
        # Every upload a student sends takes one of their uploads for the hour *before* it is checked, so
        # that a notebook refused as damaged (or too costly to check) still counts: a student cannot make
        # the portal check notebooks without limit. A row is 'checking' while its notebook is checked,
        # then 'refused' (it counts on its own) or 'accepted' (its submission counts instead).
        """CREATE TABLE portal_upload_attempts (
            id INTEGER PRIMARY KEY,
            student TEXT NOT NULL REFERENCES portal_users (id),
            assignment TEXT NOT NULL,
            sent_at TEXT NOT NULL,
            outcome TEXT NOT NULL DEFAULT 'checking' CHECK (outcome IN ('checking', 'refused', 'accepted')),
            submission_id INTEGER,
            reason TEXT
        )""",
        "CREATE INDEX portal_upload_attempts_by_student ON portal_upload_attempts (student, sent_at)",
    ),
)
SCHEMA = Schema("the portal tables", PORTAL_SCHEMA_VERSION, _MIGRATIONS, "portal_meta", "schema_version")

_SUBMISSION_COLUMNS = (
    "id, assignment, student, filename, sha256, size, submitted_at, queued_at, requested_by, state, claimed_by, "
    "claimed_at, finished_at, attempts, score, max_score, visible_score, visible_max, error, internal_error, "
    "gradebook_id"
)
_USER_COLUMNS = "id, name, email, role, session_epoch, created_at, token_issued_at, last_login_at"
_HOUR = timedelta(hours=1)
_T = TypeVar("_T")


@dataclass(frozen=True)
class User:
    """Someone who can sign in: a student (their id is the gradebook's student id) or a member of staff."""

    id: str
    name: str
    email: str
    role: str
    """``student`` or ``staff``."""
    session_epoch: int
    """Bumped when a new token is issued, when they sign out and when staff sign them out everywhere: every
    session signed in before (each cookie carries the epoch it was signed in with) ends."""
    created_at: str
    token_issued_at: str | None
    last_login_at: str | None

    @property
    def is_staff(self) -> bool:
        return self.role == "staff"


@dataclass(frozen=True)
class PortalSubmission:
    """One uploaded notebook and where it is in the queue."""

    id: int
    assignment: str
    student: str
    filename: str
    """The file name the student's browser sent (shown back to them only)."""
    sha256: str
    size: int
    submitted_at: str
    """Server time of the upload (ISO 8601, UTC): the late policy uses it."""
    queued_at: str
    """When it last entered the queue (the upload, or a regrade)."""
    requested_by: str
    """Who queued it last: the student, or the member of staff who asked for a regrade."""
    state: str
    claimed_by: str | None
    claimed_at: str | None
    finished_at: str | None
    attempts: int
    """How many times a worker claimed it (a worker that died mid-grading makes this more than one)."""
    score: float | None
    max_score: float | None
    visible_score: float | None
    """Points from the public checks only (what students see before grades are released)."""
    visible_max: float | None
    error: str | None
    """For the student: why it could not be graded."""
    internal_error: str | None
    """For staff only: the grader's traceback or what the watchdog saw."""
    gradebook_id: int | None

    @property
    def done(self) -> bool:
        return self.state in ("graded", "failed")


@dataclass(frozen=True)
class Job:
    """A claimed submission, with its notebook, handed to a grading worker."""

    submission: PortalSubmission
    data: bytes


@dataclass(frozen=True)
class Release:
    """Grades of an assignment shown to students in full."""

    assignment: str
    released_at: str
    released_by: str


class RateLimited(GraderError):
    """A student reached the uploads-per-hour limit (refused uploads count too).

    Attributes:
        next_allowed: when the next upload will be accepted (UTC).
    """

    exit_code = 2

    def __init__(self, limit: int, next_allowed: datetime) -> None:
        super().__init__(
            f"You have uploaded {limit} notebook{'s' if limit != 1 else ''} in the last hour, the most the course "
            "allows (uploads the portal refused count too). You can upload again at "
            f"{next_allowed:%H:%M} UTC ({next_allowed:%Y-%m-%d}). Meanwhile, run the public checks yourself: "
            "rlgrade check NOTEBOOK.ipynb"
        )
        self.limit = limit
        self.next_allowed = next_allowed


def new_token() -> str:
    """A new sign-in token: 32 random bytes, URL-safe base64."""
    return secrets.token_urlsafe(32)


def hash_token(token: str) -> str:
    """What is stored for a token: its SHA-256 in hex (tokens are random, so no salt or stretching is needed)."""
    return hashlib.sha256(token.strip().encode("utf-8")).hexdigest()


def now_utc() -> datetime:
    """The server's clock, the one every deadline and rate limit is measured with."""
    return datetime.now(UTC)


def iso(moment: datetime) -> str:
    """A time as stored: ISO 8601 in UTC with microseconds, so that stored times sort as text."""
    return moment.astimezone(UTC).isoformat(timespec="microseconds")


def parse_iso(text: str) -> datetime:
    moment = datetime.fromisoformat(text)
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)


class PortalStore:
    """The portal tables of one gradebook file; see the module docstring.

    Threads may share one store: each thread gets its own connection (WAL mode
    lets readers run beside the one writer).

    Args:
        path: the gradebook file; it is created (as a gradebook) if missing.
        timeout_s: how long a statement waits for another writer.
        clock: the time source (tests pass a fake one).

    Raises:
        GradebookError: the file cannot be opened or is not a gradebook.
    """

    def __init__(self, path: Path, *, timeout_s: float = 10.0, clock: Callable[[], datetime] = now_utc) -> None:
        self.path = Path(path)
        self.timeout_s = timeout_s
        self.clock = clock
        # The gradebook's own checks and migrations first: a file that is not a gradebook is refused there.
        Gradebook(self.path, timeout_s=timeout_s).close()
        # One connection per thread: the portal's request threads read beside the one writer.
        self.db = SqliteFile(self.path, timeout_s=timeout_s, retries=3, per_thread=True)
        self.db.migrate(SCHEMA)

    # -- lifecycle ---------------------------------------------------------

    def close(self) -> None:
        """Close every thread's connection."""
        self.db.close()

    def __enter__(self) -> PortalStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- people and tokens -------------------------------------------------

    def add_user(self, user_id: str, name: str, email: str, role: str) -> str:
        """Create a user and return their sign-in token (shown once: only its hash is kept).

        Raises:
            UsageError: the id is taken or the role is unknown.
        """
        if role not in ROLES:
            raise UsageError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
        token = new_token()
        now = iso(self.clock())

        def write(conn: sqlite3.Connection) -> None:
            if conn.execute("SELECT 1 FROM portal_users WHERE id = ?", (user_id,)).fetchone():
                raise UsageError(f"there is already someone with the id {user_id!r}; "
                                 "use `rlgrade roster reset ID` to give them a new sign-in link")
            conn.execute(
                "INSERT INTO portal_users (id, name, email, role, token_hash, created_at, token_issued_at) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)", (user_id, name, email, role, hash_token(token), now, now))

        self._write(write)
        return token

    def import_students(self, rows: list[tuple[str, str, str]]) -> dict[str, str | None]:
        """Create or update students in one transaction; new ones get a token.

        Args:
            rows: ``(id, name, email)`` triples (ids already sanitised and unique).

        Returns:
            Each id to its new token, or ``None`` for a student who already had one
            (their name and e-mail are updated, their token is kept).

        Raises:
            UsageError: an id belongs to a member of staff.
        """
        now = iso(self.clock())
        issued: dict[str, str | None] = {}

        def write(conn: sqlite3.Connection) -> None:
            for user_id, name, email in rows:
                row = conn.execute("SELECT role FROM portal_users WHERE id = ?", (user_id,)).fetchone()
                if row is not None and row[0] != "student":
                    raise UsageError(f"{user_id!r} is the id of a member of staff; give the student another id")
                if row is not None:
                    conn.execute("UPDATE portal_users SET name = ?, email = ? WHERE id = ?", (name, email, user_id))
                    issued[user_id] = None
                    continue
                token = new_token()
                conn.execute(
                    "INSERT INTO portal_users (id, name, email, role, token_hash, created_at, token_issued_at) "
                    "VALUES (?, ?, ?, 'student', ?, ?, ?)", (user_id, name, email, hash_token(token), now, now))
                issued[user_id] = token

        self._write(write)
        return issued

    def reset_token(self, user_id: str) -> str:
        """Issue a new token to an existing user; their old token and sessions stop working.

        Raises:
            UsageError: no such user.
        """
        token = new_token()
        now = iso(self.clock())

        def write(conn: sqlite3.Connection) -> None:
            cur = conn.execute(
                "UPDATE portal_users SET token_hash = ?, token_issued_at = ?, session_epoch = session_epoch + 1 "
                "WHERE id = ?", (hash_token(token), now, user_id))
            if cur.rowcount != 1:
                raise UsageError(f"no one has the id {user_id!r} (see the roster with `rlgrade roster list`)")

        self._write(write)
        return token

    def end_sessions(self, user_id: str) -> None:
        """End every session of a user, on every browser (their sign-in link keeps working).

        Each session cookie carries the epoch it was signed in with; bumping it refuses them all from the
        next request on, including a cookie copied before (sign-out, "sign out everywhere").

        Raises:
            UsageError: no such user.
        """
        def write(conn: sqlite3.Connection) -> None:
            cur = conn.execute("UPDATE portal_users SET session_epoch = session_epoch + 1 WHERE id = ?", (user_id,))
            if cur.rowcount != 1:
                raise UsageError(f"no one has the id {user_id!r} (see the roster with `rlgrade roster list`)")

        self._write(write)

    def user_by_token(self, token: str) -> User | None:
        """The user a token belongs to, or ``None``."""
        if not token or len(token) > 512:
            return None
        digest = hash_token(token)
        return self._read_one(lambda c: _user(c.execute(
            f"SELECT {_USER_COLUMNS} FROM portal_users WHERE token_hash = ?", (digest,)).fetchone()))  # noqa: S608

    def user(self, user_id: str) -> User | None:
        return self._read_one(lambda c: _user(c.execute(
            f"SELECT {_USER_COLUMNS} FROM portal_users WHERE id = ?", (user_id,)).fetchone()))  # noqa: S608

    def users(self, role: str | None = None, *, search: str | None = None, limit: int | None = None,
              offset: int = 0) -> list[User]:
        """Everyone (or everyone with ``role``), sorted by id; ``search`` keeps ids, names or e-mails containing it.

        ``limit`` and ``offset`` give one page of a long roster.
        """
        where, params = _user_filter(role, search)
        sql = f"SELECT {_USER_COLUMNS} FROM portal_users{where} ORDER BY id"  # noqa: S608 - constants only
        if limit is not None:
            sql += f" LIMIT {int(limit)} OFFSET {int(offset)}"
        return self._read(lambda c: [u for r in c.execute(sql, params) if (u := _user(r))])

    def count_users(self, role: str | None = None, *, search: str | None = None) -> int:
        """How many :meth:`users` there are with the same filters."""
        where, params = _user_filter(role, search)
        return self._read(lambda c: int(c.execute(
            f"SELECT COUNT(*) FROM portal_users{where}", params).fetchone()[0]))  # noqa: S608 - constants only

    def user_ids(self, role: str | None = None, *, search: str | None = None) -> list[str]:
        """The ids of :meth:`users`, sorted (cheap even for a large class)."""
        where, params = _user_filter(role, search)
        return self._read(lambda c: [r[0] for r in c.execute(
            f"SELECT id FROM portal_users{where} ORDER BY id", params)])  # noqa: S608 - constants only

    def users_by_id(self, ids: list[str]) -> dict[str, User]:
        """The users among ``ids`` (one query; unknown ids are left out)."""
        if not ids:
            return {}
        sql = (f"SELECT {_USER_COLUMNS} FROM portal_users "  # noqa: S608 - constants and placeholders only
               f"WHERE id IN ({', '.join('?' for _ in ids)})")
        return self._read(lambda c: {u.id: u for r in c.execute(sql, ids) if (u := _user(r))})

    def touch_login(self, user_id: str) -> None:
        now = iso(self.clock())
        self._write(lambda c: c.execute("UPDATE portal_users SET last_login_at = ? WHERE id = ?", (now, user_id)))

    # -- the queue ---------------------------------------------------------

    def begin_upload(self, assignment: str, student: str, *, max_per_hour: int | None) -> int:
        """Take one of the student's uploads for the hour before their notebook is checked; return its attempt id.

        The attempt counts against the allowance from now on, whatever the check finds: pass its id to
        :meth:`enqueue` (``attempt=``) when the notebook is accepted, or to :meth:`refuse_upload` when not.

        Raises:
            RateLimited: ``max_per_hour`` uploads (accepted or refused) of this student in the last hour already.
        """
        now = self.clock()

        def write(conn: sqlite3.Connection) -> int:
            if max_per_hour is not None:
                recent = _recent_uploads(conn, student, now)
                if len(recent) >= max_per_hour:
                    raise RateLimited(max_per_hour, parse_iso(recent[-max_per_hour]) + _HOUR)
            cur = conn.execute("INSERT INTO portal_upload_attempts (student, assignment, sent_at) VALUES (?, ?, ?)",
                               (student, assignment, iso(now)))
            return int(cur.lastrowid or 0)

        return self._write(write)

    def refuse_upload(self, attempt: int, reason: str) -> None:
        """Mark an upload refused (it keeps counting against the student's allowance for the hour)."""
        self._write(lambda c: c.execute(
            "UPDATE portal_upload_attempts SET outcome = 'refused', reason = ? WHERE id = ? AND outcome = 'checking'",
            (reason[:2000], attempt)))

    def refused_uploads(self, student: str, *, limit: int = 20) -> list[tuple[str, str, str | None]]:
        """``(assignment, sent_at, reason)`` of the student's latest refused uploads, newest first (for staff)."""
        return self._read(lambda c: [tuple(r) for r in c.execute(
            "SELECT assignment, sent_at, reason FROM portal_upload_attempts WHERE student = ? AND outcome = 'refused' "
            "ORDER BY id DESC LIMIT ?", (student, int(limit)))])

    def enqueue(self, assignment: str, student: str, filename: str, data: bytes, *,
                max_per_hour: int | None, attempt: int | None = None) -> int:
        """Store an upload and queue it for grading; return its submission id.

        The rate limit is checked in the same transaction as the insert, so two
        uploads sent at once cannot both slip under it. An upload that took its
        place in the allowance already (``attempt``, from :meth:`begin_upload`)
        is not counted twice: the attempt becomes this submission.

        Raises:
            RateLimited: ``max_per_hour`` uploads of this student in the last hour already.
        """
        now = self.clock()
        sha = hashlib.sha256(data).hexdigest()

        def write(conn: sqlite3.Connection) -> int:
            taken = attempt is not None and conn.execute(
                "SELECT 1 FROM portal_upload_attempts WHERE id = ? AND student = ? AND outcome = 'checking'",
                (attempt, student)).fetchone() is not None
            if max_per_hour is not None and not taken:
                recent = _recent_uploads(conn, student, now)
                if len(recent) >= max_per_hour:
                    raise RateLimited(max_per_hour, parse_iso(recent[-max_per_hour]) + _HOUR)
            cur = conn.execute(
                "INSERT INTO portal_submissions (assignment, student, filename, sha256, size, submitted_at, "
                "queued_at, requested_by, state) VALUES (?, ?, ?, ?, ?, ?, ?, ?, 'queued')",
                (assignment, student, filename, sha, len(data), iso(now), iso(now), student))
            sid = int(cur.lastrowid or 0)
            conn.execute("INSERT INTO portal_uploads (submission_id, data) VALUES (?, ?)", (sid, data))
            if taken:
                conn.execute("UPDATE portal_upload_attempts SET outcome = 'accepted', submission_id = ? WHERE id = ?",
                             (sid, attempt))
            return sid

        return self._write(write)

    def uploads_left(self, student: str, max_per_hour: int | None) -> tuple[int | None, datetime | None]:
        """``(uploads left this hour, when the next one frees up)``; ``(None, None)`` without a limit."""
        if max_per_hour is None:
            return None, None
        now = self.clock()
        recent = self._read(lambda c: _recent_uploads(c, student, now))
        left = max(max_per_hour - len(recent), 0)
        if not recent:
            return left, None
        # The oldest upload still counted is the next to drop out of the window.
        freed = parse_iso(recent[-max_per_hour] if left == 0 else recent[0]) + _HOUR
        return left, freed

    def claim(self, worker: str) -> Job | None:
        """Claim the oldest queued submission for ``worker``; ``None`` when the queue is empty."""
        now = iso(self.clock())

        def write(conn: sqlite3.Connection) -> Job | None:
            row = conn.execute("SELECT id FROM portal_submissions WHERE state = 'queued' ORDER BY id LIMIT 1"
                               ).fetchone()
            if row is None:
                return None
            cur = conn.execute(
                "UPDATE portal_submissions SET state = 'running', claimed_by = ?, claimed_at = ?, "
                "attempts = attempts + 1 WHERE id = ? AND state = 'queued'", (worker, now, row[0]))
            if cur.rowcount != 1:
                return None
            sub = _submission(conn.execute(
                f"SELECT {_SUBMISSION_COLUMNS} FROM portal_submissions WHERE id = ?", (row[0],)).fetchone())  # noqa: S608
            data = conn.execute("SELECT data FROM portal_uploads WHERE submission_id = ?", (row[0],)).fetchone()
            return None if sub is None else Job(sub, bytes(data[0]) if data else b"")

        return self._write(write)

    def finish(self, submission_id: int, worker: str, *, state: str, score: float | None = None,
               max_score: float | None = None, visible_score: float | None = None, visible_max: float | None = None,
               error: str | None = None, internal_error: str | None = None, gradebook_id: int | None = None) -> bool:
        """Record the outcome of a claimed submission; ``False`` if ``worker`` no longer holds the claim.

        The claim is lost when the submission was put back in the queue (its
        worker was taken for dead): then this outcome is dropped, and the one
        of the worker that holds the new claim counts.
        """
        if state not in ("graded", "failed"):
            raise ValueError(f"a finished submission is graded or failed, not {state!r}")
        now = iso(self.clock())

        def write(conn: sqlite3.Connection) -> bool:
            row = conn.execute("SELECT claimed_at FROM portal_submissions WHERE id = ? AND state = 'running' "
                               "AND claimed_by = ?", (submission_id, worker)).fetchone()
            if row is None:
                return False
            conn.execute(
                "UPDATE portal_submissions SET state = ?, finished_at = ?, score = ?, max_score = ?, "
                "visible_score = ?, visible_max = ?, error = ?, internal_error = ?, "
                "gradebook_id = COALESCE(?, gradebook_id) WHERE id = ?",
                (state, now, score, max_score, visible_score, visible_max, error, internal_error, gradebook_id,
                 submission_id))
            conn.execute("INSERT INTO portal_gradings (submission_id, worker, started_at, finished_at, state, score) "
                         "VALUES (?, ?, ?, ?, ?, ?)", (submission_id, worker, row[0], now, state, score))
            return True

        return self._write(write)

    def requeue_running(self, worker: str | None = None, *, max_attempts: int = 3, count_attempt: bool = True,
                        reason: str = "the grading worker stopped") -> tuple[int, int]:
        """Put submissions left ``running`` back in the queue.

        Args:
            worker: only those claimed by this worker; ``None``: every one (a
                server starting, whose previous run died, does this).
            max_attempts: a submission already claimed this many times is
                marked ``failed`` instead, so that one notebook that kills its
                worker every time cannot keep the queue busy for ever.
            count_attempt: ``False`` when the worker was stopped on purpose (the
                server shutting down): that try is not counted against the submission.
            reason: what staff see on a submission marked failed.

        Returns:
            ``(requeued, failed)``.
        """
        def write(conn: sqlite3.Connection) -> tuple[int, int]:
            where = "state = 'running'" + (" AND claimed_by = ?" if worker is not None else "")
            params: tuple[Any, ...] = (worker,) if worker is not None else ()
            failed = 0
            if count_attempt:
                failed = conn.execute(
                    "UPDATE portal_submissions SET state = 'failed', finished_at = ?, error = ?, "  # noqa: S608
                    f"internal_error = ? WHERE {where} AND attempts >= ?",
                    (iso(self.clock()), _INFRA_MESSAGE, f"{reason} on each of {max_attempts} attempts",
                     *params, max_attempts)).rowcount
            undo = "" if count_attempt else ", attempts = MAX(attempts - 1, 0)"
            requeued = conn.execute(
                f"UPDATE portal_submissions SET state = 'queued', claimed_by = NULL, claimed_at = NULL{undo} "  # noqa: S608
                f"WHERE {where}", params).rowcount
            return requeued, failed

        return self._write(write)

    def fail_running(self, worker: str, internal_error: str) -> int:
        """Mark what ``worker`` is grading as failed (the watchdog found it hung); return how many."""
        now = iso(self.clock())
        return self._write(lambda c: c.execute(
            "UPDATE portal_submissions SET state = 'failed', finished_at = ?, error = ?, internal_error = ? "
            "WHERE state = 'running' AND claimed_by = ?", (now, _INFRA_MESSAGE, internal_error, worker)).rowcount)

    def regrade(self, submission_id: int, requested_by: str) -> bool:
        """Queue a finished submission again (same file, same submission time); ``False`` if it is not finished."""
        now = iso(self.clock())
        return self._write(lambda c: c.execute(
            "UPDATE portal_submissions SET state = 'queued', claimed_by = NULL, claimed_at = NULL, attempts = 0, "
            "queued_at = ?, requested_by = ? WHERE id = ? AND state IN ('graded', 'failed')",
            (now, requested_by, submission_id)).rowcount == 1)

    def submission(self, submission_id: int) -> PortalSubmission | None:
        return self._read_one(lambda c: _submission(c.execute(
            f"SELECT {_SUBMISSION_COLUMNS} FROM portal_submissions WHERE id = ?",  # noqa: S608
            (submission_id,)).fetchone()))

    def submissions(self, *, student: str | None = None, assignment: str | None = None,
                    states: tuple[str, ...] | None = None, limit: int | None = None,
                    newest_first: bool = True) -> list[PortalSubmission]:
        """Submissions matching every filter given."""
        where, params = [], []
        if student is not None:
            where.append("student = ?")
            params.append(student)
        if assignment is not None:
            where.append("assignment = ?")
            params.append(assignment)
        if states is not None:
            where.append(f"state IN ({', '.join('?' for _ in states)})")
            params.extend(states)
        sql = f"SELECT {_SUBMISSION_COLUMNS} FROM portal_submissions"  # noqa: S608 - constants only
        if where:
            sql += " WHERE " + " AND ".join(where)
        order = "finished_at DESC, id DESC" if states and set(states) <= {"graded", "failed"} and newest_first \
            else ("id DESC" if newest_first else "id")
        sql += f" ORDER BY {order}"
        if limit is not None:
            sql += f" LIMIT {int(limit)}"
        return self._read(lambda c: [s for r in c.execute(sql, params) if (s := _submission(r))])

    def latest_per_student(self, assignment: str, students: list[str] | None = None) -> dict[str, PortalSubmission]:
        """Each student's newest upload for an assignment (of ``students`` only, if given)."""
        if students is not None and not students:
            return {}
        who = "" if students is None else f" AND student IN ({', '.join('?' for _ in students)})"
        sql = (f"SELECT {_SUBMISSION_COLUMNS} FROM portal_submissions WHERE id IN ("  # noqa: S608
               f"SELECT MAX(id) FROM portal_submissions WHERE assignment = ?{who} GROUP BY student)")
        params = (assignment, *(students or ()))
        return self._read(lambda c: {s.student: s for r in c.execute(sql, params) if (s := _submission(r))})

    def uploads_of(self, assignment: str) -> Iterator[tuple[str, str, bytes]]:
        """``(student, sha256, notebook)`` of every upload of an assignment, oldest first, one row at a time."""
        conn = self.db.connection()
        cursor = conn.execute(
            "SELECT s.student, s.sha256, u.data FROM portal_submissions s JOIN portal_uploads u "
            "ON u.submission_id = s.id WHERE s.assignment = ? ORDER BY s.id", (assignment,))
        try:
            for student, sha, data in cursor:
                yield student, sha, bytes(data)
        finally:
            cursor.close()

    def queue_position(self, submission_id: int) -> int:
        """How many queued submissions are ahead of this one."""
        return self._read_one(lambda c: int(c.execute(
            "SELECT COUNT(*) FROM portal_submissions WHERE state = 'queued' AND id < ?",
            (submission_id,)).fetchone()[0]))

    def counts(self) -> dict[str, int]:
        """Submissions per state (every state present, 0 when none)."""
        rows = self._read(lambda c: c.execute(
            "SELECT state, COUNT(*) FROM portal_submissions GROUP BY state").fetchall())
        return {state: 0 for state in STATES} | {state: int(n) for state, n in rows}

    def notebook(self, submission_id: int) -> bytes | None:
        """The uploaded file, as it was received."""
        row = self._read(lambda c: c.execute(
            "SELECT data FROM portal_uploads WHERE submission_id = ?", (submission_id,)).fetchone())
        return None if row is None else bytes(row[0])

    def gradings(self, submission_id: int | None = None) -> list[tuple[int, str, str, str, str, float | None]]:
        """The log of finished gradings: ``(submission_id, worker, started_at, finished_at, state, score)``."""
        sql = "SELECT submission_id, worker, started_at, finished_at, state, score FROM portal_gradings"
        params: tuple[int, ...] = ()
        if submission_id is not None:
            sql += " WHERE submission_id = ?"
            params = (submission_id,)
        return self._read(lambda c: [tuple(r) for r in c.execute(sql + " ORDER BY id", params)])

    # -- releases ----------------------------------------------------------

    def release(self, assignment: str, by: str) -> None:
        """Show students the full grades of an assignment (hidden checks' names and outcomes)."""
        now = iso(self.clock())
        self._write(lambda c: c.execute(
            "INSERT INTO portal_releases (assignment, released_at, released_by) VALUES (?, ?, ?) "
            "ON CONFLICT (assignment) DO NOTHING", (assignment, now, by)))

    def unrelease(self, assignment: str) -> None:
        self._write(lambda c: c.execute("DELETE FROM portal_releases WHERE assignment = ?", (assignment,)))

    def released(self, assignment: str) -> Release | None:
        row = self._read(lambda c: c.execute(
            "SELECT assignment, released_at, released_by FROM portal_releases WHERE assignment = ?",
            (assignment,)).fetchone())
        return None if row is None else Release(*row)

    # -- secrets -----------------------------------------------------------

    def secret_key(self) -> str:
        """The key that signs session cookies: made once, kept in the file, so restarts keep people signed in."""
        candidate = secrets.token_hex(32)

        def write(conn: sqlite3.Connection) -> str:
            conn.execute("INSERT OR IGNORE INTO portal_meta (key, value) VALUES ('secret_key', ?)", (candidate,))
            return str(conn.execute("SELECT value FROM portal_meta WHERE key = 'secret_key'").fetchone()[0])

        return self._write(write)

    # -- plumbing ----------------------------------------------------------

    def _write(self, fn: Callable[[sqlite3.Connection], _T]) -> _T:
        return self.db.write(fn)

    def _read(self, fn: Callable[[sqlite3.Connection], _T]) -> _T:
        return self.db.read(fn)

    def _read_one(self, fn: Callable[[sqlite3.Connection], _T]) -> _T:
        """A read of a single statement (the requests polled most often make only such reads)."""
        return self.db.read_one(fn)


_INFRA_MESSAGE = ("The grader could not finish this submission. It is not your fault: the course staff have been "
                  "told and can grade it again.")


def _recent_uploads(conn: sqlite3.Connection, student: str, now: datetime) -> list[str]:
    """Upload times of the student in the hour before ``now``, oldest first: their submissions, and the uploads
    refused or still being checked (an accepted attempt is counted as its submission)."""
    since = iso(now - _HOUR)
    return [r[0] for r in conn.execute(
        "SELECT submitted_at AS t FROM portal_submissions WHERE student = ? AND submitted_at > ? "
        "UNION ALL SELECT sent_at AS t FROM portal_upload_attempts WHERE student = ? AND sent_at > ? "
        "AND outcome != 'accepted' ORDER BY t", (student, since, student, since))]


def _user_filter(role: str | None, search: str | None) -> tuple[str, tuple[str, ...]]:
    where, params = [], []
    if role is not None:
        where.append("role = ?")
        params.append(role)
    if search:
        pattern = "%" + search.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"
        where.append("(id LIKE ? ESCAPE '\\' OR name LIKE ? ESCAPE '\\' OR email LIKE ? ESCAPE '\\')")
        params += [pattern] * 3
    return (" WHERE " + " AND ".join(where) if where else ""), tuple(params)


def _user(row: Any) -> User | None:
    return None if row is None else User(*row)


def _submission(row: Any) -> PortalSubmission | None:
    return None if row is None else PortalSubmission(*row)
