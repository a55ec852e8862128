"""An assignment's check functions, resolved from its check modules (and its declared trainings)."""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType
from typing import Any

from grader.core.errors import ConfigError
from grader.course.config import Assignment
from grader.course.loading import load_module


@dataclass(frozen=True)
class LoadedChecks:
    """The check functions of an assignment, resolved from its modules."""

    functions: dict[str, Any]
    reference: ModuleType | None


def load_checks(assignment: Assignment, *, hidden: bool = True) -> LoadedChecks:
    """Import the public (and, with ``hidden``, the hidden) check modules and the reference."""
    prefix = f"rlgrade_course.{assignment.name}"
    public = load_module(assignment.public_checks_file, f"{prefix}.checks")
    hidden_mod = reference = None
    if hidden and assignment.reference_file:
        reference = load_module(assignment.reference_file, f"{prefix}.reference")
    if hidden and assignment.hidden_checks_file:
        hidden_mod = load_module(assignment.hidden_checks_file, f"{prefix}.hidden_checks")
    functions = {}
    for spec in assignment.checks:
        if spec.hidden and not hidden:
            continue
        if spec.training is not None:

            # Only assignments with declared trainings load the RL protocols (and gymnasium): 0.15 s of start-up
            # the others (a1, nbgrader imports) do not pay.
            from grader.checks.rl.declare import declared_check  # noqa: PLC0415 - see the comment above

            functions[spec.name] = declared_check(spec.training)
            continue
        module = hidden_mod if spec.hidden else public
        where = assignment.hidden_checks_file if spec.hidden else assignment.public_checks_file
        if module is None:
            missing = assignment.private_dir / assignment.hidden_checks_name
            raise ConfigError(f"check {spec.name} is hidden, but the hidden checks module {missing} is missing")
        func = getattr(module, spec.function, None)
        if not callable(func):
            raise ConfigError(f"check {spec.name}: function {spec.function!r} not found in {where}")
        functions[spec.name] = func
    return LoadedChecks(functions, reference)


# --------------------------------------------------------------------- environment
