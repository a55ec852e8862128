"""The notebook builder shared by ``rlgrade new`` and the course's build scripts."""

from __future__ import annotations

import json
from pathlib import Path

import nbformat
import pytest

from grader.authoring.notebook_builder import code, markdown, notebook, write_notebook
from grader.course.notebook import SKIP_TAG
from grader.engine.lock_cells import is_locked


def test_a_cell_holds_its_text_without_the_surrounding_line_breaks() -> None:
    assert markdown("\n# Title\n\nText.\n").source == "# Title\n\nText."
    assert code('\nx = 1\n', id="x").source == "x = 1"
    assert markdown("notes\n", id="n", strip=False).source == "notes\n"
    assert code("  y = 2\n", id="y").source == "  y = 2"


def test_plain_cells_have_no_metadata() -> None:
    assert markdown("text", id="a").metadata == {}
    assert code("x = 1", id="b").metadata == {}


def test_locked_and_skipped_code_cells() -> None:
    locked = code("import numpy as np", id="imports", locked=True)
    assert locked.metadata == {"rlgrade": {"locked": True}}
    assert is_locked(locked)
    skipped = code("train()", id="try", skip=True)
    assert skipped.metadata == {"tags": [SKIP_TAG]}
    both = code("x = 1", id="x", tags=("instructor",), locked=True, skip=True)
    assert both.metadata == {"rlgrade": {"locked": True}, "tags": ["instructor", SKIP_TAG]}


def test_manual_and_parameterised_cells() -> None:
    written = markdown("\nExplain.\n", id="answer", manual="q4_justification")
    assert written.metadata == {"rlgrade": {"manual": "q4_justification"}}
    data = code("\nrewards = {{rewards}}\n", id="data", locked=True, parameterised=True)
    assert data.metadata == {"rlgrade": {"locked": True, "parameterised_source": "rewards = {{rewards}}"}}
    text = markdown("Your numbers: {{rewards}}", id="text", parameterised=True, tags=["x"])
    assert text.metadata == {"rlgrade": {"parameterised_source": "Your numbers: {{rewards}}"}, "tags": ["x"]}


def test_cells_without_an_id_are_numbered_in_order_skipping_the_named_ones() -> None:
    nb = notebook([markdown("a"), code("b"), markdown("c", id="own-text"), code("d", id="own-answer"),
                   markdown("e")], "a9", id_prefix="a9-cell")
    assert [c.id for c in nb.cells] == ["a9-cell-00", "a9-cell-01", "own-text", "own-answer", "a9-cell-02"]


def test_the_same_cells_give_the_same_notebook() -> None:
    def build() -> nbformat.NotebookNode:
        return notebook([markdown("# T"), code("x = 1", skip=True)], "a9")

    assert nbformat.writes(build()) == nbformat.writes(build())
    assert [c.id for c in build().cells] == ["cell-00", "cell-01"]


def test_notebook_metadata() -> None:
    nb = notebook([markdown("# T", id="t")], "a9")
    assert nb.metadata == {"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"},
                           "language_info": {"name": "python"}, "rlgrade": {"assignment": "a9"}}
    assert "language_info" not in notebook([markdown("# T", id="t")], "a9", language_info=False).metadata
    assert (nb.nbformat, nb.nbformat_minor) == (4, 5)


def test_an_invalid_notebook_is_refused() -> None:
    with pytest.raises(nbformat.ValidationError):
        markdown("a", id="has space")
    with pytest.raises(ValueError, match="cell ids used more than once: a9-cell-00"):
        notebook([markdown("a"), markdown("b", id="a9-cell-00")], "a9", id_prefix="a9-cell")


def test_the_written_notebook_validates_and_reads_back(tmp_path: Path) -> None:
    cells = [markdown("\n# A9\n", id="intro"), code("import numpy as np", locked=True),
             markdown("Explain.", manual="q1_why"), code("train()", skip=True)]
    path = write_notebook(notebook(cells, "a9", id_prefix="a9-cell"), tmp_path / "a9_solution.ipynb")
    assert path == tmp_path / "a9_solution.ipynb"
    raw = path.read_bytes()
    assert raw.endswith(b"}\n") and b"\r\n" not in raw
    nb = nbformat.read(str(path), as_version=4)
    nbformat.validate(nb)
    assert [c.id for c in nb.cells] == ["intro", "a9-cell-00", "a9-cell-01", "a9-cell-02"]
    assert [c.cell_type for c in nb.cells] == ["markdown", "code", "markdown", "code"]
    assert nb.cells[2].metadata.rlgrade.manual == "q1_why"
    assert json.loads(raw)["metadata"]["rlgrade"] == {"assignment": "a9"}
