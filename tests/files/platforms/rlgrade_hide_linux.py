"""Make this interpreter look like a student's macOS or Windows machine to rlgrade.

Installed by a ``.pth`` file into a test virtual environment, so that every
Python process of that environment (``rlgrade``, the sandbox's worker, the
Jupyter kernel of ``rlgrade submit``) starts with the Linux-only parts gone:

* rlgrade's Linux sandbox modules (``grader.sandbox.zygote``, ``grader.sandbox.linux``,
  which use ``prctl``, ``mount``, namespaces through ctypes) cannot be imported;
* ``os.fork`` and the Linux socket options (``SO_PASSCRED``, ``SCM_CREDENTIALS``) are gone;
* ``/proc`` does not exist for the file functions of ``os``, ``io`` and ``builtins``;
* with ``RLGRADE_TEST_PLATFORM=windows``, the POSIX-only ``resource`` module is gone too.

What it cannot hide is the kernel underneath: the point is that rlgrade's student
commands never *ask* for these things on those systems.
"""

from __future__ import annotations

import builtins
import importlib.abc
import io
import os
import socket
import sys

BLOCKED = {"grader.sandbox.zygote", "grader.sandbox.linux"}
if os.environ.get("RLGRADE_TEST_PLATFORM") == "windows":
    BLOCKED |= {"resource"}


class _Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):  # noqa: ARG002
        if fullname in BLOCKED:
            raise ModuleNotFoundError(f"No module named {fullname!r} (hidden: not on this platform)", name=fullname)
        return None


def _is_proc(path) -> bool:
    try:
        text = os.fsdecode(path) if not isinstance(path, int) else ""
    except TypeError:
        return False
    return text == "/proc" or text.startswith("/proc/")


def _guard(func):
    def guarded(path, *args, **kwargs):
        if _is_proc(path):
            raise FileNotFoundError(2, "No such file or directory (hidden: not on this platform)", os.fsdecode(path))
        return func(path, *args, **kwargs)

    guarded.__wrapped__ = func
    return guarded


def install() -> None:
    """Hide the Linux-only parts in this process (idempotent)."""
    if getattr(sys, "_rlgrade_linux_hidden", False):
        return
    sys._rlgrade_linux_hidden = True
    for name in list(BLOCKED):
        sys.modules.pop(name, None)
    sys.meta_path.insert(0, _Blocker())
    for name in ("fork", "forkpty"):
        if hasattr(os, name):
            delattr(os, name)
    for name in ("SO_PASSCRED", "SCM_CREDENTIALS", "SO_PEERCRED"):
        if hasattr(socket, name):
            delattr(socket, name)
    builtins.open = _guard(builtins.open)
    io.open = builtins.open
    for name in ("open", "stat", "lstat", "listdir", "scandir", "readlink", "access"):
        setattr(os, name, _guard(getattr(os, name)))
