"""Read and validate student notebooks; cell roles, student ids and checksums.

Everything a student can upload passes through :func:`read_notebook` first. It
either returns a notebook in nbformat v4 (repaired where that is safe, with a
note for each repair) or raises :class:`~grader.core.errors.NotebookError` whose
message says what is wrong with the file and what the student should do. No
other exception type, and no ``nbformat`` ``ValidationError``, leaves this
module's readers.

Stored outputs are never graded (the grader runs the notebook again), so a
damaged output is dropped rather than rejected; a damaged *source* is never
guessed at.
"""

from __future__ import annotations

import ast
import copy
import hashlib
import json
import re
import unicodedata
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import nbformat
from nbformat import ValidationError
from nbformat.validator import get_validator, iter_validate

from grader.core.errors import NotebookError

__all__ = [
    "MAX_CELLS",
    "MAX_NOTEBOOK_BYTES",
    "MAX_STORED_OUTPUTS",
    "CodeCell",
    "cell_checksum",
    "code_cells",
    "file_sha256",
    "read_notebook",
    "read_notebook_bytes",
    "sanitize_student_id",
    "strip_outputs",
    "student_id_from_path",
    "unique_ids",
]

MAX_NOTEBOOK_BYTES = 100 * 1024 * 1024
"""Largest notebook file accepted; bigger files are almost always stored outputs gone wild."""

MAX_CELLS = 2000
"""Most cells a notebook may have (the assignment's ``limits.max_cells`` when it is graded). The course's
largest template has 36 cells; a notebook of thousands is an accident or an attack, and every cell costs
the grader work before any budget is counted (reading, checking, running, recording)."""

MAX_STORED_OUTPUTS = 10_000
"""Most stored outputs kept when a notebook is read; the outputs of the cells past it are dropped (with a
note) before the schema is checked, since checking each costs time and the grader runs the notebook
again anyway. Cells that print in a loop still hold one output each."""

SKIP_TAG = "skip-grading"
"""Cell tag marking a cell the grader does not execute (long training runs)."""

_SUPPORTED_MAJOR = 4
_CURRENT_MINOR: int = nbformat.v4.nbformat_minor
_CELL_TYPES = ("code", "markdown", "raw")
_CELL_KEYS = {
    "code": frozenset({"id", "cell_type", "metadata", "source", "outputs", "execution_count"}),
    "markdown": frozenset({"id", "cell_type", "metadata", "source", "attachments"}),
    "raw": frozenset({"id", "cell_type", "metadata", "source", "attachments"}),
}
_NOTEBOOK_KEYS = frozenset({"metadata", "nbformat", "nbformat_minor", "cells"})
_OUTPUT_TYPES = frozenset({"stream", "display_data", "execute_result", "error"})
_CELL_ID_RE = re.compile(r"^[a-zA-Z0-9_-]{1,64}$")
_STUDENT_ID_BAD_RUN_RE = re.compile(r"[^A-Za-z0-9._-]+")
_STUDENT_ID_MAX = 64
_STUDENT_ID_STRIP = "_.-"
# Each round repairs every damaged piece the schema finds; a repair that uncovers more damage needs
# another round, and a notebook still invalid after a few is damaged beyond what is safe to fix silently.
_MAX_REPAIR_ROUNDS = 3
_HASH_CHUNK = 1024 * 1024

# Files students upload by mistake instead of the .ipynb, recognised by their first bytes.
_MAGIC = (
    (b"PK\x03\x04", "a ZIP archive", "unzip it and submit the .ipynb file inside"),
    (b"%PDF", "a PDF document", "submit the .ipynb notebook file itself, not a PDF export of it"),
    (b"\x89PNG", "a PNG image", "submit the .ipynb notebook file, not a screenshot"),
    (b"\xff\xd8\xff", "a JPEG image", "submit the .ipynb notebook file, not a screenshot"),
    (b"\x1f\x8b", "a gzip archive", "decompress it and submit the .ipynb file inside"),
)

_REDOWNLOAD_HINT = (
    "Open the notebook in Jupyter, save it (File > Save), and submit the .ipynb file again; "
    "if Jupyter cannot open it either, re-download it or restore an earlier checkpoint."
)


def file_sha256(path: Path) -> str:
    """Return the hex SHA-256 of a file's bytes, reading it in chunks.

    Args:
        path: File to hash (a submission, usually).

    Returns:
        64 lowercase hex characters.

    Raises:
        NotebookError: If the file cannot be read.
    """
    digest = hashlib.sha256()
    try:
        with Path(path).open("rb") as handle:
            for chunk in iter(lambda: handle.read(_HASH_CHUNK), b""):
                digest.update(chunk)
    except OSError as exc:
        raise NotebookError(f"Could not read `{path}` to compute its checksum: {_os_reason(exc)}.") from exc
    return digest.hexdigest()


def read_notebook(path: Path, *, max_cells: int = MAX_CELLS) -> tuple[nbformat.NotebookNode, list[str]]:
    """Read a notebook file, checking its size before reading it all.

    Args:
        path: The ``.ipynb`` file.
        max_cells: Most cells accepted (see :func:`read_notebook_bytes`).

    Returns:
        The notebook in nbformat v4 and the notes for the student (see
        :func:`read_notebook_bytes`).

    Raises:
        NotebookError: If the file is missing, unreadable, too large, or not a
            notebook; the message is meant for the student.
    """
    path = Path(path)
    name = path.name or str(path)
    try:
        if path.is_dir():
            raise NotebookError(f"`{path}` is a folder, not a notebook file. Submit the .ipynb file itself.")
        size = path.stat().st_size
        _check_size(size, name)
        with path.open("rb") as handle:
            # Read one byte past the limit: the file may have grown since stat().
            data = handle.read(MAX_NOTEBOOK_BYTES + 1)
    except FileNotFoundError as exc:
        raise NotebookError(f"`{path}` does not exist. Check the file name and path.") from exc
    except OSError as exc:
        raise NotebookError(f"Could not read `{path}`: {_os_reason(exc)}.") from exc
    return read_notebook_bytes(data, name=name, max_cells=max_cells)


def read_notebook_bytes(data: bytes, *, name: str = "notebook", max_cells: int = MAX_CELLS
                        ) -> tuple[nbformat.NotebookNode, list[str]]:
    """Parse, upgrade and validate a notebook given as raw bytes.

    Older formats (nbformat 1-3) are upgraded to v4. Small structural damage
    (missing ``metadata``, missing ``outputs`` or ``execution_count`` on code
    cells, invalid stored outputs, duplicate cell ids, ...) is repaired; each
    repair adds a note. Damage that would mean guessing at the student's code
    is an error.

    The number of cells is checked as soon as the JSON is parsed, and stored
    outputs past :data:`MAX_STORED_OUTPUTS` are dropped, both before the schema
    is checked: that check is the costly step, and its cost grows with both.

    Args:
        data: The file's bytes.
        name: File name used in messages, e.g. ``"hw1.ipynb"``.
        max_cells: Most cells accepted (the assignment's ``limits.max_cells``);
            a notebook with more is an error.

    Returns:
        ``(notebook, notes)``: a valid nbformat v4 notebook and a list of
        short sentences for the student describing what was changed.

    Raises:
        NotebookError: With a message saying what is wrong and what to do.

    >>> nb, notes = read_notebook_bytes(b'{"cells": [], "metadata": {}, "nbformat": 4, "nbformat_minor": 5}')
    >>> nb.nbformat, notes
    (4, ['The notebook has no cells.'])
    """
    try:
        _check_size(len(data), name)
        text = _decode(data, name)
        raw = _parse_json(text, name)
        notes: list[str] = []
        nb = _to_v4(raw, name, notes, max_cells)
        _validate_and_repair(nb, name, notes)
    except NotebookError:
        raise
    except Exception as exc:
        # The readers above turn every expected problem into a NotebookError; this
        # is the last guard so that a student never sees a grader traceback.
        raise NotebookError(
            f"`{name}` could not be read as a notebook ({type(exc).__name__}: {_short(str(exc))}). "
            + _REDOWNLOAD_HINT
        ) from exc
    if not nb.cells:
        notes.append("The notebook has no cells.")
    return nb, notes


@dataclass(frozen=True)
class CodeCell:
    """A code cell as the grader sees it."""

    index: int
    """Position among all cells of the notebook (0-based)."""
    label: str
    """1-based position among code cells, as shown in tracebacks: ``Cell [3]``."""
    source: str
    """The cell's source text."""
    tags: tuple[str, ...]
    """The cell's tags, in notebook order."""
    cell_id: str | None
    """The nbformat cell id (``None`` before nbformat 4.5)."""
    skip: bool
    """True when the grader must not execute the cell (tag ``skip-grading`` or
    metadata ``{"rlgrade": {"skip": true}}``): students train there for hours."""


def code_cells(nb: nbformat.NotebookNode) -> list[CodeCell]:
    """List the code cells of a notebook, in order.

    Args:
        nb: A v4 notebook (from :func:`read_notebook`).

    Returns:
        One :class:`CodeCell` per code cell.

    >>> nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell("# Q1"),
    ...                                      nbformat.v4.new_code_cell("x = 1")])
    >>> [(c.index, c.label, c.source) for c in code_cells(nb)]
    [(1, '1', 'x = 1')]
    """
    result: list[CodeCell] = []
    for index, cell in enumerate(nb.cells):
        if cell.get("cell_type") != "code":
            continue
        metadata = cell.get("metadata") or {}
        tags = tuple(tag for tag in metadata.get("tags", ()) if isinstance(tag, str))
        rlgrade = metadata.get("rlgrade")
        skip = SKIP_TAG in tags or (isinstance(rlgrade, dict) and rlgrade.get("skip") is True)
        result.append(
            CodeCell(
                index=index,
                label=str(len(result) + 1),
                source=_source_text(cell.get("source", "")),
                tags=tags,
                cell_id=cell.get("id"),
                skip=skip,
            )
        )
    return result


_HEADING_RE = re.compile(r"^\s*(#{1,6}\s+|\*\*|__)")
_QUESTION_WORD_RE = re.compile(r"^(question|part|exercise|task|problem|q)\s*", re.IGNORECASE)
_NUMBER_RE = re.compile(r"^(\d+(?:\.\d+)*)\.?(?![\d])")


def _fold_text(text: str) -> str:
    return " ".join(re.sub(r"[^\w.]+", " ", text.casefold()).split())


def cell_questions(nb: nbformat.NotebookNode, questions: Iterable[Any]) -> dict[int, str]:
    """The question each cell belongs to, by cell index (cells before the first question are left out).

    A cell's ``{"rlgrade": {"question": ID}}`` metadata decides; otherwise a cell
    belongs to the question opened by the nearest heading above it. A markdown
    heading (``## Question 5. The Bellman equation``) or a bold lead-in
    (``**1.1** Write ...``) opens a question when it quotes the question's title,
    or starts with the title's number (``5``, ``1.1``).

    Args:
        nb: the notebook.
        questions: the assignment's questions (objects with ``id`` and ``title``).
    """
    qs = list(questions)
    by_title = sorted(((_fold_text(q.title), q.id) for q in qs if q.title.strip()), key=lambda x: -len(x[0]))
    by_number: dict[str, str] = {}
    for q in qs:
        m = _NUMBER_RE.match(q.title.strip())
        if m:
            by_number.setdefault(m.group(1), q.id)
    ids = {q.id for q in qs}
    found: dict[int, str] = {}
    current: str | None = None
    for index, cell in enumerate(nb.cells):
        metadata = cell.get("metadata") or {}
        own = metadata.get("rlgrade", {}).get("question") if isinstance(metadata.get("rlgrade"), dict) else None
        if cell.get("cell_type") == "markdown":
            for line in _source_text(cell.get("source", "")).splitlines():
                if not _HEADING_RE.match(line):
                    continue
                lead = _QUESTION_WORD_RE.sub("", line.strip().lstrip("#").strip().strip("*_").strip())
                folded = _fold_text(line)
                match = next((qid for title, qid in by_title if title and title in folded), None)
                number = _NUMBER_RE.match(lead)
                if match is None and number:
                    match = by_number.get(number.group(1))
                if match is not None:
                    current = match
                    break
                if line.lstrip().startswith("#"):
                    current = None  # a heading that opens no question ("Before you submit") closes the last one
        question = own if own in ids else current
        if question is not None:
            found[index] = question
    return found


def strip_outputs(nb: nbformat.NotebookNode) -> nbformat.NotebookNode:
    """Return a copy of ``nb`` with outputs and execution counts cleared.

    The input is not modified. Outputs are not copied at all, so this stays
    cheap for notebooks holding tens of megabytes of stored output.

    Args:
        nb: A v4 notebook.

    Returns:
        A new notebook.
    """
    cells = []
    for cell in nb.cells:
        new_cell = {key: copy.deepcopy(value) for key, value in cell.items() if key != "outputs"}
        if cell.get("cell_type") == "code":
            new_cell["outputs"] = []
            new_cell["execution_count"] = None
        cells.append(new_cell)
    rest = {key: copy.deepcopy(value) for key, value in nb.items() if key != "cells"}
    return nbformat.from_dict({**rest, "cells": cells})


def sanitize_student_id(text: str) -> str:
    """Turn any text into a safe student id made of ``[A-Za-z0-9._-]``.

    Accented letters lose their accents (NFKD, combining marks dropped), every
    run of other characters becomes one ``_``, leading and trailing ``_.-``
    are stripped and the result is cut to 64 characters. If nothing is left
    (a name written entirely in, say, Chinese script), the id is ``student_``
    followed by the first 8 hex digits of the SHA-256 of ``text``, so that
    different names still get different ids.

    Args:
        text: A name, e.g. from ``--student`` or a file name.

    Returns:
        The id.

    >>> sanitize_student_id("Émile Zoé")
    'Emile_Zoe'
    >>> sanitize_student_id("  ../hw1 (final) ")
    'hw1_final'
    """
    decomposed = unicodedata.normalize("NFKD", text)
    without_marks = "".join(ch for ch in decomposed if not unicodedata.combining(ch))
    cleaned = _STUDENT_ID_BAD_RUN_RE.sub("_", without_marks).strip(_STUDENT_ID_STRIP)
    cleaned = cleaned[:_STUDENT_ID_MAX].rstrip(_STUDENT_ID_STRIP)
    if cleaned:
        return cleaned
    # surrogatepass: file names with undecodable bytes arrive as lone surrogates.
    digest = hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()
    return f"student_{digest[:8]}"


def student_id_from_path(path: Path) -> str:
    """Derive a student id from a submission's file name (its stem).

    Args:
        path: The submitted file.

    Returns:
        ``sanitize_student_id(path.stem)``.

    >>> student_id_from_path(Path("submissions/Émile Zoé.ipynb"))
    'Emile_Zoe'
    """
    return sanitize_student_id(Path(path).stem)


def unique_ids(paths: Iterable[Path]) -> dict[Path, str]:
    """Give every submission in a batch its own student id.

    Files are taken in sorted path order. The first file to produce an id
    keeps it; later files with the same id get ``-2``, ``-3``, ... (skipping
    ids any file already has). Ids are compared case-insensitively because
    they name files and folders, and ``Alice`` and ``alice`` are the same
    folder on macOS and Windows. The result depends only on the set of paths.

    Args:
        paths: Submission files (duplicates are ignored).

    Returns:
        A mapping from each path to its id.

    >>> unique_ids([Path("b/ana.ipynb"), Path("a/ana.ipynb")])
    {PosixPath('a/ana.ipynb'): 'ana', PosixPath('b/ana.ipynb'): 'ana-2'}
    """
    ordered = sorted(set(map(Path, paths)))
    bases = {path: student_id_from_path(path) for path in ordered}
    # Reserve every natural id first, so that a file really named "ana-2"
    # keeps its id even when a second "ana" is seen before it.
    taken: set[str] = set()
    result: dict[Path, str] = {}
    for path in ordered:
        key = bases[path].casefold()
        if key not in taken:
            taken.add(key)
            result[path] = bases[path]
    for path in ordered:
        if path in result:
            continue
        base = bases[path]
        number = 2
        while True:
            suffix = f"-{number}"
            candidate = base[: _STUDENT_ID_MAX - len(suffix)].rstrip(_STUDENT_ID_STRIP) + suffix
            if candidate.casefold() not in taken:
                break
            number += 1
        taken.add(candidate.casefold())
        result[path] = candidate
    return {path: result[path] for path in ordered}


def cell_checksum(cell: dict[str, Any]) -> str:
    """Fingerprint a cell's type and source, to notice edits to locked cells.

    Trailing whitespace on each line, trailing blank lines and the line-ending
    style are ignored: editors change those without the student meaning to.

    Args:
        cell: A notebook cell (``source`` may be a string or a list of lines).

    Returns:
        64 lowercase hex characters.

    >>> a = cell_checksum({"cell_type": "code", "source": "x = 1  \\n"})
    >>> a == cell_checksum({"cell_type": "code", "source": ["x = 1"]})
    True
    """
    source = _source_text(cell.get("source", ""))
    lines = [line.rstrip() for line in source.replace("\r\n", "\n").replace("\r", "\n").split("\n")]
    normalised = "\n".join(lines).rstrip("\n")
    # NUL cannot appear in a cell type, so type and source cannot run into each other.
    payload = f"{cell.get('cell_type', '')}\0{normalised}"
    return hashlib.sha256(payload.encode("utf-8", "surrogatepass")).hexdigest()


# --- reading, step by step -------------------------------------------------


def _check_size(size: int, name: str) -> None:
    if size > MAX_NOTEBOOK_BYTES:
        raise NotebookError(
            f"`{name}` is {size / 2**20:.1f} MB; the grader accepts notebooks up to "
            f"{MAX_NOTEBOOK_BYTES // 2**20} MB. This is almost always stored output (big prints, "
            "images, progress bars): in Jupyter use Edit > Clear All Outputs, save, and submit again."
        )


def _decode(data: bytes, name: str) -> str:
    if not data or data.isspace():
        raise NotebookError(
            f"`{name}` is empty. The notebook was probably not saved before it was uploaded, "
            "or the upload was interrupted. Save the notebook in Jupyter (File > Save) and submit it again."
        )
    for magic, kind, what_to_do in _MAGIC:
        if data.startswith(magic):
            raise NotebookError(f"`{name}` is not a notebook: it is {kind}. Please {what_to_do}.")
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise NotebookError(
            f"`{name}` is not a text file the grader can read: it was saved as UTF-16, "
            "but notebooks are UTF-8. Open it in Jupyter, save it there (File > Save), and submit again."
        )
    if b"\x00" in data:
        raise NotebookError(
            f"`{name}` is not a text file (it contains NUL bytes), so it cannot be a notebook: "
            "the file is damaged or is a different kind of file. " + _REDOWNLOAD_HINT
        )
    try:
        # utf-8-sig is UTF-8 that also accepts (and drops) a leading byte-order
        # mark, which some Windows editors add and which JSON parsers reject.
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise NotebookError(
            f"`{name}` is not a text file in UTF-8: byte 0x{data[exc.start]:02X} on line {line} is not valid "
            "UTF-8. This usually means an editor re-saved the notebook in another encoding "
            "(Latin-1 or Windows-1252, say). " + _REDOWNLOAD_HINT
        ) from exc


def _parse_json(text: str, name: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise NotebookError(_json_error_message(text, exc, name)) from exc
    except (ValueError, RecursionError) as exc:
        # ValueError: an integer too long to convert; RecursionError: absurdly deep nesting.
        raise NotebookError(
            f"`{name}` is not a notebook Jupyter could have written ({_short(str(exc))}). " + _REDOWNLOAD_HINT
        ) from exc


def _json_error_message(text: str, exc: json.JSONDecodeError, name: str) -> str:
    problem = f"{exc.msg}: line {exc.lineno}, column {exc.colno}"
    if re.search(r"^<<<<<<< ", text, flags=re.MULTILINE):
        return (
            f"`{name}` is not valid JSON ({problem}): it contains git merge-conflict markers "
            "(`<<<<<<<`). Resolve the conflict (or take one side's version of the notebook), open it "
            "in Jupyter to check it, and submit again."
        )
    stripped = text.lstrip()
    if stripped.startswith("<"):
        return (
            f"`{name}` is not a notebook: it looks like an HTML page (it starts with `<`). This happens when "
            "the page showing the notebook is saved from the browser. In Jupyter use File > Download "
            "(or File > Save and Checkpoint, then upload the .ipynb file) and submit that file."
        )
    end = text.rstrip()
    # A complete notebook ends with the "}" closing the top-level object; a file
    # cut short mid-upload usually ends mid-string, which json reports at the string's start.
    if exc.pos >= len(end) or (stripped.startswith("{") and not end.endswith("}")):
        return (
            f"`{name}` is not valid JSON: it ends before the notebook is complete ({problem}), so the file "
            "looks truncated (the save or upload was probably interrupted). " + _REDOWNLOAD_HINT
        )
    if not stripped.startswith(("{", "[")):
        return (
            f"`{name}` is not a notebook: a notebook is a JSON file starting with `{{`, but this file "
            f"does not ({problem}). Did you submit a Python script or another file by mistake? "
            "Submit the .ipynb file you worked on in Jupyter."
        )
    return f"`{name}` is not valid JSON: {problem}. Was it edited by hand? " + _REDOWNLOAD_HINT


def _to_v4(raw: Any, name: str, notes: list[str], max_cells: int) -> nbformat.NotebookNode:
    if not isinstance(raw, dict):
        raise NotebookError(
            f"`{name}` contains valid JSON, but a {_json_kind(raw)} rather than a notebook (a notebook is "
            "a JSON object with a `cells` list). Did you submit the right file? Submit the .ipynb file "
            "you worked on in Jupyter."
        )
    _check_cell_count(raw, name, max_cells)
    major = raw.get("nbformat")
    if major is None and "cells" not in raw and "worksheets" not in raw:
        keys = ", ".join(f"`{key}`" for key in list(raw)[:5]) or "no keys at all"
        raise NotebookError(
            f"`{name}` is JSON but not a Jupyter notebook: it has no `cells` (its top-level keys are {keys}). "
            "Did you submit the right file? Submit the .ipynb file you worked on in Jupyter."
        )
    if major is None:
        major = 3 if "worksheets" in raw else _SUPPORTED_MAJOR
        if major == _SUPPORTED_MAJOR:
            notes.append(f"The notebook did not say which format version it uses; read it as nbformat {major}.")
        raw["nbformat"] = major
    if isinstance(major, bool) or not isinstance(major, int):
        raise NotebookError(
            f"`{name}` has an invalid format version (`nbformat` is {_short(json.dumps(major))}, not a number). "
            + _REDOWNLOAD_HINT
        )
    if major > _SUPPORTED_MAJOR:
        raise NotebookError(
            f"`{name}` uses nbformat {major}, which is newer than the nbformat {_SUPPORTED_MAJOR} the grader "
            f"reads. Save it as an nbformat {_SUPPORTED_MAJOR} notebook (the standard .ipynb of Jupyter) and "
            "submit again."
        )
    if major < 1:
        raise NotebookError(f"`{name}` has an invalid format version (`nbformat` is {major}). " + _REDOWNLOAD_HINT)
    if major < _SUPPORTED_MAJOR:
        return _upgrade(raw, major, name, notes)
    _repair_structure(raw, name, notes)
    return nbformat.v4.to_notebook_json(raw)


def _check_cell_count(raw: dict[str, Any], name: str, max_cells: int) -> None:
    """Refuse a notebook with more than ``max_cells`` cells, before anything costly is done with them."""
    cells = raw.get("cells")
    count = len(cells) if isinstance(cells, list) else 0
    worksheets = raw.get("worksheets")
    if isinstance(worksheets, list):  # nbformat 3 and older
        count += sum(len(ws["cells"]) for ws in worksheets
                     if isinstance(ws, dict) and isinstance(ws.get("cells"), list))
    if count > max_cells:
        raise NotebookError(
            f"`{name}` has {count:,} cells; the grader accepts notebooks of at most {max_cells:,} cells. "
            "Delete the cells you do not need (or merge small ones), save the notebook, and submit it again."
        )


def _upgrade(raw: dict[str, Any], major: int, name: str, notes: list[str]) -> nbformat.NotebookNode:
    try:
        old = nbformat.versions[major].to_notebook_json(raw, minor=raw.get("nbformat_minor", 0))
        nb = nbformat.convert(old, _SUPPORTED_MAJOR)
    except Exception as exc:
        # Old-format converters index freely into the JSON; any damage shows up as
        # an arbitrary exception, so they all mean the same thing here.
        raise NotebookError(
            f"`{name}` uses the old nbformat {major} and could not be upgraded to nbformat "
            f"{_SUPPORTED_MAJOR} ({type(exc).__name__}: {_short(str(exc))}). Open it in a current Jupyter, "
            "save it (which converts it), and submit again."
        ) from exc
    notes.append(f"The notebook was upgraded from nbformat {major} to nbformat {_SUPPORTED_MAJOR}.")
    cells = nb.get("cells")
    if isinstance(cells, list):
        # The converter invents random cell ids; derived ones keep reads reproducible.
        for index, cell in enumerate(cells):
            if isinstance(cell, dict):
                cell["id"] = f"cell-{index}"
    _repair_structure(nb, name, notes)
    return nb


def _repair_structure(nb: dict[str, Any], name: str, notes: list[str]) -> None:
    """Fix, in place, damage that nbformat's reader or schema would trip over."""
    cells = nb.get("cells")
    if cells is None:
        raise NotebookError(
            f"`{name}` says it is a notebook but has no `cells` list, so it is damaged. " + _REDOWNLOAD_HINT
        )
    if not isinstance(cells, list):
        raise NotebookError(
            f"`{name}` is damaged: its `cells` entry is a {_json_kind(cells)}, not a list of cells. "
            + _REDOWNLOAD_HINT
        )
    if not isinstance(nb.get("metadata"), dict):
        nb["metadata"] = {}
        notes.append("The notebook's metadata was missing or invalid and was reset.")
    unknown = sorted(set(nb) - _NOTEBOOK_KEYS)
    if unknown:
        for key in unknown:
            del nb[key]
        notes.append(f"Unknown top-level fields were removed: {', '.join(unknown)}.")
    minor = nb.get("nbformat_minor")
    if isinstance(minor, bool) or not isinstance(minor, int) or minor < 0:
        nb["nbformat_minor"] = _CURRENT_MINOR
        notes.append("The notebook's minor format version was missing or invalid; assumed the current one.")

    repaired: dict[str, list[int]] = {}
    for index, cell in enumerate(cells):
        if not isinstance(cell, dict):
            raise NotebookError(
                f"`{name}` is damaged: cell {index + 1} is a {_json_kind(cell)}, not a cell. " + _REDOWNLOAD_HINT
            )
    _cap_stored_outputs(cells, notes)
    for index, cell in enumerate(cells):
        for problem in _repair_cell(cell, index, name):
            repaired.setdefault(problem, []).append(index + 1)
    for problem, numbers in repaired.items():
        notes.append(f"Repaired {problem} in cell{'s' if len(numbers) > 1 else ''} {_number_list(numbers)}.")
    _repair_cell_ids(nb, notes)


def _cap_stored_outputs(cells: list[dict[str, Any]], notes: list[str]) -> None:
    """Drop the stored outputs of the cells past :data:`MAX_STORED_OUTPUTS` outputs in total."""
    total, dropped = 0, []
    for index, cell in enumerate(cells):
        outputs = cell.get("outputs")
        if not isinstance(outputs, list) or not outputs:
            continue
        total += len(outputs)
        if total > MAX_STORED_OUTPUTS:
            cell["outputs"] = []
            dropped.append(index + 1)
    if dropped:
        notes.append(
            f"Removed the stored outputs of cell{'s' if len(dropped) > 1 else ''} {_number_list(dropped)}: the "
            f"notebook held {total:,} stored outputs and the grader keeps at most {MAX_STORED_OUTPUTS:,} "
            "(it runs the notebook again anyway)."
        )


def _repair_cell(cell: dict[str, Any], index: int, name: str) -> list[str]:
    """Repair one cell in place; return a short phrase per kind of repair made."""
    problems = []
    cell_type = cell.get("cell_type")
    if cell_type is None and ("outputs" in cell or "execution_count" in cell):
        cell["cell_type"] = cell_type = "code"
        problems.append("a missing cell type (it has outputs, so it is a code cell)")
    if cell_type == "heading":
        # nbformat 3 heading cells sometimes survive hand conversions to v4.
        level = cell.pop("level", 1)
        level = level if isinstance(level, int) and 1 <= level <= 6 else 1
        cell["cell_type"] = cell_type = "markdown"
        cell["source"] = "#" * level + " " + _source_text(cell.get("source", ""))
        problems.append("an old heading cell (now a markdown cell)")
    if cell_type not in _CELL_TYPES:
        what = "has no cell type" if cell_type is None else f"has an unknown cell type {_short(json.dumps(cell_type))}"
        raise NotebookError(
            f"`{name}` is damaged: cell {index + 1} {what} (expected code, markdown or raw). " + _REDOWNLOAD_HINT
        )

    source = cell.get("source")
    if source is None:
        cell["source"] = ""
        problems.append("a missing source")
    elif isinstance(source, list) and not all(isinstance(line, str) for line in source):
        raise NotebookError(
            f"`{name}` is damaged: the source of cell {index + 1} contains something other than text. "
            + _REDOWNLOAD_HINT
        )
    elif not isinstance(source, (str, list)):
        raise NotebookError(
            f"`{name}` is damaged: the source of cell {index + 1} is a {_json_kind(source)}, not text. "
            + _REDOWNLOAD_HINT
        )
    # A list of lines is the normal on-disk form; nbformat's reader joins it.

    if not isinstance(cell.get("metadata"), dict):
        cell["metadata"] = {}
        problems.append("missing metadata")
    if "tags" in cell["metadata"]:
        tags = cell["metadata"]["tags"]
        # Hand-edited metadata often has a bare string or repeated tags; keep what is meant.
        wanted = [tags] if isinstance(tags, str) else tags if isinstance(tags, list) else []
        fixed = list(dict.fromkeys(tag for tag in wanted if isinstance(tag, str)))
        if fixed != tags:
            cell["metadata"]["tags"] = fixed
            problems.append("invalid tags")

    if cell_type == "code":
        if not isinstance(cell.get("outputs"), list):
            cell["outputs"] = []
            problems.append("missing outputs")
        if "execution_count" not in cell or not _valid_count(cell["execution_count"]):
            cell["execution_count"] = None
            problems.append("a missing execution count")
        kept = [output for output in cell["outputs"] if _repair_output(output)]
        if len(kept) != len(cell["outputs"]):
            cell["outputs"] = kept
            problems.append("unreadable stored outputs (removed; the grader runs the notebook again anyway)")

    extra = set(cell) - _CELL_KEYS[cell_type]
    if extra:
        for key in extra:
            del cell[key]
        problems.append("fields that do not belong in a " + cell_type + " cell (removed)")
    return problems


def _repair_output(output: Any) -> bool:
    """Complete an output in place; return False if it must be dropped."""
    if not isinstance(output, dict) or not isinstance(output.get("output_type"), str):
        return False
    if output["output_type"] not in _OUTPUT_TYPES:
        return False
    kind = output["output_type"]
    if kind in ("display_data", "execute_result"):
        output.setdefault("metadata", {})
        if not isinstance(output.get("data"), dict):
            return False
    if kind == "execute_result":
        output.setdefault("execution_count", None)
    if kind == "stream":
        output.setdefault("name", "stdout")
        text = output.get("text")
        # nbformat's reader joins a list of lines and would fail on anything else.
        if not (isinstance(text, str) or (isinstance(text, list) and all(isinstance(t, str) for t in text))):
            return False
    return True


def _repair_cell_ids(nb: dict[str, Any], notes: list[str]) -> None:
    cells = nb["cells"]
    has_ids = any("id" in cell for cell in cells)
    if nb["nbformat_minor"] < 5 and not has_ids:
        return  # ids did not exist before nbformat 4.5
    nb["nbformat_minor"] = max(nb["nbformat_minor"], 5)  # ids are only allowed from 4.5 on
    seen: set[str] = {
        cell["id"] for cell in cells if isinstance(cell.get("id"), str) and _CELL_ID_RE.match(cell["id"])
    }
    used: set[str] = set()
    fixed = 0
    for index, cell in enumerate(cells):
        cell_id = cell.get("id")
        if isinstance(cell_id, str) and _CELL_ID_RE.match(cell_id) and cell_id not in used:
            used.add(cell_id)
            continue
        # Derived from the position, not random, so reading a file twice gives the same notebook.
        number, candidate = 0, f"cell-{index}"
        while candidate in seen or candidate in used:
            number += 1
            candidate = f"cell-{index}-{number}"
        cell["id"] = candidate
        used.add(candidate)
        fixed += 1
    if fixed:
        notes.append(f"Gave {fixed} cell{'s' if fixed > 1 else ''} a new id (missing, invalid or duplicated).")


def _validate_and_repair(nb: nbformat.NotebookNode, name: str, notes: list[str]) -> None:
    """Validate against the nbformat schema, dropping damaged metadata, outputs and attachments.

    One round finds every error at once: the whole notebook is checked first
    (nbformat's compiled validator, all a valid notebook needs); when it is
    invalid, its metadata and each of its cells are checked on their own, and
    every error of a damaged cell is listed (``iter_validate`` with the cell's
    ``ref``). All of them are repaired together, then the whole notebook is
    checked once more. Repairing one error per full validation, as before, cost
    a second of CPU per damaged cell of a large notebook.

    Uses ``iter_validate`` rather than ``nbformat.validate``: the latter mutates
    the notebook (random cell ids) and emits warnings.
    """
    for _ in range(_MAX_REPAIR_ROUNDS):
        if _is_valid(nb, nb):
            return
        repairs = _Repairs()
        for path, message in _every_error(nb):
            if not _drop_invalid_part(nb, path, repairs):
                raise NotebookError(
                    f"`{name}` is not a valid notebook: {_describe_path(path)}: {_short(message)}. "
                    + _REDOWNLOAD_HINT
                )
        notes.extend(repairs.notes())
    raise NotebookError(f"`{name}` is damaged in too many places to repair safely. " + _REDOWNLOAD_HINT)


def _every_error(nb: nbformat.NotebookNode) -> list[tuple[list[Any], str]]:
    """Every schema error of ``nb`` as ``(path, message)``, found in one pass over its parts.

    The whole notebook's errors stop at the first error inside each cell (nbformat narrows a cell's
    ``oneOf`` error to one); a cell validated against its own definition lists them all.
    """
    found: list[tuple[list[Any], str]] = []
    rest = {key: value for key, value in nb.items() if key != "cells"}
    for error in iter_validate({**rest, "cells": []}):
        found.append((list(error.relative_path), error.message))
    minor = nb.get("nbformat_minor")
    for index, cell in enumerate(nb.cells):
        # The compiled validator answers for a valid cell in microseconds; only a damaged one is listed.
        if _is_valid({**rest, "metadata": {}, "cells": [cell]}, nb):
            continue
        ref = f"{cell.get('cell_type')}_cell"
        for error in iter_validate(cell, ref=ref, version=_SUPPORTED_MAJOR, version_minor=minor):
            found.append((["cells", index, *error.relative_path], error.message))
    if not found:
        # Every part is valid on its own: what is wrong lies between them.
        found = [(list(error.relative_path), error.message) for error in iter_validate(nb)]
    return found


def _is_valid(instance: dict[str, Any], nb: nbformat.NotebookNode) -> bool:
    """Whether ``instance`` (``nb`` or a notebook made of a part of it) is valid under ``nb``'s schema.

    Only a verdict: nbformat's compiled validator gives it without the pure-Python
    pass that ``iter_validate`` starts on an invalid notebook to describe its first error.
    """
    validator = get_validator(_SUPPORTED_MAJOR, nb.get("nbformat_minor"))
    if validator is None:  # no schema for this version: let iter_validate say so
        return next(iter_validate(instance), None) is None
    try:
        validator.validate(instance)
    except ValidationError:
        return False
    return True


class _Repairs:
    """The repairs of one round, collected so that each kind of repair is one note listing its cells."""

    def __init__(self) -> None:
        self._cells: dict[str, list[int]] = {}
        self._notebook: list[str] = []

    def notebook(self, note: str) -> None:
        if note not in self._notebook:
            self._notebook.append(note)

    def cell(self, what: str, number: int) -> None:
        numbers = self._cells.setdefault(what, [])
        if number not in numbers:
            numbers.append(number)

    def notes(self) -> list[str]:
        notes = list(self._notebook)
        for what, numbers in self._cells.items():
            cells = f"cell{'s' if len(numbers) > 1 else ''} {_number_list(numbers)}"
            notes.append(what.format(cells=cells))
        return notes


def _drop_invalid_part(nb: nbformat.NotebookNode, path: list[Any], repairs: _Repairs) -> bool:
    """Remove the invalid piece at ``path`` if that is safe and note it; ``False`` when it is not safe."""
    if len(path) >= 2 and path[0] == "metadata":
        nb.metadata.pop(path[1], None)
        repairs.notebook(f"Removed invalid notebook metadata `{path[1]}`.")
        return True
    if len(path) < 3 or path[0] != "cells" or not isinstance(path[1], int):
        return False
    cell, number, part = nb.cells[path[1]], path[1] + 1, path[2]
    if part == "metadata" and len(path) >= 4:
        cell.metadata.pop(path[3], None)
        # Braces in a key must not reach str.format.
        key = str(path[3]).replace("{", "{{").replace("}", "}}")
        repairs.cell(f"Removed invalid metadata `{key}` from {{cells}}.", number)
        return True
    if part == "outputs":
        cell.outputs = []
        repairs.cell("Removed the unreadable stored outputs of {cells} (the grader runs the notebook again anyway).",
                     number)
        return True
    if part == "attachments":
        cell.pop("attachments", None)
        repairs.cell("Removed unreadable attachments (images) from {cells}.", number)
        return True
    return False


# --- small helpers -----------------------------------------------------------


def _valid_count(count: Any) -> bool:
    return count is None or (isinstance(count, int) and not isinstance(count, bool) and count >= 0)


def _source_text(source: Any) -> str:
    if isinstance(source, list):
        return "".join(str(line) for line in source)
    return source if isinstance(source, str) else str(source)


def _describe_path(path: list[Any]) -> str:
    if len(path) >= 2 and path[0] == "cells" and isinstance(path[1], int):
        rest = "".join(f"[{part!r}]" for part in path[2:])
        return f"cell {path[1] + 1}{' field ' + rest if rest else ''}"
    return "the notebook" + "".join(f"[{part!r}]" for part in path)


def _json_kind(value: Any) -> str:
    if isinstance(value, list):
        return "JSON list"
    if isinstance(value, str):
        return "JSON string"
    if isinstance(value, bool):
        return "JSON boolean"
    if isinstance(value, (int, float)):
        return "JSON number"
    if value is None:
        return "JSON null"
    return "JSON object"


def _number_list(numbers: list[int], limit: int = 8) -> str:
    shown = ", ".join(map(str, numbers[:limit]))
    return shown + (f" and {len(numbers) - limit} more" if len(numbers) > limit else "")


def _short(text: str, limit: int = 160) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _os_reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


def imported_modules(source: str) -> set[str]:
    """The top-level modules that Python or notebook ``source`` imports (``import a.b``, ``from a import b``).

    IPython's magics and shell escapes are turned into Python first, so a cell holding ``%matplotlib
    inline`` still reveals its imports; source that does not parse reveals none.
    """
    from IPython.core.inputtransformer2 import TransformerManager  # noqa: PLC0415 - IPython: 0.2 s, only for magics

    try:
        tree = ast.parse(TransformerManager().transform_cell(source))
    except (SyntaxError, ValueError):
        return set()
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.add(node.module.split(".")[0])
    return found
