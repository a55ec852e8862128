"""Grading for the portal: worker processes that take submissions from the queue table.

The web server never grades. It starts a :class:`GradingService`, whose
supervisor thread keeps ``workers`` processes alive. Each process claims the
oldest queued submission (:meth:`PortalStore.claim`), grades it with the same
:class:`~grader.engine.grading.AssignmentGrader` (sandbox, checks, seeds) as
``rlgrade grade``, one warm sandbox host per assignment, applies the late
policy by the submission's server time, writes the feedback pages, records
the result in the gradebook, and marks the submission finished.

What can go wrong, and what happens:

- a worker dies (out of memory, a grader bug that kills the process): the
  supervisor puts what it was grading back in the queue and starts a new one;
  a submission that took down its worker three times is marked ``failed``;
- a grading hangs past the longest it can last (``Limits.grading_wall_s``) plus a margin:
  the supervisor kills the worker (its sandboxes die with it) and marks the
  submission ``failed``; staff can regrade it;
- the server is killed: workers die with it (parent-death signal), and the
  next server puts the submissions left ``running`` back in the queue;
- the server is killed after a result was recorded but before the submission
  was marked finished: the submission is graded again when the server comes
  back, which replaces the gradebook row (records are keyed by assignment,
  student and file hash), so nothing is counted twice.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.connection as mpc
import os
import signal
import socket
import sys
import threading
import time
import traceback
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any

from grader.core.errors import GraderError, SandboxError
from grader.course.config import Assignment, Course, Limits
from grader.course.notebook import sanitize_student_id
from grader.engine.grading import AssignmentGrader
from grader.portal.pages import visible_points, write_pages
from grader.records.gradebook import Gradebook
from grader.records.portal_store import Job, PortalStore, iso, now_utc, parse_iso
from grader.runners.finish import finish
from grader.sandbox.host import linux_sandbox_missing, probe_isolation

__all__ = ["GradingService", "WorkerSettings", "choose_workers", "feedback_folder", "grade_job"]

MAX_ATTEMPTS = 3
"""A submission whose worker died this many times while grading it is marked failed."""
WATCHDOG_MARGIN_S = 60.0
"""Seconds past the longest an assignment's grading can last (``Limits.grading_wall_s``) before it counts as hung."""
NICE = 5
"""Grading yields the CPU to the web server: at nice 5 a worker weighs a third of the web server when they
compete for a core, so pages stay fast during a rush while the workers use everything left over. Not more:
on a machine that also runs other work (a batch `rlgrade grade`, say), a higher nice would starve grading."""
WORKER_MEMORY_MB = 768
"""Memory of one grading worker with its warm sandbox hosts, on top of the submission it grades (measured
with the bundled course, a1, a2 and a3 warm, torch preloaded in two of them: 757 MiB RSS, 555 MiB PSS)."""
MEMORY_RESERVE_MB = 1024
"""Memory left to the web server and the system when the number of workers is chosen."""
_INFRA_MESSAGE = ("The grader could not finish this submission. It is not your fault: the course staff can see "
                  "what happened and grade it again.")


@dataclass(frozen=True)
class WorkerSettings:
    """What a grading worker process needs (it is sent to a new process, so it holds only plain data)."""

    db_path: Path
    """The gradebook file (with the portal's tables)."""
    course_root: Path
    files_dir: Path
    """Where feedback pages are written: ``files_dir/feedback/<submission id>/``."""
    require_isolation: bool = True
    """Refuse to grade without namespaces (see ``docs/security.md``)."""
    poll_s: float = 2.0
    """How often an idle worker looks at the queue when nobody wakes it."""
    max_warm: int = 4
    """Sandbox hosts kept warm at once (one per assignment, the least recently used is closed)."""
    forbidden: tuple[Path, ...] = ()
    """More paths student code must never see (the gradebook's folder and ``files_dir`` always are)."""
    log: bool = False
    """Print one line per grading on stderr (``rlgrade serve`` turns this on; tests leave it off)."""
    nice: int = NICE
    """Scheduling niceness added to each worker (and so to its sandboxes): the web pages win the CPU."""


def choose_workers(course: Course, *, cores: int | None = None, available_mb: int | None = None) -> tuple[int, str]:
    """How many grading workers this machine can run: ``(count, why)``, the reason for a person.

    One per core the server may use (the workers are niced, so the web side stays responsive: see
    :data:`NICE`), fewer when memory would not hold that many workers each grading a submission at the
    largest memory limit of the course's assignments.
    """
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if available_mb is None:
        available_mb = _available_memory_mb()
    limits = []
    for name in course.assignment_names():
        try:
            limits.append(course.load(name).limits.memory_mb)
        except GraderError:
            continue  # a broken assignment is reported where it is used
    per_worker = WORKER_MEMORY_MB + max(limits, default=2048)
    by_memory = max(1, (available_mb - MEMORY_RESERVE_MB) // per_worker) if available_mb else cores
    count = max(1, min(cores, by_memory))
    why = f"{cores} core{'s' if cores != 1 else ''}"
    if by_memory < cores:
        why += f", memory for {by_memory} (each needs about {per_worker / 1024:.1f} GiB)"
    return count, why


def _available_memory_mb() -> int:
    """MemAvailable of /proc/meminfo in MiB; 0 when unknown (then memory does not limit the count)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) // 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


def feedback_folder(files_dir: Path, submission_id: int) -> Path:
    """Where the feedback pages of one submission are written."""
    return Path(files_dir) / "feedback" / str(int(submission_id))


# --------------------------------------------------------------------- the worker process


class _Graders:
    """Warm :class:`AssignmentGrader` objects by assignment, reloaded when the assignment's config changes."""

    def __init__(self, settings: WorkerSettings, report: Callable[[list[str]], None] | None = None) -> None:
        self.settings = settings
        self.course = Course(settings.course_root)
        self._warm: OrderedDict[str, tuple[Assignment, Any]] = OrderedDict()
        self._report = report
        """Told the assignments with a warm host whenever that changes (the supervisor shows it)."""
        self.forbidden = (Path(settings.db_path).resolve().parent, Path(settings.files_dir).resolve(),
                          *settings.forbidden)

    def get(self, assignment: Assignment) -> Any:
        held = self._warm.get(assignment.name)
        if held is not None and held[0] == assignment:
            self._warm.move_to_end(assignment.name)
            return held[1]
        self.drop(assignment.name)
        grader = AssignmentGrader(assignment, forbidden=self.forbidden,
                                  require_isolation=self.settings.require_isolation)
        _ = grader.host  # start the sandbox host now: a broken sandbox fails here, not mid-grading
        self._warm[assignment.name] = (assignment, grader)
        while len(self._warm) > self.settings.max_warm:
            _, (_, old) = self._warm.popitem(last=False)
            old.close()
        self._changed()
        return grader

    def _changed(self) -> None:
        if self._report is not None:
            self._report(sorted(self._warm))

    def warm(self, name: str) -> None:
        """Start the sandbox host of an assignment now (while idle), so that its first upload is graded at once."""
        self.get(self.course.load(name))

    def check_sandbox(self) -> None:
        """Fail now, not on the first upload, when this host cannot sandbox student code.

        Raises:
            SandboxError: namespaces are unavailable and the portal requires them.
        """

        if not self.settings.require_isolation:
            return
        why = linux_sandbox_missing()
        if not why:
            probe = probe_isolation()
            why = "" if probe.full else probe.reason
        if why:
            raise SandboxError(f"full sandbox isolation is not available: {why}; see docs/security.md "
                               "(--allow-weak-sandbox only for trusted notebooks)")

    def drop(self, name: str) -> None:
        held = self._warm.pop(name, None)
        if held is not None:
            held[1].close()
            self._changed()

    def close(self) -> None:
        for name in list(self._warm):
            self.drop(name)


def grade_job(job: Job, *, worker: str, store: PortalStore, book: Any, graders: _Graders, files_dir: Path) -> None:
    """Grade one claimed submission and record the outcome (never raises for the submission's content)."""

    sub = job.submission
    try:
        assignment = graders.course.load(sub.assignment)
    except GraderError as exc:
        store.finish(sub.id, worker, state="failed", error=_INFRA_MESSAGE,
                     internal_error=f"the assignment could not be loaded: {exc.message}")
        return
    try:
        grader = graders.get(assignment)
        result = grader.grade_bytes(job.data, f"portal/{sub.id}/{_safe_name(sub.filename)}", sub.student)
    except Exception:
        graders.drop(assignment.name)  # a host in an unknown state is not reused
        store.finish(sub.id, worker, state="failed", error=_INFRA_MESSAGE, internal_error=traceback.format_exc())
        return
    try:
        done = finish(result, book, policy=assignment.late, submitted_at=sub.submitted_at,
                      show=lambda final: write_pages(final, assignment, feedback_folder(files_dir, sub.id)))
        result, gradebook_id = done.result, done.gradebook_id
    except (GraderError, OSError) as exc:
        store.finish(sub.id, worker, state="failed", error=_INFRA_MESSAGE,
                     internal_error=f"the result could not be saved: {exc}")
        return
    visible, visible_max = visible_points(result)
    store.finish(sub.id, worker, state="graded", score=result.score, max_score=result.max_score,
                 visible_score=visible, visible_max=visible_max,
                 error=result.error if result.status == "failed" else None, gradebook_id=gradebook_id)


def _warm_quietly(graders: _Graders, name: str) -> None:
    """Warm one assignment's host while idle; a broken one is reported when an upload needs it."""
    try:
        graders.warm(name)
    except Exception:
        graders.drop(name)


def _log_grading(store: PortalStore, job: Job, seconds: float) -> None:
    sub = store.submission(job.submission.id)
    if sub is None:
        return
    outcome = f"{sub.score:g} / {sub.max_score:g}" if sub.state == "graded" and sub.score is not None else sub.state
    print(f"rlgrade portal: submission {sub.id} ({sub.student}, {sub.assignment}): {outcome} in {seconds:.1f} s",
          file=sys.stderr, flush=True)


def _safe_name(filename: str) -> str:
    return sanitize_student_id(Path(filename).stem) + ".ipynb"


def _die_with_parent(parent_pid: int) -> None:
    """Make the kernel kill this process when the server dies, so that no grading outlives it."""
    try:
        from grader.sandbox.linux import PR_SET_PDEATHSIG, prctl  # noqa: PLC0415 - Linux only

        prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (ImportError, OSError, AttributeError):
        pass
    if os.getppid() != parent_pid:  # the server died before the line above took effect
        os._exit(1)


def worker_main(settings: WorkerSettings, worker: str, *, parent_pid: int, conn: mpc.Connection,
                wake: Any, stop: Any) -> None:
    """Body of one grading worker process: claim, grade, repeat, until ``stop`` is set."""
    _die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C in the server's terminal: the server stops us
    if settings.nice:
        with contextlib.suppress(OSError):
            os.nice(settings.nice)

    try:
        store = PortalStore(settings.db_path)
        book = Gradebook(settings.db_path)
        graders = _Graders(settings, report=lambda names: conn.send(("warm", names)))
        graders.check_sandbox()
    except Exception as exc:
        conn.send(("fatal", f"{type(exc).__name__}: {exc}"))
        return
    # Ready at once: the sandbox host of an assignment starts when its first upload is claimed, and the
    # others are warmed while the queue is empty. A server restarted under a queue grades within seconds
    # instead of warming every assignment first.
    conn.send(("ready", None))
    cold = list(graders.course.assignment_names()[: settings.max_warm])
    try:
        while not stop.is_set() and os.getppid() == parent_pid:
            wake.clear()
            job = store.claim(worker)
            if job is None:
                if cold:
                    _warm_quietly(graders, cold.pop(0))
                    continue
                wake.wait(settings.poll_s)
                continue
            if job.submission.assignment in cold:
                cold.remove(job.submission.assignment)
            started = time.monotonic()
            grade_job(job, worker=worker, store=store, book=book, graders=graders, files_dir=settings.files_dir)
            if settings.log:
                _log_grading(store, job, time.monotonic() - started)
    finally:
        graders.close()
        book.close()
        store.close()


# --------------------------------------------------------------------- the supervisor, in the server process


@dataclass
class _Slot:
    worker: str
    process: multiprocessing.process.BaseProcess
    conn: mpc.Connection
    started: float
    ready: bool = False
    warm: set[str] = field(default_factory=set)
    """Assignments whose sandbox host this worker keeps warm."""


@dataclass
class ServiceStatus:
    """What staff see of the grading workers."""

    workers: list[dict[str, Any]] = field(default_factory=list)
    last_error: str | None = None
    restarts: int = 0


class GradingService:
    """Keeps the grading worker processes running; see the module docstring.

    Args:
        settings: passed to every worker.
        workers: how many processes grade at once.
        watchdog_margin_s: see :data:`WATCHDOG_MARGIN_S`.
        stop_timeout_s: on :meth:`stop`, how long a worker may take to finish
            the submission it is grading before it is killed (and the
            submission goes back in the queue).
    """

    def __init__(self, settings: WorkerSettings, *, workers: int = 1, watchdog_margin_s: float = WATCHDOG_MARGIN_S,
                 stop_timeout_s: float = 10.0) -> None:
        if workers < 1:
            raise ValueError("a grading service needs at least one worker")
        self.settings = settings
        self.workers = workers
        self.watchdog_margin_s = watchdog_margin_s
        self.stop_timeout_s = stop_timeout_s
        self.status = ServiceStatus()
        self._ctx = multiprocessing.get_context("spawn")
        self._wake = self._ctx.Event()
        self._stop_workers = self._ctx.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._slots: list[_Slot] = []
        self._course = Course(settings.course_root)

    def start(self) -> None:
        """Start the supervisor thread (which starts the workers)."""
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._supervise, name="rlgrade-portal-grading", daemon=True)
        self._thread.start()

    def notify(self) -> None:
        """Wake an idle worker: a submission was just queued."""
        self._wake.set()

    def stop(self) -> None:
        """Stop the workers (a grading in progress gets ``stop_timeout_s`` to finish) and the supervisor."""
        self._stopping.set()
        self._stop_workers.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(self.stop_timeout_s + 30)
            self._thread = None

    # -- supervisor thread -------------------------------------------------

    def _spawn(self, index: int) -> _Slot:
        # The claim id names this process only: a claim by an earlier worker in the same slot is never taken
        # for its own.
        worker = f"{socket.gethostname()}:{os.getpid()}:w{index}:{os.urandom(4).hex()}"
        parent, child = self._ctx.Pipe(duplex=False)
        proc = self._ctx.Process(target=worker_main, name=f"rlgrade-portal-worker-{index}", daemon=True,
                                 args=(self.settings, worker),
                                 kwargs={"parent_pid": os.getpid(), "conn": child, "wake": self._wake,
                                         "stop": self._stop_workers})
        proc.start()
        child.close()
        return _Slot(worker, proc, parent, time.monotonic())

    def _supervise(self) -> None:
        store = PortalStore(self.settings.db_path)
        backoff = 1.0
        try:
            self._slots = [self._spawn(i) for i in range(self.workers)]
            while not self._stopping.is_set():
                self._poll_messages()
                for i, slot in enumerate(self._slots):
                    if not slot.process.is_alive():
                        code = slot.process.exitcode
                        requeued, failed = store.requeue_running(slot.worker, max_attempts=MAX_ATTEMPTS,
                                                                 reason=f"the grading worker died (exit code {code})")
                        if slot.ready and self.settings.log:
                            print(f"rlgrade portal: a grading worker died (exit code {code}); {requeued} submission(s)"
                                  f" back in the queue, {failed} marked failed; starting a new worker",
                                  file=sys.stderr, flush=True)
                        slot.conn.close()
                        if not slot.ready or time.monotonic() - slot.started < 5.0:
                            # Dying at start (no sandbox here, say): do not spin, try again later.
                            self._stopping.wait(backoff)
                            backoff = min(backoff * 2, 60.0)
                        else:
                            backoff = 1.0
                        if self._stopping.is_set():
                            break
                        self.status.restarts += 1
                        self._slots[i] = self._spawn(i)
                    elif self._hung(store, slot):
                        self._kill(slot)
                        self.status.restarts += 1
                        self._slots[i] = self._spawn(i)
                self._publish()
                self._stopping.wait(0.5)
        finally:
            self._shutdown(store)
            store.close()

    def _poll_messages(self) -> None:
        for slot in self._slots:
            try:
                while slot.conn.poll():
                    kind, payload = slot.conn.recv()
                    if kind == "ready":
                        slot.ready = True
                    elif kind == "warm":
                        slot.warm = {str(name) for name in payload}
                    elif kind == "fatal":
                        if str(payload) != self.status.last_error:
                            print(f"rlgrade portal: a grading worker could not start: {payload}", file=sys.stderr,
                                  flush=True)
                        self.status.last_error = str(payload)
            except (EOFError, OSError):
                continue

    def _hung(self, store: PortalStore, slot: _Slot) -> bool:
        for sub in store.submissions(states=("running",)):
            if sub.claimed_by != slot.worker or sub.claimed_at is None:
                continue
            try:
                budget = self._course.load(sub.assignment).limits.grading_wall_s
            except GraderError:
                budget = Limits().grading_wall_s
            limit = timedelta(seconds=budget + self.watchdog_margin_s)
            if now_utc() - parse_iso(sub.claimed_at) > limit:
                store.fail_running(slot.worker, f"grading took more than {limit.total_seconds():.0f} s; the worker "
                                                f"was killed at {iso(now_utc())}")
                print(f"rlgrade portal: submission {sub.id} hung for more than {limit.total_seconds():.0f} s: marked "
                      "failed, worker restarted", file=sys.stderr, flush=True)
                return True
        return False

    def _kill(self, slot: _Slot) -> None:
        if slot.process.is_alive():
            slot.process.kill()
        slot.process.join(10)
        slot.conn.close()

    def _shutdown(self, store: PortalStore) -> None:
        deadline = time.monotonic() + self.stop_timeout_s
        for slot in self._slots:
            slot.process.join(max(deadline - time.monotonic(), 0.1))
        for slot in self._slots:
            if slot.process.is_alive():
                self._kill(slot)
            # Stopped on purpose: what it was grading goes back in the queue, and the try does not count.
            store.requeue_running(slot.worker, count_attempt=False, reason="the server stopped")
        self._publish()

    def _publish(self) -> None:
        self.status.workers = [{"worker": s.worker, "pid": s.process.pid, "alive": s.process.is_alive(),
                                "ready": s.ready, "warm": sorted(s.warm)} for s in self._slots]
