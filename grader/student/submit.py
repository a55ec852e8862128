"""``rlgrade submit``: run a notebook top to bottom in a fresh kernel, then zip it for upload.

The grader runs every submission from a clean start, so a notebook that only
works in the student's long-lived kernel (cells run out of order, a variable
defined in a deleted cell) would lose points. :func:`submit_notebook` runs it
the same way first, in a new Jupyter kernel of the Python running rlgrade.
Cells tagged ``skip-grading`` are skipped, as the grader skips them.

Unfinished work can be submitted: a cell that raises (a question still raising
``NotImplementedError``) or runs past its time limit is a *warning*, listed with
the questions it belongs to (they will lose points), and the zip is written;
``strict=True`` refuses instead. What cannot be graded at all is refused: a
file that is not a notebook, a notebook of another assignment, a kernel that
dies.

The zip holds the notebook exactly as saved (its bytes are what is graded)
and ``manifest.json``: the assignment, the notebook's SHA-256, the versions
of Python, numpy, gymnasium, torch and rlgrade, the time, the student's id if
given, and the cells that failed.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime as dt
import hashlib
import json
import os
import re
import sys
import tempfile
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import nbformat
from jupyter_client.kernelspec import KernelSpec, KernelSpecManager
from jupyter_client.manager import AsyncKernelManager
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError, CellTimeoutError, DeadKernelError
from traitlets import default

from grader.core.errors import GraderError, NotebookError
from grader.course.config import Course
from grader.course.notebook import SKIP_TAG, cell_questions, code_cells, read_notebook, sanitize_student_id
from grader.course.parameters import notebook_parameters
from grader.course.per_student import render_parameters
from grader.engine.grading import environment_info
from grader.engine.lock_cells import restore_locked_cells
from grader.intake.submission_zip import MANIFEST_FORMAT, MANIFEST_NAME, read_submission_zip
from grader.student.check import infer_assignment

__all__ = ["MANIFEST_NAME", "CellFailure", "Submission", "SubmissionRefused", "read_submission_zip", "submit_notebook"]

KERNEL_NAME = "python3"
_SHOWN_TRACEBACK_LINES = 12


class SubmissionRefused(GraderError):
    """The notebook does not run from top to bottom; the message names the cell and the error."""

    exit_code = 8

    def __init__(self, message: str, *, cell_index: int | None = None, label: str | None = None) -> None:
        super().__init__(message)
        self.cell_index = cell_index
        """0-based index of the failing cell in the notebook (``None`` when no cell is to blame)."""
        self.label = label
        """The failing cell's ``[n]`` among code cells, as Jupyter numbers them."""


class _OwnPythonKernelSpecs(KernelSpecManager):
    """Resolve ``python3`` to this very interpreter, never to a kernelspec found on disk.

    A user-level ``python3`` kernelspec can point at another Python (without
    rlgrade, or with other versions of numpy); the check must run with the one
    the grader's versions are recorded from.
    """

    def get_kernel_spec(self, kernel_name: str) -> KernelSpec:
        if kernel_name != KERNEL_NAME:
            return super().get_kernel_spec(kernel_name)
        return KernelSpec(argv=[sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
                          display_name=f"Python {sys.version.split()[0]} (rlgrade)", language="python",
                          resource_dir="")


class _OwnPythonKernelManager(AsyncKernelManager):
    """This interpreter's kernel, over local IPC sockets where the system has them.

    IPC keeps the kernel off the network (and silences the kernel's warning that
    it is "running over TCP without encryption"); Windows has no IPC transport.
    """

    @default("kernel_spec_manager")
    def _own_kernel_specs(self) -> KernelSpecManager:
        return _OwnPythonKernelSpecs()

    @default("transport")
    def _local_transport(self) -> str:
        return "ipc" if os.name == "posix" else "tcp"

    @default("ip")
    def _socket_prefix(self) -> str:
        if os.name != "posix":
            return "127.0.0.1"
        # IPC sockets are files: put them in a private temporary folder, not in the notebook's folder.
        return os.path.join(tempfile.mkdtemp(prefix="rlgrade-kernel-"), "kernel")


@dataclass(frozen=True)
class CellFailure:
    """A code cell that raised or ran out of time while the notebook was run for submission."""

    index: int
    """0-based index among all the notebook's cells."""
    label: str
    """Its ``[n]`` among code cells, as Jupyter numbers them."""
    error: str
    """``NotImplementedError: ...``, or what the timeout was."""
    question: str | None = None
    """The id of the question it belongs to, if any."""

    def describe(self, titles: dict[str, str] | None = None) -> str:
        where = f"Code cell [{self.label}] (cell {self.index + 1} of the notebook)"
        if self.question:
            where += f", in question {(titles or {}).get(self.question, self.question)}"
        return f"{where}: {self.error}"


@dataclass(frozen=True)
class _Run:
    executed: int
    skipped: int
    failures: tuple[CellFailure, ...] = ()


def run_notebook(nb: nbformat.NotebookNode, cwd: Path, *, cell_timeout_s: float,
                 env: dict[str, str] | None = None, strict: bool = True) -> tuple[nbformat.NotebookNode, _Run]:
    """Execute ``nb`` in a fresh ``python3`` kernel of this interpreter.

    Args:
        nb: The notebook (not modified).
        cwd: The kernel's working directory (the notebook's folder).
        cell_timeout_s: Seconds one cell may run.
        env: Environment of the kernel (default: this process's).
        strict: Refuse (raise) at the first cell that raises or times out; otherwise record it
            as a :class:`CellFailure` and run on, as the grader does.

    Returns:
        The executed copy and what ran: cells executed, skipped, and the failures.

    Raises:
        SubmissionRefused: the kernel died, or (``strict``) a cell failed.
    """
    work = copy.deepcopy(nb)
    cells = code_cells(work)
    skipped = 0
    for cell in cells:
        if cell.skip:
            # nbclient skips by tag; rlgrade's {"rlgrade": {"skip": true}} metadata becomes the tag.
            tags = work.cells[cell.index].metadata.setdefault("tags", [])
            if SKIP_TAG not in tags:
                tags.append(SKIP_TAG)
            skipped += 1
    labels = {c.index: c.label for c in cells}
    current: dict[str, int] = {}
    started: dict[int, float] = {}
    failures: list[CellFailure] = []

    def on_start(cell: Any, cell_index: int) -> None:
        current["index"] = cell_index
        started[cell_index] = time.monotonic()

    def on_executed(cell: Any, cell_index: int, execute_reply: dict[str, Any]) -> None:
        content = (execute_reply or {}).get("content", {})
        if content.get("status") != "error":
            return
        ename, evalue = str(content.get("ename", "Error")), str(content.get("evalue", ""))
        took = time.monotonic() - started.get(cell_index, time.monotonic())
        if ename == "KeyboardInterrupt" and took >= cell_timeout_s * 0.99:
            error = (f"did not finish within {cell_timeout_s:g} s and was stopped (the grader stops it too; tag it "
                     f"`{SKIP_TAG}` if it is a long training run the grader does not need)")
        else:
            error = f"raised {ename}{': ' + evalue if evalue else ''}"
        failures.append(CellFailure(cell_index, labels.get(cell_index, "?"), error))

    client = NotebookClient(work, timeout=cell_timeout_s, kernel_name=KERNEL_NAME,
                            kernel_manager_class=_OwnPythonKernelManager, skip_cells_with_tag=SKIP_TAG,
                            resources={"metadata": {"path": str(cwd)}}, on_cell_start=on_start,
                            on_cell_executed=on_executed, allow_errors=not strict, interrupt_on_timeout=not strict,
                            record_timing=False)
    try:
        client.execute(env=dict(env if env is not None else os.environ))
    except CellTimeoutError:
        index = current.get("index")
        raise SubmissionRefused(
            f"{_where(index, labels)} did not finish within {cell_timeout_s:g} s. Make it faster, or tag it "
            f"`{SKIP_TAG}` if it is a long training run the grader does not need.",
            cell_index=index, label=labels.get(index) if index is not None else None) from None
    except CellExecutionError as exc:
        index = current.get("index")
        lines = [x for x in _strip_ansi(str(exc.traceback or "")).splitlines() if x.strip()]
        shown = "\n".join(lines[-_SHOWN_TRACEBACK_LINES:])
        raise SubmissionRefused(
            f"{_where(index, labels)} raised {exc.ename}: {exc.evalue}\n{shown}\nThe grader runs the notebook "
            "from top to bottom in a fresh kernel, as this check did: fix the cell (Kernel > Restart Kernel and "
            "Run All Cells shows the same error) and submit again (or submit without --strict: the other "
            "questions are graded as usual).",
            cell_index=index, label=labels.get(index) if index is not None else None) from None
    except DeadKernelError as exc:
        index = current.get("index")
        raise SubmissionRefused(f"The Python process died while {_where(index, labels).lower()} ran ({exc}); "
                                "it may use too much memory or call os._exit(). Nothing was written: the grader "
                                "could not run the cells after it either.", cell_index=index) from None
    return work, _Run(len(cells) - skipped, skipped, tuple(failures))


def _where(index: int | None, labels: dict[int, str]) -> str:
    if index is None:
        return "Starting the notebook"
    if index in labels:
        return f"Code cell [{labels[index]}] (cell {index + 1} of the notebook)"
    return f"Cell {index + 1}"


def _strip_ansi(text: str) -> str:
    return re.sub(r"\x1b\[[0-9;]*[A-Za-z]", "", text)


def _environment() -> dict[str, str]:
    return environment_info()


@dataclass(frozen=True)
class Submission:
    """What :func:`submit_notebook` wrote."""

    path: Path
    """The zip to upload."""
    failures: tuple[CellFailure, ...]
    """Cells that raised or timed out (their questions will lose points)."""
    warnings: tuple[str, ...]
    """Everything else worth knowing: locked cells that will be restored, a repaired file."""
    questions: tuple[str, ...]
    """Titles of the questions with a failed cell, in the assignment's order."""
    titles: dict[str, str] = dataclasses.field(default_factory=dict)
    """Every question's title by id, to name them in messages."""

    @property
    def clean(self) -> bool:
        return not self.failures and not self.warnings


def submit_notebook(path: Path, course: Course, out_dir: Path, assignment: str | None = None, *,
                    student_id: str | None = None, cell_timeout_s: float | None = None,
                    strict: bool = False) -> Submission:
    """Run the notebook from top to bottom in a fresh kernel and write the zip to upload.

    Args:
        path: The student's notebook, as saved.
        course: The course (the released bundle, for a student).
        out_dir: Folder for the zip (created if missing), or the zip's own path when it ends in ``.zip``.
        assignment: The assignment's name (default: from the notebook's
            metadata or file name).
        student_id: Written to the manifest (and the zip's name) if given.
        cell_timeout_s: Seconds one cell may run (default: the assignment's
            ``cell_timeout_s``).
        strict: Refuse a notebook with a cell that raises or times out, instead
            of writing it with warnings.

    Returns:
        The zip (``out_dir/NAME[-STUDENT]-submission.zip``) and the warnings.

    Raises:
        SubmissionRefused: If the kernel dies (or, with ``strict``, a cell
            fails); the message names the cell and the error. No zip is written.
        NotebookError: If the file is not a notebook.
        UsageError: If the assignment cannot be determined or does not exist.
    """
    path = Path(path)
    data = _read_bytes(path)
    nb, read_notes = read_notebook(path)
    spec = course.load(assignment or infer_assignment(path, course))
    _refuse_other_assignment(nb, spec.name, course)
    warnings = list(read_notes)
    if spec.template_notebook.is_file():
        # Warn now about what the grader will do anyway: edits to locked cells are undone.
        template, _ = read_notebook(spec.template_notebook)
        mine = notebook_parameters(nb) if spec.parameters is not None else None
        if mine is not None:  # a per-student notebook: its data cells hold its own parameters, not edits
            template = render_parameters(template, mine)
        warnings += restore_locked_cells(nb, template)[1]
    timeout = cell_timeout_s if cell_timeout_s is not None else spec.limits.cell_timeout_s
    # check() calls in the notebook do nothing here, as in the grader's sandbox: running the notebook is the test.
    _, run = run_notebook(nb, path.resolve().parent, cell_timeout_s=timeout,
                          env={**os.environ, "RLGRADE_SANDBOX": "1"}, strict=strict)
    questions = cell_questions(nb, spec.questions)
    failures = tuple(dataclasses.replace(f, question=questions.get(f.index)) for f in run.failures)
    titles = {q.id: q.title for q in spec.questions}
    hit = {f.question for f in failures if f.question}
    student = sanitize_student_id(student_id) if student_id else None
    manifest = {
        "format": MANIFEST_FORMAT,
        "assignment": spec.name,
        "assignment_version": spec.version,
        "notebook": path.name,
        "sha256": hashlib.sha256(data).hexdigest(),
        "student_id": student,
        "created_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "versions": _environment(),
        "cells": {"executed": run.executed, "skipped": run.skipped},
        "failed_cells": [{"cell": f.label, "index": f.index, "error": f.error, "question": f.question}
                         for f in failures],
        "warnings": warnings,
    }
    out_dir = Path(out_dir)
    if out_dir.suffix.lower() == ".zip" and not out_dir.is_dir():
        target = out_dir  # `--out FILE.zip`: that file (issue 24: it used to become a folder of that name)
        target.parent.mkdir(parents=True, exist_ok=True)
    else:
        out_dir.mkdir(parents=True, exist_ok=True)
        target = out_dir / f"{spec.name}{'-' + student if student else ''}-submission.zip"
    tmp = target.with_name(f".{target.name}.tmp")
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(path.name, data)
            zf.writestr(MANIFEST_NAME, json.dumps(manifest, indent=2, ensure_ascii=False) + "\n")
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return Submission(target, failures, tuple(warnings),
                      tuple(titles[q.id] for q in spec.questions if q.id in hit), titles)


def _refuse_other_assignment(nb: nbformat.NotebookNode, name: str, course: Course) -> None:
    """A notebook whose metadata names another assignment of the course cannot be graded as this one."""
    meta = (nb.metadata or {}).get("rlgrade", {})
    other = meta.get("assignment") if isinstance(meta, dict) else None
    if isinstance(other, str) and other != name and other in course.assignment_names():
        raise SubmissionRefused(f"This notebook belongs to {other}, not {name}: submit it as {other} (or pass "
                                f"--assignment {other}).")


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise NotebookError(f"`{path}` does not exist. Check the file name and path.") from None
    except OSError as exc:
        raise NotebookError(f"Could not read `{path}`: {exc.strerror or exc}.") from None
