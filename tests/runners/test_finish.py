"""The one after-grading step (grader/runners/finish.py): late policy, notes, feedback, record."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import reconfigured

from grader.core.results import CheckResult, SubmissionResult
from grader.records.gradebook import Gradebook
from grader.runners.finish import finish, infrastructure_failure

GRADER = Path(__file__).resolve().parents[2] / "grader"


def _result(student: str = "ana") -> SubmissionResult:
    return SubmissionResult("demo", "1", student, f"{student}.ipynb", f"sha-{student}", "graded",
                            [CheckResult("q1", "q1", 3.0, 4.0, "failed", "", "visible")])


def test_a_graded_result_gets_its_late_note_and_the_intakes_notes_is_shown_then_recorded(demo, tmp_path):
    late = reconfigured(demo, late={"deadline": "2025-03-07T23:59:00+00:00", "penalty_per_day": 0.25})
    shown: list[SubmissionResult] = []
    with Gradebook(tmp_path / "g.db") as book:
        done = finish(_result(), book, policy=late.late, submitted_at="2025-03-08T10:00:00+00:00",
                      show=shown.append, notes=["The zip's student id was not the LMS's."])
        (row,) = book.current("demo")
    assert [r.notes for r in shown] == [done.result.notes]
    assert done.result.notes[0].startswith("Submitted 10 h 1 min late") and done.result.notes[1].startswith("The zip")
    assert done.gradebook_id is not None and done.late.penalty_points == 1.0
    assert (row.student, row.late_days, row.penalty) == ("ana", done.late.late_days, 1.0)


def test_an_infrastructure_failure_is_a_field_not_a_note_and_is_never_recorded(demo, tmp_path):
    failed = infrastructure_failure(demo, "ben", "ben.ipynb", "sha-ben", "the worker was lost")
    assert failed.infrastructure_failure and failed.notes == []
    assert "not the student's fault" in (failed.error or "")
    shown: list[SubmissionResult] = []
    with Gradebook(tmp_path / "g.db") as book:
        done = finish(failed, book, policy=None, submitted_at=None, show=shown.append)
        assert book.current("demo") == []
    assert done.gradebook_id is None and shown == [done.result]
    assert not any("infrastructure" in note for note in done.result.notes)
    data = done.result.to_json()
    assert data["infrastructure_failure"] is True
    assert SubmissionResult.from_json(data).infrastructure_failure
    assert "infrastructure_failure" not in _result().to_json()  # other results' files are unchanged


def test_only_the_after_grading_step_records_results():
    """The batch, Dask (through the batch) and the portal all record through :func:`finish`."""
    callers = []
    for path in GRADER.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "record" \
                    and path.parent.name != "records":
                callers.append(path.relative_to(GRADER).as_posix())
    assert callers == ["runners/finish.py"]
