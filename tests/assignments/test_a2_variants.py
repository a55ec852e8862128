"""Assignment 2 (a2_cem_qlearning): each known-wrong variant fails the checks it should and passes the others.

The variants live in ``reference_solutions/a2_cem_qlearning/variants.py`` (the calibration script uses the
same ones): the reference with one definition swapped. Every check runs as the grader runs it
(``grader.engine.check_run.run_check``, the real check functions, the seeds the grader derives for a student),
in-process through ``grader.boundary.local.LocalStudent``.

A check can only change when it uses a swapped name. The reference run records which notebook names
every check looks up; ``test_usage_table_is_complete`` proves that ``variants.CHECKS_USING`` lists them
all, so the checks a variant does not touch give exactly the reference's result (full marks) and need no
rerun. The checks it does touch are all run: the unit checks always, the performance checks (which train
agents) under the ``slow`` marker.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

from grader.boundary.local import LocalStudent

ROOT = Path(__file__).resolve().parents[2]
PRIVATE = ROOT / "reference_solutions" / "a2_cem_qlearning"


def _load(name: str, path: Path) -> Any:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


V = _load("a2_variants", PRIVATE / "variants.py")
COURSE = V.Course.load()
PERFORMANCE = set(COURSE.protocols)
STUDENT = "variant-tests"


class RecordingStudent(LocalStudent):
    """A LocalStudent that records every notebook name a check looks up (directly or passed by reference)."""

    def __init__(self, namespace: dict[str, Any], used: set[str]) -> None:
        super().__init__(namespace)
        self.used = used

    def _resolve(self, target: str) -> Any:
        if not target.startswith(("harness:", "@")):
            self.used.add(target.split(".")[0])
        return super()._resolve(target)


@pytest.fixture(scope="module", autouse=True)
def one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def unit_reference() -> dict[str, tuple[Any, set[str]]]:
    """Every unit check on the reference, with the names it used."""
    out = {}
    for spec in COURSE.assignment.checks:
        if spec.name in PERFORMANCE:
            continue
        used: set[str] = set()
        namespace = V.namespace()
        out[spec.name] = (COURSE.run(spec.name, namespace, STUDENT, proxy=RecordingStudent(namespace, used)), used)
    return out


def _unit_cases() -> list[tuple[str, str]]:
    return [(v.name, c) for v in V.VARIANTS.values() for c in V.checks_using(COURSE, v) if c not in PERFORMANCE]


def _performance_cases() -> list[tuple[str, str]]:
    """Performance checks a variant touches, except those whose verdict depends on the seed (``unsure``)."""
    return [(v.name, c) for v in V.VARIANTS.values() for c in V.checks_using(COURSE, v)
            if c in PERFORMANCE and c not in v.unsure]


def _usage(result: Any, used: set[str]) -> set[str]:
    return {name for name in used if name in V.CHECKS_USING}


def test_reference_passes_every_unit_check(unit_reference: dict[str, tuple[Any, set[str]]]) -> None:
    for name, (result, _) in unit_reference.items():
        assert result.status == "passed", f"{name}: {result.output}"


def test_usage_table_is_complete(unit_reference: dict[str, tuple[Any, set[str]]]) -> None:
    """Each check uses exactly the swappable names ``CHECKS_USING`` says (unit checks here; the
    performance checks in the slow test below)."""
    for name, (result, used) in unit_reference.items():
        listed = {swapped for swapped, checks in V.CHECKS_USING.items() if name in checks}
        assert _usage(result, used) == listed, name


@pytest.mark.slow
def test_usage_table_is_complete_for_performance_checks() -> None:
    for name in sorted(PERFORMANCE):
        used: set[str] = set()
        namespace = V.namespace()
        result = COURSE.run(name, namespace, STUDENT, proxy=RecordingStudent(namespace, used))
        assert result.status == "passed", f"{name}: {result.output}"
        listed = {swapped for swapped, checks in V.CHECKS_USING.items() if name in checks}
        assert _usage(result, used) == listed, name


def test_every_variant_fails_something_or_is_a_right_alternative() -> None:
    for variant in V.VARIANTS.values():
        touched = set(V.checks_using(COURSE, variant))
        assert variant.fails <= touched and variant.unsure <= touched - variant.fails, variant.name
        assert variant.fails or variant.name.startswith("alt_"), variant.name


def test_every_check_is_failed_by_some_variant() -> None:
    failed = set().union(*(v.fails for v in V.VARIANTS.values()))
    assert failed == {c.name for c in COURSE.assignment.checks}


@pytest.mark.parametrize(("variant", "check"), _unit_cases())
def test_unit_check_on_variant(variant: str, check: str) -> None:
    v = V.VARIANTS[variant]
    result = COURSE.run(check, V.namespace(v), STUDENT)
    assert result.status in ("passed", "failed"), result.output
    if check in v.fails:
        assert result.score < result.max_score, f"{variant} should fail {check}"
        assert result.output
    else:
        assert result.score == result.max_score, f"{variant} should pass {check}: {result.output}"


@pytest.mark.slow
@pytest.mark.parametrize(("variant", "check"), _performance_cases())
def test_performance_check_on_variant(variant: str, check: str) -> None:
    v = V.VARIANTS[variant]
    result = COURSE.run(check, V.namespace(v), STUDENT)
    assert result.internal_error is None, result.internal_error
    if check in v.fails:
        assert result.score < result.max_score, f"{variant} should not get full marks on {check}"
        assert result.status in ("failed", "timeout"), result.output
    else:
        assert result.score == result.max_score, f"{variant} should pass {check}: {result.output}"
