"""Worker processes for a batch, with a watchdog.

Each worker process owns one :class:`~grader.engine.grading.AssignmentGrader` (and so
one warm sandbox host) and grades one submission at a time. The parent gives
each task a wall-clock deadline: the longest a grading can last
(``Limits.grading_wall_s``: two gradings, each up to the submission's
wall-clock safety cap) plus a margin. A worker that hangs past it, or dies,
is killed and replaced, and its submission gets an ``error`` result instead
of stopping the batch. Results travel between
the parent and its own workers (both trusted grader processes); nothing here
touches student data except through the grader.

On Linux a worker is forked from the batch process when that process runs a
single thread (the batch starts its pool before any thread of its own): it
starts with the grader already imported, a quarter of a second sooner than a
fresh interpreter. Elsewhere, or beside other threads (a fork copies locks
another thread may hold), workers are spawned. Either way the sandbox host a
worker starts is a fresh interpreter: no grader memory reaches student code.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection as mpc
import os
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from grader.core.errors import SandboxError
from grader.core.results import SubmissionResult
from grader.course.config import Assignment
from grader.engine.grading import AssignmentGrader
from grader.runners.finish import infrastructure_failure
from grader.sandbox.host import linux_sandbox_missing, probe_isolation
from grader.sandbox.linux import set_parent_death_signal

WATCHDOG_MARGIN_S = 60.0
START_TIMEOUT_S = 180.0


def _worker_main(conn: mpc.Connection, parts: list[tuple[Assignment, tuple[Path, ...]]], require_isolation: bool,
                 parent_pid: int, prepared: list[Any] | None = None) -> None:


    # If the batch process dies (even by SIGKILL), this worker and its sandboxes die too.
    set_parent_death_signal(signal.SIGKILL)
    if os.getppid() != parent_pid:
        return

    graders: dict[int, Any] = {}

    def grader_for(part: int) -> Any:
        """The grader of one assignment of the pool, made (and its sandbox host started) on first use."""
        if part not in graders:
            assignment, forbidden = parts[part]
            grader = (prepared[part] if prepared else None) or AssignmentGrader(
                assignment, forbidden=forbidden, require_isolation=require_isolation)
            _ = grader.host
            graders[part] = grader
        return graders[part]

    try:
        grader_for(0)
    except Exception as exc:
        conn.send(("fatal", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", None))
    while True:
        try:
            task = conn.recv()
        except EOFError:
            break
        if task is None:
            break
        key, path, student, part = task
        try:
            result = grader_for(part).grade_file(Path(path), student)
            conn.send(("done", (key, result)))
        except Exception:
            conn.send(("crash", (key, traceback.format_exc())))
    for grader in graders.values():
        grader.close()


def start_method() -> str:
    """``fork`` on Linux when this process runs one thread only, else ``spawn`` (see the module's docstring)."""
    if sys.platform == "linux" and threading.active_count() == 1:
        return "fork"
    return "spawn"


@dataclass
class _Slot:
    process: multiprocessing.process.BaseProcess
    conn: mpc.Connection
    task: tuple[Any, str, str, int] | None = None
    deadline: float = 0.0
    ready: bool = False


class WorkerPool:
    """N grading processes fed from a queue; yields ``(key, result)`` as submissions finish.

    A pool grades one assignment, or several (``others``): each worker then keeps a grader (and a warm
    sandbox host) per assignment it has met, and a task names its assignment by its index, 0 being
    ``assignment``. One pool over several assignments keeps every worker busy until the last submission
    of them all, where one pool per assignment leaves workers idle at the end of each.
    """

    def __init__(self, assignment: Assignment, workers: int, forbidden: tuple[Path, ...],
                 require_isolation: bool, watchdog_margin_s: float | None = None, *,
                 others: Sequence[tuple[Assignment, tuple[Path, ...]]] = ()) -> None:
        self.parts = [(assignment, forbidden), *others]
        self.assignment = assignment
        self.workers = workers
        self.require_isolation = require_isolation
        self.margin = WATCHDOG_MARGIN_S if watchdog_margin_s is None else watchdog_margin_s
        self._slots: list[_Slot] = []
        self._prepared: list[Any] | None = None

    def task_timeout(self, part: int = 0) -> float:
        """The watchdog's deadline for one grading of assignment ``part``: its longest grading plus a margin."""
        return self.parts[part][0].limits.grading_wall_s + self.margin

    def start(self, count: int) -> None:
        """Start ``count`` workers now (they warm while the caller does other work); :meth:`run` uses them."""
        if not self._slots:
            self._slots = [self._start() for _ in range(max(1, min(self.workers, count)))]

    def _start(self) -> _Slot:
        # typeshed's BaseContext lacks Process and Pipe's precise types, which every concrete context has.
        ctx: Any = multiprocessing.get_context(start_method())
        prepared = self._prepare() if ctx.get_start_method() == "fork" else None
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker_main, args=(child, self.parts, self.require_isolation, os.getpid(),
                                                      prepared), daemon=True)
        proc.start()
        child.close()
        return _Slot(proc, parent, deadline=time.monotonic() + START_TIMEOUT_S)

    def _stop(self, slot: _Slot) -> None:
        try:
            slot.conn.close()
        except OSError:
            pass
        if slot.process.is_alive():
            slot.process.kill()
        slot.process.join(10)

    def run(self, tasks: Sequence[tuple[Any, ...]]) -> Iterator[tuple[Any, SubmissionResult]]:
        """Grade ``(key, path, student, sha256[, part])`` tasks in order; every task yields exactly one result.

        ``part`` is the index of the task's assignment (0, this pool's ``assignment``, when left out).
        """

        queue = deque(t if len(t) == 5 else (*t, 0) for t in tasks)
        # (key, path, student, sha256, part) by key.
        meta: dict[Any, tuple[Any, ...]] = {t[0]: t for t in queue}
        try:
            if tasks:
                self.start(len(tasks))
            while queue or any(s.task for s in self._slots):
                self._dispatch(queue)
                finished: list[tuple[Any, SubmissionResult]] = []
                conns = [s.conn for s in self._slots]
                for conn in mpc.wait(conns, timeout=1.0):
                    slot = next(s for s in self._slots if s.conn is conn)
                    payload: Any
                    try:
                        kind, payload = slot.conn.recv()
                    except (EOFError, OSError):
                        kind, payload = "died", None
                    if kind == "ready":
                        slot.ready = True
                    elif kind == "fatal":
                        raise SandboxError(str(payload))
                    elif kind == "done":
                        slot.task = None
                        finished.append(payload)
                    elif kind == "crash":
                        key, tb = payload
                        slot.task = None
                        _, path, student, sha, part = meta[key]
                        finished.append((key, infrastructure_failure(
                            self.parts[part][0], student, path, sha, f"internal error: {tb.strip().splitlines()[-1]}")))
                    else:
                        finished.extend(self._replace(slot, meta, "the grading worker died"))
                now = time.monotonic()
                for slot in list(self._slots):
                    if now > slot.deadline and (slot.task is not None or not slot.ready):
                        if not slot.ready:
                            raise SandboxError("a grading worker did not start")
                        limit = self.task_timeout(slot.task[3] if slot.task else 0)
                        finished.extend(self._replace(slot, meta, f"grading hung for more than {limit:.0f} s"))
                # The next submissions go out before the caller stores these results, so that no worker
                # waits while the batch writes feedback pages and the gradebook.
                self._dispatch(queue)
                yield from finished
        finally:
            self.close()

    def close(self) -> None:
        """Stop every worker (asked first, killed after 10 s); :meth:`run` does it when it ends."""
        slots, self._slots = self._slots, []
        for slot in slots:
            try:
                slot.conn.send(None)
            except (OSError, BrokenPipeError):
                pass
        for slot in slots:
            slot.process.join(10)
            self._stop(slot)

    def _prepare(self) -> list[Any]:
        """For forked workers: the graders set up once here (checks loaded, template read and validated,
        isolation probed) that every fork inherits. Each worker starts their sandbox hosts, fresh interpreters."""
        if self._prepared is None:
            self._prepared = []
            for assignment, forbidden in self.parts:
                try:
                    grader = AssignmentGrader(assignment, forbidden=forbidden, require_isolation=self.require_isolation)
                except Exception:
                    grader = None
                self._prepared.append(grader)
            if not linux_sandbox_missing():
                probe_isolation()
        return self._prepared

    @property
    def busy(self) -> int:
        """How many workers are grading a submission now."""
        return sum(1 for s in self._slots if s.task is not None)

    def _dispatch(self, queue: deque[tuple[Any, ...]]) -> None:
        for slot in self._slots:
            if slot.ready and slot.task is None and queue:
                key, path, student, _sha, part = queue.popleft()
                slot.task = (key, path, student, part)
                slot.deadline = time.monotonic() + self.task_timeout(part)
                slot.conn.send(slot.task)

    def _replace(self, slot: _Slot, meta: dict[Any, Any], why: str) -> Iterator[tuple[Any, SubmissionResult]]:
        task = slot.task
        self._stop(slot)
        self._slots[self._slots.index(slot)] = self._start()
        if task is not None:
            key, path, student, part = task
            yield key, infrastructure_failure(self.parts[part][0], student, path, meta[key][3], why)
