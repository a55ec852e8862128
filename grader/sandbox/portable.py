"""The portable sandbox: one plain child process per notebook, for machines without the Linux one.

A student's laptop may run macOS or Windows, or a Linux whose user namespaces
are switched off. There, ``rlgrade check`` still runs the notebook in a
separate Python process (:mod:`grader.inside.shell`, started with ``--stdio``) and
talks to it with the same plain-data frames (:mod:`grader.core.wire`), over the
child's standard input and output instead of a socket. This is the *weak*
mode of ``docs/security.md``: a separate process with wall-clock time limits
(the Linux sandbox counts CPU time instead, read from ``/proc``, which is not
there on these systems) and CPU, file-size and core-dump limits where the
system has ``resource``, but no
private filesystem, no network isolation and the student's own rights. It is
for a student checking their own work; ``rlgrade grade`` refuses it unless
told ``--allow-weak-sandbox``.

Nothing here uses ``fork``, ``/proc``, ``prctl``, namespaces or descriptor
passing, so it runs wherever Python and ``subprocess`` do.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import uuid
from typing import Any

from grader.core.errors import SandboxError, SandboxTimeout
from grader.course.config import Limits
from grader.sandbox.channel import ChannelSandbox
from grader.sandbox.host import Isolation, SandboxPolicy, sandbox_env

WINDOWS = sys.platform == "win32"
_KEEP_ON_WINDOWS = ("SYSTEMROOT", "WINDIR", "COMSPEC", "PATHEXT", "TEMP", "TMP", "USERPROFILE", "LOCALAPPDATA")
"""Windows' Python needs a few of its variables (SYSTEMROOT for sockets and random numbers)."""


def process_isolation(reason: str) -> Isolation:
    """What the portable sandbox provides: a separate process with limits, nothing more."""
    return Isolation("process", os.name == "posix" and os.geteuid() == 0, reason=reason)


class _PipeChannel:
    """The child's stdin and stdout, with the subset of the socket interface :class:`Sandbox` uses.

    A thread reads stdout into a queue, so that a read can wait with a timeout on
    every system (``select`` does not work on pipes on Windows).
    """

    def __init__(self, stdin: Any, stdout_fd: int) -> None:
        self._stdin = stdin
        self._chunks: queue.Queue[bytes] = queue.Queue()
        self._timeout: float | None = None
        self._eof = False
        self._reader = threading.Thread(target=self._read, args=(stdout_fd,), daemon=True)
        self._reader.start()

    def _read(self, fd: int) -> None:
        try:
            while True:
                chunk = os.read(fd, 1 << 20)
                self._chunks.put(chunk)
                if not chunk:
                    return
        except OSError:
            self._chunks.put(b"")
        finally:
            try:
                os.close(fd)
            except OSError:
                pass

    def settimeout(self, timeout: float | None) -> None:
        self._timeout = timeout

    def recv(self, _n: int) -> bytes:
        if self._eof:
            return b""
        try:
            chunk = self._chunks.get(timeout=self._timeout)
        except queue.Empty:
            raise TimeoutError("timed out") from None
        if not chunk:
            self._eof = True
        return chunk

    def sendall(self, data: bytes) -> None:
        self._stdin.write(data)
        self._stdin.flush()

    def close(self) -> None:
        try:
            self._stdin.close()
        except OSError:
            pass


class ProcessSandbox(ChannelSandbox):
    """One notebook's plain child process (see the module docstring)."""

    def __init__(self, host: ProcessHost, sid: str, proc: subprocess.Popen[bytes], limits: Limits, workdir: str,
                 label: str) -> None:
        assert proc.stdin is not None and proc.stdout is not None and proc.stderr is not None
        out_fd = os.dup(proc.stderr.fileno())
        proc.stderr.close()
        stdout_fd = os.dup(proc.stdout.fileno())
        proc.stdout.close()
        super().__init__(_PipeChannel(proc.stdin, stdout_fd), out_fd, limits, workdir, label)
        self.host = host
        self.sid = sid
        self._proc = proc
        self.pid = proc.pid
        self._waiter = threading.Thread(target=self._wait, daemon=True)
        self._waiter.start()

    def _wait(self) -> None:
        code = self._proc.wait()
        self._mark_exited(code if code >= 0 else 128 - code)

    def _start(self, files: dict[str, bytes]) -> None:
        hello = self._read_reply(timeout=120)
        if hello.get("id") != "hello":
            self.kill()
            raise SandboxError("the notebook's Python process did not greet the grader")
        if files:
            self.request({"op": "put_files", "files": files}, timeout=60)

    def _interrupt(self) -> None:
        # Windows has no way to send one process a KeyboardInterrupt: the timeout then stops the process.
        if not WINDOWS:
            super()._interrupt()

    def kill(self, reason: str | None = None) -> None:
        """End the child and everything it started (its process group, or its tree on Windows)."""
        if reason and not self.kill_reason:
            self.kill_reason = reason
        if self._proc.poll() is None:
            if WINDOWS:
                # Windows's own tool, on its PATH; the argument list is ours.
                subprocess.run(["taskkill", "/F", "/T", "/PID", str(self._proc.pid)], capture_output=True,  # noqa: S607
                               check=False)
            else:
                try:
                    os.killpg(self._proc.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
            try:
                self._proc.kill()
            except OSError:
                pass
        self.channel.close()
        self._exited.wait(5)
        if self.workdir:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def cpu_time(self) -> float:
        """Not measured: there is no portable way to read another process's CPU time, so this host's budgets
        are in wall-clock time (:attr:`ProcessHost.measures_cpu` is ``False``). Memory is not watched either:
        the child's own rlimits apply."""
        return 0.0


class ProcessHost:
    """Starts one :class:`ProcessSandbox` per notebook; the counterpart of :class:`~grader.sandbox.host.SandboxHost`.

    Each sandbox is a fresh interpreter that imports the assignment's ``preload``
    modules itself (there is no zygote to fork from), so starting one costs
    about a second more than on Linux.
    """

    measures_cpu = False
    """There is no portable way to read another process's CPU time: budgets here are wall-clock seconds."""

    def __init__(self, policy: SandboxPolicy, reason: str = "") -> None:
        if policy.require_isolation:
            raise SandboxError(
                "full sandbox isolation is not available on this machine"
                f"{': ' + reason if reason else ''}. Grading untrusted notebooks without it would expose hidden "
                "checks and the host; see docs/security.md (pass --allow-weak-sandbox only for your own code).")
        self.policy = policy
        self.isolation = process_isolation(reason or "the Linux sandbox is not available on this system")
        self.preloaded: dict[str, str] = {}
        self._boxes: dict[str, ProcessSandbox] = {}
        self._lock = threading.Lock()

    def spawn(self, limits: Limits, files: dict[str, bytes] | None = None, label: str = "") -> ProcessSandbox:
        """Start one notebook process in a new temporary working directory and copy ``files`` into it."""
        workdir = tempfile.mkdtemp(prefix="rlgrade-work-")
        env = _portable_env(sandbox_env(self.policy.python_hash_seed, self.policy.extra_env))
        env["HOME"] = env["TMPDIR"] = workdir
        cfg = {"preload": list(self.policy.preload), "max_output_bytes": limits.max_output_kb * 1024,
               "limits": {"cpu_time_s": limits.cpu_time_s, "memory_bytes": limits.memory_bytes,
                          "max_file_bytes": limits.max_file_size_mb * 1024 * 1024}}
        popen_kwargs: dict[str, Any] = {}
        if WINDOWS:
            popen_kwargs["creationflags"] = subprocess.CREATE_NEW_PROCESS_GROUP  # type: ignore[attr-defined]
        else:
            popen_kwargs["start_new_session"] = True
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "grader.inside.shell", "--stdio", json.dumps(cfg)], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=workdir, env=env, **popen_kwargs)
        except OSError as exc:
            shutil.rmtree(workdir, ignore_errors=True)
            raise SandboxError(f"could not start a Python process for the notebook: {exc}") from None
        box = ProcessSandbox(self, uuid.uuid4().hex[:12], proc, limits, workdir, label)
        with self._lock:
            self._boxes[box.sid] = box
        try:
            box._start(files or {})
        except (SandboxError, SandboxTimeout) as exc:
            box.kill()
            detail = box.raw_output().strip().splitlines()[-3:]
            raise SandboxError(f"the notebook's Python process did not start: {exc}" + (
                f" ({' | '.join(detail)})" if detail else "")) from None
        return box

    def close(self) -> None:
        """End every notebook process still running."""
        with self._lock:
            boxes = list(self._boxes.values())
            self._boxes.clear()
        for box in boxes:
            box.kill()

    def __enter__(self) -> ProcessHost:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _portable_env(env: dict[str, str]) -> dict[str, str]:
    """The scrubbed sandbox environment, with this system's path separator and Windows' essentials."""
    env = dict(env)
    env["PATH"] = os.pathsep.join([os.path.dirname(sys.executable), *os.environ.get("PATH", "").split(os.pathsep)])
    if WINDOWS:
        env.update({k: os.environ[k] for k in _KEEP_ON_WINDOWS if k in os.environ})
    return env
