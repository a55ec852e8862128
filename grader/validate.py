"""``rlgrade validate``: an assignment is valid when its checks tell right from wrong.

The solution notebook must get full marks, the blank template must get 0
without a single grader error, grading either twice must give identical
results, and the committed template must match the solution it comes from.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from grader.config import Assignment
from grader.grading import AssignmentGrader
from grader.results import SubmissionResult
from grader.transforms.strip_solutions import template_is_current


@dataclass(frozen=True)
class ValidationItem:
    """One requirement and whether it holds."""

    name: str
    ok: bool
    details: str = ""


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
    bad = [f"{t.name} ({t.status})" for t in result.tests if t.status != "passed"]
    return ", ".join(bad[:8]) + (" ..." if len(bad) > 8 else "")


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
    report.items.append(ValidationItem(
        "solution gets full marks", sol.status == "graded" and sol.score == sol.max_score and sol.max_score > 0,
        f"{sol.score:g}/{sol.max_score:g}" + (f"; not passed: {_not_passed(sol)}" if sol.score != sol.max_score
                                              else "") + (f"; {sol.error}" if sol.error else "")))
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
    ja, jb = a.comparable(), b.comparable()
    for key in ja:
        if ja[key] != jb.get(key):
            if key == "tests":
                for ta, tb in zip(ja["tests"], jb["tests"], strict=False):
                    if ta != tb:
                        return f"check {ta['name']} differs: {ta['score']} vs {tb['score']}"
            return f"{key} differs"
    return "results differ"


def seed_sweep(assignment: Assignment, n_seeds: int, *, console: object | None = None) -> list[ValidationItem]:
    """Run the performance checks against the solution over ``n_seeds`` seeds (in process).

    The solution notebook's cells run once in this process (it is the
    instructor's code); each performance check then runs with seeds derived
    from ``sweep-0``, ``sweep-1``, ... as student ids. Reports, per check, the
    pass rate and the spread of the numbers the check recorded (mean returns,
    thresholds), which is what a calibration needs.
    """
    import statistics  # noqa: PLC0415
    import time  # noqa: PLC0415

    from grader.checks.context import CheckContext  # noqa: PLC0415
    from grader.grading import load_checks, run_check  # noqa: PLC0415
    from grader.local import LocalStudent, namespace_of_notebook  # noqa: PLC0415
    from grader.seeding import SeedPlan  # noqa: PLC0415

    if assignment.solution_notebook is None:
        return [ValidationItem("seed sweep", False, "no solution notebook")]
    from grader.parameters import default_parameters  # noqa: PLC0415

    checks = load_checks(assignment)
    specs = [c for c in assignment.checks if c.kind == "performance"] or list(assignment.checks)
    namespace = namespace_of_notebook(assignment.solution_notebook)
    variant = default_parameters(assignment)  # what the solution notebook's data cells hold
    items = []
    for spec in specs:
        fractions: list[float] = []
        numbers: dict[str, list[float]] = {}
        for k in range(n_seeds):
            plan = SeedPlan(assignment.seed, assignment.name, f"sweep-{k}")
            budget = spec.timeout_s or assignment.limits.check_timeout_s
            ctx = CheckContext(spec=spec, student=LocalStudent(namespace), seed=plan.check(spec.name),
                               assignment=assignment.name, deadline=time.monotonic() + budget,
                               reference_module=checks.reference if spec.hidden else None, variant=variant)
            result = run_check(spec, checks.functions[spec.name], ctx)
            fractions.append(result.score / spec.points if spec.points else 1.0)
            for key, value in result.details.items():
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    numbers.setdefault(key, []).append(float(value))
            if console is not None:
                console.print(f"  {spec.name} seed {k + 1}/{n_seeds}: {result.status} {result.score:g}/{spec.points:g}")
        passed = sum(f >= 1.0 for f in fractions)
        spread = "; ".join(f"{key} min {min(v):.3g} median {statistics.median(v):.3g} max {max(v):.3g}"
                           for key, v in sorted(numbers.items()))
        items.append(ValidationItem(
            f"{spec.name}: pass rate over {n_seeds} seeds", passed / n_seeds >= 0.99,
            f"{passed}/{n_seeds} full marks, mean fraction {statistics.mean(fractions):.3f}"
            + (f"; {spread}" if spread else "")))
    return items


def parameter_sweep(assignment: Assignment, n_students: int, *, require_isolation: bool = True,
                    console: object | None = None) -> list[ValidationItem]:
    """Grade the solution with the per-student parameters of ``n_students`` students, in the sandbox.

    For pseudo-students ``validate-0``, ``validate-1``, ... the solution notebook
    is rendered with their parameters (as their own notebook would be) and
    graded as theirs, as a submission is: each must get full marks. Reports
    the variants where it does not (their parameters, the checks not passed),
    how many distinct parameter sets were drawn, and whether drawing is
    deterministic.
    """
    import time  # noqa: PLC0415

    import nbformat  # noqa: PLC0415

    from grader.notebook import read_notebook  # noqa: PLC0415
    from grader.parameters import ParameterSource  # noqa: PLC0415
    from grader.transforms.per_student import render_parameters  # noqa: PLC0415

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
            if not (result.status == "graded" and result.score == result.max_score):
                failures.append(ValidationItem(
                    f"solution with the parameters of {student} ({parameters.id})", False,
                    f"{result.score:g}/{result.max_score:g}; not passed: {_not_passed(result)}"
                    + (f"; {result.error}" if result.error else "") + f"; parameters: {parameters.as_dict()}"))
            if console is not None and ((k + 1) % 50 == 0 or k + 1 == n_students):
                console.print(f"  parameters of {k + 1}/{n_students} students graded, "  # type: ignore[attr-defined]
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
