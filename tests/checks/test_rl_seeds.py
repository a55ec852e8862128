"""Evaluation seeds are private (issue 23, B2): derived from the course's secret, never sent to the student side.

A protocol's attempt seed is computable by a student (the bundle's assignment.toml has the base seed); the
evaluation episodes must not be. These tests run a real protocol in process behind a recording student side
and look at everything the grader sent it.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
from test_rl import FROZEN, Q_AGENT, grade, namespace, td

from grader.boundary.local import LocalStudent
from grader.checks.context import CheckContext
from grader.checks.rl import declared_check
from grader.core.seeding import derive_seed, private_seed
from grader.course.config import CheckSpec
from grader.engine.check_run import run_check

SECRET = "course-secret-for-tests"


class Recording(LocalStudent):
    """The in-process student side, remembering every integer it was sent (the seeds it could learn)."""

    separate_process = True  # the protocols then play ahead, as through a sandbox

    def __init__(self, ns: dict[str, Any]) -> None:
        super().__init__(ns)
        self.sent: set[int] = set()
        self.seeded: list[int] = []

    def _remember(self, value: Any) -> None:
        if isinstance(value, (bool, np.bool_)):
            return
        if isinstance(value, (int, np.integer)):
            self.sent.add(int(value))
        elif isinstance(value, np.ndarray) and value.dtype.kind in "iu":
            self.sent.update(int(v) for v in value.reshape(-1)[:100_000])
        elif isinstance(value, dict):
            for v in value.values():
                self._remember(v)
        elif isinstance(value, (list, tuple)):
            for v in value:
                self._remember(v)

    def call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        self._remember(args)
        self._remember(kwargs)
        return super().call(name, *args, **kwargs)

    def seed(self, seed: int) -> None:
        self.seeded.append(int(seed))
        super().seed(seed)


def _graded(secret: str | None, student: LocalStudent, seed: int = 7) -> Any:
    protocol = td()
    spec = CheckSpec("training", "q", 10.0, "visible", "training", kind="performance", training=protocol)
    ctx = CheckContext(spec=spec, student=student, seed=seed, assignment="x", deadline=time.monotonic() + 120,
                       evaluation_secret=secret)
    return run_check(spec, declared_check(protocol), ctx)


def test_evaluation_episodes_come_from_the_secret_and_never_reach_the_student_side() -> None:
    student = Recording(namespace(Q_AGENT))
    result = _graded(SECRET, student)
    attempts = result.details["attempts"]
    assert result.status == "passed" and attempts
    for attempt in attempts:
        attempt_seed = attempt["seed"]
        evaluation = private_seed(SECRET, "x", "training", attempt_seed, "evaluation")
        public = derive_seed(attempt_seed, "evaluation")
        assert evaluation != public
        # Neither the attempt seed, nor the evaluation seed, nor any evaluation episode's seed was sent.
        episodes = {derive_seed(evaluation, "episode", i) for i in range(td().eval_episodes)}
        assert attempt_seed not in student.sent and evaluation not in student.sent
        assert not episodes & student.sent
        # The student side's generators are seeded with a seed derived from the attempt's, not with it.
        assert attempt_seed not in student.seeded
        assert derive_seed(attempt_seed, "student-rng") in student.seeded
    # The check's output names attempts, not seeds.
    assert str(attempts[0]["seed"]) not in result.output and "Attempt 1" in result.output


def test_the_same_secret_regrades_bit_for_bit_and_another_secret_evaluates_other_episodes() -> None:
    slippery = dataclasses.replace(td(), env_kwargs={"is_slippery": True}, n_episodes=600, eval_episodes=200,
                                   thresholds=(0.1,), max_env_steps=200_000)
    runs = {}
    for name, secret in (("a", SECRET), ("again", SECRET), ("other", "another-course-secret")):
        spec = CheckSpec("training", "q", 10.0, "visible", "training", kind="performance", training=slippery)
        ctx = CheckContext(spec=spec, student=LocalStudent(namespace(Q_AGENT)), seed=3, assignment="x",
                           deadline=time.monotonic() + 120, evaluation_secret=secret)
        result = run_check(spec, declared_check(slippery), ctx)
        runs[name] = (result.score, result.output, result.details)
    assert runs["a"] == runs["again"]
    first = runs["a"][2]["attempts"][0]
    other = runs["other"][2]["attempts"][0]
    # The training is the same (its seeds are the attempt's); only the evaluation episodes differ.
    assert first["training"] == other["training"]
    assert first["evaluation"]["returns"] != other["evaluation"]["returns"]


def test_without_a_secret_a_students_own_run_evaluates_on_the_public_derivation() -> None:
    result = grade(td(), namespace(Q_AGENT))
    assert result.status == "passed"
    assert FROZEN["env"] == "FrozenLake-v1"  # the same protocol the tests above use
