"""Make the student template from an instructor's solution notebook.

Markers follow nbgrader (matched on the whole line after stripping
indentation, case-sensitive)::

    ### BEGIN SOLUTION          ->  # YOUR CODE HERE
    ...                             raise NotImplementedError()
    ### END SOLUTION

In markdown (and raw) cells a solution region becomes ``YOUR ANSWER HERE``;
there the markers may also be written ``<!-- BEGIN SOLUTION -->`` and
``<!-- END SOLUTION -->``. ``### BEGIN HIDDEN TESTS`` ... ``### END HIDDEN
TESTS`` regions are removed, and cells tagged ``solution-only`` are dropped.

Leaking a solution is the one failure that cannot be undone once the template
is published, so anything that merely *looks* like a marker (``## BEGIN
SOLUTION``, ``### begin solution``) is an error rather than ordinary text.
"""

from __future__ import annotations

import copy
import difflib
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import nbformat

from grader.core.errors import ConfigError, NotebookError
from grader.course.notebook import read_notebook

__all__ = ["PRIVATE_METADATA_KEY", "SOLUTION_ONLY_TAG", "make_template", "template_is_current", "write_template"]

SOLUTION_ONLY_TAG = "solution-only"
"""Cells with this tag exist only in the solution notebook."""
PRIVATE_METADATA_KEY = "rlgrade_private"
"""Metadata key (notebook or cell) that never reaches students."""

CODE_STUB = ("# YOUR CODE HERE", "raise NotImplementedError()")
"""Lines that replace a solution region in a code cell."""
ANSWER_STUB = "YOUR ANSWER HERE"
"""Line that replaces a solution region in a markdown cell."""

_SOLUTION, _HIDDEN = "solution", "hidden tests"
_CODE_MARKERS = {
    "### BEGIN SOLUTION": ("begin", _SOLUTION),
    "### END SOLUTION": ("end", _SOLUTION),
    "### BEGIN HIDDEN TESTS": ("begin", _HIDDEN),
    "### END HIDDEN TESTS": ("end", _HIDDEN),
}
_TEXT_MARKERS = {
    **_CODE_MARKERS,
    "<!-- BEGIN SOLUTION -->": ("begin", _SOLUTION),
    "<!-- END SOLUTION -->": ("end", _SOLUTION),
    "<!-- BEGIN HIDDEN TESTS -->": ("begin", _HIDDEN),
    "<!-- END HIDDEN TESTS -->": ("end", _HIDDEN),
}
_BEGIN_OF = {_SOLUTION: "### BEGIN SOLUTION", _HIDDEN: "### BEGIN HIDDEN TESTS"}
_END_OF = {_SOLUTION: "### END SOLUTION", _HIDDEN: "### END HIDDEN TESTS"}
# Comment-like lines whose words are a marker's words: a misspelt marker.
_NEAR_MISS_RE = re.compile(
    r"^(?:#+|<!--)\s*(?:BEGIN|END)\s+(?:SOLUTIONS?|HIDDEN\s+TESTS?)\s*(?:-*>)?\s*#*\s*$", re.IGNORECASE
)
_DIFF_LINES = 40


def make_template(solution_nb: nbformat.NotebookNode) -> nbformat.NotebookNode:
    """Return the student template for a solution notebook.

    A pure function: ``solution_nb`` is not modified. Cell ids are kept so
    that locked cells can be matched against submissions later. Outputs and
    execution counts are cleared; notebook metadata is kept except the
    ``rlgrade_private`` key (which is also removed from cell metadata).

    Args:
        solution_nb: The instructor's notebook (nbformat v4).

    Returns:
        A new notebook.

    Raises:
        ConfigError: On unbalanced, nested or misspelt markers; the message
            names the cell index and line.

    >>> nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(
    ...     "def f(x):\\n    ### BEGIN SOLUTION\\n    return 2 * x\\n    ### END SOLUTION\\n")])
    >>> print(make_template(nb).cells[0].source)
    def f(x):
        # YOUR CODE HERE
        raise NotImplementedError()
    <BLANKLINE>
    """
    cells = []
    for index, cell in enumerate(solution_nb.cells):
        tags = cell.get("metadata", {}).get("tags")
        if isinstance(tags, list) and SOLUTION_ONLY_TAG in tags:
            continue
        # Outputs are never copied: solution notebooks can hold megabytes of them.
        new_cell = {key: copy.deepcopy(value) for key, value in cell.items() if key != "outputs"}
        new_cell.get("metadata", {}).pop(PRIVATE_METADATA_KEY, None)
        source = cell.get("source", "")
        source = "".join(source) if isinstance(source, list) else source
        new_cell["source"] = _rewrite_source(source, cell, index)
        if cell.get("cell_type") == "code":
            new_cell["outputs"] = []
            new_cell["execution_count"] = None
        cells.append(new_cell)
    rest = {key: copy.deepcopy(value) for key, value in solution_nb.items() if key != "cells"}
    rest.get("metadata", {}).pop(PRIVATE_METADATA_KEY, None)
    return nbformat.from_dict({**rest, "cells": cells})


def template_is_current(solution_path: Path, template_path: Path) -> tuple[bool, str]:
    """Check that a committed template is what the solution generates today.

    Both notebooks are serialised the way ``nbformat.writes`` does (sorted
    keys, sources split into lines) and compared, ignoring trailing newlines.

    Args:
        solution_path: The instructor's solution notebook.
        template_path: The committed student template.

    Returns:
        ``(True, "")`` when they match, otherwise ``(False, explanation)``
        where the explanation is a unified-diff excerpt (committed ->
        generated) or says why the template could not be read.

    Raises:
        ConfigError: If the solution notebook cannot be read or has bad markers.
    """
    generated = _serialise(make_template(_read_solution(solution_path)))
    template_path = Path(template_path)
    try:
        committed_text = template_path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return False, f"{template_path} does not exist; generate it from {solution_path} with write_template()."
    except (OSError, UnicodeDecodeError) as exc:
        return False, f"{template_path} could not be read ({exc}); regenerate it with write_template()."
    try:
        committed = _serialise(nbformat.v4.to_notebook_json(json.loads(committed_text)))
    except Exception as exc:
        # Any parse or shape failure means the same thing: the file is not the template we would write.
        return False, f"{template_path} is not a readable notebook ({type(exc).__name__}: {exc}); regenerate it."
    if committed.rstrip("\n") == generated.rstrip("\n"):
        return True, ""
    diff = list(
        difflib.unified_diff(
            committed.rstrip("\n").splitlines(),
            generated.rstrip("\n").splitlines(),
            fromfile=f"{template_path} (committed)",
            tofile=f"template generated from {Path(solution_path).name}",
            lineterm="",
            n=2,
        )
    )
    excerpt = diff[:_DIFF_LINES]
    if len(diff) > _DIFF_LINES:
        excerpt.append(f"... ({len(diff) - _DIFF_LINES} more diff lines)")
    return False, "\n".join(excerpt)


def write_template(solution_path: Path, template_path: Path) -> None:
    """Generate the template from a solution notebook and write it.

    The output is deterministic (same solution, byte-identical file) and is
    written atomically, so a crash never leaves half a template behind.

    Args:
        solution_path: The instructor's solution notebook.
        template_path: Where to write the student template; parent folders
            are created.

    Raises:
        ConfigError: If the solution cannot be read, has bad markers, or the
            template cannot be written.
    """
    template = make_template(_read_solution(solution_path))
    template_path = Path(template_path)
    try:
        template_path.parent.mkdir(parents=True, exist_ok=True)
        handle, tmp_name = tempfile.mkstemp(dir=template_path.parent, prefix=f".{template_path.name}.", suffix=".tmp")
        try:
            # newline="\n": the same bytes on every platform, so committed templates do not churn.
            with os.fdopen(handle, "w", encoding="utf-8", newline="\n") as out:
                nbformat.write(template, out)
            # mkstemp creates the file private (0600); a template is meant to be published.
            Path(tmp_name).chmod(0o644)
            os.replace(tmp_name, template_path)
        except BaseException:
            Path(tmp_name).unlink(missing_ok=True)
            raise
    except OSError as exc:
        raise ConfigError(f"Could not write the template {template_path}: {exc.strerror or exc}.") from exc


def _read_solution(path: Path) -> nbformat.NotebookNode:
    try:
        nb, _notes = read_notebook(Path(path))
    except NotebookError as exc:
        raise ConfigError(f"Solution notebook {path} cannot be read: {exc.message}") from exc
    return nb


def _serialise(nb: nbformat.NotebookNode) -> str:
    # The v4 JSON writer is what nbformat.writes ends in, minus its validation
    # step, which would log about (or add random ids to) a damaged template.
    return str(nbformat.v4.writes(nb))


def _rewrite_source(source: str, cell: dict[str, Any], index: int) -> str:
    """Apply the marker rules to one cell's source."""
    is_code = cell.get("cell_type") == "code"
    markers = _CODE_MARKERS if is_code else _TEXT_MARKERS
    out: list[str] = []
    open_kind: str | None = None
    open_line = 0
    indent = eol = ""
    # split("\n") rather than splitlines(): the latter also splits on characters
    # such as U+2028 that may sit inside a string literal, and would change the code.
    for lineno, line in enumerate(source.split("\n"), start=1):
        stripped = line.strip()
        marker = markers.get(stripped)
        if marker is None:
            if _NEAR_MISS_RE.match(stripped):
                raise _marker_error(
                    cell,
                    index,
                    lineno,
                    f"`{stripped}` looks like a marker but is not written exactly as one (markers are "
                    "case-sensitive, e.g. `### BEGIN SOLUTION`"
                    + ("" if is_code else " or `<!-- BEGIN SOLUTION -->`")
                    + "). Fix its spelling; as it stands the region would be published to students",
                )
            if open_kind is None:
                out.append(line)
            continue
        action, kind = marker
        if action == "begin":
            if open_kind is not None:
                raise _marker_error(
                    cell,
                    index,
                    lineno,
                    f"`{stripped}` opens a {kind} region inside the {open_kind} region opened on line "
                    f"{open_line}; regions cannot be nested. Close the first with `{_END_OF[open_kind]}`",
                )
            open_kind, open_line = kind, lineno
            indent = line[: len(line) - len(line.lstrip())]
            eol = "\r" if line.endswith("\r") else ""
            continue
        if open_kind != kind:
            opened = f"; the open region is {open_kind} (line {open_line})" if open_kind else ""
            raise _marker_error(
                cell, index, lineno, f"`{stripped}` has no matching `{_BEGIN_OF[kind]}` before it{opened}"
            )
        if kind == _SOLUTION:
            stub = CODE_STUB if is_code else (ANSWER_STUB,)
            out.extend(f"{indent}{text}{eol}" for text in stub)
        open_kind = None
    if open_kind is not None:
        raise _marker_error(
            cell, index, open_line, f"the {open_kind} region opened here is never closed with `{_END_OF[open_kind]}`"
        )
    return "\n".join(out)


def _marker_error(cell: dict[str, Any], index: int, lineno: int, problem: str) -> ConfigError:
    cell_id = cell.get("id")
    described = f"{cell.get('cell_type', '?')} cell" + (f" id {cell_id!r}" if cell_id else "")
    return ConfigError(f"Solution notebook, cell index {index} ({described}), line {lineno}: {problem}.")
