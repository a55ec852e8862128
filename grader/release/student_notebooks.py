"""Per-student notebooks: the template rendered with each student's own parameters.

``rlgrade release NAME --roster roster.csv --out DIR`` writes the common
public files of the bundle (:mod:`grader.release.bundle`) and, instead of the common
template, one notebook per student of the roster::

    DIR/notebooks/NAME_<student id>.ipynb

Each is the template with its parameterised cells rendered from that
student's parameters (:mod:`grader.course.parameters`), and says whose it is in its
metadata (``rlgrade.student``): the grader notices a notebook submitted by
someone else. The roster is the portal's format (student id, name, e-mail:
:func:`grader.portal.roster.read_roster`), so that ids are the ones the
portal and the gradebook use. :func:`student_notebook` renders one notebook,
for the portal's download.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import nbformat

from grader.core.errors import ConfigError, NotebookError, UsageError
from grader.course.config import Assignment
from grader.course.notebook import read_notebook
from grader.course.parameters import ParameterSource
from grader.course.per_student import render_parameters
from grader.course.roster import read_roster

__all__ = ["NOTEBOOKS_DIR", "add_student_notebooks", "notebook_name", "roster_ids", "student_notebook"]

NOTEBOOKS_DIR = "notebooks"
"""Folder of the bundle holding the per-student notebooks."""


def notebook_name(assignment: Assignment, student: str) -> str:
    """``NAME_<student>.ipynb``: the assignment's name first, so that ``rlgrade check`` recognises it."""
    return f"{assignment.name}_{student}.ipynb"


def roster_ids(roster: Path) -> list[str]:
    """The (sanitised) student ids of a roster CSV, in its order (see :func:`grader.portal.roster.read_roster`)."""

    return [sid for sid, _name, _email in read_roster(Path(roster))]


def _template(assignment: Assignment) -> Any:
    if not assignment.template_notebook.is_file():
        raise ConfigError(f"{assignment.template_notebook} is missing: generate the template from the solution "
                          "notebook first")
    try:
        return read_notebook(assignment.template_notebook)[0]
    except NotebookError as exc:
        raise ConfigError(f"{assignment.template_notebook}: {exc.message}") from None


def student_notebook(assignment: Assignment, student: str, *, source: Any = None, template: Any = None
                     ) -> nbformat.NotebookNode:
    """The notebook of one student: the template with their parameters, naming them in its metadata.

    Args:
        assignment: the assignment.
        student: the student id (as the grader will grade it).
        source: the assignment's :class:`~grader.course.parameters.ParameterSource` (loaded when ``None``).
        template: the template notebook (read when ``None``).
    """

    template = template if template is not None else _template(assignment)
    if assignment.parameters is None:
        nb = nbformat.from_dict(json.loads(json.dumps(template)))
        nb.metadata.setdefault("rlgrade", {})["student"] = student
        return nb
    source = source if source is not None else ParameterSource(assignment)
    return render_parameters(template, source.draw(student), student=student)


def add_student_notebooks(assignment: Assignment, stage: Path, students: Sequence[str], report: Any) -> None:
    """Replace the common template of a staged bundle by one notebook per student.

    Called by :func:`grader.release.bundle.release_assignment` before its leak check,
    so the per-student notebooks are searched like every other bundle file.

    Args:
        assignment: the assignment released.
        stage: the bundle being assembled.
        students: the student ids (:func:`roster_ids`).
        report: the release's :class:`~grader.release.bundle.ReleaseReport` (files and notes are added).
    """

    if not students:
        raise UsageError("the roster has no students")
    template = _template(assignment)
    source = ParameterSource(assignment) if assignment.parameters is not None else None
    common = assignment.template_notebook.name
    (stage / common).unlink(missing_ok=True)
    report.files[:] = [f for f in report.files if f != common]
    folder = stage / NOTEBOOKS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    for student in students:
        nb = student_notebook(assignment, student, source=source, template=template)
        path = folder / notebook_name(assignment, student)
        nbformat.write(nb, str(path))
        report.files.append(path.relative_to(stage).as_posix())
    readme = stage / "README.md"
    if readme.is_file():
        text = readme.read_text(encoding="utf-8").replace(common, notebook_name(assignment, "ID"))
        readme.write_text(text + _readme_section(assignment, len(students)), encoding="utf-8")
    if source is None:
        report.notes.append(f"{assignment.name} declares no [parameters]: the {len(students)} notebooks differ only "
                            "in the student they name.")
    report.notes.append(f"{len(students)} per-student notebooks in {NOTEBOOKS_DIR}/ (one per roster student, "
                        f"named {notebook_name(assignment, 'ID')}); give each student their own.")


def _readme_section(assignment: Assignment, count: int) -> str:
    return f"""
## Your own notebook

Every student has their own notebook, `{NOTEBOOKS_DIR}/{notebook_name(assignment, 'ID')}` (ID is your student id):
its numbers (the data of some questions) are yours, and your answers are graded against them. Copy your
notebook into this folder and work in it; do not edit the cells that say "do not edit". Working in
someone else's notebook, or copying their numbers, loses the points of the questions that use them.
({count} notebooks were released.)
"""
