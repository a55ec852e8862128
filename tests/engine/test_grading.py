"""The grading engine end to end, with the real sandbox, on the small ``demo`` assignment.

``demo`` has three checks: ``add_small`` (visible, 1 point), ``add_random``
(hidden, 2 points, the student's ``add`` against the reference on seeded
inputs) and ``answer`` (visible, 1 point, ``ANSWER == 42``). One grading takes
a fraction of a second, so graders are shared per module and each throwaway
course (a check with a bug, short time budgets) gets its own.
"""

from __future__ import annotations

import hashlib
import json
import platform
from collections.abc import Iterator
from pathlib import Path

import nbformat
import numpy as np
import pytest
from conftest import SOLUTION_CELLS, build_course, make_notebook

from grader.checks.numeric import describe
from grader.core.results import SubmissionResult
from grader.course.config import Assignment, Course
from grader.course.notebook import MAX_NOTEBOOK_BYTES, file_sha256
from grader.engine.grading import AssignmentGrader, grade_submission

pytestmark = pytest.mark.slow

SECRET_MARKER = "hidden-material-7f3a"  # in the course's reference.py
RIGHT_ADD = "def add(a, b):\n    return a + b"
WRONG_ADD = "def add(a, b):\n    return a - b"
ANSWER = "ANSWER = 42"
POINTS = {"add_small": 1.0, "add_random": 2.0, "answer": 1.0}


def solution_cells() -> list[tuple[str, str]]:
    return [(k, s.replace("\\n", "\n")) for k, s in SOLUTION_CELLS]


def course_with(root: Path, *, public: str | None = None, hidden: str | None = None, **limits: float) -> Assignment:
    """A throwaway copy of the demo course with other check functions or budgets."""
    build_course(root, **limits)  # type: ignore[arg-type]
    if public is not None:
        (root / "assignments" / "demo" / "checks.py").write_text(public)
    if hidden is not None:
        (root / "reference_solutions" / "demo" / "hidden_checks.py").write_text(hidden)
    return Course(root).load("demo")


@pytest.fixture(scope="module")
def course(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_course(tmp_path_factory.mktemp("grading") / "course")


@pytest.fixture(scope="module")
def assignment(course: Path) -> Assignment:
    return Course(course).load("demo")


@pytest.fixture(scope="module")
def grader(assignment: Assignment) -> Iterator[AssignmentGrader]:
    with AssignmentGrader(assignment) as g:
        yield g


@pytest.fixture(scope="module")
def subs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("submissions")


def grade(grader: AssignmentGrader, folder: Path, name: str, cells: list, student: str | None = None
          ) -> SubmissionResult:
    path = folder / f"{name}.ipynb"
    make_notebook(cells, path)
    return grader.grade_file(path, student)


def by_name(result: SubmissionResult) -> dict[str, object]:
    return {t.name: t for t in result.tests}


def statuses(result: SubmissionResult) -> dict[str, str]:
    return {t.name: t.status for t in result.tests}


@pytest.fixture(scope="module")
def solution(grader: AssignmentGrader, assignment: Assignment) -> SubmissionResult:
    assert assignment.solution_notebook is not None
    return grader.grade_file(assignment.solution_notebook, "alice")


# --------------------------------------------------------------------- scores


def test_solution_gets_full_marks(solution: SubmissionResult) -> None:
    assert solution.status == "graded", solution.error
    assert (solution.score, solution.max_score) == (4.0, 4.0)
    assert statuses(solution) == {"add_small": "passed", "add_random": "passed", "answer": "passed"}
    assert all(c.status == "ok" for c in solution.cells)
    assert solution.error is None


def test_template_gets_zero_and_every_check_fails(grader: AssignmentGrader, assignment: Assignment) -> None:
    result = grader.grade_file(assignment.template_notebook)
    assert result.status == "graded"
    assert (result.score, result.max_score) == (0.0, 4.0)
    # "failed", not "error": an unfinished template is the student's business, not a grader problem.
    assert statuses(result) == {"add_small": "failed", "add_random": "failed", "answer": "failed"}
    tests = by_name(result)
    assert "not implemented yet" in tests["add_small"].output  # type: ignore[attr-defined]
    assert "`ANSWER` is not defined" in tests["answer"].output  # type: ignore[attr-defined]
    assert all(t.internal_error is None for t in result.tests)


@pytest.mark.parametrize("cells,expected,score", [
    ([RIGHT_ADD, "ANSWER = 41"], {"add_small": "passed", "add_random": "passed", "answer": "failed"}, 3.0),
    ([WRONG_ADD, ANSWER], {"add_small": "failed", "add_random": "failed", "answer": "passed"}, 1.0),
    (["def add(a, b):\n    return 3", ANSWER], {"add_small": "passed", "add_random": "failed", "answer": "passed"},
     2.0),
], ids=["add right", "answer right", "add right only on (1, 2)"])
def test_partly_right_notebooks(grader: AssignmentGrader, subs: Path, cells: list, expected: dict, score: float
                                ) -> None:
    result = grade(grader, subs, "partial", cells)
    assert result.status == "graded"
    assert statuses(result) == expected
    assert result.score == score
    assert [t.score for t in result.tests] == [POINTS[t.name] if t.status == "passed" else 0.0 for t in result.tests]


# --------------------------------------------------------------------- the result contract


def test_result_has_every_contract_key(solution: SubmissionResult, assignment: Assignment) -> None:
    data = solution.to_json()
    json.dumps(data, allow_nan=False)  # plain JSON
    for key in ("assignment", "student", "submission", "status", "score", "max_score", "tests", "seeds",
                "environment", "duration_s"):
        assert key in data, key
    assert data["assignment"] == "demo" and data["student"] == "alice" and data["status"] == "graded"
    assert data["submission"]["path"] == str(assignment.solution_notebook)
    assert data["submission"]["sha256"] == hashlib.sha256(assignment.solution_notebook.read_bytes()).hexdigest()
    assert data["score"] == sum(t["score"] for t in data["tests"]) == 4.0
    assert data["max_score"] == sum(t["max_score"] for t in data["tests"]) == 4.0
    assert [t["name"] for t in data["tests"]] == ["add_small", "add_random", "answer"]
    for t in data["tests"]:
        for key in ("name", "score", "max_score", "status", "output", "visibility"):
            assert key in t, key
        assert t["visibility"] == assignment.check(t["name"]).visibility
        assert t["max_score"] == POINTS[t["name"]]
    env = data["environment"]
    assert set(env) >= {"python", "numpy", "gymnasium", "torch", "rlgrade"}
    assert env["python"] == platform.python_version() and env["numpy"] == np.__version__
    assert data["seeds"]["base"] == 42
    assert {"PYTHONHASHSEED", "notebook", "add_small", "add_random", "answer"} <= set(data["seeds"])
    assert all(type(v) is int for v in data["seeds"].values())
    assert [t["seed"] for t in data["tests"]] == [data["seeds"][n] for n in ("add_small", "add_random", "answer")]
    assert 0 < data["duration_s"] < 60
    assert "executed_notebook" not in data and "raw_output" not in data


def test_result_json_round_trips(solution: SubmissionResult) -> None:
    again = SubmissionResult.from_json(json.loads(json.dumps(solution.to_json())))
    assert again.comparable() == solution.comparable()


def test_results_with_keys_added_later_can_be_read(solution: SubmissionResult) -> None:
    data = json.loads(json.dumps(solution.to_json()))
    data["tests"][0]["rubric"] = "added by a later version"
    data["cells"][0]["memory_mb"] = 12.5
    data["late_days"] = 0
    assert SubmissionResult.from_json(data).score == 4.0


def test_executed_notebook_holds_this_runs_outputs(grader: AssignmentGrader, subs: Path) -> None:
    result = grade(grader, subs, "prints", ["print('hello from the grader run')", RIGHT_ADD, ANSWER])
    assert result.executed_notebook is not None
    nb = nbformat.from_dict(result.executed_notebook)
    nbformat.validate(nb)
    assert "hello from the grader run" in json.dumps(nb.cells[0].outputs)


def test_the_first_cell_finds_a_fresh_shell_after_the_zygotes_warm_up(grader: AssignmentGrader, subs: Path) -> None:
    """The zygote runs a silent cell before forking (grader.inside.shell.warm_up): no trace of it reaches
    a submission."""
    probe = ("import sys\n"
             "print(len(In), [k for k in globals() if k.startswith('_') and k[1:].isdigit()], repr(_),"
             " 'numpy.random' in sys.modules)\n"
             "6 * 7")
    result = grade(grader, subs, "fresh_shell", [probe, RIGHT_ADD, ANSWER])
    nb = nbformat.from_dict(result.executed_notebook)
    outputs = nb.cells[0].outputs
    assert [o.get("text") for o in outputs if o.output_type == "stream"] == ["2 [] '' True\n"]
    assert [(o.execution_count, o.data["text/plain"]) for o in outputs if o.output_type == "execute_result"] == \
           [(1, "42")]
    assert nb.cells[0].execution_count == 1


def test_a_failing_cell_is_formatted_once_for_the_student_not_again_for_ipythons_history(
        grader: AssignmentGrader, subs: Path) -> None:
    """IPython would format every exception a second time, verbosely, for a history that is disabled (half
    a sandbox's CPU time on notebooks whose test cells fail): the student's traceback is the only one made."""
    count = ("ip = get_ipython()\ncalls = []\nreal = ip.InteractiveTB.structured_traceback\n"
             "ip.InteractiveTB.structured_traceback = lambda *a, **k: calls.append(1) or real(*a, **k)")
    fail = "def inner(x):\n    assert x > 1, 'x is too small'\n\ninner(0)"
    report = "print(len(calls), ip.history_manager.exceptions)"
    result = grade(grader, subs, "formatted_once", [count, fail, report, RIGHT_ADD, ANSWER])
    nb = nbformat.from_dict(result.executed_notebook)
    (error,) = [o for o in nb.cells[1].outputs if o.output_type == "error"]
    assert (error.ename, error.evalue) == ("AssertionError", "x is too small")
    assert any("inner(0)" in line for line in error.traceback)
    assert any("assert x > 1" in line for line in error.traceback)
    (printed,) = [o.text for o in nb.cells[2].outputs if o.output_type == "stream"]
    assert printed == "0 {2: {'ename': 'AssertionError', 'evalue': 'x is too small', 'traceback': []}}\n"


@pytest.mark.parametrize("which", ["solution", "half right"])
def test_grading_twice_gives_comparable_equal_results(grader: AssignmentGrader, assignment: Assignment, subs: Path,
                                                      which: str) -> None:
    if which == "solution":
        path = assignment.solution_notebook
    else:
        path = subs / "half.ipynb"
        make_notebook([RIGHT_ADD, "ANSWER = 41"], path)
    first, second = grader.grade_file(path, "carol"), grader.grade_file(path, "carol")
    assert first.comparable() == second.comparable()
    assert first.graded_at and second.graded_at


def test_seeds_differ_between_students(grader: AssignmentGrader, assignment: Assignment,
                                       solution: SubmissionResult) -> None:
    bob = grader.grade_file(assignment.solution_notebook, "bob")
    alice = solution.seeds
    assert bob.seeds["base"] == alice["base"]
    assert bob.seeds["PYTHONHASHSEED"] == alice["PYTHONHASHSEED"]
    for key in ("notebook", "add_small", "add_random", "answer"):
        assert bob.seeds[key] != alice[key], key
    assert bob.score == solution.score == 4.0


def test_student_id_from_a_file_name_with_spaces_and_accents(grader: AssignmentGrader, subs: Path) -> None:
    path = subs / "Émile Zoé final (2).ipynb"
    make_notebook(solution_cells(), path)
    result = grader.grade_file(path)
    assert result.status == "graded" and result.score == 4.0
    assert result.student == "Emile_Zoe_final_2"
    assert result.submission_path == str(path)


def test_grade_submission_facade(assignment: Assignment) -> None:
    result = grade_submission(assignment, assignment.solution_notebook, "dave")
    assert (result.status, result.score, result.student) == ("graded", 4.0, "dave")


# --------------------------------------------------------------------- files that are not notebooks


def _truncated(assignment: Assignment) -> bytes:
    data = assignment.solution_notebook.read_bytes()
    return data[: len(data) // 2]


MALFORMED = {
    "empty": ("empty.ipynb", lambda a: b"", ["is empty", "Save the notebook"]),
    "junk bytes": ("junk.ipynb", lambda a: b"\x00\x01\x02garbage\xff\xfe", ["not a text file"]),
    "truncated JSON": ("truncated.ipynb", _truncated, ["not valid JSON", "truncated"]),
    "JSON list": ("list.ipynb", lambda a: b"[1, 2, 3]", ["JSON list rather than a notebook"]),
    "a Python script": ("script.ipynb", lambda a: b"def add(a, b):\n    return a + b\n", ["is not a notebook"]),
    "no cells": ("nocells.ipynb", lambda a: b'{"nbformat": 4, "nbformat_minor": 5, "metadata": {}}',
                 ["no `cells` list"]),
    "spaces and non-ASCII name": ("Émile Zoé (copie).ipynb", lambda a: b"\xef\xbb\xbfnot json at all",
                                  ["`Émile Zoé (copie).ipynb`", "is not a notebook"]),
}


def assert_ungradable(result: SubmissionResult, words: list[str]) -> None:
    assert result.status == "failed"
    assert result.error, "a failed result says why"
    for w in words:
        assert w in result.error, (w, result.error)
    assert [t.status for t in result.tests] == ["skipped"] * 3
    assert all(t.score == 0.0 for t in result.tests)
    assert [t.max_score for t in result.tests] == [1.0, 2.0, 1.0]
    assert (result.score, result.max_score) == (0.0, 4.0)
    data = result.to_json()
    json.dumps(data, allow_nan=False)
    assert data["error"] == result.error and data["seeds"]["base"] == 42


@pytest.mark.parametrize("name", list(MALFORMED))
def test_malformed_files_fail_with_a_specific_message(grader: AssignmentGrader, assignment: Assignment, subs: Path,
                                                      name: str) -> None:
    filename, content, words = MALFORMED[name]
    path = subs / filename
    path.write_bytes(content(assignment))
    result = grader.grade_file(path)
    assert_ungradable(result, words)
    assert result.submission_path == str(path)
    assert result.sha256 == file_sha256(path)


def test_a_missing_file(grader: AssignmentGrader, subs: Path) -> None:
    result = grader.grade_file(subs / "never-saved.ipynb")
    assert_ungradable(result, ["cannot read never-saved.ipynb", "No such file"])
    assert result.student == "never-saved"


def test_a_folder_instead_of_a_file(grader: AssignmentGrader, subs: Path) -> None:
    folder = subs / "folder.ipynb"
    folder.mkdir()
    assert_ungradable(grader.grade_file(folder), ["cannot read folder.ipynb"])


def test_a_file_over_the_size_limit(grader: AssignmentGrader, subs: Path) -> None:
    path = subs / "huge.ipynb"
    with path.open("wb") as f:
        f.truncate(MAX_NOTEBOOK_BYTES + 1)  # sparse: no disk used
    assert_ungradable(grader.grade_file(path), ["huge.ipynb is 100 MiB", "Restart & Clear Output"])


def test_a_file_over_the_size_limit_records_its_own_hash(grader: AssignmentGrader, subs: Path) -> None:
    path = subs / "huge-hash.ipynb"
    with path.open("wb") as f:
        f.truncate(MAX_NOTEBOOK_BYTES + 1)
    result = grader.grade_file(path)
    assert result.status == "failed"
    assert result.sha256 == file_sha256(path)


def test_nbformat_3_is_upgraded_and_graded(grader: AssignmentGrader, subs: Path) -> None:
    v3 = {"nbformat": 3, "nbformat_minor": 0, "metadata": {"name": "old"},
          "worksheets": [{"metadata": {}, "cells": [
              {"cell_type": "markdown", "source": "# Demo", "metadata": {}},
              {"cell_type": "code", "input": RIGHT_ADD, "language": "python", "outputs": [], "metadata": {},
               "collapsed": False},
              {"cell_type": "code", "input": ANSWER, "language": "python", "outputs": [], "metadata": {}},
          ]}]}
    path = subs / "old.ipynb"
    path.write_text(json.dumps(v3))
    result = grader.grade_file(path)
    assert result.status == "graded", result.error
    assert result.score == 4.0
    assert any("nbformat 3" in n for n in result.notes)


def test_twenty_megabytes_of_stored_outputs_are_graded_normally(grader: AssignmentGrader, subs: Path) -> None:
    nb = make_notebook(solution_cells())
    nb.cells[1].outputs = [nbformat.v4.new_output("stream", name="stdout", text="x" * (20 * 2**20))]
    nb.cells[1].execution_count = 1
    path = subs / "big-outputs.ipynb"
    nbformat.write(nb, str(path))
    assert path.stat().st_size > 20 * 2**20
    result = grader.grade_file(path)
    assert result.status == "graded", result.error
    assert result.score == 4.0
    assert len(json.dumps(result.executed_notebook)) < 2**20  # the stored outputs are replaced by this run's


# --------------------------------------------------------------------- student errors


def test_a_syntax_error_cell_is_recorded_and_later_cells_run(grader: AssignmentGrader, subs: Path) -> None:
    result = grade(grader, subs, "syntax", ["x = 1", "def add(a, b)\n    return a + b", RIGHT_ADD, ANSWER])
    assert result.status == "graded"
    assert [c.status for c in result.cells] == ["ok", "error", "ok", "ok"]
    assert "SyntaxError" in result.cells[1].error
    assert result.score == 4.0


def test_a_cell_that_raises_is_recorded_and_later_cells_run(grader: AssignmentGrader, subs: Path) -> None:
    result = grade(grader, subs, "raises", ["1 / 0", RIGHT_ADD, ANSWER])
    assert [c.status for c in result.cells] == ["error", "ok", "ok"]
    assert "ZeroDivisionError" in result.cells[0].error
    assert result.score == 4.0
    outputs = json.dumps(result.executed_notebook["cells"][0]["outputs"])
    assert "ZeroDivisionError" in outputs


def test_a_student_exception_fails_with_the_students_traceback(grader: AssignmentGrader, subs: Path) -> None:
    helper = "def helper(x):\n    raise ValueError(f'bad value {x}')"
    add = "def add(a, b):\n    return helper(a) + b"
    result = grade(grader, subs, "exception", [helper, add, ANSWER])
    tests = by_name(result)
    add_small = tests["add_small"]
    assert add_small.status == "failed"  # type: ignore[attr-defined]
    out = add_small.output  # type: ignore[attr-defined]
    assert "raised ValueError: bad value 1" in out
    assert "Cell [" in out
    assert "Cell [1]" in out and "Cell [2]" in out  # both frames, labelled by cell
    assert "worker.py" not in out and "grader/" not in out
    assert tests["add_random"].status == "failed"  # type: ignore[attr-defined]
    assert tests["answer"].status == "passed"  # type: ignore[attr-defined]


def test_visible_checks_reveal_the_expected_value(grader: AssignmentGrader, subs: Path) -> None:
    result = grade(grader, subs, "reveal", [WRONG_ADD, "ANSWER = 41"])
    tests = by_name(result)
    assert "expected 42, got 41" in tests["answer"].output  # type: ignore[attr-defined]
    assert "add(1, 2): expected 3" in tests["add_small"].output  # type: ignore[attr-defined]


def test_hidden_checks_do_not_reveal_reference_values(grader: AssignmentGrader, subs: Path) -> None:
    result = grade(grader, subs, "no-reveal", [WRONG_ADD, ANSWER])
    hidden = by_name(result)["add_random"]
    assert hidden.status == "failed" and hidden.visibility == "hidden"  # type: ignore[attr-defined]
    out = hidden.output  # type: ignore[attr-defined]
    # Rebuild the inputs the check drew from its seeded RNG: their reference outputs must not appear.
    rng = np.random.default_rng(result.seeds["add_random"])
    cases = [(float(rng.normal()), float(rng.normal())) for _ in range(5)]
    a, b = cases[0]
    assert f"input: {describe(a)}, {describe(b)}" in out  # the input is shown...
    assert describe(a - b) in out  # ...and the student's own output...
    for x, y in cases:
        assert describe(x + y) not in out  # ...never the reference's
    assert "is not the expected one" in out
    for t in result.tests:
        assert SECRET_MARKER not in t.output


# --------------------------------------------------------------------- checks with bugs, budgets, dead processes


def test_a_missing_hidden_checks_module_is_named(tmp_path: Path) -> None:
    from grader.core.errors import ConfigError

    assignment = course_with(tmp_path / "course")
    (assignment.private_dir / "hidden_checks.py").unlink()
    assignment = Course(tmp_path / "course").load("demo")
    with pytest.raises(ConfigError) as info:
        AssignmentGrader(assignment)
    assert "hidden_checks.py" in info.value.message


def test_public_checks_only_without_the_private_folder(tmp_path: Path, subs: Path) -> None:
    """A student's copy of the course has no reference_solutions/: public checks still run."""
    root = tmp_path / "course"
    build_course(root)
    import shutil

    shutil.rmtree(root / "reference_solutions")
    assignment = Course(root).load("demo")
    assert assignment.hidden_checks_file is None and assignment.solution_notebook is None
    with AssignmentGrader(assignment, hidden=False) as g:
        result = grade(g, subs, "student-copy", [RIGHT_ADD, ANSWER])
    assert [(t.name, t.status) for t in result.tests] == [("add_small", "passed"), ("answer", "passed")]
    assert (result.score, result.max_score) == (2.0, 2.0)


BUGGY_PUBLIC = '''
def check_add_small(ctx):
    value = ctx.student.call("add", 1, 2)
    return value / 0  # the instructor's bug

def check_answer(ctx):
    ctx.expect_equal(ctx.student.get("ANSWER"), 42, what="ANSWER")
'''


@pytest.fixture(scope="module")
def buggy(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AssignmentGrader]:
    with AssignmentGrader(course_with(tmp_path_factory.mktemp("buggy") / "course", public=BUGGY_PUBLIC)) as g:
        yield g


def test_a_check_that_raises_is_an_internal_error(buggy: AssignmentGrader, subs: Path) -> None:
    result = grade(buggy, subs, "for-buggy", [RIGHT_ADD, ANSWER])
    assert result.status == "graded"
    tests = by_name(result)
    broken = tests["add_small"]
    assert broken.status == "error" and broken.score == 0.0  # type: ignore[attr-defined]
    assert "Internal error in this check" in broken.output  # type: ignore[attr-defined]
    assert "ZeroDivisionError" not in broken.output  # type: ignore[attr-defined]  # no grader traceback for students
    assert broken.internal_error and "Traceback" in broken.internal_error  # type: ignore[attr-defined]
    assert "ZeroDivisionError" in broken.internal_error and "value / 0" in broken.internal_error  # type: ignore
    assert "internal_error" in result.to_json()["tests"][0]
    # The other checks ran, and the next submission is graded as usual.
    assert tests["add_random"].status == "passed" and tests["answer"].status == "passed"  # type: ignore
    nxt = grade(buggy, subs, "after-buggy", [RIGHT_ADD, "ANSWER = 0"])
    assert statuses(nxt) == {"add_small": "error", "add_random": "passed", "answer": "failed"}


ODD_RETURNS = '''
from grader.checks import Partial

def check_add_small(ctx):
    return True  # not a fraction

def check_answer(ctx):
    return Partial(0.25, "a quarter")
'''


def test_what_a_check_returns(tmp_path: Path, subs: Path) -> None:
    with AssignmentGrader(course_with(tmp_path / "course", public=ODD_RETURNS)) as g:
        result = grade(g, subs, "odd", [RIGHT_ADD, ANSWER])
    tests = by_name(result)
    assert tests["add_small"].status == "error"  # type: ignore[attr-defined]
    assert "check returned True" in tests["add_small"].internal_error  # type: ignore[attr-defined]
    assert (tests["answer"].status, tests["answer"].score, tests["answer"].output) == (  # type: ignore
        "failed", 0.25, "a quarter")


NAN_CHECKS = '''
from grader.checks import CheckFailed

def check_add_small(ctx):
    return float("nan")  # e.g. a mean return over a student's NaN rewards

def check_answer(ctx):
    raise CheckFailed("no", fraction=float("nan"))
'''
NAN_HIDDEN = '''
from grader.checks import Partial

def check_add_random(ctx):
    return Partial(float("nan"), "partial credit computed from NaN")
'''


def test_a_nan_fraction_earns_nothing(tmp_path: Path, subs: Path) -> None:
    with AssignmentGrader(course_with(tmp_path / "course", public=NAN_CHECKS, hidden=NAN_HIDDEN)) as g:
        result = grade(g, subs, "nan", [RIGHT_ADD, ANSWER])
    assert [(t.name, t.score) for t in result.tests] == [("add_small", 0.0), ("add_random", 0.0), ("answer", 0.0)]
    assert all(t.status != "passed" for t in result.tests)


EXITING_CHECK = '''
import sys

def check_add_small(ctx):
    sys.exit("the check author called exit()")

def check_answer(ctx):
    ctx.expect_equal(ctx.student.get("ANSWER"), 42, what="ANSWER")
'''


def test_a_check_calling_sys_exit_is_an_internal_error(tmp_path: Path, subs: Path) -> None:
    with AssignmentGrader(course_with(tmp_path / "course", public=EXITING_CHECK)) as g:
        try:
            result = grade(g, subs, "exit-check", [RIGHT_ADD, ANSWER])
        except SystemExit as exc:
            pytest.fail(f"SystemExit escaped grade_file: {exc}")
    assert statuses(result) == {"add_small": "error", "add_random": "passed", "answer": "passed"}


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AssignmentGrader]:
    """The demo course with one-second check budgets."""
    with AssignmentGrader(course_with(tmp_path_factory.mktemp("quick") / "course", check_timeout=1)) as g:
        yield g


LOOPING_ADD = "def add(a, b):\n    while True:\n        pass"


def test_a_check_over_its_budget_times_out_and_the_next_runs(quick: AssignmentGrader, subs: Path) -> None:
    result = grade(quick, subs, "loops", [LOOPING_ADD, ANSWER])
    tests = by_name(result)
    assert tests["add_small"].status == "timeout" and tests["add_random"].status == "timeout"  # type: ignore
    assert "time budget of 1 s" in tests["add_small"].output  # type: ignore[attr-defined]
    assert "endless loop" in tests["add_small"].output  # type: ignore[attr-defined]
    assert tests["add_small"].duration_s < 5  # type: ignore[attr-defined]
    assert tests["answer"].status == "passed"  # type: ignore[attr-defined]
    assert result.score == 1.0


def test_a_loop_that_ignores_interrupts_also_times_out(quick: AssignmentGrader, subs: Path) -> None:
    stubborn = ("def add(a, b):\n    while True:\n        try:\n            while True:\n                pass\n"
                "        except BaseException:\n            pass")
    result = grade(quick, subs, "stubborn", [stubborn, ANSWER])
    assert statuses(result) == {"add_small": "timeout", "add_random": "timeout", "answer": "passed"}


def test_timeouts_are_reproducible(quick: AssignmentGrader, subs: Path) -> None:
    path = subs / "loops-twice.ipynb"
    make_notebook([LOOPING_ADD, ANSWER], path)
    first, second = quick.grade_file(path), quick.grade_file(path)
    assert first.comparable() == second.comparable()


def test_os_exit_in_a_student_function(grader: AssignmentGrader, subs: Path) -> None:
    result = grade(grader, subs, "os-exit", ["import os\ndef add(a, b):\n    os._exit(3)", ANSWER])
    tests = by_name(result)
    assert tests["add_small"].status == "error"  # type: ignore[attr-defined]
    assert "died" in tests["add_small"].output and "status 3" in tests["add_small"].output  # type: ignore
    # The sandbox was restarted: the next checks still ran against the notebook.
    assert tests["add_random"].status == "error"  # type: ignore[attr-defined]
    assert tests["answer"].status == "passed"  # type: ignore[attr-defined]
    assert result.score == 1.0


def test_the_grader_is_fine_after_hostile_submissions(grader: AssignmentGrader, assignment: Assignment) -> None:
    result = grader.grade_file(assignment.solution_notebook, "erin")
    assert (result.status, result.score) == ("graded", 4.0)


def test_closing_a_grader_is_quick(assignment: Assignment) -> None:
    import time

    g = AssignmentGrader(assignment)
    assert g.grade_file(assignment.solution_notebook, "frank").score == 4.0
    started = time.monotonic()
    g.close()
    assert time.monotonic() - started < 2.0


def test_a_missing_name_points_at_the_cell_that_should_define_it(tmp_path):
    """The a1 template: every answer cell still raises; each message names that question's cell, not cell [4]."""
    from grader.course.config import Course
    from grader.student.check import check_notebook

    repo = Path(__file__).resolve().parents[2]
    course = Course(repo)
    template = course.load("a1_math").template_notebook
    result = check_notebook(template, course, assignment="a1_math")
    messages = {t.name: t.output for t in result.tests}
    # (Question 3b's data cell, gamma_q3, is code cell [7].)
    assert "cell [8] (in question \"3. An infinite stream of constant rewards\")" in messages["q3_steps_is_int"]
    assert "cell [9] (in question \"4. Which states are Markov?\")" in messages["q4_format"]
    assert "cell [12] (in question \"5. The Bellman expectation equation\")" in messages["q5_value_shape"]
    assert "cell [4] (in question \"1. The discounted return\")" in messages["q1_value_is_number"]  # G0_value's


def test_a_missing_name_names_its_defining_cell_when_that_cell_failed(demo, tmp_path):
    nb = make_notebook(["def add(a, b):\n    return a +", "ANSWER = 42"], tmp_path / "syntax.ipynb")
    with AssignmentGrader(demo, require_isolation=False) as grader:
        result = grader.grade_file(tmp_path / "syntax.ipynb", "s")
    add = next(t for t in result.tests if t.name == "add_small")
    assert "A likely cause: cell [1], which defines `add`, did not run to the end (SyntaxError" in add.output
    assert nb.cells  # the notebook as written
