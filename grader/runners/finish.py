"""After grading: the late policy, the intake's notes, the feedback and the gradebook record, in one step.

The batch (and through it Dask) and the portal's queue worker finish every graded submission with
:func:`finish`, so a result is noted, shown and recorded the same way whichever path graded it. A result
the grader itself could not finish (:func:`infrastructure_failure`) is shown but never recorded: it is not
a grade, and the next run grades it again.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from grader.core.results import CheckResult, SubmissionResult
from grader.course.config import Assignment
from grader.course.late import LatePolicy
from grader.records.gradebook import Gradebook
from grader.records.scoring import LateOutcome, apply_late_policy, with_late_note

__all__ = ["Finished", "finish", "infrastructure_failure"]


@dataclass(frozen=True)
class Finished:
    """What :func:`finish` did with one result."""

    result: SubmissionResult
    """The result as shown and recorded: the late note and the intake's notes added."""
    late: LateOutcome
    gradebook_id: int | None
    """The gradebook row; ``None`` when it was not recorded (an infrastructure failure)."""


def finish(result: SubmissionResult, book: Gradebook, *, policy: LatePolicy | None, submitted_at: str | None,
           show: Callable[[SubmissionResult], None], notes: Sequence[str] = (), lms_late: bool = False
           ) -> Finished:
    """Apply the late policy, add ``notes``, ``show`` the result (its JSON, feedback pages), then record it.

    The record comes last: it is what marks the submission done, so a crash before it leaves the submission
    to be graded again, never a page without a record.

    Args:
        result: what grading produced.
        book: the gradebook to record it in.
        policy: the assignment's ``[late]`` policy (``None``: no deadline).
        submitted_at: when it was handed in (ISO 8601), ``None`` when unknown.
        show: writes what people read of the result (the batch's JSON and page, the portal's pages).
        notes: what the intake noticed about the submission, for the student.
        lms_late: the LMS marked it late (used only when its time is unknown).
    """
    outcome = apply_late_policy(result, submitted_at, policy, lms_late=lms_late)
    result = with_late_note(result, outcome)
    if notes:
        result = dataclasses.replace(result, notes=[*result.notes, *notes])
    show(result)
    if result.infrastructure_failure:
        return Finished(result, outcome, None)
    row = book.record(result, submitted_at=submitted_at, late_days=outcome.late_days, penalty=outcome.penalty_points)
    return Finished(result, outcome, row)


def infrastructure_failure(assignment: Assignment, student: str, path: str, sha256: str, message: str
                           ) -> SubmissionResult:
    """The result of a submission the grader itself could not finish (not the student's fault)."""
    tests = [CheckResult(s.name, s.question, 0.0, s.points, "error", f"not run: {message}", s.visibility,
                         s.description) for s in assignment.checks]
    result = SubmissionResult(
        assignment=assignment.name, assignment_version=assignment.version, student=student, submission_path=path,
        sha256=sha256, status="failed", tests=tests,
        error=f"The grader could not finish this submission ({message}). It is not the student's fault: "
              "grade it again.", infrastructure_failure=True)
    return result
