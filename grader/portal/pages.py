"""The feedback pages of a portal submission: presentation only, from a graded result.

Each graded submission gets three pages, written once by the grading worker
(they hold the executed notebook, which the gradebook does not keep):

- ``public``: what a student sees before the grades of the assignment are
  released: the public checks in full (messages, plots), their score, and
  nothing about the hidden checks: not their names, scores or seeds, and not
  the process output outside cells, which could echo a hidden check's inputs;
- ``student``: after the release: every check's score, the hidden ones with
  their name and outcome only (as :func:`grader.outputs.feedback.render_feedback` does);
- ``staff``: everything, hidden checks' output and the checks' internal errors included.

The portal serves these documents as they are, with a navigation bar put on
top (:func:`with_bar`): they forbid scripts with their own
Content-Security-Policy, and the bar needs none.
"""

from __future__ import annotations

import dataclasses
import html
import json
from pathlib import Path
from typing import Any

from grader.core.results import SubmissionResult, write_bytes_atomic
from grader.course.config import Assignment
from grader.outputs.feedback import STUDENT_SEEDS, render_feedback

__all__ = ["VARIANTS", "public_result", "read_executed", "read_page", "render_pages", "visible_points", "with_bar",
           "write_pages"]

VARIANTS = ("public", "student", "staff")
HIDDEN_NOTE = ("Only the public checks are shown. The hidden checks have run too: their results appear here "
               "when the course staff release the grades of this assignment.")


def public_result(result: SubmissionResult) -> SubmissionResult:
    """The result as a student may see it before release: public checks only (see the module docstring)."""
    hidden = {t.name for t in result.tests if t.hidden}
    notes = list(result.notes)
    if hidden and result.status != "failed":
        notes.append(HIDDEN_NOTE)
    return dataclasses.replace(
        result, tests=[t for t in result.tests if not t.hidden],
        seeds={k: v for k, v in result.seeds.items() if k in STUDENT_SEEDS}, raw_output="", notes=notes)


def visible_points(result: SubmissionResult) -> tuple[float, float]:
    """``(score, max_score)`` over the public checks (manual parts are not checks)."""
    public = [t for t in result.tests if t.visibility == "visible"]
    return round(sum(t.score for t in public), 6), round(sum(t.max_score for t in public), 6)


def render_pages(result: SubmissionResult, assignment: Assignment) -> dict[str, str]:
    """The three pages of one result, by variant."""
    questions = [(q.id, q.title) for q in assignment.questions]
    return {
        "public": render_feedback(public_result(result), title=f"{assignment.title}: public checks",
                                  questions=questions),
        "student": render_feedback(result, title=assignment.title, questions=questions),
        "staff": render_feedback(result, title=assignment.title, questions=questions, show_hidden_details=True),
    }


def write_pages(result: SubmissionResult, assignment: Assignment, folder: Path) -> None:
    """Write ``folder/{public,student,staff}.html`` atomically (and, for assignments with manual parts, the
    executed notebook as ``notebook.json``: their pages are rendered when viewed, with the TAs' gradings)."""
    for variant, page in render_pages(result, assignment).items():
        write_bytes_atomic(Path(folder) / f"{variant}.html", page.encode("utf-8"))
    if assignment.manual and result.executed_notebook is not None:
        write_bytes_atomic(Path(folder) / "notebook.json", json.dumps(result.executed_notebook).encode("utf-8"))


def read_executed(folder: Path) -> dict[str, Any] | None:
    """The executed notebook :func:`write_pages` kept, or ``None``."""
    try:
        data = json.loads((Path(folder) / "notebook.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def read_page(folder: Path, variant: str) -> str | None:
    """A page written by :func:`write_pages`, or ``None`` if it is not there."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown feedback variant {variant!r}")
    try:
        return (Path(folder) / f"{variant}.html").read_text(encoding="utf-8")
    except OSError:
        return None


_BAR_STYLE = ("font: 14px/1.4 system-ui, sans-serif; background: #24292f; color: #fff; margin: -2rem -1rem 1.5rem; "
              "padding: .6rem 1rem; display: flex; flex-wrap: wrap; gap: .4rem 1.25rem; align-items: center")
_LINK_STYLE = "color: #fff; font-weight: 600; text-decoration: none"


def with_bar(page: str, links: list[tuple[str, str]], message: str = "") -> str:
    """Put a navigation bar (links, then a short message) at the top of a feedback page.

    Args:
        page: an HTML document from :func:`render_pages`.
        links: ``(href, text)`` pairs; both are escaped.
        message: plain text shown after the links.
    """
    items = "".join(f'<a style="{_LINK_STYLE}" href="{html.escape(href)}">{html.escape(text)}</a>'
                    for href, text in links)
    if message:
        items += f'<span style="color: #d0d7de">{html.escape(message)}</span>'
    bar = f'<nav style="{_BAR_STYLE}" aria-label="portal">{items}</nav>\n'
    marker = "<body>\n"
    return page.replace(marker, marker + bar, 1) if marker in page else bar + page
