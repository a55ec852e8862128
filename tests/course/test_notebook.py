"""Tests for grader.course.notebook: reading damaged notebooks, cell roles, ids, checksums."""

from __future__ import annotations

import copy
import hashlib
import json
import random
import re
import time
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook, new_output
from nbformat.validator import iter_validate

from grader.core.errors import NotebookError
from grader.course import notebook
from grader.course.notebook import (
    MAX_NOTEBOOK_BYTES,
    CodeCell,
    cell_checksum,
    code_cells,
    file_sha256,
    read_notebook,
    read_notebook_bytes,
    sanitize_student_id,
    strip_outputs,
    student_id_from_path,
    unique_ids,
)

FILES = Path(__file__).parents[1] / "files" / "notebooks"
FIXTURES = sorted(FILES.glob("*.ipynb"))
ID_RE = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


def minimal_bytes() -> bytes:
    return (FILES / "minimal_v4.ipynb").read_bytes()


def as_bytes(obj: object) -> bytes:
    return json.dumps(obj).encode("utf-8")


def v4_dict(cells: list[dict], minor: int = 5) -> dict:
    return {"cells": cells, "metadata": {}, "nbformat": 4, "nbformat_minor": minor}


def read_error(data: bytes, name: str = "hw1.ipynb") -> str:
    with pytest.raises(NotebookError) as info:
        read_notebook_bytes(data, name=name)
    message = str(info.value)
    # Every message is for a student: no tracebacks, names the file, says what to do.
    assert "Traceback" not in message
    assert name in message
    assert any(word in message.lower() for word in ("submit", "save", "fix")), message
    return message


def is_valid(nb: nbformat.NotebookNode) -> bool:
    return next(iter_validate(nb), None) is None


# --- well-formed files ----------------------------------------------------------


@pytest.mark.parametrize("path", FIXTURES, ids=lambda p: p.name)
def test_every_fixture_reads_as_valid_v4(path: Path) -> None:
    nb, notes = read_notebook(path)
    assert nb.nbformat == 4
    assert is_valid(nb)
    assert all(isinstance(note, str) and note for note in notes)


@pytest.mark.parametrize("path", FIXTURES, ids=lambda p: p.name)
def test_reading_is_deterministic(path: Path) -> None:
    first, first_notes = read_notebook(path)
    second, second_notes = read_notebook(path)
    assert nbformat.writes(first) == nbformat.writes(second)
    assert first_notes == second_notes


def test_minimal_notebook_has_no_notes_and_joined_sources() -> None:
    nb, notes = read_notebook(FILES / "minimal_v4.ipynb")
    assert notes == []
    assert nb.cells[0].source == "# Homework 1\nImplement `discounted_return`."
    assert nb.cells[2].outputs[0].text == "ok\n"


def test_code_cells_positions_labels_and_skip() -> None:
    nb, _ = read_notebook(FILES / "minimal_v4.ipynb")
    cells = code_cells(nb)
    assert [(c.index, c.label) for c in cells] == [(1, "1"), (2, "2"), (3, "3"), (4, "4")]
    assert [c.cell_id for c in cells] == ["imports", "answer", "training", "plots"]
    assert [c.skip for c in cells] == [False, False, True, True]
    assert cells[1].tags == ("answer",)
    assert cells[0] == CodeCell(
        index=1, label="1", source="import numpy as np", tags=(), cell_id="imports", skip=False
    )


def test_code_cell_is_frozen() -> None:
    cell = code_cells(new_notebook(cells=[new_code_cell("x")]))[0]
    with pytest.raises(AttributeError):
        cell.source = "y"  # type: ignore[misc]


@pytest.mark.parametrize(
    ("metadata", "skip"),
    [
        ({}, False),
        ({"tags": ["skip-grading"]}, True),
        ({"tags": ["answer", "skip-grading"]}, True),
        ({"tags": ["skip"]}, False),
        ({"rlgrade": {"skip": True}}, True),
        ({"rlgrade": {"skip": False}}, False),
        ({"rlgrade": {"skip": "true"}}, False),  # only a real boolean counts
        ({"rlgrade": "skip"}, False),
    ],
)
def test_skip_rules(metadata: dict, skip: bool) -> None:
    nb = new_notebook(cells=[new_code_cell("train()", metadata=metadata)])
    assert code_cells(nb)[0].skip is skip


def test_code_cells_ignores_markdown_and_raw() -> None:
    nb = new_notebook(
        cells=[
            new_markdown_cell("text"),
            nbformat.v4.new_raw_cell("raw"),
            new_code_cell("a"),
            new_markdown_cell("more"),
            new_code_cell("b"),
        ]
    )
    assert [(c.index, c.label, c.source) for c in code_cells(nb)] == [(2, "1", "a"), (4, "2", "b")]


def test_bom_is_accepted() -> None:
    nb, notes = read_notebook_bytes(b"\xef\xbb\xbf" + minimal_bytes())
    assert len(nb.cells) == 5
    assert notes == []


def test_crlf_line_endings_are_accepted() -> None:
    data = minimal_bytes().replace(b"\n", b"\r\n")
    nb, _ = read_notebook_bytes(data)
    assert nb.cells[1].source == "import numpy as np"


def test_non_ascii_content_survives() -> None:
    nb = new_notebook(cells=[new_markdown_cell("Café, naïve, 强化学习, 🎲")])
    read, _ = read_notebook_bytes(nbformat.writes(nb).encode("utf-8"))
    assert read.cells[0].source == "Café, naïve, 强化学习, 🎲"


def test_empty_cell_list_is_readable_with_a_note() -> None:
    nb, notes = read_notebook_bytes(as_bytes(v4_dict([])))
    assert nb.cells == []
    assert notes == ["The notebook has no cells."]


# --- nbformat 3 and older minors -------------------------------------------------


def test_nbformat3_is_upgraded_with_a_note() -> None:
    nb, notes = read_notebook(FILES / "nbformat3.ipynb")
    assert nb.nbformat == 4
    assert any("upgraded from nbformat 3" in note for note in notes)
    assert [c.cell_type for c in nb.cells] == ["markdown", "code", "markdown"]
    assert nb.cells[0].source == "# Homework 1"
    assert nb.cells[1].source == "x = 1\nprint(x)"
    assert nb.cells[1].execution_count == 1
    assert nb.cells[1].outputs[0].text == "1\n"
    # Ids come from positions, not nbformat's random ones.
    assert [c.id for c in nb.cells] == ["cell-0", "cell-1", "cell-2"]


def test_nbformat3_without_version_key_but_with_worksheets() -> None:
    raw = json.loads((FILES / "nbformat3.ipynb").read_text(encoding="utf-8"))
    del raw["nbformat"]
    nb, notes = read_notebook_bytes(as_bytes(raw))
    assert len(nb.cells) == 3
    assert any("nbformat 3" in note for note in notes)


def test_broken_nbformat3_is_an_error() -> None:
    message = read_error(as_bytes({"nbformat": 3, "nbformat_minor": 0, "metadata": {}, "worksheets": "oops"}))
    assert "nbformat 3" in message


def test_nbformat_4_4_without_ids_stays_without_ids() -> None:
    raw = v4_dict(
        [{"cell_type": "code", "metadata": {}, "source": "x = 1", "outputs": [], "execution_count": None}], minor=4
    )
    nb, notes = read_notebook_bytes(as_bytes(raw))
    assert notes == []
    assert nb.nbformat_minor == 4
    assert code_cells(nb)[0].cell_id is None


def test_nbformat_4_4_with_ids_is_bumped_to_4_5() -> None:
    raw = v4_dict(
        [
            {"cell_type": "code", "id": "keep", "metadata": {}, "source": "x", "outputs": [], "execution_count": None},
            {"cell_type": "markdown", "metadata": {}, "source": "y"},
        ],
        minor=4,
    )
    nb, _ = read_notebook_bytes(as_bytes(raw))
    assert nb.nbformat_minor == 5
    assert nb.cells[0].id == "keep"
    assert nb.cells[1].id
    assert is_valid(nb)


def test_future_major_version_is_an_error() -> None:
    assert "newer" in read_error(as_bytes({"nbformat": 5, "nbformat_minor": 0, "metadata": {}, "cells": []}))


def test_future_minor_version_is_read() -> None:
    nb, _ = read_notebook_bytes(as_bytes(v4_dict([], minor=9)))
    assert nb.nbformat_minor == 9


@pytest.mark.parametrize("version", ["4", 4.0, None, True, -1, 0])
def test_odd_version_values(version: object) -> None:
    raw = v4_dict([])
    raw["nbformat"] = version
    if version is None:
        # With cells present a missing version is assumed to be 4.
        nb, notes = read_notebook_bytes(as_bytes(raw))
        assert nb.nbformat == 4
        assert notes
    else:
        read_error(as_bytes(raw))


# --- repairs -------------------------------------------------------------------------


def test_missing_keys_are_repaired_with_notes() -> None:
    nb, notes = read_notebook(FILES / "missing_keys.ipynb")
    text = " ".join(notes)
    assert "missing metadata" in text
    assert "missing outputs" in text
    assert "execution count" in text
    assert "new id" in text
    assert [c.source for c in nb.cells] == ["# Title\nSome text.", "x = 1\ny = 2", "print(x + y)"]
    assert nb.cells[1].outputs == []
    assert nb.cells[1].execution_count is None
    assert [c.id for c in nb.cells][1:] == ["a1", "a2"]
    assert is_valid(nb)


def test_source_as_list_of_lines_is_normal_and_not_noted() -> None:
    raw = v4_dict(
        [{"cell_type": "code", "id": "c", "metadata": {}, "source": ["a = 1\n", "b = 2"], "outputs": [],
          "execution_count": None}]
    )
    nb, notes = read_notebook_bytes(as_bytes(raw))
    assert nb.cells[0].source == "a = 1\nb = 2"
    assert notes == []


def test_missing_source_becomes_empty() -> None:
    nb, notes = read_notebook_bytes(as_bytes(v4_dict([{"cell_type": "markdown", "id": "m", "metadata": {}}])))
    assert nb.cells[0].source == ""
    assert any("missing source" in note for note in notes)


@pytest.mark.parametrize("source", [42, {"a": 1}, ["line", 3]])
def test_non_text_source_is_an_error(source: object) -> None:
    raw = v4_dict([{"cell_type": "markdown", "id": "m", "metadata": {}, "source": source}])
    assert "cell 1" in read_error(as_bytes(raw))


def test_missing_notebook_metadata_and_minor_are_repaired() -> None:
    nb, notes = read_notebook_bytes(as_bytes({"nbformat": 4, "cells": []}))
    assert nb.metadata == {}
    assert nb.nbformat_minor == nbformat.v4.nbformat_minor
    assert len(notes) >= 2


def test_cell_type_inferred_from_outputs() -> None:
    raw = v4_dict([{"id": "c", "metadata": {}, "source": "x", "outputs": [], "execution_count": 1}])
    nb, notes = read_notebook_bytes(as_bytes(raw))
    assert nb.cells[0].cell_type == "code"
    assert notes


def test_cell_without_any_type_is_an_error() -> None:
    assert "no cell type" in read_error(as_bytes(v4_dict([{"id": "c", "metadata": {}, "source": "x"}])))


def test_unknown_cell_type_is_an_error() -> None:
    raw = v4_dict([{"cell_type": "sql", "id": "c", "metadata": {}, "source": "select 1"}])
    assert "unknown cell type" in read_error(as_bytes(raw))


def test_heading_cell_in_v4_becomes_markdown() -> None:
    raw = v4_dict([{"cell_type": "heading", "level": 2, "id": "h", "metadata": {}, "source": "Part A"}])
    nb, notes = read_notebook_bytes(as_bytes(raw))
    assert nb.cells[0].cell_type == "markdown"
    assert nb.cells[0].source == "## Part A"
    assert notes


@pytest.mark.parametrize("cell", [5, "cell", None, ["code"]])
def test_cell_that_is_not_an_object_is_an_error(cell: object) -> None:
    assert "cell 1" in read_error(as_bytes(v4_dict([cell])))


def test_markdown_with_outputs_and_unknown_fields_is_cleaned() -> None:
    raw = v4_dict(
        [
            {"cell_type": "markdown", "id": "m", "metadata": {}, "source": "hi", "outputs": [], "execution_count": 2},
            {"cell_type": "code", "id": "c", "metadata": {}, "source": "x", "outputs": [], "execution_count": None,
             "collapsed": True, "prompt_number": 3},
        ]
    )
    raw["worksheets"] = []
    nb, notes = read_notebook_bytes(as_bytes(raw))
    assert set(nb.cells[0]) == {"cell_type", "id", "metadata", "source"}
    assert "collapsed" not in nb.cells[1]
    assert "worksheets" not in nb
    assert is_valid(nb)
    assert len(notes) >= 2


@pytest.mark.parametrize(
    ("tags", "expected"),
    [("skip-grading", ["skip-grading"]), (["a", "a", "b"], ["a", "b"]), (["a", 3], ["a"]), (7, [])],
)
def test_bad_tags_are_repaired(tags: object, expected: list[str]) -> None:
    raw = v4_dict([{"cell_type": "code", "id": "c", "metadata": {"tags": tags}, "source": "x", "outputs": [],
                    "execution_count": None}])
    nb, notes = read_notebook_bytes(as_bytes(raw))
    assert nb.cells[0].metadata.tags == expected
    assert notes
    assert is_valid(nb)


def test_duplicate_and_invalid_cell_ids_are_replaced() -> None:
    def cell(cell_id: object) -> dict:
        return {"cell_type": "markdown", "id": cell_id, "metadata": {}, "source": "x"}

    raw = v4_dict([cell("same"), cell("same"), cell("has space"), cell(12), cell("x" * 65), cell("cell-1")])
    nb, notes = read_notebook_bytes(as_bytes(raw))
    ids = [c.id for c in nb.cells]
    assert ids[0] == "same"
    assert ids[5] == "cell-1"
    assert len(set(ids)) == len(ids)
    assert any("new id" in note for note in notes)
    assert is_valid(nb)


def test_invalid_outputs_are_dropped_not_rejected() -> None:
    outputs = [
        {"output_type": "stream", "name": "stdout", "text": "kept\n"},
        5,
        {"output_type": "weird"},
        {"output_type": "display_data", "data": {"text/plain": 3}},  # data must be text
        {"output_type": "execute_result", "data": {"text/plain": "1"}},  # missing metadata, count
        {"output_type": "stream", "text": "no name\n"},
    ]
    raw = v4_dict([{"cell_type": "code", "id": "c", "metadata": {}, "source": "x = 1", "outputs": outputs,
                    "execution_count": 1}])
    nb, notes = read_notebook_bytes(as_bytes(raw))
    assert nb.cells[0].source == "x = 1"
    assert any("outputs" in note for note in notes)
    assert is_valid(nb)


def test_invalid_metadata_is_dropped() -> None:
    raw = v4_dict([{"cell_type": "code", "id": "c", "metadata": {"collapsed": "yes", "keep": 1}, "source": "x",
                    "outputs": [], "execution_count": None}])
    raw["metadata"] = {"kernelspec": {"name": "python3"}, "language_info": {"name": "python"}}
    nb, notes = read_notebook_bytes(as_bytes(raw))
    assert "kernelspec" not in nb.metadata
    assert nb.metadata.language_info.name == "python"
    assert nb.cells[0].metadata == {"keep": 1}
    assert any("kernelspec" in note for note in notes)
    assert is_valid(nb)


def test_bad_execution_counts_are_cleared() -> None:
    cells = [
        {"cell_type": "code", "id": f"c{i}", "metadata": {}, "source": "x", "outputs": [], "execution_count": count}
        for i, count in enumerate(["3", -1, 1.5, True])
    ]
    nb, _ = read_notebook_bytes(as_bytes(v4_dict(cells)))
    assert [c.execution_count for c in nb.cells] == [None] * 4


def test_repairs_do_not_emit_warnings(recwarn: pytest.WarningsRecorder) -> None:
    raw = v4_dict([{"cell_type": "code", "source": "x"}, {"cell_type": "markdown", "id": "m", "source": "y"}])
    read_notebook_bytes(as_bytes(raw))
    assert len(recwarn) == 0


# --- malformed files ----------------------------------------------------------------------

MALFORMED = {
    "empty": (b"", "empty"),
    "whitespace": (b" \n\t\n", "empty"),
    "nul bytes": (b"\x00\x00\x00\x00", "not a text file"),
    "binary junk": (bytes(range(256)) * 4, "not a text file"),
    "invalid utf-8 without nul": (b"\x80\x81\xfe{\xc3\x28", "not a text file"),
    "zip": (b"PK\x03\x04\x14\x00\x00\x00" + b"x" * 50, "ZIP archive"),
    "pdf": (b"%PDF-1.7\n%\xe2\xe3\xcf\xd3\n", "PDF"),
    "png": (b"\x89PNG\r\n\x1a\n\x00\x00", "PNG"),
    "gzip": (b"\x1f\x8b\x08\x00" + b"\x00" * 8, "gzip"),
    "utf-16": ('{"cells": []}'.encode("utf-16"), "UTF-16"),
    "latin-1": (
        '{"cells": [{"cell_type": "markdown", "metadata": {}, "source": "Réponse: café"}], '
        '"metadata": {}, "nbformat": 4, "nbformat_minor": 5}'.encode("latin-1"),
        "UTF-8",
    ),
    "invalid json": (b'{"cells": [1, 2,], "nbformat": 4}', "line 1, column"),
    "html page": (b"<!DOCTYPE html>\n<html><body>notebook</body></html>", "HTML"),
    "python script": (b"import numpy as np\n\nprint(np.pi)\n", "Python script"),
    "merge conflict": (
        b'{\n<<<<<<< HEAD\n "cells": [],\n=======\n "cells": [1],\n>>>>>>> branch\n "nbformat": 4\n}',
        "merge-conflict",
    ),
    "json list": (b"[1, 2, 3]", "JSON list"),
    "json string": (b'"a notebook"', "JSON string"),
    "json number": (b"42", "JSON number"),
    "json null": (b"null", "JSON null"),
    "dict without cells": (b'{"name": "hw1", "answers": [1, 2]}', "not a Jupyter notebook"),
    "empty dict": (b"{}", "not a Jupyter notebook"),
    "v4 without cells": (b'{"nbformat": 4, "nbformat_minor": 5, "metadata": {}}', "no `cells`"),
    "cells not a list": (b'{"nbformat": 4, "nbformat_minor": 5, "metadata": {}, "cells": {}}', "not a list"),
    "deep nesting": (b'{"cells": ' + b"[" * 200_000 + b"]" * 200_000 + b"}", "notebook"),
    "huge integer": (b'{"cells": [], "nbformat": ' + b"9" * 5000 + b"}", "notebook"),
}


@pytest.mark.parametrize(("data", "fragment"), list(MALFORMED.values()), ids=list(MALFORMED))
def test_malformed_files_give_clear_errors(data: bytes, fragment: str) -> None:
    message = read_error(data)
    assert fragment in message, message


def test_latin1_error_names_the_byte_and_line() -> None:
    data = b'{\n "cells": [],\n "x": "caf\xe9"\n}'
    message = read_error(data)
    assert "0xE9" in message
    assert "line 3" in message


def test_invalid_json_mentions_line_and_column() -> None:
    text = minimal_bytes().decode().replace('"cell_type": "code",', '"cell_type": "code",,', 1)
    message = read_error(text.encode())
    line = text.splitlines().index(next(li for li in text.splitlines() if ",," in li)) + 1
    assert f"line {line}, column" in message


@pytest.mark.parametrize("fraction", [0.01, 0.1, 0.25, 0.5, 0.75, 0.9, 0.99])
def test_truncated_json_is_reported_as_truncated(fraction: float) -> None:
    data = minimal_bytes()
    message = read_error(data[: int(len(data) * fraction)])
    assert "truncated" in message
    assert "line" in message


def test_every_prefix_of_a_notebook_fails_cleanly() -> None:
    data = minimal_bytes().rstrip()
    for end in range(1, len(data), 7):
        with pytest.raises(NotebookError):
            read_notebook_bytes(data[:end])


def test_random_byte_damage_only_ever_raises_notebook_error() -> None:
    rng = random.Random(1234)
    original = minimal_bytes()
    for _ in range(300):
        data = bytearray(original)
        for _ in range(rng.randint(1, 5)):
            position = rng.randrange(len(data))
            choice = rng.random()
            if choice < 0.4:
                data[position] = rng.randrange(256)
            elif choice < 0.7:
                del data[position]
            else:
                data.insert(position, rng.choice(b'{}[]",:0 \n\\'))
        try:
            nb, _ = read_notebook_bytes(bytes(data))
        except NotebookError:
            continue
        assert is_valid(nb)


def _random_replacements(value: object, rng: random.Random) -> object:
    junk = [None, 0, -3, 1.5, True, "", "text", [], {}, [None], {"k": None}]
    if rng.random() < 0.08:
        return rng.choice(junk)
    if isinstance(value, dict):
        keys = [key for key in value if rng.random() > 0.05]
        return {key: _random_replacements(value[key], rng) for key in keys}
    if isinstance(value, list):
        return [_random_replacements(item, rng) for item in value if rng.random() > 0.05]
    return value


def test_random_structural_damage_only_ever_raises_notebook_error() -> None:
    rng = random.Random(99)
    sources = [json.loads((FILES / name).read_text(encoding="utf-8")) for name in
               ("minimal_v4.ipynb", "nbformat3.ipynb", "solution.ipynb", "missing_keys.ipynb")]
    for _ in range(400):
        damaged = _random_replacements(copy.deepcopy(rng.choice(sources)), rng)
        try:
            nb, notes = read_notebook_bytes(as_bytes(damaged))
        except NotebookError as exc:
            assert "Traceback" not in str(exc)
            continue
        assert is_valid(nb)
        assert all(isinstance(note, str) for note in notes)


# --- size -------------------------------------------------------------------------------------


def test_thirty_megabytes_of_stored_output_is_fine() -> None:
    line = "episode 123: return = 4.5678, loss = 0.000123 " + "#" * 50 + "\n"
    text = line * (30 * 2**20 // len(line))
    cell = new_code_cell("train()", execution_count=1, outputs=[new_output("stream", name="stdout", text=text)])
    image = new_code_cell(
        "plot()", execution_count=2,
        outputs=[new_output("display_data", data={"image/png": "iVBORw0KGgo" * 100_000, "text/plain": "<Figure>"})],
    )
    data = nbformat.writes(new_notebook(cells=[new_markdown_cell("# big"), cell, image])).encode()
    assert len(data) > 30 * 2**20

    start = time.perf_counter()
    nb, notes = read_notebook_bytes(data)
    elapsed = time.perf_counter() - start

    assert notes == []
    assert nb.cells[1].outputs[0].text == text
    assert elapsed < 20, f"reading took {elapsed:.1f}s"
    stripped = strip_outputs(nb)
    assert stripped.cells[1].outputs == []
    assert len(nb.cells[1].outputs) == 1


def test_too_large_bytes_are_rejected(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(notebook, "MAX_NOTEBOOK_BYTES", 1000)
    message = read_error(b"{" + b" " * 2000 + b"}")
    assert "MB" in message
    assert "Clear All Outputs" in message


def test_too_large_file_is_rejected_before_reading(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "huge.ipynb"
    with path.open("wb") as handle:
        handle.truncate(MAX_NOTEBOOK_BYTES + 1)  # sparse: costs no disk space

    def refuse_to_open(*args: object, **kwargs: object) -> None:
        raise AssertionError("the file must not be opened")

    monkeypatch.setattr(Path, "open", refuse_to_open)
    with pytest.raises(NotebookError, match=r"100\.0 MB.*up to 100 MB"):
        read_notebook(path)


def test_limit_is_100_mib() -> None:
    assert MAX_NOTEBOOK_BYTES == 100 * 1024 * 1024


# --- files on disk ------------------------------------------------------------------------------


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(NotebookError, match="does not exist"):
        read_notebook(tmp_path / "nope.ipynb")


def test_directory_instead_of_file(tmp_path: Path) -> None:
    with pytest.raises(NotebookError, match="folder"):
        read_notebook(tmp_path)


def test_unreadable_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "locked.ipynb"
    path.write_bytes(minimal_bytes())

    def denied(*args: object, **kwargs: object) -> None:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "open", denied)
    with pytest.raises(NotebookError, match="Permission denied"):
        read_notebook(path)


def test_file_name_with_spaces_and_accents(tmp_path: Path) -> None:
    path = tmp_path / "Émile Zoé – devoir 1 (final).ipynb"
    path.write_bytes(minimal_bytes())
    nb, _ = read_notebook(path)
    assert len(nb.cells) == 5
    assert student_id_from_path(path) == "Emile_Zoe_devoir_1_final"

    path.write_bytes(b"")
    with pytest.raises(NotebookError) as info:
        read_notebook(path)
    assert "Émile Zoé – devoir 1 (final).ipynb" in str(info.value)


def test_file_sha256(tmp_path: Path) -> None:
    path = tmp_path / "a.ipynb"
    data = bytes(range(256)) * 10_000
    path.write_bytes(data)
    assert file_sha256(path) == hashlib.sha256(data).hexdigest()
    with pytest.raises(NotebookError):
        file_sha256(tmp_path / "missing.ipynb")


# --- edited notebooks -------------------------------------------------------------------------------


def test_deleted_and_reordered_cells_are_still_readable(tmp_path: Path) -> None:
    nb, _ = read_notebook(FILES / "minimal_v4.ipynb")
    checksums = {cell.id: cell_checksum(cell) for cell in nb.cells}
    edited = copy.deepcopy(nb)
    del edited.cells[1]  # the student deleted the imports cell
    edited.cells.reverse()
    edited.cells.append(new_code_cell("extra = 1", id="extra"))
    path = tmp_path / "edited.ipynb"
    nbformat.write(edited, path)

    again, notes = read_notebook(path)
    assert notes == []
    assert [c.id for c in again.cells] == ["plots", "training", "answer", "intro", "extra"]
    cells = code_cells(again)
    assert [(c.cell_id, c.index, c.label) for c in cells] == [
        ("plots", 0, "1"), ("training", 1, "2"), ("answer", 2, "3"), ("extra", 4, "4")
    ]
    # A moved cell keeps its checksum: edits, not moves, are what locked cells detect.
    for cell in again.cells[:4]:
        assert cell_checksum(cell) == checksums[cell.id]


def test_strip_outputs_copies_and_clears() -> None:
    nb, _ = read_notebook(FILES / "minimal_v4.ipynb")
    before = nbformat.writes(nb)
    stripped = strip_outputs(nb)
    assert nbformat.writes(nb) == before
    assert all(c.outputs == [] and c.execution_count is None for c in stripped.cells if c.cell_type == "code")
    assert [c.source for c in stripped.cells] == [c.source for c in nb.cells]
    assert [c.id for c in stripped.cells] == [c.id for c in nb.cells]
    assert stripped.metadata == nb.metadata
    assert is_valid(stripped)
    stripped.cells[0].metadata["changed"] = True
    assert "changed" not in nb.cells[0].metadata


# --- student ids --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("file_name", "expected"),
    [
        ("Émile Zoé.ipynb", "Emile_Zoe"),
        ("alice.ipynb", "alice"),
        ("hw1 (final) v2.ipynb", "hw1_final_v2"),
        ("  --weird  name..ipynb", "weird_name"),
        ("Ana-María_López.ipynb", "Ana-Maria_Lopez"),
        ("ﬁnal.ipynb", "final"),  # ligature, decomposed by NFKD
        ("ｆｕｌｌｗｉｄｔｈ１.ipynb", "fullwidth1"),
        ("smith.j@uni.edu.ipynb", "smith.j_uni.edu"),
        ("a$$$b###c.ipynb", "a_b_c"),
    ],
)
def test_student_id_from_path(file_name: str, expected: str) -> None:
    assert student_id_from_path(Path("submissions") / file_name) == expected


@pytest.mark.parametrize("stem", ["张伟", "Владимир", "...", "___", "🎲🎲", " "])
def test_student_id_falls_back_to_a_hash(stem: str) -> None:
    expected = "student_" + hashlib.sha256(stem.encode()).hexdigest()[:8]
    assert sanitize_student_id(stem) == expected
    assert student_id_from_path(Path(f"{stem}.ipynb")) == expected


def test_different_scripts_get_different_fallback_ids() -> None:
    assert sanitize_student_id("张伟") != sanitize_student_id("李娜")


def test_student_id_is_cut_to_64_characters() -> None:
    assert sanitize_student_id("a" * 200) == "a" * 64
    # The cut must not leave a trailing separator behind.
    assert sanitize_student_id("a" * 63 + " b") == "a" * 63


@pytest.mark.parametrize(
    "text", ["Émile Zoé", "x" * 100, "-._a._-", "a/../../b", "con", "tab\there", "nul\x00byte", "\udcff bytes"]
)
def test_sanitized_ids_are_always_safe(text: str) -> None:
    result = sanitize_student_id(text)
    assert ID_RE.match(result), result
    assert result[0] not in "_.-" and result[-1] not in "_.-"
    assert sanitize_student_id(result) == result  # idempotent


def test_unique_ids_suffixes_in_sorted_order() -> None:
    paths = [Path("c/ana.ipynb"), Path("a/ana.ipynb"), Path("b/ana.ipynb"), Path("a/bob.ipynb")]
    expected = {
        Path("a/ana.ipynb"): "ana",
        Path("a/bob.ipynb"): "bob",
        Path("b/ana.ipynb"): "ana-2",
        Path("c/ana.ipynb"): "ana-3",
    }
    assert unique_ids(paths) == expected
    shuffled = paths[:]
    random.Random(0).shuffle(shuffled)
    assert unique_ids(shuffled) == expected
    assert list(unique_ids(shuffled)) == sorted(expected)


def test_unique_ids_respect_a_real_file_with_a_suffix_like_name() -> None:
    ids = unique_ids([Path("a/ana.ipynb"), Path("b/ana.ipynb"), Path("c/ana-2.ipynb")])
    assert ids == {Path("a/ana.ipynb"): "ana", Path("b/ana.ipynb"): "ana-3", Path("c/ana-2.ipynb"): "ana-2"}


def test_unique_ids_after_sanitising_and_ignoring_case() -> None:
    ids = unique_ids([Path("x/Émile Zoé.ipynb"), Path("y/Emile_Zoe.ipynb"), Path("z/emile zoe.ipynb")])
    assert sorted(ids.values(), key=str.casefold) == ["Emile_Zoe", "Emile_Zoe-2", "emile_zoe-3"]


def test_unique_ids_stay_within_64_characters() -> None:
    ids = unique_ids([Path(f"{d}/{'n' * 80}.ipynb") for d in "abc"])
    assert all(len(value) <= 64 for value in ids.values())
    assert len(set(ids.values())) == 3
    assert ids[Path(f"b/{'n' * 80}.ipynb")] == "n" * 62 + "-2"


def test_unique_ids_ignores_duplicate_paths() -> None:
    assert unique_ids([Path("a.ipynb"), Path("a.ipynb")]) == {Path("a.ipynb"): "a"}
    assert unique_ids([]) == {}


# --- checksums ------------------------------------------------------------------------------------------


def test_cell_checksum_ignores_whitespace_noise() -> None:
    base = cell_checksum({"cell_type": "code", "source": "x = 1\ny = 2"})
    assert len(base) == 64 and int(base, 16) >= 0
    for variant in ["x = 1   \ny = 2\t", "x = 1\r\ny = 2", "x = 1\ny = 2\n\n", ["x = 1\n", "y = 2"]]:
        assert cell_checksum({"cell_type": "code", "source": variant}) == base


def test_cell_checksum_notices_real_changes() -> None:
    base = cell_checksum({"cell_type": "code", "source": "x = 1"})
    assert cell_checksum({"cell_type": "code", "source": "x = 2"}) != base
    assert cell_checksum({"cell_type": "code", "source": "  x = 1"}) != base  # indentation matters in Python
    assert cell_checksum({"cell_type": "markdown", "source": "x = 1"}) != base
    assert cell_checksum(new_code_cell("x = 1")) == base


def test_imported_modules_reads_cells_with_magics() -> None:
    from grader.course.notebook import imported_modules

    cell = "%matplotlib inline\nimport numpy as np\nfrom torch import nn\nimport os.path\nfrom . import local\n!ls"
    assert imported_modules(cell) == {"numpy", "torch", "os"}
    assert imported_modules("def broken(:\n    import scipy") == set()
