"""The gradebook: every grading result, stored in one SQLite file.

Writes are idempotent, keyed by assignment, student and the submission's
sha256: grading the same file again replaces its row, a different file from
the same student adds an attempt to their history. The attempt that counts is
the student's latest (by submission time, then grading time). Instructor
overrides live in their own table, keyed by assignment, student and check, so
they survive regrading.

Several processes may open the same file at once (a batch run and a report,
say): the database is in WAL mode, so readers never wait for a writer and a
writer waits up to ``timeout_s`` (then retries with backoff) for another
writer. One ``Gradebook`` holds one connection; threads may share it, its
calls are serialised.

>>> import tempfile
>>> from grader.core.results import CheckResult, SubmissionResult
>>> with tempfile.TemporaryDirectory() as tmp, Gradebook(Path(tmp) / "grades.db") as gb:
...     check = CheckResult("q1_value", "q1", 2.0, 3.0, "failed", "", "visible")
...     result = SubmissionResult("hw1", "1", "alice", "alice.ipynb", "ab12", "graded", [check])
...     _ = gb.record(result, submitted_at="2024-03-01T12:00:00+00:00")
...     gb.add_override("hw1", "alice", "q1_value", 3.0, "regrade request", "ta")
...     [(row["student"], row["score"]) for row in gb.effective_scores("hw1")]
[('alice', 3.0)]
"""

from __future__ import annotations

import csv
import io
import json
import math
import sqlite3
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any, TypeVar

from grader.core.errors import GradebookError
from grader.core.results import SubmissionResult, fit_result, write_bytes_atomic
from grader.records import manual_tables
from grader.records.sqlite import Schema, SqliteFile

SCHEMA_VERSION = 1

# ``_MIGRATIONS[v]`` takes a gradebook from schema version ``v`` to ``v + 1``
# (version 0 is an empty file). To change the schema, append a step and bump
# SCHEMA_VERSION; never edit a step that has shipped.
_MIGRATIONS: tuple[tuple[str, ...], ...] = (
    (
        """CREATE TABLE IF NOT EXISTS meta (
            key TEXT PRIMARY KEY,
            value TEXT NOT NULL
        )""",
        """CREATE TABLE submissions (
            id INTEGER PRIMARY KEY,
            assignment TEXT NOT NULL,
            assignment_version TEXT NOT NULL,
            student TEXT NOT NULL,
            sha256 TEXT NOT NULL,
            path TEXT NOT NULL,
            submitted_at TEXT,
            graded_at TEXT NOT NULL,
            status TEXT NOT NULL,
            score REAL NOT NULL,
            max_score REAL NOT NULL,
            error TEXT,
            duration_s REAL NOT NULL,
            result_json TEXT NOT NULL,
            late_days REAL,
            penalty REAL,
            UNIQUE (assignment, student, sha256)
        )""",
        "CREATE INDEX submissions_by_sha256 ON submissions (assignment, sha256)",
        """CREATE TABLE check_results (
            submission_id INTEGER NOT NULL REFERENCES submissions (id) ON DELETE CASCADE,
            position INTEGER NOT NULL,
            name TEXT NOT NULL,
            question TEXT NOT NULL,
            score REAL NOT NULL,
            max_score REAL NOT NULL,
            status TEXT NOT NULL,
            visibility TEXT NOT NULL,
            output TEXT NOT NULL,
            PRIMARY KEY (submission_id, name)
        )""",
        """CREATE TABLE overrides (
            id INTEGER PRIMARY KEY,
            assignment TEXT NOT NULL,
            student TEXT NOT NULL,
            check_name TEXT NOT NULL,
            score REAL NOT NULL,
            reason TEXT NOT NULL,
            author TEXT NOT NULL,
            created_at TEXT NOT NULL,
            sha256 TEXT NOT NULL
        )""",
        "CREATE INDEX overrides_by_student ON overrides (assignment, student, check_name)",
    ),
)
SCHEMA = Schema("the gradebook's tables", SCHEMA_VERSION, _MIGRATIONS, "meta", "schema_version")

_SUBMISSION_COLUMNS = (
    "id, assignment, assignment_version, student, sha256, path, submitted_at, graded_at, "
    "status, score, max_score, error, duration_s, late_days, penalty"
)
# The attempt that counts is the latest submitted; an unknown submission time
# counts as the grading time.
_NEWEST_FIRST = "COALESCE(submitted_at, graded_at) DESC, graded_at DESC, id DESC"
_CURRENT_TEMPLATE = f"""
    SELECT {_SUBMISSION_COLUMNS}, n_attempts FROM (
        SELECT {_SUBMISSION_COLUMNS},
               ROW_NUMBER() OVER (PARTITION BY student ORDER BY {_NEWEST_FIRST}) AS rank,
               COUNT(*) OVER (PARTITION BY student) AS n_attempts
        FROM submissions WHERE assignment = ?{{students}}
    ) WHERE rank = 1
"""  # noqa: S608 - only constant column lists are interpolated


def _current_sql(students: list[str] | None) -> str:
    """The current attempts of an assignment, of every student or of ``students`` only (one ? each)."""
    if students is None:
        return _CURRENT_TEMPLATE.format(students="")
    return _CURRENT_TEMPLATE.format(students=f" AND student IN ({', '.join('?' for _ in students)})")


CURRENT_ATTEMPTS_SQL = _current_sql(None)
"""The current attempt of every student of one assignment (``?``: the assignment); manual grading builds on it."""

_T = TypeVar("_T")


@dataclass(frozen=True)
class SubmissionRow:
    """One graded attempt as stored in the ``submissions`` table."""

    id: int
    assignment: str
    assignment_version: str
    student: str
    sha256: str
    path: str
    submitted_at: str | None
    """When the student handed it in (ISO 8601, UTC), if known."""
    graded_at: str
    """When it was graded (ISO 8601, UTC)."""
    status: str
    """``graded`` or ``failed`` (see ``SubmissionResult.status``)."""
    score: float
    """Sum of the check scores, before overrides."""
    max_score: float
    error: str | None
    duration_s: float
    late_days: float | None
    penalty: float | None
    """The late penalty as the caller recorded it; the gradebook does not apply it."""


@dataclass(frozen=True)
class Override:
    """An instructor's replacement score for one check of one student."""

    id: int
    assignment: str
    student: str
    check_name: str
    score: float
    reason: str
    author: str
    created_at: str
    sha256: str
    """The submission that was current when the override was made (for the record only)."""


class Gradebook:
    """An SQLite gradebook; see the module docstring.

    Args:
        path: the database file; it and its folder are created if missing.
        timeout_s: how long one statement waits for another process's lock.
        retries: how many more times a statement still locked after ``timeout_s``
            is tried (with a growing pause) before ``GradebookError`` is raised.

    Raises:
        GradebookError: the file cannot be opened, is not a gradebook, stays
            locked, or was written by a newer rlgrade.
    """

    def __init__(self, path: Path, *, timeout_s: float = 10.0, retries: int = 2) -> None:
        self.path = Path(path)
        self.timeout_s = timeout_s
        self.retries = retries
        self.db = SqliteFile(self.path, timeout_s=timeout_s, retries=retries)
        """The file's connection layer (:mod:`grader.records.sqlite`)."""
        try:
            self.db.migrate(SCHEMA, manual_tables.SCHEMA)
        except BaseException:
            self.close()
            raise

    # -- lifecycle ---------------------------------------------------------

    def close(self) -> None:
        """Close the connection; later calls raise ``GradebookError``. Closing twice is fine."""
        self.db.close()

    def __enter__(self) -> Gradebook:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Gradebook({str(self.path)!r})"

    @property
    def schema_version(self) -> int:
        """The schema version of the open file (``SCHEMA_VERSION`` once opened)."""
        return self._read(SCHEMA.stored_version)

    # -- writing -----------------------------------------------------------

    def record(
        self,
        result: SubmissionResult,
        submitted_at: str | None = None,
        *,
        late_days: float | None = None,
        penalty: float | None = None,
    ) -> int:
        """Store one result and its checks in one transaction; return the submission's id.

        Recording the same (assignment, student, sha256) again replaces that
        row and its checks and keeps its id; a submission time, late days or
        penalty left as ``None`` keeps what was stored before.

        Args:
            result: what grading produced.
            submitted_at: when the student handed it in (ISO 8601; no offset
                means UTC). ``None``: unknown, the grading time stands in for it.
            late_days: days past the deadline, if the caller computed them.
            penalty: the late penalty applied, stored for reports.

        Raises:
            GradebookError: a bad time stamp, two checks with one name, or a
                gradebook that cannot be written.
        """
        submitted = None if submitted_at is None else _utc_iso(submitted_at, "submitted_at")
        graded = _utc_iso(result.graded_at, "graded_at") if result.graded_at else _now()
        names = [t.name for t in result.tests]
        if len(set(names)) != len(names):
            dupes = sorted({n for n in names if names.count(n) > 1})
            raise GradebookError(f"result of {result.student} for {result.assignment} has duplicate checks {dupes}")
        # The engine already cuts what it grades; a result from elsewhere (an old file, a test) is cut here.
        data = fit_result(result).to_json()
        data["graded_at"] = graded
        values = {
            "assignment_version": result.assignment_version,
            "path": result.submission_path,
            "graded_at": graded,
            "status": result.status,
            "score": result.score,
            "max_score": result.max_score,
            "error": result.error,
            "duration_s": result.duration_s,
            "result_json": json.dumps(data, ensure_ascii=False),
        }
        key = (result.assignment, result.student, result.sha256)

        def write(conn: sqlite3.Connection) -> int:
            row = conn.execute(
                "SELECT id FROM submissions WHERE assignment = ? AND student = ? AND sha256 = ?", key
            ).fetchone()
            if row is None:
                cur = conn.execute(
                    "INSERT INTO submissions (assignment, student, sha256, submitted_at, late_days, penalty, "
                    "assignment_version, path, graded_at, status, score, max_score, error, duration_s, result_json) "
                    "VALUES (:assignment, :student, :sha256, :submitted_at, :late_days, :penalty, "
                    ":assignment_version, :path, :graded_at, :status, :score, :max_score, :error, :duration_s, "
                    ":result_json)",
                    {**values, "assignment": key[0], "student": key[1], "sha256": key[2],
                     "submitted_at": submitted, "late_days": late_days, "penalty": penalty},
                )
                sid = int(cur.lastrowid or 0)
            else:
                sid = int(row[0])
                conn.execute(
                    "UPDATE submissions SET assignment_version = :assignment_version, path = :path, "
                    "graded_at = :graded_at, status = :status, score = :score, max_score = :max_score, "
                    "error = :error, duration_s = :duration_s, result_json = :result_json, "
                    "submitted_at = COALESCE(:submitted_at, submitted_at), "
                    "late_days = COALESCE(:late_days, late_days), penalty = COALESCE(:penalty, penalty) "
                    "WHERE id = :id",
                    {**values, "submitted_at": submitted, "late_days": late_days, "penalty": penalty, "id": sid},
                )
                conn.execute("DELETE FROM check_results WHERE submission_id = ?", (sid,))
            conn.executemany(
                "INSERT INTO check_results (submission_id, position, name, question, score, max_score, status, "
                "visibility, output) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [(sid, i, t.name, t.question, t.score, t.max_score, t.status, t.visibility, t.output)
                 for i, t in enumerate(result.tests)],
            )
            manual_tables.store_answers(conn, sid, result.tests)
            return sid

        return self._write(write)

    def add_override(
        self, assignment: str, student: str, check_name: str, score: float, reason: str, author: str
    ) -> None:
        """Replace the score of one check of a student's current submission.

        The override is kept when the submission is regraded or resubmitted;
        the latest override of a check wins. It is applied (capped to the
        check's points) to whichever attempt is current.

        Raises:
            GradebookError: the student has no submission, the check is not in
                it, the score is outside ``0..max_score``, or no reason is given.
        """
        if not reason.strip():
            raise GradebookError("an override needs a reason (it is kept for the record)")
        if not author.strip():
            raise GradebookError("an override needs an author")
        if not isinstance(score, int | float) or not math.isfinite(score):
            raise GradebookError(f"override score must be a finite number, got {score!r}")

        def write(conn: sqlite3.Connection) -> None:
            current = _current_row(conn, assignment, student)
            if current is None:
                known = ", ".join(_students(conn, assignment)[:10]) or "none"
                raise GradebookError(
                    f"{student!r} has no graded submission for {assignment!r}, so there is nothing to override "
                    f"(students with results: {known})"
                )
            checks = dict(conn.execute(
                "SELECT name, max_score FROM check_results WHERE submission_id = ? ORDER BY position", (current.id,)
            ).fetchall())
            if check_name not in checks:
                raise GradebookError(
                    f"the current submission of {student} for {assignment} has no check {check_name!r} "
                    f"(it has: {', '.join(checks) or 'none'})"
                )
            if not 0 <= score <= checks[check_name]:
                raise GradebookError(
                    f"override score {score} for {check_name} is outside 0..{checks[check_name]:g}, "
                    "the check's points"
                )
            conn.execute(
                "INSERT INTO overrides (assignment, student, check_name, score, reason, author, created_at, sha256) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (assignment, student, check_name, float(score), reason, author, _now(), current.sha256),
            )

        self._write(write)

    # -- reading -----------------------------------------------------------

    def has_result(self, assignment: str, assignment_version: str, sha256: str, student: str | None = None) -> bool:
        """Whether this file was already graded for this version of the assignment (to resume a batch)."""
        sql = "SELECT 1 FROM submissions WHERE assignment = ? AND assignment_version = ? AND sha256 = ?"
        params: tuple[str, ...] = (assignment, assignment_version, sha256)
        if student is not None:
            sql += " AND student = ?"
            params += (student,)
        return self._read(lambda c: c.execute(sql + " LIMIT 1", params).fetchone() is not None)

    def students(self, assignment: str) -> list[str]:
        """The students with at least one result for the assignment, sorted."""
        return self._read(lambda c: _students(c, assignment))

    def current(self, assignment: str) -> list[SubmissionRow]:
        """Each student's attempt that counts (latest submitted), sorted by student."""
        return self._read(
            lambda c: [_row(r[:-1]) for r in c.execute(_current_sql(None) + " ORDER BY student", (assignment,))]
        )

    def history(self, assignment: str, student: str) -> list[SubmissionRow]:
        """All attempts of one student, newest (the one that counts) first."""
        sql = (f"SELECT {_SUBMISSION_COLUMNS} FROM submissions "  # noqa: S608 - constants only
               f"WHERE assignment = ? AND student = ? ORDER BY {_NEWEST_FIRST}")
        return self._read(lambda c: [_row(r) for r in c.execute(sql, (assignment, student))])

    def result(self, assignment: str, student: str, sha256: str | None = None) -> SubmissionResult | None:
        """The full stored result of the student's current attempt (or of the attempt ``sha256``).

        Artifacts come back without their data and ``executed_notebook`` is
        not kept, as in ``SubmissionResult.to_json``. Overrides are not applied.
        """
        def read(conn: sqlite3.Connection) -> str | None:
            if sha256 is not None:
                row = conn.execute(
                    "SELECT result_json FROM submissions WHERE assignment = ? AND student = ? AND sha256 = ?",
                    (assignment, student, sha256),
                ).fetchone()
                return None if row is None else str(row[0])
            current = _current_row(conn, assignment, student)
            if current is None:
                return None
            return str(conn.execute("SELECT result_json FROM submissions WHERE id = ?", (current.id,)).fetchone()[0])

        text = self._read(read)
        return None if text is None else SubmissionResult.from_json(json.loads(text))

    def overrides(self, assignment: str, student: str | None = None) -> list[Override]:
        """Every override ever made (not only the ones in force), by student then age."""
        sql = ("SELECT id, assignment, student, check_name, score, reason, author, created_at, sha256 "
               "FROM overrides WHERE assignment = ?")
        params: tuple[str, ...] = (assignment,)
        if student is not None:
            sql += " AND student = ?"
            params += (student,)
        return self._read(lambda c: [Override(*r) for r in c.execute(sql + " ORDER BY student, id", params)])

    def effective_scores(self, assignment: str, students: Iterable[str] | None = None) -> list[dict[str, Any]]:
        """Each student's grade: the current attempt with overrides applied, sorted by student.

        Each dict has ``student``, ``score``, ``max_score``, ``status``,
        ``sha256``, ``submitted_at``, ``graded_at``, ``n_attempts``,
        ``overridden`` (whether an override is in force on a check) and also
        ``assignment_version``, ``late_days``, ``penalty``, and ``checks``
        (check name to score after overrides, in the result's order).

        Manual parts (graded by TAs, :mod:`grader.manual`) are in ``checks``
        too, with the score of the TA's grading in force (0 while none is);
        ``pending`` sums the points still waiting for a TA and ``manual``
        maps each manual part to ``{"score", "grader", "graded_at",
        "pending"}``. An override beats a TA's grading.

        Args:
            assignment: which assignment.
            students: only these students (a page of a gradebook, one student's own grade); the
                work then grows with their number, not with the class's.
        """
        wanted = None if students is None else sorted(set(students))
        if wanted is not None and not wanted:
            return []
        params = (assignment, *(wanted or ()))

        def read(conn: sqlite3.Connection) -> list[dict[str, Any]]:
            current = _current_sql(wanted)
            rows = conn.execute(current + " ORDER BY student", params).fetchall()
            checks: dict[int, list[tuple[str, float, float, str]]] = {}
            for sid, name, score, max_score, visibility in conn.execute(
                f"WITH cur AS ({current}) SELECT c.submission_id, c.name, c.score, c.max_score, "  # noqa: S608
                "c.visibility FROM cur JOIN check_results c ON c.submission_id = cur.id "
                "ORDER BY c.submission_id, c.position",
                params,
            ):
                checks.setdefault(sid, []).append((name, score, max_score, visibility))
            latest: dict[tuple[str, str], float] = {}
            who = "" if wanted is None else f" AND student IN ({', '.join('?' for _ in wanted)})"
            sql = f"SELECT student, check_name, score FROM overrides WHERE assignment = ?{who} ORDER BY id"  # noqa: S608
            for student, check_name, score in conn.execute(sql, params):
                latest[(student, check_name)] = score
            gradings = manual_tables.current_gradings(conn, assignment, {int(r[0]): str(r[3]) for r in rows})
            return [_effective(_row(r[:-1]), int(r[-1]), checks.get(r[0], []), latest, gradings) for r in rows]

        return self._read(read)

    def check_score_counts(self, assignment: str) -> dict[str, dict[float, int]]:
        """How many current attempts got each score on each check, overrides applied (for pass rates).

        Check name -> {score after overrides: attempts}. The raw scores are counted by one grouped
        query over the class; the (few) overridden checks are then corrected one by one, which keeps
        the work proportional to the class, not to the class times its overrides.
        """
        current = _current_sql(None)
        raw_sql = (f"WITH cur AS ({current}) SELECT c.name, c.score, COUNT(*) "  # noqa: S608 - constants only
                   "FROM cur JOIN check_results c ON c.submission_id = cur.id GROUP BY c.name, c.score")

        def read(conn: sqlite3.Connection) -> dict[str, dict[float, int]]:
            counts: dict[str, dict[float, int]] = {}
            for name, score, n in conn.execute(raw_sql, (assignment,)):
                counts.setdefault(name, {})[float(score)] = int(n)
            latest: dict[tuple[str, str], float] = {}
            for student, check_name, score in conn.execute(
                "SELECT student, check_name, score FROM overrides WHERE assignment = ? ORDER BY id", (assignment,)
            ):
                latest[(student, check_name)] = float(score)
            if not latest:
                return counts
            students = sorted({student for student, _ in latest})
            sql = (f"WITH cur AS ({_current_sql(students)}) SELECT cur.student, c.name, c.score, "  # noqa: S608
                   "c.max_score FROM cur JOIN check_results c ON c.submission_id = cur.id")
            for student, name, score, max_score in conn.execute(sql, (assignment, *students)):
                override = latest.get((student, name))
                if override is None:
                    continue
                raw, effective = float(score), min(max(override, 0.0), float(max_score))
                counts[name][raw] -= 1
                if not counts[name][raw]:
                    del counts[name][raw]
                counts[name][effective] = counts[name].get(effective, 0) + 1
            return counts

        return self._read(read)

    def count_students(self, assignment: str) -> int:
        """How many students have a result for the assignment."""
        return self._read(lambda c: int(c.execute(
            "SELECT COUNT(DISTINCT student) FROM submissions WHERE assignment = ?", (assignment,)).fetchone()[0]))

    def export_csv(self, assignment: str, path: Path, checks: list[str] | None = None) -> None:
        """Write the grades (``effective_scores``) as CSV, atomically, one row per student.

        Columns: ``student``, ``score``, ``max_score``, ``status``, one per
        check (score after overrides; empty when the attempt has no such
        check), ``submitted_at``, ``sha256``.

        Args:
            assignment: which assignment.
            path: the CSV file, replaced in one step.
            checks: the check columns, in order; default: every check found
                in a current attempt, in the order results list them.
        """
        grades = self.effective_scores(assignment)
        if checks is None:
            checks = list(dict.fromkeys(name for g in grades for name in g["checks"]))
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(["student", "score", "max_score", "status", *checks, "submitted_at", "sha256"])
        for g in grades:
            writer.writerow([
                g["student"], _fmt(g["score"]), _fmt(g["max_score"]), g["status"],
                *(_fmt(g["checks"].get(name)) for name in checks),
                g["submitted_at"] or "", g["sha256"],
            ])
        try:
            write_bytes_atomic(Path(path), out.getvalue().encode("utf-8"))
        except OSError as exc:
            raise GradebookError(f"cannot write the grades to {path}: {exc}") from exc

    # -- plumbing ----------------------------------------------------------

    # -- for modules that keep their own tables in this file (grader.manual) ----------------------

    def read_transaction(self, fn: Callable[[sqlite3.Connection], _T]) -> _T:
        """Run ``fn(conn)`` in one read transaction (a consistent snapshot) of this gradebook's connection."""
        return self._read(fn)

    def write_transaction(self, fn: Callable[[sqlite3.Connection], _T]) -> _T:
        """Run ``fn(conn)`` in one write transaction (``BEGIN IMMEDIATE``, retried while the file is locked)."""
        return self._write(fn)

    def _write(self, fn: Callable[[sqlite3.Connection], _T]) -> _T:
        return self.db.write(fn)

    def _read(self, fn: Callable[[sqlite3.Connection], _T]) -> _T:
        return self.db.read(fn)


def _row(values: tuple[Any, ...] | sqlite3.Row) -> SubmissionRow:
    return SubmissionRow(*values)


def _current_row(conn: sqlite3.Connection, assignment: str, student: str) -> SubmissionRow | None:
    row = conn.execute(
        f"SELECT {_SUBMISSION_COLUMNS} FROM submissions WHERE assignment = ? AND student = ? "  # noqa: S608
        f"ORDER BY {_NEWEST_FIRST} LIMIT 1",
        (assignment, student),
    ).fetchone()
    return None if row is None else _row(row)


def _students(conn: sqlite3.Connection, assignment: str) -> list[str]:
    sql = "SELECT DISTINCT student FROM submissions WHERE assignment = ? ORDER BY student"
    return [r[0] for r in conn.execute(sql, (assignment,))]


def _effective(
    row: SubmissionRow, n_attempts: int, checks: list[tuple[str, float, float, str]],
    latest: dict[tuple[str, str], float], gradings: dict[tuple[str, str], manual_tables.CurrentGrading],
) -> dict[str, Any]:
    scores: dict[str, float] = {}
    manual: dict[str, dict[str, Any]] = {}
    overridden = False
    pending = 0.0
    for name, recorded, max_score, visibility in checks:
        score = recorded
        override = latest.get((row.student, name))
        if visibility == "manual":
            grading = gradings.get((row.student, name))
            waiting = grading is None and override is None and row.status != "failed"
            score = grading.score(max_score) if grading is not None else 0.0
            manual[name] = {"score": None if waiting else score, "pending": waiting,
                            "grader": grading.grader if grading else None,
                            "graded_at": grading.graded_at if grading else None}
            pending += max_score if waiting else 0.0
        if override is not None:
            # The check's points may have changed since the override was made.
            score = min(max(override, 0.0), max_score)
            overridden = True
            if name in manual:
                manual[name]["score"] = score
        scores[name] = score
    return {
        "student": row.student,
        "score": round(sum(scores.values()), 6) if checks else row.score,
        "max_score": row.max_score,
        "status": row.status,
        "sha256": row.sha256,
        "submitted_at": row.submitted_at,
        "graded_at": row.graded_at,
        "n_attempts": n_attempts,
        "overridden": overridden,
        "assignment_version": row.assignment_version,
        "late_days": row.late_days,
        "penalty": row.penalty,
        "checks": scores,
        "pending": round(pending, 6),
        "manual": manual,
    }


def _utc_iso(value: str, what: str) -> str:
    """Normalise an ISO 8601 time to UTC so that stored times sort as text."""
    try:
        moment = datetime.fromisoformat(value)
    except (TypeError, ValueError):
        raise GradebookError(
            f"{what} {value!r} is not an ISO 8601 time such as 2024-03-01T23:59:00+00:00"
        ) from None
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=UTC)
    return moment.astimezone(UTC).isoformat()


def _now() -> str:
    return datetime.now(UTC).isoformat()


def _fmt(value: float | None) -> str:
    if value is None:
        return ""
    text = f"{value:.6f}".rstrip("0").rstrip(".")
    return "0" if text == "-0" else text
