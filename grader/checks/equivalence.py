"""Function equivalence: the student's function against the reference on many inputs.

Inputs come from the check's seeded RNG, so a regrade draws the same inputs.
The reference runs in the grader process on its own copy of each input; the
student's function runs in the sandbox.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterable
from typing import Any, Protocol

import numpy as np

from grader.boundary.proxy import StudentProxy
from grader.checks.numeric import expect_close, expect_equal
from grader.core.outcomes import CheckFailed
from grader.core.values import describe


class CheckContext(Protocol):
    """What :func:`expect_equivalent` uses of a check's context (:class:`grader.checks.context.CheckContext`)."""

    student: StudentProxy
    rng: np.random.Generator

    @property
    def visible(self) -> bool: ...

    def check_time(self) -> None: ...

Case = tuple[tuple[Any, ...], dict[str, Any]]


def _cases(ctx: CheckContext, cases: Iterable[Any] | Callable[[np.random.Generator], Any], n: int) -> list[Case]:
    out: list[Case] = []
    raw = [cases(ctx.rng) for _ in range(n)] if callable(cases) else list(cases)
    for case in raw:
        if isinstance(case, tuple) and len(case) == 2 and isinstance(case[1], dict) and isinstance(case[0], tuple):
            out.append(case)
        elif isinstance(case, tuple):
            out.append((case, {}))
        else:
            out.append(((case,), {}))
    return out


def _show_args(args: tuple[Any, ...], kwargs: dict[str, Any]) -> str:
    parts = [describe(a) for a in args] + [f"{k}={describe(v)}" for k, v in kwargs.items()]
    return ", ".join(parts)


def expect_equivalent(ctx: CheckContext, name: str, reference: Callable[..., Any],
                      cases: Iterable[Any] | Callable[[np.random.Generator], Any], *, n: int = 20,
                      rtol: float = 1e-6, atol: float = 1e-9, exact: bool = False,
                      compare: Callable[[Any, Any, str], None] | None = None) -> None:
    """Call ``name`` and ``reference`` on the same inputs and compare every output.

    Args:
        ctx: the check's context.
        name: the student's function.
        reference: the trusted implementation (grader side).
        cases: a list of argument tuples (or ``(args, kwargs)`` pairs), or a
            function of the check's RNG returning one (called ``n`` times).
        n: number of generated cases when ``cases`` is a function.
        rtol, atol: tolerance of numeric comparisons.
        exact: compare with exact equality instead.
        compare: a custom comparison ``compare(actual, expected, what)``.
    """
    all_cases = _cases(ctx, cases, n)
    if not all_cases:
        # An empty comparison would pass every submission: that is a bug in the check.
        raise ValueError(f"expect_equivalent({name!r}) was given no cases (n={n}); it needs at least one")
    for i, (args, kwargs) in enumerate(all_cases, 1):
        ctx.check_time()
        expected = reference(*copy.deepcopy(args), **copy.deepcopy(kwargs))
        actual = ctx.student.call(name, *args, **kwargs)
        what = f"{name}({_show_args(args, kwargs)})" if ctx.visible else f"{name} on test input {i} of {len(all_cases)}"
        try:
            if compare is not None:
                compare(actual, expected, what)
            elif exact:
                expect_equal(actual, expected, what=what, reveal=ctx.visible)
            else:
                expect_close(actual, expected, what=what, rtol=rtol, atol=atol, reveal=ctx.visible)
        except CheckFailed as exc:
            if not ctx.visible:
                exc.message += f"\n  input: {_show_args(args, kwargs)}"
            exc.message = f"{exc.message}\n  ({i - 1} of {len(all_cases)} inputs matched before this one)"
            raise
