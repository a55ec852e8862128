"""The red team's copy-detection evasions (issue 23, B3), end to end on real notebooks.

1. alice's code pasted with a ``0`` statement after every statement (an :mod:`ast` transform) was in no
   similarity pair: the normal form drops no-op statements.
2. alice and 11 students pasting her code: "No pair of submissions is above the similarity threshold"
   (their fingerprints were shared too widely to count): they are now one group sharing one source,
   in the class report. An honest class (independent solutions of the same template, sharing the
   lecture's idioms) forms no group.
3. One trailing comment in one data cell of alice's notebook, handed in by dave, hid that it held alice's
   numbers (the cells were restored to dave's and his answers were right): data cells now compare by value.

The notebooks are written to files and read back by the batch's own functions
(:func:`grader.outputs.similarity.collect_solution_code`, :func:`template_code`), compared and rendered into
the class report as ``rlgrade grade`` does; the data-cell case is graded in the sandbox.
"""

from __future__ import annotations

import ast
import random
from pathlib import Path

import nbformat
import pytest
from conftest import build_course, make_notebook
from vary_course import build_vary_course

from grader.core.results import SubmissionResult
from grader.course.config import Course
from grader.course.parameters import ParameterSource
from grader.course.per_student import render_parameters
from grader.outputs.copies import class_parameters
from grader.outputs.report import write_class_report
from grader.outputs.similarity import collect_solution_code, compare, find_similar, template_code
from grader.records.gradebook import Gradebook

TEMPLATE_CELLS = [
    ("markdown", "# Returns and actions"),
    "import numpy as np",
    'def discounted_returns(rewards, gamma):\n    """The discounted return of every step."""\n'
    "    # YOUR CODE HERE\n    raise NotImplementedError",
    "def greedy_action(q_values, state):\n    # YOUR CODE HERE\n    raise NotImplementedError",
    "def running_mean(values, window):\n    # YOUR CODE HERE\n    raise NotImplementedError",
]

# Three independent ways to write each function, as students write them.
VARIANTS = {
    "discounted_returns": [
        '''def discounted_returns(rewards, gamma):
    """The discounted return of every step."""
    returns = np.zeros(len(rewards))
    running = 0.0
    for t in reversed(range(len(rewards))):
        running = rewards[t] + gamma * running
        returns[t] = running
    return returns''',
        '''def discounted_returns(rewards, gamma):
    """The discounted return of every step."""
    powers = gamma ** np.arange(len(rewards))
    return np.array([np.sum(powers[: len(rewards) - t] * np.asarray(rewards[t:])) for t in range(len(rewards))])''',
        '''def discounted_returns(rewards, gamma):
    """The discounted return of every step."""
    out = []
    g = 0
    for r in rewards[::-1]:
        g = g * gamma + r
        out.append(g)
    out.reverse()
    return np.array(out, dtype=float)''',
    ],
    "greedy_action": [
        '''def greedy_action(q_values, state):
    best = None
    best_value = -float("inf")
    for action, value in enumerate(q_values[state]):
        if value > best_value:
            best, best_value = action, value
    return best''',
        '''def greedy_action(q_values, state):
    return int(np.argmax(q_values[state]))''',
        '''def greedy_action(q_values, state):
    row = list(q_values[state])
    return row.index(max(row))''',
    ],
    "running_mean": [
        '''def running_mean(values, window):
    kernel = np.ones(window) / window
    return np.convolve(values, kernel, mode="valid")''',
        '''def running_mean(values, window):
    sums = np.cumsum(np.insert(values, 0, 0.0))
    return (sums[window:] - sums[:-window]) / window''',
        '''def running_mean(values, window):
    means = []
    for i in range(len(values) - window + 1):
        chunk = values[i:i + window]
        means.append(sum(chunk) / window)
    return np.array(means)''',
    ],
}

# What the lecture showed and most students type in as it was (not part of the template).
LECTURE = '''rng = np.random.default_rng(0)
rewards = rng.normal(size=100)
returns = discounted_returns(rewards, 0.99)
q_table = rng.normal(size=(16, 4))
actions = [greedy_action(q_table, s) for s in range(16)]
print("first returns", returns[:5], "actions", actions, "smoothed", running_mean(rewards, 10)[:5])'''


def own_code(rng: random.Random) -> str:
    """A student's own exploration cell: code nobody else wrote."""
    words = [f"{rng.choice('abcdefghij')}{rng.randrange(100)}" for _ in range(12)]
    lines = []
    for _ in range(18):
        a, b, c = rng.sample(words, 3)
        shape = rng.randrange(4)
        if shape == 0:
            lines.append(f"{a} = {b} {rng.choice('+-*')} {rng.randrange(100)}")
        elif shape == 1:
            lines.append(f"for {a} in range({rng.randrange(2, 9)}):\n    {c} = {b} * {a}")
        elif shape == 2:
            lines.append(f"if {a} > {b}:\n    {c} = [{a}, {b}, {rng.randrange(9)}]")
        else:
            lines.append(f"{a} = np.{rng.choice(['sum', 'mean', 'max', 'std'])}([{b}, {c}])")
    return "\n".join(f"{w} = {rng.randrange(50)}" for w in words) + "\n" + "\n".join(lines)


def solution_cells(choice: tuple[int, int, int], rng: random.Random) -> list:
    return [TEMPLATE_CELLS[0], TEMPLATE_CELLS[1],
            *(VARIANTS[name][i] for name, i in zip(VARIANTS, choice, strict=True)), LECTURE, own_code(rng)]


class _Pad(ast.NodeTransformer):
    """The red team's transform: a ``0`` statement after every statement, at every level."""

    def generic_visit(self, node: ast.AST) -> ast.AST:
        super().generic_visit(node)
        for name in ("body", "orelse", "finalbody"):
            stmts = getattr(node, name, None)
            if isinstance(stmts, list) and stmts and isinstance(stmts[0], ast.stmt):
                setattr(node, name, [s for stmt in stmts for s in (stmt, ast.Expr(ast.Constant(0)))])
        return node


def pad(source: str) -> str:
    return ast.unparse(ast.fix_missing_locations(_Pad().visit(ast.parse(source))))


def write(folder: Path, name: str, cells: list) -> Path:
    path = folder / f"{name}.ipynb"
    make_notebook(cells, path)
    return path


@pytest.fixture
def template(tmp_path: Path) -> Path:
    return write(tmp_path, "template", TEMPLATE_CELLS)


def honest_class(folder: Path, count: int = 27) -> dict[str, Path]:
    """``count`` students, no two with the same three choices of how to write the functions."""
    rng = random.Random(23)
    combos = [(i % 3, (i // 3) % 3, (i // 9) % 3) for i in range(count)]
    return {f"h{i:02d}": write(folder, f"h{i:02d}", solution_cells(combo, rng)) for i, combo in enumerate(combos)}


def class_report(tmp_path: Path, notebooks: dict[str, Path], template: Path) -> str:
    """The class report of these submissions, as the batch writes it (every result graded, score 1)."""
    demo = Course(build_course(tmp_path / "course")).load("demo")
    with Gradebook(tmp_path / "g.db") as book:
        for student in notebooks:
            book.record(SubmissionResult("demo", demo.version, student, f"{student}.ipynb", student.ljust(64, "0"),
                                         "graded"))
        code = collect_solution_code(notebooks, template)
        return write_class_report(book, demo, tmp_path, code, template=template_code(template)).read_text()


def test_padding_every_statement_with_a_no_op_is_still_a_pair(tmp_path: Path, template: Path) -> None:
    notebooks = honest_class(tmp_path, 9)
    rng = random.Random(1)
    alice = solution_cells((0, 0, 0), rng)
    notebooks["alice"] = write(tmp_path, "alice", alice)
    padded = [cell if isinstance(cell, tuple) else pad(cell) for cell in alice]
    assert "0\n" in padded[2] and padded[2] != alice[2]
    notebooks["mallory"] = write(tmp_path, "mallory", padded)
    code = collect_solution_code(notebooks, template)
    pairs = find_similar(code, template_code(template))
    copied = [p for p in pairs if {p.a, p.b} == {"alice", "mallory"}]
    assert copied and copied[0].similarity >= 0.9, pairs
    # The shared fragments point at real lines of each side's code.
    for frag in copied[0].fragments:
        assert code["mallory"].splitlines()[frag.b_lines[0] - 1: frag.b_lines[1]] == frag.b_text.splitlines()
        assert code["alice"].splitlines()[frag.a_lines[0] - 1: frag.a_lines[1]] == frag.a_text.splitlines()
    assert any("0" in frag.b_text.splitlines() for frag in copied[0].fragments)  # the padding is in what is shown


def test_a_group_pasting_one_source_is_one_cluster_in_the_report(tmp_path: Path, template: Path) -> None:
    notebooks = honest_class(tmp_path)
    alice = solution_cells((0, 0, 0), random.Random(2))
    notebooks["alice"] = write(tmp_path, "alice", alice)
    for i in range(11):
        # Pasted as it is, padded, or with one own cell added: each still alice's code.
        cells = alice if i % 3 == 0 else [c if isinstance(c, tuple) else pad(c) for c in alice] if i % 3 == 1 \
            else [*alice, f"print('mine', {i})"]
        notebooks[f"paste{i:02d}"] = write(tmp_path, f"paste{i:02d}", cells)
    group = {"alice", *(f"paste{i:02d}" for i in range(11))}
    code = collect_solution_code(notebooks, template)
    found = compare(code, template_code(template))
    # Twelve holders of every fingerprint is more than max_shared (10): in no pair, as the red team found ...
    assert not [p for p in found.pairs if p.a in group and p.b in group]
    # ... but one cluster, alice's, with every member and the lines of alice's code they hold.
    (cluster,) = found.clusters
    assert set(cluster.members) == group and cluster.source in group
    assert all(value >= 0.9 for _, value in cluster.similarity)
    lines = code[cluster.source].splitlines()
    assert cluster.shared and all(lines[s.lines[0] - 1: s.lines[1]] == s.text.splitlines() for s in cluster.shared)
    assert any("running = rewards[t] + gamma * running" in s.text for s in cluster.shared)
    page = class_report(tmp_path, notebooks, template)
    assert f"12 submissions around {cluster.source}" in page
    assert "Groups sharing one source (1 group)" in page


def test_an_honest_class_forms_no_cluster(tmp_path: Path, template: Path) -> None:
    notebooks = honest_class(tmp_path)
    code = collect_solution_code(notebooks, template)
    # Everyone typed in the lecture's code and many wrote a function the same way: shared, but not a group.
    assert sum("np.random.default_rng(0)" in c for c in code.values()) == len(notebooks)
    found = compare(code, template_code(template))
    assert found.clusters == []
    page = class_report(tmp_path, notebooks, template)
    assert "Groups sharing one source" not in page


# --------------------------------------------------------------------- data cells


def rendered_solution(course: Course, student: str) -> nbformat.NotebookNode:
    """The solution in ``student``'s own notebook, as they would hand it in."""
    assignment = course.load("vary")
    nb = render_parameters(nbformat.read(assignment.solution_notebook, as_version=4),
                           ParameterSource(assignment).draw(student), student=student)
    for cell in nb.cells:
        cell.source = "\n".join(line for line in cell.source.splitlines() if "### " not in line)
    return nb


@pytest.fixture(scope="module")
def vary(tmp_path_factory: pytest.TempPathFactory) -> Course:
    return build_vary_course(tmp_path_factory.mktemp("evasion") / "course")


@pytest.mark.parametrize("retouch", [
    lambda s: s + "  # alice's",
    lambda s: s.replace("X = ", "X = (") + ")\n0",
    lambda s: s.replace("X = ", "X  =  ") + "0" + "\n\n",
])
def test_a_retouched_data_cell_of_another_student_is_still_theirs(vary: Course, retouch) -> None:
    from grader.engine.grading import AssignmentGrader

    alice = rendered_solution(vary, "alice")
    data = next(c for c in alice.cells if c.source.lstrip().startswith("# Your number"))
    data.source = retouch(data.source)
    given = nbformat.writes(alice).encode()
    assignment = vary.load("vary")
    with AssignmentGrader(assignment) as grader:
        result = grader.grade_bytes(given, "alice.ipynb", "dave")
        # alice's notebook says whose it is: graded as it is, so alice's answer is wrong for dave.
        assert result.parameters["data_cells"] == "another student's"
        assert result.parameters["data_cells_of"] == "alice"
        assert {t.name: t.score for t in result.tests} == {"example": 1.0, "answer": 0.0}
        # With the notebook's own record of whose it is removed, the cells are restored to dave's, and the
        # copy check still sees alice's numbers in them.
        del alice.metadata["rlgrade"]["student"]
        anonymous = grader.grade_bytes(nbformat.writes(alice).encode(), "mine.ipynb", "dave")
    assert anonymous.parameters["data_cells"] == "edited"
    known = class_parameters(assignment, ["alice", "bob", "carol", "dave"])
    (match,) = known.matches("dave", anonymous.parameters)
    assert match.other == "alice" and "data cells" in match.evidence
