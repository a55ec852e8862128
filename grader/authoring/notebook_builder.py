"""Build an assignment's solution notebook in Python: cells, the metadata rlgrade reads, stable ids.

Both ``rlgrade new`` (:mod:`grader.authoring.scaffold`) and the course's own
``reference_solutions/NAME/build_solution.py`` scripts write their notebooks with these functions,
so a build script holds only its content, the cells' text::

    cells = [markdown(INTRO), code(IMPORTS, locked=True), markdown(Q1_TEXT), code(Q1_ANSWER),
             code(Q1_TRY, skip=True)]
    write_notebook(notebook(cells, "a4_dqn", id_prefix="a4-cell"), HERE / "a4_dqn_solution.ipynb")

The metadata the grader reads:

* ``locked=True``: ``{"rlgrade": {"locked": true}}``, restored from the original before grading;
* ``manual=PART``: ``{"rlgrade": {"manual": PART}}``, a written answer graded by a TA (the ``[[manual]]``
  part ``PART`` of ``assignment.toml``);
* ``parameterised=True``: ``{"rlgrade": {"parameterised_source": SOURCE}}``, a cell quoting per-student
  parameters (``{{name}}``), rendered for each student;
* ``skip=True``: the tag ``skip-grading``, a cell the grader never runs; ``tags`` adds any other tag.

Every cell gets a stable id (random ones would change the committed file at every build): the one it is
given, or else the next number of :func:`notebook`'s ``id_prefix`` (until then such a cell has no id).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from grader.course.notebook import SKIP_TAG

__all__ = ["code", "markdown", "notebook", "write_notebook"]

KERNELSPEC = {"name": "python3", "display_name": "Python 3", "language": "python"}
"""The kernel every notebook is written for."""


def _metadata(source: str, tags: Iterable[str], *, locked: bool = False, manual: str | None = None,
              parameterised: bool = False) -> dict[str, object]:
    rlgrade: dict[str, object] = {}
    if locked:
        rlgrade["locked"] = True
    if manual is not None:
        rlgrade["manual"] = manual
    if parameterised:
        rlgrade["parameterised_source"] = source
    metadata: dict[str, object] = {}
    if rlgrade:
        metadata["rlgrade"] = rlgrade
    if tags := list(tags):
        metadata["tags"] = tags
    return metadata


def _with_id(cell: nbformat.NotebookNode, cell_id: str | None) -> nbformat.NotebookNode:
    if cell_id is None:
        del cell["id"]  # numbered by notebook(); nbformat's random id would change at every build
    return cell


def markdown(text: str, *, id: str | None = None, tags: Iterable[str] = (), manual: str | None = None,
             parameterised: bool = False, strip: bool = True) -> nbformat.NotebookNode:
    """A markdown cell holding ``text``, without its leading and trailing line breaks unless ``strip=False``.

    Args:
        text: The cell's source (markdown).
        id: The cell's id; without one, :func:`notebook` numbers the cell.
        tags: The cell's tags (``metadata.tags``), if any.
        manual: Makes the cell a written answer graded by a TA: the name of its ``[[manual]]`` part.
        parameterised: The text quotes per-student parameters (``{{name}}``): keep it in
            ``metadata.rlgrade.parameterised_source``, to be rendered for each student.
        strip: Drop the line breaks that start and end ``text`` (a triple-quoted string has them).
    """

    source = text.strip("\n") if strip else text
    metadata = _metadata(source, tags, manual=manual, parameterised=parameterised)
    return _with_id(new_markdown_cell(source, metadata=metadata, **({} if id is None else {"id": id})), id)


def code(text: str, *, id: str | None = None, tags: Iterable[str] = (), locked: bool = False, skip: bool = False,
         parameterised: bool = False, strip: bool = True) -> nbformat.NotebookNode:
    """A code cell holding ``text``, without its leading and trailing line breaks unless ``strip=False``.

    Args:
        text: The cell's source (Python).
        id: The cell's id; without one, :func:`notebook` numbers the cell.
        tags: The cell's tags (``metadata.tags``), if any, before ``skip-grading`` when ``skip``.
        locked: The grader restores the cell's original source before a submission runs.
        skip: The grader never runs the cell (tag ``skip-grading``); in Jupyter it runs as usual.
        parameterised: The code quotes per-student parameters (``{{name}}``): keep it in
            ``metadata.rlgrade.parameterised_source``, to be rendered for each student.
        strip: Drop the line breaks that start and end ``text`` (a triple-quoted string has them).
    """

    source = text.strip("\n") if strip else text
    metadata = _metadata(source, [*tags, *([SKIP_TAG] if skip else [])], locked=locked,
                         parameterised=parameterised)
    return _with_id(new_code_cell(source, metadata=metadata, **({} if id is None else {"id": id})), id)


def notebook(cells: Sequence[nbformat.NotebookNode], assignment: str, *, id_prefix: str = "cell",
             language_info: bool = True) -> nbformat.NotebookNode:
    """The solution notebook of ``assignment`` made of ``cells``, validated.

    The notebook's metadata name the Python 3 kernel and the assignment (``metadata.rlgrade.assignment``,
    which lets ``rlgrade check my_copy.ipynb`` tell which assignment a student's notebook belongs to).

    Args:
        cells: The cells in reading order, as :func:`markdown` and :func:`code` make them.
        assignment: The assignment's name.
        id_prefix: The cells made without an id get ``PREFIX-00``, ``PREFIX-01``, ... in order, in place (the
            cells given an id are not counted, so giving one to a new cell leaves the others' ids as
            they are).
        language_info: Also record ``metadata.language_info`` (``{"name": "python"}``).

    Raises:
        ValueError: If two cells have the same id.
        nbformat.ValidationError: If the notebook is not valid nbformat 4.
    """

    metadata: dict[str, object] = {"kernelspec": dict(KERNELSPEC)}
    if language_info:
        metadata["language_info"] = {"name": "python"}
    metadata["rlgrade"] = {"assignment": assignment}
    cells = list(cells)
    for i, cell in enumerate(c for c in cells if "id" not in c):
        cell["id"] = f"{id_prefix}-{i:02d}"
    ids = [cell["id"] for cell in cells]
    if twice := sorted({i for i in ids if ids.count(i) > 1}):
        # nbformat would replace the second by a random id: the file would change at every build.
        raise ValueError(f"cell ids used more than once: {', '.join(twice)}")
    nb = new_notebook(cells=cells, metadata=metadata)
    nbformat.validate(nb)
    return nb


def write_notebook(nb: nbformat.NotebookNode, path: Path | str) -> Path:
    """Write ``nb`` to ``path`` (UTF-8, ``\\n`` line ends) and return the path."""

    path = Path(path)
    with path.open("w", encoding="utf-8", newline="\n") as out:
        nbformat.write(nb, out)
    return path
