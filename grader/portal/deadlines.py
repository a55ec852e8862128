"""Deadlines as the portal shows and applies them: the ``[late]`` table of ``assignment.toml``, by server time.

The rules are :mod:`grader.records.scoring`'s; this module only answers the portal's
questions: when is an assignment due, until when does it take uploads (after
the cutoff, or after ``max_days`` late, a submission would score 0, so the
portal refuses it and says why), and what does the policy do to one result.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

from grader.course.config import Assignment
from grader.course.late import LatePolicy

__all__ = ["Schedule", "schedule"]


@dataclass(frozen=True)
class Schedule:
    """When an assignment is due and until when it takes uploads."""

    policy: LatePolicy | None
    """``None``: no ``[late]`` table (no deadline)."""
    closes: dt.datetime | None
    """After this, uploads are refused; ``None``: never."""

    @property
    def deadline(self) -> dt.datetime | None:
        return self.policy.deadline if self.policy else None

    def is_open(self, now: dt.datetime) -> bool:
        return self.closes is None or now <= self.closes

    def is_late(self, now: dt.datetime) -> bool:
        if self.policy is None:
            return False
        return (now - self.policy.deadline).total_seconds() > self.policy.grace_minutes * 60

    def describe(self) -> str:
        """The late policy in one sentence for students."""
        policy = self.policy
        if policy is None:
            return "No deadline."
        parts = []
        if policy.grace_minutes:
            parts.append(f"a grace period of {policy.grace_minutes:g} minutes")
        if policy.penalty_per_day:
            parts.append(f"{100 * policy.penalty_per_day:g}% of the points off per started day late")
        else:
            parts.append("late work is flagged but loses no points")
        if policy.max_days is not None:
            parts.append(f"no upload accepted more than {policy.max_days} day{'s' if policy.max_days != 1 else ''} "
                         "late")
        if policy.cutoff is not None:
            parts.append(f"none after {policy.cutoff:%Y-%m-%d %H:%M %Z}".rstrip())
        text = "; ".join(parts)
        return text[0].upper() + text[1:] + "."


def schedule(assignment: Assignment) -> Schedule:
    """The assignment's schedule (its ``[late]`` table was validated when it loaded: a bad one does not load)."""
    policy = assignment.late
    if policy is None:
        return Schedule(None, None)
    grace = dt.timedelta(minutes=policy.grace_minutes)
    ends = []
    if policy.cutoff is not None:
        ends.append(policy.cutoff + grace)
    if policy.max_days is not None:
        ends.append(policy.deadline + max(dt.timedelta(days=policy.max_days), grace))
    return Schedule(policy, min(ends) if ends else None)
