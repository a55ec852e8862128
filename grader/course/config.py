"""Course and assignment configuration: ``assignment.toml`` as frozen dataclasses.

A *course directory* holds ``assignments/NAME/`` (public: config, student
template, public checks, data) and ``reference_solutions/NAME/`` (private:
solution notebook, reference implementation, hidden checks). Nothing here
knows about any particular assignment.
"""

from __future__ import annotations

import difflib
import json
import math
import os
import re
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from grader.core.errors import ConfigError, UsageError
from grader.core.seeding import RESERVED_NAMES
from grader.course.late import LatePolicy
from grader.course.toml_values import is_finite_number
from grader.course.training import declaration_from_table

COURSE_ENV_VAR = "RLGRADE_COURSE"
NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")
VISIBILITIES = ("visible", "hidden")
GRADESCOPE_VISIBILITIES = ("visible", "hidden", "after_due_date", "after_published")
"""Gradescope's visibility values for a test (its results.json), for ``[gradescope] hidden_visibility``."""
MANUAL_SCORINGS = ("positive", "negative")
"""How a manual part is scored: ``positive`` from zero up (items add points), ``negative`` from full points down."""


@dataclass(frozen=True)
class Limits:
    """Resource limits of one submission's sandbox.

    The three time budgets count CPU time, so that a busy machine does not make a
    correct submission time out: the CPU time of every process of the sandbox
    (read by the grader from ``/proc``) plus that of the grader's own thread
    while it works for the submission (grader-side training and evaluation).
    Each also has a wall-clock safety cap of ``wall_cap_factor`` times its
    seconds, for code that waits instead of computing: the first time a cap
    runs out the submission is graded again from the start (the machine may
    have been too busy: an *infrastructure timeout*, noted in the result), the
    second time it is the student's timeout. The portable sandbox of macOS and
    Windows laptops cannot read CPU time: there the budgets are wall-clock
    seconds, with no separate cap (see :mod:`grader.core.budgets`).

    The CPU time of the same work still varies by tens of percent from run to
    run (frequency scaling, caches, virtual machines): give a budget several
    times what the reference solution uses.
    """

    cell_timeout_s: float = 120.0
    """CPU seconds one notebook cell may use."""
    submission_timeout_s: float = 900.0
    """CPU seconds for the whole submission: every cell and every check together."""
    check_timeout_s: float = 120.0
    """Default CPU-time budget of one check: the student's code it calls plus the grader's own work for it
    (a check may set its own ``timeout_s``)."""
    wall_cap_factor: float = 4.0
    """Every budget's wall-clock safety cap, as a multiple of its CPU seconds (at least 1)."""
    cpu_time_s: int = 1200
    """CPU seconds each process of the submission may use (``RLIMIT_CPU``: the kernel's backstop)."""
    memory_mb: int = 2048
    """Memory the submission may use on top of the preloaded runtime."""
    max_processes: int = 32
    """Processes and threads the submission may create."""
    max_file_size_mb: int = 64
    """Largest file the submission may write."""
    disk_mb: int = 256
    """Size of the private working directory (and of its /tmp)."""
    max_output_kb: int = 64
    """Captured output kept per cell; the rest is replaced by a marker."""
    max_cells: int = 2000
    """Most cells a submitted notebook may have; one with more is refused, with a message, before it is
    checked or run (the course's largest template has 36 cells)."""
    max_total_output_kb: int = 4096
    """Captured output kept for the whole notebook, every cell together; the outputs of the cells past it
    are replaced by a marker (what is stored, and shown on feedback pages, stays bounded)."""

    @property
    def memory_bytes(self) -> int:
        return self.memory_mb * 1024 * 1024

    @property
    def grading_wall_s(self) -> float:
        """The longest one grading can last by the wall clock: two gradings, each up to the submission's cap.

        Watchdogs (the batch's worker pool, the portal) wait this long, plus a
        margin for starting sandboxes, before they call a grading hung.
        """
        return 2 * self.submission_timeout_s * self.wall_cap_factor


@dataclass(frozen=True)
class Question:
    """A question of an assignment: groups checks for partial credit and reports."""

    id: str
    title: str


@dataclass(frozen=True)
class CheckSpec:
    """One check as declared in ``assignment.toml``."""

    name: str
    """Unique name within the assignment (shown to students)."""
    question: str
    """Id of the question it belongs to."""
    points: float
    """Points a fully passing check earns."""
    visibility: str
    """``visible`` (public: students can run it) or ``hidden``."""
    function: str
    """Name of the check function in the public or hidden checks module."""
    timeout_s: float | None = None
    """Wall-clock budget; ``None`` means the assignment's default."""
    description: str = ""
    """One line saying what is checked."""
    after: tuple[str, ...] = ()
    """Checks that must have run first (their sandbox state is reused)."""
    kind: str = "unit"
    """``unit`` (exact, fast) or ``performance`` (grader-run training: `validate --seeds` sweeps these)."""
    training: Any = field(default=None, compare=False)
    """The training protocol a ``[checks.training]`` table declares (:mod:`grader.checks.rl.declare`):
    the check then needs no function of its own."""

    @property
    def hidden(self) -> bool:
        return self.visibility == "hidden"


@dataclass(frozen=True)
class ParameterRange:
    """One per-student parameter drawn from a range declared in ``[parameters.ranges]``.

    Either ``choices`` (one of them, equally likely) or ``low`` and ``high``
    (uniform, both included; whole numbers with ``integer``, rounded to
    ``decimals`` places otherwise).
    """

    name: str
    """The parameter's name, as templates write it: ``{{name}}``."""
    choices: tuple[Any, ...] = ()
    """The values to choose from (numbers or strings); empty for a ``low``..``high`` range."""
    low: float = 0.0
    high: float = 0.0
    integer: bool = False
    """Draw a whole number in ``low..high``."""
    decimals: int | None = None
    """Round a drawn number to this many decimal places (``None``: keep every digit)."""


@dataclass(frozen=True)
class ParametersSpec:
    """The ``[parameters]`` table: what is drawn for every student (see ``grader.course.parameters``)."""

    module: Path | None
    """The private module defining ``make_variant(rng) -> dict`` (and, optionally, ``answers(parameters)``);
    ``None`` when only ranges are declared or the private folder is not there (a student's bundle)."""
    module_name: str | None
    """The module's file name as declared (kept to say what is missing)."""
    ranges: tuple[ParameterRange, ...] = ()
    private: bool = False
    """Drawn (also) by a private module: true with ``module``, and in a student's bundle, whose public
    ``assignment.toml`` says ``private = true`` instead of naming the module."""


@dataclass(frozen=True)
class RubricItemSpec:
    """One item of a manual part's initial rubric, as declared in ``assignment.toml``."""

    description: str
    """What the TA looks for ("explains why the coordinates alone are not Markov")."""
    points: float
    """Points the item adds (positive) or takes off (negative) when it applies."""


@dataclass(frozen=True)
class ManualPart:
    """A part of a question graded by a TA: an answer cell and a rubric (``[[manual]]`` in ``assignment.toml``).

    The answer cell is the cell of the solution notebook (and so of the template) whose metadata is
    ``{"rlgrade": {"manual": NAME}}``. Its score is decided in the gradebook, not by a check.
    """

    name: str
    """Unique among the assignment's checks and manual parts (shown to students)."""
    question: str
    """Id of the question it belongs to."""
    points: float
    """Points the part is worth."""
    scoring: str = "positive"
    """``positive``: from 0 up, the items' points are added; ``negative``: from ``points`` down."""
    description: str = ""
    """What the student is asked to write, in one line (shown to TAs and students)."""
    rubric: tuple[RubricItemSpec, ...] = ()
    """The initial rubric; once grading starts, the gradebook's copy (edited by TAs) is the one used."""

    @property
    def base(self) -> float:
        """The score before any item applies: 0 (positive scoring) or the full points (negative scoring)."""
        return 0.0 if self.scoring == "positive" else self.points


@dataclass(frozen=True)
class SimilaritySettings:
    """The ``[similarity]`` table: how copy detection fingerprints code (``None``: its default)."""

    k: int | None = None
    """Tokens per k-gram (>= 1)."""
    w: int | None = None
    """Winnowing window, in k-grams (>= 1)."""
    threshold: float | None = None
    """Share of fingerprints two submissions must have in common to be reported (0 to 1)."""
    max_shared: int | None = None
    """Fingerprints shared by more submissions than this are ignored (>= 2)."""

    def as_kwargs(self) -> dict[str, Any]:
        """The settings given, as keyword arguments of :func:`grader.outputs.similarity.find_similar`."""
        return {key: value for key, value in asdict(self).items() if value is not None}


@dataclass(frozen=True)
class ExportSettings:
    """The ``[gradescope]`` and ``[canvas]`` tables: what the LMS exports need to know."""

    gradescope_hidden_visibility: str = "after_published"
    """Gradescope's visibility for hidden checks (one of :data:`GRADESCOPE_VISIBILITIES`)."""
    canvas_assignment_id: int | str | None = None
    """The Canvas assignment the column is for (its id goes into the column's name)."""
    canvas_points_possible: float | None = None
    """Canvas's points for the assignment; scores are scaled to it. ``None``: the assignment's own."""


@dataclass(frozen=True)
class Assignment:
    """An assignment loaded from a course directory."""

    name: str
    title: str
    version: str
    """Bump when checks or points change: results are keyed by it."""
    seed: int
    """Base seed; every other seed is derived from it (``grader.core.seeding``)."""
    limits: Limits
    questions: tuple[Question, ...]
    checks: tuple[CheckSpec, ...]
    public_dir: Path
    private_dir: Path
    public_checks_file: Path
    hidden_checks_file: Path | None
    reference_file: Path | None
    solution_notebook: Path | None
    data_files: tuple[str, ...] = ()
    """Paths relative to ``public_dir`` copied into the sandbox."""
    preload: tuple[str, ...] = ("numpy",)
    """Modules imported once per worker before any submission runs."""
    parameters: ParametersSpec | None = None
    """Per-student parameters (``[parameters]``), or ``None``: every student gets the same numbers."""
    manual: tuple[ManualPart, ...] = ()
    """Parts graded by TAs with a rubric (``[[manual]]``); their points count in ``max_score``."""
    late: LatePolicy | None = None
    """The ``[late]`` table: the deadline and what lateness costs; ``None``: no deadline."""
    similarity: SimilaritySettings = field(default_factory=SimilaritySettings)
    exports: ExportSettings = field(default_factory=ExportSettings)
    hidden_checks_name: str = "hidden_checks.py"
    """The hidden checks module's file name as declared (kept to say what is missing)."""
    evaluation_secret: str | None = None
    """The course's private secret that training checks' evaluation episodes are seeded from
    (:func:`grader.core.seeding.private_seed`): the private folder's ``evaluation_secret`` file, or the
    grading machine's ``RLGRADE_EVALUATION_SECRET``. ``None`` where neither exists (a student's copy of
    the assignment): evaluation episodes then derive from the public attempt seed."""

    @property
    def template_notebook(self) -> Path:
        return self.public_dir / f"{self.name}.ipynb"

    @property
    def max_score(self) -> float:
        """Points of the automatic checks and of the manual parts together."""
        return float(sum(c.points for c in self.checks) + sum(m.points for m in self.manual))

    @property
    def manual_points(self) -> float:
        """Points decided by TAs."""
        return float(sum(m.points for m in self.manual))

    def manual_part(self, name: str) -> ManualPart:
        for part in self.manual:
            if part.name == name:
                return part
        known = ", ".join(m.name for m in self.manual) or "none"
        raise UsageError(f"assignment {self.name} has no manual part named {name!r} (manual parts: {known})")

    def graded_names(self) -> list[str]:
        """Every check and manual part, in the order exports list them."""
        return [c.name for c in self.checks] + [m.name for m in self.manual]

    def check(self, name: str) -> CheckSpec:
        for spec in self.checks:
            if spec.name == name:
                return spec
        hint = _did_you_mean(name, self.graded_names())
        if any(m.name == name for m in self.manual):
            hint = f" ({name!r} is a manual part, graded by TAs)"
        raise UsageError(f"assignment {self.name} has no check named {name!r}{hint}")

    def questions_with_checks(self) -> list[tuple[Question, list[CheckSpec]]]:
        return [(q, [c for c in self.checks if c.question == q.id]) for q in self.questions]


COURSE_FILE = "course.toml"
"""The course's own configuration, at the root of the course directory (optional)."""


@dataclass(frozen=True)
class CourseSettings:
    """``course.toml``: what applies to the whole course rather than to one assignment."""

    title: str | None = None
    """``[course] title``: the course's name, shown in the portal's header (e.g. "RL 101")."""


@dataclass(frozen=True)
class Course:
    """A course directory with its assignments."""

    root: Path

    def settings(self) -> CourseSettings:
        """``course.toml`` of the course (defaults when there is none).

        Raises:
            ConfigError: the file is not valid TOML or holds an unknown table or key.
        """
        path = self.root / COURSE_FILE
        if not path.is_file():
            return CourseSettings()
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"{path}: {exc}") from exc
        unknown = sorted(set(data) - {"course"})
        if unknown:
            raise ConfigError(f"{path}: unknown table(s) {', '.join(unknown)} (known: [course])")
        table = data.get("course", {})
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: 'course' must be a table: [course]")
        extra = sorted(set(table) - {"title"})
        if extra:
            raise ConfigError(f"{path}: [course] has unknown key(s) {', '.join(extra)} (known: title)")
        title = table.get("title")
        if title is not None and (not isinstance(title, str) or not title.strip()):
            raise ConfigError(f"{path}: [course] title must be a non-empty string, got {title!r}")
        return CourseSettings(title=title.strip() if title else None)

    @property
    def title(self) -> str:
        """The course's name: ``[course] title`` of ``course.toml``, else the folder's name."""
        return self.settings().title or self.root.name

    @property
    def assignments_dir(self) -> Path:
        return self.root / "assignments"

    @property
    def private_dir(self) -> Path:
        return self.root / "reference_solutions"

    def assignment_names(self) -> list[str]:
        if not self.assignments_dir.is_dir():
            return []
        return sorted(p.name for p in self.assignments_dir.iterdir() if (p / "assignment.toml").is_file())

    def load(self, name: str) -> Assignment:
        """Load one assignment, raising :class:`UsageError` if it does not exist."""
        if name not in self.assignment_names():
            known = ", ".join(self.assignment_names()) or "none"
            hint = _did_you_mean(name, self.assignment_names())
            raise UsageError(f"unknown assignment {name!r}{hint} (course {self.root} has: {known})")
        return load_assignment(self.assignments_dir / name, self.private_dir / name)


def _did_you_mean(name: str, options: list[str]) -> str:

    # Case-insensitive: "Q2" and "A1_Math" are the usual slips.
    folded = {o.casefold(): o for o in options}
    close = difflib.get_close_matches(name.casefold(), list(folded), n=1)
    return f"; did you mean {folded[close[0]]!r}?" if close else ""


def find_course(explicit: str | os.PathLike[str] | None = None) -> Course:
    """Resolve the course directory.

    Order: the explicit argument (``--course``), ``$RLGRADE_COURSE``, the current
    directory if it is a course, and finally the repository this package was
    installed from (the bundled course).
    """
    candidates: list[tuple[str, Path]] = []
    if explicit:
        candidates.append(("--course", Path(explicit)))
    elif os.environ.get(COURSE_ENV_VAR):
        candidates.append((f"${COURSE_ENV_VAR}", Path(os.environ[COURSE_ENV_VAR])))
    else:
        candidates.append(("the current directory", Path.cwd()))
        candidates.append(("the bundled course", Path(__file__).resolve().parents[2]))
    for origin, path in candidates:
        if (path / "assignments").is_dir():
            return Course(path.resolve())
        if origin.startswith(("--", "$")):
            raise UsageError(f"{origin} points at {path}, which has no assignments/ folder")
    raise UsageError("no course found: run inside a course directory or pass --course DIR")


def find_course_of_notebook(notebook: str | os.PathLike[str], explicit: str | os.PathLike[str] | None = None
                            ) -> Course:
    """The course (for a student: the released bundle) a notebook belongs to.

    ``--course`` and ``$RLGRADE_COURSE`` decide when given. Otherwise the notebook's
    own folder and the folders above it are searched for an ``assignments/``
    folder (a bundle keeps the notebook next to it), then the current directory
    and the bundled course, as :func:`find_course` does. The error speaks of the
    bundle, the thing a student has.
    """
    if explicit or os.environ.get(COURSE_ENV_VAR):
        return find_course(explicit)
    folder = Path(notebook).resolve().parent
    for candidate in (folder, *folder.parents):
        if (candidate / "assignments").is_dir() and any((candidate / "assignments").glob("*/assignment.toml")):
            return Course(candidate)
    name = Path(notebook).name
    missing = UsageError(
        f"cannot find the checks of {name}: rlgrade looks for the `assignments/` folder that came with the "
        "notebook (in the assignment's download, next to its README.md), in the notebook's folder or a folder "
        f"above it. Keep {name} in the folder you downloaded, or pass --course FOLDER (the downloaded folder).")
    try:
        course = find_course()
    except UsageError:
        raise missing from None
    # The current folder or the installed course: only if it has this notebook's assignment.
    if not _holds_notebook(course, Path(notebook)):
        raise missing
    return course


def _holds_notebook(course: Course, notebook: Path) -> bool:
    names = course.assignment_names()
    try:
        meta = json.loads(notebook.read_text(encoding="utf-8")).get("metadata", {})
        if meta.get("rlgrade", {}).get("assignment") in names:
            return True
    except (OSError, ValueError, AttributeError):
        pass
    return any(notebook.stem.startswith(n) for n in names)


def _req(table: dict[str, Any], key: str, typ: type | tuple[type, ...], where: str) -> Any:
    if key not in table:
        raise ConfigError(f"{where}: missing required key {key!r}")
    value = table[key]
    if not isinstance(value, typ) or (isinstance(value, bool) and typ is not bool):
        raise ConfigError(f"{where}: {key!r} must be {_type_words(typ)}, got {value!r}")
    return value


def _type_words(typ: type | tuple[type, ...]) -> str:
    names = {"str": "a string", "int": "an integer", "float": "a number", "dict": "a table", "list": "a list"}
    types = typ if isinstance(typ, tuple) else (typ,)
    if set(types) == {int, float}:
        return "a number"
    return " or ".join(names.get(t.__name__, t.__name__) for t in types)


def _table(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"{where} must be a table, got {value!r}")
    return value


def _tables(raw: dict[str, Any], key: str, where: str) -> list[dict[str, Any]]:
    value = raw.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise ConfigError(f"{where}: {key!r} must be written as [[{key}]] tables")
    return value


def _strings(value: Any, where: str) -> tuple[str, ...]:
    # A bare string would otherwise be read as a sequence of one-letter names.
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where} must be a list of strings, got {value!r}")
    return tuple(value)


def _no_unknown(table: dict[str, Any], known: tuple[str, ...], where: str) -> None:
    # A misspelt key (``visiblity = "hidden"``) must not silently fall back to a default.
    unknown = sorted(set(table) - set(known))
    if unknown:
        hints = [f"{k!r}{_did_you_mean(k, list(known))}" for k in unknown]
        raise ConfigError(f"{where}: unknown key(s) {', '.join(hints)}; known: {', '.join(known)}")


def _finite(value: float, what: str, where: str) -> float:
    if not is_finite_number(value):
        raise ConfigError(f"{where}: {what} must be a finite number, got {value!r}")
    return value


def _duplicates(names: list[str]) -> list[str]:
    return sorted({n for n in names if names.count(n) > 1})


def _limits(table: dict[str, Any], where: str) -> Limits:
    table = _table(table, f"{where}: [limits]")
    known = {f for f in Limits.__dataclass_fields__}
    unknown = set(table) - known
    if unknown:
        raise ConfigError(f"{where}: unknown limits {sorted(unknown)}; known: {sorted(known)}")
    values: dict[str, Any] = {}
    for key, value in table.items():
        default = getattr(Limits(), key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ConfigError(f"{where}: limits.{key} must be a positive number, got {value!r}")
        _finite(value, f"limits.{key}", where)
        if isinstance(default, int) and value != int(value):
            raise ConfigError(f"{where}: limits.{key} must be a whole number, got {value!r}")
        values[key] = type(default)(value)
    if values.get("wall_cap_factor", 1.0) < 1.0:
        raise ConfigError(f"{where}: limits.wall_cap_factor must be at least 1 (the wall-clock cap of a budget is "
                          f"never shorter than its CPU time), got {values['wall_cap_factor']!r}")
    return Limits(**values)


TOP_KEYS = ("name", "title", "version", "seed", "limits", "questions", "checks", "files", "manual", "preload",
            "parameters", "late", "similarity", "gradescope", "canvas")
"""Every table and key ``assignment.toml`` may hold at the top level; anything else is refused at load time."""
SIMILARITY_RULES: dict[str, tuple[type | tuple[type, ...], float, float | None]] = {
    "k": (int, 1, None), "w": (int, 1, None), "threshold": ((int, float), 0, 1), "max_shared": (int, 2, None)}
GRADESCOPE_KEYS = ("hidden_visibility",)
CANVAS_KEYS = ("assignment_id", "points_possible")
CHECK_KEYS = ("name", "question", "points", "visibility", "function", "timeout_s", "description", "after", "kind",
              "training")
CHECK_KINDS = ("unit", "performance")
QUESTION_KEYS = ("id", "title")
MANUAL_KEYS = ("name", "question", "points", "scoring", "description", "rubric")
RUBRIC_KEYS = ("description", "points")
FILE_KEYS = ("public_checks", "hidden_checks", "reference", "solution", "data", "rubrics")
PARAMETER_KEYS = ("module", "ranges", "private")
RANGE_KEYS = ("choices", "low", "high", "integer", "decimals")


def _parameter_range(name: str, table: Any, where: str) -> ParameterRange:
    w = f"{where}: [parameters.ranges] {name}"
    if not NAME_RE.match(name):
        raise ConfigError(f"{w}: a parameter name must be an identifier")
    table = _table(table, w)
    _no_unknown(table, RANGE_KEYS, w)
    if "choices" in table:
        choices = table["choices"]
        if set(table) - {"choices"}:
            raise ConfigError(f"{w}: give either choices or low and high, not both")
        if not isinstance(choices, list) or not choices or not all(
                isinstance(c, (int, float, str)) and not isinstance(c, bool) for c in choices):
            raise ConfigError(f"{w}: choices must be a non-empty list of numbers or strings, got {choices!r}")
        return ParameterRange(name, choices=tuple(choices))
    low, high = _req(table, "low", (int, float), w), _req(table, "high", (int, float), w)
    _finite(low, "low", w)
    _finite(high, "high", w)
    if low > high:
        raise ConfigError(f"{w}: low ({low!r}) is above high ({high!r})")
    integer = table.get("integer", False)
    if not isinstance(integer, bool):
        raise ConfigError(f"{w}: integer must be true or false, got {integer!r}")
    decimals = table.get("decimals")
    if decimals is not None and (isinstance(decimals, bool) or not isinstance(decimals, int)
                                 or not 0 <= decimals <= 12):
        raise ConfigError(f"{w}: decimals must be a whole number from 0 to 12, got {decimals!r}")
    if integer and (low != int(low) or high != int(high) or decimals is not None):
        raise ConfigError(f"{w}: an integer range needs whole-number low and high and no decimals")
    return ParameterRange(name, low=float(low), high=float(high), integer=integer, decimals=decimals)


def _parameters(raw: dict[str, Any], private_dir: Path, where: str) -> ParametersSpec | None:
    if "parameters" not in raw:
        return None
    table = _table(raw["parameters"], f"{where}: [parameters]")
    _no_unknown(table, PARAMETER_KEYS, f"{where}: [parameters]")
    module_name = table.get("module")
    private = table.get("private", False)
    if not isinstance(private, bool):
        raise ConfigError(f"{where}: [parameters] private must be true or false, got {private!r}")
    if module_name is not None and (not isinstance(module_name, str) or not module_name.endswith(".py")
                                    or Path(module_name).name != module_name):
        raise ConfigError(f"{where}: [parameters] module must be the name of a .py file in {private_dir}, "
                          f"got {module_name!r}")
    ranges = _table(table.get("ranges", {}), f"{where}: [parameters.ranges]")
    spec_ranges = tuple(_parameter_range(name, value, where) for name, value in sorted(ranges.items()))
    if module_name is None and not spec_ranges and not private:
        raise ConfigError(f"{where}: [parameters] declares nothing: name a module (module = \"parameters.py\", "
                          "defining make_variant(rng)) or add [parameters.ranges]")
    module = private_dir / module_name if module_name else None
    return ParametersSpec(module=module.resolve() if module is not None and module.is_file() else None,
                          module_name=module_name, ranges=spec_ranges, private=private or module_name is not None)


def load_assignment(public_dir: Path, private_dir: Path) -> Assignment:
    """Parse and validate ``public_dir/assignment.toml``."""
    toml_path = public_dir / "assignment.toml"
    where = str(toml_path)
    try:
        raw = tomllib.loads(toml_path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{where}: cannot read: {exc}") from None

    unknown = sorted(set(raw) - set(TOP_KEYS))
    if unknown:
        hints = [f"{k!r}{_did_you_mean(k, list(TOP_KEYS))}" for k in unknown]
        raise ConfigError(f"{where}: unknown table(s) or key(s) {', '.join(hints)}; known: {', '.join(TOP_KEYS)}")
    name = raw.get("name", public_dir.name)
    if name != public_dir.name or not NAME_RE.match(name):
        raise ConfigError(f"{where}: name must match the folder name and be an identifier, got {name!r}")
    title = _req(raw, "title", str, where)
    version = raw.get("version", "1")
    if isinstance(version, bool) or not isinstance(version, (str, int)):
        raise ConfigError(f"{where}: 'version' must be a string, got {version!r}")
    version = str(version)
    seed = _req(raw, "seed", int, where)
    limits = _limits(raw.get("limits", {}), where)

    questions = []
    for i, q in enumerate(_tables(raw, "questions", where)):
        qw = f"{where}: questions[{i}]"
        _no_unknown(q, QUESTION_KEYS, qw)
        questions.append(Question(id=_req(q, "id", str, qw), title=_req(q, "title", str, qw)))
    qids = [q.id for q in questions]
    if _duplicates(qids):
        raise ConfigError(f"{where}: duplicate question ids: {', '.join(_duplicates(qids))}")

    checks = []
    for i, c in enumerate(_tables(raw, "checks", where)):
        cw = f"{where}: checks[{i}]"
        _no_unknown(c, CHECK_KEYS, cw)
        cname = _req(c, "name", str, cw)
        cw = f"{cw} ({cname})"
        if not NAME_RE.match(cname):
            raise ConfigError(f"{cw}: check name {cname!r} must be an identifier")
        if cname in RESERVED_NAMES:
            raise ConfigError(f"{cw}: {cname!r} is reserved (it names a seed in every result); "
                              "choose another check name")
        question = _req(c, "question", str, cw)
        if question not in qids:
            raise ConfigError(f"{cw}: question {question!r} is not declared in [[questions]]"
                              f"{_did_you_mean(question, qids)}")
        points = _finite(_req(c, "points", (int, float), cw), "points", cw)
        if points < 0:
            raise ConfigError(f"{cw}: points must be >= 0, got {points!r}")
        visibility = c.get("visibility", "visible")
        if visibility not in VISIBILITIES:
            raise ConfigError(f"{cw}: visibility must be one of {VISIBILITIES}, got {visibility!r}")
        timeout = c.get("timeout_s")
        if timeout is not None and (not is_finite_number(timeout) or not timeout > 0):
            raise ConfigError(f"{cw}: timeout_s must be a positive number, got {timeout!r}")
        training = None
        if "training" in c:
            tw = f"{cw}: [checks.training]"
            training = declaration_from_table(_table(c["training"], tw), tw)
            if "function" in c:
                raise ConfigError(f"{cw}: a check with a [checks.training] table runs that protocol; remove "
                                  f"function = {c['function']!r} (or the table)")
            if c.get("kind", "performance") != "performance":
                raise ConfigError(f"{cw}: a check with a [checks.training] table is kind = \"performance\"")
        function = c.get("function", cname)
        if not isinstance(function, str) or not function.isidentifier():
            raise ConfigError(f"{cw}: function must be the name of a Python function, got {function!r}")
        description = c.get("description", "")
        if not isinstance(description, str):
            raise ConfigError(f"{cw}: description must be a string, got {description!r}")
        after = _strings(c.get("after", []), f"{cw}: after")
        kind = c.get("kind", "performance" if training is not None else "unit")
        if kind not in CHECK_KINDS:
            raise ConfigError(f"{cw}: kind must be one of {CHECK_KINDS}, got {kind!r}")
        checks.append(CheckSpec(
            name=cname, question=question, points=float(points), visibility=visibility,
            function=function, timeout_s=float(timeout) if timeout else None,
            description=description, after=after, kind=kind, training=training,
        ))
    names = [c.name for c in checks]
    if _duplicates(names):
        raise ConfigError(f"{where}: duplicate check names: {', '.join(_duplicates(names))}")
    for spec in checks:
        for dep in spec.after:
            if dep not in names:
                raise ConfigError(f"{where}: check {spec.name} runs after unknown check {dep!r}")

    files = _table(raw.get("files", {}), f"{where}: [files]")
    _no_unknown(files, FILE_KEYS, f"{where}: [files]")
    for key in ("public_checks", "hidden_checks", "reference", "solution", "rubrics"):
        if key in files and not isinstance(files[key], str):
            raise ConfigError(f"{where}: files.{key} must be a file name, got {files[key]!r}")
    public_checks = public_dir / files.get("public_checks", "checks.py")
    hidden = private_dir / files.get("hidden_checks", "hidden_checks.py")
    reference = private_dir / files.get("reference", "reference.py")
    solution = private_dir / files.get("solution", f"{name}_solution.ipynb")
    data_files = _strings(files.get("data", []), f"{where}: files.data")
    public_root = public_dir.resolve()
    for rel in data_files:
        target = (public_dir / rel).resolve()
        # resolve() follows symlinks: a link to the private folder must not be copied into the sandbox.
        if (Path(rel).is_absolute() or ".." in Path(rel).parts or not target.is_file()
                or not target.is_relative_to(public_root)):
            raise ConfigError(f"{where}: data file {rel!r} must be an existing file inside {public_dir}")
    if not public_checks.is_file():
        raise ConfigError(f"{where}: public checks module {public_checks} is missing")
    manual = _manual_parts(raw, where, qids, names, private_dir / files.get("rubrics", "rubrics.toml"))
    if not checks and not manual:
        raise ConfigError(f"{where}: an assignment needs at least one [[checks]] entry (or a [[manual]] part)")
    preload = _strings(raw.get("preload", ["numpy"]), f"{where}: preload")
    parameters = _parameters(raw, private_dir, where)
    late = LatePolicy.from_toml(raw["late"], where=f"{where}: [late]") if "late" in raw else None

    return Assignment(
        name=name, title=title, version=version, seed=seed, limits=limits,
        questions=tuple(questions), checks=tuple(checks), public_dir=public_dir.resolve(),
        private_dir=private_dir.resolve(), public_checks_file=public_checks.resolve(),
        hidden_checks_file=hidden.resolve() if hidden.is_file() else None,
        reference_file=reference.resolve() if reference.is_file() else None,
        solution_notebook=solution.resolve() if solution.is_file() else None,
        data_files=data_files, preload=preload, parameters=parameters, manual=manual, late=late,
        similarity=_similarity(raw, where), exports=_exports(raw, where),
        hidden_checks_name=files.get("hidden_checks", "hidden_checks.py"),
        evaluation_secret=evaluation_secret(private_dir),
    )


EVALUATION_SECRET_FILE = "evaluation_secret"  # noqa: S105  (a file name, not the secret)
"""The private folder's file holding the course's evaluation secret (one line, any text)."""


def evaluation_secret(private_dir: Path) -> str | None:
    """The secret evaluation seeds derive from: ``RLGRADE_EVALUATION_SECRET``, else the private folder's file."""
    from_env = os.environ.get("RLGRADE_EVALUATION_SECRET", "").strip()
    if from_env:
        return from_env
    path = private_dir / EVALUATION_SECRET_FILE
    try:
        text = path.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: the evaluation secret cannot be read ({exc})") from None
    return text or None


def _similarity(raw: dict[str, Any], where: str) -> SimilaritySettings:
    w = f"{where}: [similarity]"
    table = _table(raw.get("similarity", {}), w)
    _no_unknown(table, tuple(SIMILARITY_RULES), w)
    for key, (kind, low, high) in SIMILARITY_RULES.items():
        value: Any = table.get(key)
        if value is None:
            continue
        in_range = isinstance(value, int | float) and low <= value <= (math.inf if high is None else high)
        if isinstance(value, bool) or not isinstance(value, kind) or not in_range:
            bounds = f"between {low} and {high}" if high is not None else f">= {low}"
            raise ConfigError(f"{w} {key} must be {bounds}, got {value!r}")
    return SimilaritySettings(**table)


def _exports(raw: dict[str, Any], where: str) -> ExportSettings:
    gw, cw = f"{where}: [gradescope]", f"{where}: [canvas]"
    gradescope = _table(raw.get("gradescope", {}), gw)
    _no_unknown(gradescope, GRADESCOPE_KEYS, gw)
    canvas = _table(raw.get("canvas", {}), cw)
    _no_unknown(canvas, CANVAS_KEYS, cw)
    visibility = gradescope.get("hidden_visibility", "after_published")
    if visibility not in GRADESCOPE_VISIBILITIES:
        raise ConfigError(f"{gw} hidden_visibility {visibility!r} is not a Gradescope visibility "
                          f"({', '.join(GRADESCOPE_VISIBILITIES)})")
    cid = canvas.get("assignment_id")
    if cid is not None and (isinstance(cid, bool) or not isinstance(cid, int | str)):
        raise ConfigError(f"{cw} assignment_id must be a number or a string, got {cid!r}")
    points = canvas.get("points_possible")
    if points is not None and (not is_finite_number(points) or points <= 0):
        raise ConfigError(f"{cw} points_possible must be a positive number, got {points!r}")
    return ExportSettings(gradescope_hidden_visibility=visibility, canvas_assignment_id=cid,
                          canvas_points_possible=float(points) if points is not None else None)


def _private_rubrics(path: Path) -> dict[str, list[dict[str, Any]]]:
    """``reference_solutions/NAME/rubrics.toml``: rubric items kept from students, ``[[PART]]`` tables per part.

    A rubric often names the answers (which options are Markov, say), and ``assignment.toml`` is public:
    it is released to students and mounted in the sandbox. Items here are added after the public ones.
    """
    if not path.is_file():
        return {}
    where = str(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{where}: cannot read: {exc}") from None
    return {name: _tables(raw, name, where) for name in raw}


def _manual_parts(raw: dict[str, Any], where: str, qids: list[str], check_names: list[str],
                  rubrics_file: Path) -> tuple[ManualPart, ...]:
    """The ``[[manual]]`` tables: parts graded by TAs, each with its initial rubric (``[[manual.rubric]]``, then
    the private ``rubrics.toml``'s items)."""
    private = _private_rubrics(rubrics_file) if raw.get("manual") else {}
    declared = [m.get("name") for m in _tables(raw, "manual", where)]
    stray = sorted(set(private) - set(declared))
    if stray:
        raise ConfigError(f"{rubrics_file}: rubric(s) for {', '.join(stray)}, which assignment.toml does not declare "
                          f"as [[manual]] parts (it has: {', '.join(map(str, declared)) or 'none'})")
    parts = []
    for i, m in enumerate(_tables(raw, "manual", where)):
        mw = f"{where}: manual[{i}]"
        _no_unknown(m, MANUAL_KEYS, mw)
        name = _req(m, "name", str, mw)
        mw = f"{mw} ({name})"
        if not NAME_RE.match(name):
            raise ConfigError(f"{mw}: the name {name!r} must be an identifier")
        if name in RESERVED_NAMES:
            raise ConfigError(f"{mw}: {name!r} is reserved (it names a seed in every result); choose another name")
        if name in check_names:
            raise ConfigError(f"{mw}: {name!r} is already the name of a check; a manual part needs its own name")
        question = _req(m, "question", str, mw)
        if question not in qids:
            raise ConfigError(f"{mw}: question {question!r} is not declared in [[questions]]"
                              f"{_did_you_mean(question, qids)}")
        points = _finite(_req(m, "points", (int, float), mw), "points", mw)
        if points <= 0:
            raise ConfigError(f"{mw}: points must be > 0, got {points!r}")
        scoring = m.get("scoring", "positive")
        if scoring not in MANUAL_SCORINGS:
            raise ConfigError(f"{mw}: scoring must be \"positive\" (from 0 up: items add points) or \"negative\" "
                              f"(from full points down: items take points off), got {scoring!r}")
        description = m.get("description", "")
        if not isinstance(description, str):
            raise ConfigError(f"{mw}: description must be a string, got {description!r}")
        items = []
        sources = [(f"{mw}: rubric", t) for t in _tables(m, "rubric", mw)]
        sources += [(f"{rubrics_file}: {name}", t) for t in private.get(name, [])]
        for k, (origin, item) in enumerate(sources):
            iw = f"{origin}[{k}]"
            _no_unknown(item, RUBRIC_KEYS, iw)
            text = _req(item, "description", str, iw).strip()
            if not text:
                raise ConfigError(f"{iw}: the description must say what the TA looks for")
            value = float(_finite(_req(item, "points", (int, float), iw), "points", iw))
            if abs(value) > points:
                raise ConfigError(f"{iw}: an item of {value:g} points is worth more than the part ({points:g})")
            items.append(RubricItemSpec(description=text, points=value))
        parts.append(ManualPart(name=name, question=question, points=float(points), scoring=scoring,
                                description=description, rubric=tuple(items)))
    names = [p.name for p in parts]
    if _duplicates(names):
        raise ConfigError(f"{where}: duplicate manual part names: {', '.join(_duplicates(names))}")
    return tuple(parts)
