"""Which sandbox host a machine gets: the Linux one where it can run, the portable one elsewhere."""

from __future__ import annotations

from grader.sandbox import host as linux
from grader.sandbox.host import SandboxHost, SandboxPolicy
from grader.sandbox.interface import Host
from grader.sandbox.portable import ProcessHost


def open_host(policy: SandboxPolicy) -> Host:
    """The strongest sandbox host this machine offers for ``policy``.

    On Linux: :class:`SandboxHost` (namespaces; limits only where user
    namespaces are off). Elsewhere (macOS, Windows) or where the Linux parts are
    missing: the portable :class:`~grader.sandbox.portable.ProcessHost`, a plain
    child process, which refuses to start when ``policy.require_isolation``.
    """
    missing = linux.linux_sandbox_missing()  # through the module: a test hides the Linux sandbox there
    if not missing:
        return SandboxHost(policy)
    return ProcessHost(policy, reason=missing)
