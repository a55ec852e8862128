"""Grading mutants: the assignment's own checks run against each mutated source, in this process.

Each mutant plays the student: the checks run against its names through
:class:`grader.boundary.local.LocalStudent` (hidden checks still compare with the
*original* reference). Only the checks that run the mutated function grade a
mutant, as seen by running the checks on the unmutated code instrumented
(every function records that it ran): unit checks first (all of them once, at
the start); then, for a mutant every unit check let through, the training
(performance) checks that run it, each run on the unmutated code the first
time one is needed. A declared training protocol
only calls the names it requires, so one that cannot reach the mutated code is
never run for it. Three bounds keep it finite: a total time budget, a budget
per check run (``max_check_seconds``) and a cap on the number of mutants.
"""

from __future__ import annotations

import ast
import contextlib
import inspect
import math
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, cast

from grader.authoring.mutants.operators import _collect, _mutated, _order, _Site
from grader.authoring.mutants.report import MutantResult, MutationReport
from grader.authoring.mutants.sources import Source, _quiet, notebook_source, reference_source
from grader.boundary.local import LocalStudent
from grader.checks.context import CheckContext
from grader.core.errors import UsageError
from grader.core.results import CheckResult
from grader.core.seeding import SeedPlan
from grader.course.config import Assignment, CheckSpec
from grader.course.parameters import default_parameters
from grader.engine.check_modules import LoadedChecks, load_checks
from grader.engine.check_run import run_check

__all__ = ["SOURCES", "mutation_report"]

SOURCES = ("reference", "notebook")
"""What can be mutated: ``reference.py``, the solution notebook's answers."""
_STUDENT = "mutant"
"""Student id used to derive the checks' seeds: every mutant sees the same inputs."""
_MIN_MUTANT_TIMEOUT_S = 2.0
_TIMEOUT_FACTOR = 10.0
_MIN_TRAINING_S = 0.5
"""A training check is not started with less time than this left in the budget."""


class _Timeout(BaseException):
    """Raised in the running code when a mutant's time is up (BaseException: student-code wrappers catch Exception)."""


@contextlib.contextmanager
def _alarm(seconds: float | None) -> Iterator[None]:
    """Interrupt the code in the block after ``seconds`` (main thread on POSIX only; otherwise no limit)."""
    usable = (seconds is not None and math.isfinite(seconds) and hasattr(signal, "setitimer")
              and threading.current_thread() is threading.main_thread())
    if not usable:
        yield
        return

    def ring(signum: int, frame: FrameType | None) -> None:
        raise _Timeout

    started = time.monotonic()
    previous = signal.signal(signal.SIGALRM, ring)
    old_delay, old_interval = signal.setitimer(signal.ITIMER_REAL, max(float(seconds or 0), 0.001))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        if old_delay > 0:  # someone else's alarm (pytest-timeout's, say): give it back what is left
            signal.setitimer(signal.ITIMER_REAL, max(old_delay - (time.monotonic() - started), 0.001), old_interval)


@dataclass
class _Baseline:
    result: CheckResult
    duration_s: float
    functions: frozenset[tuple[str, str]]
    """``(filename, qualified name)`` of every function of the source the check ran."""


def _full(result: CheckResult) -> bool:
    return result.status == "passed" and result.score >= result.max_score


@dataclass
class _Session:
    """What grading the mutants of one source needs."""

    assignment: Assignment
    checks: LoadedChecks
    plan: SeedPlan
    source: Source
    report: MutationReport
    max_check_seconds: float | None
    training: list[CheckSpec]
    """The training (performance) checks that may judge mutants."""
    baselines: dict[str, _Baseline] = field(default_factory=dict)
    """Unit checks that pass on the unmutated code, with what they run."""
    trained: dict[str, _Baseline | None] = field(default_factory=dict)
    """Training checks traced so far (``None``: left out)."""
    baseline_ns: dict[str, Any] = field(default_factory=dict)
    """The unmutated names, instrumented: each function adds itself to :attr:`covered` when it runs."""
    covered: set[tuple[str, str]] = field(default_factory=set)
    check_sources: dict[str, str] = field(default_factory=dict)
    """Check name -> its function's source (to attribute uncovered mutants to questions)."""
    reach: dict[str, set[tuple[str, str]]] = field(default_factory=dict)
    """Declared training check -> the top-level definitions its protocol can reach."""
    variant: Any = None
    """Per-student parameters the checks see: the common template's
    (``grader.course.parameters.default_parameters``)."""

    def __post_init__(self) -> None:
        if self.variant is None:
            self.variant = default_parameters(self.assignment)

    def key(self, check: str) -> str:
        """How the report names a check of this source (the notebook's are told apart from the reference's)."""
        return f"{check} (on the {self.source.label})" if self.source.is_notebook else check

    def namespace(self, replaced: dict[int, ast.Module] | None = None, **kwargs: Any) -> dict[str, Any]:
        LocalStudent({}).seed(self.plan.notebook())  # the grader seeds before the notebook runs, so do we
        return self.source.namespace(replaced, **kwargs)

    def run(self, spec: CheckSpec, namespace: dict[str, Any]) -> CheckResult:
        """One check with the namespace as the student, hidden checks comparing with the original reference."""
        budget = spec.timeout_s or self.assignment.limits.check_timeout_s
        ctx = CheckContext.of(self.assignment, spec, LocalStudent(namespace), self.plan.check(spec.name),
                              reference=self.checks.reference, deadline=time.monotonic() + budget,
                              variant=self.variant)
        workdir = self.source.workdir if self.source.is_notebook else None
        # In the sandbox a student's prints and warnings are output; here they must not reach the report.
        with _quiet(), contextlib.chdir(workdir) if workdir else contextlib.nullcontext():
            return run_check(spec, self.checks.functions[spec.name], ctx)

    def trace(self, spec: CheckSpec, limit: float | None, why_slow: str) -> _Baseline | None:
        """Run ``spec`` on the unmutated code, noting what it runs; ``None`` (reason recorded) if it cannot judge."""
        self.covered.clear()
        started = time.monotonic()
        try:
            with _alarm(limit):
                result = self.run(spec, self.baseline_ns)
        except _Timeout:
            self.report.skipped_checks[self.key(spec.name)] = why_slow
            return None
        if not _full(result):
            why = result.output.splitlines()[0] if result.output else result.status
            self.report.baseline_failures[self.key(spec.name)] = f"fails on the unmutated {self.source.label} " \
                                                                 f"({why[:160]})"
            return None
        return _Baseline(result, time.monotonic() - started, frozenset(self.covered))

    def start(self, specs: Sequence[CheckSpec], stop_at: float) -> None:
        """Build the unmutated names and trace every unit check on them (as long as the budget lasts)."""
        self.baseline_ns = self.namespace(covered=self.covered)
        self.report.notes += [f"on the unmutated {self.source.label}: {p}" for p in self.source.problems]
        for spec in specs:
            left = stop_at - time.monotonic()
            if left <= 0:
                self.report.skipped_checks[self.key(spec.name)] = "not run: the time budget was used up"
                continue
            seconds = min(self.max_check_seconds if self.max_check_seconds is not None else math.inf, left)
            why = f"takes more than {seconds:g} s on the unmutated {self.source.label}" \
                if seconds == self.max_check_seconds else "the time budget ran out while it ran"
            baseline = self.trace(spec, seconds, why)
            if baseline is not None:
                self.baselines[spec.name] = baseline

    def could_train(self, spec: CheckSpec, unit: tuple[str, str]) -> bool:
        """Whether a training check may run a top-level definition (a declared protocol only calls what it needs)."""
        if spec.training is None:
            return True  # a training check written in Python: only running it can tell
        if spec.name not in self.reach:
            self.reach[spec.name] = self.source.reachable(tuple(spec.training.required()))
        return unit in self.reach[spec.name]

    def training_baseline(self, spec: CheckSpec, stop_at: float) -> _Baseline | None:
        if spec.name not in self.trained:
            left = stop_at - time.monotonic()
            seconds = self.max_check_seconds if self.max_check_seconds is not None else math.inf
            why = (f"takes more than {seconds:g} s on the unmutated {self.source.label}" if seconds <= left else
                   f"the budget ran out while it ran on the unmutated {self.source.label}")
            baseline = self.trace(spec, min(seconds, left), why) if left > _MIN_TRAINING_S else None
            if baseline is None and left <= _MIN_TRAINING_S:
                self.report.skipped_checks[self.key(spec.name)] = "not run: the time budget was used up"
            self.trained[spec.name] = baseline
            if baseline is not None:
                self.report.training_baselines[self.key(spec.name)] = round(baseline.duration_s, 2)
        return self.trained[spec.name]

    def grade(self, site: _Site[tuple[int, int]], remaining_s: float, mutant_timeout_s: float | None) -> MutantResult:
        """Run the checks that reach the mutated function against the mutant: unit checks, then training."""
        mutation = site.mutation
        piece = self.source.pieces[site.piece[1]]
        here = (piece.filename, mutation.function)
        question_of = {c.name: c.question for c in self.assignment.checks}
        unit_checks = [name for name, b in self.baselines.items() if here in b.functions]
        trainings = [spec for spec in self.training if self.could_train(spec, (piece.filename, mutation.unit))]
        if not unit_checks and not trainings:
            return self._uncovered(mutation, question_of)
        started = time.monotonic()
        stop_at = started + remaining_s
        limit = mutant_timeout_s if mutant_timeout_s is not None else max(
            _MIN_MUTANT_TIMEOUT_S, _TIMEOUT_FACTOR * sum(self.baselines[n].duration_s for n in unit_checks))
        specs = {c.name: c for c in self.assignment.checks}
        killed: list[str] = []
        ran: list[str] = []
        try:
            with _alarm(min(limit, max(remaining_s, 0.001))):
                try:
                    namespace = self.namespace({piece.key: _mutated(piece.tree, site)})
                except Exception as exc:  # a mutant that does not import is reported, not raised
                    return MutantResult(mutation, "error", tuple(dict.fromkeys(question_of[n] for n in unit_checks)),
                                        duration_s=time.monotonic() - started,
                                        detail=f"the mutated module does not import: {type(exc).__name__}: {exc}")
                for name in unit_checks:
                    ran.append(name)
                    if not _full(self.run(specs[name], namespace)):
                        killed.append(name)
        except _Timeout:
            return MutantResult(mutation, "killed" if killed else "timeout",
                                tuple(dict.fromkeys(question_of[n] for n in unit_checks)), tuple(killed), tuple(ran),
                                time.monotonic() - started, detail=f"stopped after {limit:.1f} s")
        if killed:
            return MutantResult(mutation, "killed", tuple(dict.fromkeys(question_of[n] for n in unit_checks)),
                                tuple(killed), tuple(ran), time.monotonic() - started)
        return self._train(mutation, namespace, trainings=trainings, unit_checks=unit_checks, ran=ran, here=here,
                           started=started, stop_at=stop_at, question_of=question_of)

    def _train(self, mutation: Any, namespace: dict[str, Any], *, trainings: list[CheckSpec], unit_checks: list[str],
               ran: list[str], here: tuple[str, str], started: float, stop_at: float,
               question_of: dict[str, str]) -> MutantResult:
        """The training checks that run the mutated code, on a mutant every unit check let through."""
        reaching, unjudged, killed = [], [], []
        traced_s = 0.0
        for spec in trainings:
            t0 = time.monotonic()
            baseline = self.training_baseline(spec, stop_at)
            traced_s += time.monotonic() - t0
            if baseline is None and self.key(spec.name) in self.report.skipped_checks:
                unjudged.append(spec.name)  # too slow to trace: it may well run the mutated code
                continue
            if baseline is None or here not in baseline.functions:
                continue
            reaching.append(spec.name)
            left = stop_at - time.monotonic()
            seconds = min(self.max_check_seconds if self.max_check_seconds is not None else math.inf, left)
            if left <= _MIN_TRAINING_S:
                unjudged.append(spec.name)
                continue
            try:
                with _alarm(seconds):
                    result = self.run(spec, namespace)
            except _Timeout:
                unjudged.append(spec.name)
                continue
            ran.append(spec.name)
            self.report.training_runs[self.key(spec.name)] = self.report.training_runs.get(self.key(spec.name), 0) + 1
            if not _full(result):
                killed.append(spec.name)
                break  # one training check that catches it is enough: each run costs seconds
        questions = tuple(dict.fromkeys(question_of[n] for n in [*unit_checks, *reaching]))
        duration = time.monotonic() - started - traced_s
        if killed:
            return MutantResult(mutation, "killed", questions, tuple(killed), tuple(ran), duration,
                                by_training=True)
        if ran:
            return MutantResult(mutation, "survived", questions, (), tuple(ran), duration, unjudged=tuple(unjudged))
        if unjudged:
            return MutantResult(mutation, "unjudged", questions, (), (), duration, unjudged=tuple(unjudged),
                                detail="only training checks may run it, and they did not fit the budget")
        return self._uncovered(mutation, question_of)

    def _uncovered(self, mutation: Any, question_of: dict[str, str]) -> MutantResult:
        named = tuple(dict.fromkeys(question_of[n] for n, src in self.check_sources.items()
                                    if mutation.unit in src and n in question_of))
        return MutantResult(mutation, "no-coverage", named, detail="no check runs this function")


def _chosen_sources(assignment: Assignment, sources: Sequence[str] | None) -> list[str]:
    """What to mutate: by default ``reference.py``, and the notebook's answers for an RL assignment."""
    if sources is None:
        training = any(c.kind == "performance" for c in assignment.checks)
        chosen = [s for s, wanted in (("reference", assignment.reference_file is not None),
                                      ("notebook", assignment.solution_notebook is not None
                                       and (training or assignment.reference_file is None))) if wanted]
        if not chosen:
            raise UsageError(f"{assignment.name} has no reference.py and no solution notebook in "
                             f"{assignment.private_dir}; mutation testing mutates the reference implementation or "
                             "the solution's answers, so write one first")
        return chosen
    unknown = sorted(set(sources) - set(SOURCES))
    if unknown:
        raise UsageError(f"cannot mutate {', '.join(unknown)}: choose from {', '.join(SOURCES)}")
    if "reference" in sources and assignment.reference_file is None:
        raise UsageError(f"{assignment.name} has no reference.py in {assignment.private_dir}; mutation testing "
                         "mutates the reference implementation, so write one first (or mutate the notebook)")
    if "notebook" in sources and assignment.solution_notebook is None:
        raise UsageError(f"{assignment.name} has no solution notebook in {assignment.private_dir} to mutate")
    return [s for s in SOURCES if s in sources]


def _wanted(site: _Site[Any], functions: set[str]) -> bool:
    m = site.mutation
    return m.unit in functions or m.function in functions or m.function.rsplit(".", 1)[-1] in functions


def mutation_report(assignment: Assignment, *, max_mutants: int | None = None, time_budget_s: float = 300.0,
                    max_check_seconds: float | None = 30.0, mutant_timeout_s: float | None = None,
                    functions: Sequence[str] | None = None, sources: Sequence[str] | None = None,
                    training: bool = True) -> MutationReport:
    """Mutate the reference implementation (and the solution notebook's answers) and grade each mutant.

    Args:
        assignment: The assignment; it needs ``reference_solutions/NAME/reference.py`` or a solution notebook.
        max_mutants: Stop after grading this many mutants (``None``: all of them); mutants in
            functions no check runs cost nothing and do not count.
        time_budget_s: Stop starting mutants (and training checks) after this many seconds in all.
        max_check_seconds: The budget of one check run: checks slower than this on the unmutated code are
            left out, and a training check's run on a mutant stops there (that check then did not judge
            it); ``None``: no limit.
        mutant_timeout_s: Seconds one mutant may take over its unit checks (default: ten times what they
            took on the unmutated code, at least 2 s); longer counts as caught (a grader would time out).
        functions: Mutate only these functions: top-level names, qualified names (``Agent.act``) or
            method names (``act``).
        sources: What to mutate, out of :data:`SOURCES` (default: ``reference.py``, and also the solution
            notebook's answers when the assignment has training checks or no ``reference.py``).
        training: Let training (performance) checks judge the mutants that every unit check lets through.

    Returns:
        The report: every mutant's status, scores per question, what only training checks catch, survivors.

    Raises:
        UsageError: If there is nothing to mutate.
        ConfigError: If the reference or a notebook cell does not parse, or a checks module does not load.
    """
    started = time.monotonic()
    chosen = _chosen_sources(assignment, sources)
    checks = load_checks(assignment, hidden=True)
    plan = SeedPlan(assignment.seed, assignment.name, _STUDENT)
    report = MutationReport(assignment.name, questions={q.id: q.title for q in assignment.questions},
                            check_questions={c.name: c.question for c in assignment.checks})
    unit_specs = [c for c in assignment.checks if c.kind != "performance"]
    training_specs = [c for c in assignment.checks if c.kind == "performance"]
    if not training:
        report.skipped_checks.update({c.name: "training checks not run (--no-training)" for c in training_specs})
    check_sources = {name: _check_source(func) for name, func in checks.functions.items()}
    sessions = []
    for kind in chosen:
        # cast: _chosen_sources names "reference" only when there is a reference.py, and "notebook" only when
        # there is a solution notebook.
        if kind == "reference":
            source = reference_source(cast(Path, assignment.reference_file), assignment.name)
        else:
            source = notebook_source(cast(Path, assignment.solution_notebook), assignment.public_dir)
        session = _Session(assignment, checks, plan, source, report, max_check_seconds,
                           training_specs if training else [], check_sources=check_sources)
        session.start(unit_specs, started + time_budget_s)
        sessions.append(session)
        report.sources.append(source.label)

    groups = [((i, piece.key), piece.where, _collect(piece.tree, piece.answers))
              for i, session in enumerate(sessions) for piece in session.source.pieces]
    sites = _order(groups)
    if functions is not None:
        wanted = set(functions)
        sites = [s for s in sites if _wanted(s, wanted)]
    report.generated = len(sites)
    for site in sites:
        tried = sum(r.status != "no-coverage" for r in report.results)
        if max_mutants is not None and tried >= max_mutants:
            report.stopped = f"max_mutants={max_mutants}"
            break
        remaining = time_budget_s - (time.monotonic() - started)
        if remaining <= 0:
            report.stopped = f"time budget of {time_budget_s:g} s used up"
            break
        report.results.append(sessions[site.piece[0]].grade(site, remaining, mutant_timeout_s))
    report.duration_s = time.monotonic() - started
    return report


def _check_source(func: Any) -> str:
    try:
        return inspect.getsource(func)
    except (OSError, TypeError):
        return ""
