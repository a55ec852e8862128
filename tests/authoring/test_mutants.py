"""Mutation testing of an assignment's checks: wrong reference code must fail them."""

from __future__ import annotations

import ast
import textwrap
from pathlib import Path

import pytest

from grader.authoring.mutants import _mutated, _sites, generate_mutations, mutation_report
from grader.core.errors import UsageError
from grader.course.config import Course

REPO = Path(__file__).resolve().parents[2]


# --------------------------------------------------------------------- the mutation operators


def described(source: str) -> list[str]:
    return [f"{m.operator}: {m.before} -> {m.after}" for m in generate_mutations(textwrap.dedent(source))]


def test_each_operator():
    got = described('''
        import numpy as np
        LIMIT = 3                        # module level: runs at import, never mutated

        def f(x: float = 2.0) -> float:  # annotations and top-level defaults are not mutated
            """Docstring 1."""
            if x >= 0 and not x == 5:
                return np.max(x) + x.sum()
            return min(x, -x * 2)
    ''')
    assert got == [
        "boolean: x >= 0 and (not x == 5) -> x >= 0 or not x == 5",
        "compare: x >= 0 -> x > 0",
        "constant: x >= 0 -> x >= 1",
        "unary: not x == 5 -> x == 5",
        "compare: x == 5 -> x != 5",
        "constant: x == 5 -> x == 6",
        "drop-term: np.max(x) + x.sum() -> np.max(x)",
        "drop-term: np.max(x) + x.sum() -> x.sum()",
        "arith: np.max(x) + x.sum() -> np.max(x) - x.sum()",
        "call: np.max(x) -> np.min(x)",
        "call: x.sum() -> x.mean()",
        "call: min(x, -x * 2) -> max(x, -x * 2)",
        "arith: -x * 2 -> -x / 2",
        "unary: -x -> x",
        "constant: -x * 2 -> -x * 3",
    ]


def test_defaults_of_nested_functions_are_mutated_as_part_of_the_outer_function():
    source = "def outer(x):\n    def inner(y, k=3):\n        return y\n    return inner(x)\n"
    tree = ast.parse(source)
    (site,) = _sites(tree)
    assert (site.mutation.function, site.mutation.before, site.mutation.after) == ("outer", "3", "4")
    assert "def inner(y, k=4):" in ast.unparse(_mutated(tree, site))


def test_functions_take_turns_and_methods_are_named():
    mutations = generate_mutations(textwrap.dedent('''
        def a(x):
            return x + 1

        class Agent:
            def act(self, q):
                return q.argmax()
    '''))
    assert [(m.function, m.unit, m.line) for m in mutations][:2] == [("a", "a", 3), ("Agent.act", "Agent", 7)]
    assert mutations[1].describe() == "Agent.act, line 7: `q.argmax()` -> `q.argmin()`"
    assert [m.index for m in mutations] == list(range(len(mutations)))


# --------------------------------------------------------------------- a1_math


OBVIOUSLY_WRONG = [
    "discounted_return, line 64: `np.sum(r * gamma ** np.arange(r.size))` -> `np.mean(r * gamma ** np.arange(r.size))`",
    "returns_to_go, line 73: `r[t] + gamma * g` -> `r[t]`",
    "infinite_constant_return, line 80: `0.0 <= gamma < 1.0` -> `0.0 <= gamma <= 1.0`",
    "value_iteration, line 114: `q_values(P, R, V, gamma).max(axis=1)` -> `q_values(P, R, V, gamma).min(axis=1)`",
    "gaussian_cem_update, line 138: `x.mean(axis=0)` -> `x.sum(axis=0)`",
]


@pytest.fixture(scope="module")
def a1_report():
    assignment = Course(REPO).load("a1_math")
    functions = ["discounted_return", "returns_to_go", "infinite_constant_return", "value_iteration",
                 "gaussian_cem_update", "robot_mdp"]
    return mutation_report(assignment, max_mutants=None, time_budget_s=240, functions=functions)


def test_obviously_wrong_mutants_are_killed(a1_report):
    by_description = {r.mutation.describe(): r for r in a1_report.results}
    for description in OBVIOUSLY_WRONG:
        result = by_description[description]
        assert result.status == "killed", result
        assert result.killed_by


def test_every_mutant_of_the_first_questions_is_caught(a1_report):
    scores = {q.question: q for q in a1_report.per_question()}
    for question in ("q1_discounted_return", "q2_returns_to_go", "q3_infinite_return"):
        assert scores[question].mutants > 0 and scores[question].score == 1.0, scores[question]
    assert a1_report.score is not None and a1_report.score > 0.9


def test_what_the_checks_cannot_reach_is_reported(a1_report):
    # Checks of notebook variables (G0_value, markov_states...) cannot judge the reference module.
    assert "q4_format" in a1_report.baseline_failures and "q1_value_correct" in a1_report.baseline_failures
    assert "q1_function_simple" not in a1_report.baseline_failures
    # robot_mdp only feeds the checks' own data (through the original reference): no check runs the mutant's.
    assert a1_report.uncovered["robot_mdp"] > 10
    text = "\n".join(a1_report.describe())
    assert "robot_mdp" in text and "mutation score" in text and "q1_discounted_return: 100%" in text


def test_a_capped_run_samples_several_functions_and_is_deterministic():
    assignment = Course(REPO).load("a1_math")
    first = mutation_report(assignment, max_mutants=8, time_budget_s=120)
    second = mutation_report(assignment, max_mutants=8, time_budget_s=120)
    assert len(first.graded) == 8 and first.stopped == "max_mutants=8"
    assert len({r.mutation.unit for r in first.graded}) >= 6
    assert [(r.mutation, r.status, r.killed_by) for r in first.results] == \
        [(r.mutation, r.status, r.killed_by) for r in second.results]


# --------------------------------------------------------------------- small assignments


TOML = """
title = "Mutants"
seed = 1
[limits]
check_timeout_s = 30
[[questions]]
id = "q1"
title = "One"
{checks}
"""


def tiny(tmp_path: Path, reference: str, checks: dict[str, str]) -> Course:
    public, private = tmp_path / "assignments" / "m", tmp_path / "reference_solutions" / "m"
    public.mkdir(parents=True)
    private.mkdir(parents=True)
    specs = "\n".join(f'[[checks]]\nname = "{n}"\nquestion = "q1"\npoints = 1\nfunction = "check_{n}"\n'
                      for n in checks)
    (public / "assignment.toml").write_text(TOML.format(checks=specs))
    (public / "checks.py").write_text("import time\n\n" + "\n\n".join(
        f"def check_{n}(ctx):\n{textwrap.indent(textwrap.dedent(body), '    ')}" for n, body in checks.items()))
    (private / "reference.py").write_text(textwrap.dedent(reference))
    return Course(tmp_path)


def test_a_weak_check_lets_readable_survivors_through(tmp_path):
    course = tiny(tmp_path, """
        def is_positive(x):
            return x > 0
    """, {"signs": """
        if ctx.student.call("is_positive", 5) is not True or ctx.student.call("is_positive", -5) is not False:
            raise ValueError("wrong")
    """})
    report = mutation_report(course.load("m"), time_budget_s=60)
    survivors = [r.mutation.describe() for r in report.survivors]
    assert survivors == ["is_positive, line 3: `x > 0` -> `x >= 0`", "is_positive, line 3: `x > 0` -> `x > 1`"]
    assert [(q.mutants, q.score) for q in report.per_question()] == [(2, 0.0)]


def test_endless_loops_time_out_and_slow_checks_are_left_out(tmp_path):
    course = tiny(tmp_path, """
        def count_up(n):
            i = 0
            while i < n:
                i += 1
            return i
    """, {"five": """
        assert ctx.student.call("count_up", 5) == 5
    """, "slow": """
        time.sleep(3)
    """})
    report = mutation_report(course.load("m"), time_budget_s=60, max_check_seconds=0.5, mutant_timeout_s=0.5)
    assert set(report.skipped_checks) == {"slow"}
    statuses = {r.mutation.describe(): r.status for r in report.results}
    assert statuses["count_up, line 5: `i += 1` -> `i -= 1`"] == "timeout"
    assert statuses["count_up, line 4: `i < n` -> `i <= n`"] == "killed"
    # Starting from 1 still counts up to 5: the check cannot tell (count_up(0) would).
    assert [r.mutation.describe() for r in report.survivors] == ["count_up, line 3: `0` -> `1`"]
    assert report.score == 3 / 4


def test_budget_and_missing_reference(tmp_path):
    course = tiny(tmp_path, "def f(x):\n    return x + 1\n", {"f": 'assert ctx.student.call("f", 1) == 2'})
    report = mutation_report(course.load("m"), time_budget_s=0)
    assert report.results == [] and "time budget" in report.stopped and report.generated == 4
    (tmp_path / "reference_solutions" / "m" / "reference.py").unlink()
    with pytest.raises(UsageError, match=r"no reference\.py"):
        mutation_report(course.load("m"), time_budget_s=10)


# --------------------------------------------------------------------- an RL assignment: the notebook's answers


@pytest.fixture(scope="module")
def lake(tmp_path_factory):
    from grader.authoring.scaffold import new_assignment

    root = tmp_path_factory.mktemp("lake") / "course"
    new_assignment(root, "m_lake", "tabular-rl")
    return Course(root).load("m_lake")


@pytest.fixture(scope="module")
def lake_report(lake):
    return mutation_report(lake, sources=("notebook",), time_budget_s=120)


def by_description(report) -> dict[str, object]:
    return {r.mutation.describe(): r for r in report.results}


def test_the_notebook_s_answer_regions_are_mutated_and_nothing_else(lake_report):
    assert lake_report.sources == ["solution notebook"] and lake_report.results
    assert {r.mutation.where for r in lake_report.results} == {"notebook cell [2]"}
    # get_value and get_best_action open with a given `if not possible_actions: return ...`; get_action's
    # check of it is part of the answer.
    guards = [r.mutation.function for r in lake_report.results if r.mutation.before == "not possible_actions"]
    assert guards == ["QLearningAgent.get_action"]
    assert {r.mutation.function for r in lake_report.results} == {
        "QLearningAgent.get_value", "QLearningAgent.update", "QLearningAgent.get_best_action",
        "QLearningAgent.get_action"}


def test_a_mutant_only_the_training_check_catches_is_reported_as_such(lake_report):
    results = by_description(lake_report)
    only_training = results["QLearningAgent.get_action (notebook cell [2]), line 58: `not possible_actions` -> "
                            "`possible_actions`"]
    assert only_training.status == "killed" and only_training.by_training
    assert only_training.killed_by == ("q2_frozenlake",) and "q1_update_stream" not in only_training.checks_run
    assert lake_report.training_only == [only_training]
    # The unit checks catch what they can see, without a training run.
    argmin = results["QLearningAgent.get_best_action (notebook cell [2]), line 47: `max(q)` -> `min(q)`"]
    assert argmin.status == "killed" and not argmin.by_training and "q2_frozenlake" not in argmin.checks_run
    # What survives the unit checks *and* training: a change that makes no difference.
    assert [r.mutation.describe() for r in lake_report.survivors] == [
        "QLearningAgent.get_action (notebook cell [2]), line 60: `random.random() < self.epsilon` -> "
        "`random.random() <= self.epsilon`"]
    assert lake_report.survivors[0].checks_run == ("q2_frozenlake",)
    text = "\n".join(lake_report.describe())
    assert "Caught only by a training check" in text and "[killed by q2_frozenlake]" in text
    assert "training check q2_frozenlake (on the solution notebook): run on 2 mutant(s)" in text


def test_training_checks_beyond_the_budget_leave_mutants_unjudged_not_uncovered(lake):
    # One millisecond per check run: no training run fits (the unit checks do not run get_action anyway).
    report = mutation_report(lake, sources=("notebook",), functions=["get_action"], max_check_seconds=0.001,
                             time_budget_s=60)
    assert {r.mutation.function for r in report.results} == {"QLearningAgent.get_action"}  # a method's name
    assert {r.status for r in report.results} == {"unjudged"}
    assert report.unjudged == report.results and all(r.unjudged == ("q2_frozenlake",) for r in report.results)
    assert "takes more than 0.001 s" in report.skipped_checks["q2_frozenlake (on the solution notebook)"]
    no_training = mutation_report(lake, sources=("notebook",), functions=["get_action"], training=False)
    assert {r.status for r in no_training.results} == {"no-coverage"}
    assert "--no-training" in no_training.skipped_checks["q2_frozenlake"]
