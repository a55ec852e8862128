"""nbgrader's authoring format, imported as an rlgrade assignment.

An nbgrader *source* notebook marks its cells with ``metadata.nbgrader``
(schema version 3): ``solution`` (an answer cell), ``grade`` with ``points``
(a graded cell), ``locked`` (read-only) and a unique ``grade_id``. Solutions
sit between ``### BEGIN SOLUTION`` and ``### END SOLUTION``; a test cell may
hide part of its tests between ``### BEGIN HIDDEN TESTS`` and ``### END
HIDDEN TESTS``.

:func:`import_nbgrader` turns such a notebook into an rlgrade assignment with
one check per "Autograder tests" cell, and one manual part (graded by TAs with
a rubric, :mod:`grader.manual`) per manually graded answer cell (``grade`` and
``solution``, markdown or code). Each generated check calls
:func:`run_test_cell`, which runs the cell *beside* the student's code (in the
sandboxed student process, through ``ctx.student.run_code``) and scores what
it produced with nbgrader's rules (:func:`score_test_outputs`, the same rules
as ``nbgrader.utils.determine_grade`` in nbgrader 0.9):

1. the cell's outputs are read in order; the first ``error`` output, or the
   first output on ``stderr``, scores **0**;
2. otherwise the first ``execute_result`` (the value of the cell's last
   expression) decides: its ``text/plain`` read as a number ``x`` scores ``x``
   when ``0 <= x <= points`` (so an output of ``0`` scores 0); a number above
   ``points`` is an error (nbgrader refuses to grade the notebook; here the
   check ends with status ``error`` and 0 points); a negative number, text
   that is not a number, or a list of several values scores full points;
3. a cell with neither scores full points.

Such checks are only as trustworthy as the student's code they run next to:
the student's code can redefine ``assert``-relevant names or patch the test's
helpers. Native rlgrade checks, which read the student's results as plain data
in the grader process, are the trusted kind.
"""

from __future__ import annotations

import copy
import hashlib
import json
import re
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import nbformat

from grader.authoring.strip_solutions import make_template, write_template
from grader.checks.nbgrader import (
    _BEGIN_HIDDEN,
    _BEGIN_SOLUTION,
    _END_SOLUTION,
    _TEXT_BEGIN_SOLUTION,
    _TEXT_END_SOLUTION,
    SCHEMA_VERSION,
    _has_line,
    _meta,
    _source,
    is_autograder_test,
    is_grade,
    is_locked,
    is_solution,
)
from grader.core.errors import ConfigError, NotebookError, UsageError
from grader.course.config import NAME_RE, load_assignment
from grader.course.notebook import imported_modules, read_notebook

__all__ = ["NbgraderImport", "import_nbgrader"]

@dataclass(frozen=True)
class NbgraderImport:
    """What :func:`import_nbgrader` wrote."""

    public_dir: Path
    """``assignments/NAME``."""
    private_dir: Path
    """``reference_solutions/NAME``."""
    files: tuple[Path, ...]
    """Every file written."""
    checks: tuple[str, ...]
    """Names of the generated checks, in notebook order."""
    notes: tuple[str, ...] = field(default_factory=tuple)
    """Things the author should know (cells not imported, ...)."""
    manual: tuple[str, ...] = ()
    """Names of the manual parts (manually graded answer cells), in notebook order."""


@dataclass(frozen=True)
class _ManualCell:
    name: str
    grade_id: str
    points: float
    title: str


@dataclass(frozen=True)
class _TestCell:
    check: str
    grade_id: str
    points: float
    source: str
    visible_source: str
    hidden: bool
    title: str


def import_nbgrader(source: Path, name: str, course_root: Path, *, overwrite: bool = False) -> NbgraderImport:
    """Turn an nbgrader source notebook into the rlgrade assignment ``name``.

    Writes ``assignments/NAME/assignment.toml`` (one check per "Autograder
    tests" cell, its points from the cell's metadata; ``hidden`` when the cell
    has hidden tests), ``assignments/NAME/checks.py`` (the visible checks),
    ``reference_solutions/NAME/hidden_checks.py`` (checks of cells with
    hidden tests, which run the tests in full), the solution notebook
    ``reference_solutions/NAME/NAME_solution.ipynb`` (the source notebook,
    test cells included so students see the visible tests; answer cells
    without solution markers are wrapped in them, as nbgrader replaces their
    whole content) and the student template ``assignments/NAME/NAME.ipynb``.

    Args:
        source: The nbgrader source notebook (``source/ps1/problem1.ipynb``).
        name: The assignment's name (an identifier).
        course_root: The course directory (created if missing).
        overwrite: Replace an assignment of that name made by an earlier import.

    Returns:
        The folders, the files and the checks written, and notes.

    Raises:
        UsageError: If the name is not an identifier or the assignment exists.
        ConfigError: If the notebook is not a valid nbgrader source notebook
            (no test cells, missing points, duplicate ``grade_id``, bad markers);
            the message names the cell.
    """
    source, course_root = Path(source), Path(course_root)
    if not NAME_RE.match(name):
        raise UsageError(f"assignment name {name!r} must be an identifier (letters, digits, _; a letter first)")
    try:
        nb, _ = read_notebook(source)
    except NotebookError as exc:
        raise ConfigError(f"nbgrader notebook {source}: {exc.message}") from exc
    public_dir = course_root / "assignments" / name
    private_dir = course_root / "reference_solutions" / name
    for folder in (public_dir, private_dir):
        if folder.exists() and any(folder.iterdir()) and not overwrite:
            raise UsageError(f"{folder} already exists; pick another name or pass overwrite (--force) to replace "
                             "the files an earlier import wrote")

    notes: list[str] = []
    solution_nb = _solution_notebook(nb, name, notes)
    tests = _test_cells(solution_nb, source)
    manual = _manual_cells(solution_nb, source, {t.check.lower() for t in tests}, notes)
    if not tests and not manual:
        raise ConfigError(f"{source} has no nbgrader \"Autograder tests\" cells (code cells with metadata "
                          "nbgrader.grade = true, solution = false and points) and no manually graded answer cells; "
                          "there is nothing to grade")
    title = _notebook_title(solution_nb) or name

    written: list[Path] = []
    created = [d for d in (public_dir, private_dir) if not d.exists()]
    try:
        public_dir.mkdir(parents=True, exist_ok=True)
        private_dir.mkdir(parents=True, exist_ok=True)
        solution_path = private_dir / f"{name}_solution.ipynb"
        _write_text(solution_path, nbformat.writes(solution_nb) + "\n", written)
        template_path = public_dir / f"{name}.ipynb"
        write_template(solution_path, template_path)
        written.append(template_path)
        _write_text(public_dir / "assignment.toml",
                    _toml(name, title, source, tests, manual, preload=_preloadable_imports(solution_nb)), written)
        visible = [t for t in tests if not t.hidden]
        hidden = [t for t in tests if t.hidden]
        _write_text(public_dir / "checks.py", _checks_module(name, source, visible, public=True), written)
        hidden_path = private_dir / "hidden_checks.py"
        if hidden:
            _write_text(hidden_path, _checks_module(name, source, hidden, public=False), written)
        elif hidden_path.exists():
            hidden_path.unlink()
        load_assignment(public_dir, private_dir)  # the generated files must load, or nothing is left behind
    except BaseException:
        for folder in created:
            shutil.rmtree(folder, ignore_errors=True)
        raise
    if tests and not any(t.hidden for t in tests):
        notes.append("No test cell has hidden tests: every check is public.")
    return NbgraderImport(public_dir, private_dir, tuple(written), tuple(t.check for t in tests), tuple(notes),
                          tuple(m.name for m in manual))


def _write_text(path: Path, text: str, written: list[Path]) -> None:
    path.write_text(text, encoding="utf-8", newline="\n")
    written.append(path)


def _solution_notebook(nb: nbformat.NotebookNode, name: str, notes: list[str]) -> nbformat.NotebookNode:
    """The source notebook as an rlgrade solution notebook (a copy)."""
    nb = copy.deepcopy(nb)
    meta = nb.metadata
    meta.setdefault("kernelspec", {"name": "python3", "display_name": "Python 3", "language": "python"})
    rlgrade_meta = meta.get("rlgrade") if isinstance(meta.get("rlgrade"), dict) else {}
    meta["rlgrade"] = {**rlgrade_meta, "assignment": name}
    for index, cell in enumerate(nb.cells):
        nbg = _meta(cell)
        if not nbg:
            continue
        version = nbg.get("schema_version", SCHEMA_VERSION)
        if not isinstance(version, int) or version < SCHEMA_VERSION:
            raise ConfigError(f"cell {index} uses nbgrader metadata schema version {version!r}; rlgrade reads "
                              f"version {SCHEMA_VERSION}: run `nbgrader update` on the notebook first")
        where = f"cell {index} (grade_id {nbg.get('grade_id')!r})"
        if is_solution(cell):
            _wrap_solution(cell)
        if nbg.get("task") is True:
            notes.append(f"{where} is a manually graded task (an answer anywhere in the notebook); rlgrade grades "
                         "answer cells, so it is kept as text and not graded: put an answer cell after it, marked "
                         'with the metadata {"rlgrade": {"manual": NAME}}, and add a [[manual]] part NAME.')
        if is_locked(cell):
            # JupyterLab and Notebook honour these; the grader restores locked cells anyway.
            cell.metadata["editable"] = False
            cell.metadata["deletable"] = False
        if cell.get("cell_type") == "code":
            cell["outputs"] = []
            cell["execution_count"] = None
    return nb


def _wrap_solution(cell: dict[str, Any]) -> None:
    """nbgrader replaces a whole answer cell that has no solution markers: make that explicit."""
    source = _source(cell)
    if cell.get("cell_type") == "code":
        if not _has_line(source, _BEGIN_SOLUTION):
            cell["source"] = f"{_BEGIN_SOLUTION}\n{source.rstrip()}\n{_END_SOLUTION}"
    elif not _has_line(source, _BEGIN_SOLUTION, _TEXT_BEGIN_SOLUTION):
        cell["source"] = f"{_TEXT_BEGIN_SOLUTION}\n{source.rstrip()}\n{_TEXT_END_SOLUTION}"


def _check_name(grade_id: str, taken: set[str]) -> str:
    base = re.sub(r"[^A-Za-z0-9_]+", "_", grade_id).strip("_") or "test"
    if not base[0].isalpha():
        base = "test_" + base
    base = base[:60]
    candidate, n = base, 2
    while candidate.lower() in taken:
        candidate = f"{base[:57]}_{n}"
        n += 1
    taken.add(candidate.lower())
    return candidate


def _test_cells(nb: nbformat.NotebookNode, source_path: Path) -> list[_TestCell]:
    tests: list[_TestCell] = []
    taken: set[str] = set()
    grade_ids: dict[str, int] = {}
    heading = ""
    for index, cell in enumerate(nb.cells):
        if cell.get("cell_type") == "markdown":
            heading = _first_heading(_source(cell)) or heading
        grade_id = str(_meta(cell).get("grade_id") or "")
        if grade_id:
            if grade_id in grade_ids:
                raise ConfigError(f"{source_path}: cells {grade_ids[grade_id]} and {index} share the nbgrader "
                                  f"grade_id {grade_id!r}; grade ids must be unique")
            grade_ids[grade_id] = index
        if not is_autograder_test(cell):
            continue
        points = _meta(cell).get("points")
        if isinstance(points, str):
            try:
                points = float(points)
            except ValueError:
                points = None
        if isinstance(points, bool) or not isinstance(points, (int, float)) or points < 0:
            raise ConfigError(f"{source_path}: test cell {index} (grade_id {grade_id!r}) needs nbgrader points "
                              f"(a number >= 0), got {points!r}")
        grade_id = grade_id or str(cell.get("id") or f"cell_{index}")
        text = _source(cell)
        # make_template parses the markers (and rejects malformed ones, naming the line).
        one_cell = {"cells": [copy.deepcopy(dict(cell))], "metadata": {}, "nbformat": 4,
                    "nbformat_minor": nb.get("nbformat_minor", 5)}
        visible = make_template(nbformat.from_dict(one_cell))
        visible_source = _source(visible.cells[0])
        check = _check_name(grade_id, taken)
        title = f"{heading} ({grade_id})" if heading else grade_id
        tests.append(_TestCell(check, grade_id, float(points), text, visible_source,
                               _has_line(text, _BEGIN_HIDDEN), title))
    return tests


def _manual_cells(nb: nbformat.NotebookNode, source_path: Path, taken: set[str],
                  notes: list[str]) -> list[_ManualCell]:
    """nbgrader's manually graded answer cells (``grade`` and ``solution``), marked as rlgrade manual parts."""
    cells: list[_ManualCell] = []
    heading = ""
    for index, cell in enumerate(nb.cells):
        if cell.get("cell_type") == "markdown" and not is_solution(cell):
            heading = _first_heading(_source(cell)) or heading
        if not (is_grade(cell) and is_solution(cell)):
            continue
        meta = _meta(cell)
        grade_id = str(meta.get("grade_id") or cell.get("id") or f"cell_{index}")
        points = meta.get("points")
        if isinstance(points, str):
            try:
                points = float(points)
            except ValueError:
                points = None
        if isinstance(points, bool) or not isinstance(points, (int, float)) or points <= 0:
            raise ConfigError(f"{source_path}: manually graded cell {index} (grade_id {grade_id!r}) needs nbgrader "
                              f"points (a number > 0), got {points!r}")
        name = _check_name(grade_id, taken)
        rlgrade_meta = cell.metadata.get("rlgrade") if isinstance(cell.metadata.get("rlgrade"), dict) else {}
        cell.metadata["rlgrade"] = {**rlgrade_meta, "manual": name}
        title = f"{heading} ({grade_id})" if heading else grade_id
        cells.append(_ManualCell(name, grade_id, float(points), title))
        notes.append(f"cell {index} (grade_id {grade_id!r}) is manually graded in nbgrader: imported as the manual "
                     f"part {name} ({float(points):g} points), graded by TAs with a rubric (one item, \"Correct and "
                     "complete\", to refine in assignment.toml or the portal).")
    return cells


def _first_heading(text: str) -> str:
    for line in text.split("\n"):
        stripped = line.strip()
        if stripped.startswith("#"):
            return stripped.lstrip("#").strip()
    return ""


def _notebook_title(nb: nbformat.NotebookNode) -> str:
    for cell in nb.cells:
        if cell.get("cell_type") == "markdown":
            heading = _first_heading(_source(cell))
            if heading:
                return heading
    return ""


def _toml_str(text: str) -> str:
    # A JSON string is a valid TOML basic string.
    return json.dumps(text, ensure_ascii=False)


PRELOADABLE = ("numpy", "scipy", "pandas", "matplotlib", "sklearn", "torch", "gymnasium")
"""Libraries worth importing once in the sandbox's zygote (tenths of a second each) when a notebook uses them."""


def _preloadable_imports(nb: Any) -> list[str]:
    """The :data:`PRELOADABLE` libraries the notebook's code cells import, in that order."""
    found = set().union(*(imported_modules(_source(cell)) for cell in nb.cells if cell.cell_type == "code"))
    return [name for name in PRELOADABLE if name in found]


def _toml(name: str, title: str, source: Path, tests: Sequence[_TestCell], manual: Sequence[_ManualCell] = (),
          *, preload: Sequence[str] = ("numpy",)) -> str:
    seed = int(hashlib.sha256(name.encode()).hexdigest()[:7], 16)
    lines = [
        f"# Imported from the nbgrader notebook {source.name} by `rlgrade import-nbgrader`.",
        "# One check per nbgrader \"Autograder tests\" cell; a cell with hidden tests is a hidden check.",
        "# These checks run the test cells beside the student's code (see docs/authoring.md): native",
        "# rlgrade checks are the trusted kind. Bump `version` whenever checks or points change.",
        "",
        f"title = {_toml_str(title)}",
        'version = "1"',
        f"seed = {seed}",
        "# Imported once before any submission runs (each then starts warm): the libraries the notebook imports.",
        "# random, numpy and torch are seeded either way, also when a cell imports them itself.",
        f"preload = {json.dumps(list(preload))}",
        "",
        "[limits]",
        "cell_timeout_s = 60",
        "check_timeout_s = 60",
    ]
    for t in tests:
        lines += ["", "[[questions]]", f"id = {_toml_str(t.check)}", f"title = {_toml_str(t.title)}"]
    for m in manual:
        lines += ["", "[[questions]]", f"id = {_toml_str(m.name)}", f"title = {_toml_str(m.title)}"]
    for t in tests:
        kind = "hidden" if t.hidden else "visible"
        lines += [
            "", "[[checks]]", f"name = {_toml_str(t.check)}", f"question = {_toml_str(t.check)}",
            f"points = {t.points:g}", f'visibility = "{kind}"', f"function = {_toml_str('check_' + t.check)}",
            f"description = {_toml_str(f'nbgrader test cell {t.grade_id}')}",
        ]
    if manual:
        lines += ["", "# Manually graded answer cells: graded by TAs with a rubric (docs/manual_grading.md). Each",
                  "# answer cell carries the metadata {\"rlgrade\": {\"manual\": NAME}} in the solution notebook",
                  "# and the template."]
    for m in manual:
        lines += [
            "", "[[manual]]", f"name = {_toml_str(m.name)}", f"question = {_toml_str(m.name)}",
            f"points = {m.points:g}",
            'scoring = "positive"', f"description = {_toml_str(f'nbgrader manually graded cell {m.grade_id}')}",
            "", "[[manual.rubric]]", 'description = "Correct and complete"', f"points = {m.points:g}",
        ]
    return "\n".join(lines) + "\n"


def _py_literal(text: str) -> str:
    """A readable Python literal for a cell's source."""
    if "'''" not in text and "\\" not in text and not text.endswith("'"):
        return "'''\\\n" + text + "'''"
    return repr(text)


def _checks_module(name: str, source: Path, tests: Sequence[_TestCell], *, public: bool) -> str:
    if public:
        doc = [
            f'"""Public checks of {name}, generated from the nbgrader notebook {source.name}.',
            "",
            "Students can read and run them. Each check runs one nbgrader \"Autograder tests\" cell beside",
            "the student's code (``grader.authoring.nbgrader_import.run_test_cell``) and scores it by nbgrader's",
            "rules. Such a check is only as trustworthy as the code it runs next to: native rlgrade",
            "checks are the trusted kind. Regenerate this file with `rlgrade import-nbgrader` rather",
            "than editing it.",
            '"""',
        ]
    else:
        # Worded apart from checks.py on purpose: the release's leak check compares the two.
        doc = [
            f'"""Hidden checks of {name} (private: never published), from nbgrader notebook {source.name}.',
            "",
            "One per test cell with hidden tests: it runs the whole cell, hidden tests included, in the",
            "student's process. Written by `rlgrade import-nbgrader`; run that again instead of editing.",
            '"""',
        ]
    lines = [
        *doc,
        "",
        "from __future__ import annotations",
        "",
        "from grader.checks import CheckContext, Partial",
        "from grader.checks.nbgrader import run_test_cell",
    ]
    for t in tests:
        constant = "CELL_" + t.check.upper()
        code = t.visible_source if public else t.source
        lines += [
            "", "",
            f"# nbgrader cell {t.grade_id!r}, {t.points:g} points" + (", with its hidden tests" if t.hidden else ""),
            f"{constant} = {_py_literal(code)}",
            "", "",
            f"def check_{t.check}(ctx: CheckContext) -> Partial | None:",
            f'    """nbgrader test cell {t.grade_id!r} ({t.points:g} points)."""',
            f"    return run_test_cell(ctx, {constant})",
        ]
    return "\n".join(lines) + "\n"
