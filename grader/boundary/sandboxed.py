"""Run a notebook inside a sandbox and expose the student's names to the checks.

:class:`SandboxStudent` implements :class:`grader.checks.StudentProxy` over a
:class:`grader.sandbox.interface.Sandbox`: every call is one framed request, every
answer is plain data, every wait is bounded by the current budget (CPU time
with a wall-clock safety cap, :mod:`grader.core.budgets`). :func:`run_cell`
executes one of the submission's code cells and records what happened to it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from grader.boundary.proxy import CodeRun, PendingCall, RemoteObject, StudentProxy
from grader.core.budgets import Budget, Expiry
from grader.core.errors import ProtocolError, SandboxError, SandboxTimeout
from grader.core.outcomes import CheckTimeout, MissingName, StudentCodeError, UnanswerableCall
from grader.core.results import CellRun
from grader.course.notebook import CodeCell
from grader.sandbox.interface import Sandbox


class SandboxStudent(StudentProxy):
    """The checks' view of one sandboxed notebook.

    Attributes:
        budget: what the current requests may use (the grading loop gives each
            check its own, inside the submission's).
    """

    separate_process = True

    def __init__(self, box: Sandbox, budget: Budget) -> None:
        self.box = box
        self.budget = budget
        self._handles = 0

    def _request(self, message: dict[str, Any], what: str) -> dict[str, Any]:
        return self._receive(self._send(message, what), what, message.get("target"))

    def _send(self, message: dict[str, Any], what: str) -> str:
        if self.budget.poll() is not None:
            raise CheckTimeout(f"time ran out before {what}")
        return self.box.send(message)

    def _receive(self, rid: str, what: str, target: str | None) -> dict[str, Any]:
        try:
            reply = self.box.receive(rid, self.budget)
        except SandboxTimeout:
            # No measured time in the message: two gradings of one file must read the same.
            raise CheckTimeout(f"{what} did not finish in time") from None
        status = reply.get("status")
        if status == "missing":
            raise MissingName(str(reply.get("name", target)))
        if status == "raised":
            raise StudentCodeError(what, str(reply.get("ename")), str(reply.get("evalue")),
                                   [str(x) for x in reply.get("traceback") or []])
        if status != "ok":
            raise UnanswerableCall(what, str(reply.get("error", "unknown error")))
        return reply

    @staticmethod
    def _label(target: str) -> str:
        if target.startswith("@"):
            return "`" + target.split(".", 1)[-1] + "(...)`"
        return f"`{target}(...)`"

    def has(self, name: str) -> bool:
        return bool(self._request({"op": "has", "target": name}, f"looking up `{name}`").get("exists"))

    def kind(self, name: str) -> str | None:
        """``class``, ``callable``, ``value`` or ``None`` when the name is not defined."""
        return self._request({"op": "has", "target": name}, f"looking up `{name}`").get("kind")

    def get(self, name: str) -> Any:
        return self._request({"op": "get", "target": name}, f"reading `{name}`").get("value")

    def call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        reply = self._request({"op": "call", "target": name, "args": list(args), "kwargs": kwargs},
                              self._label(name))
        return reply.get("value")

    def call_soon(self, name: str, *args: Any, **kwargs: Any) -> PendingCall:
        what = self._label(name)
        rid = self._send({"op": "call", "target": name, "args": list(args), "kwargs": kwargs}, what)
        return PendingCall(lambda: self._receive(rid, what, name).get("value"))

    def new(self, name: str, *args: Any, **kwargs: Any) -> RemoteObject:
        self._handles += 1
        handle = f"h{self._handles}"
        reply = self._request({"op": "call", "target": name, "args": list(args), "kwargs": kwargs,
                               "store_as": handle, "want_value": False}, self._label(name))
        return RemoteObject(self, handle, str(reply.get("type", "")))

    def harness(self, code: str) -> None:
        self._request({"op": "harness", "code": code}, "setting up the check")

    def release(self, handle: str) -> None:
        self._request({"op": "release", "name": handle}, "releasing an object")

    def seed(self, seed: int) -> None:
        self._request({"op": "seed", "seed": int(seed)}, "seeding")

    def run_code(self, source: str, label: str = "test") -> CodeRun:
        reply = self._request({"op": "run_cell", "code": source, "label": label}, f"running {label}")
        outputs = [o for o in reply.get("outputs") or [] if isinstance(o, dict)]
        error = reply.get("error") if isinstance(reply.get("error"), dict) else None
        return CodeRun(error, outputs)


@dataclass
class CellOutcome:
    """A cell's record plus its nbformat outputs."""

    run: CellRun
    outputs: list[dict[str, Any]] = field(default_factory=list)
    execution_count: int | None = None
    fatal: bool = False
    """The process died while this cell ran (it is skipped when the notebook is replayed)."""


def _error_text(error: dict[str, Any] | None) -> str:
    if not error:
        return ""
    evalue = str(error.get("evalue", "") or "")
    return f"{error.get('ename', 'Error')}: {evalue}" if evalue else str(error.get("ename", "Error"))


def run_cell(box: Sandbox, cell: CodeCell, budget: Budget) -> CellOutcome:
    """Execute one cell within ``budget``; the cell's errors, timeout or a dead process become its outcome."""
    start = time.monotonic()
    try:
        reply = box.request({"op": "run_cell", "code": cell.source, "label": cell.label}, budget=budget)
    except SandboxTimeout as exc:
        return CellOutcome(CellRun(cell.index, "timeout", time.monotonic() - start,
                                   cell_timeout_message(cell.label, exc.expiry or Expiry(budget, cap=False), budget)),
                           fatal=not box.alive)
    except ProtocolError:
        box.kill("the notebook wrote into the grader's channel")
        return CellOutcome(CellRun(cell.index, "error", time.monotonic() - start,
                                   f"Cell [{cell.label}] stopped the notebook: it interfered with the grader's "
                                   "channel (patched json or wrote into the grader's connection)."), fatal=True)
    except SandboxError as exc:
        box.kill()
        return CellOutcome(CellRun(cell.index, "error", time.monotonic() - start,
                                   f"Cell [{cell.label}] stopped the notebook: {exc}"), fatal=True)
    raw_outputs = reply.get("outputs")
    outputs = raw_outputs if isinstance(raw_outputs, list) else []
    error = reply.get("error") if isinstance(reply.get("error"), dict) else None
    status = "error" if error else "ok"
    return CellOutcome(CellRun(cell.index, status, time.monotonic() - start, _error_text(error)),
                       [o for o in outputs if isinstance(o, dict)],
                       reply.get("execution_count") if isinstance(reply.get("execution_count"), int) else None)


WAITING = ("the code was waiting (time.sleep, input(), a lock, a network call) rather than computing, or the "
           "machine was too busy to run it. When this happens the notebook is graded a second time from the start; "
           "this was the second time. Remove any wait from the code.")
"""Why a wall-clock safety cap runs out, as the student reads it after the second grading."""


def cell_timeout_message(label: str, expiry: Expiry, cell_budget: Budget) -> str:
    """What a student reads about a cell stopped by ``expiry``: budgets as configured, never measured times."""
    budget = expiry.budget
    if expiry.cap:
        return (f"Cell [{label}] was stopped by {budget.what}'s wall-clock safety cap ({budget.cap_s:g} s) before "
                f"{budget.what} had used its {budget.describe()}: {WAITING}")
    if budget is cell_budget:
        return f"Cell [{label}] did not finish within {budget.describe()} and was stopped."
    return (f"Cell [{label}] was stopped: {budget.what} used up its total budget of {budget.describe()} "
            "(all cells and checks together).")
