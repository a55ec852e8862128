"""The student's side: check a notebook against the public checks before submitting."""

from __future__ import annotations

import html
import json
import os
import time
from pathlib import Path
from typing import Any

from grader.boundary.local import LocalStudent
from grader.checks.context import CheckContext
from grader.core.errors import GraderError, UsageError
from grader.core.results import CheckResult, SubmissionResult
from grader.core.seeding import SeedPlan
from grader.course.config import Assignment, Course, find_course, load_assignment
from grader.course.notebook import read_notebook
from grader.course.parameters import Parameters, UnknownParameters, notebook_parameters
from grader.engine.check_modules import load_checks
from grader.engine.check_run import run_check
from grader.engine.grading import AssignmentGrader


def infer_assignment(path: Path, course: Course) -> str:
    """The assignment a notebook belongs to: its metadata, else its file name."""
    names = course.assignment_names()
    try:
        meta = json.loads(path.read_text(encoding="utf-8")).get("metadata", {})
        name = meta.get("rlgrade", {}).get("assignment")
        if name in names:
            return str(name)
    except (OSError, ValueError, AttributeError):
        pass
    # Longest name first: "a1_math_alice" belongs to a1_math, not to a1.
    for name in sorted(names, key=len, reverse=True):
        if path.stem == name or path.stem.startswith(name):
            return name
    raise UsageError(f"cannot tell which assignment {path.name} belongs to; pass --assignment NAME "
                     f"(one of: {', '.join(names) or 'none'})")


HIDDEN_CHECKS_NOTE = "Hidden checks run when the course grades your submission."


def public_checks(spec: Any, *, question: str | None = None, skip_training: bool = False) -> set[str]:
    """Names of the public checks to run: all, one question's (or one check), without the training ones."""
    chosen = [c for c in spec.checks if not c.hidden]
    if question:
        chosen = [c for c in chosen if question in (c.question, c.name)]
        if not chosen:
            raise UsageError(f"{spec.name} has no question or public check {question!r}; questions: "
                             + ", ".join(q.id for q in spec.questions))
    if skip_training:
        chosen = [c for c in chosen if c.kind != "performance"]
    return {c.name for c in chosen}


def check_notebook(path: Path, course: Course, *, assignment: str | None = None, question: str | None = None,
                   skip_training: bool = False, on_event: Any = None) -> SubmissionResult:
    """Run the public checks (optionally of one question) on a notebook file.

    Args:
        path: the notebook, as saved.
        course: the course (for a student, the downloaded bundle).
        assignment: its name (default: from the notebook).
        question: only the checks of this question (or this one check).
        skip_training: leave out the checks that train an agent (``kind = "performance"``).
        on_event: progress callback (see :meth:`AssignmentGrader.grade_file`).
    """
    if not path.is_file():
        raise UsageError(f"no such notebook: {path}")
    spec = course.load(assignment or infer_assignment(path, course))
    only = public_checks(spec, question=question, skip_training=skip_training)
    # Written answers are listed too (pending: a TA grades them), so a student sees their answer cell was found.
    only |= {m.name for m in spec.manual if not question or question in (m.question, m.name)}
    with AssignmentGrader(spec, hidden=False, require_isolation=False, only=only) as grader:
        return grader.grade_file(path, path.stem, on_event=on_event)


# --------------------------------------------------------------------- inside a notebook


class CheckReport:
    """The outcome of :func:`grader.check`: a table as HTML in Jupyter, as text elsewhere."""

    def __init__(self, assignment: str, results: list[CheckResult]) -> None:
        self.assignment = assignment
        self.results = results

    @property
    def passed(self) -> bool:
        return all(r.status == "passed" for r in self.results)

    def __repr__(self) -> str:
        width = max([len(r.name) for r in self.results] + [5])
        lines = [f"Public checks of {self.assignment}:"]
        for r in self.results:
            mark = "PASS" if r.status == "passed" else r.status.upper()
            lines.append(f"  {r.name:<{width}}  {mark:<7} {r.score:g}/{r.max_score:g}")
            if r.output and r.status != "passed":
                lines.extend("      " + line for line in r.output.splitlines()[:12])
        passed = sum(r.status == "passed" for r in self.results)
        lines.append(f"{passed} of {len(self.results)} passed. {HIDDEN_CHECKS_NOTE}")
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        colours = {"passed": "#1a7f37", "failed": "#cf222e", "error": "#8250df", "timeout": "#9a6700"}
        rows = "".join(
            f"<tr><td><code>{html.escape(r.name)}</code></td>"
            f"<td style='color:{colours.get(r.status, '#57606a')};font-weight:bold'>{html.escape(r.status)}</td>"
            f"<td>{r.score:g}/{r.max_score:g}</td>"
            f"<td><pre style='white-space:pre-wrap;margin:0'>{html.escape(r.output)}</pre></td></tr>"
            for r in self.results)
        passed = sum(r.status == "passed" for r in self.results)
        return (f"<div><b>Public checks of {html.escape(self.assignment)}</b>: {passed} of {len(self.results)} "
                "passed<table><tr><th>check</th><th>status</th><th>points</th><th>message</th></tr>"
                f"{rows}</table><small>{html.escape(HIDDEN_CHECKS_NOTE)}</small></div>")


def _assignment_for_kernel(course: Course | None, assignment: str | None, question: str | None) -> Assignment:
    """Find the assignment from an explicit name, a bundle folder, or the question's name."""

    here = Path.cwd()
    if assignment is None and (here / "assignment.toml").is_file():
        return load_assignment(here, here / "__no_private__")
    course = course or find_course()
    if assignment:
        return course.load(assignment)
    matches = []
    for name in course.assignment_names():
        spec = course.load(name)
        if question is None or any(question in (c.question, c.name) for c in spec.checks):
            matches.append(spec)
    if len(matches) == 1:
        return matches[0]
    raise UsageError("cannot tell which assignment this is; call check(question, assignment='NAME')")


def check_in_notebook(question: str | None = None, notebook: str | None = None, *,
                      assignment: str | None = None, course: Course | None = None) -> CheckReport:
    """Run public checks against the live names of the running notebook (``from grader import check``).

    Runs in the student's own kernel: it is their code on their machine, so
    nothing needs protecting, and it sees the current state without saving.
    ``notebook`` (a saved file) grades that file instead, in a sandbox where
    available.
    """

    if notebook is not None:
        result = check_notebook(Path(notebook), course or _course_default(), assignment=assignment,
                                question=question)
        return CheckReport(result.assignment, [t for t in result.tests if not t.manual])
    try:
        from IPython import get_ipython  # noqa: PLC0415 - only inside a kernel

        shell = get_ipython()
    except ImportError:
        shell = None
    if shell is None:
        raise UsageError("check() runs inside a notebook; in a terminal use: rlgrade check NOTEBOOK")
    spec = _assignment_for_kernel(course, assignment, question)
    checks = load_checks(spec, hidden=False)
    proxy = LocalStudent(shell.user_ns)
    plan = SeedPlan(spec.seed, spec.name, "local")
    variant = _kernel_parameters(spec, shell.user_ns)
    results = []
    for c in spec.checks:
        if c.hidden or (question and question not in (c.question, c.name)):
            continue
        ctx = CheckContext.of(spec, c, proxy, plan.check(c.name),
                              deadline=time.monotonic() + (c.timeout_s or spec.limits.check_timeout_s), variant=variant)
        results.append(run_check(c, checks.functions[c.name], ctx))
    if not results:
        raise UsageError(f"{spec.name} has no public checks for {question!r}")
    return CheckReport(spec.name, results)


def _kernel_parameters(spec: Any, user_ns: dict[str, Any]) -> Any:
    """The per-student parameters of the notebook being edited, read from its file's metadata.

    The kernel does not know its notebook's file: Jupyter names it in ``JPY_SESSION_NAME`` (and
    ipykernel in ``__session__``, VS Code in ``__vsc_ipynb_file__``); otherwise the notebooks of the
    working folder that belong to the assignment are read, and used if they all hold the same parameters.
    """

    if spec.parameters is None:
        return Parameters({})
    named = [os.environ.get("JPY_SESSION_NAME"), user_ns.get("__session__"), user_ns.get("__vsc_ipynb_file__")]
    files = [Path(n) for n in named if isinstance(n, str) and n.endswith(".ipynb") and Path(n).is_file()]
    candidates = files[:1] or sorted(Path.cwd().glob("*.ipynb"))
    found: dict[str, Any] = {}
    for path in candidates:
        try:
            nb, _ = read_notebook(path)
        except GraderError:
            continue
        if (nb.metadata.get("rlgrade") or {}).get("assignment") not in (None, spec.name):
            continue
        mine = notebook_parameters(nb)
        if mine is not None:
            found.setdefault(mine.id, mine)
    if len(found) == 1:
        return next(iter(found.values()))
    why = ("this kernel could not tell which notebook file it runs" if not found else
           "several notebooks in this folder hold different parameters")
    return UnknownParameters(why)


def _course_default() -> Course:
    return find_course()
