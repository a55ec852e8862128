"""Grader side of the sandbox: start a zygote, spawn sandboxes, talk to them, end them.

A :class:`SandboxHost` owns one zygote process (see :mod:`grader.sandbox.zygote`)
and can run several sandboxes at once. A :class:`LinuxSandbox` is one submission's
student process: a framed plain-data channel (:mod:`grader.core.wire`), a capped
reader of its raw output, a memory watchdog and a kill switch that ends every
process it started.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import site
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import uuid
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from grader.core.errors import ProtocolError, SandboxError
from grader.course.config import Limits
from grader.sandbox.channel import ChannelSandbox
from grader.sandbox.control import recv_message, send_message

SYSTEM_DIRS = ("/usr", "/bin", "/sbin", "/lib", "/lib32", "/lib64", "/libx32", "/etc", "/sys")
SANDBOX_UID = 65534  # "nobody": used only when the grader runs as root
"""CPU seconds (wall-clock seconds with the cap factor) an interrupted request has to answer before a kill."""
_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
SANDBOX_ENV_KEEP = ("LANG", "LC_ALL", "TZ")


@dataclass(frozen=True)
class Isolation:
    """What the sandbox could put in place on this machine."""

    mode: str
    """``namespaces`` (full isolation) or ``none`` (limits only)."""
    as_root: bool
    """The grader runs as root (the student process then runs as ``nobody``)."""
    reason: str = ""
    """Why full isolation is not available, when it is not."""

    @property
    def full(self) -> bool:
        return self.mode == "namespaces"

    def describe(self) -> dict[str, Any]:
        protections = {
            "separate_process": True,
            "resource_limits": True,
            "private_filesystem": self.full,
            "no_network": self.full,
            "private_pids": self.full,
            "unprivileged_uid": self.as_root or self.full,
        }
        return {"mode": self.mode, "as_root": self.as_root, "protections": protections,
                **({"reason": self.reason} if self.reason else {})}


_probe_cache: dict[str, Any] = {}
"""``result``: the probe's :class:`Isolation`; ``running``: its process, started early by :func:`start_probe`."""


def start_probe() -> None:
    """Start :func:`probe_isolation`'s test process now, in the background; the probe collects it."""
    if "result" not in _probe_cache and "running" not in _probe_cache and not linux_sandbox_missing():
        try:
            _probe_cache["running"] = _launch_probe()
        except OSError:
            pass  # probe_isolation tries again and reports it


def _launch_probe() -> subprocess.Popen[str]:
    code = ("from grader.sandbox import linux; import os, sys\n"
            "if os.geteuid() == 0:\n"
            "    os.setgroups([]); os.setresgid(65534, 65534, 65534); os.setresuid(65534, 65534, 65534)\n"
            "    linux.prctl(4, 1)\n"
            "u, g = os.getuid(), os.getgid()\n"
            "linux.unshare(linux.CLONE_NEWUSER | linux.CLONE_NEWNS | linux.CLONE_NEWNET | linux.CLONE_NEWPID)\n"
            "linux.write_id_maps('self', 0, u, 0, g)\n"
            "linux.mount('tmpfs', '/mnt' if os.path.isdir('/mnt') else '/tmp', 'tmpfs', 0, 'size=1m')\n")
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "PYTHONPATH": _package_root()}
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, cwd="/", executable=_self_exe())


def probe_isolation() -> Isolation:
    """Find out whether user namespaces work here (cached per process; see :func:`start_probe`)."""
    if "result" in _probe_cache:
        return _probe_cache["result"]
    as_root = os.geteuid() == 0
    try:
        proc = _probe_cache.pop("running", None) or _launch_probe()
        try:
            _out, stderr = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            raise
        ok, err = proc.returncode == 0, stderr.strip().splitlines()[-1:] or [""]
    except (OSError, subprocess.TimeoutExpired) as exc:
        ok, err = False, [str(exc)]
    result = Isolation("namespaces", as_root) if ok else Isolation(
        "none", as_root, reason=f"user namespaces are not available here ({err[0]})")
    _probe_cache["result"] = result
    return result


def linux_sandbox_missing() -> str:
    """Why the Linux sandbox (a zygote that forks into namespaces) cannot run here; ``""`` when it can.

    Checked by what the sandbox uses, not by the platform's name alone, so that
    a test can hide the Linux-only parts and exercise the portable sandbox.
    """
    if not sys.platform.startswith("linux"):
        return f"this system is {sys.platform}, not Linux"
    if not hasattr(os, "fork"):
        return "this Python cannot fork processes"
    missing = [n for n in ("AF_UNIX", "SOCK_SEQPACKET", "SCM_RIGHTS", "SO_PASSCRED") if not hasattr(socket, n)]
    if missing:
        return f"this Python's sockets lack {', '.join(missing)}"
    if not os.path.isdir("/proc/self"):
        return "/proc is not available"
    try:
        import grader.sandbox.zygote  # noqa: F401, PLC0415 - the Linux-only half (ctypes, resource)
    except ImportError as exc:
        return f"the Linux sandbox cannot be loaded ({exc})"
    return ""


def _self_exe() -> str:
    """The running interpreter, reachable even where its path is not (``/root`` is 0700).

    ``argv[0]`` stays ``sys.executable``, so a virtual environment is still found.
    """
    return "/proc/self/exe" if os.path.exists("/proc/self/exe") else sys.executable


def _package_root() -> str:
    return str(Path(__file__).resolve().parent.parent.parent)


def python_bind_paths(forbidden: Iterable[Path]) -> list[str]:
    """Directories the sandbox must see for Python to run, never exposing ``forbidden``.

    A directory that contains a forbidden path (an editable install's repository
    holds ``reference_solutions/``) is replaced by the Python packages inside it.
    """
    forbidden = [Path(os.path.realpath(p)) for p in forbidden]
    grader_pkg = Path(__file__).resolve().parent.parent
    candidates = {sys.base_prefix, sys.prefix, sys.exec_prefix, str(grader_pkg), *site.getsitepackages()}
    user_site = site.getusersitepackages()
    if site.ENABLE_USER_SITE and os.path.isdir(user_site):
        candidates.add(user_site)
    chosen: set[str] = set()
    for cand in candidates:
        real = Path(os.path.realpath(cand))
        if real == Path("/") or any(real.is_relative_to(f) for f in forbidden):
            continue
        if not any(f.is_relative_to(real) for f in forbidden):
            chosen.add(str(real))
            continue
        for child in real.iterdir():
            if any(f.is_relative_to(child) or child.is_relative_to(f) for f in forbidden):
                continue
            if (child / "__init__.py").is_file() or child.suffix in (".py", ".pth"):
                chosen.add(str(child))
    # Drop paths already inside another chosen path.
    result = sorted(chosen)
    return [p for p in result if not any(p != q and p.startswith(q + "/") for q in result)]


@dataclass(frozen=True)
class SandboxPolicy:
    """How sandboxes of one host are built."""

    forbidden: tuple[Path, ...] = ()
    """Paths that must never be visible to student code (hidden material, outputs)."""
    preload: tuple[str, ...] = ("numpy",)
    """Modules the zygote imports once so each submission starts warm."""
    python_hash_seed: int = 0
    """``PYTHONHASHSEED`` of every sandboxed interpreter (fixed at zygote start)."""
    require_isolation: bool = True
    """Refuse to start without full isolation (``rlgrade check`` on a laptop may relax it)."""
    extra_env: dict[str, str] = field(default_factory=dict)

    def binds(self) -> list[str]:
        return sorted({*SYSTEM_DIRS, *python_bind_paths(self.forbidden)})


def sandbox_env(python_hash_seed: int, extra: dict[str, str] | None = None) -> dict[str, str]:
    """The complete, scrubbed environment of a student process."""
    env = {
        "PATH": f"{os.path.dirname(sys.executable)}:/usr/local/bin:/usr/bin:/bin",
        "LANG": "C.UTF-8",
        "PYTHONHASHSEED": str(python_hash_seed),
        "PYTHONDONTWRITEBYTECODE": "1",
        "MPLBACKEND": "module://matplotlib_inline.backend_inline",
        "OMP_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        "RLGRADE_SANDBOX": "1",
    }
    env.update(extra or {})
    return env


def choose_private_dirs(binds: list[str]) -> tuple[str, str]:
    """Pick the sandbox's working directory and temp directory, clear of every bind."""

    def clear(path: str) -> bool:
        return not any(b == path or b.startswith(path + "/") or path.startswith(b + "/") for b in binds)

    work = next(p for p in ("/home/student", "/rlgrade/student", "/rlgrade-student") if clear(p))
    # Paths inside the sandbox's own mount namespace (a private tmpfs), not this machine's /tmp.
    tmp = next(p for p in ("/tmp", "/rlgrade/tmp", "/rlgrade-tmp") if clear(p))  # noqa: S108
    return work, tmp


class SandboxHost:
    """One zygote process and the sandboxes it forks.

    Use as a context manager; :meth:`close` ends the zygote and with it every
    sandbox still running.
    """

    measures_cpu = True
    """Its sandboxes' CPU time can be read (``LinuxSandbox.cpu_time``): budgets are in CPU time."""

    def __init__(self, policy: SandboxPolicy) -> None:
        self.policy = policy
        probe = probe_isolation()
        if not probe.full and policy.require_isolation:
            raise SandboxError(
                f"full sandbox isolation is not available: {probe.reason}. Grading untrusted notebooks "
                "without it would expose hidden checks and the host; see docs/security.md "
                "(pass --allow-weak-sandbox only for your own code).")
        self.isolation = probe
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        binds = policy.binds()
        workdir, tmpdir = choose_private_dirs(binds)
        self.workdir_in_sandbox = workdir
        cfg = {
            "control_fd": child.fileno(),
            "isolation": probe.mode,
            "sandbox_uid": SANDBOX_UID,
            "sandbox_gid": SANDBOX_UID,
            "binds": binds,
            "workdir": workdir,
            "tmpdir": tmpdir,
            "preload": list(policy.preload),
        }
        env = sandbox_env(policy.python_hash_seed, policy.extra_env)
        env["PYTHONPATH"] = _package_root()
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "grader.sandbox.zygote", json.dumps(cfg)],
            executable=_self_exe(), pass_fds=[child.fileno()], env=env, cwd="/", stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=False)
        child.close()
        self._control = parent
        self._lock = threading.Lock()
        self._pending: dict[str, dict[str, Any]] = {}
        self._sandboxes: dict[str, LinuxSandbox] = {}
        self._events: dict[str, threading.Event] = {}
        self._closed = False
        ready = self._read_ready()
        self.preloaded = ready.get("preloaded", {})
        self._reader = threading.Thread(target=self._read_control, name="sandbox-control", daemon=True)
        self._reader.start()

    def _read_ready(self) -> dict[str, Any]:
        self._control.settimeout(120)
        try:
            message, _ = recv_message(self._control)
        except (OSError, ValueError) as exc:
            message = None
            error = str(exc)
        else:
            error = ""
        self._control.settimeout(None)
        if not message or message.get("op") != "ready":
            stderr = self._stop_and_collect_stderr()
            detail = (message or {}).get("error") or error or stderr or "no answer"
            raise SandboxError(f"the sandbox did not start: {detail}")
        return message

    def _stop_and_collect_stderr(self) -> str:
        try:
            self._proc.kill()
            _, err = self._proc.communicate(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            return ""
        lines = (err or b"").decode(errors="replace").strip().splitlines()
        return lines[-1] if lines else ""

    def _read_control(self) -> None:
        while True:
            try:
                message, fds = recv_message(self._control)
            except (OSError, ValueError):
                message, fds = None, []
            for fd in fds:
                os.close(fd)
            if message is None:
                with self._lock:
                    self._closed = True
                    boxes = list(self._sandboxes.values())
                    events = list(self._events.values())
                for dead in boxes:
                    dead._mark_exited(None)
                for ev in events:
                    ev.set()
                return
            sid = str(message.get("id"))
            with self._lock:
                if message.get("op") == "exited":
                    exited = self._sandboxes.pop(sid, None)
                    if exited is not None:
                        exited._mark_exited(message.get("code"))
                elif sid in self._events:
                    self._pending[sid] = message
                    self._events[sid].set()

    def spawn(self, limits: Limits, files: dict[str, bytes] | None = None, label: str = "") -> LinuxSandbox:
        """Start one sandboxed student process and copy ``files`` into its working directory."""
        sid = uuid.uuid4().hex[:12]
        chan_parent, chan_child = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        chan_parent.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        out_r, out_w = os.pipe()
        workdir = None if self.isolation.full else tempfile.mkdtemp(prefix="rlgrade-work-")
        spawn = {
            "op": "spawn", "id": sid,
            "limits": {
                "memory_bytes": limits.memory_bytes, "cpu_time_s": limits.cpu_time_s,
                "max_file_bytes": limits.max_file_size_mb * 1024 * 1024,
                "max_processes": limits.max_processes, "disk_bytes": limits.disk_mb * 1024 * 1024,
                "max_output_bytes": limits.max_output_kb * 1024,
            },
            "env": sandbox_env(self.policy.python_hash_seed, self.policy.extra_env),
            "workdir": workdir,
        }
        event = threading.Event()
        box = LinuxSandbox(self, sid, chan_parent, out_r, limits, workdir, label)
        with self._lock:
            if self._closed:
                raise SandboxError("the sandbox host has stopped")
            self._events[sid] = event
            self._sandboxes[sid] = box
            send_message(self._control, spawn, [chan_child.fileno(), out_w])
        chan_child.close()
        os.close(out_w)
        if not event.wait(30) or self._pending.pop(sid, {}).get("op") != "spawned":
            box.kill()
            raise SandboxError("the sandbox did not start a student process")
        with self._lock:
            self._events.pop(sid, None)
        try:
            box._start(files or {})
        except SandboxError as exc:
            box.kill()
            box._out_thread.join(2)
            detail = box.raw_output().strip().splitlines()[-3:]
            raise SandboxError(f"the student process did not start: {exc}" + (
                f" ({' | '.join(detail)})" if detail else "")) from None
        return box

    def close(self) -> None:
        """Stop the zygote; every sandbox still running dies with it."""
        with self._lock:
            boxes = list(self._sandboxes.values())
        for box in boxes:
            box.kill()
        try:
            # shutdown() first: it wakes the reader thread blocked in recvmsg and the zygote sees EOF.
            self._control.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        try:
            self._control.close()
        except OSError:
            pass
        try:
            self._proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        if self._proc.stderr:
            self._proc.stderr.close()

    def __enter__(self) -> SandboxHost:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_UCRED = struct.Struct("3i")


class LinuxSandbox(ChannelSandbox):
    """One student process in fresh namespaces, forked by the zygote; measured and ended through ``/proc``."""

    def __init__(self, host: SandboxHost, sid: str, channel: socket.socket, out_fd: int, limits: Limits,
                 workdir: str | None, label: str) -> None:
        super().__init__(channel, out_fd, limits, workdir, label)
        self.host = host
        self.sid = sid
        self.channel: socket.socket = channel
        self.init_pid: int | None = None
        self.peak_memory = 0
        self._watch_thread: threading.Thread | None = None
        self._cpu_pids: tuple[int, ...] = ()
        self._cpu_fds: dict[int, int] = {}
        self._cpu_lock = threading.Lock()
        self._cpu_last = 0.0
        self._cpu_closed = False

    def _start(self, files: dict[str, bytes]) -> None:
        hello = self._read_reply(timeout=60, first=True)
        if hello.get("id") != "hello":
            self.kill()
            raise ProtocolError("the student process did not greet the grader")
        self._cpu_pids = tuple(p for p in (self.init_pid, self.pid) if p)
        self._watch_thread = threading.Thread(target=self._watch_memory, daemon=True)
        self._watch_thread.start()
        if files:
            self.request({"op": "put_files", "files": files}, timeout=60)

    def kill(self, reason: str | None = None) -> None:
        """End the student process and everything it started."""
        if reason and not self.kill_reason:
            self.kill_reason = reason
        self.cpu_time()  # the last reading, while its processes are still there to be read
        for pid in (self.init_pid, self.pid):
            if pid:
                try:
                    os.kill(pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
        if not self.host.isolation.full and self.pid:
            try:
                os.killpg(self.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        try:
            self.channel.close()
        except OSError:
            pass
        self._exited.wait(5)
        self._close_cpu_fds()
        if self.workdir:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def _tree_rss(self) -> int:
        """Resident memory of every process of this sandbox (found by PID namespace).

        The processes found are also the ones :meth:`cpu_time` reads from then on.
        """
        try:
            target = os.readlink(f"/proc/{self.pid}/ns/pid")
        except OSError:
            return 0
        found = []
        for entry in os.scandir("/proc"):
            if not entry.name.isdigit():
                continue
            try:
                if os.readlink(f"/proc/{entry.name}/ns/pid") == target:
                    found.append(int(entry.name))
            except OSError:
                continue
        if found:
            self._cpu_pids = tuple(found)
        # Forked children share their parent's pages until they write them: summing resident sizes would count
        # a fork storm's shared interpreter thirty times. With more than the worker and its init, each process
        # counts its proportional share (PSS) instead.
        proportional = len(found) > 2
        return sum(_process_memory(pid, proportional) for pid in found)

    def cpu_time(self) -> float:
        """CPU seconds used so far by every process of this sandbox, read by the grader from ``/proc``.

        Each process counts its own time and that of the children it reaped
        (``utime + stime + cutime + cstime``); orphans are reaped by the
        namespace's init, which is counted too, so the CPU time of processes
        that ended is kept. The processes are the worker, its init and, with
        full isolation, every process the memory watchdog finds in the
        sandbox's PID namespace (a child is counted from the watchdog's next
        round, 0.25 s, with all the CPU time it used before). Once the sandbox
        has ended the last value is kept. Nothing the student side says is used.
        """
        total, seen = 0, False
        with self._cpu_lock:
            if self._cpu_closed:
                return self._cpu_last  # its pids may belong to other processes by now
            for pid in self._cpu_pids:
                fd = self._cpu_fds.get(pid)
                try:
                    if fd is None:
                        # One descriptor per process, kept: it stays bound to that process even if
                        # the pid is reused, and a re-read costs far less than an open.
                        fd = self._cpu_fds[pid] = os.open(f"/proc/{pid}/stat", os.O_RDONLY)
                    fields = os.pread(fd, 1024, 0).rsplit(b")", 1)[1].split()
                    total += sum(int(x) for x in fields[11:15])
                    seen = True
                except (OSError, ValueError, IndexError):
                    continue
            if seen:
                self._cpu_last = total / _CLK_TCK
            return self._cpu_last

    def _close_cpu_fds(self) -> None:
        with self._cpu_lock:
            fds, self._cpu_fds = self._cpu_fds, {}
            self._cpu_closed = True
        for fd in fds.values():
            try:
                os.close(fd)
            except OSError:
                pass

    def _watch_memory(self) -> None:
        limit = self.limits.memory_bytes
        while not self._exited.wait(0.25):
            if not self.host.isolation.full:
                return
            rss = self._tree_rss()
            self.peak_memory = max(self.peak_memory, rss)
            if rss > limit:
                self.kill(f"out of memory: the notebook used more than {self.limits.memory_mb} MiB")
                return

    def _recv_first(self) -> bytes:
        # The first reply carries the worker's credentials: its pid, as the kernel saw it.
        data, ancdata, _flags, _addr = self.channel.recvmsg(65536, socket.CMSG_SPACE(_UCRED.size))
        for level, kind, payload in ancdata:
            if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS:
                pid, _uid, _gid = _UCRED.unpack(payload[:_UCRED.size])
                self.pid = pid
                self.init_pid = _parent_pid(pid)
        return data


def _process_memory(pid: int, proportional: bool) -> int:
    """Bytes of memory of one process: resident, or its proportional share of what it shares with others."""
    if proportional:
        try:
            with open(f"/proc/{pid}/smaps_rollup") as f:
                for line in f:
                    if line.startswith("Pss:"):
                        return int(line.split()[1]) * 1024
        except (OSError, ValueError, IndexError):
            pass  # not readable (another owner, an old kernel): the resident size, which is never less
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def _parent_pid(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("PPid:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None

