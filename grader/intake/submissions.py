"""Submissions: one file to grade and whose it is, from files and folders named on the command line."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from grader.core.errors import UsageError
from grader.course.notebook import file_sha256, sanitize_student_id, unique_ids


@dataclass(frozen=True)
class Submission:
    """One file to grade and who it belongs to."""

    path: Path
    student: str
    submitted_at: str | None = None
    sha256: str = ""
    meta: dict[str, Any] = field(default_factory=dict, compare=False)


def collect_submissions(paths: list[Path], student: str | None = None) -> list[Submission]:
    """Expand files and folders into submissions with unique student ids."""
    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(f for f in p.rglob("*.ipynb") if ".ipynb_checkpoints" not in f.parts and f.is_file())
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise UsageError(f"no such file or folder: {p}")
    if not files:
        raise UsageError("no notebooks to grade in " + ", ".join(str(p) for p in paths))
    if student is not None:
        if len(files) != 1:
            raise UsageError("--student applies to a single notebook, but several were given")

        return [Submission(files[0], sanitize_student_id(student), sha256=file_sha256(files[0]))]
    ids = unique_ids(files)
    return [Submission(f, ids[f], sha256=file_sha256(f)) for f in files]
