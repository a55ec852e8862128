"""Grades out of the gradebook, in the formats an LMS imports.

Every export starts from :meth:`Gradebook.effective_scores`: each student's
current attempt with instructors' overrides applied. The late penalty stored
beside it (see :mod:`grader.records.scoring`) is subtracted: the final score is
``score - penalty``, never below 0.

- :func:`write_grades_csv`: ``grades.csv`` as :meth:`Gradebook.export_csv`
  writes it (a column per check and per manual part), plus ``late_days``,
  ``penalty``, ``final_score`` and (with manual parts) ``pending_points``. A manual part
  still waiting for a TA has an empty cell, and its points in ``pending_points``.
- :func:`export_gradescope`: one ``<student>/results.json`` per student in
  the format of Gradescope's autograder results (``score``,
  ``execution_time``, ``output``, ``tests`` with ``name``, ``score``,
  ``max_score``, ``status``, ``output``, ``visibility``). The top-level
  ``score`` is the final score, so it overrides the sum of the tests.
  Visible checks are ``visible``. Hidden checks get the visibility set by
  ``hidden_visibility`` (default ``after_published``: shown once grades are
  published) and never their output, which could give the expected answers away.
  Manual parts are tests too: the rubric items that applied, the adjustment
  and the TA's comment, or "waiting for a TA".
- :func:`export_canvas_csv`: a CSV for Canvas's Grades > Import. Its columns
  are ``Student``, ``ID``, ``SIS User ID``, ``SIS Login ID``, ``Section``
  and one assignment column ``<title> (<Canvas assignment id>)``; a ``Points
  Possible`` row follows the header, as in Canvas's own exports.

Settings, all optional, in ``assignment.toml``::

    [canvas]
    assignment_id = 123456       # the number in the assignment's Canvas URL: .../assignments/123456
    points_possible = 10         # the Canvas assignment's points: scores are scaled to it
    [gradescope]
    hidden_visibility = "after_published"   # or "hidden", "after_due_date"

What the TA must fill in for Canvas: without ``assignment_id`` the column is
just the title, and Canvas's import creates a *new* assignment of that name
instead of filling the existing one. Canvas finds each student by the
``ID`` (Canvas user id), ``SIS User ID`` or ``SIS Login ID`` column. With a
``roster`` (the CSV of Grades > Export in Canvas) those columns, the name and
the section are copied from it, and students are matched on any of the three
ids (sanitised like student ids, so an e-mail login matches the id intake made
from a Gradescope e-mail). Without a roster the student id is written in the
``id_column`` column (``ID`` by default: the Canvas user id that intake reads
from Canvas exports) and the other columns stay empty. Students whose
submission could not be graded get an empty cell (Canvas leaves the grade as
it is) and are listed in :attr:`CanvasExport.needs_review`; so are students
with written answers still waiting for a TA (:attr:`CanvasExport.manual_pending`),
so that no partial grade reaches Canvas.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from grader.core.errors import ConfigError, UsageError
from grader.core.results import CheckResult, SubmissionResult, write_bytes_atomic
from grader.course.config import GRADESCOPE_VISIBILITIES, Assignment
from grader.course.notebook import sanitize_student_id
from grader.records.gradebook import Gradebook
from grader.records.manual_store import ManualBook

__all__ = [
    "CANVAS_COLUMNS",
    "GRADESCOPE_VISIBILITIES",
    "CanvasExport",
    "ExportSummary",
    "export_all",
    "export_canvas_csv",
    "export_gradescope",
    "final_score",
    "gradescope_results",
    "write_grades_csv",
]

CANVAS_COLUMNS = ("Student", "ID", "SIS User ID", "SIS Login ID", "Section")
_MAX_OUTPUT = 10_000
"""Characters of one check's output kept in results.json (Gradescope limits the file's size)."""
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
_MINUS = "\u2212"


@dataclass(frozen=True)
class CanvasExport:
    """What :func:`export_canvas_csv` wrote."""

    path: Path
    column: str
    """The assignment column's header."""
    written: list[str] = field(default_factory=list)
    """Students with a row in the file."""
    unmatched: list[str] = field(default_factory=list)
    """Students with a grade but no roster row: not in the file."""
    needs_review: list[str] = field(default_factory=list)
    """Students whose submission could not be graded: their cell is empty."""
    missing_id: bool = False
    """True when no Canvas assignment id is set: Canvas would create a new assignment."""
    manual_pending: list[str] = field(default_factory=list)
    """Students with written answers not graded yet: their cell is empty."""


@dataclass(frozen=True)
class ExportSummary:
    """What :func:`export_all` wrote."""

    grades_csv: Path
    gradescope_dir: Path
    gradescope_files: list[Path]
    canvas: CanvasExport


def final_score(grade: Mapping[str, Any]) -> float:
    """The score that counts: after overrides (already in ``grade["score"]``) and the late penalty, at least 0.

    Args:
        grade: one row of :meth:`Gradebook.effective_scores`.
    """
    penalty = grade.get("penalty") or 0.0
    return round(max(float(grade["score"]) - float(penalty), 0.0), 6)


# --------------------------------------------------------------------- grades.csv


def write_grades_csv(book: Gradebook, assignment: Assignment, path: Path) -> Path:
    """Write ``grades.csv``: :meth:`Gradebook.export_csv`'s columns (checks, then manual parts), then
    ``late_days``, ``penalty``, ``final_score`` and ``pending_points``.

    Raises:
        GradebookError: the file cannot be written.
    """
    path = Path(path)
    names = assignment.graded_names()
    book.export_csv(assignment.name, path, checks=names)
    grades = {g["student"]: g for g in book.effective_scores(assignment.name)}
    rows = list(csv.reader(io.StringIO(path.read_text(encoding="utf-8"))))
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    extra = ["pending_points"] if assignment.manual else []  # the column exists where manual parts do
    if rows:
        writer.writerow([*rows[0], "late_days", "penalty", "final_score", *extra])
    manual_columns = {4 + names.index(m.name): m.name for m in assignment.manual}
    for row in rows[1:]:
        g = grades.get(row[0])
        if g is None:
            writer.writerow([*row, "", "", "", *("" for _ in extra)])
            continue
        waiting = {name for name, m in (g.get("manual") or {}).items() if m.get("pending")}
        shown = [("" if manual_columns.get(i) in waiting else cell) for i, cell in enumerate(row)]
        writer.writerow([*shown, _fmt(g["late_days"]), _fmt(g["penalty"]), _fmt(final_score(g)),
                         *(_fmt(g.get("pending") or 0.0) for _ in extra)])
    write_bytes_atomic(path, out.getvalue().encode("utf-8"))
    return path


# --------------------------------------------------------------------- Gradescope


def export_gradescope(book: Gradebook, assignment: Assignment, out_dir: Path, *,
                      hidden_visibility: str | None = None) -> list[Path]:
    """Write ``out_dir/<student>/results.json`` (Gradescope's autograder format) for every student.

    Args:
        book: the gradebook.
        assignment: the assignment (its checks' order and ``[gradescope]`` settings).
        out_dir: the folder to write into.
        hidden_visibility: Gradescope visibility of hidden checks; default
            ``[gradescope] hidden_visibility``, else ``after_published``.

    Returns:
        The files written, sorted by student.

    Raises:
        ConfigError: a bad ``[gradescope]`` table or visibility.
    """
    visibility = hidden_visibility or assignment.exports.gradescope_hidden_visibility
    if visibility not in GRADESCOPE_VISIBILITIES:
        raise ConfigError(f"{assignment.name}: hidden_visibility {visibility!r} is not a Gradescope visibility "
                          f"({', '.join(GRADESCOPE_VISIBILITIES)})")

    written = []
    manual = ManualBook(book).feedback_all(assignment.name) if assignment.manual else {}
    for grade in book.effective_scores(assignment.name):
        student = grade["student"]
        result = book.result(assignment.name, student, grade["sha256"])
        if result is None:
            continue
        data = gradescope_results(result, grade, hidden_visibility=visibility, manual=manual.get(student))
        path = Path(out_dir) / _safe_name(student) / "results.json"
        write_bytes_atomic(path, (json.dumps(data, indent=2, ensure_ascii=False) + "\n").encode("utf-8"))
        written.append(path)
    return written


def _manual_test(t: CheckResult, grade: Mapping[str, Any], graded: Mapping[str, Any] | None) -> dict[str, Any]:
    score = float(grade.get("checks", {}).get(t.name, 0.0))
    state = (grade.get("manual") or {}).get(t.name) or {}
    lines = [t.description] if t.description else []
    if state.get("pending"):
        lines.append("Written answer: waiting for a TA.")
    else:
        for item in (graded or {}).get("items", []):
            lines.append(f"{_signed(float(item['points']))}  {item['description']}")
        if graded and graded.get("adjustment"):
            lines.append(f"{_signed(float(graded['adjustment']))}  point adjustment")
        if graded and str(graded.get("comment") or "").strip():
            lines.append(f"Comment: {graded['comment']}")
        if graded is None:
            lines.append(f"Score set by an instructor: {_num(score)}.")
    return {"name": t.name, "score": round(score, 6), "max_score": t.max_score,
            "status": "passed" if score >= t.max_score - 1e-9 else "failed", "output": "\n".join(lines),
            "output_format": "text", "tags": [t.question, "manual"], "visibility": "visible"}


def gradescope_results(result: SubmissionResult, grade: Mapping[str, Any], *,
                       hidden_visibility: str = "after_published",
                       manual: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
    """One student's ``results.json`` content, from the stored result and their ``effective_scores`` row.

    ``manual`` is the student's manual part gradings (``ManualBook.feedback``), shown in their tests.
    """
    checks: Mapping[str, float] = grade.get("checks", {})
    tests = []
    overridden = []
    for t in result.tests:
        if t.manual:
            tests.append(_manual_test(t, grade, (manual or {}).get(t.name)))
            continue
        score = float(checks.get(t.name, t.score))
        lines = []
        if not t.hidden:
            if t.status != "passed":
                lines.append(f"[{t.status}]")
            if t.description:
                lines.append(t.description)
            if t.output.strip():
                lines.append(_clip(t.output))
        changed = not math.isclose(score, t.score, abs_tol=1e-9)
        if changed:
            lines.append(f"Score set by an instructor: {_num(score)} (the check gave {_num(t.score)}).")
            overridden.append(t.name)
        # Gradescope knows only passed and failed; an override to full marks passes the check.
        passed = score >= t.max_score - 1e-9 and (t.status == "passed" or changed)
        tests.append({
            "name": t.name,
            "score": round(score, 6),
            "max_score": t.max_score,
            "status": "passed" if passed else "failed",
            "output": "\n".join(lines),
            "output_format": "text",
            "tags": [t.question],
            "visibility": hidden_visibility if t.hidden else "visible",
        })
    output = []
    if result.status == "failed":
        output.append(f"Your submission could not be graded: {result.error or 'no reason was recorded'}")
    output.extend(result.notes)
    penalty = float(grade.get("penalty") or 0.0)
    if penalty > 0 and not any("late" in n.lower() for n in result.notes):
        output.append(f"Late penalty: {_MINUS}{_num(penalty)} points.")
    return {
        "score": final_score(grade),
        "execution_time": round(result.duration_s),
        "output": "\n".join(output),
        "output_format": "text",
        "test_output_format": "text",
        "tests": tests,
        "extra_data": {
            "student": result.student,
            "sha256": result.sha256,
            "assignment_version": result.assignment_version,
            "raw_score": grade.get("score"),
            "late_days": grade.get("late_days"),
            "penalty": grade.get("penalty"),
            "overridden_checks": overridden,
            "pending_points": grade.get("pending", 0.0),
        },
    }


# --------------------------------------------------------------------- Canvas


def export_canvas_csv(book: Gradebook, assignment: Assignment, path: Path, *, roster: Path | None = None,
                      id_column: str = "ID", canvas_assignment_id: str | int | None = None) -> CanvasExport:
    """Write a CSV that Canvas's gradebook import accepts (see the module docstring for what to fill in).

    Args:
        book: the gradebook.
        assignment: the assignment; ``[canvas]`` settings are read from it.
        path: the CSV to write (replaced in one step).
        roster: a Canvas gradebook export (Grades > Export) to take names, ids
            and sections from; only students found in it are written.
        id_column: without a roster, the column the student id goes in:
            ``ID``, ``SIS User ID`` or ``SIS Login ID``.
        canvas_assignment_id: overrides ``[canvas] assignment_id``.

    Raises:
        ConfigError: a bad ``[canvas]`` table.
        UsageError: an unreadable roster or a bad ``id_column``.
    """
    if id_column not in CANVAS_COLUMNS[1:4]:
        raise UsageError(f"id_column must be one of {', '.join(CANVAS_COLUMNS[1:4])}, got {id_column!r}")
    cid = canvas_assignment_id if canvas_assignment_id is not None else assignment.exports.canvas_assignment_id
    cid_text = str(cid).strip() if cid is not None else ""
    column = f"{assignment.title} ({cid_text})" if cid_text else assignment.title
    points = assignment.exports.canvas_points_possible  # validated when assignment.toml was loaded
    scale = float(points) / assignment.max_score if points is not None and assignment.max_score > 0 else 1.0
    possible = float(points) if points is not None else assignment.max_score

    people = _read_roster(Path(roster)) if roster is not None else None
    index = _roster_index(people) if people is not None else {}
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([*CANVAS_COLUMNS, column])
    writer.writerow(["Points Possible", "", "", "", "", _fmt(possible)])
    written, unmatched, review, waiting = [], [], [], []
    for grade in book.effective_scores(assignment.name):
        student = grade["student"]
        if people is not None:
            person = index.get(student.casefold())
            if person is None:
                unmatched.append(student)
                continue
            ident = [person.get(c, "") for c in CANVAS_COLUMNS]
        else:
            ident = [student, "", "", "", ""]
            ident[CANVAS_COLUMNS.index(id_column)] = student
        if grade["status"] == "failed":
            cell = ""
            review.append(student)
        elif grade.get("pending"):
            cell = ""  # a partial grade in Canvas would look final to the student
            waiting.append(student)
        else:
            cell = _fmt(round(final_score(grade) * scale, 4))
        ident[0], ident[4] = _cell_text(ident[0]), _cell_text(ident[4])
        writer.writerow([*ident, cell])
        written.append(student)
    write_bytes_atomic(Path(path), out.getvalue().encode("utf-8"))
    return CanvasExport(Path(path), column, written, unmatched, review, missing_id=not cid_text,
                        manual_pending=waiting)


def _read_roster(path: Path) -> list[dict[str, str]]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read the roster {path}: {exc}") from None
    reader = csv.DictReader(io.StringIO(text))
    fields = [f.strip() for f in reader.fieldnames or []]
    if "Student" not in fields or not any(c in fields for c in CANVAS_COLUMNS[1:4]):
        raise UsageError(f"the roster {path} is not a Canvas gradebook export: it needs a Student column and at "
                         "least one of ID, SIS User ID, SIS Login ID (Grades > Export in Canvas)")
    people = []
    for row in reader:
        clean = {str(k).strip(): (v or "").strip() for k, v in row.items() if k is not None}
        name = clean.get("Student", "")
        if not name or name.startswith("Points Possible") or not any(clean.get(c) for c in CANVAS_COLUMNS[1:4]):
            continue
        people.append({c: clean.get(c, "") for c in CANVAS_COLUMNS})
    return people


def _roster_index(people: list[dict[str, str]]) -> dict[str, dict[str, str]]:
    """Each id a roster row carries (sanitised, case-folded) to the row; ids two rows share are dropped."""
    index: dict[str, dict[str, str]] = {}
    clashes: set[str] = set()
    for person in people:
        keys = {sanitize_student_id(person[c]).casefold() for c in CANVAS_COLUMNS[1:4] if person.get(c)}
        for key in keys:
            if key in index and index[key] is not person:
                clashes.add(key)
            index[key] = person
    for key in clashes:
        del index[key]
    return index


# --------------------------------------------------------------------- everything


def export_all(book: Gradebook, assignment: Assignment, out_dir: Path, *, roster: Path | None = None,
               id_column: str = "ID") -> ExportSummary:
    """Write ``grades.csv``, ``gradescope/<student>/results.json`` and ``canvas.csv`` into ``out_dir``."""
    out_dir = Path(out_dir)
    grades = write_grades_csv(book, assignment, out_dir / "grades.csv")
    gs_dir = out_dir / "gradescope"
    files = export_gradescope(book, assignment, gs_dir)
    canvas = export_canvas_csv(book, assignment, out_dir / "canvas.csv", roster=roster, id_column=id_column)
    return ExportSummary(grades, gs_dir, files, canvas)


# --------------------------------------------------------------------- helpers


def _safe_name(student: str) -> str:
    if student in ("", ".", "..") or any(c in student for c in "/\\\0") or Path(student).name != student:
        raise ValueError(f"student id {student!r} cannot be used as a folder name; sanitise it before grading")
    return student


def _cell_text(text: str) -> str:
    """Text cells that a spreadsheet would run as a formula get a leading apostrophe."""
    return "'" + text if text.startswith(_FORMULA_START) else text


def _clip(text: str) -> str:
    if len(text) <= _MAX_OUTPUT:
        return text
    return text[:_MAX_OUTPUT] + f"\n[truncated: {len(text) - _MAX_OUTPUT:,} more characters]"


def _fmt(value: float | None) -> str:
    if value is None:
        return ""
    text = f"{value:.6f}".rstrip("0").rstrip(".")
    return "0" if text == "-0" else text


def _num(x: float) -> str:
    return f"{round(x, 2):g}"


def _signed(x: float) -> str:
    return ("+" if x > 0 else _MINUS if x < 0 else "") + _num(abs(x))
