"""``rlgrade release``: the bundle students download, checked for leaks before it is written.

The bundle is a small course directory of its own, enough to install rlgrade
on a fresh machine and check and submit the assignment without the course's
repository::

    OUT/
      NAME.ipynb                  the student template (work here)
      <data files>                next to the notebook, where its code opens them
      README.md                   how to install, open, check and submit (Linux, macOS, Windows)
      requirements.txt            `pip install -r requirements.txt`: rlgrade from wheels/, the
                                  grading environment's versions of numpy, gymnasium, ipykernel,
                                  and torch only for assignments that use it
      wheels/rlgrade-*.whl        rlgrade itself, built at release time (:mod:`grader.release.wheel`): the
                                  version that grades this assignment
      assignments/NAME/           what `rlgrade check` needs: the assignment's public folder
                                  (the public checks and what they load, the data files) less the
                                  template, with an assignment.toml stripped of comments and of the
                                  names of private files (:mod:`grader.release.public_toml`)
      .rlgrade-release.json       what was released, with checksums

Before anything is written to ``OUT``, every file of the bundle is searched
for private material (:func:`find_leaks`):

* *answers*: the lines inside ``### BEGIN SOLUTION`` / ``### END SOLUTION``
  regions of the solution notebook and inside hidden-test regions. In the
  notebook and in data or text files one such line is a leak; in Python
  modules, which share idioms with any solution (``with torch.no_grad():``),
  a region leaks when more than half of its lines are there;
* *private code*: ``hidden_checks.py`` and ``reference.py``, split into their
  top-level definitions; a definition leaks when more than half of its lines
  appear in one file (so a pasted function is caught, a shared
  ``np.asarray(x, dtype=float)`` is not). Helpers defined under the same name
  in the public checks module are shared on purpose and are not searched for;
* *equivalent code*: every function of the bundle's Python modules and
  notebook is compared, in a normal form that ignores names, constants, local
  variables and conversions (:mod:`grader.release.code_likeness`), with every function
  of the course's private material: the reference implementations, the hidden
  checks and the solution notebooks of *every* assignment of the course (a2's
  public checks must not carry a1's value iteration either). Functions the
  template publishes anyway are not answers.

Lines are compared with their whitespace normalised. Lines that the solution
notebook publishes anyway (outside its solution regions), imports, and short
or punctuation-only lines (fewer than 12 characters or 6 letters and digits:
``pass``, ``return x``, a closing bracket) never count.
"""

from __future__ import annotations

import ast
import datetime as dt
import hashlib
import importlib.metadata
import json
import math
import os
import platform
import shutil
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import nbformat

from grader.authoring.strip_solutions import make_template, template_is_current
from grader.core.errors import ConfigError, GraderError, NotebookError, UsageError
from grader.course.config import Assignment, load_assignment
from grader.course.notebook import code_cells, imported_modules, read_notebook
from grader.release import code_likeness
from grader.release.public_toml import public_toml
from grader.release.wheel import WheelInfo, build_wheel

__all__ = ["LeakFinding", "ReleaseLeakError", "ReleaseReport", "find_leaks", "release_assignment"]

MIN_LINE_CHARS = 12
"""Shorter lines (after normalising whitespace) are too common to be evidence of a leak."""
MIN_LINE_ALNUM = 6
"""Lines with fewer letters and digits (separators, brackets) are not evidence either."""
UNIT_SHARE = 0.5
"""A private definition leaks when more than this share of its lines is in one bundle file."""
MARKER_FILE = ".rlgrade-release.json"
PINNED = ("numpy", "gymnasium", "ipykernel")
"""Distributions every bundle pins in requirements.txt, at the grading environment's versions."""
TORCH_VERSION = "2.13.0"
"""The torch every course machine grades with (the CPU build), pinned for the assignments that import torch."""
WHEELS_DIR = "wheels"
_MARKERS = {"### BEGIN SOLUTION": "solution", "### END SOLUTION": None, "### BEGIN HIDDEN TESTS": "hidden tests",
            "### END HIDDEN TESTS": None, "<!-- BEGIN SOLUTION -->": "solution", "<!-- END SOLUTION -->": None,
            "<!-- BEGIN HIDDEN TESTS -->": "hidden tests", "<!-- END HIDDEN TESTS -->": None}


class ReleaseLeakError(GraderError):
    """The bundle would publish private material; nothing was written."""

    exit_code = 7

    def __init__(self, report: ReleaseReport) -> None:
        lines = [f"release of {report.assignment} refused: {len(report.leaks)} leak(s) of private material"]
        lines += [f"  {leak}" for leak in report.leaks[:20]]
        if len(report.leaks) > 20:
            lines.append(f"  ... and {len(report.leaks) - 20} more")
        lines.append("Remove the material from the public files (regenerate the template from the solution "
                     "notebook, keep reference code out of checks.py) and release again.")
        super().__init__("\n".join(lines))
        self.report = report


@dataclass(frozen=True)
class LeakFinding:
    """One piece of private material found in a bundle file."""

    file: str
    """Path inside the bundle."""
    line: int
    """1-based line of the (first) matching line in that file (for notebooks: within the cell)."""
    snippet: str
    """The matching line of the bundle file, normalised and cut to 120 characters."""
    origin: str
    """Where it comes from, e.g. ``reference.py: function discounted_return (3 of 3 lines)``."""
    detail: str = ""
    """For equivalent code: the two functions side by side."""

    def __str__(self) -> str:
        text = f"{self.file}:{self.line}: {self.snippet!r}  <- {self.origin}"
        return f"{text}\n{self.detail}" if self.detail else text


@dataclass
class ReleaseReport:
    """What a release wrote, or would have written."""

    assignment: str
    out_dir: Path
    files: list[str] = field(default_factory=list)
    """Bundle files, relative to ``out_dir``."""
    leaks: list[LeakFinding] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """Warnings (stale template, files not searched, shared helpers) for the instructor."""
    wheel_version: str = ""
    """The version of the rlgrade wheel in the bundle (``0.1.0+r3f9c2a7b1d``)."""

    @property
    def ok(self) -> bool:
        return not self.leaks


# --------------------------------------------------------------------- private material


def _norm(line: str) -> str:
    return " ".join(line.split())


def _trivial(line: str) -> bool:
    if len(line) < MIN_LINE_CHARS or sum(ch.isalnum() for ch in line) < MIN_LINE_ALNUM:
        return True
    return line.startswith(("import ", "from ")) and " import " in f" {line} "


def _code_part(line: str) -> str:
    """The line without a trailing ``#`` comment (a ``#`` inside quotes is kept)."""
    quote = ""
    for i, ch in enumerate(line):
        if quote:
            if ch == quote and line[i - 1] != "\\":
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch == "#":
            return line[:i].rstrip()
    return line


def _lines(text: str) -> list[str]:
    return [_norm(line) for line in text.replace("\r\n", "\n").replace("\r", "\n").split("\n")]


def _cell_text(cell: dict[str, Any]) -> str:
    source = cell.get("source", "")
    return "".join(source) if isinstance(source, list) else str(source)


@dataclass(frozen=True)
class _Unit:
    origin: str
    lines: tuple[str, ...]
    strict: bool
    """An answer region: outside Python modules one matching line is a leak, not more than half of them."""


def _solution_units(solution_nb: nbformat.NotebookNode) -> list[_Unit]:
    units = []
    for index, cell in enumerate(solution_nb.cells):
        kind: str | None = None
        region: list[str] = []
        for line in _cell_text(cell).split("\n"):
            stripped = line.strip()
            if stripped in _MARKERS:
                if kind and region:
                    units.append(_Unit(f"solution notebook, cell {index}: {kind} region", tuple(region), True))
                kind, region = _MARKERS[stripped], []
            elif kind:
                region.append(_norm(line))
    return units


def _code_units(path: Path, label: str, skip: set[str]) -> tuple[list[_Unit], list[str]]:
    text = path.read_text(encoding="utf-8")
    lines = text.split("\n")
    try:
        tree = ast.parse(text)
    except SyntaxError as exc:
        raise ConfigError(f"{path} does not parse ({exc.msg}, line {exc.lineno}); fix it before releasing") from exc
    units, skipped = [], []
    for node in tree.body:
        name = getattr(node, "name", None)
        if name in skip:
            skipped.append(name)
            continue
        first = min([node.lineno, *(d.lineno for d in getattr(node, "decorator_list", []))])
        body = tuple(_norm(line) for line in lines[first - 1:node.end_lineno or node.lineno])
        kind = "class" if isinstance(node, ast.ClassDef) else "function" if name else "statement"
        where = f"{kind} {name}" if name else f"{kind} at line {node.lineno}"
        units.append(_Unit(f"{label}: {where}", body, False))
    return units, skipped


def _public_names(path: Path) -> set[str]:
    try:
        tree = ast.parse(path.read_text(encoding="utf-8"))
    except (OSError, SyntaxError, UnicodeDecodeError):
        return set()
    return {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))}


def _private_units(assignment: Assignment, notes: list[str]) -> list[_Unit]:
    units: list[_Unit] = []
    published: set[str] = set()
    if assignment.solution_notebook is not None:
        solution = _read(assignment.solution_notebook)
        units += _solution_units(solution)
        for cell in make_template(solution).cells:
            published.update(_lines(_cell_text(cell)))
    hidden_functions = {c.function for c in assignment.checks if c.hidden}
    if assignment.hidden_checks_file is not None:
        shared = _public_names(assignment.public_checks_file) - hidden_functions
        found, skipped = _code_units(assignment.hidden_checks_file, "hidden_checks.py", shared)
        units += found
        if skipped:
            notes.append("Helpers defined in both checks.py and hidden_checks.py are treated as public: "
                         + ", ".join(sorted(skipped)) + ".")
    if assignment.reference_file is not None:
        units += _code_units(assignment.reference_file, "reference.py", set())[0]
    cleaned = []
    for unit in units:
        keep = tuple(dict.fromkeys(x for x in unit.lines if x not in published and not _trivial(x)))
        if keep:
            cleaned.append(_Unit(unit.origin, keep, unit.strict))
    return cleaned


def _read(path: Path) -> nbformat.NotebookNode:
    try:
        return read_notebook(path)[0]
    except NotebookError as exc:
        raise ConfigError(f"{path}: {exc.message}") from exc


# --------------------------------------------------------------------- equivalent code


def _notebook_code(nb: nbformat.NotebookNode) -> str:
    """The notebook's code cells as one module (magics and shell escapes left out)."""
    parts = []
    for cell in code_cells(nb):
        parts.append("\n".join(line for line in cell.source.splitlines() if not line.lstrip().startswith(("%", "!"))))
    return "\n\n".join(parts)


def _course_assignments(assignment: Assignment, notes: list[str]) -> list[Assignment]:
    """This assignment and its siblings in the course (their answers must not leak through it either)."""
    found = [assignment]
    folder = assignment.public_dir.parent
    for public in sorted(p for p in folder.iterdir() if (p / "assignment.toml").is_file()) if folder.is_dir() else []:
        if public.name == assignment.name:
            continue
        try:
            found.append(load_assignment(public, assignment.private_dir.parent / public.name))
        except GraderError as exc:
            notes.append(f"{public.name} could not be loaded, so its private material was not compared: {exc}")
    return found


def _published_units(assignment: Assignment) -> dict[str, set[object]]:
    """Functions the assignment publishes anyway (its template and public modules), by name: sources and forms."""
    units: list[code_likeness.CodeUnit] = []
    if assignment.template_notebook.is_file():
        units += code_likeness.units_of(_notebook_code(_read(assignment.template_notebook)), "template")
    for path in sorted(assignment.public_dir.rglob("*.py")):
        units += code_likeness.units_of(path.read_text(encoding="utf-8", errors="replace"), path.name)
    published: dict[str, set[object]] = {}
    for u in units:
        published.setdefault(u.name, set()).update({_norm(u.source), u.body})
    return published


def _private_code(assignments: list[Assignment], root: Path) -> list[code_likeness.CodeUnit]:
    """Every function of the course's answers: the reference implementations and the solution notebooks.

    (Hidden checks are searched line by line; their helpers are plumbing, not answers.)
    """
    units: list[code_likeness.CodeUnit] = []
    for a in assignments:
        published = _published_units(a)
        found: list[code_likeness.CodeUnit] = []
        if a.reference_file is not None:
            found += code_likeness.units_of(a.reference_file.read_text(encoding="utf-8"), _rel(a.reference_file, root))
        if a.solution_notebook is not None:
            found += code_likeness.units_of(_notebook_code(_read(a.solution_notebook)), _rel(a.solution_notebook, root))
        # A function the template or the public code publishes as it is (an instructor cell, a helper shared on
        # purpose) is no answer.
        units += [u for u in found if not ({_norm(u.source), u.body} & published.get(u.name, set()))]
    return units


def _rel(path: Path, root: Path) -> str:
    try:
        return path.relative_to(root).as_posix()
    except ValueError:
        return str(path)


def _equivalent_code(assignment: Assignment, bundle_dir: Path, notes: list[str]) -> list[LeakFinding]:
    root = assignment.private_dir.parent.parent
    private = _private_code(_course_assignments(assignment, notes), root)
    leaks = []
    for path in sorted(Path(bundle_dir).rglob("*")):
        rel = path.relative_to(bundle_dir).as_posix()
        if not path.is_file() or rel.startswith(WHEELS_DIR + "/"):
            continue
        if path.suffix == ".py":
            source = path.read_text(encoding="utf-8", errors="replace")
        elif path.suffix == ".ipynb":
            try:
                source = _notebook_code(read_notebook(path)[0])
            except NotebookError:
                continue
        else:
            continue
        for match in code_likeness.find_alike(code_likeness.units_of(source, rel), private):
            first = match.public.source.splitlines()[0].strip() if match.public.source else match.public.name
            line = match.public.line if path.suffix == ".py" else 0
            finding = LeakFinding(rel, line, first[:120], f"{match.private.origin}: equivalent code "
                                  f"({match.ratio:.0%} alike)", detail=match.describe())
            own = match.private.origin.startswith(_rel(assignment.private_dir, root) + "/")
            if path.suffix == ".ipynb" and not own:
                # The template's instructor cells are course content the instructor publishes with this
                # assignment; that they resemble another assignment's answer is theirs to weigh (release order).
                notes.append(f"The template's {match.public.origin.split(': ', 1)[-1]} resembles another "
                             f"assignment's answer, {match.private.origin} ({match.ratio:.0%} alike): release this "
                             "bundle only after that assignment's deadline.")
                continue
            leaks.append(finding)
    return leaks


# --------------------------------------------------------------------- searching the bundle


def _file_lines(path: Path) -> list[str] | None:
    """The searchable lines of a bundle file, or ``None`` for a binary file."""
    data = path.read_bytes()
    if path.suffix == ".ipynb":
        try:
            nb = json.loads(data)
            out: list[str] = []
            for cell in nb.get("cells", []):
                out += _lines(_cell_text(cell))
                for output in cell.get("outputs", []) or []:
                    for value in [output.get("text", ""), *(output.get("data") or {}).values()]:
                        out += _lines("".join(value) if isinstance(value, list) else str(value))
            out += _lines(json.dumps(nb.get("metadata", {}), indent=1))
            return out
        except (ValueError, AttributeError):
            pass
    if b"\0" in data[:8192]:
        return None
    return _lines(data.decode("utf-8", errors="replace"))


def find_leaks(assignment: Assignment, bundle_dir: Path) -> tuple[list[LeakFinding], list[str]]:
    """Search every file under ``bundle_dir`` for the assignment's private material.

    Args:
        assignment: The assignment whose solution, hidden checks and reference are private.
        bundle_dir: The folder to search.

    Returns:
        ``(leaks, notes)``: the findings (empty when the bundle is clean) and
        notes on what could not be searched.
    """
    notes: list[str] = []
    units = _private_units(assignment, notes)
    leaks: list[LeakFinding] = []
    for path in sorted(p for p in Path(bundle_dir).rglob("*") if p.is_file()):
        rel = path.relative_to(bundle_dir).as_posix()
        if rel == MARKER_FILE or rel.startswith(WHEELS_DIR + "/"):
            continue  # the wheel is rlgrade itself, which knows nothing of any assignment
        lines = _file_lines(path)
        if lines is None:
            notes.append(f"{rel} is a binary file and was not searched for leaks.")
            continue
        position: dict[str, int] = {}
        for number, line in enumerate(lines, 1):
            position.setdefault(line, number)
            position.setdefault(_code_part(line), number)
        for unit in units:
            # A line also matches without its comment: `x = 4.58  # the answer` leaks as `x = 4.58`.
            hits = [x for x in unit.lines if x in position
                    or (not _trivial(_code_part(x)) and _code_part(x) in position)]
            # Python modules share idioms with the solution (`with torch.no_grad():`): there a region must
            # mostly match; the notebook and data files are held to every single line.
            strict = unit.strict and path.suffix != ".py"
            need = 1 if strict else max(1, math.floor(UNIT_SHARE * len(unit.lines)) + 1)
            if len(hits) >= need:
                first = min(hits, key=lambda x: position.get(x, position.get(_code_part(x), 0)))
                origin = unit.origin if strict else f"{unit.origin} ({len(hits)} of {len(unit.lines)} lines)"
                line_no = position.get(first, position.get(_code_part(first), 0))
                leaks.append(LeakFinding(rel, line_no, lines[line_no - 1][:120], origin))
    leaks += _equivalent_code(assignment, Path(bundle_dir), notes)
    return leaks, notes


# --------------------------------------------------------------------- the bundle


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def uses_module(assignment: Assignment, module: str) -> bool:
    """Whether the assignment's student side needs ``module``: preloaded, or imported by the template or public code."""
    if module in {m.split(".")[0] for m in assignment.preload}:
        return True
    sources = [path.read_text(encoding="utf-8", errors="replace")
               for path in sorted(assignment.public_dir.rglob("*.py"))]
    if assignment.template_notebook.is_file():
        sources.append(_notebook_code(_read(assignment.template_notebook)))
    return any(module in imported_modules(source) for source in sources)


def requirements_text(assignment: Assignment, wheel: WheelInfo) -> str:
    """``requirements.txt``: rlgrade from the bundle's wheel, and the grading environment's versions."""
    minor = ".".join(platform.python_version_tuple()[:2])
    lines = [
        "# pip install -r requirements.txt  (paths in this file are relative to it: run it from any folder)",
        f"# The grading environment's versions: with them you get the grader's results (it runs Python {minor}).",
        f"--find-links {WHEELS_DIR}",
        f"rlgrade=={wheel.version}",
    ]
    for dist in PINNED:
        version = _version(dist)
        # A local label (2.13.0+cpu) names a build, not a version students can ask pip for.
        lines.append(f"{dist}=={version.split('+', 1)[0]}" if version else dist)
    if uses_module(assignment, "torch"):
        lines.append("# The CPU build is all the assignment needs; on Linux, README.md says how to avoid the CUDA one.")
        lines.append(f"torch=={TORCH_VERSION}")
    return "\n".join(lines) + "\n"


def _readme(assignment: Assignment, notebook: str, data: Iterable[str], *, torch: bool) -> str:
    questions = "\n".join(f"| `{q.id}` | {q.title} | {sum(c.points for c in checks):g} |"
                          for q, checks in assignment.questions_with_checks())
    first = assignment.questions[0].id if assignment.questions else "QUESTION"
    data_line = "".join(f"\n- `{d}`: data the notebook reads (keep it next to the notebook)" for d in data)
    minor = ".".join(platform.python_version_tuple()[:2])
    torch_step = f"""
On **Linux**, install the CPU build of torch first (the default one pulls several GB of CUDA libraries
that this assignment does not use); macOS and Windows get a CPU build from plain pip:

    pip install torch=={TORCH_VERSION} --index-url https://download.pytorch.org/whl/cpu
""" if torch else ""
    training = [c for c in assignment.checks if c.kind == "performance" and not c.hidden]
    training_text = f"""
{len(training)} of the public checks train an agent with your functions in the grader's own loop and
evaluate it, as the grader will: they take a while (up to a few minutes on a laptop). While you work,
skip them and get the unit checks in seconds:

    rlgrade check {notebook} --skip-training

and run the full `rlgrade check {notebook}` once your functions pass, before you submit.
""" if training else ""
    return f"""# {assignment.title}

Files:

- `{notebook}`: the assignment. Work in this notebook.{data_line}
- `requirements.txt`: what to install (rlgrade and the versions the grader uses).
- `{WHEELS_DIR}/`: rlgrade itself, the version that grades this assignment (installed by requirements.txt).
- `assignments/{assignment.name}/`: the public checks, for `rlgrade check`. Do not edit them.

## Set up (once)

Use Python {minor} (the grader's) or newer, in a virtual environment:

    python -m venv .venv
    source .venv/bin/activate          # on Windows: .venv\\Scripts\\activate
{torch_step}
    pip install -r requirements.txt jupyterlab
    jupyter lab {notebook}

Keep the notebook in this folder: `rlgrade check` and `check()` find the assignment's checks next to it.

## Check your work

Write your answers where a cell says `# YOUR CODE HERE` and delete the `raise NotImplementedError()`
below it. Then run the public checks, of everything or of one question:

    rlgrade check {notebook}
    rlgrade check {notebook} --question {first}

or, inside the notebook, `from grader import check` and `check("{first}")`.
`rlgrade check` reads the notebook as saved; `check()` in the notebook uses what you have run. Public checks
try simple cases and tell you the expected answer. Hidden checks run when the course grades your submission
and try many more inputs.
{training_text}
| question | | points |
|---|---|---|
{questions}

## Submit

    rlgrade submit {notebook} --student YOUR_ID

runs the notebook from top to bottom in a fresh Python process, as the grader will, and writes
`{assignment.name}-YOUR_ID-submission.zip` next to it: upload that file. Cells tagged `skip-grading` (long
training runs, plots) are not run.

Unfinished work can be submitted: if a cell raises an error (a question still raising
`NotImplementedError`, say), the zip is written anyway and rlgrade lists the cells that failed and the
questions that will lose points. `--strict` refuses instead. The exit status says which happened: 0 the zip
was written, 9 it was written with warnings, 8 nothing was written (the notebook cannot be graded at all:
its Python process died, or it belongs to another assignment), 4 the file is not a notebook.

## On macOS and Windows

Everything above works the same. One difference: on Linux, `rlgrade check` runs your notebook in a
sandbox (user namespaces, as the grader does); on macOS and Windows, and on a Linux without user namespaces,
it runs in a separate plain Python process with your own rights, time limits, and on macOS CPU-time and
file-size limits, but no memory limit and no sandbox. The checks and scores are the same; `rlgrade check`
says which mode it used. The course always grades in the full sandbox.
"""


def _public_files(folder: Path, skip: set[Path]) -> list[Path]:
    """Files of the public folder, without caches, hidden files and ``skip``."""
    found = []
    for path in sorted(folder.rglob("*")):
        parts = path.relative_to(folder).parts
        if any(p.startswith(".") or p == "__pycache__" for p in parts) or path.suffix == ".pyc":
            continue
        if path.is_file() and path.resolve() not in skip:
            found.append(path)
    return found


def _copy(src: Path, dest: Path, files: list[str], root: Path) -> None:
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dest)
    files.append(dest.relative_to(root).as_posix())


def _build(assignment: Assignment, stage: Path, report: ReleaseReport) -> None:
    name = assignment.name
    template = assignment.template_notebook
    if not template.is_file():
        raise ConfigError(f"{template} is missing: generate the template from the solution notebook first")
    notebook = template.name
    _copy(template, stage / notebook, report.files, stage)
    course = stage / "assignments" / name
    # The public folder is public by definition: config, checks and what they load (a harness module, data).
    config = assignment.public_dir / "assignment.toml"
    for path in _public_files(assignment.public_dir, skip={template.resolve(), config.resolve()}):
        _copy(path, course / path.relative_to(assignment.public_dir), report.files, stage)
    (course / "assignment.toml").write_text(public_toml(config.read_text(encoding="utf-8")), encoding="utf-8")
    report.files.append(f"assignments/{name}/assignment.toml")
    if assignment.public_dir not in assignment.public_checks_file.parents:
        _copy(assignment.public_checks_file, course / assignment.public_checks_file.name, report.files, stage)
    for rel in assignment.data_files:
        _copy(assignment.public_dir / rel, stage / rel, report.files, stage)
    wheel = build_wheel(stage / WHEELS_DIR)
    report.files.append(wheel.path.relative_to(stage).as_posix())
    report.wheel_version = wheel.version
    (stage / "requirements.txt").write_text(requirements_text(assignment, wheel), encoding="utf-8")
    torch = uses_module(assignment, "torch")
    (stage / "README.md").write_text(_readme(assignment, notebook, assignment.data_files, torch=torch),
                                     encoding="utf-8")
    report.files += ["requirements.txt", "README.md"]


def _manifest(assignment: Assignment, stage: Path, report: ReleaseReport) -> str:
    digests = {f: hashlib.sha256((stage / f).read_bytes()).hexdigest() for f in sorted(report.files)}
    return json.dumps({"assignment": assignment.name, "version": assignment.version, "rlgrade": report.wheel_version,
                       "released_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
                       "files": digests}, indent=2) + "\n"


def release_assignment(assignment: Assignment, out_dir: Path, *, force: bool = False,
                       students: list[str] | None = None) -> ReleaseReport:
    """Write the student bundle of ``assignment`` to ``out_dir``, refusing one that leaks.

    The bundle is assembled in a temporary folder beside ``out_dir`` and
    searched for private material (see the module docstring); only a clean
    bundle replaces ``out_dir``.

    Args:
        assignment: The assignment to release.
        out_dir: The bundle folder. It must not exist, be empty, or hold an
            earlier release of this assignment (which is replaced).
        force: Replace ``out_dir`` whatever it holds.
        students: Write one notebook per student instead of the common template
            (:mod:`grader.release.student_notebooks`); ``None``: the common template.

    Returns:
        The report: files written and notes (a stale template, files not searched).

    Raises:
        ReleaseLeakError: If a bundle file holds private material; its
            ``report.leaks`` say which file, line and origin. Nothing is written.
        UsageError: If ``out_dir`` holds something other than an earlier release.
        ConfigError: If the template or a checks module is missing or broken.
    """
    out_dir = Path(out_dir).resolve()
    if out_dir.exists() and not force and not _replaceable(out_dir, assignment.name):
        raise UsageError(f"{out_dir} exists and does not hold a release of {assignment.name}; choose an empty or "
                         "new folder (or pass --force to replace it)")
    if out_dir == assignment.public_dir or assignment.public_dir in out_dir.parents \
            or out_dir in assignment.public_dir.parents or assignment.private_dir in (out_dir, *out_dir.parents):
        raise UsageError(f"release into a folder outside the course's assignment folders, not {out_dir}")
    report = ReleaseReport(assignment.name, out_dir)
    if assignment.solution_notebook is not None and assignment.template_notebook.is_file():
        current, diff = template_is_current(assignment.solution_notebook, assignment.template_notebook)
        if not current:
            report.notes.append("The template does not match what the solution notebook generates; regenerate "
                                f"it (rlgrade validate says so too): {diff[:300]}")
    else:
        report.notes.append("No solution notebook: solution regions were not searched for.")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        _build(assignment, stage, report)
        if students is not None:  # per-student notebooks (grader.release.student_notebooks), leak-checked below
            from grader.release.student_notebooks import add_student_notebooks  # noqa: PLC0415 - only per-student releases

            add_student_notebooks(assignment, stage, students, report)
        leaks, notes = find_leaks(assignment, stage)
        report.leaks, report.notes = leaks, report.notes + notes
        if leaks:
            raise ReleaseLeakError(report)
        (stage / MARKER_FILE).write_text(_manifest(assignment, stage, report), encoding="utf-8")
        for path in stage.rglob("*"):
            path.chmod(0o755 if path.is_dir() else 0o644)
        stage.chmod(0o755)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        os.replace(stage, out_dir)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return report


def _replaceable(out_dir: Path, name: str) -> bool:
    if not out_dir.is_dir():
        return False
    if not any(out_dir.iterdir()):
        return True
    try:
        return json.loads((out_dir / MARKER_FILE).read_text(encoding="utf-8")).get("assignment") == name
    except (OSError, ValueError, AttributeError):
        return False
