"""Budgets of work for grader-run training: environment steps, not seconds."""

from __future__ import annotations

from typing import Any, Protocol

from grader.core.outcomes import CheckTimeout

__all__ = ["StepBudget", "StepCounter"]


class StepCounter(Protocol):
    """What a loop that plays environment steps needs of its budget: a :class:`StepBudget`, or a stand-in."""

    def spend(self, n: int = 1) -> None: ...


class StepBudget:
    """Counts the environment steps of a grader-run training; going past the budget is a timeout.

    The budget is work done, the same on a busy laptop as on an idle server. The check's own time
    budget (``ctx.check_time()``) is asked at every spend: it is cheap, and it is what stops a student
    function that is slow rather than long.
    """

    def __init__(self, ctx: Any, max_steps: int) -> None:
        self.ctx = ctx
        self.max_steps = max_steps
        self.used = 0

    def spend(self, n: int = 1) -> None:
        self.used += n
        if self.used > self.max_steps:
            raise CheckTimeout(f"training used more than its budget of {self.max_steps} environment steps")
        self.ctx.check_time()
