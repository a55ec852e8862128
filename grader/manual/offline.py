"""Manual grading offline: one CSV per assignment, exported, filled in a spreadsheet, imported.

``export_csv`` writes one row per student and manual part with the part's
rubric as tick columns (header ``[ITEM ID] description (+points)``), the point
adjustment, the comment, who graded it and when, the grading's version and the
answer's hash, and the answer's text (to read; it is ignored on import).

``import_csv`` saves each row that changed, as :meth:`ManualBook.save` does,
and never overwrites: a row whose answer changed since the export (the student
submitted again), or whose grading someone else saved since (its version moved
on), is skipped and reported, unless ``force`` (the CSV then wins over a newer
grading, but never grades a changed answer). A tick is any of ``x``, ``1``,
``yes``, ``true`` or ``✓``; an empty cell is no tick.
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass, field
from pathlib import Path

from grader.core.errors import GraderError, UsageError
from grader.core.results import write_bytes_atomic
from grader.course.config import Assignment
from grader.records.manual_store import GradingConflict, ManualBook, RubricItem

__all__ = ["ImportReport", "export_csv", "import_csv"]

_FIXED = ("part", "student", "status", "score", "max_points")
_TAIL = ("adjustment", "comment", "grader", "graded_at", "version", "answer_sha256", "answer")
_ITEM_RE = re.compile(r"^\[(\d+)\]")
_TICKS = {"x", "1", "yes", "true", "\u2713", "y"}
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


@dataclass
class ImportReport:
    """What :func:`import_csv` did."""

    saved: int = 0
    unchanged: int = 0
    skipped: list[str] = field(default_factory=list)
    """One sentence per row not imported, saying why and what to do."""


def _item_header(item: RubricItem) -> str:
    return f"[{item.id}] {item.description} ({item.points:+g})"


def _cell(text: str) -> str:
    """Text a spreadsheet would run as a formula gets a leading apostrophe."""
    return "'" + text if text.startswith(_FORMULA_START) else text


def _uncell(text: str) -> str:
    return text[1:] if text.startswith("'") and text[1:2] in _FORMULA_START and text[1:2] else text


def export_csv(manual: ManualBook, assignment: Assignment, path: Path, *, parts: list[str] | None = None) -> int:
    """Write the CSV (replaced in one step); return the number of answer rows.

    Raises:
        UsageError: the assignment has no manual parts, or ``parts`` names an unknown one.
    """
    if not assignment.manual:
        raise UsageError(f"{assignment.name} has no manual parts ([[manual]] in assignment.toml)")
    names = parts or [m.name for m in assignment.manual]
    for name in names:
        assignment.manual_part(name)
    manual.ensure(assignment)
    rubrics = {name: manual.rubric(assignment.name, name) for name in names}
    columns = [*_FIXED, *(_item_header(i) for name in names for i in rubrics[name]), *_TAIL]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(columns)
    rows = 0
    for name in names:
        for row in manual.answers(assignment.name, name):
            grading = row.grading
            answer = manual.answer(assignment.name, name, row.student) or {}
            text = "\n\n".join(str(c.get("source", "")) for c in answer.get("cells") or [])
            applied = set(grading.item_ids) if grading else set()
            ticks = {_item_header(i): ("x" if i.id in applied else "") for i in rubrics[name]}
            values = {
                "part": name, "student": row.student, "status": row.status,
                "score": "" if row.score is None else f"{row.score:g}", "max_points": f"{row.max_points:g}",
                **ticks,
                "adjustment": f"{grading.adjustment:g}" if grading and grading.adjustment else "",
                "comment": _cell(grading.comment) if grading else "", "grader": grading.grader if grading else "",
                "graded_at": grading.graded_at if grading else "", "version": str(grading.version if grading else 0),
                "answer_sha256": row.answer_sha256, "answer": _cell(text if row.found else "(no answer cell found)"),
            }
            writer.writerow([values.get(c, "") for c in columns])
            rows += 1
    write_bytes_atomic(Path(path), out.getvalue().encode("utf-8"))
    return rows


def import_csv(manual: ManualBook, assignment: Assignment, path: Path, *, grader: str,
               force: bool = False) -> ImportReport:
    """Save the gradings of a CSV written by :func:`export_csv` (see the module docstring).

    Raises:
        UsageError: the file cannot be read or is not such a CSV.
    """
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read {path}: {exc}") from None
    reader = csv.DictReader(io.StringIO(text))
    header = reader.fieldnames or []
    missing = [c for c in ("part", "student", "version", "answer_sha256") if c not in header]
    if missing:
        raise UsageError(f"{path} is not a CSV written by `rlgrade manual export` (no {', '.join(missing)} column)")
    item_columns = {c: int(m.group(1)) for c in header if (m := _ITEM_RE.match(c))}
    manual.ensure(assignment)
    report = ImportReport()
    answers = {}
    for line, row in enumerate(reader, start=2):
        part, student = (row.get("part") or "").strip(), (row.get("student") or "").strip()
        where = f"line {line} ({student}, {part})"
        if part not in {m.name for m in assignment.manual}:
            report.skipped.append(f"{where}: {part!r} is not a manual part of {assignment.name}")
            continue
        if part not in answers:
            answers[part] = {a.student: a for a in manual.answers(assignment.name, part)}
        current = answers[part].get(student)
        if current is None:
            report.skipped.append(f"{where}: no current submission of {student!r}")
            continue
        if current.answer_sha256 != (row.get("answer_sha256") or "").strip():
            report.skipped.append(f"{where}: the student changed this answer since the export; export again and "
                                  "grade the new answer")
            continue
        live = {i.id for i in manual.rubric(assignment.name, part)}
        items = {item_columns[c] for c, v in row.items() if c in item_columns and (v or "").strip().lower() in _TICKS}
        stray = sorted(items - live)
        if stray:
            report.skipped.append(f"{where}: item(s) {stray} are not (or no longer) in the rubric of {part}")
            continue
        try:
            adjustment = float((row.get("adjustment") or "0").strip() or 0)
            version = int((row.get("version") or "0").strip() or 0)
        except ValueError:
            report.skipped.append(f"{where}: the adjustment and the version must be numbers")
            continue
        comment = _uncell((row.get("comment") or "").strip())
        old = current.grading
        if old is None and not items and not adjustment and not comment:
            continue  # left ungraded
        if old is not None and current.status == "graded" and (set(old.item_ids), old.adjustment, old.comment) == (
                items, adjustment, comment):
            report.unchanged += 1
            continue
        expected = (old.version if old else 0) if force else version
        try:
            manual.save(assignment.name, part, student, answer_sha256=current.answer_sha256, item_ids=items,
                        adjustment=adjustment, comment=comment, grader=grader, expected_version=expected)
        except GradingConflict as exc:
            who = exc.current.grader if exc.current else "someone"
            report.skipped.append(f"{where}: {who} saved a grading after the export (version "
                                  f"{exc.current.version if exc.current else '?'}); export again, or import with "
                                  "--force to let this file win")
            continue
        except GraderError as exc:
            report.skipped.append(f"{where}: {exc.message}")
            continue
        report.saved += 1
    return report
