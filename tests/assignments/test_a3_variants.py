"""Assignment 3: the known-wrong variants of the issue fail the checks that should catch them.

Each variant (``reference_solutions/a3_policy_gradient/variants.py``) is the solution notebook with a
few answer cells replaced, executed in-process behind ``grader.boundary.local.LocalStudent`` and graded by
the real check functions through ``grader.engine.check_run.run_check``. A variant must fail every check in its
``fails`` set and pass every other unit check: each check catches its mistake, and only its mistake.
The learning checks are slow; the variants that stop the policy from learning must fail them (the
others still learn CartPole in a student's own check; graded, the gradient audit stops those whose loss is
not the declared one: see ``docs/calibration/a3_policy_gradient.md``).
"""

from __future__ import annotations

import functools
import importlib.util
import sys
import time
from pathlib import Path
from types import ModuleType

import pytest
import torch

from grader.boundary.local import LocalStudent
from grader.checks.context import CheckContext
from grader.core.results import CheckResult
from grader.core.seeding import SeedPlan
from grader.course.config import load_assignment
from grader.engine.check_modules import load_checks
from grader.engine.check_run import run_check

ROOT = Path(__file__).resolve().parents[2]
PUBLIC = ROOT / "assignments" / "a3_policy_gradient"
PRIVATE = ROOT / "reference_solutions" / "a3_policy_gradient"
LEARNING = ("q6_reinforce_learns", "q9_baseline_learns")

torch.set_num_threads(1)


def _load(name: str, path: Path) -> ModuleType:
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


ASSIGNMENT = load_assignment(PUBLIC, PRIVATE)
CHECKS = load_checks(ASSIGNMENT)
VARIANTS = _load("a3_policy_gradient_variants", PRIVATE / "variants.py")
UNIT = [c.name for c in ASSIGNMENT.checks if c.name not in LEARNING]
NAMED_IN_THE_ISSUE = ("sign_flip", "no_discount", "entropy_wrong_sign", "baseline_leak", "wrong_axis")


@functools.cache
def student(variant: str) -> LocalStudent:
    return VARIANTS.local_student(VARIANTS.fill(VARIANTS.VARIANTS[variant].answers))


def grade(variant: str, name: str, student_id: str = "variant-test", *, graded: bool = True) -> CheckResult:
    """One check as the course grades it (``graded``: the reference at hand, so gradients are audited) or as a
    student's own check runs it (no reference)."""
    spec = ASSIGNMENT.check(name)
    ctx = CheckContext.of(ASSIGNMENT, spec, student(variant), SeedPlan(ASSIGNMENT.seed, ASSIGNMENT.name,
                          student_id).check(name), reference=CHECKS.reference if graded else None,
                          deadline=time.monotonic() + (spec.timeout_s or ASSIGNMENT.limits.check_timeout_s))
    return run_check(spec, CHECKS.functions[name], ctx)


def test_the_issue_s_variants_are_all_here() -> None:
    assert set(NAMED_IN_THE_ISSUE) <= set(VARIANTS.VARIANTS)
    for variant in VARIANTS.VARIANTS.values():
        assert variant.fails <= {c.name for c in ASSIGNMENT.checks}
        assert any(name not in LEARNING for name in variant.fails), "every variant is caught by a unit check"


@pytest.mark.parametrize("variant", sorted(VARIANTS.VARIANTS))
def test_variant_fails_exactly_its_unit_checks(variant: str) -> None:
    results = {name: grade(variant, name) for name in UNIT}
    assert [n for n, r in results.items() if r.status == "error"] == []
    failed = {n for n, r in results.items() if r.score < r.max_score}
    expected = {n for n in VARIANTS.VARIANTS[variant].fails if n not in LEARNING}
    assert failed == expected, {n: results[n].output[:200] for n in failed ^ expected}


@pytest.mark.parametrize(("variant", "check", "words"), [
    ("sign_flip", "q5_loss_value", "sign is flipped"),
    ("no_discount", "q3_course_example", "gamma was not applied"),
    ("no_discount", "q5_loss_value", "gamma was not applied"),
    ("entropy_wrong_sign", "q5_entropy_term", "entropy bonus has the wrong sign"),
    ("baseline_leak", "q8_no_leak", "baseline leaks gradient"),
    ("wrong_axis", "q5_loss_value", "axis of length 1"),
])
def test_variant_is_named_in_the_feedback(variant: str, check: str, words: str) -> None:
    result = grade(variant, check)
    assert result.score == 0 and words in result.output, result.output


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["sign_flip", "wrong_axis"])
@pytest.mark.parametrize("check", LEARNING)
def test_variant_that_cannot_learn_fails_the_learning_checks(variant: str, check: str) -> None:
    # Graded: the gradient audit against the reference's loss stops the training at once.
    result = grade(variant, check)
    assert result.score == 0 and "did not follow the declared rule" in result.output, result.output
    assert f"gradient of your {ASSIGNMENT.check(check).training.loss}" in result.output
    # In a student's own check (no reference, no gradient audit) the training runs and does not learn.
    result = grade(variant, check, graded=False)
    assert result.score == 0, result.output
    attempts = result.details["attempts"]
    assert len(attempts) == 2, "a run short of full marks is retried once, and both attempts are recorded"
    assert all(a["training"]["target_reached_at"] is None and a["evaluation"]["mean_return"] < 50 for a in attempts)
    assert len(result.artifacts) == 2 and "best of 2 attempts" in result.output
