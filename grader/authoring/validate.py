"""``rlgrade validate``: an assignment is valid when its checks tell right from wrong.

The solution notebook must get full marks, the blank template must get 0
without a single grader error, grading either twice must give identical
results, and the committed template must match the solution it comes from.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

from grader.authoring.strip_solutions import template_is_current
from grader.boundary.local import LocalStudent, namespace_of_notebook
from grader.checks.context import CheckContext
from grader.core.results import SubmissionResult
from grader.core.seeding import SeedPlan
from grader.course.config import Assignment
from grader.course.notebook import read_notebook
from grader.course.parameters import ParameterSource, default_parameters
from grader.course.per_student import render_parameters
from grader.engine.check_modules import load_checks
from grader.engine.check_run import run_check
from grader.engine.grading import AssignmentGrader


class _Console(Protocol):
    """Where a sweep reports its progress: a ``rich.console.Console``, or anything with its ``print``."""

    def print(self, *objects: Any, **kwargs: Any) -> None: ...


@dataclass(frozen=True)
class ValidationItem:
    """One requirement and whether it holds."""

    name: str
    ok: bool
    details: str = ""
    figures: dict[str, Any] | None = field(default=None, compare=False)
    """For a seed sweep: the check's figures over the seeds (:class:`SweepFigures` as a dict)."""


@dataclass(frozen=True)
class SweepFigures:
    """What a seed sweep measured for one performance check: what choosing its thresholds needs."""

    check: str
    seeds: int
    full_marks: int
    """Runs that earned every point (with the retry)."""
    first_attempt_full: int
    """Runs whose first attempt alone earned every point."""
    retries: int
    timeouts: int
    graded: tuple[float, float, float] | None
    """Min, median and max of the graded value (the better attempt's evaluation mean)."""
    first: tuple[float, float, float] | None
    """The same for every first attempt: what the retry is there to rescue."""
    top_threshold: float | None
    lowest_margin: float | None
    """The smallest (first-attempt value minus the top threshold) over the seeds."""
    lowest_margin_in_se: float | None
    """That margin in standard errors of its evaluation mean."""
    max_seconds: float

    def line(self) -> str:
        def mmm(v: tuple[float, float, float] | None) -> str:
            return "-" if v is None else f"{v[0]:.3g} / {v[1]:.3g} / {v[2]:.3g}"

        margin = "-" if self.lowest_margin is None else f"{self.lowest_margin:+.3g}" + (
            f" ({self.lowest_margin_in_se:+.1f} SE)" if self.lowest_margin_in_se is not None else "")
        return (f"{self.full_marks}/{self.seeds} full marks ({self.first_attempt_full} at the first attempt, "
                f"{self.retries} retried, {self.timeouts} timed out); graded value min/median/max {mmm(self.graded)}; "
                f"first attempts {mmm(self.first)}; top threshold {self.top_threshold:g}, lowest first-attempt "
                f"margin {margin}; {self.max_seconds:.1f} s per check at most"
                if self.top_threshold is not None else
                f"{self.full_marks}/{self.seeds} full marks; {self.max_seconds:.1f} s per check at most")


@dataclass
class ValidationReport:
    """All requirements checked for one assignment."""

    assignment: str
    items: list[ValidationItem] = field(default_factory=list)
    results: dict[str, SubmissionResult] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return bool(self.items) and all(i.ok for i in self.items)


def _not_passed(result: SubmissionResult) -> str:
    bad = [f"{t.name} ({t.status})" for t in result.tests if t.status != "passed" and not t.manual]
    return ", ".join(bad[:8]) + (" ..." if len(bad) > 8 else "")


def _answer_cells_item(assignment: Assignment, sol: SubmissionResult, tpl: SubmissionResult) -> ValidationItem:
    """Every manual part has its answer cell in the solution (written) and in the template (blank)."""
    problems = []
    for part in assignment.manual:
        for label, result, blank in (("solution", sol, False), ("template", tpl, True)):
            entry = next((t for t in result.tests if t.name == part.name), None)
            answer = (entry.details.get("answer") or {}) if entry is not None else {}
            if not answer.get("found"):
                problems.append(f"{part.name}: no answer cell in the {label} (mark one with the metadata "
                                f'{{"rlgrade": {{"manual": "{part.name}"}}}})')
            elif bool(answer.get("blank")) != blank:
                problems.append(f"{part.name}: the {label}'s answer cell is {'not ' if blank else ''}blank")
    return ValidationItem("every manual part has its answer cell", not problems, "; ".join(problems))


def validate_assignment(assignment: Assignment, *, require_isolation: bool = True) -> ValidationReport:
    """Grade the solution and the template twice each and check the four requirements."""
    report = ValidationReport(assignment.name)
    solution = assignment.solution_notebook
    template = assignment.template_notebook
    if solution is None:
        report.items.append(ValidationItem("solution notebook exists", False,
                                           f"no solution notebook in {assignment.private_dir}"))
        return report
    if not template.is_file():
        report.items.append(ValidationItem("template exists", False, f"{template} is missing"))
        return report
    current, diff = template_is_current(solution, template)
    report.items.append(ValidationItem("template matches the solution", current,
                                       "" if current else f"regenerate it: {diff[:300]}"))
    with AssignmentGrader(assignment, forbidden=(), require_isolation=require_isolation) as grader:
        runs = {name: [grader.grade_file(Path(path), name) for _ in range(2)]
                for name, path in (("solution", solution), ("template", template))}
    sol, tpl = runs["solution"][0], runs["template"][0]
    report.results = {"solution": sol, "template": tpl}
    # Manual parts are graded by TAs: the solution's automatic checks must give all of their points.
    auto = round(sol.max_score - sol.pending_points, 6)
    report.items.append(ValidationItem(
        "solution gets full marks", sol.status == "graded" and sol.score == auto and sol.max_score > 0,
        f"{sol.score:g}/{auto:g}" + (f"; not passed: {_not_passed(sol)}" if sol.score != auto else "")
        + (f" (+{sol.pending_points:g} for TAs)" if sol.pending_points else "")
        + (f"; {sol.error}" if sol.error else "")))
    if assignment.manual:
        report.items.append(_answer_cells_item(assignment, sol, tpl))
    grader_errors = [t.name for t in tpl.tests if t.status == "error"]
    report.items.append(ValidationItem(
        "template gets 0 without grader errors",
        tpl.status == "graded" and tpl.score == 0 and not grader_errors,
        f"{tpl.score:g}/{tpl.max_score:g}" + (f"; errors in: {', '.join(grader_errors)}" if grader_errors else "")
        + (f"; {tpl.error}" if tpl.error else "")))
    for name, (first, second) in runs.items():
        same = first.comparable() == second.comparable()
        report.items.append(ValidationItem(f"{name} regrade is identical", same,
                                           "" if same else _first_difference(first, second)))
    return report


def _first_difference(a: SubmissionResult, b: SubmissionResult) -> str:
    """What differs between two gradings of one file: the checks whose outcome moved (status, score and the
    start of each output), else the first field that differs."""
    ja, jb = a.comparable(), b.comparable()
    moved = [f"check {ta['name']}: {ta['status']} {ta['score']:g} vs {tb['status']} {tb['score']:g}"
             + (f" ({ta['output'][:120]!r} vs {tb['output'][:120]!r})" if ta["status"] != tb["status"] else "")
             for ta, tb in zip(ja["tests"], jb["tests"], strict=False) if ta != tb]
    if moved:
        return "; ".join(moved)
    for key in ja:
        if ja[key] != jb.get(key):
            return f"{key} differs"
    return "results differ"


def seed_sweep(assignment: Assignment, n_seeds: int, *, console: _Console | None = None) -> list[ValidationItem]:
    """Run the performance checks against the solution over ``n_seeds`` seeds (in process).

    The solution notebook's cells run once in this process (it is the
    instructor's code); each performance check then runs with seeds derived
    from ``sweep-0``, ``sweep-1``, ... as student ids. Reports, per check, the
    pass rate and the spread of the numbers the check recorded (mean returns,
    thresholds), which is what a calibration needs.
    """

    if assignment.solution_notebook is None:
        return [ValidationItem("seed sweep", False, "no solution notebook")]

    checks = load_checks(assignment)
    specs = [c for c in assignment.checks if c.kind == "performance"] or list(assignment.checks)
    namespace = namespace_of_notebook(assignment.solution_notebook)
    variant = default_parameters(assignment)  # what the solution notebook's data cells hold
    items = []
    for spec in specs:
        results = []
        for k in range(n_seeds):
            plan = SeedPlan(assignment.seed, assignment.name, f"sweep-{k}")
            budget = spec.timeout_s or assignment.limits.check_timeout_s
            ctx = CheckContext.of(assignment, spec, LocalStudent(namespace), plan.check(spec.name),
                                  reference=checks.reference, deadline=time.monotonic() + budget, variant=variant)
            started = time.monotonic()
            result = run_check(spec, checks.functions[spec.name], ctx)
            results.append((result, time.monotonic() - started))
            if console is not None:
                console.print(f"  {spec.name} seed {k + 1}/{n_seeds}: {result.status} {result.score:g}/{spec.points:g}")
        figures = sweep_figures(spec, results, statistics)
        items.append(ValidationItem(f"{spec.name}: pass rate over {n_seeds} seeds",
                                    figures.full_marks / n_seeds >= 0.99, figures.line(), asdict(figures)))
    return items


def _attempt_value(attempt: dict[str, Any]) -> tuple[float | None, float | None]:
    evaluation = attempt.get("evaluation") or {}
    mean = evaluation.get("mean_return")
    if mean is None:
        return None, None
    sem = evaluation.get("standard_error")
    if sem is None and evaluation.get("returns"):
        returns = evaluation["returns"]
        sem = statistics.stdev(returns) / len(returns) ** 0.5 if len(returns) > 1 else 0.0
    return float(mean), (float(sem) if sem is not None else None)


def sweep_figures(spec: Any, results: list[tuple[Any, float]], statistics: Any) -> SweepFigures:
    """The figures of one performance check over a sweep's results (nested attempts read as well)."""
    fractions = [r.score / spec.points if spec.points else 1.0 for r, _ in results]
    attempts = [r.details.get("attempts") or [] for r, _ in results]
    top = None
    protocol = getattr(spec, "training", None)
    if protocol is not None:
        top = float(max(protocol.thresholds))
    else:
        tops = [r.details.get("top_threshold") for r, _ in results if r.details.get("top_threshold") is not None]
        top = float(tops[0]) if tops else None
    firsts = [_attempt_value(a[0]) for a in attempts if a]
    graded = []
    for (result, _), runs in zip(results, attempts, strict=True):
        if "graded_mean" in result.details:
            graded.append(float(result.details["graded_mean"]))
        elif runs:
            values = [v for v in (_attempt_value(a)[0] for a in runs) if v is not None]
            if values:
                graded.append(max(values))

    def mmm(values: list[float]) -> tuple[float, float, float] | None:
        return (min(values), statistics.median(values), max(values)) if values else None

    margins = [(v - top, s) for v, s in firsts if v is not None and top is not None]
    low = min(margins, key=lambda m: m[0]) if margins else None
    return SweepFigures(
        check=spec.name, seeds=len(results), full_marks=sum(f >= 1.0 for f in fractions),
        first_attempt_full=sum(1 for a in attempts if a and a[0].get("fraction", 0) >= 1.0),
        retries=sum(len(a) > 1 for a in attempts), timeouts=sum(r.status == "timeout" for r, _ in results),
        graded=mmm(graded), first=mmm([v for v, _ in firsts if v is not None]), top_threshold=top,
        lowest_margin=round(low[0], 4) if low else None,
        lowest_margin_in_se=round(low[0] / low[1], 2) if low and low[1] else None,
        max_seconds=max((s for _, s in results), default=0.0))


def parameter_sweep(assignment: Assignment, n_students: int, *, require_isolation: bool = True,
                    console: _Console | None = None) -> list[ValidationItem]:
    """Grade the solution with the per-student parameters of ``n_students`` students, in the sandbox.

    For pseudo-students ``validate-0``, ``validate-1``, ... the solution notebook
    is rendered with their parameters (as their own notebook would be) and
    graded as theirs, as a submission is: each must get full marks. Reports
    the variants where it does not (their parameters, the checks not passed),
    how many distinct parameter sets were drawn, and whether drawing is
    deterministic.
    """

    import nbformat  # noqa: PLC0415 - nbformat's validator: 0.1 s, only for notebooks


    if assignment.parameters is None:
        return [ValidationItem("per-student parameters", False, f"{assignment.name} declares no [parameters] "
                                                                "in its assignment.toml: there is nothing to vary")]
    if assignment.solution_notebook is None:
        return [ValidationItem("per-student parameters", False, "no solution notebook")]
    source = ParameterSource(assignment)
    solution, _ = read_notebook(assignment.solution_notebook)
    started = time.monotonic()
    failures: list[ValidationItem] = []
    ids: set[str] = set()
    unstable: list[str] = []
    with AssignmentGrader(assignment, require_isolation=require_isolation) as grader:
        for k in range(n_students):
            student = f"validate-{k}"
            parameters = source.draw(student)
            if source.draw(student).as_dict() != parameters.as_dict():
                unstable.append(student)
            ids.add(parameters.id)
            nb = render_parameters(solution, parameters, student=student)
            result = grader.grade_bytes(nbformat.writes(nb).encode("utf-8"), f"solution rendered for {student}",
                                        student)
            automatic = round(result.max_score - result.pending_points, 6)  # manual parts wait for TAs
            if not (result.status == "graded" and result.score == automatic):
                failures.append(ValidationItem(
                    f"solution with the parameters of {student} ({parameters.id})", False,
                    f"{result.score:g}/{automatic:g}; not passed: {_not_passed(result)}"
                    + (f"; {result.error}" if result.error else "") + f"; parameters: {parameters.as_dict()}"))
            if console is not None and ((k + 1) % 50 == 0 or k + 1 == n_students):
                console.print(f"  parameters of {k + 1}/{n_students} students graded, "
                              f"{len(failures)} without full marks ({time.monotonic() - started:.0f} s)")
    elapsed = time.monotonic() - started
    passed = n_students - len(failures)
    items = [ValidationItem(
        f"solution gets full marks with {n_students} students' parameters", not failures and n_students > 0,
        f"{passed}/{n_students} full marks; {len(ids)} distinct parameter sets; {elapsed:.0f} s "
        f"({elapsed / max(n_students, 1):.2f} s per student)")]
    items.append(ValidationItem("parameters are drawn deterministically", not unstable,
                                "" if not unstable else f"drawn twice, different for: {', '.join(unstable[:5])}"))
    return items + failures[:20]
