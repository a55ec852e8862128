"""The bundled course: every assignment loads, its template is current, and it validates end to end."""

from __future__ import annotations

import pytest
from conftest import REPO

from grader.authoring.strip_solutions import template_is_current
from grader.authoring.validate import validate_assignment
from grader.course.config import Course
from grader.engine.check_modules import load_checks

COURSE = Course(REPO)
NAMES = COURSE.assignment_names()


def test_the_course_has_its_three_assignments() -> None:
    assert {"a1_math", "a2_cem_qlearning", "a3_policy_gradient"} <= set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_committed_template_matches_the_solution(name: str) -> None:
    assignment = COURSE.load(name)
    ok, diff = template_is_current(assignment.solution_notebook, assignment.template_notebook)
    assert ok, f"{name}: regenerate the template from the solution notebook:\n{diff}"


@pytest.mark.parametrize("name", NAMES)
def test_every_declared_check_has_a_function(name: str) -> None:
    assignment = COURSE.load(name)
    checks = load_checks(assignment)
    assert set(checks.functions) == {c.name for c in assignment.checks}
    assert assignment.max_score > 0


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_assignment_validates_at_full_budget(name: str, needs_a_quiet_machine: None) -> None:
    """`rlgrade validate NAME`: solution full marks, template 0 without grader errors, identical regrades."""
    report = validate_assignment(COURSE.load(name))
    assert report.ok, [(i.name, i.details) for i in report.items if not i.ok]
