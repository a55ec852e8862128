"""The student's code as the trusted side reaches it: a proxy with a narrow, plain-data interface.

:class:`StudentProxy` is what ``ctx.student`` is in a check. Two students implement it: one in a sandbox
(:mod:`grader.boundary.sandboxed`) and one in this process (:mod:`grader.boundary.local`). Every value
crosses :mod:`grader.core.wire` either way, so a check sees the same data from both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from grader.core.wire import Ref


class StudentProxy:
    """The student side as the checks see it. Implemented over a sandbox or in-process.

    Every method takes the name of something the notebook defines; values come
    back as plain data only.
    """

    separate_process = False
    """The student's code runs in another process (a round trip costs a message each way)."""

    def has(self, name: str) -> bool:
        raise NotImplementedError

    def get(self, name: str) -> Any:
        raise NotImplementedError

    def call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        raise NotImplementedError

    def call_soon(self, name: str, *args: Any, **kwargs: Any) -> PendingCall:
        """Start ``call(name, *args, **kwargs)`` without waiting for it; ``.result()`` waits for its value.

        Calls run on the student side one after another, in the order they were
        made, whether sent with :meth:`call` or this; read the results in that
        order too. Across the sandbox's boundary the next call is then already
        waiting when one finishes, and the grader works (steps its environments)
        while the student code runs. In process the call runs at once and its
        outcome, value or exception, is kept for ``result()``.
        """
        try:
            value = self.call(name, *args, **kwargs)
        except Exception as exc:  # raised again by result(), where a remote call raises it
            return PendingCall.failed(exc)
        return PendingCall.done(value)

    def new(self, name: str, *args: Any, **kwargs: Any) -> RemoteObject:
        """Call ``name`` (usually a class) and keep the result on the student side."""
        raise NotImplementedError

    def harness(self, code: str) -> None:
        """Define grader-written helper code on the student side (it must hold no secrets)."""
        raise NotImplementedError

    def release(self, handle: str) -> None:
        raise NotImplementedError

    def seed(self, seed: int) -> None:
        """Seed ``random``, numpy and torch on the student side."""
        raise NotImplementedError

    def run_code(self, source: str, label: str = "test") -> CodeRun:
        """Execute a code cell in the student's namespace (nbgrader-style test cells).

        Runs *beside* the student's code, so its outcome is only as trustworthy as
        that code: native checks are the trusted kind.
        """
        raise NotImplementedError


class PendingCall:
    """A call on the student side whose outcome has not been read yet (see :meth:`StudentProxy.call_soon`)."""

    def __init__(self, wait: Callable[[], Any]) -> None:
        self._wait: Callable[[], Any] | None = wait
        self._value: Any = None
        self._error: BaseException | None = None

    @classmethod
    def done(cls, value: Any) -> PendingCall:
        """A call that has already returned ``value``."""
        pending = cls(lambda: value)
        pending.result()
        return pending

    @classmethod
    def failed(cls, error: Exception) -> PendingCall:
        """A call that has already raised ``error`` (raised again by every ``result()``)."""
        pending = cls(lambda: None)
        pending._wait, pending._error = None, error
        return pending

    def result(self) -> Any:
        """The call's value (waiting for it the first time); raises what :meth:`StudentProxy.call` would."""
        if self._wait is not None:
            wait, self._wait = self._wait, None
            try:
                self._value = wait()
            except BaseException as exc:
                self._error = exc
                raise
        if self._error is not None:
            raise self._error
        return self._value


@dataclass(frozen=True)
class CodeRun:
    """What a cell run with :meth:`StudentProxy.run_code` produced (plain data)."""

    error: dict[str, Any] | None
    """``ename``, ``evalue``, ``traceback`` if the code raised, else ``None``."""
    outputs: list[dict[str, Any]]
    """nbformat outputs (stream, execute_result, display_data, error)."""

    def last_value(self) -> Any:
        """The ``text/plain`` of the last ``execute_result``, if any."""
        for out in reversed(self.outputs):
            if out.get("output_type") == "execute_result":
                return out.get("data", {}).get("text/plain")
        return None


@dataclass
class RemoteObject:
    """An object that lives on the student side (an agent, a network)."""

    proxy: StudentProxy
    handle: str
    type_name: str = ""

    @property
    def ref(self) -> Ref:
        """Pass this object as an argument of another call."""
        return Ref("@" + self.handle)

    def call(self, method: str, *args: Any, **kwargs: Any) -> Any:
        return self.proxy.call(f"@{self.handle}.{method}", *args, **kwargs)

    def get(self, attr: str) -> Any:
        return self.proxy.get(f"@{self.handle}.{attr}")

    def has(self, attr: str) -> bool:
        return self.proxy.has(f"@{self.handle}.{attr}")

    def release(self) -> None:
        self.proxy.release(self.handle)


def harness_ref(name: str) -> Ref:
    """Refer to an object defined with :meth:`StudentProxy.harness`."""
    return Ref("harness:" + name)
