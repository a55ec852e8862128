"""Grade many submissions: worker processes, progress, resume, outputs.

The parent process is the only writer of the gradebook and of the output
folder. Each worker process owns an :class:`~grader.engine.grading.AssignmentGrader`
(a warm sandbox host) and grades one submission at a time; results stream back
as they finish, so the parent's memory does not grow with the batch.

A submission is *done* once its row is in the gradebook; the JSON result and
the feedback page are written before that row, so a grader killed at any
moment leaves each submission either done or to be graded again, never
half-recorded.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from grader.core.errors import UsageError
from grader.core.results import SubmissionResult, write_json_atomic
from grader.course.config import Assignment
from grader.intake.submissions import Submission
from grader.outputs.copies import class_parameters
from grader.outputs.exports import write_grades_csv
from grader.outputs.feedback import write_feedback
from grader.outputs.report import write_class_report
from grader.outputs.similarity import collect_solution_code
from grader.records.gradebook import Gradebook
from grader.runners import pool as worker_pool
from grader.runners.distributed import require_dask, run_on_dask
from grader.runners.finish import finish
from grader.runners.pool import WorkerPool
from grader.sandbox.host import start_probe

# --------------------------------------------------------------------- parent side

@dataclass
class BatchSummary:
    """Counts of a finished batch."""

    graded: int = 0
    failed: int = 0
    errored: int = 0
    skipped: int = 0
    results: list[tuple[str, float, float, str]] = field(default_factory=list)
    """(student, score, max_score, status) of each submission handled in this run."""
    wall_s: float = 0.0
    report_path: Path | None = None
    """The class report written at the end of the batch."""


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


class BatchGrader:
    """Grade a list of submissions into an output folder and a gradebook."""

    def __init__(self, assignment: Assignment, out_dir: Path, db_path: Path | None = None, *,
                 workers: int | None = None, resume: bool = True, require_isolation: bool = True,
                 extra_forbidden: tuple[Path, ...] = (), db_timeout_s: float = 30.0,
                 watchdog_margin_s: float | None = None, dask: Any = None) -> None:
        self.assignment = assignment
        self.out_dir = out_dir
        self.db_path = db_path or out_dir / "gradebook.db"
        if workers is not None and workers < 1:
            raise UsageError(f"workers must be at least 1, got {workers}")
        self.workers = workers or default_workers()
        self.resume = resume
        self.require_isolation = require_isolation
        self.forbidden = (out_dir.resolve(), self.db_path.resolve().parent, *extra_forbidden)
        self.db_timeout_s = db_timeout_s
        self.watchdog_margin_s = watchdog_margin_s
        self.dask = dask
        """A Dask scheduler address or ``distributed.Client``: grade on that cluster instead."""
        if dask is not None:
            require_dask()  # before any grading: a missing extra is a message, not a traceback mid-batch

    def run(self, submissions: list[Submission],
            on_event: Callable[[str, Submission, SubmissionResult | None], None] | None = None) -> BatchSummary:
        """Grade every submission not already done; ``on_event`` sees progress ("skip", "start", "done")."""
        return grade_batches([(self, submissions)], on_event)[0]

    def _open(self, stack: ExitStack, submissions: list[Submission],
              on_event: Callable[..., None] | None) -> _OpenBatch:
        """Open the gradebook and sort out what is already graded."""

        job = _OpenBatch(self, submissions, time.monotonic())
        self.out_dir.mkdir(parents=True, exist_ok=True)
        job.forbidden = self.forbidden + tuple(sorted({s.path.resolve().parent for s in submissions}))
        job.book = stack.enter_context(Gradebook(self.db_path, timeout_s=self.db_timeout_s / 3, retries=2))
        for sub in submissions:
            if sub.meta.get("superseded") and sub.submitted_at is None:
                # An older attempt with no known time could not be ordered against the latest one.
                job.skip(sub, on_event)
            elif self.resume and job.book.has_result(self.assignment.name, self.assignment.version, sub.sha256,
                                                     sub.student):
                job.skip(sub, on_event)
            else:
                job.todo.append(sub)
        return job

    def _finish(self, job: _OpenBatch, sub: Submission, result: SubmissionResult,
                on_event: Callable[..., None] | None) -> None:
        """Store one graded submission and count it."""
        if job.copies is not None:
            result = job.copies.annotate(result)
        result = self._store(job.book, sub, result)
        summary = job.summary
        if result.status == "failed":
            summary.failed += 1
        elif any(t.status in ("error", "timeout") for t in result.tests):
            summary.errored += 1
        else:
            summary.graded += 1
        summary.results.append((sub.student, result.score, result.max_score, result.status))
        if on_event:
            on_event("done", sub, result)

    def write_outputs(self, book: Gradebook) -> Path:
        """grades.csv and the class report, from the gradebook (so every run exports the whole class)."""

        write_grades_csv(book, self.assignment, self.out_dir / "grades.csv")
        current = {r.student: Path(r.path) for r in book.current(self.assignment.name) if Path(r.path).is_file()}
        template = self.assignment.template_notebook if self.assignment.template_notebook.is_file() else None
        code = collect_solution_code(current, template)
        return write_class_report(book, self.assignment, self.out_dir, code)

    def _store(self, book: Gradebook, sub: Submission, result: SubmissionResult) -> SubmissionResult:
        """Write one result (JSON, feedback page) and then record it (:func:`grader.runners.finish.finish`)."""
        old = bool(sub.meta.get("superseded"))
        name = f"{sub.student}.attempt-{sub.meta.get('attempt')}" if old else sub.student

        def show(final: SubmissionResult) -> None:
            write_json_atomic(self.out_dir / "results" / f"{name}.json", final.to_json())
            if not old:
                write_feedback(final, self.out_dir, title=self.assignment.title,
                               questions=[(q.id, q.title) for q in self.assignment.questions])

        # What the intake noticed (a zip's student id the LMS contradicts, no notebook at all) goes on the result.
        intake_notes = [*([sub.meta["note"]] if sub.meta.get("note") else []), *sub.meta.get("notes", [])]
        return finish(result, book, policy=self.assignment.late, submitted_at=sub.submitted_at, show=show,
                      notes=intake_notes, lms_late=bool(sub.meta.get("late"))).result


@dataclass
class _OpenBatch:
    """One assignment's batch while it grades: its open gradebook, what is left to grade, its counts."""

    batch: BatchGrader
    submissions: list[Submission]
    started: float
    forbidden: tuple[Path, ...] = ()
    book: Any = None
    todo: list[Submission] = field(default_factory=list)
    copies: Any = None
    summary: BatchSummary = field(default_factory=BatchSummary)

    def skip(self, sub: Submission, on_event: Callable[..., None] | None) -> None:
        self.summary.skipped += 1
        if on_event:
            on_event("skip", sub, None)

    def draw_parameters(self) -> None:
        """Per-student parameters: who in the class holds whose numbers (grader.outputs.copies)."""
        if self.todo:
            name = self.batch.assignment.name
            self.copies = class_parameters(self.batch.assignment, sorted(
                {s.student for s in self.submissions} | set(self.book.students(name))))


def grade_batches(jobs: list[tuple[BatchGrader, list[Submission]]],
                  on_event: Callable[[str, Submission, SubmissionResult | None], None] | None = None
                  ) -> list[BatchSummary]:
    """Grade the batches of several assignments with one worker pool; one summary per batch, in order.

    Submissions go out in the order given, batch after batch, and a worker that finishes one takes the
    next, whichever assignment it belongs to: the last, long gradings of one assignment (a training run)
    overlap the first of the next instead of leaving workers idle. Each batch keeps its own gradebook,
    outputs, late policy and per-student parameters. The batches' worker count, isolation and watchdog
    settings are the first batch's; a batch on Dask is graded on its own, after the others.
    """
    local = [(b, subs) for b, subs in jobs if b.dask is None]
    summaries: dict[int, BatchSummary] = {}
    if local:
        if worker_pool.start_method() == "fork":  # through the module: a test records the choice
            start_probe()  # the sandbox's isolation test runs while the gradebooks open; forked workers inherit it
    with ExitStack() as stack:
        opened = [batch._open(stack, subs, on_event) for batch, subs in local]
        pending = [(i, sub) for i, job in enumerate(opened) for sub in job.todo]
        pool = _start_pool(opened, len(pending)) if pending else None
        try:
            for job in opened:
                job.draw_parameters()
            if on_event:
                for _i, sub in pending:
                    on_event("start", sub, None)
            if pool is not None:
                tasks = [(k, str(sub.path), sub.student, sub.sha256, i) for k, (i, sub) in enumerate(pending)]
                for key, result in pool.run(tasks):
                    i, sub = pending[key]
                    opened[i].batch._finish(opened[i], sub, result, on_event)
        finally:
            if pool is not None:
                pool.close()
        for job in opened:
            job.summary.report_path = job.batch.write_outputs(job.book)
            job.summary.wall_s = time.monotonic() - job.started
            summaries[id(job.batch)] = job.summary
    for batch, subs in jobs:
        if batch.dask is not None:
            summaries[id(batch)] = _grade_on_dask(batch, subs, on_event)
    return [summaries[id(batch)] for batch, _subs in jobs]


def _start_pool(opened: list[_OpenBatch], count: int) -> Any:
    """One worker pool over the batches' assignments, its workers already starting."""

    first = opened[0].batch
    pool = WorkerPool(first.assignment, min(first.workers, count), opened[0].forbidden, first.require_isolation,
                      watchdog_margin_s=first.watchdog_margin_s,
                      others=[(job.batch.assignment, job.forbidden) for job in opened[1:]])
    pool.start(count)
    return pool


def _grade_on_dask(batch: BatchGrader, submissions: list[Submission],
                   on_event: Callable[..., None] | None) -> BatchSummary:
    with ExitStack() as stack:
        job = batch._open(stack, submissions, on_event)
        job.draw_parameters()
        if job.todo:
            if on_event:
                for sub in job.todo:
                    on_event("start", sub, None)
            by_key = dict(enumerate(job.todo))
            tasks = [(k, str(s.path), s.student, s.sha256) for k, s in by_key.items()]
            results = run_on_dask(batch.dask, batch.assignment, tasks, require_isolation=batch.require_isolation)
            for key, result in results:
                batch._finish(job, by_key[key], result, on_event)
        job.summary.report_path = batch.write_outputs(job.book)
        job.summary.wall_s = time.monotonic() - job.started
        return job.summary
