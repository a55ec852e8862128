"""Put locked cells back as the instructor wrote them, before a submission runs.

A cell is locked in the *source* notebook (the assignment's template) when
its metadata says so, in nbgrader's way (``nbgrader.locked``, or a graded
test cell: ``nbgrader.grade`` without ``nbgrader.solution``) or in rlgrade's
(``{"rlgrade": {"locked": true}}``). Each locked cell is found in the
submission by cell id, then by nbgrader ``grade_id``, then by unchanged
content; an edited one is replaced by the original, a deleted one is put back
after the cell that preceded it in the source. Every change is a note for the
student, with checksums (:func:`grader.course.notebook.cell_checksum`) so an
instructor can see what was submitted.
"""

from __future__ import annotations

import copy
from typing import Any

import nbformat

from grader.checks.nbgrader import is_locked as nbgrader_locked
from grader.course.notebook import cell_checksum

__all__ = ["is_locked", "restore_locked_cells"]

_SHORT = 12


def is_locked(cell: dict[str, Any]) -> bool:
    """True when the cell is locked by nbgrader's rules or by ``{"rlgrade": {"locked": true}}``.

    >>> is_locked({"metadata": {"rlgrade": {"locked": True}}})
    True
    >>> is_locked({"metadata": {"nbgrader": {"solution": True, "locked": True}}})
    False
    """
    rlgrade = (cell.get("metadata") or {}).get("rlgrade")
    if isinstance(rlgrade, dict) and rlgrade.get("locked") is True:
        return True
    return nbgrader_locked(cell)


def _grade_id(cell: dict[str, Any]) -> str | None:
    meta = (cell.get("metadata") or {}).get("nbgrader")
    grade_id = meta.get("grade_id") if isinstance(meta, dict) else None
    return grade_id if isinstance(grade_id, str) and grade_id else None


def _source_text(cell: dict[str, Any]) -> str:
    source = cell.get("source", "")
    return "".join(source) if isinstance(source, list) else str(source)


def _describe(cell: dict[str, Any], number: int) -> str:
    what = f"locked {cell.get('cell_type', '?')} cell"
    ident = _grade_id(cell) or cell.get("id")
    return f"{what} {ident!r} (cell {number} of the assignment)" if ident else f"{what} (cell {number})"


def _restored(source_cell: dict[str, Any], cell_id: str | None, with_ids: bool) -> dict[str, Any]:
    cell = {key: copy.deepcopy(value) for key, value in source_cell.items() if key != "outputs"}
    if cell.get("cell_type") == "code":
        cell["outputs"] = []
        cell["execution_count"] = None
    cell.pop("id", None)
    if with_ids and cell_id:
        cell["id"] = cell_id
    return cell


def _match(source_cells: list[dict[str, Any]], sub_cells: list[dict[str, Any]]) -> dict[int, int]:
    """Source index -> submission index: by id, then grade_id, then identical content."""
    matched: dict[int, int] = {}
    used: set[int] = set()
    by_id: dict[str, int] = {}
    by_grade: dict[str, int] = {}
    for j, cell in enumerate(sub_cells):
        if isinstance(cell.get("id"), str):
            by_id.setdefault(cell["id"], j)
        grade_id = _grade_id(cell)
        if grade_id:
            by_grade.setdefault(grade_id, j)
    for key_of, index in ((lambda c: c.get("id"), by_id), (_grade_id, by_grade)):
        for i, cell in enumerate(source_cells):
            key = key_of(cell)
            found = index.get(key) if isinstance(key, str) else None
            if i not in matched and found is not None and found not in used:
                matched[i] = found
                used.add(found)
    # Editors that regenerate cell ids (and older nbformat without ids) leave only the content to go by.
    sums = [cell_checksum(c) for c in sub_cells]
    for i, cell in enumerate(source_cells):
        if i in matched or not _source_text(cell).strip():
            continue
        want = cell_checksum(cell)
        same = next((j for j, s in enumerate(sums) if s == want and j not in used), None)
        if same is not None:
            matched[i] = same
            used.add(same)
    return matched


def restore_locked_cells(submission_nb: nbformat.NotebookNode,
                         source_nb: nbformat.NotebookNode) -> tuple[nbformat.NotebookNode, list[str]]:
    """Return the submission with every locked cell of the source as the source has it.

    A pure function: neither notebook is modified. Cells that are not locked,
    and locked cells left untouched, stay exactly as submitted (outputs
    included); a restored cell has no outputs.

    Args:
        submission_nb: The student's notebook (from :func:`grader.course.notebook.read_notebook`).
        source_nb: The notebook the student started from (the assignment's template).

    Returns:
        ``(notebook, notes)``: the notebook to execute and one sentence per
        restored cell, for the student.

    >>> from nbformat.v4 import new_code_cell, new_notebook
    >>> source = new_notebook(cells=[new_code_cell("DATA = [1, 2]", id="data",
    ...                                            metadata={"rlgrade": {"locked": True}})])
    >>> submission = new_notebook(cells=[new_code_cell("DATA = [9]", id="data")])
    >>> nb, notes = restore_locked_cells(submission, source)
    >>> nb.cells[0].source, len(notes)
    ('DATA = [1, 2]', 1)
    """
    source_cells = list(source_nb.get("cells", []))
    sub_cells = [copy.deepcopy(c) for c in submission_nb.get("cells", [])]
    with_ids = (submission_nb.get("nbformat", 4), submission_nb.get("nbformat_minor", 0)) >= (4, 5)
    matched = _match(source_cells, sub_cells)
    taken_ids = {c.get("id") for c in sub_cells if isinstance(c.get("id"), str)}
    notes: list[str] = []

    for i, cell in enumerate(source_cells):
        j = matched.get(i)
        if j is None or not is_locked(cell):
            continue
        old = sub_cells[j]
        expected, got = cell_checksum(cell), cell_checksum(old)
        if expected == got and old.get("cell_type") == cell.get("cell_type"):
            continue
        sub_cells[j] = _restored(cell, old.get("id") if isinstance(old.get("id"), str) else None, with_ids)
        notes.append(f"You edited the {_describe(cell, i + 1)}; it is locked, so your edit is ignored and the "
                     f"original was restored (checksum of your version {got[:_SHORT]}, of the original "
                     f"{expected[:_SHORT]}).")

    # Re-insert deleted locked cells after the submission cell matching the source cell before them.
    inserts: dict[int, list[dict[str, Any]]] = {}
    anchor = -1
    for i, cell in enumerate(source_cells):
        if i in matched:
            anchor = matched[i]
            continue
        if not is_locked(cell):
            continue
        cell_id = cell.get("id") if isinstance(cell.get("id"), str) else None
        if cell_id in taken_ids:
            cell_id = f"{cell_id}-restored"[:64]
        if cell_id:
            taken_ids.add(cell_id)
        inserts.setdefault(anchor, []).append(_restored(cell, cell_id, with_ids))
        notes.append(f"The {_describe(cell, i + 1)} was missing from your notebook; it is locked, so the "
                     f"original was put back (checksum {cell_checksum(cell)[:_SHORT]}).")
    cells: list[dict[str, Any]] = list(inserts.get(-1, []))
    for j, cell in enumerate(sub_cells):
        cells.append(cell)
        cells.extend(inserts.get(j, []))

    rest = {key: copy.deepcopy(value) for key, value in submission_nb.items() if key != "cells"}
    return nbformat.from_dict({**rest, "cells": cells}), notes
