"""Tests for grader.authoring.strip_solutions: generating the student template from a solution."""

from __future__ import annotations

import json
import shutil
import stat
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook, new_output, new_raw_cell
from nbformat.validator import iter_validate

from grader.authoring.strip_solutions import make_template, template_is_current, write_template
from grader.core.errors import ConfigError
from grader.course.notebook import read_notebook

FILES = Path(__file__).parents[1] / "files" / "notebooks"
SOLUTION = FILES / "solution.ipynb"
TEMPLATE = FILES / "template.ipynb"


def code(source: str, **kwargs: object) -> str:
    """Template source of a one-cell code notebook."""
    return make_template(new_notebook(cells=[new_code_cell(source, **kwargs)])).cells[0].source


def markdown(source: str) -> str:
    return make_template(new_notebook(cells=[new_markdown_cell(source)])).cells[0].source


def marker_error(nb: nbformat.NotebookNode) -> str:
    with pytest.raises(ConfigError) as info:
        make_template(nb)
    return str(info.value)


# --- code cells -----------------------------------------------------------------------------


def test_indented_solution_becomes_stub_at_marker_indentation() -> None:
    source = (
        "def policy(state):\n"
        "    ### BEGIN SOLUTION\n"
        "    q = Q[state]\n"
        "    return int(q.argmax())\n"
        "    ### END SOLUTION\n"
    )
    assert code(source) == "def policy(state):\n    # YOUR CODE HERE\n    raise NotImplementedError()\n"


def test_top_level_solution_and_surrounding_code_is_kept() -> None:
    source = "import numpy as np\n### BEGIN SOLUTION\nx = np.zeros(3)\n### END SOLUTION\nprint(x)"
    assert code(source) == "import numpy as np\n# YOUR CODE HERE\nraise NotImplementedError()\nprint(x)"


def test_whole_cell_solution_without_trailing_newline() -> None:
    assert code("### BEGIN SOLUTION\nanswer = 42\n### END SOLUTION") == "# YOUR CODE HERE\nraise NotImplementedError()"


def test_several_regions_in_one_cell() -> None:
    source = (
        "class Agent:\n"
        "    def act(self, obs):\n"
        "        ### BEGIN SOLUTION\n"
        "        return 0\n"
        "        ### END SOLUTION\n"
        "\n"
        "    def learn(self, batch):\n"
        "        \t### BEGIN SOLUTION\n"
        "        pass\n"
        "        ### END SOLUTION"
    )
    assert code(source) == (
        "class Agent:\n"
        "    def act(self, obs):\n"
        "        # YOUR CODE HERE\n"
        "        raise NotImplementedError()\n"
        "\n"
        "    def learn(self, batch):\n"
        "        \t# YOUR CODE HERE\n"
        "        \traise NotImplementedError()"
    )


def test_markers_with_trailing_whitespace_still_match() -> None:
    assert code("### BEGIN SOLUTION   \nx = 1\n  ### END SOLUTION\t") == "# YOUR CODE HERE\nraise NotImplementedError()"


def test_crlf_sources_keep_their_line_endings() -> None:
    source = "a = 1\r\n    ### BEGIN SOLUTION\r\n    b = 2\r\n    ### END SOLUTION\r\nc = 3"
    assert code(source) == "a = 1\r\n    # YOUR CODE HERE\r\n    raise NotImplementedError()\r\nc = 3"


def test_line_separator_inside_a_string_is_not_a_line_break() -> None:
    source = 's = "a\u2028b"\n### BEGIN SOLUTION\nx = 1\n### END SOLUTION'
    assert code(source) == 's = "a\u2028b"\n# YOUR CODE HERE\nraise NotImplementedError()'


def test_code_without_markers_is_unchanged() -> None:
    source = "# we end solution of the ODE here\nprint('### BEGIN SOLUTION is in a string')\n"
    assert code(source) == source


def test_hidden_tests_are_removed_entirely() -> None:
    source = (
        "assert f(0) == 0\n"
        "### BEGIN HIDDEN TESTS\n"
        "assert f(1) == 1\n"
        "### END HIDDEN TESTS\n"
        "assert f(2) == 4\n"
    )
    assert code(source) == "assert f(0) == 0\nassert f(2) == 4\n"


def test_hidden_tests_and_solution_in_the_same_cell() -> None:
    source = "### BEGIN SOLUTION\nx = 1\n### END SOLUTION\n### BEGIN HIDDEN TESTS\nassert x == 1\n### END HIDDEN TESTS"
    assert code(source) == "# YOUR CODE HERE\nraise NotImplementedError()"


def test_list_source_is_accepted() -> None:
    nb = new_notebook(cells=[new_code_cell()])
    nb.cells[0].source = ["### BEGIN SOLUTION\n", "x = 1\n", "### END SOLUTION\n"]
    assert make_template(nb).cells[0].source == "# YOUR CODE HERE\nraise NotImplementedError()\n"


# --- markdown and raw cells ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("begin", "end"),
    [("### BEGIN SOLUTION", "### END SOLUTION"), ("<!-- BEGIN SOLUTION -->", "<!-- END SOLUTION -->")],
)
def test_markdown_answer_is_replaced(begin: str, end: str) -> None:
    source = f"**Q3.** Why is the policy greedy?\n\n{begin}\nBecause argmax.\nAlso because.\n{end}\n\nNext."
    assert markdown(source) == "**Q3.** Why is the policy greedy?\n\nYOUR ANSWER HERE\n\nNext."


def test_markdown_hidden_region_is_removed() -> None:
    assert markdown("A\n### BEGIN HIDDEN TESTS\nsecret\n### END HIDDEN TESTS\nB") == "A\nB"


def test_raw_cells_follow_the_markdown_rules() -> None:
    nb = new_notebook(cells=[new_raw_cell("<!-- BEGIN SOLUTION -->\nsecret\n<!-- END SOLUTION -->")])
    assert make_template(nb).cells[0].source == "YOUR ANSWER HERE"


def test_html_comment_markers_in_code_are_rejected_not_published() -> None:
    # HTML comments are markdown markers; in a code cell they would leave the solution in the template.
    with pytest.raises(ConfigError, match="looks like a marker"):
        code("<!-- BEGIN SOLUTION -->\nx = 1\n<!-- END SOLUTION -->")


# --- whole notebooks ---------------------------------------------------------------------------


def test_solution_fixture_becomes_the_expected_template() -> None:
    solution, _ = read_notebook(SOLUTION)
    template = make_template(solution)
    expected, _ = read_notebook(TEMPLATE)
    assert template == expected
    assert [c.id for c in template.cells] == ["intro", "imports", "q1-answer", "q2-answer", "q1-tests"]
    assert "instructor-check" not in {c.id for c in template.cells}
    assert "total" not in json.dumps(template)
    assert "1.5) < 1e-9" not in json.dumps(template)


def test_make_template_does_not_modify_its_input() -> None:
    solution, _ = read_notebook(SOLUTION)
    before = nbformat.writes(solution)
    template = make_template(solution)
    assert nbformat.writes(solution) == before
    template.cells[0].metadata["changed"] = True
    template.metadata["changed"] = True
    assert "changed" not in solution.cells[0].metadata
    assert "changed" not in solution.metadata


def test_outputs_and_execution_counts_are_cleared() -> None:
    solution, _ = read_notebook(SOLUTION)
    assert any(c.get("outputs") for c in solution.cells)
    template = make_template(solution)
    for cell in template.cells:
        if cell.cell_type == "code":
            assert cell.outputs == []
            assert cell.execution_count is None


def test_solution_only_cells_are_dropped() -> None:
    nb = new_notebook(
        cells=[
            new_code_cell("a", id="a"),
            new_code_cell("b", id="b", metadata={"tags": ["solution-only"]}),
            new_markdown_cell("c", id="c", metadata={"tags": ["x", "solution-only"]}),
            new_code_cell("d", id="d", metadata={"tags": ["solution"]}),
        ]
    )
    assert [c.id for c in make_template(nb).cells] == ["a", "d"]


def test_metadata_is_kept_except_private_keys() -> None:
    solution, _ = read_notebook(SOLUTION)
    template = make_template(solution)
    assert "rlgrade_private" in solution.metadata
    assert "rlgrade_private" not in template.metadata
    assert template.metadata.kernelspec == solution.metadata.kernelspec
    answer = next(c for c in template.cells if c.id == "q1-answer")
    assert answer.metadata == {"tags": ["answer"]}
    tests = next(c for c in template.cells if c.id == "q1-tests")
    assert tests.metadata == {"tags": ["locked"]}


def test_template_is_a_valid_notebook_and_idempotent() -> None:
    solution, _ = read_notebook(SOLUTION)
    template = make_template(solution)
    assert next(iter_validate(template), None) is None
    assert make_template(template) == template


def test_attachments_in_markdown_are_kept() -> None:
    cell = new_markdown_cell("![img](attachment:a.png)", attachments={"a.png": {"image/png": "iVBOR"}})
    template = make_template(new_notebook(cells=[cell]))
    assert template.cells[0].attachments == {"a.png": {"image/png": "iVBOR"}}


def test_big_outputs_are_not_copied_into_the_template() -> None:
    big = new_output("stream", name="stdout", text="x" * 10_000_000)
    nb = new_notebook(cells=[new_code_cell("train()", outputs=[big], execution_count=1)])
    assert make_template(nb).cells[0].outputs == []


# --- marker errors ----------------------------------------------------------------------------------


def notebook_with(source: str, *, cell_type: str = "code") -> nbformat.NotebookNode:
    make = new_code_cell if cell_type == "code" else new_markdown_cell
    return new_notebook(cells=[new_markdown_cell("intro"), make(source, id="the-cell")])


@pytest.mark.parametrize(
    ("source", "line", "fragment"),
    [
        ("x = 1\n### END SOLUTION", 2, "no matching `### BEGIN SOLUTION`"),
        ("### BEGIN SOLUTION\nx = 1", 1, "never closed"),
        ("### BEGIN SOLUTION\n### BEGIN SOLUTION\nx\n### END SOLUTION\n### END SOLUTION", 2, "nested"),
        ("### BEGIN SOLUTION\n### BEGIN HIDDEN TESTS\nx\n### END HIDDEN TESTS\n### END SOLUTION", 2, "nested"),
        ("### BEGIN SOLUTION\nx\n### END HIDDEN TESTS", 3, "no matching `### BEGIN HIDDEN TESTS`"),
        ("### BEGIN HIDDEN TESTS\nx\n### END SOLUTION", 3, "open region is hidden tests"),
        ("## BEGIN SOLUTION\nx\n## END SOLUTION", 1, "looks like a marker"),
        ("### begin solution\nx\n### end solution", 1, "case-sensitive"),
        ("### BEGIN SOLUTION\nx\n### END SOLUTIONS", 3, "looks like a marker"),
        ("#### BEGIN HIDDEN TESTS", 1, "looks like a marker"),
    ],
)
def test_bad_markers_name_cell_and_line(source: str, line: int, fragment: str) -> None:
    message = marker_error(notebook_with(source))
    assert "cell index 1" in message
    assert "'the-cell'" in message
    assert f"line {line}:" in message
    assert fragment in message


def test_bad_markdown_markers_are_errors_too() -> None:
    message = marker_error(notebook_with("<!-- BEGIN SOLUTION -->\nanswer", cell_type="markdown"))
    assert "cell index 1 (markdown cell" in message
    assert "never closed" in message
    assert "looks like a marker" in marker_error(notebook_with("<!--BEGIN SOLUTION-->", cell_type="markdown"))


def test_config_error_exit_code() -> None:
    with pytest.raises(ConfigError) as info:
        make_template(notebook_with("### END SOLUTION"))
    assert info.value.exit_code == 3


# --- files ----------------------------------------------------------------------------------------


def test_committed_template_is_current() -> None:
    assert template_is_current(SOLUTION, TEMPLATE) == (True, "")


def test_write_template_reproduces_the_committed_file_byte_for_byte(tmp_path: Path) -> None:
    first, second = tmp_path / "one" / "template.ipynb", tmp_path / "two.ipynb"
    write_template(SOLUTION, first)
    write_template(SOLUTION, second)
    assert first.read_bytes() == second.read_bytes() == TEMPLATE.read_bytes()
    assert first.read_bytes().endswith(b"}\n")
    assert b"\r\n" not in first.read_bytes()


def test_write_template_makes_a_readable_file(tmp_path: Path) -> None:
    path = tmp_path / "template.ipynb"
    write_template(SOLUTION, path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["template.ipynb"]
    _nb, notes = read_notebook(path)
    assert notes == []


def test_write_template_overwrites(tmp_path: Path) -> None:
    path = tmp_path / "template.ipynb"
    path.write_text("stale", encoding="utf-8")
    write_template(SOLUTION, path)
    assert template_is_current(SOLUTION, path) == (True, "")


def test_bad_markers_leave_no_file_behind(tmp_path: Path) -> None:
    solution = tmp_path / "solution.ipynb"
    nbformat.write(notebook_with("### BEGIN SOLUTION\nx = 1"), solution)
    with pytest.raises(ConfigError, match="never closed"):
        write_template(solution, tmp_path / "template.ipynb")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["solution.ipynb"]


def test_unreadable_solution_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        write_template(tmp_path / "missing.ipynb", tmp_path / "template.ipynb")
    broken = tmp_path / "broken.ipynb"
    broken.write_text("{", encoding="utf-8")
    with pytest.raises(ConfigError, match="truncated"):
        template_is_current(broken, TEMPLATE)


def test_stale_template_shows_a_diff(tmp_path: Path) -> None:
    solution = tmp_path / "solution.ipynb"
    nb, _ = read_notebook(SOLUTION)
    nb.cells[0].source = "# Homework 1: discounted returns\nFill in the functions below."
    nbformat.write(nb, solution)
    ok, diff = template_is_current(solution, TEMPLATE)
    assert not ok
    assert diff.startswith("---")
    assert '-    "# Homework 1: returns\\n",' in diff
    assert '+    "# Homework 1: discounted returns\\n",' in diff
    assert len(diff.splitlines()) <= 41


def test_long_diffs_are_cut(tmp_path: Path) -> None:
    solution = tmp_path / "solution.ipynb"
    nb = new_notebook(cells=[new_code_cell(f"x{i} = {i}", id=f"c{i}") for i in range(100)])
    nbformat.write(nb, solution)
    committed = tmp_path / "template.ipynb"
    nbformat.write(new_notebook(cells=[]), committed)
    ok, diff = template_is_current(solution, committed)
    assert not ok
    assert "more diff lines" in diff.splitlines()[-1]
    assert len(diff.splitlines()) == 41


def test_formatting_differences_do_not_count(tmp_path: Path) -> None:
    committed = tmp_path / "template.ipynb"
    raw = json.loads(TEMPLATE.read_text(encoding="utf-8"))
    # Unsorted keys, other indentation, joined sources, no trailing newline: same notebook.
    for cell in raw["cells"]:
        cell["source"] = "".join(cell["source"])
    reordered = dict(reversed(list(raw.items())))
    committed.write_text(json.dumps(reordered, indent=4), encoding="utf-8")
    assert template_is_current(SOLUTION, committed) == (True, "")


@pytest.mark.parametrize("content", [None, "", "not json", "[1, 2]", '{"cells": 3}', '{"cells": [{"x": 1}]}'])
def test_missing_or_broken_template_is_reported_not_raised(tmp_path: Path, content: str | None) -> None:
    committed = tmp_path / "template.ipynb"
    if content is not None:
        committed.write_text(content, encoding="utf-8")
    ok, message = template_is_current(SOLUTION, committed)
    assert not ok
    assert str(committed) in message


def test_binary_template_is_reported(tmp_path: Path) -> None:
    committed = tmp_path / "template.ipynb"
    committed.write_bytes(b"\xff\xfe\x00junk")
    ok, message = template_is_current(SOLUTION, committed)
    assert not ok
    assert "could not be read" in message


def test_nbformat_4_4_solution_without_ids(tmp_path: Path) -> None:
    raw = json.loads(SOLUTION.read_text(encoding="utf-8"))
    raw["nbformat_minor"] = 4
    for cell in raw["cells"]:
        del cell["id"]
    solution = tmp_path / "solution.ipynb"
    solution.write_text(json.dumps(raw), encoding="utf-8")
    template = tmp_path / "template.ipynb"
    write_template(solution, template)
    nb, _ = read_notebook(template)
    assert nb.nbformat_minor == 4
    assert all("id" not in cell for cell in nb.cells)
    assert template_is_current(solution, template) == (True, "")


def test_copied_solution_keeps_template_current(tmp_path: Path) -> None:
    solution = tmp_path / "solution.ipynb"
    shutil.copy(SOLUTION, solution)
    assert template_is_current(solution, TEMPLATE)[0]
