"""Results as data: what grading one submission produced.

The JSON form (``SubmissionResult.to_json``) is a contract that later tooling
relies on. Keys: ``assignment``, ``student``, ``submission`` (``path``,
``sha256``), ``status`` (``graded`` or ``failed``; when ``failed``, ``error``
holds a clear message), ``score``, ``max_score`` (sums over ``tests``),
``tests`` (each ``name``, ``score``, ``max_score``, ``status``, ``output``,
``visibility``), ``seeds``, ``environment``, ``duration_s``, and for an
assignment with per-student parameters ``parameters`` (``id``, ``seed``,
``values``, what the data cells held, the stored ``answers`` and any
``matches`` with other students' parameters). More keys may be added; none
may be removed.

A manual part (graded by a TA with a rubric, see :mod:`grader.manual`) is an
entry of ``tests`` with ``visibility`` ``manual``; at grading time its status is
``pending`` and its score 0, its ``details["answer"]`` holds the student's
answer cells, and ``pending_points`` (top level) sums the points that wait for
a TA. Its score is decided later, in the gradebook.

A result's JSON form is kept to :data:`MAX_RESULT_BYTES` (:func:`fit_result`): a notebook of
100,000 cells, or one that floods its checks' messages, is recorded with what was cut said in a note.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

CHECK_STATUSES = ("passed", "failed", "error", "timeout", "skipped", "pending")
MANUAL = "manual"
"""The ``visibility`` of a manual part's entry: graded by a TA, not by a check."""
RESULT_FORMAT_VERSION = 1
MAX_RESULT_BYTES = 1_000_000
"""Largest JSON form of a result that is stored (results file, gradebook row) as it is; a larger one is cut
by :func:`fit_result`. The results of the course's examples take 10-40 KB."""
MAX_CELL_RECORDS = 2_000
"""Cell records a cut result keeps (the first ones; ``limits.max_cells`` is 2,000 by default)."""
MAX_NOTES = 100
"""Notes a cut result keeps."""
MAX_TEXT_CHARS = 20_000
"""Longest note, check output or cell error a cut result keeps (what a feedback page shows of one output)."""


@dataclass
class Artifact:
    """A file a check produced for the feedback page (a learning-curve PNG, say)."""

    name: str
    mime: str
    data_b64: str
    caption: str = ""


@dataclass
class CheckResult:
    """The outcome of one check."""

    name: str
    question: str
    score: float
    max_score: float
    status: str
    output: str
    visibility: str
    description: str = ""
    duration_s: float = 0.0
    seed: int | None = None
    details: dict[str, Any] = field(default_factory=dict)
    """Structured data for reports (thresholds, evaluation returns, ...)."""
    artifacts: list[Artifact] = field(default_factory=list)
    internal_error: str | None = None
    """A traceback from the check's own code: shown to instructors, never to students."""

    def __post_init__(self) -> None:
        if self.status not in CHECK_STATUSES:
            raise ValueError(f"bad check status {self.status!r}")

    @property
    def hidden(self) -> bool:
        return self.visibility == "hidden"

    @property
    def manual(self) -> bool:
        """True for a manual part (graded by a TA)."""
        return self.visibility == MANUAL


@dataclass
class CellRun:
    """What happened to one executed cell of the submission."""

    index: int
    status: str
    """``ok``, ``error``, ``timeout``, ``skipped`` or ``not-run``."""
    duration_s: float = 0.0
    error: str = ""


@dataclass
class SubmissionResult:
    """Everything recorded about one graded (or ungradable) submission."""

    assignment: str
    assignment_version: str
    student: str
    submission_path: str
    sha256: str
    status: str
    """``graded``, or ``failed`` when it could not be graded at all."""
    tests: list[CheckResult] = field(default_factory=list)
    error: str | None = None
    seeds: dict[str, Any] = field(default_factory=dict)
    environment: dict[str, Any] = field(default_factory=dict)
    sandbox: dict[str, Any] = field(default_factory=dict)
    cells: list[CellRun] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """Messages for the student about the whole submission (late penalty, edited locked cells...)."""
    duration_s: float = 0.0
    graded_at: str = ""
    executed_notebook: dict[str, Any] | None = None
    """The submission as executed, with outputs (kept out of the JSON file)."""
    raw_output: str = ""
    """What the process wrote to its file descriptors outside any cell capture."""
    parameters: dict[str, Any] | None = None
    """Per-student parameters this submission was graded against, and what it held (``grader.course.parameters``)."""
    infrastructure_failure: bool = False
    """The grader itself could not finish this submission (a lost worker, a failed Dask task): not a grade, not
    recorded in the gradebook, graded again by the next run. Never shown to the student as a note."""

    @property
    def score(self) -> float:
        return round(sum(t.score for t in self.tests), 6)

    @property
    def max_score(self) -> float:
        return round(sum(t.max_score for t in self.tests), 6)

    @property
    def pending_points(self) -> float:
        """Points of manual parts that still wait for a TA (their score here is 0)."""
        return round(sum(t.max_score for t in self.tests if t.status == "pending"), 6)

    def to_json(self) -> dict[str, Any]:
        """The result in its documented JSON form."""
        tests = []
        for t in self.tests:
            d = asdict(t)
            d["artifacts"] = [{"name": a.name, "mime": a.mime, "caption": a.caption} for a in t.artifacts]
            tests.append(d)
        return {
            "format_version": RESULT_FORMAT_VERSION,
            "assignment": self.assignment,
            "assignment_version": self.assignment_version,
            "student": self.student,
            "submission": {"path": self.submission_path, "sha256": self.sha256},
            "status": self.status,
            "error": self.error,
            "score": self.score,
            "max_score": self.max_score,
            "pending_points": self.pending_points,
            "tests": tests,
            "seeds": self.seeds,
            "environment": self.environment,
            "sandbox": self.sandbox,
            "cells": [asdict(c) for c in self.cells],
            "notes": self.notes,
            "duration_s": round(self.duration_s, 3),
            "graded_at": self.graded_at,
            **({"parameters": self.parameters} if self.parameters is not None else {}),
            **({"infrastructure_failure": True} if self.infrastructure_failure else {}),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SubmissionResult:
        """Rebuild a result from its JSON form (artifacts' data is not kept in JSON)."""
        check_fields = set(CheckResult.__dataclass_fields__)
        cell_fields = set(CellRun.__dataclass_fields__)
        tests = []
        for stored in data.get("tests", []):
            # Keys added by later versions are ignored: the contract only ever adds keys.
            t = {k: v for k, v in stored.items() if k in check_fields}
            t["artifacts"] = [Artifact(a["name"], a["mime"], a.get("data_b64", ""), a.get("caption", ""))
                              for a in t.get("artifacts", [])]
            tests.append(CheckResult(**t))
        return cls(
            assignment=data["assignment"], assignment_version=data.get("assignment_version", ""),
            student=data["student"], submission_path=data["submission"]["path"],
            sha256=data["submission"]["sha256"], status=data["status"], tests=tests,
            error=data.get("error"), seeds=data.get("seeds", {}), environment=data.get("environment", {}),
            sandbox=data.get("sandbox", {}),
            cells=[CellRun(**{k: v for k, v in c.items() if k in cell_fields}) for c in data.get("cells", [])],
            notes=list(data.get("notes", [])), duration_s=data.get("duration_s", 0.0),
            graded_at=data.get("graded_at", ""), parameters=data.get("parameters"),
            infrastructure_failure=bool(data.get("infrastructure_failure", False)),
        )

    def comparable(self) -> dict[str, Any]:
        """The JSON form without timings and dates: equal for two gradings of one file."""
        data = self.to_json()
        data.pop("duration_s")
        data.pop("graded_at")
        data.pop("sandbox", None)
        for t in data["tests"]:
            t.pop("duration_s")
        for c in data["cells"]:
            c.pop("duration_s")
        return data


def fit_result(result: SubmissionResult, limit: int = MAX_RESULT_BYTES) -> SubmissionResult:
    """``result`` itself when its JSON form fits in ``limit`` bytes, otherwise a copy cut to fit, with a note.

    What is cut, in this order, until it fits: the cell records past the first
    :data:`MAX_CELL_RECORDS`, the notes past :data:`MAX_NOTES`, every note, check
    output and cell error past :data:`MAX_TEXT_CHARS` characters, and last the
    ``details`` of the checks (the largest first). Scores, statuses and the tests'
    names are never cut. The note says what was cut and how large the result was.

    >>> r = SubmissionResult("a1", "1", "s", "s.ipynb", "0" * 64, "graded", notes=["x" * 50_000])
    >>> fit_result(r) is r
    True
    >>> cut = fit_result(r, limit=30_000)
    >>> len(cut.notes[0]) < 21_000, cut.notes[-1].startswith("This result was too large")
    (True, True)
    """
    size = _json_size(result)
    if size <= limit:
        return result
    cut: list[str] = []
    cells = result.cells
    if len(cells) > MAX_CELL_RECORDS:
        cut.append(f"kept the records of the first {MAX_CELL_RECORDS:,} of {len(cells):,} cells")
        cells = cells[:MAX_CELL_RECORDS]
    notes = result.notes
    if len(notes) > MAX_NOTES:
        cut.append(f"kept the first {MAX_NOTES:,} of {len(notes):,} notes")
        notes = notes[:MAX_NOTES]
    # New lists throughout: the result given is left as it is.
    fitted = dataclasses.replace(result, cells=list(cells), notes=list(notes), tests=list(result.tests))
    fitted_size = _json_size(fitted)
    if fitted_size > limit:
        long = sum(len(n) > MAX_TEXT_CHARS for n in notes) + sum(len(t.output) > MAX_TEXT_CHARS for t in result.tests)
        long += sum(len(c.error) > MAX_TEXT_CHARS for c in cells)
        if long:
            cut.append(f"cut {long:,} note{'s' if long > 1 else ''}, outputs or errors to their first "
                       f"{MAX_TEXT_CHARS:,} characters")
        fitted.notes = [_clip(n) for n in notes]
        fitted.cells = [dataclasses.replace(c, error=_clip(c.error)) if len(c.error) > MAX_TEXT_CHARS else c
                        for c in cells]
        fitted.tests = [dataclasses.replace(t, output=_clip(t.output)) if len(t.output) > MAX_TEXT_CHARS else t
                        for t in result.tests]
        fitted_size = _json_size(fitted)
    by_size = sorted(range(len(fitted.tests)), key=lambda i: -len(json.dumps(fitted.tests[i].details, default=str)))
    for i in by_size:
        if fitted_size <= limit:
            break
        test = fitted.tests[i]
        if test.details:
            fitted.tests[i] = dataclasses.replace(test, details={"cut": "too large to keep"})
            cut.append(f"left out the details of check {test.name}")
            fitted_size = _json_size(fitted)
    fitted.notes = [*fitted.notes, f"This result was too large to keep whole ({size / 2**20:.1f} MB; the grader "
                                   f"keeps {limit / 2**20:.1f} MB): {'; '.join(cut) or 'nothing could be cut'}."]
    return fitted


def _json_size(result: SubmissionResult) -> int:
    return len(json.dumps(result.to_json(), ensure_ascii=False, default=str).encode("utf-8", "surrogatepass"))


def _clip(text: str) -> str:
    if len(text) <= MAX_TEXT_CHARS:
        return text
    return text[:MAX_TEXT_CHARS] + f"\n[cut: {len(text) - MAX_TEXT_CHARS:,} more characters not kept]"


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON so that a reader never sees a half-written file (rename is atomic)."""
    write_bytes_atomic(path, (json.dumps(data, indent=2, sort_keys=False, ensure_ascii=False) + "\n").encode())


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write a file via a temporary sibling and ``os.replace``; on failure leave nothing behind."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
