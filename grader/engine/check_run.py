"""Running one check in the grader process: its budget, its outcome as a result, and what a timeout says.

A check function returns (full marks), returns a fraction or a :class:`~grader.core.outcomes.Partial`, or raises
:class:`~grader.core.outcomes.CheckFailed`; :func:`run_check` turns each of these, and every other way a check
can end (a timeout, the student's code raising, a grader bug), into one :class:`~grader.core.results.CheckResult`.
"""

from __future__ import annotations

import math
import time
import traceback
from typing import Any

from grader.boundary.sandboxed import WAITING
from grader.checks.context import CheckContext
from grader.core.budgets import Expiry
from grader.core.errors import ProtocolError, SandboxDied, SandboxError
from grader.core.outcomes import CheckFailed, CheckTimeout, Partial
from grader.core.results import CheckResult
from grader.core.seeding import derive_seed
from grader.course.config import CheckSpec


def check_result(spec: CheckSpec, seed: int, status: str, fraction: float, output: str,
                  ctx: CheckContext | None, started: float, internal: str | None = None) -> CheckResult:
    lines = [*(ctx.messages if ctx else []), output]
    if not math.isfinite(fraction):
        fraction = 0.0  # a NaN from a check must never read as full marks
    return CheckResult(
        name=spec.name, question=spec.question, score=round(spec.points * max(0.0, min(1.0, fraction)), 6),
        max_score=spec.points, status=status, output="\n".join(x for x in lines if x),
        visibility=spec.visibility, description=spec.description, duration_s=time.monotonic() - started,
        seed=seed, details=ctx.details if ctx else {}, artifacts=ctx.artifacts if ctx else [],
        internal_error=internal)


def run_check(spec: CheckSpec, func: Any, ctx: CheckContext) -> CheckResult:
    """Run one check function and turn whatever happens into a :class:`CheckResult`.

    Works with any :class:`~grader.checks.StudentProxy` (the sandbox, or an in-process one
    for calibration). Never raises for anything the student's code or the check does.
    """
    started = time.monotonic()
    budget = spec.timeout_s or max(ctx.deadline - started, 0.0)

    def result(status: str, fraction: float, output: str, internal: str | None = None) -> CheckResult:
        return check_result(spec, ctx.seed, status, fraction, output, ctx, started, internal)

    try:
        # Derived, so that the student side's generators say nothing of the check's seed (issue 23).
        ctx.student.seed(derive_seed(ctx.seed, "student-rng"))
        outcome = func(ctx)
    except CheckTimeout as exc:
        return result("timeout", 0.0, _check_timeout_message(ctx, exc, budget))
    except CheckFailed as exc:
        return result("failed", exc.fraction, exc.message)
    except ProtocolError:
        return result("error", 0.0, "The notebook interfered with the grader's channel (it wrote into "
                                    "the grader's connection), so this check could not run.")
    except SandboxDied as exc:
        return result("error", 0.0, f"The notebook's process died during this check: {exc}.")
    except SandboxError as exc:
        return result("error", 0.0, f"The sandbox failed during this check: {exc}.")
    except (Exception, SystemExit):
        return result("error", 0.0, "Internal error in this check (not your fault); the instructor "
                                    "can see the details.", internal=traceback.format_exc())
    if outcome is None:
        return result("passed", 1.0, "")
    if isinstance(outcome, Partial):
        fraction, message = outcome.fraction, outcome.message
    elif isinstance(outcome, (int, float)) and not isinstance(outcome, bool):
        fraction, message = float(outcome), ""
    else:
        return result("error", 0.0, "Internal error in this check (not your fault).",
                      internal=f"check returned {outcome!r}; expected None, a fraction or Partial")
    if not math.isfinite(fraction):
        return result("error", 0.0, "Internal error in this check (not your fault).",
                      internal=f"check returned the fraction {fraction!r}")
    fraction = max(0.0, min(1.0, fraction))
    return result("passed" if fraction >= 1.0 else "failed", fraction, message)


def _check_timeout_message(ctx: CheckContext, exc: CheckTimeout, seconds: float) -> str:
    """What a student reads about a check that timed out: configured budgets only, never measured times."""
    hint = "Look for an endless loop or a very slow computation."
    if ctx.budget is None:
        return f"The check did not finish within its time budget of {seconds:.0f} s: {exc}. {hint}"
    expiry = ctx.budget.expired(fresh=True)
    if expiry is None:  # a budget of work (environment steps, episodes), not of time
        return f"The check did not finish within its budget: {exc}. {hint}"
    budget = expiry.budget
    if expiry.cap:
        return (f"The check was stopped by {budget.what}'s wall-clock safety cap ({budget.cap_s:g} s) before "
                f"{budget.what} had used its {budget.describe()}: {exc}. The cause: {WAITING}")
    if budget is ctx.budget:
        kind = "CPU-time budget" if budget.in_cpu_time else "time budget"
        return f"The check did not finish within its {kind} of {budget.seconds:g} s: {exc}. {hint}"
    return f"The check was stopped: {out_of_time(expiry)}: {exc}. {hint}"


def out_of_time(expiry: Expiry) -> str:
    """``the submission used up its ...``: the submission's budget, as configured."""
    budget = expiry.budget
    if expiry.cap:
        return (f"{budget.what} ran past its wall-clock safety cap ({budget.cap_s:g} s) before it had used its "
                f"{budget.describe()}; the cause: {WAITING}")
    return f"{budget.what} used up its total budget of {budget.describe()} (all cells and checks together)"
