"""Grade one submission: execute it in a sandbox, run the trusted checks, build the result.

This is the engine's facade. :class:`AssignmentGrader` keeps a warm sandbox
host for one assignment and grades submissions one after another (the batch
layer runs several graders in parallel). :func:`grade_submission` is the
one-call form.

The order of work for one submission:

1. read the notebook in the grader (a malformed file becomes a ``failed``
   result with a message for the student);
2. start a sandbox, seed it, run the code cells one by one (errors and
   timeouts are recorded per cell; a cell that kills its process is recorded
   and the notebook is replayed without it in a fresh sandbox);
3. run each check in the grader process against the sandboxed names, with its
   own seed and time budget; a dead sandbox is replaced before the next check.

Time budgets (:mod:`grader.core.budgets`) count CPU time: a cell's, a check's and
the submission's, so that a busy machine cannot make a correct submission time
out; every cell run also counts a fixed charge (``CELL_CHARGE_S``), the work of
driving it that no CPU clock attributes to the submission. Each budget has a
wall-clock safety cap; when one runs out during the first grading (an
*infrastructure timeout*: the machine may have been too busy, or the code
waited) the submission is graded again from the start, and the result says so;
in that second grading a cap that runs out is the student's timeout.
"""

from __future__ import annotations

import ast
import copy
import datetime as dt
import hashlib
import importlib.metadata
import importlib.util
import json
import platform
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from grader.boundary.sandboxed import CellOutcome, SandboxStudent, run_cell
from grader.checks.context import CheckContext
from grader.core.budgets import CELL_CHARGE_S, Budget, CpuMeter, Expiry
from grader.core.errors import ConfigError, NotebookError, ProtocolError, SandboxDied, SandboxError, SandboxTimeout
from grader.core.outcomes import CheckTimeout
from grader.core.results import CellRun, CheckResult, SubmissionResult, fit_result
from grader.core.seeding import SeedPlan
from grader.course.config import Assignment, CheckSpec, Course, find_course
from grader.course.notebook import (
    MAX_NOTEBOOK_BYTES,
    CodeCell,
    cell_questions,
    code_cells,
    file_sha256,
    read_notebook,
    read_notebook_bytes,
    student_id_from_path,
)
from grader.course.parameters import GraderParameters
from grader.engine.check_modules import LoadedChecks, load_checks
from grader.engine.check_run import check_result, out_of_time, run_check
from grader.engine.lock_cells import restore_locked_cells
from grader.manual.answers import answer_cell_ids, extract_answer, failed_result, pending_result
from grader.sandbox.host import SandboxPolicy
from grader.sandbox.hosts import open_host
from grader.sandbox.interface import Host, Sandbox

MAX_RESTARTS = 3
SUBMISSION_FILE = "submission.ipynb"
_MISSING_RE = re.compile(r"`([A-Za-z_][A-Za-z0-9_]*)` is not defined after running the notebook")

OnEvent = Callable[[str, Any], None]
"""Progress callback of :meth:`AssignmentGrader.grade_file`: ``on_event(kind, data)``."""


def defined_names(source: str) -> set[str]:
    """Names a cell defines at its top level (assigned, or as a function, class or import).

    IPython magics and shell escapes are left out; a cell that does not parse is
    read line by line (``name = ...``, ``def name``), which is what a student's
    unfinished cell usually needs.

    >>> sorted(defined_names("import numpy as np\\nV_pi = f(1)\\ndef g(): pass\\nx, (y, z) = 1, (2, 3)"))
    ['V_pi', 'g', 'np', 'x', 'y', 'z']
    """

    code = "\n".join(line for line in source.splitlines() if not line.lstrip().startswith(("%", "!")))
    try:
        tree = ast.parse(code)
    except SyntaxError:
        found = set()
        for line in code.splitlines():
            m = re.match(r"^(?:def|class)\s+([A-Za-z_]\w*)|^([A-Za-z_]\w*)\s*(?::[^=]*)?=(?!=)", line)
            if m:
                found.add(m.group(1) or m.group(2))
        return found
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((a.asname or a.name).split(".")[0] for a in node.names if a.name != "*")
        elif isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.For, ast.With)):
            targets = node.targets if isinstance(node, ast.Assign) else [getattr(node, "target", None)] \
                if not isinstance(node, ast.With) else [i.optional_vars for i in node.items]
            for target in targets:
                if target is not None:
                    names.update(n.id for n in ast.walk(target) if isinstance(n, ast.Name))
    return names


def environment_info() -> dict[str, str]:
    """Versions that could change a grade, recorded with every result."""
    info = {"python": platform.python_version()}
    for dist in ("numpy", "gymnasium", "torch", "rlgrade"):
        try:
            info[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            info[dist] = "not installed"
    return info


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


# --------------------------------------------------------------------- one submission


class _Run:
    """State of grading one submission once: its sandbox, replay bookkeeping and budgets."""

    def __init__(self, grader: AssignmentGrader, cells: list[CodeCell], files: dict[str, bytes],
                 plan: SeedPlan, questions: dict[int, str] | None = None, *, final: bool) -> None:
        self.grader = grader
        self.cells = cells
        self.questions = questions or {}
        """The question of each cell (by cell index), for messages."""
        self.files = files
        self.plan = plan
        self.final = final
        """The second grading: a wall-clock cap that runs out is the student's timeout, not a reason to regrade."""
        limits = grader.assignment.limits
        self.meter = CpuMeter(wall_only=not grader.host.measures_cpu)
        self.budget = Budget(self.meter, limits.submission_timeout_s, what="the submission",
                             cap_factor=limits.wall_cap_factor)
        self.cap_where = ""
        """Where the first wall-clock cap ran out (``cell [3]``, ``check q1``), for the result's note."""
        self.box: Sandbox | None = None
        self.proxy: SandboxStudent | None = None
        self.fatal: set[int] = set()
        self.restarts = 0
        self.outcomes: dict[int, CellOutcome] = {}
        self.raw_output: list[str] = []
        self.death_notes: list[str] = []
        self.ran_out: tuple[str | None, Expiry] | None = None
        """Where the submission's budget ran out while cells were left: the label of the last cell run, and why."""
        self.output_bytes = 0
        """Bytes of cell output kept so far (measured here, whatever the sandbox says it kept)."""
        self.outputs_cut: list[str] = []
        """Labels of the cells whose outputs were not kept: the notebook's passed ``limits.max_total_output_kb``."""
        self.variant: Any = None
        """The student's per-student parameters (``ctx.variant`` of every check)."""

    @property
    def regrade(self) -> bool:
        """A wall-clock cap ran out during the first grading: stop it, and grade again from the start."""
        return not self.final and self.meter.cap_hit is not None

    def note_cap(self, where: str) -> None:
        """Called after each cell and check: remember where the first cap ran out."""
        if self.meter.cap_hit is not None and not self.cap_where:
            self.cap_where = where

    def budget_for(self, seconds: float, what: str) -> Budget:
        """A budget of ``seconds`` CPU seconds inside the submission's (a cell's, a check's)."""
        return Budget(self.meter, seconds, what=what, cap_factor=self.grader.assignment.limits.wall_cap_factor,
                      parent=self.budget)

    def _spawn(self) -> SandboxStudent:
        self._retire()
        limits = self.grader.assignment.limits
        self.box = self.grader.host.spawn(limits, self.files, label=self.plan.student)
        self.meter.attach(None if self.meter.wall_only else self.box.cpu_time)
        self.proxy = SandboxStudent(self.box, self.budget)
        self.proxy.seed(self.plan.notebook())
        return self.proxy

    def _retire(self) -> None:
        if self.box is not None:
            self.box.close()
            self.raw_output.append(self.box.raw_output())
            self.box = None

    def execute(self) -> None:
        """First run of the notebook, recording every cell."""
        self._spawn()
        self._run_cells(record=True, upto=None)

    def _run_cells(self, record: bool, upto: int | None) -> None:
        limits = self.grader.assignment.limits
        last_run: str | None = None
        for cell in self.cells:
            if upto is not None and cell.index >= upto:
                return
            if cell.skip:
                if record:
                    self.outcomes[cell.index] = CellOutcome(CellRun(cell.index, "skipped", 0.0,
                                                                    "marked skip-grading: not run by the grader"))
                continue
            if cell.index in self.fatal:
                continue
            if self.regrade:
                return
            expiry = self.budget.expired()
            if expiry is not None:
                if record:
                    if self.ran_out is None:
                        self.ran_out = (last_run, expiry)
                    self.outcomes[cell.index] = CellOutcome(CellRun(
                        cell.index, "not-run", 0.0, f"Not run: {out_of_time(expiry).rstrip('.')}."))
                continue
            if self.box is None:
                return
            # Charged before the cell's own budget starts: it is the submission's cost, not the cell's time.
            self.meter.charge(CELL_CHARGE_S)
            outcome = run_cell(self.box, cell, self.budget_for(limits.cell_timeout_s, "the cell"))
            last_run = cell.label
            self.note_cap(f"cell [{cell.label}]")
            if record:
                self.outcomes[cell.index] = self._kept(outcome, cell)
            if outcome.fatal:
                self.fatal.add(cell.index)
                self.death_notes.append(outcome.run.error)
                if not self._restart():
                    return

    def _kept(self, outcome: CellOutcome, cell: CodeCell) -> CellOutcome:
        """The outcome with its outputs, or with a marker once the notebook's outputs pass their limit."""
        if not outcome.outputs:
            return outcome
        limit = self.grader.assignment.limits.max_total_output_kb * 1024
        size = _output_size(outcome.outputs)
        if not self.outputs_cut and self.output_bytes + size <= limit:
            self.output_bytes += size
            return outcome
        # Once full, full: the outputs kept are those of the notebook's first cells, in order.
        self.outputs_cut.append(cell.label)
        outcome.outputs = [{"output_type": "stream", "name": "stderr",
                            "text": f"[output not kept ({_kib(size)}): the notebook's outputs passed the "
                                    f"{_kib(limit)} the grader keeps for a whole notebook]\n"}]
        return outcome

    def _restart(self) -> bool:
        """Replace a dead sandbox: a fresh one with every non-fatal cell replayed."""
        if self.restarts >= MAX_RESTARTS or self.budget.expired() is not None or self.regrade:
            self._retire()
            return False
        self.restarts += 1
        # Replay, quietly, every cell already run (fatal ones excepted) in a fresh sandbox.
        recorded = sorted(self.outcomes)
        upto = (recorded[-1] + 1) if recorded else None
        try:
            self._spawn()
        except (SandboxError, CheckTimeout):
            return False
        self._run_cells(record=False, upto=upto)
        return self.box is not None and self.box.alive

    def student(self) -> SandboxStudent | None:
        """A live proxy to the executed notebook, restarting the sandbox if it died."""
        if self.box is not None and self.box.alive and self.proxy is not None:
            return self.proxy
        if not self._restart():
            return None
        return self.proxy

    def close(self) -> None:
        self._retire()


class AssignmentGrader:
    """Grades submissions of one assignment with a warm sandbox host.

    Args:
        assignment: the loaded assignment.
        forbidden: paths student code must never see (the course's private
            folder is always added).
        require_isolation: refuse to run without namespaces (see ``docs/security.md``).
        hidden: run hidden checks too (``False`` for a student's local ``check``).
        only: run only these checks (by name).
    """

    def __init__(self, assignment: Assignment, *, forbidden: tuple[Path, ...] = (),
                 require_isolation: bool = True, hidden: bool = True, only: set[str] | None = None) -> None:
        self.assignment = assignment
        self.checks = load_checks(assignment, hidden=hidden)
        if only is not None:
            self.checks = LoadedChecks({k: v for k, v in self.checks.functions.items() if k in only},
                                       self.checks.reference)
        self.hidden = hidden
        self.only = only
        probe_plan = SeedPlan(assignment.seed, assignment.name, "")
        self.policy = SandboxPolicy(
            forbidden=(assignment.private_dir, *forbidden), preload=assignment.preload,
            python_hash_seed=probe_plan.python_hash_seed, require_isolation=require_isolation)
        self._host: Host | None = None
        self.files = {rel: (assignment.public_dir / rel).read_bytes() for rel in assignment.data_files}
        self.environment = environment_info()
        self.template = _load_template(assignment)

        self.per_student = GraderParameters(assignment, self.template, trusted=hidden)
        """Per-student parameters: drawn from the student id here, read from the notebook for public checks."""

    @property
    def host(self) -> Host:
        """The sandbox host (:func:`~grader.sandbox.hosts.open_host`), started on first use."""
        if self._host is None:
            self._host = open_host(self.policy)
        return self._host

    def close(self) -> None:
        if self._host is not None:
            self._host.close()
            self._host = None

    def __enter__(self) -> AssignmentGrader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- public

    def grade_file(self, path: Path, student: str | None = None, *, on_event: OnEvent | None = None
                   ) -> SubmissionResult:
        """Grade a notebook file; never raises for anything the file contains.

        ``on_event(kind, data)`` hears of the progress: ``("executed", {"cells": n, "skipped": k})`` once the
        notebook has run, then ``("check", CheckResult)`` after each check. If a wall-clock
        safety cap runs out in the first grading, ``("regrade", {"reason": note})`` comes next
        and the events of the second grading follow.
        """
        path = Path(path)
        student = student or student_id_from_path(path)
        try:
            data = _read_capped(path)
        except NotebookError as exc:
            return self._failed(student, str(path), _hash_or_empty(path), exc.message, time.monotonic())
        return self.grade_bytes(data, str(path), student, on_event=on_event)

    def grade_bytes(self, data: bytes, path_label: str, student: str, *, on_event: OnEvent | None = None
                    ) -> SubmissionResult:
        """Grade notebook content given as bytes (``on_event`` as for :meth:`grade_file`)."""
        started = time.monotonic()
        sha = hashlib.sha256(data).hexdigest()
        try:
            nb, notes = read_notebook_bytes(data, name=Path(path_label).name,
                                            max_cells=self.assignment.limits.max_cells)
        except NotebookError as exc:
            return self._failed(student, path_label, sha, exc.message, started)
        plan = SeedPlan(self.assignment.seed, self.assignment.name, student)
        # The student's own parameters; their data cells are restored from them like any locked cell.
        prepared = self.per_student.prepare(nb, student)
        if self.per_student.active:
            plan.parameters()
        notes = notes + prepared.notes
        if prepared.submission is not None:
            nb = prepared.submission
        if prepared.restore_from is not None:
            # Instructor cells (setup, tests) run as published, whatever the student did to them.
            nb, lock_notes = restore_locked_cells(nb, prepared.restore_from)
            notes = notes + lock_notes
        files = {**self.files, SUBMISSION_FILE: data}
        run, tests = self._grade_once(nb, files, plan, prepared, final=False, on_event=on_event)
        if run.regrade:
            # A wall-clock cap ran out before its CPU time did: the machine may have been too busy.
            notes = [*notes, _infrastructure_timeout_note(run)]
            if on_event is not None:
                on_event("regrade", {"reason": notes[-1]})
            run, tests = self._grade_once(nb, files, plan, prepared, final=True, on_event=on_event)
        executed = _executed(nb, run)
        tests += self._manual_results(executed)
        result = SubmissionResult(
            assignment=self.assignment.name, assignment_version=self.assignment.version, student=student,
            submission_path=path_label, sha256=sha, status="graded", tests=tests, seeds=plan.as_dict(),
            environment=self.environment, sandbox=self.host.isolation.describe(),
            cells=[run.outcomes[c.index].run for c in run.cells if c.index in run.outcomes],
            notes=notes + _cell_notes(run), duration_s=time.monotonic() - started, graded_at=_now(),
            executed_notebook=executed, raw_output="".join(run.raw_output)[-65536:],
            parameters=prepared.record or None,
        )
        # What is stored and shown stays bounded whatever the notebook did (an honest result is far below).
        return fit_result(result)

    def _grade_once(self, nb: Any, files: dict[str, bytes], plan: SeedPlan, prepared: Any, *, final: bool,
                    on_event: OnEvent | None) -> tuple[_Run, list[CheckResult]]:
        """Run the notebook and its checks in a fresh sandbox; the first grading stops where a cap runs out.

        ``prepared`` (:class:`grader.course.parameters.PreparedSubmission`): the student's per-student parameters,
        which the checks see, and the record in which the notebook's stored answers are kept.
        """
        run = _Run(self, code_cells(nb), files, plan, cell_questions(nb, self.assignment.questions), final=final)
        run.variant = prepared.parameters
        tests: list[CheckResult] = []
        try:
            try:
                run.execute()
            except (SandboxError, CheckTimeout) as exc:
                if isinstance(exc, SandboxError) and not isinstance(exc, (SandboxDied, SandboxTimeout, ProtocolError)):
                    raise
                run.death_notes.append(str(exc))
            run.note_cap("the notebook's start")
            if run.regrade:
                return run, tests
            if on_event is not None:
                skipped = sum(o.run.status == "skipped" for o in run.outcomes.values())
                # Counted as `rlgrade submit`'s manifest counts them (issue 24: the two disagreed).
                on_event("executed", {"cells": len(run.outcomes) - skipped, "skipped": skipped})
            if prepared.record and (proxy := run.student()) is not None:
                prepared.record["answers"] = self.per_student.answers(proxy)
            for spec in self.assignment.checks:
                if spec.name in self.checks.functions:
                    tests.append(self._run_check(run, spec))
                    run.note_cap(f"check {spec.name}")
                    if run.regrade:
                        return run, tests
                    if on_event is not None:
                        on_event("check", tests[-1])
        finally:
            run.close()
        return run, tests

    # ---------------------------------------------------------------- internals

    def _manual_parts(self) -> list[Any]:
        return [m for m in self.assignment.manual if self.only is None or m.name in self.only]

    def _manual_results(self, executed: dict[str, Any]) -> list[CheckResult]:
        """The manual parts, ``pending``, each with the student's answer copied out of the executed notebook."""

        stubs = answer_cell_ids(self.template)
        return [pending_result(part, extract_answer(executed, part, stubs)) for part in self._manual_parts()]

    def _failed(self, student: str, path: str, sha: str, message: str, started: float) -> SubmissionResult:
        tests = [CheckResult(s.name, s.question, 0.0, s.points, "skipped", "not run: the submission could not be read",
                             s.visibility, s.description) for s in self.assignment.checks
                 if s.name in self.checks.functions]
        tests += [failed_result(m, "the submission could not be read") for m in self._manual_parts()]
        return SubmissionResult(
            assignment=self.assignment.name, assignment_version=self.assignment.version, student=student,
            submission_path=path, sha256=sha, status="failed", tests=tests, error=message,
            seeds=SeedPlan(self.assignment.seed, self.assignment.name, student).as_dict(),
            environment=self.environment, duration_s=time.monotonic() - started, graded_at=_now())

    def _run_check(self, run: _Run, spec: CheckSpec) -> CheckResult:
        limits = self.assignment.limits
        seed = run.plan.check(spec.name)
        expiry = run.budget.expired()
        if expiry is not None:
            return check_result(spec, seed, "timeout", 0.0, f"not run: {out_of_time(expiry)}", None,
                                 time.monotonic())
        proxy = run.student()
        if proxy is None:
            why = run.death_notes[-1] if run.death_notes else "the notebook's process could not be started"
            return check_result(spec, seed, "error", 0.0, f"not run: {why}", None, time.monotonic())
        budget = run.budget_for(spec.timeout_s or limits.check_timeout_s, "the check")
        proxy.budget = budget
        ctx = CheckContext.of(self.assignment, spec, proxy, seed, reference=self.checks.reference, budget=budget,
                              variant=run.variant)
        result = run_check(spec, self.checks.functions[spec.name], ctx)
        if result.status == "error" and not (run.box and run.box.alive):
            run.death_notes.append(result.output)
        missing = _MISSING_RE.search(result.output) if result.status == "failed" else None
        if missing:
            cause = self._likely_cause(run, spec, missing.group(1))
            if cause:
                result.output += f"\n{cause}"
        return result

    def _likely_cause(self, run: _Run, spec: CheckSpec, name: str) -> str | None:
        """Which cell probably kept ``name`` from being defined: the one defining it, else its question's."""
        failed = [c for c in run.cells
                  if c.index in run.outcomes and run.outcomes[c.index].run.status in ("error", "timeout")]
        if not failed:
            return None

        def why(cell: CodeCell) -> str:
            info = run.outcomes[cell.index].run
            return info.error.splitlines()[0] if info.error else info.status

        for cell in failed:
            if name in defined_names(cell.source):
                return (f"A likely cause: cell [{cell.label}], which defines `{name}`, did not run to the end "
                        f"({why(cell)}).")
        titles = {q.id: q.title for q in self.assignment.questions}
        for cell in failed:
            if run.questions.get(cell.index) == spec.question:
                title = titles.get(spec.question, spec.question)
                return (f"A likely cause: cell [{cell.label}] (in question \"{title}\") did not run to the end "
                        f"({why(cell)}).")
        if any(name in defined_names(c.source) for c in run.cells):
            return None  # the name is defined in a cell that ran: the failure is elsewhere
        cell = failed[0]
        return f"A likely cause: cell [{cell.label}] did not run to the end ({why(cell)})."


def _infrastructure_timeout_note(run: _Run) -> str:
    """The result's note when the first grading was stopped by a wall-clock cap (not the student's timeout)."""
    expiry = run.meter.cap_hit
    where = f" during {run.cap_where}" if run.cap_where else ""
    cap = "a wall-clock safety cap"
    if expiry is not None:
        budget = expiry.budget
        cap = (f"{budget.what}'s wall-clock safety cap ({budget.cap_s:g} s){where} before it had used its "
               f"{budget.describe()}")
    return (f"Infrastructure timeout: the first grading ran past {cap}; the machine may have been too busy, so the "
            "notebook was graded again from the start. This is the second grading.")


def _load_template(assignment: Assignment) -> Any:
    """The published template, the source of locked cells (``None`` if there is none yet)."""

    if not assignment.template_notebook.is_file():
        return None
    try:
        return read_notebook(assignment.template_notebook)[0]
    except NotebookError as exc:
        raise ConfigError(f"the template {assignment.template_notebook} cannot be read: {exc.message}") from None


def _hash_or_empty(path: Path) -> str:
    """The file's sha256 read in chunks (it may be too large to grade), or that of b"" if unreadable."""

    try:
        return file_sha256(path)
    except NotebookError:
        return hashlib.sha256(b"").hexdigest()


def _read_capped(path: Path) -> bytes:
    try:
        size = path.stat().st_size
        if size > MAX_NOTEBOOK_BYTES:
            raise NotebookError(f"{path.name} is {size / 2**20:.0f} MiB, larger than the "
                                f"{MAX_NOTEBOOK_BYTES / 2**20:.0f} MiB limit: clear the outputs (Kernel > "
                                "Restart & Clear Output) and save again.")
        return path.read_bytes()
    except OSError as exc:
        raise NotebookError(f"cannot read {path.name}: {exc.strerror or exc}") from None


def _cell_notes(run: _Run) -> list[str]:
    notes = []
    for outcome in run.outcomes.values():
        if outcome.run.status in ("timeout",) or outcome.fatal:
            notes.append(outcome.run.error)
    if run.ran_out is not None:
        last, expiry = run.ran_out
        left = sum(1 for o in run.outcomes.values() if o.run.status == "not-run")
        # Labels number every code cell, skipped ones too: so does the total.
        total = len(run.cells)
        where = f"after cell [{last}] of {total:,}" if last else f"before its first cell (of {total:,})"
        notes.append(f"The notebook ran out of its budget {where}: {out_of_time(expiry)}; every cell run also "
                     f"counts {CELL_CHARGE_S:g} s for the grader's own work on it. The {left:,} cell"
                     f"{'s' if left != 1 else ''} after it {'were' if left != 1 else 'was'} not run.")
    if run.outputs_cut:
        limit = run.grader.assignment.limits.max_total_output_kb
        cells = ", ".join(f"[{label}]" for label in run.outputs_cut[:8])
        more = f" and {len(run.outputs_cut) - 8:,} more" if len(run.outputs_cut) > 8 else ""
        notes.append(f"The outputs of cell{'s' if len(run.outputs_cut) > 1 else ''} {cells}{more} were not kept: the "
                     f"notebook's outputs passed {limit:,} KB in total, the most the grader keeps (they still ran).")
    if run.restarts:
        notes.append(f"The notebook's process had to be restarted {run.restarts} time(s); cells that stopped "
                     "it were left out when the notebook was run again.")
    return notes


def _output_size(outputs: list[dict[str, Any]]) -> int:
    """Bytes of a cell's outputs as they are stored (JSON), measured on the grader's side."""
    return len(json.dumps(outputs, ensure_ascii=False, default=repr).encode("utf-8", "surrogatepass"))


def _kib(size: float) -> str:
    return f"{size / 2**20:.1f} MB" if size >= 2**20 else f"{size / 1024:,.0f} KB"


def _executed(nb: Any, run: _Run) -> dict[str, Any]:
    """The submission with the outputs of this grading run."""
    executed = copy.deepcopy(nb)
    by_index = {c.index: c for c in run.cells}
    for i, cell in enumerate(executed.cells):
        if cell.get("cell_type") != "code":
            continue
        cell["outputs"] = []
        cell["execution_count"] = None
        outcome = run.outcomes.get(i)
        if outcome is None or i not in by_index:
            continue
        cell["outputs"] = outcome.outputs
        if outcome.run.status in ("timeout", "error") and not outcome.outputs and outcome.run.error:
            cell["outputs"] = [{"output_type": "stream", "name": "stderr", "text": outcome.run.error + "\n"}]
        cell["execution_count"] = outcome.execution_count
    return dict(executed)


def grade_submission(assignment: str | Assignment, path: Path, student: str | None = None, *,
                     course: Course | None = None) -> SubmissionResult:
    """Grade one notebook file (the one-call facade).

    >>> result = grade_submission("a1_math", Path("my.ipynb"))  # doctest: +SKIP
    >>> result.score, result.max_score  # doctest: +SKIP
    """
    if isinstance(assignment, str):
        assignment = (course or find_course()).load(assignment)
    with AssignmentGrader(assignment, forbidden=(Path(path).resolve().parent,)) as grader:
        return grader.grade_file(Path(path), student)
