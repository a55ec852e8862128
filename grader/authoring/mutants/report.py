"""The report of ``rlgrade validate --mutants``: each mutant's fate, scores per question, what only training catches."""

from __future__ import annotations

from dataclasses import dataclass, field

from grader.authoring.mutants.operators import Mutation

__all__ = ["DETECTED", "MUTANT_STATUSES", "MutantResult", "MutationReport", "QuestionScore"]

MUTANT_STATUSES = ("killed", "survived", "timeout", "error", "no-coverage", "unjudged")
DETECTED = ("killed", "timeout")


@dataclass(frozen=True)
class MutantResult:
    """What happened to one mutant."""

    mutation: Mutation
    status: str
    """One of ``killed``, ``survived``, ``timeout``, ``error``, ``no-coverage``, ``unjudged`` (only training
    checks reach it, and none of them could run within the budget)."""
    questions: tuple[str, ...]
    """Questions whose checks run the mutated function (for ``no-coverage``: whose checks name it)."""
    killed_by: tuple[str, ...] = ()
    """Checks that gave the mutant less than full marks."""
    checks_run: tuple[str, ...] = ()
    duration_s: float = 0.0
    detail: str = ""
    unjudged: tuple[str, ...] = ()
    """Training checks that run the mutated function but were not run on the mutant (budget)."""
    by_training: bool = False
    """Killed by a training (performance) check, every unit check that runs it having passed."""

    def describe(self) -> str:
        status = f"killed by {', '.join(self.killed_by)}" if self.by_training else self.status
        text = f"{self.mutation.describe()} [{status}]" + (f" {self.detail}" if self.detail else "")
        if self.unjudged and self.status != "unjudged":
            text += f" (not run: {', '.join(self.unjudged)})"
        return text


@dataclass(frozen=True)
class QuestionScore:
    """Mutation score of one question: the share of the mutants reaching it that its checks catch."""

    question: str
    title: str
    mutants: int
    detected: int
    survived: int

    @property
    def score(self) -> float | None:
        return self.detected / self.mutants if self.mutants else None


@dataclass
class MutationReport:
    """Result of :func:`grader.authoring.mutants.mutation_report`."""

    assignment: str
    results: list[MutantResult] = field(default_factory=list)
    generated: int = 0
    """Mutations found (more than were run when a cap or the budget stopped it)."""
    baseline_failures: dict[str, str] = field(default_factory=dict)
    """Checks that fail on the unmutated code (left out), with why."""
    skipped_checks: dict[str, str] = field(default_factory=dict)
    """Checks left out for being slower than ``max_check_seconds`` (or training left out altogether)."""
    stopped: str = ""
    """Why not every mutant ran (``max_mutants``, the time budget), or empty."""
    duration_s: float = 0.0
    questions: dict[str, str] = field(default_factory=dict)
    """Question id -> title, in assignment order."""
    check_questions: dict[str, str] = field(default_factory=dict)
    """Check name -> its question."""
    sources: list[str] = field(default_factory=list)
    """What was mutated: ``reference.py``, ``solution notebook``."""
    training_baselines: dict[str, float] = field(default_factory=dict)
    """Training checks that may judge mutants -> seconds they took on the unmutated code (traced)."""
    training_runs: dict[str, int] = field(default_factory=dict)
    """Training checks -> how many mutants they were run on."""
    notes: list[str] = field(default_factory=list)
    """Other facts for the author (a solution cell that raised, ...)."""

    @property
    def survivors(self) -> list[MutantResult]:
        """Mutants that checks ran against and all passed: bugs the checks would let through (or harmless changes)."""
        return [r for r in self.results if r.status == "survived"]

    @property
    def training_only(self) -> list[MutantResult]:
        """Mutants that only a training check catches: every unit check that runs them passes."""
        return [r for r in self.results if r.by_training]

    @property
    def unjudged(self) -> list[MutantResult]:
        """Mutants whose training checks were not run (the budget): maybe caught, maybe not."""
        return [r for r in self.results if r.status == "unjudged" or (r.status == "survived" and r.unjudged)]

    @property
    def uncovered(self) -> dict[str, int]:
        """Functions no check runs (helpers of the checks, or a missing check), with their mutant counts."""
        counts: dict[str, int] = {}
        for r in self.results:
            if r.status == "no-coverage":
                counts[r.mutation.unit] = counts.get(r.mutation.unit, 0) + 1
        return counts

    @property
    def graded(self) -> list[MutantResult]:
        """Mutants some check ran against (killed, survived or timed out)."""
        return [r for r in self.results if r.status in ("killed", "survived", "timeout")]

    @property
    def score(self) -> float | None:
        """The share of graded mutants the checks caught (killed or timed out)."""
        graded = self.graded
        return sum(r.status in DETECTED for r in graded) / len(graded) if graded else None

    def counts(self) -> dict[str, int]:
        return {s: sum(r.status == s for r in self.results) for s in MUTANT_STATUSES}

    def per_question(self) -> list[QuestionScore]:
        """Per question: of the graded mutants its checks run against, how many its own checks catch."""
        scores = []
        for qid, title in self.questions.items():
            mine = [r for r in self.graded if qid in r.questions]
            detected = sum(r.status == "timeout" or any(self.check_questions.get(c) == qid for c in r.killed_by)
                           for r in mine)
            scores.append(QuestionScore(qid, title, len(mine), detected, len(mine) - detected))
        return scores

    def describe(self) -> list[str]:
        """The report as lines of text, for the command line."""
        counts = self.counts()
        score = self.score
        lines = [f"Mutation testing of {self.assignment}: {len(self.results)} of {self.generated} mutants in "
                 f"{self.duration_s:.0f} s" + (f" (stopped: {self.stopped})" if self.stopped else "")]
        if self.sources:
            lines.append("  mutated: " + ", ".join("the solution notebook's answers" if s == "solution notebook"
                                                    else s for s in self.sources))
        lines += ["  " + ", ".join(f"{n} {s}" for s, n in counts.items() if n),
                  f"  mutation score: {score:.0%} of {len(self.graded)} graded mutants caught"
                  if score is not None else "  mutation score: n/a (no mutant reached a check)"]
        scores = self.per_question()
        for q in scores:
            if q.score is not None:
                lines.append(f"  {q.question}: {q.score:.0%} ({q.detected} of {q.mutants} caught by its checks)")
        if any(q.score is None for q in scores):
            lines.append("  no mutant reached the checks of: "
                         + ", ".join(q.question for q in scores if q.score is None))
        for name, seconds in self.training_baselines.items():
            lines.append(f"  training check {name}: run on {self.training_runs.get(name, 0)} mutant(s) "
                         f"({seconds:.1f} s on the unmutated code)")
        if self.uncovered:
            lines.append("  not run by any check (helpers of the checks, or a check is missing): "
                         + ", ".join(f"{name} ({n} mutants)" for name, n in self.uncovered.items()))
        for name, why in {**self.baseline_failures, **self.skipped_checks}.items():
            lines.append(f"  check {name} left out: {why}")
        lines += [f"  note: {note}" for note in self.notes]
        errors = [r for r in self.results if r.status == "error"]
        lines += [f"  mutant did not import: {r.describe()}" for r in errors]
        if self.training_only:
            lines.append("Caught only by a training check (every unit check that runs them passes: a unit check "
                         "that fails them would say what is wrong sooner):")
            lines += [f"  {r.describe()}" for r in self.training_only]
        unjudged = [r for r in self.results if r.status == "unjudged"]
        if unjudged:
            lines.append("Not judged (only training checks run them, and the budget was used up; raise "
                         "--mutants-budget or --max-check-seconds):")
            lines += [f"  {r.describe()}" for r in unjudged]
        if self.survivors:
            lines.append("Surviving mutants (a check that fails them would catch a real bug, unless the change "
                         "is harmless):")
            lines += [f"  {r.describe()}" for r in self.survivors]
        return lines
