"""Late policy: pure functions from a submission time to a penalty.

Results keep the checks' raw scores. The penalty is computed here, recorded
beside the result in the gradebook (``Gradebook.record(..., late_days=...,
penalty=...)``) and subtracted only when grades are exported (final = score
minus penalty, never below 0). Because the penalty is a fraction of the
*maximum* score, an instructor's override of a check does not change it.

The policy lives in the optional ``[late]`` table of ``assignment.toml`` (:class:`grader.course.late.LatePolicy`,
validated when the assignment loads)::

    [late]
    deadline = 2025-03-07T23:59:00+01:00   # required: ISO 8601 with a UTC offset (TOML datetime or string)
    grace_minutes = 10                     # optional, default 0: this late is still on time
    penalty_per_day = 0.1                  # optional, default 0: fraction of the max score per started day late
    max_days = 3                           # optional: more started days late than this scores 0
    cutoff = 2025-03-10T23:59:00+01:00     # optional: submitted after this (plus the grace) scores 0

Rules:

- A submission up to ``grace_minutes`` after the deadline is on time. Later
  than that, lateness is counted from the deadline itself and every started
  day counts: 1 minute past the grace period is 1 day late, 24 h 1 min is 2.
- The penalty is ``min(days * penalty_per_day, 1) * max_score`` points.
- ``max_days`` and ``cutoff`` set the score to 0 (the penalty is the whole
  max score). They may be combined with ``penalty_per_day`` or each other.
- With only a ``deadline``, late work is flagged in notes and reports and
  loses nothing.
- A submission whose time is unknown is not penalised; if the LMS marked it
  late, the note says so, for the instructor to check.

>>> policy = LatePolicy.from_toml({"deadline": "2025-03-07T23:59:00+00:00", "penalty_per_day": 0.1})
>>> from grader.core.results import CheckResult, SubmissionResult
>>> result = SubmissionResult("hw1", "1", "ana", "ana.ipynb", "ab", "graded",
...                           [CheckResult("q1", "q1", 80.0, 100.0, "failed", "", "visible")])
>>> outcome = apply_late_policy(result, "2025-03-09T03:00:00+00:00", policy)
>>> outcome.late_days, outcome.penalty_points, outcome.final_score
(1.1257, 20.0, 60.0)
>>> outcome.note
'Submitted 1 day 3 h late: \u221220% (\u221220 points).'
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
from dataclasses import dataclass

from grader.core.errors import UsageError
from grader.core.results import SubmissionResult
from grader.course.late import LatePolicy

__all__ = ["LateOutcome", "LatePolicy", "apply_late_policy", "format_duration", "with_late_note"]

_DAY_S = 86_400.0
_MINUS = "\u2212"


@dataclass(frozen=True)
class LateOutcome:
    """What the late policy does to one submission."""

    late_days: float
    """Days past the deadline (fractional, 4 decimals); 0 when on time, within the grace period or unknown."""
    penalty_points: float
    """Points taken off (a share of the max score); 0 when none."""
    final_score: float
    """The raw score minus the penalty, never below 0."""
    note: str
    """The sentence for the student; empty when there is nothing to say."""
    days_charged: int = 0
    """Started days late that the penalty counts."""
    zeroed: bool = False
    """True when ``max_days`` or ``cutoff`` set the score to 0."""


def apply_late_policy(result: SubmissionResult, submitted_at: str | None, policy: LatePolicy | None, *,
                      lms_late: bool = False) -> LateOutcome:
    """Compute the late penalty of one submission; ``result`` is not changed.

    Args:
        result: the graded submission (its ``score`` and ``max_score`` are used).
        submitted_at: when it was handed in, ISO 8601 (no offset means UTC);
            ``None`` when unknown.
        policy: the assignment's policy; ``None`` means no late policy.
        lms_late: the LMS flagged the submission late (Canvas's ``LATE`` file
            name marker); only used for the note when the time is unknown.

    Returns:
        The outcome; add its note to the result with :func:`with_late_note`.

    Raises:
        UsageError: ``submitted_at`` is not an ISO 8601 time.
    """
    score, max_score = float(result.score), float(result.max_score)
    if policy is None:
        return LateOutcome(0.0, 0.0, max(score, 0.0), "")
    if submitted_at is None:
        note = ("The LMS marked this submission late, but its submission time is unknown, so no late penalty "
                "was applied; the instructor will check it.") if lms_late else ""
        return LateOutcome(0.0, 0.0, max(score, 0.0), note)
    submitted = _runtime_time(submitted_at)
    late_s = (submitted - policy.deadline).total_seconds()
    grace_s = policy.grace_minutes * 60.0
    if late_s <= 0:
        return LateOutcome(0.0, 0.0, max(score, 0.0), "")
    if late_s <= grace_s:
        note = (f"Submitted {format_duration(late_s)} after the deadline, within the "
                f"{policy.grace_minutes:g}-minute grace period: no late penalty.")
        return LateOutcome(0.0, 0.0, max(score, 0.0), note)

    late_days = round(late_s / _DAY_S, 4)
    # Every started day counts; the epsilon keeps an exact multiple of 24 h from counting one day more.
    days = max(1, math.ceil(late_s / _DAY_S - 1e-9))
    late = f"Submitted {format_duration(late_s)} late"
    if policy.cutoff is not None and (submitted - policy.cutoff).total_seconds() > grace_s:
        return _zero(score, max_score, late_days, days,
                     f"{late}, after the final cutoff ({_show(policy.cutoff)}): the score is set to 0")
    if policy.max_days is not None and days > policy.max_days:
        accepted = f"{policy.max_days} day{'s' if policy.max_days != 1 else ''}"
        return _zero(score, max_score, late_days, days,
                     f"{late}, more than the {accepted} late work is accepted: the score is set to 0")
    fraction = min(days * policy.penalty_per_day, 1.0)
    penalty = round(fraction * max_score, 6)
    if penalty <= 0:
        return LateOutcome(late_days, 0.0, max(score, 0.0), f"{late} (no late penalty applies).", days)
    note = f"{late}: {_MINUS}{_num(100 * fraction)}% ({_MINUS}{_points(penalty)})."
    return LateOutcome(late_days, penalty, round(max(score - penalty, 0.0), 6), note, days)


def with_late_note(result: SubmissionResult, outcome: LateOutcome) -> SubmissionResult:
    """A copy of ``result`` whose notes end with the outcome's note (once, however often this is called)."""
    if not outcome.note or outcome.note in result.notes:
        return result
    return dataclasses.replace(result, notes=[*result.notes, outcome.note])


def format_duration(seconds: float) -> str:
    """A lateness in words: days and hours, or hours and minutes.

    >>> format_duration(86_400 + 3 * 3600 + 120), format_duration(3 * 3600 + 5 * 60), format_duration(20)
    ('1 day 3 h', '3 h 5 min', 'less than a minute')
    """
    total_min = int(max(seconds, 0.0) // 60)
    days, rest = divmod(total_min, 24 * 60)
    hours, minutes = divmod(rest, 60)
    if days:
        return f"{days} day{'s' if days != 1 else ''}" + (f" {hours} h" if hours else "")
    if hours:
        return f"{hours} h" + (f" {minutes} min" if minutes else "")
    if minutes:
        return f"{minutes} min"
    return "less than a minute"


def _zero(score: float, max_score: float, late_days: float, days: int, text: str) -> LateOutcome:
    return LateOutcome(late_days, round(max_score, 6), 0.0, f"{text} ({_MINUS}{_points(max_score)}).", days,
                       zeroed=True)


def _runtime_time(value: str) -> dt.datetime:
    try:
        moment = dt.datetime.fromisoformat(value.strip())
    except (AttributeError, ValueError):
        raise UsageError(f"submission time {value!r} is not an ISO 8601 time such as 2025-03-07T23:59:00+00:00"
                         ) from None
    # As in the gradebook: a time without an offset is UTC.
    return moment if moment.tzinfo is not None else moment.replace(tzinfo=dt.UTC)


def _show(moment: dt.datetime) -> str:
    offset = moment.strftime("%z")
    zone = "UTC" if offset in ("+0000", "") else f"UTC{offset[:3]}:{offset[3:]}"
    return f"{moment:%Y-%m-%d %H:%M} {zone}"


def _num(x: float) -> str:
    return f"{round(x, 2):g}"


def _points(x: float) -> str:
    return f"{_num(x)} point{'' if round(x, 2) == 1 else 's'}"
