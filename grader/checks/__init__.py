"""Check primitives for instructors' check modules.

A check module (``assignments/NAME/checks.py`` for public checks,
``reference_solutions/NAME/hidden_checks.py`` for hidden ones) defines plain
functions taking a :class:`CheckContext`; ``assignment.toml`` names them and
gives their points.

This package is the instructor's API: the context a check receives (:mod:`~grader.checks.context`), numeric
and exact comparisons (:mod:`~grader.checks.numeric`), function equivalence
(:mod:`~grader.checks.equivalence`), nbgrader's test cells (:mod:`~grader.checks.nbgrader`) and the RL
training protocols with their grader-owned evaluation (:mod:`grader.checks.rl`). This ``__init__`` is a
facade for course authors: code inside ``grader`` imports the defining modules.

May import: :mod:`grader.core`, :mod:`grader.envs`, :mod:`grader.course`, :mod:`grader.boundary`.
"""

from grader.boundary.proxy import PendingCall, RemoteObject, StudentProxy, harness_ref
from grader.checks.context import CheckContext
from grader.checks.equivalence import expect_equivalent
from grader.checks.numeric import as_array, as_number, describe, expect_close, expect_equal, expect_shape
from grader.core.outcomes import CheckFailed, CheckTimeout, MissingName, Partial, StudentCodeError

__all__ = [
    "CheckContext", "CheckFailed", "CheckTimeout", "MissingName", "Partial", "PendingCall", "RemoteObject",
    "StudentCodeError", "StudentProxy", "as_array", "as_number", "describe", "expect_close",
    "expect_equal", "expect_equivalent", "expect_shape", "harness_ref",
]
