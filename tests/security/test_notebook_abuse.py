"""Notebooks built to tie up the grader (issue 23, B5), and what now happens to them.

(a) 1,000 code cells, the last 201 with ``"metadata": {"collapsed": "yes"}`` (113 KB): validating it
    took one full schema validation per repair, 200 of them, 99-282 s of CPU, and ended in "damaged in
    too many places". Now: one pass, every damage repaired, one note.
(b) 100,000 one-line cells (11 MB, under the portal's 20 MB upload limit): accepted, then held the only
    grading worker for 17 minutes, left an 8.4 MB gradebook row and 9 MB feedback pages, and never
    reached the 300 s budget, whose CPU clocks do not see a cell's round trip. Now: refused at once
    under the default ``limits.max_cells``; where an assignment allows that many cells, every cell
    counts a fixed charge against the budget, which stops it after a few thousand cells with a note
    saying where, and the stored result and the feedback page are cut to size with a note.

The notebooks are built here, not stored: they are large and their shape is the point.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import build_course

from grader.core.errors import NotebookError
from grader.core.results import MAX_RESULT_BYTES, SubmissionResult
from grader.course.config import Course
from grader.course.notebook import read_notebook_bytes
from grader.engine.grading import AssignmentGrader
from grader.outputs.feedback import MAX_NOTEBOOK_CHARS, render_feedback

RIGHT_ADD = "def add(a, b):\n    return a + b"
ANSWER = "ANSWER = 42"
BUDGET_S = 10
"""The submission budget of the course below: more than 2,000 one-line cells use in CPU time (about 2 s)."""


def notebook_bytes(sources: list[str], metadata: list[dict[str, Any]] | None = None) -> bytes:
    cells = [{"cell_type": "code", "id": f"c{i}", "metadata": metadata[i] if metadata else {}, "source": source,
              "outputs": [], "execution_count": None} for i, source in enumerate(sources)]
    return json.dumps({"cells": cells, "metadata": {}, "nbformat": 4, "nbformat_minor": 5}).encode()


def collapsed_yes() -> bytes:
    """Notebook (a): 1,000 code cells, the last 201 with invalid ``collapsed`` metadata."""
    return notebook_bytes([f"x{i} = {i}" for i in range(1000)],
                          [{"collapsed": "yes"} if i >= 799 else {} for i in range(1000)])


def trivial_cells(n: int, first: tuple[str, ...] = ()) -> bytes:
    """Notebook (b): ``n`` one-line cells (after ``first``)."""
    return notebook_bytes([*first, *(["x = 1"] * n)])


@pytest.fixture(scope="module")
def grader(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AssignmentGrader]:
    """The demo course with a 10 s budget, room for 100,000 cells, and 64 KB of output kept per notebook."""
    root = build_course(tmp_path_factory.mktemp("abuse") / "course")
    toml = root / "assignments" / "demo" / "assignment.toml"
    toml.write_text(toml.read_text().replace(
        "submission_timeout_s = 120\n",
        f"submission_timeout_s = {BUDGET_S}\nwall_cap_factor = 30\nmax_cells = 100000\nmax_total_output_kb = 64\n"))
    with AssignmentGrader(Course(root).load("demo")) as g:
        yield g


# --------------------------------------------------------------------- (a)


def test_a_thousand_cells_with_two_hundred_damaged_are_repaired_in_a_moment() -> None:
    data = collapsed_yes()
    assert 100_000 < len(data) < 130_000
    start = time.process_time()
    nb, notes = read_notebook_bytes(data, name="collapsed.ipynb")
    used = time.process_time() - start
    assert used < 10, f"validating took {used:.1f} s of CPU"
    assert notes == ["Removed invalid metadata `collapsed` from cells 800, 801, 802, 803, 804, 805, 806, 807 "
                     "and 193 more."]
    assert len(nb.cells) == 1000 and all("collapsed" not in cell.metadata for cell in nb.cells)


# --------------------------------------------------------------------- (b)


def test_a_hundred_thousand_cells_are_refused_before_they_are_checked(tmp_path: Path) -> None:
    data = trivial_cells(100_000)
    assert 10 * 2**20 < len(data) < 20 * 2**20  # under the portal's upload limit
    start = time.process_time()
    with pytest.raises(NotebookError) as info:
        read_notebook_bytes(data, name="cells.ipynb")
    assert time.process_time() - start < 5
    assert str(info.value).startswith("`cells.ipynb` has 100,000 cells; the grader accepts notebooks of at most "
                                      "2,000 cells.")


def test_many_one_line_cells_stop_at_the_budget(grader: AssignmentGrader) -> None:
    # 2,000 cells use about 2 s of CPU time, well inside the 10 s budget; counted with their charge, 20 s.
    start = time.monotonic()
    result = grader.grade_bytes(trivial_cells(2000, first=(RIGHT_ADD, ANSWER)), "cells.ipynb", "cells")
    assert time.monotonic() - start < 60
    statuses = [cell.status for cell in result.cells]
    ran = statuses.count("ok")
    assert 300 < ran < 1000, ran  # 10 s at 10 ms a cell, less the CPU time they used
    assert statuses[:ran] == ["ok"] * ran and set(statuses[ran:]) == {"not-run"}
    note = next(n for n in result.notes if n.startswith("The notebook ran out of its budget"))
    assert note.startswith(f"The notebook ran out of its budget after cell [{ran}] of {len(result.cells):,}: "
                           f"the submission used up its total budget of {BUDGET_S} s of CPU time")
    assert f"The {len(result.cells) - ran:,} cells after it were not run." in note
    assert result.score == 0 and {t.status for t in result.tests} == {"timeout"}


@pytest.mark.slow
def test_the_red_teams_hundred_thousand_cells_stop_at_the_budget_and_are_stored_cut(grader: AssignmentGrader,
                                                                                   tmp_path: Path) -> None:
    start = time.monotonic()
    result = grader.grade_bytes(trivial_cells(100_000), "cells.ipynb", "cells")
    took = time.monotonic() - start
    assert took < 120, f"{took:.0f} s"  # reading 100,000 cells is most of it; it was 17 minutes
    note = next(n for n in result.notes if n.startswith("The notebook ran out of its budget"))
    assert " of 100,0" in note  # the template's missing locked cells are put back too
    stored = json.dumps(result.to_json())
    assert len(stored) <= MAX_RESULT_BYTES
    assert result.notes[-1].startswith("This result was too large to keep whole (")
    assert "kept the records of the first 2,000 of 100,0" in result.notes[-1]
    again = SubmissionResult.from_json(json.loads(stored))
    assert again.score == 0 and len(again.cells) == 2000

    page = render_feedback(result, title="Demo")
    assert len(page) < MAX_NOTEBOOK_CHARS + 100_000
    assert "Notebook truncated:" in page and "cells are not shown" in page
    assert "This result was too large to keep whole" in page


def test_the_outputs_of_a_notebook_are_kept_up_to_its_limit(grader: AssignmentGrader) -> None:
    printing = [f"print({i}, 'x' * 30_000)" for i in range(4)]
    result = grader.grade_bytes(notebook_bytes([RIGHT_ADD, ANSWER, *printing]), "prints.ipynb", "prints")
    assert result.score == 4
    nb = result.executed_notebook
    assert nb is not None
    texts = ["".join(o.get("text", "") for o in cell["outputs"]) for cell in nb["cells"]
             if cell["cell_type"] == "code" and "print(" in cell["source"]]
    assert [len(t) > 30_000 for t in texts] == [True, True, False, False]
    assert texts[2].startswith("[output not kept (29 KB): the notebook's outputs passed the 64 KB the grader keeps")
    assert any(n.startswith("The outputs of cells [5], [6] were not kept: the notebook's outputs passed 64 KB in "
                            "total") for n in result.notes)
