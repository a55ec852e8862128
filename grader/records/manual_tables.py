"""The manual-grading tables of the gradebook file, and the two hooks the gradebook calls.

:class:`~grader.records.gradebook.Gradebook` owns the file. When it opens one it calls
:func:`migrate` (in its own write transaction), when it records a result it
calls :func:`store_answers`, and when it computes grades it calls
:func:`current_gradings`. Everything else about manual grading (rubrics,
claims, versions, regrade requests) is in :mod:`grader.records.manual_store`, on the
same tables. Table names start with ``manual_`` (and ``regrade_requests``);
the schema has its own version, ``meta.manual_schema_version``, so that it
evolves apart from the gradebook's.

A grading belongs to (assignment, student, part) and records the hash of the
answer it graded. It counts only while the student's current submission holds
that same answer: a resubmission that leaves the written answer as it was
keeps its grade, one that changes it waits for a TA again. A grading's score
is never stored: it is computed from its rubric items' *current* points, so
changing an item's points re-scores every answer that has it.
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass
from typing import Any

from grader.records.sqlite import Schema

__all__ = ["MANUAL_SCHEMA_VERSION", "SCHEMA", "CurrentGrading", "current_gradings", "store_answers"]

MANUAL_SCHEMA_VERSION = 1
_VERSION_KEY = "manual_schema_version"

# As in grader.records.gradebook: ``_MIGRATIONS[v]`` takes the tables from version v to v + 1. Never edit a step that
# has shipped; append one and bump MANUAL_SCHEMA_VERSION.
_MIGRATIONS: tuple[tuple[str, ...], ...] = (
    (
        # One row per manual part of a recorded submission (filled by Gradebook.record).
        """CREATE TABLE manual_answers (
            submission_id INTEGER NOT NULL REFERENCES submissions (id) ON DELETE CASCADE,
            part TEXT NOT NULL,
            answer_sha256 TEXT NOT NULL,
            found INTEGER NOT NULL,
            blank INTEGER NOT NULL,
            PRIMARY KEY (submission_id, part)
        )""",
        """CREATE TABLE manual_parts (
            assignment TEXT NOT NULL,
            part TEXT NOT NULL,
            scoring TEXT NOT NULL CHECK (scoring IN ('positive', 'negative')),
            points REAL NOT NULL,
            created_at TEXT NOT NULL,
            PRIMARY KEY (assignment, part)
        )""",
        """CREATE TABLE manual_rubric_items (
            id INTEGER PRIMARY KEY,
            assignment TEXT NOT NULL,
            part TEXT NOT NULL,
            position INTEGER NOT NULL,
            description TEXT NOT NULL,
            points REAL NOT NULL,
            created_by TEXT NOT NULL,
            created_at TEXT NOT NULL,
            deleted_at TEXT
        )""",
        "CREATE INDEX manual_rubric_items_by_part ON manual_rubric_items (assignment, part, position)",
        """CREATE TABLE manual_rubric_history (
            id INTEGER PRIMARY KEY,
            item_id INTEGER NOT NULL REFERENCES manual_rubric_items (id),
            assignment TEXT NOT NULL,
            part TEXT NOT NULL,
            action TEXT NOT NULL CHECK (action IN ('created', 'changed', 'deleted')),
            old_description TEXT,
            new_description TEXT,
            old_points REAL,
            new_points REAL,
            affected INTEGER NOT NULL,
            author TEXT NOT NULL,
            created_at TEXT NOT NULL
        )""",
        "CREATE INDEX manual_rubric_history_by_part ON manual_rubric_history (assignment, part, id)",
        """CREATE TABLE manual_gradings (
            id INTEGER PRIMARY KEY,
            assignment TEXT NOT NULL,
            student TEXT NOT NULL,
            part TEXT NOT NULL,
            answer_sha256 TEXT NOT NULL,
            adjustment REAL NOT NULL DEFAULT 0,
            comment TEXT NOT NULL DEFAULT '',
            grader TEXT NOT NULL,
            graded_at TEXT NOT NULL,
            version INTEGER NOT NULL,
            UNIQUE (assignment, student, part)
        )""",
        """CREATE TABLE manual_grading_items (
            grading_id INTEGER NOT NULL REFERENCES manual_gradings (id) ON DELETE CASCADE,
            item_id INTEGER NOT NULL REFERENCES manual_rubric_items (id),
            PRIMARY KEY (grading_id, item_id)
        )""",
        # Every save of a grading, for the record (who graded what, when, with which items).
        """CREATE TABLE manual_grading_log (
            id INTEGER PRIMARY KEY,
            assignment TEXT NOT NULL,
            student TEXT NOT NULL,
            part TEXT NOT NULL,
            version INTEGER NOT NULL,
            answer_sha256 TEXT NOT NULL,
            items TEXT NOT NULL,
            adjustment REAL NOT NULL,
            comment TEXT NOT NULL,
            grader TEXT NOT NULL,
            graded_at TEXT NOT NULL
        )""",
        "CREATE INDEX manual_grading_log_by_answer ON manual_grading_log (assignment, student, part, id)",
        """CREATE TABLE manual_claims (
            assignment TEXT NOT NULL,
            part TEXT NOT NULL,
            student TEXT NOT NULL,
            claimed_by TEXT NOT NULL,
            claimed_at TEXT NOT NULL,
            PRIMARY KEY (assignment, part, student)
        )""",
        """CREATE TABLE regrade_requests (
            id INTEGER PRIMARY KEY,
            assignment TEXT NOT NULL,
            student TEXT NOT NULL,
            target TEXT NOT NULL,
            target_kind TEXT NOT NULL CHECK (target_kind IN ('check', 'manual')),
            sha256 TEXT NOT NULL,
            message TEXT NOT NULL,
            created_at TEXT NOT NULL,
            state TEXT NOT NULL CHECK (state IN ('open', 'accepted', 'declined')),
            reply TEXT NOT NULL DEFAULT '',
            answered_by TEXT,
            answered_at TEXT,
            old_score REAL,
            new_score REAL
        )""",
        "CREATE INDEX regrade_requests_by_state ON regrade_requests (state, id)",
        "CREATE INDEX regrade_requests_by_student ON regrade_requests (assignment, student, id)",
    ),
)
SCHEMA = Schema("the manual-grading tables", MANUAL_SCHEMA_VERSION, _MIGRATIONS, "meta", _VERSION_KEY)
"""Brought to its version by the gradebook when it opens the file, after the gradebook's own tables (their
``meta`` table holds this version too)."""


def store_answers(conn: sqlite3.Connection, submission_id: int, tests: list[Any]) -> None:
    """Record the answer hashes of a submission's manual parts (``tests`` are its ``CheckResult`` objects)."""
    conn.execute("DELETE FROM manual_answers WHERE submission_id = ?", (submission_id,))
    rows = []
    for t in tests:
        if getattr(t, "visibility", "") != "manual":
            continue
        answer = (t.details or {}).get("answer") or {}
        rows.append((submission_id, t.name, str(answer.get("sha256", "")), int(bool(answer.get("found"))),
                     int(bool(answer.get("blank", True)))))
    conn.executemany("INSERT INTO manual_answers (submission_id, part, answer_sha256, found, blank) "
                     "VALUES (?, ?, ?, ?, ?)", rows)


@dataclass(frozen=True)
class CurrentGrading:
    """A TA's grading of the answer a student's current submission holds."""

    grading_id: int
    scoring: str
    item_points: float
    """The sum of the current points of the rubric items applied (deleted items count 0)."""
    adjustment: float
    grader: str
    graded_at: str

    def score(self, max_points: float) -> float:
        """The part's score: from 0 (positive scoring) or full points (negative) plus the items, within 0..max."""
        base = 0.0 if self.scoring == "positive" else float(max_points)
        return round(min(max(base + self.item_points + self.adjustment, 0.0), float(max_points)), 6)


def current_gradings(conn: sqlite3.Connection, assignment: str,
                     current: dict[int, str]) -> dict[tuple[str, str], CurrentGrading]:
    """The gradings in force, keyed by (student, part), for the current submissions ``{submission id: student}``."""
    if not current or SCHEMA.stored_version(conn) == 0:
        return {}
    answers: dict[tuple[str, str], str] = {}
    for sid, part, sha in conn.execute(
        "SELECT a.submission_id, a.part, a.answer_sha256 FROM manual_answers a "
        "JOIN submissions s ON s.id = a.submission_id WHERE s.assignment = ?", (assignment,)):
        if sid in current:
            answers[(current[sid], part)] = sha
    sums = dict(conn.execute(
        "SELECT gi.grading_id, SUM(i.points) FROM manual_grading_items gi "
        "JOIN manual_rubric_items i ON i.id = gi.item_id AND i.deleted_at IS NULL "
        "JOIN manual_gradings g ON g.id = gi.grading_id WHERE g.assignment = ? GROUP BY gi.grading_id",
        (assignment,)).fetchall())
    out: dict[tuple[str, str], CurrentGrading] = {}
    for gid, student, part, sha, adjustment, grader, graded_at, scoring in conn.execute(
        "SELECT g.id, g.student, g.part, g.answer_sha256, g.adjustment, g.grader, g.graded_at, p.scoring "
        "FROM manual_gradings g JOIN manual_parts p ON p.assignment = g.assignment AND p.part = g.part "
        "WHERE g.assignment = ?", (assignment,)):
        if answers.get((student, part)) == sha:
            out[(student, part)] = CurrentGrading(int(gid), str(scoring), float(sums.get(gid) or 0.0),
                                                  float(adjustment), str(grader), str(graded_at))
    return out
