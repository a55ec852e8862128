"""A submission's answers to its manual parts, copied out of the notebook as plain data.

The answer cell of a manual part carries the metadata ``{"rlgrade": {"manual":
NAME}}`` in the solution notebook, and so in the template students start from.
In a submission it is found by that metadata, or else by the template cell's id
(Jupyter keeps both when a student edits the cell). A markdown cell is copied
with its attachments (a photo of a derivation pasted into the cell); a code
cell with the outputs of the grading run.

Everything here comes from the student and stays data: sources and outputs are
capped in size, and only the output types a TA's page can show safely are kept
(text, errors, PNG/JPEG images, LaTeX). The answer's hash covers what the
student wrote (cell types, sources, attachments), not the outputs, so running
the same answer again gives the same hash and its grading stays valid.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from grader.core.results import MANUAL, CheckResult
from grader.course.config import ManualPart

__all__ = ["MAX_SOURCE_CHARS", "Answer", "answer_cell_ids", "extract_answer", "failed_result", "marked_cells",
           "pending_result"]

MAX_SOURCE_CHARS = 50_000
"""Longest source (and text output) kept per cell."""
_MAX_IMAGE_CHARS = 2_000_000
_MAX_OUTPUTS = 20
_MAX_ATTACHMENTS = 5
_KEPT_MIME = ("text/plain", "text/latex", "image/png", "image/jpeg")


@dataclass(frozen=True)
class Answer:
    """What a student wrote for one manual part."""

    part: str
    found: bool
    """False when no cell of the submission is the answer cell (deleted, or its metadata and id both changed)."""
    cells: tuple[dict[str, Any], ...] = ()
    """``{"cell_type", "source", "outputs", "attachments", "index"}`` per cell, in notebook order."""
    blank: bool = True
    """True when nothing was written: the cell is empty or still holds the template's text."""
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def sha256(self) -> str:
        """A hash of what was written (types, sources, attachments): equal answers have equal hashes."""
        canon = [{"cell_type": c["cell_type"], "source": c["source"], "attachments": c.get("attachments", {})}
                 for c in self.cells]
        payload = json.dumps({"found": self.found, "cells": canon}, sort_keys=True, ensure_ascii=False)
        return hashlib.sha256(payload.encode("utf-8", "surrogatepass")).hexdigest()

    def to_json(self) -> dict[str, Any]:
        return {"found": self.found, "blank": self.blank, "sha256": self.sha256, "cells": list(self.cells),
                "notes": list(self.notes)}


def _rlgrade_meta(cell: Mapping[str, Any]) -> Mapping[str, Any]:
    meta = (cell.get("metadata") or {}).get("rlgrade")
    return meta if isinstance(meta, Mapping) else {}


def marked_cells(nb: Mapping[str, Any]) -> dict[str, list[int]]:
    """Manual part name to the indices of the cells marked as its answer.

    >>> marked_cells({"cells": [{"cell_type": "markdown", "metadata": {"rlgrade": {"manual": "q1_why"}}}]})
    {'q1_why': [0]}
    """
    found: dict[str, list[int]] = {}
    for index, cell in enumerate(nb.get("cells") or []):
        if isinstance(cell, Mapping):
            name = _rlgrade_meta(cell).get("manual")
            if isinstance(name, str) and name:
                found.setdefault(name, []).append(index)
    return found


def answer_cell_ids(template: Mapping[str, Any] | None) -> dict[str, tuple[str | None, str]]:
    """Manual part name to ``(cell id, source)`` of its answer cell in the template (the stub students start from)."""
    if template is None:
        return {}
    cells = template.get("cells") or []
    out = {}
    for name, indices in marked_cells(template).items():
        cell = cells[indices[0]]
        out[name] = (cell.get("id"), _text(cell.get("source")))
    return out


def extract_answer(nb: Mapping[str, Any], part: ManualPart,
                   template_cells: Mapping[str, tuple[str | None, str]] | None = None) -> Answer:
    """Copy the answer to ``part`` out of a submission (executed, so that code cells have their outputs).

    Args:
        nb: the submission as a notebook dict (after the grading run, for code outputs).
        part: the manual part.
        template_cells: from :func:`answer_cell_ids` of the template: the answer cell's id, used when the
            student's copy lost its metadata, and its stub text, to tell a blank answer.
    """
    cells = [c for c in (nb.get("cells") or []) if isinstance(c, Mapping)]
    indices = marked_cells(nb).get(part.name, [])
    cell_id, stub = (template_cells or {}).get(part.name, (None, ""))
    notes: list[str] = []
    if not indices and cell_id:
        indices = [i for i, c in enumerate(cells) if c.get("id") == cell_id][:1]
    if not indices:
        return Answer(part.name, False, (), True, ("No answer cell was found: the cell marked for this answer is "
                                                   "missing from the notebook (deleted or replaced).",))
    if len(indices) > 1:
        notes.append(f"{len(indices)} cells are marked as this answer; all are shown.")
    copied = tuple(_copy_cell(cells[i], i) for i in indices)
    written = "".join(c["source"] for c in copied).strip()
    same_as_stub = bool(stub.strip()) and _normal(written) == _normal(stub)
    blank = (not written or same_as_stub) and not any(c.get("attachments") for c in copied)
    return Answer(part.name, True, copied, blank, tuple(notes))


def pending_result(part: ManualPart, answer: Answer) -> CheckResult:
    """The result entry of a manual part at grading time: 0 points, ``pending`` until a TA grades it."""
    if not answer.found:
        output = "No answer found for this part: " + answer.notes[0] + " A TA will still look at it."
    elif answer.blank:
        output = "This answer looks blank (the cell still holds the template's text). A TA will grade it."
    else:
        output = f"A TA grades this answer ({part.points:g} points) with the course's rubric."
    return CheckResult(name=part.name, question=part.question, score=0.0, max_score=part.points, status="pending",
                       output=output, visibility=MANUAL, description=part.description,
                       details={"answer": answer.to_json(), "scoring": part.scoring})


def failed_result(part: ManualPart, why: str) -> CheckResult:
    """The entry of a manual part of a submission that could not be read at all: nothing to grade."""
    return CheckResult(name=part.name, question=part.question, score=0.0, max_score=part.points, status="skipped",
                       output=f"not graded: {why}", visibility=MANUAL, description=part.description,
                       details={"answer": Answer(part.name, False).to_json(), "scoring": part.scoring})


def _copy_cell(cell: Mapping[str, Any], index: int) -> dict[str, Any]:
    kind = cell.get("cell_type") if cell.get("cell_type") in ("code", "markdown", "raw") else "raw"
    out: dict[str, Any] = {"cell_type": kind, "source": _clip(_text(cell.get("source"))), "index": index,
                           "outputs": [], "attachments": {}}
    if kind == "code":
        outputs = [o for o in (cell.get("outputs") or []) if isinstance(o, Mapping)]
        out["outputs"] = [c for o in outputs[:_MAX_OUTPUTS] if (c := _copy_output(o)) is not None]
    attachments = cell.get("attachments")
    if isinstance(attachments, Mapping):
        for name, bundle in list(attachments.items())[:_MAX_ATTACHMENTS]:
            if isinstance(name, str) and isinstance(bundle, Mapping):
                kept = {m: _text(bundle[m]) for m in ("image/png", "image/jpeg") if m in bundle
                        and len(_text(bundle[m])) <= _MAX_IMAGE_CHARS}
                if kept:
                    out["attachments"][name[:200]] = kept
    return out


def _copy_output(output: Mapping[str, Any]) -> dict[str, Any] | None:
    kind = output.get("output_type")
    if kind == "stream":
        return {"output_type": "stream", "name": "stderr" if output.get("name") == "stderr" else "stdout",
                "text": _clip(_text(output.get("text")))}
    if kind == "error":
        tb = output.get("traceback")
        return {"output_type": "error", "ename": _clip(_text(output.get("ename")), 500),
                "evalue": _clip(_text(output.get("evalue")), 5000),
                "traceback": [_clip(_text(line), 5000) for line in tb[:50]] if isinstance(tb, list) else []}
    if kind in ("execute_result", "display_data"):
        data = output.get("data")
        if not isinstance(data, Mapping):
            return None
        kept = {}
        for mime in _KEPT_MIME:
            if mime in data:
                value = _text(data[mime])
                limit = _MAX_IMAGE_CHARS if mime.startswith("image/") else MAX_SOURCE_CHARS
                if len(value) <= limit:
                    kept[mime] = value
        return {"output_type": "display_data", "data": kept} if kept else None
    return None


def _text(value: Any) -> str:
    if isinstance(value, list):
        return "".join(v for v in value if isinstance(v, str))
    return value if isinstance(value, str) else ""


def _clip(text: str, limit: int = MAX_SOURCE_CHARS) -> str:
    return text if len(text) <= limit else text[:limit] + f"\n[... {len(text) - limit:,} more characters not kept]"


def _normal(text: str) -> str:
    return " ".join(text.split())
