"""``rlgrade release``: the student bundle, and the leak check that refuses private material."""

from __future__ import annotations

import ast
import importlib.metadata
import json
import shutil
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell

from grader.authoring.scaffold import new_assignment
from grader.core.errors import UsageError
from grader.course.config import Course
from grader.release.bundle import MARKER_FILE, ReleaseLeakError, release_assignment
from grader.student.check import check_notebook

REPO = Path(__file__).resolve().parents[2]


def course_copy(tmp_path: Path, name: str) -> Course:
    root = tmp_path / "course"
    for part in ("assignments", "reference_solutions"):
        shutil.copytree(REPO / part / name, root / part / name, ignore=shutil.ignore_patterns("__pycache__"))
    return Course(root)


def function_source(path: Path, name: str) -> str:
    text = path.read_text()
    node = next(n for n in ast.parse(text).body if getattr(n, "name", None) == name)
    return ast.get_source_segment(text, node) or ""


@pytest.mark.parametrize("name", Course(REPO).assignment_names())
def test_every_course_assignment_releases_cleanly(name, tmp_path):
    assignment = Course(REPO).load(name)
    out = tmp_path / "bundle"
    report = release_assignment(assignment, out)
    assert report.ok, report.leaks
    assert {f"{name}.ipynb", "README.md", "requirements.txt", f"assignments/{name}/assignment.toml",
            f"assignments/{name}/checks.py"} <= set(report.files)
    # The bundle is a course of its own, without anything private in it.
    bundled = Course(out).load(name)
    assert bundled.hidden_checks_file is None and bundled.reference_file is None
    assert bundled.solution_notebook is None
    assert not list(out.rglob("hidden_checks.py")) and not list(out.rglob("reference.py"))
    assert not list(out.rglob("*_solution.ipynb"))
    # Nor the evaluation secret: a student's copy evaluates on other (public) episodes.
    assert assignment.evaluation_secret and bundled.evaluation_secret is None
    assert not any(assignment.evaluation_secret in f.read_text(errors="replace") for f in out.rglob("*") if f.is_file())
    manifest = json.loads((out / MARKER_FILE).read_text())
    assert manifest["assignment"] == name and set(manifest["files"]) == set(report.files)


def test_requirements_pin_the_grading_environment(tmp_path):
    report = release_assignment(Course(REPO).load("a1_math"), tmp_path / "b")
    pins = (report.out_dir / "requirements.txt").read_text()
    assert "torch" not in pins  # a1 needs numpy only
    assert f"numpy=={importlib.metadata.version('numpy')}\n" in pins
    assert f"gymnasium=={importlib.metadata.version('gymnasium')}\n" in pins
    assert "ipykernel==" in pins and "Python 3." in pins
    # rlgrade comes from the bundle's own wheel, at a version no package index can have (a local label).
    assert "--find-links wheels\n" in pins and f"rlgrade=={report.wheel_version}\n" in pins
    assert "+r" in report.wheel_version
    wheel = report.out_dir / "wheels" / f"rlgrade-{report.wheel_version}-py3-none-any.whl"
    assert wheel.is_file() and f"wheels/{wheel.name}" in report.files
    readme = (report.out_dir / "README.md").read_text()
    assert "rlgrade check a1_math.ipynb" in readme and "rlgrade submit a1_math.ipynb" in readme
    assert "macOS and Windows" in readme and "--skip-training" not in readme  # a1 trains nothing
    assert "pip install torch" not in readme


def test_torch_is_pinned_where_the_assignment_uses_it(tmp_path):
    report = release_assignment(Course(REPO).load("a2_cem_qlearning"), tmp_path / "b")
    pins = (report.out_dir / "requirements.txt").read_text()
    assert "\ntorch==2.13.0\n" in pins
    readme = (report.out_dir / "README.md").read_text()
    assert "--index-url https://download.pytorch.org/whl/cpu" in readme  # the CPU build on Linux
    assert "rlgrade check a2_cem_qlearning.ipynb --skip-training" in readme


def test_the_public_assignment_toml_names_nothing_private(tmp_path):
    report = release_assignment(Course(REPO).load("a2_cem_qlearning"), tmp_path / "b")
    public = (report.out_dir / "assignments" / "a2_cem_qlearning" / "assignment.toml").read_text()
    original = (REPO / "assignments" / "a2_cem_qlearning" / "assignment.toml").read_text()
    assert "reference_solutions" in original and "hidden_checks" in original
    assert "reference_solutions" not in public and "hidden_checks.py" not in public and "calibrat" not in public
    bundle = Course(report.out_dir).load("a2_cem_qlearning")  # what `rlgrade check` loads
    assert [c.name for c in bundle.checks] == [c.name for c in Course(REPO).load("a2_cem_qlearning").checks]


def _refused(assignment, out: Path) -> ReleaseLeakError:
    with pytest.raises(ReleaseLeakError) as info:
        release_assignment(assignment, out)
    assert not out.exists()  # nothing is written when the bundle leaks
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]  # no staging left
    return info.value


def test_reference_function_appended_to_checks_is_a_leak(tmp_path):
    course = course_copy(tmp_path, "a1_math")
    assignment = course.load("a1_math")
    with assignment.public_checks_file.open("a") as f:
        f.write("\n\n" + function_source(assignment.reference_file, "returns_to_go") + "\n")
    error = _refused(assignment, tmp_path / "out")
    (leak,) = error.report.leaks
    assert leak.file == "assignments/a1_math/checks.py"
    assert "reference.py: function returns_to_go" in leak.origin
    assert "returns_to_go" in error.message and "checks.py" in error.message


def test_reference_function_pasted_into_the_template_is_a_leak(tmp_path):
    course = course_copy(tmp_path, "a1_math")
    assignment = course.load("a1_math")
    nb = nbformat.read(str(assignment.template_notebook), as_version=4)
    nb.cells.append(new_code_cell(function_source(assignment.reference_file, "value_iteration"), id="pasted"))
    nbformat.write(nb, str(assignment.template_notebook))
    leaks = _refused(assignment, tmp_path / "out").report.leaks
    assert {x.file for x in leaks} == {"a1_math.ipynb"}
    assert any(x.origin == "reference.py: function value_iteration (8 of 8 lines)" for x in leaks)


def test_one_solution_line_in_the_template_is_a_leak(tmp_path):
    course = course_copy(tmp_path, "a1_math")
    assignment = course.load("a1_math")
    nb = nbformat.read(str(assignment.template_notebook), as_version=4)
    cell = next(c for c in nb.cells if "G0_value" in c.source)
    cell.source = "G0_value = discounted_return(rewards_q1, gamma_q1)  "
    nbformat.write(nb, str(assignment.template_notebook))
    (leak,) = _refused(assignment, tmp_path / "out").report.leaks
    assert leak.snippet == "G0_value = discounted_return(rewards_q1, gamma_q1)" and "solution region" in leak.origin


def test_hidden_check_copied_into_public_checks_is_a_leak(tmp_path):
    course = course_copy(tmp_path, "a1_math")
    assignment = course.load("a1_math")
    with assignment.public_checks_file.open("a") as f:
        f.write("\n\n" + function_source(assignment.hidden_checks_file, "check_q4_maze") + "\n")
    (leak,) = _refused(assignment, tmp_path / "out").report.leaks
    assert "hidden_checks.py: function check_q4_maze" in leak.origin


def test_hidden_tests_in_a_data_file_are_a_leak(tmp_path):
    root = tmp_path / "course"
    new_assignment(root, "a9")
    solution = root / "reference_solutions/a9/a9_solution.ipynb"
    nb = nbformat.read(str(solution), as_version=4)
    nb.cells.append(new_code_cell("assert discounted_return([1.0], 0.5) == 1.0\n### BEGIN HIDDEN TESTS\n"
                                  "assert discounted_return([2.0, 4.0], 0.25) == 3.0\n### END HIDDEN TESTS",
                                  id="tests"))
    nbformat.write(nb, str(solution))
    from grader.authoring.strip_solutions import write_template

    write_template(solution, root / "assignments/a9/a9.ipynb")
    (root / "assignments/a9/notes.txt").write_text("assert discounted_return([2.0, 4.0], 0.25) == 3.0\n")
    toml = root / "assignments/a9/assignment.toml"
    toml.write_text(toml.read_text().replace("# [files]", '[files]\ndata = ["notes.txt"]\n# old:'))
    leaks = _refused(Course(root).load("a9"), tmp_path / "out").report.leaks
    assert {x.file for x in leaks} == {"notes.txt", "assignments/a9/notes.txt"}
    assert all("hidden tests region" in x.origin for x in leaks)


def test_scaffolded_bundle_works_for_students(tmp_path):
    root = tmp_path / "course"
    new_assignment(root, "a9")
    (root / "assignments/a9/data.bin").write_bytes(b"\0\1\2")
    toml = root / "assignments/a9/assignment.toml"
    toml.write_text(toml.read_text().replace("# [files]", '[files]\ndata = ["data.bin"]\n# old:'))
    report = release_assignment(Course(root).load("a9"), tmp_path / "bundle")
    assert any("data.bin is a binary file" in n for n in report.notes)
    assert (report.out_dir / "data.bin").read_bytes() == b"\0\1\2"
    # A student who solved it checks it from inside the bundle: the public checks pass.
    answer = report.out_dir / "a9.ipynb"
    shutil.copyfile(root / "reference_solutions/a9/a9_solution.ipynb", answer)
    result = check_notebook(answer, Course(report.out_dir))
    assert [(t.name, t.status) for t in result.tests] == [("q1_small_cases", "passed")]


def test_release_replaces_an_earlier_release_but_nothing_else(tmp_path):
    assignment = Course(REPO).load("a1_math")
    out = tmp_path / "bundle"
    release_assignment(assignment, out)
    (out / "stale.txt").write_text("old")
    release_assignment(assignment, out)
    assert not (out / "stale.txt").exists()
    other = tmp_path / "mine"
    other.mkdir()
    (other / "thesis.tex").write_text("precious")
    with pytest.raises(UsageError, match="does not hold a release"):
        release_assignment(assignment, other)
    assert (other / "thesis.tex").read_text() == "precious"


# --------------------------------------------------------------------- equivalent code (not copied lines)

# The three pieces of near-solution code the public checks once shipped (before this check existed).
A1_TRANSPOSED_EVALUATION = '''
def _transposed_evaluation(P, R, policy, gamma):
    p_pi = np.einsum("sa,sat->st", policy, P)
    return np.linalg.solve(np.eye(len(R)) - gamma * p_pi.T, np.sum(policy * R, axis=1))
'''
A1_SOFTMAX_HINT = '''
def _softmax(logits):
    z = np.asarray(logits, dtype=float)
    e = np.exp(z - z.max())
    return e / e.sum()


def check_q9_hint(ctx):
    for logits, a in (([0.0, 0.0, 0.0], 0), ([1.0, 2.0, 3.0], 2)):
        probs = _softmax(logits)
        expected = np.eye(len(logits))[a] - probs
        ctx.expect_close(ctx.student.call("grad_log_softmax", np.array(logits), a), expected, what="q9")
'''
A2_OPTIMAL_TAXI_ACTIONS = '''
def _optimal_taxi_actions():
    model = _taxi_table()
    value = np.zeros(model.n_states)
    for _ in range(500):
        q = model.reward + 0.99 * np.where(model.terminal, 0.0, value[model.next_state])
        new = q.max(axis=1)
        if np.max(np.abs(new - value)) < 1e-10:
            break
        value = new
    return q.argmax(axis=1)
'''
# A student-proof disguise of the reference's policy evaluation: every name changed, statements merged.
RENAMED_POLICY_EVALUATION = '''
def _bellman_hint(trans, rew, pol, disc):
    trans, rew, pol = (np.asarray(m, dtype=float) for m in (trans, rew, pol))
    return np.linalg.solve(np.eye(len(np.sum(pol * rew, axis=1))) - disc * np.einsum("sa,sat->st", pol, trans),
                           np.sum(pol * rew, axis=1))
'''
RENAMED_BANDIT_ESTIMATE = '''
def _estimate(z, picked, paid):
    weights = np.exp(z - z.max(axis=-1, keepdims=True))
    p = weights / weights.sum(axis=-1, keepdims=True)
    hot = np.eye(p.size)[np.asarray(picked, dtype=int)]
    return np.mean(np.asarray(paid, dtype=float)[:, None] * (hot - p), axis=0)
'''


def two_assignment_course(tmp_path: Path, *names: str) -> Course:
    root = tmp_path / "course"
    for name in names:
        for part in ("assignments", "reference_solutions"):
            shutil.copytree(REPO / part / name, root / part / name, ignore=shutil.ignore_patterns("__pycache__"))
    return Course(root)


def _plant(assignment, code: str) -> None:
    with assignment.public_checks_file.open("a") as f:
        f.write("\n" + code)


SOFTMAX_ANSWERS = ("function softmax:", "function grad_log_softmax:", "function reinforce_bandit_estimate:")


@pytest.mark.parametrize(("code", "public", "private"), [
    (A1_TRANSPOSED_EVALUATION, "_transposed_evaluation", ("function policy_evaluation:",)),
    (A1_SOFTMAX_HINT, "_softmax", SOFTMAX_ANSWERS),
    (A1_SOFTMAX_HINT, "check_q9_hint", SOFTMAX_ANSWERS),
    (RENAMED_POLICY_EVALUATION, "_bellman_hint", ("function policy_evaluation:",)),
    (RENAMED_BANDIT_ESTIMATE, "_estimate", ("function reinforce_bandit_estimate:",)),
])
def test_equivalent_code_in_the_public_checks_is_a_leak(tmp_path, code, public, private):
    assignment = course_copy(tmp_path, "a1_math").load("a1_math")
    _plant(assignment, code)
    error = _refused(assignment, tmp_path / "out")
    found = [x for x in error.report.leaks if "equivalent code" in x.origin]
    # Each planted function is reported with the answer it reproduces (the largest one, for nested answers).
    assert any(f"def {public}(" in x.snippet and any(p in x.origin for p in private) for x in found), \
        [str(x) for x in error.report.leaks]
    assert "alike once names, constants and local variables are normalised" in error.message  # side by side


def test_another_assignments_answer_in_the_public_checks_is_a_leak(tmp_path):
    # a2's public checks once carried value iteration: the answer to a1's question 6.
    course = two_assignment_course(tmp_path, "a1_math", "a2_cem_qlearning")
    assignment = course.load("a2_cem_qlearning")
    _plant(assignment, A2_OPTIMAL_TAXI_ACTIONS)
    error = _refused(assignment, tmp_path / "out")
    (leak,) = error.report.leaks
    assert "_optimal_taxi_actions" in leak.snippet
    assert "reference_solutions/a1_math/reference.py: function value_iteration" in leak.origin
    assert "is the same procedure as" in str(leak)
