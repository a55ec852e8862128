"""What the rest of the grader may ask of a sandbox and of the host that starts sandboxes.

Two hosts implement it: the Linux one (:class:`~grader.sandbox.host.SandboxHost`: a zygote that forks each
notebook into fresh namespaces) and the portable one (:class:`~grader.sandbox.portable.ProcessHost`: a plain
child process). :func:`grader.sandbox.hosts.open_host` picks the strongest this machine offers. Callers type
against these protocols and never probe a host for features.
"""

from __future__ import annotations

from typing import Any, Protocol

from grader.core.budgets import Budget
from grader.course.config import Limits
from grader.sandbox.host import Isolation


class Sandbox(Protocol):
    """One notebook's student process, reached only by plain-data requests."""

    label: str

    @property
    def alive(self) -> bool:
        """The process has not exited or been killed."""
        ...

    def request(self, message: dict[str, Any], timeout: float | None = None, *,
                budget: Budget | None = None) -> dict[str, Any]:
        """Send one request and wait for its reply, within ``budget`` (CPU time) or ``timeout`` (wall clock)."""
        ...

    def send(self, message: dict[str, Any]) -> str:
        """Send one request without waiting; its id, for :meth:`receive`."""
        ...

    def receive(self, rid: str, budget: Budget) -> dict[str, Any]:
        """The reply to request ``rid``, within ``budget``."""
        ...

    def cpu_time(self) -> float:
        """CPU seconds the student's processes have used, read from outside them."""
        ...

    def raw_output(self) -> str:
        """What the process wrote to its stdout and stderr outside requests (its last part)."""
        ...

    def kill(self, reason: str | None = None) -> None:
        """End every process of this sandbox; ``reason`` becomes the message of the next request."""
        ...

    def close(self) -> None:
        """End the sandbox and free what it holds."""
        ...


class Host(Protocol):
    """Starts sandboxes for one assignment's policy."""

    isolation: Isolation
    """What this host could put in place on this machine."""
    measures_cpu: bool
    """Its sandboxes' CPU time can be read, so budgets count CPU time (else wall clock)."""
    preloaded: dict[str, str]
    """Modules its sandboxes start with, and their versions."""

    def spawn(self, limits: Limits, files: dict[str, bytes] | None = None, label: str = "") -> Sandbox:
        """A new sandbox holding ``files`` in its home folder, limited by ``limits``."""
        ...

    def close(self) -> None:
        """End the host and every sandbox it started."""
        ...

    def __enter__(self) -> Host: ...

    def __exit__(self, *exc: object) -> None: ...
