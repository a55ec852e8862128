"""Per-student parameters: every student gets their own numbers, and is graded against them.

An assignment declares them in ``assignment.toml``::

    [parameters]
    module = "parameters.py"          # private: reference_solutions/NAME/parameters.py

    [parameters.ranges]               # and/or ranges, drawn before the module is called
    gamma_q3 = { low = 0.9, high = 0.995, decimals = 3 }
    n_arms = { choices = [2, 3, 4] }

The module defines ``make_variant(rng) -> dict``, which draws one student's
parameters from a ``numpy.random.Generator`` (rejecting draws that would
make a question ill-posed is its job), and optionally
``answers(parameters) -> dict``: the expected values of the notebook
variables that store answers (``{"G0_value": 4.58}``), used to notice a
submission holding another student's answers. Both run in the grader only.

The generator is seeded with :func:`grader.core.seeding.parameters_seed` from the
assignment's seed and the student id, so a student's parameters are the same
on every machine and at every regrade, and a student cannot choose them: the
grader always draws them from the id it grades, never from the notebook.

Checks see them as ``ctx.variant`` (a read-only mapping of plain data).
Hidden checks compute expected values from them through the reference; public
checks read stored values from them (an example's input and its output, as the
question shows it), so that no public file computes an answer.

The student's notebook shows them: :mod:`grader.course.per_student`
renders the template's parameterised cells (:func:`prepare_submission` uses
it to restore a student's data cells before their notebook runs).
"""

from __future__ import annotations

import copy
import functools
import math
import traceback
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from grader.core.errors import ConfigError, NotebookError, SandboxError
from grader.core.outcomes import CheckFailed, CheckTimeout
from grader.core.seeding import parameters_seed
from grader.course.config import Assignment, ParameterRange
from grader.course.loading import load_module
from grader.course.notebook import read_notebook, sanitize_student_id
from grader.course.per_student import (
    data_fingerprint,
    parameterised_cells,
    parameters_id,
    render_parameters,
    rendered_fingerprint,
)

__all__ = ["ParameterSource", "Parameters", "PreparedSubmission", "default_parameters", "normalise",
           "notebook_parameters", "prepare_submission", "read_answers", "released_to"]

MAX_ANSWER_ITEMS = 10_000
"""A stored answer with more numbers than this is not recorded (it is not a copied number)."""


class Parameters(Mapping[str, Any]):
    """One student's parameters: a read-only mapping of plain data, what checks see as ``ctx.variant``.

    >>> p = Parameters({"gamma": 0.9}, student="alice")
    >>> p["gamma"], len(p), p.id == Parameters({"gamma": 0.9}).id
    (0.9, 1, True)
    """

    def __init__(self, values: Mapping[str, Any] | None = None, *, student: str | None = None,
                 seed: int | None = None) -> None:
        self._values = dict(values or {})
        self.student = student
        """Whose parameters these are (``None``: the common template's, or unknown)."""
        self.seed = seed
        """The seed they were drawn from (``None`` when read from a notebook)."""

    @property
    def id(self) -> str:
        """Digest of the values (:func:`grader.course.per_student.parameters_id`)."""
        return parameters_id(self._values)

    def __getitem__(self, key: str) -> Any:
        try:
            return self._values[key]
        except KeyError:
            known = ", ".join(sorted(self._values)) or "none: the assignment declares no [parameters]"
            raise KeyError(f"no per-student parameter {key!r} (the parameters are: {known})") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __repr__(self) -> str:
        return f"Parameters({self._values!r}, student={self.student!r})"

    def as_dict(self) -> dict[str, Any]:
        """A copy of the values (plain data)."""

        return copy.deepcopy(self._values)


class UnknownParameters(Parameters):
    """Stands for parameters that could not be found (a notebook without them, checked on a laptop).

    A check that reads one fails with a message saying how to run it instead.
    """

    def __init__(self, reason: str) -> None:
        super().__init__({})
        self.reason = reason

    def __contains__(self, key: object) -> bool:
        return False

    def __getitem__(self, key: str) -> Any:
        raise CheckFailed(f"This check needs your own per-student parameters ({key!r}), and {self.reason}. "
                          "Run it on the notebook the course gave you (with its file name): "
                          "`rlgrade check YOUR_NOTEBOOK.ipynb`.")


def normalise(value: Any, where: str = "parameter") -> Any:
    """``value`` as JSON-ready plain data: numpy numbers and arrays become Python numbers and lists.

    Raises:
        ConfigError: for anything else (objects, sets, NaN or infinite numbers).

    >>> normalise({"p": np.array([0.5, 0.5]), "n": np.int64(3), "t": (1, 2)})
    {'p': [0.5, 0.5], 'n': 3, 't': [1, 2]}
    """
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        number = float(value)
        if not math.isfinite(number):
            raise ConfigError(f"{where} is {number!r}; parameters must be finite numbers")
        return number
    if isinstance(value, str):
        return value
    if isinstance(value, np.ndarray):
        return normalise(value.tolist(), where)
    if isinstance(value, (list, tuple)):
        return [normalise(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise ConfigError(f"{where} has the key {key!r}; keys must be strings")
            out[key] = normalise(item, f"{where}[{key!r}]")
        return out
    raise ConfigError(f"{where} is a {type(value).__name__}; parameters must be plain data "
                      "(numbers, strings, lists and dicts of them)")


def _draw_range(spec: ParameterRange, rng: np.random.Generator) -> Any:
    if spec.choices:
        return spec.choices[int(rng.integers(0, len(spec.choices)))]
    if spec.integer:
        return int(rng.integers(int(spec.low), int(spec.high) + 1))
    value = float(rng.uniform(spec.low, spec.high))
    return round(value, spec.decimals) if spec.decimals is not None else value


class ParameterSource:
    """Draws the per-student parameters of one assignment (grader side: it may use private files).

    Args:
        assignment: an assignment with a ``[parameters]`` table.

    Raises:
        ConfigError: the table names a module that is missing, that does not
            define ``make_variant``, or that fails to import.
    """

    def __init__(self, assignment: Assignment) -> None:
        spec = assignment.parameters
        if spec is None:
            raise ConfigError(f"{assignment.name} declares no [parameters] in its assignment.toml")
        self.assignment = assignment
        self.spec = spec
        self.module: ModuleType | None = None
        self._make = self._answers = None
        if spec.private and spec.module_name is None:
            raise ConfigError(f"{assignment.name}: the per-student parameters are drawn by the course's private "
                              "module, which is not here (a student's bundle reads each student's parameters from "
                              "their own notebook)")
        if spec.module_name is not None:
            if spec.module is None:
                raise ConfigError(f"{assignment.name}: the per-student parameters module "
                                  f"{assignment.private_dir / spec.module_name} is missing (named in [parameters])")
            self.module = load_module(spec.module, f"rlgrade_course.{assignment.name}.parameters")
            self._make = getattr(self.module, "make_variant", None)
            if not callable(self._make):
                raise ConfigError(f"{spec.module} must define make_variant(rng) -> dict")
            answers = getattr(self.module, "answers", None)
            self._answers = answers if callable(answers) else None

    @classmethod
    def of(cls, assignment: Assignment) -> ParameterSource | None:
        """The source of ``assignment``'s parameters, or ``None`` when it declares none."""
        return cls(assignment) if assignment.parameters is not None else None

    def draw(self, student: str) -> Parameters:
        """The parameters of ``student`` (the same for the same id, on any machine).

        Raises:
            ConfigError: ``make_variant`` raised, returned something other than a
                dict of plain data, or a name it returned is also a range's.
        """
        seed = parameters_seed(self.assignment.seed, self.assignment.name, student)
        rng = np.random.default_rng(seed)
        values: dict[str, Any] = {r.name: _draw_range(r, rng) for r in self.spec.ranges}
        if self._make is not None:
            where = f"make_variant in {self.spec.module} (student {student!r})"
            try:
                made = self._make(rng)
            except Exception as exc:
                last = traceback.format_exception(exc)[-1].strip()
                raise ConfigError(f"{where} raised {last}") from exc
            if not isinstance(made, Mapping):
                raise ConfigError(f"{where} must return a dict, got {type(made).__name__}")
            clash = sorted(set(made) & set(values))
            if clash:
                raise ConfigError(f"{where} returned {', '.join(clash)}, which [parameters.ranges] also draws")
            values.update(normalise(dict(made), where))
        return Parameters(values, student=student, seed=seed)

    @functools.cached_property
    def answer_names(self) -> tuple[str, ...]:
        """Names of the notebook variables whose values :meth:`expected_answers` gives (empty without ``answers``)."""
        if self._answers is None:
            return ()
        return tuple(self.expected_answers(self.draw("")))

    def expected_answers(self, parameters: Parameters) -> dict[str, Any]:
        """What the module's ``answers(parameters)`` says the stored answers should be (plain data)."""
        if self._answers is None:
            return {}
        where = f"answers in {self.spec.module}"
        try:
            got = self._answers(parameters)
        except Exception as exc:
            raise ConfigError(f"{where} raised {traceback.format_exception(exc)[-1].strip()}") from exc
        if not isinstance(got, Mapping):
            raise ConfigError(f"{where} must return a dict, got {type(got).__name__}")
        return normalise(dict(got), where)


def notebook_parameters(nb: Any) -> Parameters | None:
    """The parameters a notebook was rendered with (its ``metadata.rlgrade.parameters``), if any."""
    meta = (nb.get("metadata") or {}).get("rlgrade")
    if not isinstance(meta, Mapping):
        return None
    values = meta.get("parameters")
    if not isinstance(values, Mapping):
        return None
    student = meta.get("student")
    try:
        return Parameters(normalise(dict(values), "the notebook's parameters"),
                          student=student if isinstance(student, str) else None)
    except ConfigError:
        return None


def released_to(nb: Any) -> str | None:
    """The student a notebook says it was released to (``metadata.rlgrade.student``), made safe, or ``None``."""
    meta = (nb.get("metadata") or {}).get("rlgrade")
    student = meta.get("student") if isinstance(meta, Mapping) else None
    if not isinstance(student, str) or not student.strip():
        return None
    return sanitize_student_id(student)[:64]


def default_parameters(assignment: Assignment) -> Parameters:
    """The parameters the common template shows (empty when the assignment declares none or has no template)."""

    if assignment.parameters is None or not assignment.template_notebook.is_file():
        return Parameters({})
    try:
        nb, _ = read_notebook(assignment.template_notebook)
    except NotebookError:
        return Parameters({})
    return notebook_parameters(nb) or Parameters({})


# --------------------------------------------------------------------- one submission


@dataclass
class PreparedSubmission:
    """What grading one submission needs to know about its parameters."""

    parameters: Parameters
    """The student's own parameters: what every check grades against."""
    restore_from: Any
    """The notebook its locked cells are restored from (the template rendered for this student)."""
    submission: Any = None
    """The submission to run, if it had to change (data cells of the common template replaced); else ``None``."""
    notes: list[str] = field(default_factory=list)
    """Messages for the student."""
    record: dict[str, Any] = field(default_factory=dict)
    """Goes into the result as ``parameters``: id, seed, values, what the data cells held."""


_ANOTHER = ("This notebook was released to another student: its data cells hold that student's parameters, "
            "not yours. They were run as they are, and your answers were compared with the answers for your own "
            "parameters, so answers computed from those cells are wrong for you. Download your own notebook "
            "(the course portal's assignment page, or the file the course sent you), move your work into it "
            "and submit again.")
_COMMON = ("This notebook holds the common template's numbers, not your own parameters: its data cells were "
           "replaced by yours before it ran, and answers are compared with the answers for your numbers (an "
           "answer typed in as a number was computed for other numbers). Download your own notebook from the "
           "course portal's assignment page to see your numbers.")


def prepare_submission(source: ParameterSource, nb: Any, template: Any, student: str) -> PreparedSubmission:
    """Decide what a submission's data cells are and what its locked cells are restored from.

    Its data cells (the template's parameterised code cells) hold either the
    student's own parameters, or exactly those of the student the notebook
    says it was released to (another student's notebook, submitted as it is:
    run as it is, so its answers are graded for what they are), or anything
    else (edited, the common template's): then they are restored from the
    student's own parameters like any locked cell. Whatever they hold, the
    checks grade against the student's own parameters: a notebook cannot
    choose its parameters, only lose points by holding someone else's.
    """
    own = source.draw(student)
    submitted = data_fingerprint(nb, template)
    claim = released_to(nb)
    record: dict[str, Any] = {"id": own.id, "seed": own.seed, "values": own.as_dict(), "released_to": claim,
                              "data_fingerprint": submitted}
    notes: list[str] = []
    submission = None
    restore_from = render_parameters(template, own, student=student)
    other = source.draw(claim) if claim is not None and claim != student else None
    if submitted == rendered_fingerprint(template, own):
        record["data_cells"] = "own"
    elif other is not None and submitted == rendered_fingerprint(template, other):
        record["data_cells"] = "another student's"
        record["data_cells_of"] = claim
        # Restoring from that student's rendering leaves these cells as submitted.
        restore_from = render_parameters(template, other, student=claim)
        notes.append(_ANOTHER)
    elif submitted == data_fingerprint(template, template):
        record["data_cells"] = "common template's"
        notes.append(_COMMON)
        # Not an edit of the student's: replaced here, so that no "you edited a locked cell" note follows.
        submission = _with_cells_of(nb, restore_from, template)
    else:
        record["data_cells"] = "edited"
    if other is not None and record["data_cells"] != "another student's":
        notes.append("This notebook says it was released to another student (its metadata names someone else). "
                     "It was graded against your own parameters; download your own notebook and work in it.")
    return PreparedSubmission(own, restore_from, submission, notes, record)


def _with_cells_of(nb: Any, rendered: Any, template: Any) -> Any:
    """``nb`` with its data cells' sources taken from ``rendered`` (cells matched by id)."""

    sources = {c.get("id"): c.get("source") for _, c, _ in parameterised_cells(rendered)
               if c.get("cell_type") == "code"}
    data_ids = {c.get("id") for _, c, _ in parameterised_cells(template) if c.get("cell_type") == "code"}
    out = copy.deepcopy(nb)
    for cell in out.get("cells", []):
        if cell.get("id") in data_ids and cell.get("id") in sources:
            cell["source"] = sources[cell.get("id")]
    return out


def read_answers(student: Any, names: tuple[str, ...]) -> dict[str, Any]:
    """The values the executed notebook holds for the answer variables ``names`` (plain data; missing ones left out).

    Args:
        student: a :class:`~grader.checks.StudentProxy` over the executed notebook.
        names: the variables to read (:attr:`ParameterSource.answer_names`).
    """
    out: dict[str, Any] = {}
    for name in names:
        try:
            value = student.get(name)
        except (CheckFailed, CheckTimeout, SandboxError):
            continue
        try:
            value = normalise(value, name)
        except ConfigError:
            continue  # an object, a NaN: nobody else's answer either
        if _size(value) <= MAX_ANSWER_ITEMS:
            out[name] = value
    return out


def _size(value: Any) -> int:
    if isinstance(value, list):
        return sum(_size(v) for v in value)
    if isinstance(value, dict):
        return sum(_size(v) for v in value.values())
    return 1


class GraderParameters:
    """The per-student side of grading one assignment: what a submission is graded against.

    Args:
        assignment: the assignment.
        template: the published template (the source of locked cells), or ``None``.
        trusted: the grader's own grading: parameters are drawn from the student
            id with the private module. ``False`` (a student's ``rlgrade check``
            on their laptop, public checks only): they are read from the
            notebook, which is the student's own business there.
    """

    def __init__(self, assignment: Assignment, template: Any, *, trusted: bool) -> None:
        self.assignment = assignment
        self.template = template
        self.source = ParameterSource.of(assignment) if trusted else None

    @property
    def active(self) -> bool:
        return self.assignment.parameters is not None

    def prepare(self, nb: Any, student: str) -> PreparedSubmission:
        """The parameters to grade ``nb`` against and the notebook to restore its locked cells from."""
        if not self.active:
            return PreparedSubmission(Parameters({}), self.template)
        if self.source is not None:
            if self.template is not None:
                return prepare_submission(self.source, nb, self.template, student)
            own = self.source.draw(student)
            return PreparedSubmission(own, None, record={"id": own.id, "seed": own.seed, "values": own.as_dict()})
        mine = notebook_parameters(nb)
        if mine is None:
            return PreparedSubmission(UnknownParameters("this notebook does not record them (it is not a notebook "
                                                        "the course released)"), self.template)
        restore = render_parameters(self.template, mine, student=mine.student) if self.template is not None else None
        return PreparedSubmission(mine, restore, record={"id": mine.id, "values": mine.as_dict(),
                                                          "from_notebook": True})

    def answers(self, student: Any) -> dict[str, Any]:
        """The stored answers of the executed notebook (empty unless the module defines ``answers``)."""
        if self.source is None or not self.source.answer_names:
            return {}
        return read_answers(student, self.source.answer_names)
