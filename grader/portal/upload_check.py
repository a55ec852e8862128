"""Checking an uploaded notebook off the web server's request threads, in processes with a CPU budget.

Reading and validating a notebook (:func:`grader.course.notebook.read_notebook_bytes`) costs CPU in
proportion to what the student sends, and a student chooses what they send: a notebook of 100,000 empty
cells, or one whose damage makes validation repeat itself, once took minutes of CPU in a request thread,
holding one of the server's few threads and slowing every other page. So the portal checks uploads in
:class:`NotebookChecker`'s worker processes:

- **counted first**: before any check, the upload takes one of the student's uploads for the hour
  (:meth:`~grader.records.portal_store.PortalStore.begin_upload`), so refusals count too;
- **capped**: a notebook with more than :data:`MAX_CELLS` cells or :data:`MAX_OUTPUTS` stored outputs is
  refused as soon as it is parsed, in milliseconds, with a message that says so;
- **bounded in CPU**: each check may use :data:`CPU_BUDGET_S` seconds of the checker's CPU (a profiling
  timer stops it cleanly; ``RLIMIT_CPU`` a second later kills a check stuck inside C code, and the
  process is replaced) and :data:`WALL_LIMIT_S` seconds in all;
- **niced**: checkers run below the grading workers, so the web pages and the grading keep the CPU they need;
- **one at a time per student**: a second upload while the first is being checked is refused (and
  counted), so one student holds at most one checker;
- **a CPU allowance per student**: once a student's checks used :data:`STUDENT_CPU_S` seconds within
  :data:`STUDENT_WINDOW_S`, their next uploads are refused unchecked until that CPU leaves the window
  (a real notebook's check takes milliseconds; this matters when the upload limit is off or high).

The request thread only waits on a pipe: it spends no CPU on the notebook beyond reading the body.
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing
import multiprocessing.connection as mpc
import os
import queue
import signal
import threading
import time
from dataclasses import dataclass
from typing import Any

__all__ = ["CPU_BUDGET_S", "MAX_CELLS", "MAX_OUTPUTS", "STUDENT_CPU_S", "STUDENT_WINDOW_S", "WALL_LIMIT_S",
           "NotebookChecker", "Verdict"]

MAX_CELLS = 2_000
"""Most cells an uploaded notebook may have (course notebooks have tens to a few hundred)."""
MAX_OUTPUTS = 20_000
"""Most stored outputs, over all cells (they are stripped before grading, but are validated first)."""
CPU_BUDGET_S = 2.0
"""CPU seconds one check may take (a 20 MB notebook of real work validates in well under a second)."""
WALL_LIMIT_S = 60.0
"""Seconds a request waits for its check in all (a loaded machine slows the niced checkers down)."""
STUDENT_CPU_S = 6.0
"""Checking CPU one student may use within :data:`STUDENT_WINDOW_S` (three notebooks at the budget)."""
STUDENT_WINDOW_S = 600.0
CHECKER_NICE = 10
"""Below the grading workers (:data:`grader.portal.queue_worker.NICE`, 5) and the web server (0): a real
notebook's check takes milliseconds of CPU, so it hardly waits even on a busy machine, while a student who
sends costly notebooks over and over (with no upload limit, say) takes CPU from neither the pages nor the
grading, only what they leave over (measured in ``bench/bench_portal_rush.py --abusive``)."""


@dataclass(frozen=True)
class Verdict:
    """What the check of one upload found."""

    ok: bool
    """The notebook can be queued for grading."""
    message: str | None = None
    """Why it was refused, for the student (``None`` when accepted)."""
    cpu_s: float = 0.0
    """CPU seconds the checker spent on it."""


class _OverBudget(BaseException):
    """Raised by the profiling timer in a checker: a BaseException, so no ``except Exception`` of the code
    being timed can swallow it and turn it into a misleading message."""


def _refuse_cap(name: str, what: str, count: int, cap: int) -> str:
    return (f"`{name}` has {count:,} {what}; the portal accepts notebooks of up to {cap:,}. This is not a course "
            "notebook as handed out: download the assignment's notebook again, copy your answers into it, and "
            "upload that.")


def _count(raw: Any) -> tuple[int, int]:
    """``(cells, outputs)`` of a parsed notebook (v4's ``cells``, or v3's worksheets); 0 for what is no notebook."""
    if not isinstance(raw, dict):
        return 0, 0
    cells: list[Any] = []
    if isinstance(raw.get("cells"), list):
        cells = raw["cells"]
    elif isinstance(raw.get("worksheets"), list):
        for sheet in raw["worksheets"]:
            if isinstance(sheet, dict) and isinstance(sheet.get("cells"), list):
                cells.extend(sheet["cells"])
    outputs = sum(len(c["outputs"]) for c in cells if isinstance(c, dict) and isinstance(c.get("outputs"), list))
    return len(cells), outputs


def check_notebook(data: bytes, name: str) -> str | None:
    """Check one notebook in this process: ``None`` if it can be graded, else why not (for the student).

    The caps come first (one ``json.loads``, at C speed), then the full reading and validation.
    """
    from grader.core.errors import NotebookError  # noqa: PLC0415 - loaded in the checker process only
    from grader.course.notebook import read_notebook_bytes  # noqa: PLC0415 - as above

    # Each cell has one "cell_type" key; a JSON string cannot hold that text with both quotes unescaped, so
    # this count (microseconds per megabyte) is a cell count a student cannot inflate by accident. Escaped
    # keys ("cell\u005ftype") are counted after parsing, below.
    if (quick := data.count(b'"cell_type"')) > MAX_CELLS:
        return _refuse_cap(name, "cells", quick, MAX_CELLS)
    try:
        raw = json.loads(data)
    except (ValueError, RecursionError):
        raw = None  # read_notebook_bytes says what is wrong, in its words
    cells, outputs = _count(raw)
    del raw
    if cells > MAX_CELLS:
        return _refuse_cap(name, "cells", cells, MAX_CELLS)
    if outputs > MAX_OUTPUTS:
        return _refuse_cap(name, "stored outputs", outputs, MAX_OUTPUTS)
    try:
        read_notebook_bytes(data, name=name)
    except NotebookError as exc:
        return exc.message
    return None


def _over_budget_message(name: str, budget_s: float) -> str:
    return (f"Checking `{name}` took more than the {budget_s:g} s of CPU the portal allows for one upload, so it "
            "was not accepted. A notebook as handed out takes a fraction of that: it has far too many cells or "
            "outputs, or is damaged. Download the assignment's notebook again, copy your answers into it, and "
            "upload that (it counted as one of your uploads this hour).")


def _cpu_now() -> float:
    usage = os.times()
    return usage.user + usage.system


def checker_main(conn: mpc.Connection, *, parent_pid: int, nice: int) -> None:
    """Body of one checker process: receive ``(name, budget)`` and the bytes, answer ``(message, cpu_s)``.

    It ends when the server's end of the pipe closes (the server stopped or died): no parent-death signal,
    which Linux ties to the *thread* that started the process, and checkers start from request threads.
    """
    if os.getppid() != parent_pid:  # the server died before we got here
        return
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C in the server's terminal: the server stops us
    if nice:
        with contextlib.suppress(OSError):
            os.nice(nice)
    # Imported and exercised once, before the first upload arrives (the schema validator is built lazily).
    check_notebook(b'{"cells": [], "metadata": {}, "nbformat": 4, "nbformat_minor": 5}', "warm-up.ipynb")

    def over_budget(signum: int, frame: Any) -> None:
        raise _OverBudget

    signal.signal(signal.SIGPROF, over_budget)
    try:
        import resource  # noqa: PLC0415 - POSIX only; elsewhere the profiling timer and the wall limit hold
    except ImportError:
        resource = None  # type: ignore[assignment]
    while True:
        try:
            name, budget_s = conn.recv()
            data = conn.recv_bytes()
        except (EOFError, OSError):
            return
        start = _cpu_now()
        if resource is not None:
            # The backstop for a check stuck in one long C call (the timer's handler runs between bytecodes):
            # SIGXCPU kills this process a second after the budget, and the server starts another.
            soft = math.ceil(start + budget_s) + 1
            _, hard = resource.getrlimit(resource.RLIMIT_CPU)
            with contextlib.suppress(ValueError, OSError):
                resource.setrlimit(resource.RLIMIT_CPU, (soft if hard == resource.RLIM_INFINITY else min(soft, hard),
                                                         hard))
        try:
            signal.setitimer(signal.ITIMER_PROF, budget_s)
            try:
                message = check_notebook(data, name)
            finally:
                signal.setitimer(signal.ITIMER_PROF, 0)
        except _OverBudget:
            message = _over_budget_message(name, budget_s)
        del data
        try:
            conn.send((message, _cpu_now() - start))
        except (BrokenPipeError, OSError):
            return


class _Checker:
    """One checker process and the parent's end of its pipe."""

    def __init__(self, ctx: Any, nice: int) -> None:
        self.conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=checker_main, name="rlgrade-portal-checker", daemon=True, args=(child,),
                                   kwargs={"parent_pid": os.getpid(), "nice": nice})
        self.process.start()
        child.close()

    def kill(self) -> None:
        with contextlib.suppress(Exception):
            self.process.kill()
            self.process.join(5)
        with contextlib.suppress(Exception):
            self.conn.close()


class NotebookChecker:
    """A few checker processes, shared by the request threads; see the module docstring.

    Processes start with the first upload (or :meth:`start`); a checker that ran over its budget is
    killed and replaced. Thread-safe.

    Args:
        processes: how many uploads are checked at once.
        cpu_budget_s: CPU seconds one check may take.
        wall_limit_s: seconds a request waits for a checker and its answer, in all.
        nice: niceness of the checker processes.
    """

    def __init__(self, *, processes: int | None = None, cpu_budget_s: float = CPU_BUDGET_S,
                 wall_limit_s: float = WALL_LIMIT_S, nice: int = CHECKER_NICE, student_cpu_s: float = STUDENT_CPU_S,
                 student_window_s: float = STUDENT_WINDOW_S) -> None:
        self.processes = processes or max(1, min(2, os.cpu_count() or 1))
        self.cpu_budget_s = cpu_budget_s
        self.wall_limit_s = wall_limit_s
        self.nice = nice
        self.student_cpu_s = student_cpu_s
        self.student_window_s = student_window_s
        self._spent: dict[str, list[tuple[float, float]]] = {}
        """Per owner, ``(time.monotonic(), CPU seconds)`` of their checks within the window."""
        self._ctx = multiprocessing.get_context("spawn")
        self._lock = threading.Lock()
        self._idle: queue.Queue[_Checker | None] = queue.Queue()
        self._started = False
        self._closed = False
        self._busy_owners: set[str] = set()
        self._all: list[_Checker] = []

    def start(self) -> None:
        """Start the checker processes now (they import the notebook reader before the first upload)."""
        with self._lock:
            if self._started or self._closed:
                return
            self._started = True
            for _ in range(self.processes):
                self._add()

    def _add(self) -> None:
        # Called with the lock held, or after a checker was taken out of service.
        checker = _Checker(self._ctx, self.nice)
        self._all.append(checker)
        self._idle.put(checker)

    def check(self, data: bytes, name: str, *, owner: str | None = None) -> Verdict:
        """Check one upload in a checker process; the calling thread only waits.

        Args:
            data: the file as uploaded.
            name: its file name, for messages.
            owner: who sent it: while an upload of theirs is being checked, another is refused at once.
        """
        self.start()
        if owner is not None:
            with self._lock:
                if owner in self._busy_owners:
                    return Verdict(False, "Your previous upload is still being checked: wait for its page, then "
                                          "upload again if you need to (this one was not accepted, and counted as "
                                          "one of your uploads this hour).")
                message = self._throttled(owner)
                if message is not None:
                    return Verdict(False, message)
                self._busy_owners.add(owner)
        verdict = Verdict(False)
        try:
            verdict = self._check(data, name)
            return verdict
        finally:
            if owner is not None:
                with self._lock:
                    self._busy_owners.discard(owner)
                    self._spent.setdefault(owner, []).append((time.monotonic(), verdict.cpu_s))

    def throttled(self, owner: str) -> str | None:
        """Why ``owner``'s uploads are refused unchecked for now (their checks' CPU allowance is spent), or ``None``.

        The web server asks before it even parses a large upload's body.
        """
        with self._lock:
            return self._throttled(owner)

    def _throttled(self, owner: str) -> str | None:
        wait_s = self._wait_for_cpu(owner)
        if wait_s <= 0:
            return None
        return (f"Your last uploads took {self.student_cpu_s:g} s of CPU to check, the most the portal gives one "
                f"student in {self.student_window_s / 60:g} minutes: this one was not checked. Upload again in "
                f"{math.ceil(wait_s / 60):g} minute(s), a notebook as handed out (it counted as one of your uploads "
                "this hour).")

    def _wait_for_cpu(self, owner: str) -> float:
        """Seconds until ``owner``'s checks within the window use less than their CPU allowance (0: now)."""
        now = time.monotonic()
        spent = [(t, c) for t, c in self._spent.get(owner, []) if t > now - self.student_window_s]
        if not spent:
            self._spent.pop(owner, None)
            return 0.0
        self._spent[owner] = spent
        total = sum(c for _, c in spent)
        if total < self.student_cpu_s:
            return 0.0
        for t, c in spent:  # oldest first: the allowance is back once enough of it has left the window
            total -= c
            if total < self.student_cpu_s:
                return max(t + self.student_window_s - now, 0.0)
        return self.student_window_s  # not reached: with every check gone, nothing is spent

    def _check(self, data: bytes, name: str) -> Verdict:
        deadline = time.monotonic() + self.wall_limit_s
        try:
            checker = self._idle.get(timeout=self.wall_limit_s)
        except queue.Empty:
            return Verdict(False, "The portal is busy checking other uploads: try again in a minute (this upload "
                                  "was not accepted).")
        if checker is None:  # closed meanwhile
            self._idle.put(None)
            return Verdict(False, "The portal is stopping: upload again in a minute.")
        healthy = False
        try:
            checker.conn.send((name, self.cpu_budget_s))
            checker.conn.send_bytes(data)
            if checker.conn.poll(max(deadline - time.monotonic(), 0.0)):
                message, cpu_s = checker.conn.recv()
                healthy = True
                return Verdict(message is None, message, float(cpu_s))
            # No answer in time: the machine is overloaded, or the check is stuck; either way it goes.
            return Verdict(False, _over_budget_message(name, self.cpu_budget_s), self.cpu_budget_s)
        except (EOFError, OSError):
            # The process died: RLIMIT_CPU killed a check stuck in C code past its budget.
            return Verdict(False, _over_budget_message(name, self.cpu_budget_s), self.cpu_budget_s)
        finally:
            if healthy:
                self._idle.put(checker)
            else:
                checker.kill()
                with self._lock:
                    if checker in self._all:
                        self._all.remove(checker)
                    if not self._closed:
                        self._add()

    def close(self) -> None:
        """Stop every checker process."""
        with self._lock:
            self._closed = True
            checkers, self._all = self._all, []
        self._idle.put(None)
        for checker in checkers:
            checker.kill()
