"""Copying through per-student parameters: a submission that holds another student's numbers or answers.

With per-student parameters (:mod:`grader.course.parameters`) a copied notebook or a
copied number gives itself away. For every student of the class the grader
knows their parameters, so it knows

* the *data fingerprint* of the notebook released to them (a digest of its
  data cells, :func:`grader.course.per_student.data_fingerprint`), and
* the expected values of their stored answers (the assignment's
  ``answers(parameters)``, such as ``G0_value``).

A submission matches another student when its data cells are exactly the
ones released to that student (not its own), or when its stored answers are
not right for its own parameters but equal the answers for that student's.
One answer alone counts only if it is *distinctive*: the class's parameters
give almost every student a value of their own (at least
``DISTINCTIVE_SHARE`` distinct values per student). An integer answer such as
a number of steps is not: a usual mistake (rounding down) lands on some
classmate's right value by chance. An answer value shared by the parameters
of more than ``max_holders`` students proves nothing and is left out. Matches go
into the result (``parameters.matches``, for staff), a note for the student
(which does not name the other student) and the class report.

>>> _key(4.580000000000001) == _key(4.58), _key([1, 2.0]) == ("1", "2")
(True, True)
"""

from __future__ import annotations

import copy
from collections import defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from grader.core.errors import ConfigError, NotebookError
from grader.core.results import SubmissionResult
from grader.course.config import Assignment
from grader.course.notebook import read_notebook
from grader.course.parameters import ParameterSource
from grader.course.per_student import data_fingerprint, rendered_fingerprint

__all__ = ["ClassParameters", "ParameterMatch", "class_parameters"]

MAX_HOLDERS = 3
"""An answer value shared by more students' parameters than this is not evidence of copying."""
DISTINCTIVE_SHARE = 0.9
"""An answer whose distinct values number at least this share of the class is evidence on its own."""
ANSWERS_NOTE = ("Copy check: {answers} {verb} right for another student's parameters, not for yours. If you "
                "worked from someone else's notebook or numbers, redo {these} with your own numbers (the data cells "
                "of your own notebook) and submit again.")
DATA_NOTE = ("Copy check: the data cells of this notebook held another student's parameters, not yours (they were "
             "replaced by yours before it ran). Work in your own notebook: the course portal's assignment page, or "
             "the file the course sent you.")


@dataclass(frozen=True)
class ParameterMatch:
    """A submission that holds another student's parameters or answers."""

    student: str
    """Whose submission."""
    other: str
    """Whose parameters it holds."""
    evidence: tuple[str, ...]
    """``data cells`` and/or the names of the matching answers (``G0_value``)."""

    def as_dict(self) -> dict[str, Any]:
        return {"student": self.other, "evidence": list(self.evidence)}


def _key(value: Any) -> Any:
    """A hashable key equal for values equal to about 6 significant digits."""
    if isinstance(value, list):
        return tuple(_key(v) for v in value)
    if isinstance(value, dict):
        return tuple(sorted((k, _key(v)) for k, v in value.items()))
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return repr(value)
    return f"{float(value):.6g}"


def _close(a: Any, b: Any) -> bool:
    try:
        x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    except (TypeError, ValueError):
        return a == b
    return x.shape == y.shape and bool(np.allclose(x, y, rtol=1e-6, atol=1e-9))


class ClassParameters:
    """Every classmate's data fingerprint and expected answers, to match submissions against.

    Args:
        source: the assignment's :class:`~grader.course.parameters.ParameterSource`.
        template: the published template notebook (``None``: no data-cell matching).
        students: the class (more can be added with :meth:`add`).
        max_holders: see :data:`MAX_HOLDERS`.
    """

    def __init__(self, source: Any, template: Any, students: Iterable[str] = (), *,
                 max_holders: int = MAX_HOLDERS) -> None:
        self.source = source
        self.template = template
        self.max_holders = max_holders
        self.fingerprint: dict[str, str] = {}
        self.answers: dict[str, dict[str, Any]] = {}
        self._by_fingerprint: dict[str, list[str]] = defaultdict(list)
        self._by_answer: dict[tuple[str, Any], list[str]] = defaultdict(list)
        self.common = data_fingerprint(template, template) if template is not None else None
        for student in students:
            self.add(student)

    def add(self, student: str) -> None:
        """Know ``student``'s parameters (nothing happens if they are known already)."""
        if student in self.answers:
            return
        parameters = self.source.draw(student)
        if self.template is not None:
            fp = rendered_fingerprint(self.template, parameters)
            self.fingerprint[student] = fp
            self._by_fingerprint[fp].append(student)
        expected = self.source.expected_answers(parameters)
        self.answers[student] = expected
        for name, value in expected.items():
            self._by_answer[(name, _key(value))].append(student)

    def matches(self, student: str, record: Mapping[str, Any] | None) -> list[ParameterMatch]:
        """The classmates whose parameters the submission of ``student`` (its ``parameters`` record) holds."""
        if not record:
            return []
        self.add(student)
        evidence: dict[str, list[str]] = defaultdict(list)
        held = record.get("data_fingerprint")
        if held and held != self.fingerprint.get(student) and held != self.common:
            for other in self._by_fingerprint.get(held, []):
                if other != student:
                    evidence[other].append("data cells")
        claimed = record.get("data_cells_of")
        if record.get("data_cells") == "another student's" and isinstance(claimed, str) and claimed != student:
            if "data cells" not in evidence[claimed]:
                evidence[claimed].append("data cells")
        own = self.answers.get(student, {})
        answers: dict[str, list[str]] = defaultdict(list)
        for name, value in sorted((record.get("answers") or {}).items()):
            if name in own and _close(value, own[name]):
                continue
            holders = [s for s in self._by_answer.get((name, _key(value)), [])
                       if s != student and _close(value, self.answers[s].get(name))]
            if 0 < len(holders) <= self.max_holders:
                for other in holders:
                    answers[other].append(name)
        for other, names in answers.items():
            if "data cells" in evidence[other] or len(names) > 1 or self.distinctive(names[0]):
                evidence[other].extend(names)
        return [ParameterMatch(student, other, tuple(found)) for other, found in sorted(evidence.items()) if found]

    def distinctive(self, name: str) -> bool:
        """True when the class's parameters give almost every student their own value of answer ``name``."""
        values = sum(1 for key_name, _ in self._by_answer if key_name == name)
        return bool(self.answers) and values >= DISTINCTIVE_SHARE * len(self.answers)

    def annotate(self, result: SubmissionResult) -> SubmissionResult:
        """``result`` with its matches recorded (``parameters.matches``) and a note for the student if any."""
        found = self.matches(result.student, result.parameters)
        if result.parameters is None:
            return result
        out = copy.copy(result)
        out.parameters = {**result.parameters, "matches": [m.as_dict() for m in found]}
        answers = sorted({e for m in found for e in m.evidence if e != "data cells"})
        notes = list(result.notes)
        if answers:
            many = len(answers) > 1
            notes.append(ANSWERS_NOTE.format(answers=("your stored answers " if many else "your stored answer ")
                                             + ", ".join(f"`{a}`" for a in answers),
                                             verb="are" if many else "is", these="them" if many else "it"))
        if any("data cells" in m.evidence for m in found) and result.parameters.get("data_cells") == "edited":
            notes.append(DATA_NOTE)  # held as submitted ("another student's") already has its own note
        out.notes = notes
        return out


def class_parameters(assignment: Assignment, students: Iterable[str] = ()) -> ClassParameters | None:
    """The :class:`ClassParameters` of an assignment with per-student parameters, else ``None``.

    Raises:
        ConfigError: the assignment's parameters module is missing or broken.
    """
    if assignment.parameters is None:
        return None

    template = None
    if assignment.template_notebook.is_file():
        try:
            template = read_notebook(assignment.template_notebook)[0]
        except NotebookError as exc:
            raise ConfigError(f"the template {assignment.template_notebook} cannot be read: {exc.message}") from None
    return ClassParameters(ParameterSource(assignment), template, students)
