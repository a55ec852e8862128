"""Per-student parameters (``grader.course.parameters``, ``grader.course.per_student``), on a small throwaway course.

``vary`` asks for ``triple(v)`` and for ``ANSWER``, three times the student's own ``X``. ``X`` and the public
example (``k`` and its result ``k_times_3``) are per-student parameters drawn by the course's private
``parameters.py``; the data cell defining ``X`` is locked and rendered for each student.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import nbformat
import numpy as np
import pytest
from vary_course import build_vary_course

from grader.core.errors import ConfigError
from grader.course.config import Course
from grader.course.parameters import Parameters, ParameterSource, normalise
from grader.course.per_student import (
    data_fingerprint,
    format_value,
    placeholders,
    render_parameters,
    render_text,
    rendered_fingerprint,
)


def own_notebook(course: Course, student: str, *, answer: str | None = None) -> nbformat.NotebookNode:
    """The solution rendered with ``student``'s parameters, as the student would hand in their own notebook."""
    assignment = course.load("vary")
    nb = render_parameters(nbformat.read(assignment.solution_notebook, as_version=4),
                           ParameterSource(assignment).draw(student), student=student)
    for cell in nb.cells:
        cell.source = cell.source.replace("### BEGIN SOLUTION\n", "").replace("\n### END SOLUTION", "")
        cell.source = cell.source.replace("    ### BEGIN SOLUTION\n", "").replace("\n    ### END SOLUTION", "")
        if answer is not None and cell.source.startswith("ANSWER"):
            cell.source = answer
    return nb


def nb_bytes(nb: nbformat.NotebookNode) -> bytes:
    return nbformat.writes(nb).encode()


@pytest.fixture(scope="module")
def course(tmp_path_factory: pytest.TempPathFactory) -> Course:
    return build_vary_course(tmp_path_factory.mktemp("vary") / "course")


@pytest.fixture(scope="module")
def grader(course: Course):
    from grader.engine.grading import AssignmentGrader

    with AssignmentGrader(course.load("vary")) as grader:
        yield grader


# --------------------------------------------------------------------- rendering


def test_values_render_as_python_literals_or_text() -> None:
    assert format_value([-1.0, 10, "a", True]) == "[-1.0, 10, 'a', True]"
    assert render_text("g = {{g}}; {{g:.1%}} {{name!s}} {{ g }}", {"g": 0.25, "name": "bob"}) == \
        "g = 0.25; 25.0% bob 0.25"
    assert placeholders("{{a}} {{b:.2f}} {{a!s}}") == ["a", "b"]
    # LaTeX braces are left alone.
    assert render_text(r"$\frac{1}{2}$ and {{a}}", {"a": 1}) == r"$\frac{1}{2}$ and 1"


def test_an_unknown_placeholder_or_a_bad_format_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match=r"\{\{gama\}\} names no parameter \(the parameters are: gamma\)"):
        render_text("x = {{gama}}", {"gamma": 0.9}, where="cell 3")
    with pytest.raises(ConfigError, match="cannot render"):
        render_text("{{name:.2f}}", {"name": "text"})


def test_rendering_is_pure_and_records_the_parameters(course: Course) -> None:
    template = nbformat.read(course.load("vary").template_notebook, as_version=4)
    before = nbformat.writes(template)
    nb = render_parameters(template, {"x": 4.25, "k": 3, "k_times_3": 9}, student="alice")
    assert nbformat.writes(template) == before
    assert nb.cells[2].source == "# Your number (do not edit).\nX = 4.25"
    assert nb.cells[0].source.endswith("Your number is 4.25 (example: 3 gives 9).")
    assert nb.metadata["rlgrade"]["student"] == "alice"
    assert nb.metadata["rlgrade"]["parameters"] == {"x": 4.25, "k": 3, "k_times_3": 9}
    assert data_fingerprint(nb, template) == rendered_fingerprint(template, {"x": 4.25, "k": 3, "k_times_3": 9})
    assert data_fingerprint(nb, template) != data_fingerprint(template, template)


def test_parameters_must_be_plain_data() -> None:
    assert normalise({"a": np.float64(0.5), "b": np.arange(2)}) == {"a": 0.5, "b": [0, 1]}
    for bad in ({"a": object()}, {"a": float("nan")}, {1: 2}, {"a": {3}}):
        with pytest.raises(ConfigError):
            normalise(bad, "make_variant")
    assert Parameters({"b": 1, "a": 2}).id == Parameters({"a": 2, "b": 1}).id


# --------------------------------------------------------------------- drawing


def test_each_student_gets_their_own_parameters_from_the_seed_and_their_id(course: Course) -> None:
    assignment = course.load("vary")
    source = ParameterSource(assignment)
    alice = source.draw("alice")
    assert alice.as_dict() == ParameterSource(assignment).draw("alice").as_dict()
    assert alice.as_dict() != source.draw("bob").as_dict()
    assert 1.0 <= alice["x"] <= 9.0 and alice["k_times_3"] == 3 * alice["k"]
    assert alice.student == "alice" and alice.seed is not None
    assert source.answer_names == ("ANSWER",)
    with pytest.raises(KeyError, match="no per-student parameter 'y'"):
        alice["y"]


def write_toml(tmp_path: Path, parameters: str, module: str | None = None) -> Path:
    root = tmp_path / "c"
    (root / "assignments" / "p").mkdir(parents=True)
    (root / "reference_solutions" / "p").mkdir(parents=True)
    (root / "assignments" / "p" / "checks.py").write_text("def check_a(ctx):\n    pass\n")
    if module is not None:
        (root / "reference_solutions" / "p" / "parameters.py").write_text(textwrap.dedent(module))
    (root / "assignments" / "p" / "assignment.toml").write_text(textwrap.dedent(f"""
        title = "P"
        seed = 1
        {parameters}

        [[questions]]
        id = "q"
        title = "Q"

        [[checks]]
        name = "a"
        question = "q"
        points = 1
        function = "check_a"
    """))
    return root


def test_ranges_in_assignment_toml(tmp_path: Path) -> None:
    root = write_toml(tmp_path, """
        [parameters.ranges]
        gamma = { low = 0.9, high = 0.99, decimals = 2 }
        n = { low = 3, high = 5, integer = true }
        env = { choices = ["Taxi-v4", "CliffWalking-v1"] }
    """)
    assignment = Course(root).load("p")
    assert [r.name for r in assignment.parameters.ranges] == ["env", "gamma", "n"]
    source = ParameterSource(assignment)
    drawn = [source.draw(f"s{i}") for i in range(60)]
    assert all(0.9 <= p["gamma"] <= 0.99 and round(p["gamma"], 2) == p["gamma"] for p in drawn)
    assert {p["n"] for p in drawn} == {3, 4, 5}
    assert {p["env"] for p in drawn} == {"Taxi-v4", "CliffWalking-v1"}


@pytest.mark.parametrize(("table", "message"), [
    ("[parameters]", "declares nothing"),
    ("[parameters]\nmodule = '../x.py'", "name of a .py file"),
    ("[parameters.ranges]\ng = { low = 1, high = 0 }", "is above high"),
    ("[parameters.ranges]\ng = { choices = [1], low = 0 }", "either choices or low and high"),
    ("[parameters.ranges]\ng = { choices = [] }", "non-empty list"),
    ("[parameters.ranges]\ng = { low = 0, high = 1.5, integer = true }", "whole-number"),
    ("[parameters.ranges]\ng = { low = 0, hihg = 1 }", "did you mean 'high'"),
    ("[parameters]\nranges = 3", "must be a table"),
])
def test_bad_parameter_tables_say_what_is_wrong(tmp_path: Path, table: str, message: str) -> None:
    root = write_toml(tmp_path, table)
    with pytest.raises(ConfigError, match=message):
        Course(root).load("p")


@pytest.mark.parametrize(("module", "message"), [
    (None, "parameters module .* is missing"),
    ("x = 1\n", "must define make_variant"),
    ("def make_variant(rng):\n    return [1]\n", "must return a dict"),
    ("def make_variant(rng):\n    raise ValueError('too narrow')\n", "student 'alice'.*ValueError: too narrow"),
    ("def make_variant(rng):\n    return {'h': object()}\n", "plain data"),
    ("def make_variant(rng):\n    return {'g': 1}\n", "g, which \\[parameters.ranges\\] also draws"),
])
def test_a_broken_parameters_module_is_a_config_error(tmp_path: Path, module: str | None, message: str) -> None:
    root = write_toml(tmp_path, "[parameters]\nmodule = 'parameters.py'\n[parameters.ranges]\n"
                                "g = { choices = [1, 2] }", module)
    with pytest.raises(ConfigError, match=message):
        ParameterSource(Course(root).load("p")).draw("alice")


def test_parameters_is_a_reserved_check_name(tmp_path: Path) -> None:
    root = write_toml(tmp_path, "")
    toml = root / "assignments" / "p" / "assignment.toml"
    toml.write_text(toml.read_text().replace('name = "a"', 'name = "parameters"'))
    with pytest.raises(ConfigError, match="reserved"):
        Course(root).load("p")


# --------------------------------------------------------------------- grading (sandbox)


@pytest.mark.parametrize("student", ["alice", "bob"])
def test_each_student_gets_full_marks_on_their_own_notebook(grader, course: Course, student: str) -> None:
    result = grader.grade_bytes(nb_bytes(own_notebook(course, student)), f"{student}.ipynb", student)
    assert result.score == result.max_score == 3, [t.output for t in result.tests]
    assert result.notes == []
    record = result.parameters
    assert record["data_cells"] == "own" and record["released_to"] == student
    assert record["values"] == ParameterSource(course.load("vary")).draw(student).as_dict()
    assert record["answers"] == {"ANSWER": pytest.approx(3 * record["values"]["x"])}
    assert result.seeds["parameters"] == record["seed"]


def test_a_notebook_released_to_another_student_is_graded_as_it_is(grader, course: Course) -> None:
    alices = nb_bytes(own_notebook(course, "alice"))
    result = grader.grade_bytes(alices, "alice.ipynb", "bob")
    # Bob's grade is computed against Bob's numbers: Alice's ANSWER is wrong for him; the function is right.
    assert {t.name: t.score for t in result.tests} == {"example": 1.0, "answer": 0.0}
    assert result.parameters["data_cells"] == "another student's"
    assert result.parameters["data_cells_of"] == "alice"
    assert any("released to another student" in n for n in result.notes)
    assert not any("alice" in n for n in result.notes)  # the note does not name the other student
    again = grader.grade_bytes(alices, "alice.ipynb", "bob")
    assert again.comparable() == result.comparable()


def test_edited_data_cells_are_restored_from_the_students_own_parameters(grader, course: Course) -> None:
    nb = own_notebook(course, "alice")
    nb.cells[2].source = "X = 100.0"
    result = grader.grade_bytes(nb_bytes(nb), "alice.ipynb", "alice")
    assert result.score == 3
    assert result.parameters["data_cells"] == "edited"
    assert any("locked" in n and "restored" in n for n in result.notes)


def test_the_common_template_gets_the_students_own_numbers(grader, course: Course) -> None:
    common = nbformat.read(course.load("vary").solution_notebook, as_version=4)
    for cell in common.cells:
        cell.source = "\n".join(x for x in cell.source.splitlines() if "### " not in x)
    result = grader.grade_bytes(nb_bytes(common), "mine.ipynb", "carol")
    assert result.score == 3  # the answer is computed from X, which is now Carol's
    assert result.parameters["data_cells"] == "common template's"
    assert len(result.notes) == 1 and "common template's numbers" in result.notes[0]


def test_stripping_the_metadata_cannot_choose_parameters(grader, course: Course) -> None:
    nb = own_notebook(course, "alice", answer="ANSWER = 3.0")
    nb.metadata["rlgrade"] = {"assignment": "vary", "parameters": {"x": 1.0, "k": 1, "k_times_3": 3}}
    result = grader.grade_bytes(nb_bytes(nb), "alice.ipynb", "alice")
    alice_x = ParameterSource(course.load("vary")).draw("alice")["x"]
    assert result.parameters["values"]["x"] == alice_x
    assert {t.name: t.score for t in result.tests}["answer"] == (2.0 if alice_x == 1.0 else 0.0)


def test_public_checks_on_a_laptop_read_the_notebooks_own_parameters(course: Course, tmp_path: Path) -> None:
    from grader.student.check import check_notebook

    path = tmp_path / "vary_alice.ipynb"
    nbformat.write(own_notebook(course, "alice"), str(path))
    result = check_notebook(path, course)
    assert [(t.name, t.status) for t in result.tests] == [("example", "passed")]
    assert result.parameters["from_notebook"] is True
    bare = own_notebook(course, "alice")
    del bare.metadata["rlgrade"]
    nbformat.write(bare, str(path))
    (test,) = check_notebook(path, course).tests
    assert test.status == "failed" and "rlgrade check YOUR_NOTEBOOK.ipynb" in test.output


# --------------------------------------------------------------------- validate --variants


def test_validate_variants_reports_the_students_whose_parameters_the_solution_fails(tmp_path: Path) -> None:
    from grader.authoring.validate import parameter_sweep

    course = build_vary_course(tmp_path / "c", answer="### BEGIN SOLUTION\nANSWER = triple(X) if X < 6 else 0.0\n"
                                                      "### END SOLUTION")
    assignment = course.load("vary")
    source = ParameterSource(assignment)
    items = parameter_sweep(assignment, 6)
    failing = {f"validate-{k}" for k in range(6) if source.draw(f"validate-{k}")["x"] >= 6}
    assert failing and len(failing) < 6  # the seeds give both kinds
    summary, deterministic, *variants = items
    assert not summary.ok and summary.details.startswith(f"{6 - len(failing)}/6 full marks")
    assert deterministic.ok
    assert {item.name.split(" ")[5] for item in variants} == failing
    assert all("not passed: answer (failed)" in item.details and "'x':" in item.details for item in variants)


def test_validate_variants_on_the_solution(course: Course) -> None:
    from grader.authoring.validate import parameter_sweep

    items = parameter_sweep(course.load("vary"), 3)
    assert all(item.ok for item in items) and len(items) == 2
    assert json.dumps([i.details for i in items])


def test_check_in_a_kernel_reads_the_parameters_of_its_notebook(course: Course, tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    from grader.course.parameters import UnknownParameters
    from grader.student.check import _kernel_parameters

    spec = course.load("vary")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("JPY_SESSION_NAME", raising=False)
    assert isinstance(_kernel_parameters(spec, {}), UnknownParameters)  # no notebook here
    alice, bob = tmp_path / "vary_alice.ipynb", tmp_path / "vary_bob.ipynb"
    nbformat.write(own_notebook(course, "alice"), str(alice))
    assert _kernel_parameters(spec, {}).as_dict() == ParameterSource(spec).draw("alice").as_dict()
    nbformat.write(own_notebook(course, "bob"), str(bob))
    assert isinstance(_kernel_parameters(spec, {}), UnknownParameters)  # which of the two?
    monkeypatch.setenv("JPY_SESSION_NAME", str(bob))  # Jupyter names the kernel's notebook
    assert _kernel_parameters(spec, {}).student == "bob"
    assert _kernel_parameters(spec, {"__session__": str(alice)}).student == "bob"  # the environment comes first


@pytest.mark.slow
def test_validate_variants_on_a1_with_its_written_part() -> None:
    """a1's written answer 4b waits for a TA: full marks are its automatic points, for every student's numbers."""
    from grader.authoring.validate import parameter_sweep

    summary, deterministic = parameter_sweep(Course(Path(__file__).resolve().parents[2]).load("a1_math"), 2)
    assert summary.ok and deterministic.ok, summary.details


def test_data_fingerprints_compare_values_not_text(course: Course) -> None:
    """Issue 23, B3: a comment or a respelt literal in a data cell no longer hides whose numbers it holds."""
    template = nbformat.read(course.load("vary").template_notebook, as_version=4)
    values = {"x": 4.25, "k": 3, "k_times_3": 9}
    nb = render_parameters(template, values, student="alice")
    expected = rendered_fingerprint(template, values)
    original = nb.cells[2].source
    for retouched in (original + "  # alice's", original + "\n0\n", original.replace("4.25", "4.250"),
                      original.replace("4.25", "(425e-2)"), original.replace("X = ", "X=") + "\n\n\n",
                      "'''my numbers'''\n" + original):
        nb.cells[2].source = retouched
        assert data_fingerprint(nb, template) == expected, retouched
    for other in (original.replace("4.25", "4.26"), original + "\nY = 1", "X = (", ""):
        nb.cells[2].source = other
        assert data_fingerprint(nb, template) != expected, other
    # Keyword arguments in another order and dict entries in another order are the same values.
    from grader.course.per_student import cell_values

    assert cell_values("env = make('FrozenLake-v1', is_slippery=True, map_name='4x4')") == \
        cell_values("env = make('FrozenLake-v1', map_name='4x4', is_slippery=True)")
    assert cell_values("P = {'a': [1, 2], 'b': -1}") == cell_values("P = {'b': -1.0, 'a': (1, 2.0)}")
    assert cell_values("A = 1\nB = 2") == cell_values("B = 2\nA = 1") != cell_values("A = 2\nB = 1")
    assert cell_values("x = 1\nx = 2") != cell_values("x = 2\nx = 1")  # the order of redefinitions counts
