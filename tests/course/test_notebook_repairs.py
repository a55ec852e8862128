"""grader.course.notebook: schema repairs found in one pass, and the caps checked before the schema.

A damaged notebook is validated once, every error of every part collected, all of them repaired
together and the whole checked once more; each kind of repair is one note naming its cells. The
number of cells is checked, and stored outputs past a limit dropped, before any of that.
"""

from __future__ import annotations

import json
import time
from typing import Any

import nbformat
import pytest
from nbformat.validator import iter_validate

from grader.core.errors import NotebookError
from grader.course import notebook
from grader.course.config import Limits
from grader.course.notebook import MAX_CELLS, read_notebook_bytes


def code(i: int, metadata: dict[str, Any] | None = None, outputs: list[Any] | None = None) -> dict[str, Any]:
    return {"cell_type": "code", "id": f"c{i}", "metadata": metadata or {}, "source": f"x{i} = {i}",
            "outputs": outputs or [], "execution_count": None}


def as_bytes(cells: list[dict[str, Any]], metadata: dict[str, Any] | None = None) -> bytes:
    return json.dumps({"cells": cells, "metadata": metadata or {}, "nbformat": 4, "nbformat_minor": 5}).encode()


def is_valid(nb: nbformat.NotebookNode) -> bool:
    return next(iter_validate(nb), None) is None


class CountedValidation:
    """Counts the validations of whole notebooks of ``cells`` cells (``iter_validate`` and the compiled validator)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, cells: int) -> None:
        self.full = 0
        real_iter, real_get = notebook.iter_validate, notebook.get_validator

        def counted_iter(instance: Any, *args: Any, **kwargs: Any) -> Any:
            self._count(instance)
            return real_iter(instance, *args, **kwargs)

        def counted_get(*args: Any, **kwargs: Any) -> Any:
            validator = real_get(*args, **kwargs)
            outer = self

            class Counted:
                def validate(self, instance: Any) -> None:
                    outer._count(instance)
                    validator.validate(instance)

            return Counted()

        self.cells = cells
        monkeypatch.setattr(notebook, "iter_validate", counted_iter)
        monkeypatch.setattr(notebook, "get_validator", counted_get)

    def _count(self, instance: Any) -> None:
        if isinstance(instance, dict) and len(instance.get("cells") or ()) == self.cells:
            self.full += 1


# --------------------------------------------------------------------- one pass


def test_two_hundred_damaged_cells_are_repaired_in_one_round(monkeypatch: pytest.MonkeyPatch) -> None:
    cells = [code(i, {"collapsed": "yes"} if i >= 799 else {}) for i in range(1000)]
    counted = CountedValidation(monkeypatch, 1000)
    start = time.process_time()
    nb, notes = read_notebook_bytes(as_bytes(cells))
    used = time.process_time() - start
    assert notes == ["Removed invalid metadata `collapsed` from cells 800, 801, 802, 803, 804, 805, 806, 807 "
                     "and 193 more."]
    assert all("collapsed" not in cell.metadata for cell in nb.cells)
    assert is_valid(nb)
    # The whole notebook is checked before the repairs and once after them; never once per repair.
    assert counted.full == 2
    assert used < 10, f"{used:.1f} s of CPU"  # 200 passes took 99-282 s


def test_every_error_of_one_cell_is_repaired_at_once(monkeypatch: pytest.MonkeyPatch) -> None:
    damaged = code(1, {"collapsed": "yes", "scrolled": "no", "execution": {"iopub.status.busy": 3}, "keep": 1},
                   [{"output_type": "stream", "name": "stdout", "text": "ok\n"},
                    {"output_type": "display_data", "data": {"text/plain": "x"}, "metadata": {}, "extra": 1}])
    cells = [code(0), damaged]
    counted = CountedValidation(monkeypatch, 2)
    nb, notes = read_notebook_bytes(as_bytes(cells, {"kernelspec": "python3", "language_info": {"name": "python"}}))
    assert notes[0] == "Removed invalid notebook metadata `kernelspec`."
    assert sorted(notes[1:]) == [  # in the schema's order
        "Removed invalid metadata `collapsed` from cell 2.",
        "Removed invalid metadata `execution` from cell 2.",
        "Removed invalid metadata `scrolled` from cell 2.",
        "Removed the unreadable stored outputs of cell 2 (the grader runs the notebook again anyway).",
    ]
    assert nb.cells[1].metadata == {"keep": 1}
    assert nb.cells[1].outputs == []
    assert nb.metadata == {"language_info": {"name": "python"}}
    assert counted.full == 2
    assert is_valid(nb)


def test_damaged_attachments_of_several_cells_make_one_note() -> None:
    cells = [{"cell_type": "markdown", "id": f"m{i}", "metadata": {}, "source": "![x](attachment:x.png)",
              "attachments": {"x.png": {"image/png": 5}}} for i in range(3)]
    nb, notes = read_notebook_bytes(as_bytes(cells))
    assert notes == ["Removed unreadable attachments (images) from cells 1, 2, 3."]
    assert all("attachments" not in cell for cell in nb.cells)
    assert is_valid(nb)


def test_a_single_repair_reads_as_it_always_has() -> None:
    _, notes = read_notebook_bytes(as_bytes([code(0, {"collapsed": "yes"})]))
    assert notes == ["Removed invalid metadata `collapsed` from cell 1."]


def test_one_key_damaged_in_several_cells_is_one_note_and_braces_stay_text() -> None:
    _, notes = read_notebook_bytes(as_bytes([code(0, {"jupyter": 1}), code(1, {"jupyter": 2})]))
    assert notes == ["Removed invalid metadata `jupyter` from cells 1, 2."]
    repairs = notebook._Repairs()
    nb = nbformat.from_dict({"cells": [code(0, {"{cells}": 1})], "metadata": {}})
    assert notebook._drop_invalid_part(nb, ["cells", 0, "metadata", "{cells}"], repairs)
    assert repairs.notes() == ["Removed invalid metadata `{cells}` from cell 1."]


def test_a_valid_notebook_is_checked_once(monkeypatch: pytest.MonkeyPatch) -> None:
    counted = CountedValidation(monkeypatch, 300)
    nb, notes = read_notebook_bytes(as_bytes([code(i) for i in range(300)]))
    assert notes == []
    assert counted.full == 1
    assert is_valid(nb)


def test_damage_a_repair_does_not_fix_is_still_too_much(monkeypatch: pytest.MonkeyPatch) -> None:
    # A repair that leaves the notebook invalid is tried for a few rounds, then the notebook is refused.
    monkeypatch.setattr(notebook, "_drop_invalid_part", lambda nb, path, repairs: True)
    with pytest.raises(NotebookError, match="damaged in too many places to repair safely"):
        read_notebook_bytes(as_bytes([code(0, {"collapsed": "yes"})]), name="hw1.ipynb")


def test_damage_that_cannot_be_repaired_names_its_place() -> None:
    # The reader repairs a bad execution count before the schema sees it: the damage is made after reading here.
    nb = nbformat.from_dict({"cells": [code(0)], "metadata": {}, "nbformat": 4, "nbformat_minor": 5})
    nb.cells[0]["execution_count"] = "three"
    with pytest.raises(NotebookError) as info:
        notebook._validate_and_repair(nb, "hw1.ipynb", [])
    assert "`hw1.ipynb` is not a valid notebook: cell 1 field ['execution_count']" in str(info.value)


# --------------------------------------------------------------------- caps before the schema


def test_too_many_cells_are_refused_before_the_schema_is_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_validation(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the schema was checked")

    monkeypatch.setattr(notebook, "iter_validate", no_validation)
    monkeypatch.setattr(notebook, "get_validator", no_validation)
    with pytest.raises(NotebookError) as info:
        read_notebook_bytes(as_bytes([code(i) for i in range(51)]), name="hw1.ipynb", max_cells=50)
    assert str(info.value) == ("`hw1.ipynb` has 51 cells; the grader accepts notebooks of at most 50 cells. Delete "
                               "the cells you do not need (or merge small ones), save the notebook, and submit it "
                               "again.")


def test_the_cell_limit_is_inclusive_and_counts_markdown_cells() -> None:
    cells = [code(i) if i % 2 else {"cell_type": "markdown", "id": f"m{i}", "metadata": {}, "source": "text"}
             for i in range(50)]
    nb, _ = read_notebook_bytes(as_bytes(cells), max_cells=50)
    assert len(nb.cells) == 50
    with pytest.raises(NotebookError, match="has 51 cells"):
        read_notebook_bytes(as_bytes([*cells, code(99)]), max_cells=50)


def test_old_notebooks_count_the_cells_of_every_worksheet() -> None:
    raw = {"nbformat": 3, "nbformat_minor": 0, "metadata": {},
           "worksheets": [{"cells": [{"cell_type": "code", "input": "x = 1", "outputs": [], "language": "python"}]
                           * 3} for _ in range(2)]}
    with pytest.raises(NotebookError, match="has 6 cells; the grader accepts notebooks of at most 5 cells"):
        read_notebook_bytes(json.dumps(raw).encode(), max_cells=5)
    nb, _ = read_notebook_bytes(json.dumps(raw).encode(), max_cells=6)
    assert len(nb.cells) == 6


def test_the_default_limit_is_the_assignments_default() -> None:
    assert Limits().max_cells == MAX_CELLS == 2000


def test_stored_outputs_past_the_limit_are_dropped_with_a_note(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(notebook, "MAX_STORED_OUTPUTS", 10)
    stream = {"output_type": "stream", "name": "stdout", "text": "line\n"}
    cells = [code(i, outputs=[stream] * 4) for i in range(5)]
    nb, notes = read_notebook_bytes(as_bytes(cells))
    assert [len(cell.outputs) for cell in nb.cells] == [4, 4, 0, 0, 0]
    assert notes == ["Removed the stored outputs of cells 3, 4, 5: the notebook held 20 stored outputs and the "
                     "grader keeps at most 10 (it runs the notebook again anyway)."]
    assert is_valid(nb)
