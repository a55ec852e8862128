"""What a check function receives: the student's code behind a narrow channel.

A check is a plain function ``def check_x(ctx: CheckContext)`` written by the
instructor. It runs in the grader process. It reaches the student's code only
through ``ctx.student`` (call a function, read a variable, create an object),
and receives only plain data back (see :mod:`grader.core.wire`). It signals the
outcome by returning (full marks), returning a fraction in ``[0, 1]`` or a
:class:`Partial`, or raising :class:`CheckFailed`.

>>> def check_discount(ctx):
...     got = ctx.student.call("discounted_return", [1.0, 1.0], 0.5)
...     ctx.expect_close(got, 1.5, what="discounted_return([1, 1], 0.5)")
"""

from __future__ import annotations

import base64
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from grader.boundary.proxy import StudentProxy
from grader.checks import numeric
from grader.checks.equivalence import expect_equivalent
from grader.core.budgets import Budget
from grader.core.outcomes import CheckTimeout
from grader.core.results import Artifact
from grader.core.seeding import derive_seed, private_seed
from grader.course.config import Assignment, CheckSpec
from grader.course.parameters import Parameters


def _no_parameters() -> Mapping[str, Any]:
    return Parameters({})


@dataclass
class CheckContext:
    """Everything one check may use."""

    spec: CheckSpec
    student: StudentProxy
    seed: int
    assignment: str
    deadline: float = math.inf
    """``time.monotonic()`` value by which the check must finish, for a check run without a ``budget``
    (in process: calibration, ``validate``, a student's ``check()``)."""
    reference_module: ModuleType | None = None
    data_dir: Any = None
    variant: Mapping[str, Any] = field(default_factory=_no_parameters)
    """The student's per-student parameters (:class:`grader.course.parameters.Parameters`; empty when the
    assignment declares none). Hidden checks compute expected values from them through the reference;
    public checks read stored values (an example and its result) from them."""
    messages: list[str] = field(default_factory=list)
    details: dict[str, Any] = field(default_factory=dict)
    artifacts: list[Any] = field(default_factory=list)
    budget: Budget | None = None
    """The check's budget when it is graded: CPU time of the sandbox and of the grading thread, with a
    wall-clock safety cap, inside the submission's budget (:mod:`grader.core.budgets`). ``None``: ``deadline``."""
    audit_reference: ModuleType | None = None
    """The reference implementation as a performance check's training audit uses it (the declared loss a
    gradient is checked against, :mod:`grader.checks.rl.audit`): run in the grader's process, never shown.
    ``None`` where the reference is not at hand (a student's own check)."""
    evaluation_secret: str | None = None
    """The course's private evaluation secret (:attr:`grader.course.config.Assignment.evaluation_secret`):
    never sent to the student side."""
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    @classmethod
    def of(cls, assignment: Assignment, spec: CheckSpec, student: StudentProxy, seed: int, *,
           reference: ModuleType | None = None, **fields: Any) -> CheckContext:
        """The context a check of ``assignment`` gets wherever it runs (grading, validate, mutants, tests).

        ``reference`` (the loaded reference implementation, if at hand) reaches hidden checks as
        :attr:`reference` and performance checks' training audits as :attr:`audit_reference`; the
        assignment's public folder is :attr:`data_dir` and its secret :attr:`evaluation_secret`.
        ``fields`` are the rest (``budget`` or ``deadline``, ``variant``).
        """
        return cls(spec=spec, student=student, seed=seed, assignment=assignment.name,
                   reference_module=reference if spec.hidden else None,
                   audit_reference=reference if spec.kind == "performance" else None,
                   data_dir=assignment.public_dir, evaluation_secret=assignment.evaluation_secret, **fields)

    @property
    def visible(self) -> bool:
        return not self.spec.hidden

    @property
    def reference(self) -> ModuleType:
        """The reference implementation (hidden checks only: it never reaches students)."""
        if self.reference_module is None:
            raise RuntimeError(
                f"check {self.spec.name} uses the reference implementation, which only hidden checks may do")
        return self.reference_module

    def private_seed(self, attempt_seed: int, *names: object) -> int:
        """A seed the student side cannot compute (evaluation episodes): from the course's secret and the attempt.

        Without a secret (a student's own copy of the assignment) it derives from the attempt seed, as any
        seed of the student's own run may.
        """
        if self.evaluation_secret:
            return private_seed(self.evaluation_secret, self.assignment, self.spec.name, attempt_seed, *names)
        return derive_seed(attempt_seed, *names)

    def remaining(self) -> float:
        """Seconds left in this check's budget (CPU seconds, or less if its wall-clock safety cap is nearer)."""
        if self.budget is not None:
            return self.budget.remaining()
        return self.deadline - time.monotonic()

    def check_time(self) -> None:
        """Raise :class:`CheckTimeout` if the budget is used up.

        Cheap (it reads the clocks only every few calls, and CPU time every few
        tens of milliseconds): call it in every step of long grader-side loops.
        """
        if self.budget is not None:
            if self.budget.poll() is None:
                return
        elif self.deadline - time.monotonic() > 0:
            return
        raise CheckTimeout("it ran out in the grader's own training or evaluation loop, between calls to your code")

    def log(self, message: str) -> None:
        """Add a line to the check's output (hidden checks' output is not shown to students)."""
        self.messages.append(str(message))

    def artifact(self, name: str, data: bytes, caption: str = "", *, mime: str = "image/png") -> None:
        """Attach an image (a learning curve, say) to the feedback page.

        ``mime`` is ``image/png``, ``image/jpeg``, ``image/gif`` or ``image/svg+xml``; the page shows only
        data that is what its type says (an SVG only if it holds nothing but shapes and text).
        """


        self.artifacts.append(Artifact(name, mime, base64.b64encode(data).decode(), caption))

    # Primitives that hide expected values in hidden checks.

    def expect_close(self, actual: Any, expected: Any, *, what: str, rtol: float = 1e-6,
                     atol: float = 1e-9) -> None:
        numeric.expect_close(actual, expected, what=what, rtol=rtol, atol=atol, reveal=self.visible)

    def expect_equal(self, actual: Any, expected: Any, *, what: str) -> None:
        numeric.expect_equal(actual, expected, what=what, reveal=self.visible)

    def expect_shape(self, actual: Any, shape: tuple[int, ...], *, what: str) -> np.ndarray:
        return numeric.expect_shape(actual, shape, what=what)

    def expect_equivalent(self, name: str, reference: Any, cases: Any, **kwargs: Any) -> None:
        expect_equivalent(self, name, reference, cases, **kwargs)
