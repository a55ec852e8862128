"""Thresholds to partial credit, and the documented retry of a noisy training protocol."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from grader.core.outcomes import CheckTimeout, Partial
from grader.core.seeding import derive_seed

__all__ = ["Attempt", "best_of_attempts", "score_thresholds"]


def score_thresholds(value: float, thresholds: Sequence[float], *, what: str, higher_is_better: bool = True
                     ) -> Partial:
    """Each threshold met earns an equal share of the points.

    >>> score_thresholds(7.9, [0, 5, 7.5], what="mean return").fraction
    1.0
    >>> round(score_thresholds(6.0, [0, 5, 7.5], what="mean return").fraction, 3)
    0.667
    """
    met = [t for t in thresholds if (value >= t if higher_is_better else value <= t)]
    cmp = ">=" if higher_is_better else "<="
    bars = ", ".join(f"{cmp} {t:g}" for t in thresholds)
    fraction = len(met) / len(thresholds) if thresholds else 1.0
    message = f"{what}: {value:.3f}; meets {len(met)} of {len(thresholds)} thresholds ({bars})."
    if len(met) < len(thresholds):
        missing = [t for t in thresholds if t not in met]
        message += f" Next threshold: {cmp} {missing[0]:g}."
    return Partial(fraction, message)


@dataclass
class Attempt:
    """One run of a training protocol with one seed."""

    seed: int
    fraction: float
    message: str
    details: dict[str, Any] = field(default_factory=dict)
    """What ``validate --seeds`` reads: ``evaluation`` (``mean_return``, ``standard_error``, ...), ``training``."""
    evaluated: Any = field(default=None, repr=False, compare=False)
    """What the grader evaluated (its Q-table, policy table, weights): for tools and tests, never recorded."""


def best_of_attempts(ctx: Any, run: Callable[[int], Attempt], attempts: int = 2) -> Partial:
    """Run a noisy protocol with a first seed and, only if it falls short, with a second one.

    Every attempt is recorded in ``ctx.details["attempts"]`` (one that ran out of its budget too, as
    ``{"seed", "fraction": 0, "timeout": message}``), and the better one counts. This is the documented
    retry that keeps a correct solution's pass rate at 99% or more. A first attempt that times out is
    not retried: a student's code too slow for the budget stays too slow with another seed.
    """
    done: list[Attempt] = []
    records: list[dict[str, Any]] = []
    try:
        for k in range(attempts):
            seed = ctx.seed if k == 0 else derive_seed(ctx.seed, "retry", k)
            try:
                attempt = run(seed)
            except CheckTimeout as exc:
                records.append({"seed": seed, "fraction": 0.0, "timeout": str(exc),
                                "training": dict(ctx.details.get("training_when_stopped", {}))})
                if not done:
                    raise
                break
            done.append(attempt)
            records.append({"seed": attempt.seed, "fraction": attempt.fraction, "message": attempt.message,
                            **attempt.details})
            if attempt.fraction >= 1.0 or ctx.remaining() <= 0:
                break
    finally:
        ctx.details["attempts"] = records
    best = max(done, key=lambda a: a.fraction)
    ctx.details["best_attempt"] = done.index(best)
    note = f" (best of {len(done)} attempts with different seeds)" if len(done) > 1 else ""
    return Partial(best.fraction, best.message + note)
