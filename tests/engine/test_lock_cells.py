"""Restoring locked cells: edits are ignored, deletions undone, everything else left as submitted."""

from __future__ import annotations

import copy

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook, new_output

from grader.course.notebook import cell_checksum
from grader.engine.lock_cells import is_locked, restore_locked_cells

LOCKED = {"rlgrade": {"locked": True}}


def nbg(grade_id: str, **flags: object) -> dict:
    return {"nbgrader": {"grade": False, "solution": False, "locked": False, "grade_id": grade_id,
                         "schema_version": 3, **flags}}


def source() -> nbformat.NotebookNode:
    return new_notebook(cells=[
        new_markdown_cell("# Title", id="title"),
        new_code_cell("DATA = [1, 2, 3]", id="data", metadata=copy.deepcopy(LOCKED)),
        new_code_cell("def f():\n    # YOUR CODE HERE\n    raise NotImplementedError()", id="answer",
                      metadata=nbg("answer", solution=True)),
        new_code_cell("assert f() == 6", id="test", metadata=nbg("test_f", grade=True, points=2)),
        new_markdown_cell("Read-only text.", id="note", metadata=nbg("note", locked=True)),
    ])


def student(nb: nbformat.NotebookNode) -> nbformat.NotebookNode:
    """The source as a student who answered the question would have it."""
    nb = copy.deepcopy(nb)
    nb.cells[2].source = "def f():\n    return sum(DATA)"
    nb.cells[2].outputs = [new_output("stream", name="stdout", text="hi\n")]
    return nb


def test_which_cells_are_locked():
    cells = source().cells
    assert [is_locked(c) for c in cells] == [False, True, False, True, True]


def test_untouched_submission_is_unchanged():
    sub = student(source())
    nb, notes = restore_locked_cells(sub, source())
    assert notes == []
    assert nb == sub and nb is not sub


def test_edited_locked_cells_are_restored_with_checksums():
    sub = student(source())
    sub.cells[1].source = "DATA = [100]"
    sub.cells[3].source = "pass  # no more tests"
    sub.cells[3].outputs = [new_output("stream", name="stdout", text="x")]
    before = copy.deepcopy(sub)
    nb, notes = restore_locked_cells(sub, source())
    assert sub == before  # pure
    assert nb.cells[1].source == "DATA = [1, 2, 3]" and nb.cells[3].source == "assert f() == 6"
    assert nb.cells[3].outputs == []
    assert nb.cells[2].source == "def f():\n    return sum(DATA)"  # answers are the student's own
    assert len(notes) == 2
    assert "'data'" in notes[0] and cell_checksum(before.cells[1])[:12] in notes[0]
    assert cell_checksum(source().cells[1])[:12] in notes[0]
    assert "'test_f'" in notes[1] and "ignored" in notes[1]


def test_whitespace_only_edits_are_not_edits():
    sub = student(source())
    sub.cells[1].source = "DATA = [1, 2, 3]   \n\n"
    assert restore_locked_cells(sub, source())[1] == []


def test_changing_the_cell_type_is_undone():
    sub = student(source())
    sub.cells[3] = new_markdown_cell("assert f() == 6", id="test")
    nb, notes = restore_locked_cells(sub, source())
    assert nb.cells[3].cell_type == "code" and nb.cells[3].source == "assert f() == 6" and notes


def test_deleted_locked_cells_come_back_in_place():
    sub = student(source())
    del sub.cells[3]  # the test cell
    del sub.cells[1]  # the data cell
    nb, notes = restore_locked_cells(sub, source())
    assert [c.get("id") for c in nb.cells] == ["title", "data", "answer", "test", "note"]
    assert len(notes) == 2 and all("missing" in n for n in notes)
    nbformat.validate(nb)


def test_deleted_cells_before_every_other_cell_go_first():
    sub = student(source())
    sub.cells = sub.cells[2:3]
    nb, _ = restore_locked_cells(sub, source())
    assert [c.get("id") for c in nb.cells] == ["data", "answer", "test", "note"]


def test_matching_by_grade_id_when_ids_changed():
    sub = student(source())
    sub.cells[3]["id"] = "renamed-by-an-editor"
    sub.cells[3].source = "assert True"
    nb, notes = restore_locked_cells(sub, source())
    assert len(nb.cells) == 5 and nb.cells[3].source == "assert f() == 6"
    assert nb.cells[3]["id"] == "renamed-by-an-editor" and len(notes) == 1


def test_matching_by_content_when_ids_changed_and_nothing_else_matches():
    sub = student(source())
    for i, cell in enumerate(sub.cells):
        cell["id"] = f"new-{i}"
    nb, notes = restore_locked_cells(sub, source())
    assert notes == [] and len(nb.cells) == 5


def test_notebooks_without_cell_ids():
    src = source()
    sub = student(src)
    del sub.cells[1]
    sub.nbformat_minor = 4
    for cell in sub.cells:
        cell.pop("id")
    nb, notes = restore_locked_cells(sub, src)
    assert [c.source for c in nb.cells][1] == "DATA = [1, 2, 3]" and "id" not in nb.cells[1]
    assert len(notes) == 1


def test_solution_cells_are_never_locked_even_if_marked():
    src = source()
    src.cells[2].metadata["nbgrader"]["locked"] = True
    sub = student(src)
    assert restore_locked_cells(sub, src)[0].cells[2].source == "def f():\n    return sum(DATA)"
