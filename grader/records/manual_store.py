"""TAs' side of manual grading, in the gradebook file: rubrics, gradings, claims and regrade requests.

:class:`ManualBook` works through a :class:`~grader.records.gradebook.Gradebook` (its
connection, transactions, retries and error messages) on the tables of
:mod:`grader.records.manual_tables`.

- **Rubrics are shared.** A part's rubric is copied from ``assignment.toml`` the
  first time it is needed (:meth:`ManualBook.ensure`); from then on TAs edit it
  here. A grading stores which items applied, never their points, so changing an
  item's points re-scores every answer that has it. Every change is kept in the
  part's history, with how many gradings it touched.
- **Two TAs never overwrite each other.** :meth:`ManualBook.next_answer` hands a
  TA the next answer and *claims* it for :data:`CLAIM_TTL_S` seconds, skipping
  answers someone else holds; a TA's first edit of an answer claims it too
  (:meth:`ManualBook.claim`). Merely reading an answer claims nothing. Saving
  is *versioned*: a save names the version it was based on, and if another TA
  saved in between it is refused with
  :class:`GradingConflict`, which says who graded and how.
- **Regrade requests** name one check or manual part of the student's current
  submission. Accepting one records an override (``Gradebook.add_override``)
  whose reason is the request; declining keeps the reply for the student.

>>> import tempfile
>>> from pathlib import Path
>>> from grader.records.gradebook import Gradebook
>>> with tempfile.TemporaryDirectory() as tmp, Gradebook(Path(tmp) / "g.db") as gb:
...     book = ManualBook(gb)
...     item = book.add_item("hw1", "q1_why", "names the key", 2.0, "tara")
...     [(i.description, i.points) for i in book.rubric("hw1", "q1_why")]
[('names the key', 2.0)]
"""

from __future__ import annotations

import json
import math
import sqlite3
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from grader.core.errors import GradebookError, GraderError, UsageError
from grader.course.config import Assignment
from grader.records.gradebook import CURRENT_ATTEMPTS_SQL, Gradebook
from grader.records.manual_tables import current_gradings

__all__ = ["CLAIM_TTL_S", "AnswerRow", "Grading", "GradingConflict", "ManualBook", "RegradeRequest", "RubricChange",
           "RubricItem"]

CLAIM_TTL_S = 600.0
"""How long a claim (being handed an answer by "next", or a first edit) keeps other TAs' "next" away from it."""
MAX_COMMENT_CHARS = 10_000
MAX_MESSAGE_CHARS = 4_000


class GradingConflict(GraderError):
    """Another TA saved this answer's grading since it was opened (or the student changed the answer)."""

    exit_code = 2

    def __init__(self, message: str, current: Grading | None = None) -> None:
        super().__init__(message)
        self.current = current


@dataclass(frozen=True)
class RubricItem:
    """One item of a part's shared rubric."""

    id: int
    assignment: str
    part: str
    position: int
    description: str
    points: float
    """Added to the score when the item applies (negative: taken off)."""
    created_by: str
    created_at: str
    deleted_at: str | None


@dataclass(frozen=True)
class RubricChange:
    """One entry of a rubric's history."""

    id: int
    item_id: int
    action: str
    """``created``, ``changed`` or ``deleted``."""
    old_description: str | None
    new_description: str | None
    old_points: float | None
    new_points: float | None
    affected: int
    """Gradings that had the item (and so were re-scored)."""
    author: str
    created_at: str


@dataclass(frozen=True)
class Grading:
    """A TA's grading of one student's answer to one part."""

    id: int
    assignment: str
    student: str
    part: str
    answer_sha256: str
    """The answer that was graded; the grading counts only while the current submission holds it."""
    item_ids: tuple[int, ...]
    adjustment: float
    """Points added (or taken off) on top of the items."""
    comment: str
    grader: str
    graded_at: str
    version: int
    """1 for the first save, then one more per save."""


@dataclass(frozen=True)
class AnswerRow:
    """One student's current answer to a part, and where its grading stands."""

    student: str
    submission_id: int
    sha256: str
    """The current submission's file hash."""
    answer_sha256: str
    found: bool
    blank: bool
    max_points: float
    grading: Grading | None
    """The latest grading of this student's answer to the part (maybe of an earlier answer: see ``status``)."""
    score: float | None
    """The part's score while a grading is in force, else ``None``."""
    claimed_by: str | None
    claimed_at: str | None

    @property
    def status(self) -> str:
        """``graded``, ``changed`` (graded, but the student has changed the answer since) or ``ungraded``."""
        if self.grading is None:
            return "ungraded"
        return "graded" if self.grading.answer_sha256 == self.answer_sha256 else "changed"


@dataclass(frozen=True)
class RegradeRequest:
    """A student's request to look again at one check or manual part."""

    id: int
    assignment: str
    student: str
    target: str
    target_kind: str
    """``check`` or ``manual``."""
    sha256: str
    """The submission it was about."""
    message: str
    created_at: str
    state: str
    """``open``, ``accepted`` or ``declined``."""
    reply: str
    answered_by: str | None
    answered_at: str | None
    old_score: float | None
    new_score: float | None


_ITEM_COLUMNS = "id, assignment, part, position, description, points, created_by, created_at, deleted_at"
_GRADING_COLUMNS = "id, assignment, student, part, answer_sha256, adjustment, comment, grader, graded_at, version"
_REQUEST_COLUMNS = ("id, assignment, student, target, target_kind, sha256, message, created_at, state, reply, "
                    "answered_by, answered_at, old_score, new_score")
_CONFIG_AUTHOR = "assignment.toml"


def _now() -> datetime:
    return datetime.now(UTC)


def _iso(moment: datetime) -> str:
    return moment.astimezone(UTC).isoformat(timespec="microseconds")


class ManualBook:
    """Manual grading in one gradebook file; see the module docstring.

    Args:
        book: the open gradebook (its connection and transactions are used).
        clock: the time source (tests pass a fake one).
    """

    def __init__(self, book: Gradebook, *, clock: Callable[[], datetime] = _now) -> None:
        self.book = book
        self.clock = clock

    # -- parts and rubrics -----------------------------------------------------------

    def ensure(self, assignment: Assignment) -> None:
        """Copy the assignment's manual parts (scoring, points) and their initial rubrics into the gradebook.

        A rubric is copied once, when its part has no items yet; later edits to ``assignment.toml``'s rubric
        do not replace TAs' edits. The scoring and the points always follow ``assignment.toml``.
        """
        wanted = {p.name: p for p in assignment.manual}
        if not wanted:
            return

        def seeded(conn: sqlite3.Connection) -> bool:
            parts = {r[0]: (r[1], r[2]) for r in conn.execute(
                "SELECT part, scoring, points FROM manual_parts WHERE assignment = ?", (assignment.name,))}
            with_items = {r[0] for r in conn.execute(
                "SELECT DISTINCT part FROM manual_rubric_items WHERE assignment = ?", (assignment.name,))}
            return all(parts.get(n) == (p.scoring, p.points) and (n in with_items or not p.rubric)
                       for n, p in wanted.items())

        if self.book.read_transaction(seeded):
            return
        now = _iso(self.clock())

        def write(conn: sqlite3.Connection) -> None:
            for name, part in wanted.items():
                conn.execute(
                    "INSERT INTO manual_parts (assignment, part, scoring, points, created_at) VALUES (?, ?, ?, ?, ?) "
                    "ON CONFLICT (assignment, part) DO UPDATE SET scoring = excluded.scoring, points = excluded.points",
                    (assignment.name, name, part.scoring, part.points, now))
                has = conn.execute("SELECT 1 FROM manual_rubric_items WHERE assignment = ? AND part = ? LIMIT 1",
                                   (assignment.name, name)).fetchone()
                if has is None:
                    for spec in part.rubric:
                        self._insert_item(conn, assignment.name, name, spec.description, spec.points, _CONFIG_AUTHOR,
                                          now)

        self.book.write_transaction(write)

    def rubric(self, assignment: str, part: str, *, deleted: bool = False) -> list[RubricItem]:
        """The part's rubric items in order (``deleted``: the deleted ones too)."""
        sql = f"SELECT {_ITEM_COLUMNS} FROM manual_rubric_items WHERE assignment = ? AND part = ?"  # noqa: S608
        if not deleted:
            sql += " AND deleted_at IS NULL"
        return self.book.read_transaction(lambda c: [RubricItem(*r) for r in c.execute(
            sql + " ORDER BY position, id", (assignment, part))])

    def item(self, item_id: int) -> RubricItem | None:
        row = self.book.read_transaction(lambda c: c.execute(
            f"SELECT {_ITEM_COLUMNS} FROM manual_rubric_items WHERE id = ?", (item_id,)).fetchone())  # noqa: S608
        return None if row is None else RubricItem(*row)

    def add_item(self, assignment: str, part: str, description: str, points: float, author: str) -> RubricItem:
        """Add an item at the end of the part's rubric.

        Raises:
            UsageError: an empty description or points that are not a finite number.
        """
        description, points = _item_fields(description, points)
        now = _iso(self.clock())
        item_id = self.book.write_transaction(
            lambda c: self._insert_item(c, assignment, part, description, points, author, now))
        found = self.item(item_id)
        if found is None:  # pragma: no cover - the row was written in the transaction above
            raise GradebookError("the rubric item just added cannot be read back")
        return found

    def change_item(self, item_id: int, *, author: str, description: str | None = None,
                    points: float | None = None) -> int:
        """Change an item's description and/or points; return how many gradings have it (all re-scored).

        Raises:
            UsageError: no such item (or it is deleted), or bad values.
        """
        def write(conn: sqlite3.Connection) -> int:
            old = self._live_item(conn, item_id)
            new_description, new_points = _item_fields(description if description is not None else old.description,
                                                       points if points is not None else old.points)
            if (new_description, new_points) == (old.description, old.points):
                return 0
            affected = self._uses(conn, item_id)
            conn.execute("UPDATE manual_rubric_items SET description = ?, points = ? WHERE id = ?",
                         (new_description, new_points, item_id))
            self._log_change(conn, old, "changed", new_description, new_points, affected, author)
            return affected

        return self.book.write_transaction(write)

    def delete_item(self, item_id: int, *, author: str) -> int:
        """Delete an item: gradings that had it lose its points. Return how many gradings had it."""
        def write(conn: sqlite3.Connection) -> int:
            old = self._live_item(conn, item_id)
            affected = self._uses(conn, item_id)
            conn.execute("UPDATE manual_rubric_items SET deleted_at = ? WHERE id = ?",
                         (_iso(self.clock()), item_id))
            self._log_change(conn, old, "deleted", None, None, affected, author)
            return affected

        return self.book.write_transaction(write)

    def history(self, assignment: str, part: str) -> list[RubricChange]:
        """Every change to the part's rubric, oldest first."""
        return self.book.read_transaction(lambda c: [RubricChange(*r) for r in c.execute(
            "SELECT id, item_id, action, old_description, new_description, old_points, new_points, affected, author, "
            "created_at FROM manual_rubric_history WHERE assignment = ? AND part = ? ORDER BY id", (assignment, part))])

    def scoring(self, assignment: str, part: str) -> str:
        """``positive`` or ``negative``, as copied from ``assignment.toml`` (``positive`` if never copied)."""
        row = self.book.read_transaction(lambda c: c.execute(
            "SELECT scoring FROM manual_parts WHERE assignment = ? AND part = ?", (assignment, part)).fetchone())
        return "positive" if row is None else str(row[0])

    # -- answers and gradings --------------------------------------------------------

    def answers(self, assignment: str, part: str) -> list[AnswerRow]:
        """Every student's current answer to the part, sorted by student."""
        def read(conn: sqlite3.Connection) -> list[AnswerRow]:
            rows = conn.execute(
                f"WITH cur AS ({CURRENT_ATTEMPTS_SQL}) "  # noqa: S608 - a constant query
                "SELECT cur.student, cur.id, cur.sha256, a.answer_sha256, a.found, "
                "a.blank, c.max_score FROM cur JOIN manual_answers a ON a.submission_id = cur.id AND a.part = ? "
                "JOIN check_results c ON c.submission_id = cur.id AND c.name = a.part ORDER BY cur.student",
                (assignment, part)).fetchall()
            gradings = self._gradings(conn, assignment, part)
            claims = {r[0]: (r[1], r[2]) for r in conn.execute(
                "SELECT student, claimed_by, claimed_at FROM manual_claims WHERE assignment = ? AND part = ?",
                (assignment, part))}
            current = current_gradings(conn, assignment, {int(r[1]): str(r[0]) for r in rows})
            out = []
            for student, sid, sha, answer_sha, found, blank, max_points in rows:
                claim = claims.get(student)
                if claim is not None and not self._claim_live(claim[1]):
                    claim = None
                in_force = current.get((student, part))
                out.append(AnswerRow(student, int(sid), sha, answer_sha, bool(found), bool(blank), float(max_points),
                                     gradings.get(student), in_force.score(max_points) if in_force else None,
                                     claim[0] if claim else None, claim[1] if claim else None))
            return out

        return self.book.read_transaction(read)

    def answer_row(self, assignment: str, part: str, student: str) -> AnswerRow | None:
        return next((a for a in self.answers(assignment, part) if a.student == student), None)

    def answer(self, assignment: str, part: str, student: str) -> dict[str, Any] | None:
        """The student's current answer (``{"found", "blank", "sha256", "cells", "notes"}``), from their result."""
        result = self.book.result(assignment, student)
        if result is None:
            return None
        test = next((t for t in result.tests if t.name == part and t.manual), None)
        return None if test is None else dict(test.details.get("answer") or {})

    def grading(self, assignment: str, part: str, student: str) -> Grading | None:
        return self.book.read_transaction(lambda c: self._gradings(c, assignment, part, student).get(student))

    def grading_log(self, assignment: str, part: str, student: str) -> list[dict[str, Any]]:
        """Every save of this answer's grading, oldest first (``version``, ``items``, ``grader``, ...)."""
        keys = ("version", "answer_sha256", "items", "adjustment", "comment", "grader", "graded_at")
        rows = self.book.read_transaction(lambda c: c.execute(
            f"SELECT {', '.join(keys)} FROM manual_grading_log WHERE assignment = ? AND part = ? "  # noqa: S608
            "AND student = ? ORDER BY id", (assignment, part, student)).fetchall())
        return [{**dict(zip(keys, r, strict=True)), "items": json.loads(r[2])} for r in rows]

    def claim(self, assignment: str, part: str, student: str, who: str) -> str | None:
        """Claim an answer for ``who``; return the other TA who holds it (and then take nothing), else ``None``."""
        now = self.clock()

        def write(conn: sqlite3.Connection) -> str | None:
            row = conn.execute("SELECT claimed_by, claimed_at FROM manual_claims WHERE assignment = ? AND part = ? "
                               "AND student = ?", (assignment, part, student)).fetchone()
            if row is not None and row[0] != who and self._claim_live(row[1]):
                return str(row[0])
            conn.execute("INSERT OR REPLACE INTO manual_claims (assignment, part, student, claimed_by, claimed_at) "
                         "VALUES (?, ?, ?, ?, ?)", (assignment, part, student, who, _iso(now)))
            return None

        return self.book.write_transaction(write)

    def release_claim(self, assignment: str, part: str, student: str, who: str) -> None:
        self.book.write_transaction(lambda c: c.execute(
            "DELETE FROM manual_claims WHERE assignment = ? AND part = ? AND student = ? AND claimed_by = ?",
            (assignment, part, student, who)))

    def next_answer(self, assignment: str, part: str, who: str, order: Iterable[str] | None = None,
                    after: str | None = None) -> str | None:
        """The next answer ``who`` should grade, claimed for them: not graded (or changed since) and not held
        by another TA. ``order`` is the order of students to go through (default: by id); ``after`` starts the
        search after that student, wrapping around. ``None`` when nothing is left."""
        rows = {a.student: a for a in self.answers(assignment, part)}
        students = [s for s in (order if order is not None else sorted(rows)) if s in rows]
        if after in students:
            k = students.index(after) + 1
            students = students[k:] + students[:k]
        for student in students:
            row = rows[student]
            if row.status == "graded" or (row.claimed_by not in (None, who)):
                continue
            if self.claim(assignment, part, student, who) is None:
                return student
        return None

    def save(self, assignment: str, part: str, student: str, *, answer_sha256: str, item_ids: Iterable[int],
             adjustment: float, comment: str, grader: str, expected_version: int) -> Grading:
        """Save a grading made from ``expected_version`` (0 for a first grading); release the grader's claim.

        Raises:
            GradingConflict: another TA saved in between, or the student's current answer is not the one graded.
            UsageError: an item not in the part's rubric, or a bad adjustment or comment.
        """
        ids = sorted({int(i) for i in item_ids})
        if not isinstance(adjustment, int | float) or (isinstance(adjustment, float) and math.isnan(adjustment)) \
                or abs(adjustment) > 1e6:
            raise UsageError(f"the point adjustment must be a number, got {adjustment!r}")
        comment = comment.replace("\r\n", "\n").strip()
        if len(comment) > MAX_COMMENT_CHARS:
            raise UsageError(f"the comment is longer than {MAX_COMMENT_CHARS:,} characters; shorten it")
        now = _iso(self.clock())

        def write(conn: sqlite3.Connection) -> int:
            live = {r[0] for r in conn.execute("SELECT id FROM manual_rubric_items WHERE assignment = ? AND part = ? "
                                               "AND deleted_at IS NULL", (assignment, part))}
            unknown = [i for i in ids if i not in live]
            if unknown:
                raise UsageError(f"rubric item(s) {unknown} are not in the rubric of {part} (deleted meanwhile?); "
                                 "reload the page")
            current_sha = self._current_answer_sha(conn, assignment, part, student)
            if current_sha is None:
                raise UsageError(f"{student} has no current answer to {part} of {assignment}")
            old = self._gradings(conn, assignment, part, student).get(student)
            version = old.version if old is not None else 0
            if version != expected_version:
                raise GradingConflict(
                    f"{old.grader if old else 'someone'} saved a grading of this answer at "
                    f"{old.graded_at if old else '?'} while you had it open (you started from version "
                    f"{expected_version}, it is now version {version}); your grading was not saved. Look at theirs "
                    "and grade again if it needs changing.", old)
            if current_sha != answer_sha256:
                raise GradingConflict("The student's current answer is not the one you graded (they submitted again "
                                      "with a changed answer); your grading was not saved. Reload to see the new "
                                      "answer.", old)
            if old is None:
                cur = conn.execute(
                    "INSERT INTO manual_gradings (assignment, student, part, answer_sha256, adjustment, comment, "
                    "grader, graded_at, version) VALUES (?, ?, ?, ?, ?, ?, ?, ?, 1)",
                    (assignment, student, part, answer_sha256, float(adjustment), comment, grader, now))
                gid = int(cur.lastrowid or 0)
            else:
                gid = old.id
                conn.execute("UPDATE manual_gradings SET answer_sha256 = ?, adjustment = ?, comment = ?, grader = ?, "
                             "graded_at = ?, version = version + 1 WHERE id = ?",
                             (answer_sha256, float(adjustment), comment, grader, now, gid))
                conn.execute("DELETE FROM manual_grading_items WHERE grading_id = ?", (gid,))
            conn.executemany("INSERT INTO manual_grading_items (grading_id, item_id) VALUES (?, ?)",
                             [(gid, i) for i in ids])
            conn.execute("INSERT INTO manual_grading_log (assignment, student, part, version, answer_sha256, items, "
                         "adjustment, comment, grader, graded_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                         (assignment, student, part, version + 1, answer_sha256, json.dumps(ids), float(adjustment),
                          comment, grader, now))
            conn.execute("DELETE FROM manual_claims WHERE assignment = ? AND part = ? AND student = ?",
                         (assignment, part, student))
            return gid

        self.book.write_transaction(write)
        saved = self.grading(assignment, part, student)
        if saved is None:  # pragma: no cover - written just above
            raise GradebookError("the grading just saved cannot be read back")
        return saved

    def parts(self, assignment: str) -> list[str]:
        """The manual parts copied into the gradebook for this assignment."""
        return self.book.read_transaction(lambda c: [r[0] for r in c.execute(
            "SELECT part FROM manual_parts WHERE assignment = ? ORDER BY rowid", (assignment,))])

    def feedback_all(self, assignment: str) -> dict[str, dict[str, dict[str, Any]]]:
        """Student to part to the grading in force, as a student's feedback shows it.

        Each grading: ``score``, ``max_points``, ``items`` (``{"description", "points"}`` of the items that
        applied, in rubric order), ``adjustment``, ``comment``, ``grader``, ``graded_at``.
        """
        out: dict[str, dict[str, dict[str, Any]]] = {}
        for part in self.parts(assignment):
            rubric = self.rubric(assignment, part)
            for row in self.answers(assignment, part):
                if row.status != "graded" or row.grading is None:
                    continue
                applied = set(row.grading.item_ids)
                out.setdefault(row.student, {})[part] = {
                    "score": row.score, "max_points": row.max_points,
                    "items": [{"description": i.description, "points": i.points} for i in rubric if i.id in applied],
                    "adjustment": row.grading.adjustment, "comment": row.grading.comment,
                    "grader": row.grading.grader, "graded_at": row.grading.graded_at}
        return out

    def feedback(self, assignment: str, student: str) -> dict[str, dict[str, Any]]:
        """Part to the grading in force of one student (see :meth:`feedback_all`)."""
        return self.feedback_all(assignment).get(student, {})

    def item_usage(self, assignment: str, part: str) -> dict[int, int]:
        """Rubric item id to how many of the gradings in force apply it (items not deleted)."""
        live = {i.id for i in self.rubric(assignment, part)}
        counts: dict[int, int] = {}
        for row in self.answers(assignment, part):
            if row.status == "graded" and row.grading is not None:
                for item_id in row.grading.item_ids:
                    if item_id in live:
                        counts[item_id] = counts.get(item_id, 0) + 1
        return counts

    # -- regrade requests --------------------------------------------------------------

    def request_regrade(self, assignment: str, student: str, target: str, message: str) -> RegradeRequest:
        """File a student's request about one check or manual part of their current submission.

        Raises:
            UsageError: no current submission, no such check in it, an empty or long message, or a request
                about the same item still open.
        """
        message = message.replace("\r\n", "\n").strip()
        if not message:
            raise UsageError("Say in a few words what you think was graded wrongly and why.")
        if len(message) > MAX_MESSAGE_CHARS:
            raise UsageError(f"Your message is longer than {MAX_MESSAGE_CHARS:,} characters; shorten it.")
        now = _iso(self.clock())

        def write(conn: sqlite3.Connection) -> int:
            cur = conn.execute(f"{CURRENT_ATTEMPTS_SQL} AND student = ?", (assignment, student)).fetchone()
            if cur is None:
                raise UsageError("You have no graded submission for this assignment, so there is nothing to regrade.")
            row = conn.execute("SELECT visibility FROM check_results WHERE submission_id = ? AND name = ?",
                               (cur[0], target)).fetchone()
            if row is None:
                raise UsageError(f"Your graded submission has no check or written part named {target!r}.")
            if conn.execute("SELECT 1 FROM regrade_requests WHERE assignment = ? AND student = ? AND target = ? "
                            "AND state = 'open'", (assignment, student, target)).fetchone():
                raise UsageError(f"You already asked for a regrade of {target}; the course staff will answer it "
                                 "before you can ask again.")
            kind = "manual" if row[0] == "manual" else "check"
            new = conn.execute(
                "INSERT INTO regrade_requests (assignment, student, target, target_kind, sha256, message, created_at, "
                "state) VALUES (?, ?, ?, ?, ?, ?, ?, 'open')",
                (assignment, student, target, kind, cur[4], message, now))
            return int(new.lastrowid or 0)

        found = self.request(self.book.write_transaction(write))
        if found is None:  # pragma: no cover
            raise GradebookError("the regrade request just filed cannot be read back")
        return found

    def request(self, request_id: int) -> RegradeRequest | None:
        row = self.book.read_transaction(lambda c: c.execute(
            f"SELECT {_REQUEST_COLUMNS} FROM regrade_requests WHERE id = ?", (request_id,)).fetchone())  # noqa: S608
        return None if row is None else RegradeRequest(*row)

    def requests(self, *, assignment: str | None = None, student: str | None = None,
                 state: str | None = None) -> list[RegradeRequest]:
        """Regrade requests matching every filter given: open ones first, then newest first."""
        where, params = [], []
        for column, value in (("assignment", assignment), ("student", student), ("state", state)):
            if value is not None:
                where.append(f"{column} = ?")
                params.append(value)
        sql = f"SELECT {_REQUEST_COLUMNS} FROM regrade_requests"  # noqa: S608 - constants only
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY state != 'open', id DESC"
        return self.book.read_transaction(lambda c: [RegradeRequest(*r) for r in c.execute(sql, params)])

    def accept(self, request_id: int, new_score: float, reply: str, by: str) -> RegradeRequest:
        """Accept a request: the new score becomes an override whose reason is the request.

        Raises:
            UsageError: the request is not open; GradebookError: the score is outside the item's points.
        """
        request = self._open_request(request_id)
        old = next((g["checks"].get(request.target) for g in self.book.effective_scores(request.assignment)
                    if g["student"] == request.student), None)
        self._answer(request_id, "accepted", reply.strip(), by, old, float(new_score))
        reason = f"regrade request #{request.id}: {request.message}"
        try:
            self.book.add_override(request.assignment, request.student, request.target, float(new_score), reason, by)
        except GraderError:
            self.book.write_transaction(lambda c: c.execute(
                "UPDATE regrade_requests SET state = 'open', reply = '', answered_by = NULL, answered_at = NULL, "
                "old_score = NULL, new_score = NULL WHERE id = ?", (request_id,)))
            raise
        return self._open_or_answered(request_id)

    def decline(self, request_id: int, reply: str, by: str) -> RegradeRequest:
        """Decline a request with a reply the student sees (required).

        Raises:
            UsageError: no reply, or the request is not open.
        """
        if not reply.strip():
            raise UsageError("Write the student a reply that says why the grade stands.")
        request = self._open_request(request_id)
        old = next((g["checks"].get(request.target) for g in self.book.effective_scores(request.assignment)
                    if g["student"] == request.student), None)
        self._answer(request_id, "declined", reply.strip(), by, old, None)
        return self._open_or_answered(request_id)

    # -- plumbing ----------------------------------------------------------------------

    def _open_request(self, request_id: int) -> RegradeRequest:
        request = self.request(request_id)
        if request is None:
            raise UsageError(f"there is no regrade request #{request_id}")
        if request.state != "open":
            raise UsageError(f"regrade request #{request_id} was already {request.state} by {request.answered_by}")
        return request

    def _open_or_answered(self, request_id: int) -> RegradeRequest:
        found = self.request(request_id)
        if found is None:  # pragma: no cover
            raise GradebookError(f"regrade request #{request_id} disappeared")
        return found

    def _answer(self, request_id: int, state: str, reply: str, by: str, old: float | None, new: float | None) -> None:
        if len(reply) > MAX_MESSAGE_CHARS:
            raise UsageError(f"the reply is longer than {MAX_MESSAGE_CHARS:,} characters; shorten it")
        now = _iso(self.clock())
        changed = self.book.write_transaction(lambda c: c.execute(
            "UPDATE regrade_requests SET state = ?, reply = ?, answered_by = ?, answered_at = ?, old_score = ?, "
            "new_score = ? WHERE id = ? AND state = 'open'", (state, reply, by, now, old, new, request_id)).rowcount)
        if changed != 1:
            raise UsageError(f"regrade request #{request_id} was answered by someone else meanwhile")

    def _claim_live(self, claimed_at: str) -> bool:
        try:
            moment = datetime.fromisoformat(claimed_at)
        except ValueError:
            return False
        return self.clock() - moment < timedelta(seconds=CLAIM_TTL_S)

    def _insert_item(self, conn: sqlite3.Connection, assignment: str, part: str, description: str, points: float,
                     author: str, now: str) -> int:
        position = conn.execute("SELECT COALESCE(MAX(position), 0) + 1 FROM manual_rubric_items WHERE assignment = ? "
                                "AND part = ?", (assignment, part)).fetchone()[0]
        cur = conn.execute("INSERT INTO manual_rubric_items (assignment, part, position, description, points, "
                           "created_by, created_at) VALUES (?, ?, ?, ?, ?, ?, ?)",
                           (assignment, part, int(position), description, float(points), author, now))
        item_id = int(cur.lastrowid or 0)
        conn.execute("INSERT INTO manual_rubric_history (item_id, assignment, part, action, new_description, "
                     "new_points, affected, author, created_at) VALUES (?, ?, ?, 'created', ?, ?, 0, ?, ?)",
                     (item_id, assignment, part, description, float(points), author, now))
        return item_id

    def _live_item(self, conn: sqlite3.Connection, item_id: int) -> RubricItem:
        row = conn.execute(f"SELECT {_ITEM_COLUMNS} FROM manual_rubric_items WHERE id = ?",  # noqa: S608
                           (item_id,)).fetchone()
        if row is None or row[-1] is not None:
            raise UsageError(f"there is no rubric item {item_id} (it may have been deleted meanwhile)")
        return RubricItem(*row)

    @staticmethod
    def _uses(conn: sqlite3.Connection, item_id: int) -> int:
        sql = "SELECT COUNT(*) FROM manual_grading_items WHERE item_id = ?"
        return int(conn.execute(sql, (item_id,)).fetchone()[0])

    def _log_change(self, conn: sqlite3.Connection, old: RubricItem, action: str, description: str | None,
                    points: float | None, affected: int, author: str) -> None:
        conn.execute("INSERT INTO manual_rubric_history (item_id, assignment, part, action, old_description, "
                     "new_description, old_points, new_points, affected, author, created_at) "
                     "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                     (old.id, old.assignment, old.part, action, old.description, description, old.points, points,
                      affected, author, _iso(self.clock())))

    @staticmethod
    def _gradings(conn: sqlite3.Connection, assignment: str, part: str,
                  student: str | None = None) -> dict[str, Grading]:
        sql = f"SELECT {_GRADING_COLUMNS} FROM manual_gradings WHERE assignment = ? AND part = ?"  # noqa: S608
        params: tuple[str, ...] = (assignment, part)
        if student is not None:
            sql += " AND student = ?"
            params += (student,)
        rows = conn.execute(sql, params).fetchall()
        items: dict[int, list[int]] = {}
        if rows:
            for gid, item_id in conn.execute(
                "SELECT gi.grading_id, gi.item_id FROM manual_grading_items gi JOIN manual_gradings g "
                "ON g.id = gi.grading_id WHERE g.assignment = ? AND g.part = ? ORDER BY gi.item_id",
                (assignment, part)):
                items.setdefault(int(gid), []).append(int(item_id))
        return {r[2]: Grading(int(r[0]), r[1], r[2], r[3], r[4], tuple(items.get(int(r[0]), [])), float(r[5]), r[6],
                              r[7], r[8], int(r[9])) for r in rows}

    @staticmethod
    def _current_answer_sha(conn: sqlite3.Connection, assignment: str, part: str, student: str) -> str | None:
        cur = conn.execute(f"{CURRENT_ATTEMPTS_SQL} AND student = ?", (assignment, student)).fetchone()
        if cur is None:
            return None
        row = conn.execute("SELECT answer_sha256 FROM manual_answers WHERE submission_id = ? AND part = ?",
                           (cur[0], part)).fetchone()
        return None if row is None else str(row[0])


def _item_fields(description: str, points: float) -> tuple[str, float]:
    text = " ".join(str(description).split())
    if not text:
        raise UsageError("a rubric item needs a description that says what the TA looks for")
    if len(text) > 500:
        raise UsageError("a rubric item's description is limited to 500 characters")
    try:
        value = float(points)
    except (TypeError, ValueError):
        raise UsageError(f"a rubric item's points must be a number, got {points!r}") from None
    if math.isnan(value) or abs(value) > 1e6:
        raise UsageError(f"a rubric item's points must be a finite number, got {points!r}")
    return text, round(value, 6)

