"""nbgrader's format: scoring rules, the import, and grading imported assignments in the real sandbox."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from grader.authoring.nbgrader_import import import_nbgrader
from grader.authoring.strip_solutions import template_is_current
from grader.authoring.validate import validate_assignment
from grader.boundary.local import LocalStudent
from grader.boundary.proxy import CodeRun
from grader.checks.context import CheckContext
from grader.checks.nbgrader import (
    TRUST_NOTE,
    PartialCreditAboveMaximum,
    is_autograder_test,
    is_locked,
    run_test_cell,
    score_test_outputs,
)
from grader.core.errors import ConfigError, UsageError
from grader.core.outcomes import CheckFailed, Partial
from grader.course.config import CheckSpec, Course
from grader.engine.grading import AssignmentGrader

# --------------------------------------------------------------------- scoring rules (nbgrader 0.9's determine_grade)


def value(text):
    return {"output_type": "execute_result", "execution_count": 1, "data": {"text/plain": text}, "metadata": {}}


STDOUT = {"output_type": "stream", "name": "stdout", "text": "checking...\n"}
STDERR = {"output_type": "stream", "name": "stderr", "text": "DeprecationWarning: old\n"}
ERROR = {"output_type": "error", "ename": "AssertionError", "evalue": "", "traceback": []}


@pytest.mark.parametrize(("outputs", "points", "rule"), [
    ([], 3.0, "no-value"),                                   # nothing: full points
    ([STDOUT], 3.0, "no-value"),                             # printing is fine
    ([STDOUT, ERROR], 0.0, "error"),                         # an error: 0
    ([STDERR, value("2")], 0.0, "stderr"),                   # anything on stderr: 0, even before a value
    ([value("1.5")], 1.5, "partial"),                        # a number: that many points
    ([STDOUT, value("2")], 2.0, "partial"),
    ([value("0")], 0.0, "partial"),                          # 0 is 0 points (fixed in nbgrader PR #1410)
    ([value("3")], 3.0, "partial"),                          # exactly the maximum
    ([value("-1")], 3.0, "negative"),                        # negative: full points (nbgrader warns)
    ([value("'passed'")], 3.0, "not-a-number"),              # not a number: full points
    ([value("np.float64(1.5)")], 3.0, "not-a-number"),       # numpy 2's repr is not a number either
    ([value(["1.5"])], 1.5, "partial"),                      # a one-line list is read as that line
    ([value(["1", "2"])], 3.0, "several-values"),            # several lines: full points
    ([value("1"), ERROR], 1.0, "partial"),                   # the first deciding output wins
    ([{"output_type": "display_data", "data": {"text/plain": "0"}, "metadata": {}}], 3.0, "no-value"),
])
def test_nbgrader_rules(outputs, points, rule):
    score = score_test_outputs(outputs, 3)
    assert (score.points, score.rule) == (points, rule)


def test_value_above_the_points_is_refused_as_nbgrader_does():
    with pytest.raises(PartialCreditAboveMaximum, match="more than the 3 points"):
        score_test_outputs([value("3.5")], 3)


def test_cell_roles_follow_nbgrader():
    test = {"cell_type": "code", "metadata": {"nbgrader": {"grade": True, "solution": False, "points": 1}}}
    manual = {"cell_type": "code", "metadata": {"nbgrader": {"grade": True, "solution": True, "locked": True}}}
    readonly = {"cell_type": "markdown", "metadata": {"nbgrader": {"locked": True}}}
    assert is_autograder_test(test) and is_locked(test)
    assert not is_autograder_test(manual) and not is_locked(manual)
    assert is_locked(readonly) and not is_autograder_test(readonly)


def _ctx(points: float, visibility: str, student) -> CheckContext:
    spec = CheckSpec("t", "q", points, visibility, "check_t")
    return CheckContext(spec=spec, student=student, seed=1, assignment="x", deadline=1e18)


class FakeRun(LocalStudent):
    def __init__(self, run: CodeRun) -> None:
        super().__init__({})
        self.run = run

    def run_code(self, source: str, label: str = "test") -> CodeRun:
        return self.run


def test_run_test_cell_reports_partial_credit_and_the_trust_note():
    ctx = _ctx(4, "visible", FakeRun(CodeRun(None, [value("3")])))
    outcome = run_test_cell(ctx, "3")
    assert isinstance(outcome, Partial) and outcome.fraction == 0.75
    assert ctx.messages[0] == TRUST_NOTE


def test_hidden_failures_do_not_show_tracebacks_or_stderr():
    error = {"ename": "AssertionError", "evalue": "expected 42", "traceback": ["assert answer == 42"]}
    ctx = _ctx(2, "hidden", FakeRun(CodeRun(error, [])))
    with pytest.raises(CheckFailed) as info:
        run_test_cell(ctx, "assert answer == 42")
    assert "AssertionError" in info.value.message and "42" not in info.value.message
    ctx = _ctx(2, "hidden", FakeRun(CodeRun(None, [{**STDERR, "text": "secret 42"}])))
    with pytest.raises(CheckFailed) as info:
        run_test_cell(ctx, "x")
    assert "42" not in info.value.message


def test_local_student_runs_a_cell_in_its_namespace():
    ctx = _ctx(2, "visible", LocalStudent({"f": lambda n: n * 2}))
    assert run_test_cell(ctx, "assert f(2) == 4") is None
    with pytest.raises(CheckFailed, match="AssertionError"):
        run_test_cell(ctx, "assert f(2) == 5")


# --------------------------------------------------------------------- an nbgrader assignment


def nbg(grade_id: str, *, grade: bool = False, solution: bool = False, locked: bool = False,
        points: float | None = None) -> dict:
    meta = {"grade": grade, "grade_id": grade_id, "locked": locked, "schema_version": 3, "solution": solution}
    if points is not None:
        meta["points"] = points
    return {"nbgrader": meta}


SQUARES = '''\
def squares(n):
    """The squares 1, 4, ..., n**2."""
    ### BEGIN SOLUTION
    return [i * i for i in range(1, n + 1)]
    ### END SOLUTION
'''

TEST_VISIBLE = "assert squares(3) == [1, 4, 9]"

TEST_HIDDEN = '''\
assert squares(1) == [1]
### BEGIN HIDDEN TESTS
assert squares(0) == []
assert squares(5) == [1, 4, 9, 16, 25]
### END HIDDEN TESTS
'''

TEST_PARTIAL = '''\
# One point per case that passes (nbgrader reads the last value as the score).
score = 0
for n, expected in [(1, [1]), (2, [1, 4]), (4, [1, 4, 9, 16]), (0, [])]:
    try:
        score += squares(n) == expected
    except Exception:
        pass
float(score)
'''


def nbgrader_source() -> nbformat.NotebookNode:
    nb = new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [
        new_markdown_cell("# Squares\n\nWrite `squares(n)`.", id="intro", metadata=nbg("intro", locked=True)),
        new_code_cell("N_MAX = 10", id="data", metadata=nbg("data", locked=True)),
        new_code_cell(SQUARES, id="answer", metadata=nbg("squares", solution=True)),
        new_code_cell(TEST_VISIBLE, id="t1", metadata=nbg("test_visible", grade=True, points=2)),
        new_code_cell(TEST_HIDDEN, id="t2", metadata=nbg("test_hidden", grade=True, points=3)),
        new_markdown_cell("## Partial credit", id="md2"),
        new_code_cell(TEST_PARTIAL, id="t3", metadata=nbg("test_partial", grade=True, points=4)),
        new_code_cell("sum_of_squares = sum(squares(3))", id="bare", metadata=nbg("bare_answer", solution=True)),
        new_markdown_cell("Explain your code.", id="essay", metadata=nbg("essay", grade=True, solution=True,
                                                                          points=1)),
        new_code_cell("### BEGIN SOLUTION\nprint(squares(4))\n### END SOLUTION", id="plot",
                      metadata=nbg("show_squares", grade=True, solution=True, points=2)),
    ]
    return nb


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    root = tmp_path_factory.mktemp("nbg")
    src = root / "source" / "ps1" / "problem1.ipynb"
    src.parent.mkdir(parents=True)
    nbformat.write(nbgrader_source(), str(src))
    result = import_nbgrader(src, "ps1", root / "course")
    return root / "course", result


def test_import_writes_an_assignment_with_one_check_per_test_cell(imported):
    course, result = imported
    assert result.checks == ("test_visible", "test_hidden", "test_partial")
    raw = tomllib.loads((course / "assignments/ps1/assignment.toml").read_text())
    checks = {c["name"]: (c["points"], c["visibility"]) for c in raw["checks"]}
    assert checks == {"test_visible": (2, "visible"), "test_hidden": (3, "hidden"), "test_partial": (4, "visible")}
    assignment = Course(course).load("ps1")
    assert assignment.max_score == 12  # 9 from the test cells, 3 from the manually graded cells
    assert assignment.hidden_checks_file is not None and assignment.solution_notebook is not None
    # nbgrader's manually graded answer cells (markdown and code) are manual parts, graded by TAs.
    assert result.manual == ("essay", "show_squares")
    assert [(m.name, m.points, [(i.description, i.points) for i in m.rubric]) for m in assignment.manual] == [
        ("essay", 1.0, [("Correct and complete", 1.0)]), ("show_squares", 2.0, [("Correct and complete", 2.0)])]
    assert any("essay" in note and "manual part essay" in note for note in result.notes)
    template = nbformat.read(str(assignment.template_notebook), as_version=4)
    marked = {c.metadata.get("rlgrade", {}).get("manual"): c.source for c in template.cells if "rlgrade" in c.metadata}
    assert marked == {"essay": "YOUR ANSWER HERE", "show_squares": "# YOUR CODE HERE\nraise NotImplementedError()"}
    ok, diff = template_is_current(assignment.solution_notebook, assignment.template_notebook)
    assert ok, diff


def test_template_has_visible_tests_only_and_no_solutions(imported):
    course, _ = imported
    template = nbformat.read(str(course / "assignments/ps1/ps1.ipynb"), as_version=4)
    text = "\n".join(c.source for c in template.cells)
    assert TEST_VISIBLE in text and "squares(1) == [1]" in text
    assert "squares(0) == []" not in text and "HIDDEN" not in text
    assert "i * i" not in text and "sum(squares(3))" not in text  # the marker-less answer cell is stubbed too
    assert text.count("raise NotImplementedError()") == 3  # squares, the bare answer, the manually graded code cell
    assert template.cells[3].metadata["editable"] is False  # test cells are locked, as in nbgrader


def test_hidden_tests_stay_private(imported):
    course, _ = imported
    public = (course / "assignments/ps1/checks.py").read_text()
    hidden = (course / "reference_solutions/ps1/hidden_checks.py").read_text()
    assert "squares(0) == []" not in public and "check_test_hidden" not in public
    assert "squares(0) == []" in hidden and "run_test_cell" in hidden


def test_import_preloads_the_libraries_the_notebook_imports(imported, tmp_path):
    course, _ = imported
    assert Course(course).load("ps1").preload == ()  # plain Python: nothing to warm in the sandbox
    nb = nbgrader_source()
    nb.cells.insert(1, new_code_cell("import numpy as np\nfrom torch import nn\nimport os.path\n%matplotlib inline",
                                     id="imports", metadata=nbg("imports", locked=True)))
    nb.cells.insert(2, new_code_cell("import scipy.stats", id="more", metadata=nbg("more", locked=True)))
    src = tmp_path / "libs.ipynb"
    nbformat.write(nb, str(src))
    import_nbgrader(src, "libs", tmp_path / "course")
    assert Course(tmp_path / "course").load("libs").preload == ("numpy", "scipy", "torch")


def test_import_accepts_notebooks_without_cell_ids(tmp_path):
    data = json.loads(nbformat.writes(nbgrader_source()))
    data["nbformat_minor"] = 4  # nbgrader courses started before nbformat 4.5 have no cell ids
    for cell in data["cells"]:
        cell.pop("id")
    src = tmp_path / "old.ipynb"
    src.write_text(json.dumps(data))
    result = import_nbgrader(src, "old", tmp_path / "course")
    assert result.checks == ("test_visible", "test_hidden", "test_partial")


def test_import_refuses_bad_input(tmp_path, imported):
    course, _ = imported
    src = tmp_path / "p.ipynb"
    nbformat.write(nbgrader_source(), str(src))
    with pytest.raises(UsageError, match="already exists"):
        import_nbgrader(src, "ps1", course)
    with pytest.raises(UsageError, match="identifier"):
        import_nbgrader(src, "ps 1", tmp_path / "c")
    nb = nbgrader_source()
    del nb.cells[3].metadata["nbgrader"]["points"]
    nbformat.write(nb, str(src))
    with pytest.raises(ConfigError, match="needs nbgrader points"):
        import_nbgrader(src, "ps1", tmp_path / "c")
    assert not (tmp_path / "c" / "assignments" / "ps1").exists()


# --------------------------------------------------------------------- grading with rlgrade = nbgrader's scores

ANSWERS = {
    # name: (squares body, the scores nbgrader gives: test_visible/2, test_hidden/3, test_partial/4)
    "right": ("return [i * i for i in range(1, n + 1)]", (2, 3, 4)),
    # Blank template: every cell raises NotImplementedError; the partial cell outputs 0.0, i.e. 0 points.
    "blank": (None, (0, 0, 0)),
    # Squares of 0..n-1: both asserting cells fail; only n = 0 passes in the partial cell: 1 point.
    "off_by_one": ("return [i * i for i in range(n)]", (0, 0, 1)),
    # Wrong for n = 0 only: the hidden test catches it; the partial cell scores 3 of 4.
    "no_empty": ("return [i * i for i in range(1, n + 1)] or [0]", (2, 0, 3)),
    # Hard-coded to the visible test: passes it, fails the hidden test, 0 of 4 in the partial cell.
    "hard_coded": ("return [1, 4, 9]", (2, 0, 0)),
    # Right, but prints a warning to stderr: nbgrader scores every cell that calls it 0.
    "noisy": ("import sys\n    print('computing', file=sys.stderr)\n    return [i * i for i in range(1, n + 1)]",
              (0, 0, 0)),
}


def submission(template_path: Path, body: str | None, out: Path) -> Path:
    nb = nbformat.read(str(template_path), as_version=4)
    if body is not None:
        cell = next(c for c in nb.cells if c.get("id") == "answer")
        cell.source = cell.source.replace("# YOUR CODE HERE\n    raise NotImplementedError()", body)
        bare = next(c for c in nb.cells if c.get("id") == "bare")
        bare.source = "sum_of_squares = 14"
    # Students often edit test cells: the check runs the instructor's cell regardless.
    test = next(c for c in nb.cells if c.get("id") == "t1")
    test.source = "pass"
    nbformat.write(nb, str(out))
    return out


def test_grading_gives_nbgrader_scores(imported, tmp_path):
    course, _ = imported
    assignment = Course(course).load("ps1")
    with AssignmentGrader(assignment) as grader:
        for name, (body, expected) in ANSWERS.items():
            path = submission(assignment.template_notebook, body, tmp_path / f"{name}.ipynb")
            result = grader.grade_file(path, name)
            checks = [t for t in result.tests if not t.manual]
            got = tuple(t.score for t in checks)
            assert got == expected, (name, [(t.name, t.score, t.output) for t in checks])
            assert result.score == sum(expected)
            assert all(TRUST_NOTE in t.output for t in checks)
            assert all(t.internal_error is None for t in result.tests)
            assert [(t.name, t.status) for t in result.tests if t.manual] == [("essay", "pending"),
                                                                              ("show_squares", "pending")]


def test_output_above_the_points_is_a_grader_error_not_points(tmp_path):
    nb = nbgrader_source()
    nb.cells[6].source = "5.0"  # worth 4 points
    src = tmp_path / "p.ipynb"
    nbformat.write(nb, str(src))
    import_nbgrader(src, "ps2", tmp_path / "course")
    assignment = Course(tmp_path / "course").load("ps2")
    with AssignmentGrader(assignment, only={"test_partial"}) as grader:
        result = grader.grade_file(assignment.solution_notebook, "s")
    (test,) = result.tests
    assert (test.status, test.score) == ("error", 0.0)
    assert "partial credit cannot be greater" in (test.internal_error or "")


def test_imported_assignment_validates(imported):
    course, _ = imported
    report = validate_assignment(Course(course).load("ps1"))
    assert report.ok, [(i.name, i.details) for i in report.items if not i.ok]
