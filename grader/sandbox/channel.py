"""What both sandbox hosts share: one student process reached over a framed plain-data channel.

:class:`ChannelSandbox` sends requests and reads replies (:mod:`grader.core.wire` frames), waits for them
within a budget, interrupts and then kills a student who does not answer, keeps what the process wrote
outside the channel, and says why a process died. The Linux sandbox (:class:`grader.sandbox.host.LinuxSandbox`)
and the portable one (:class:`grader.sandbox.portable.ProcessSandbox`) add how their process is started,
measured and ended. Both satisfy :class:`grader.sandbox.interface.Sandbox`.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from abc import ABC, abstractmethod
from typing import Any, Protocol

from grader.core import wire
from grader.core.budgets import WAIT_SLICE_S, Budget, CpuMeter
from grader.core.errors import ProtocolError, SandboxDied, SandboxError, SandboxTimeout
from grader.course.config import Limits

RAW_OUTPUT_KEEP = 64 * 1024
INTERRUPT_GRACE_S = 3.0


class Channel(Protocol):
    """The byte stream to the student process: a socket (Linux) or a pair of pipes (portable)."""

    def settimeout(self, timeout: float | None) -> None: ...

    def recv(self, n: int, /) -> bytes: ...

    def sendall(self, data: bytes, /) -> None: ...

    def close(self) -> None: ...


class ChannelSandbox(ABC):
    """One student process. Every method may raise :class:`SandboxTimeout` or :class:`SandboxDied`."""

    def __init__(self, channel: Channel, out_fd: int, limits: Limits, workdir: str | None, label: str) -> None:
        self.channel = channel
        self.limits = limits
        self.workdir = workdir
        self.label = label
        self.pid: int | None = None
        """The student's process (the worker), once known."""
        self.exit_code: int | None = None
        self.kill_reason: str | None = None
        self._exited = threading.Event()
        self._buffer = bytearray()
        self._seq = 0
        self._raw_output = bytearray()
        self._raw_dropped = 0
        self._out_thread = threading.Thread(target=self._drain_output, args=(out_fd,), daemon=True)
        self._out_thread.start()

    @abstractmethod
    def _start(self, files: dict[str, bytes]) -> None:
        """Wait for the worker's greeting, then give it ``files``."""

    @abstractmethod
    def kill(self, reason: str | None = None) -> None:
        """End the student process and everything it started; ``reason`` is what the next request says."""

    @abstractmethod
    def cpu_time(self) -> float:
        """CPU seconds the student's processes have used, read from outside them."""

    def _mark_exited(self, code: int | None) -> None:
        self.exit_code = code
        self._exited.set()

    @property
    def alive(self) -> bool:
        return not self._exited.is_set()

    def close(self) -> None:
        """Ask the worker to stop, then make sure it and its children are gone."""
        if self.alive:
            try:
                self.request({"op": "shutdown"}, timeout=5)
            except SandboxError:
                pass
        self.kill()

    def __enter__(self) -> ChannelSandbox:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _drain_output(self, fd: int) -> None:
        try:
            while True:
                chunk = os.read(fd, 65536)
                if not chunk:
                    break
                room = RAW_OUTPUT_KEEP - len(self._raw_output)
                if room > 0:
                    self._raw_output += chunk[:room]
                self._raw_dropped += max(0, len(chunk) - max(room, 0))
        except OSError:
            pass
        finally:
            os.close(fd)

    def raw_output(self) -> str:
        """What the student process wrote straight to its file descriptors 1 and 2."""
        text = self._raw_output.decode("utf-8", errors="replace")
        if self._raw_dropped:
            text += f"\n[process output truncated: {self._raw_dropped} more bytes not kept]\n"
        return text

    def request(self, message: dict[str, Any], timeout: float | None = None, *,
                budget: Budget | None = None) -> dict[str, Any]:
        """Send one request and wait for its reply (plain data), within ``budget`` or ``timeout`` seconds.

        ``budget`` (:mod:`grader.core.budgets`) counts CPU time and has a wall-clock
        safety cap; a bare ``timeout`` is a wall-clock wait (the grader's own
        requests). When the budget runs out the student code is interrupted
        (``KeyboardInterrupt``); if it does not answer within a grace period of
        :data:`INTERRUPT_GRACE_S` (CPU seconds, with the same cap) the sandbox is
        killed. The :class:`SandboxTimeout` raised says which budget ran out.
        """
        if budget is None:
            if timeout is None:
                raise TypeError("request() needs a timeout or a budget")
            budget = Budget.wall(timeout)
        return self.receive(self.send(message), budget)

    def send(self, message: dict[str, Any]) -> str:
        """Send one request without waiting for its reply; return its id, for :meth:`receive`.

        The worker answers requests one after another in the order sent, so a
        caller may send several and then receive their replies in that order
        (pipelining: the next request is already waiting when the worker
        finishes one). A reply that is never received is skipped by the next
        :meth:`receive` of a later request.
        """
        if not self.alive:
            raise SandboxDied(self._death_message(), self.exit_code)
        self._seq += 1
        rid = f"r{self._seq}"
        try:
            frame = wire.encode_frame({**message, "id": rid})
            self.channel.sendall(frame)
        except (OSError, wire.WireError) as exc:
            self._wait_briefly_for_exit()
            raise SandboxDied(self._death_message(f"could not send a request: {exc}"), self.exit_code) from None
        return rid

    def receive(self, rid: str, budget: Budget) -> dict[str, Any]:
        """Wait for the reply to request ``rid`` within ``budget`` (see :meth:`request`)."""
        try:
            return self._await_within(rid, budget)
        except SandboxTimeout as exc:
            # Interrupt the student code (KeyboardInterrupt); if it answers within a
            # grace period the process stays usable, otherwise it is killed.
            self._interrupt()
            try:
                self._await_within(rid, self._grace(budget))
            except SandboxError:
                self.kill("timeout")
                raise SandboxTimeout(f"no answer within {budget.describe()}; the process was stopped",
                                     exc.expiry) from None
            raise SandboxTimeout(f"no answer within {budget.describe()}; the code was interrupted",
                                 exc.expiry) from None

    def _await_within(self, rid: str, budget: Budget) -> dict[str, Any]:
        """Wait for reply ``rid`` in short slices, looking at ``budget`` (its CPU time, its cap) between them."""
        wait = WAIT_SLICE_S  # most replies come at once: the first slice needs no look at the budget
        while True:
            try:
                return self._await(rid, time.monotonic() + wait)
            except SandboxTimeout:
                expiry = budget.expired(fresh=True)
                if expiry is not None:
                    raise SandboxTimeout("timeout", expiry) from None
                wait = budget.wait_slice()

    def _grace(self, budget: Budget) -> Budget:
        # A meter of its own: the grace period's cap is not the student's budget running out.
        meter = CpuMeter(wall_only=not budget.in_cpu_time)
        if budget.in_cpu_time:
            meter.attach(self.cpu_time)
        return Budget(meter, INTERRUPT_GRACE_S, what="the interrupted request", cap_factor=budget.cap_factor)

    def _await(self, rid: str, deadline: float) -> dict[str, Any]:
        while True:
            reply = self._read_reply(timeout=max(deadline - time.monotonic(), 0.0))
            if reply.get("id") == rid:
                return reply
            # A reply to an earlier, abandoned request, or noise from student threads: skip.

    def _interrupt(self) -> None:
        if self.pid:
            try:
                os.kill(self.pid, signal.SIGINT)
            except (ProcessLookupError, PermissionError):
                pass

    def _wait_briefly_for_exit(self) -> None:
        self._exited.wait(2)

    def _death_message(self, detail: str = "") -> str:
        if self.kill_reason and self.kill_reason != "timeout":
            return self.kill_reason
        code = self.exit_code
        if code is None:
            what = "the notebook's process stopped"
        elif code >= 128:
            sig = code - 128
            try:
                name = signal.Signals(sig).name
            except ValueError:
                name = f"signal {sig}"
            what = f"the notebook's process was killed ({name})"
            if sig == getattr(signal, "SIGXCPU", None):
                what = f"the notebook used more than its CPU time limit ({self.limits.cpu_time_s} s)"
        else:
            what = f"the notebook's process exited with status {code} (sys.exit or os._exit in the code?)"
        return f"{what}{': ' + detail if detail else ''}"

    def _read_reply(self, timeout: float, first: bool = False) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        header_size = wire.HEADER_STRUCT.size
        while True:
            if len(self._buffer) >= header_size:
                (hlen,) = wire.HEADER_STRUCT.unpack_from(self._buffer)
                if hlen > wire.MAX_HEADER_BYTES:
                    self.kill("the notebook wrote garbage into the grader's channel")
                    raise ProtocolError("oversized frame header from the sandbox")
                if len(self._buffer) >= header_size + hlen:
                    header = bytes(self._buffer[header_size:header_size + hlen])
                    try:
                        lens = wire.buffer_lengths(header)
                    except wire.WireError as exc:
                        self.kill("the notebook wrote garbage into the grader's channel")
                        raise ProtocolError(str(exc)) from None
                    end = header_size + hlen + sum(lens)
                    if len(self._buffer) >= end:
                        pos = header_size + hlen
                        buffers = []
                        for n in lens:
                            buffers.append(bytes(self._buffer[pos:pos + n]))
                            pos += n
                        del self._buffer[:end]
                        try:
                            return wire.decode_parts(header, buffers)
                        except wire.WireError as exc:
                            self.kill("the notebook wrote garbage into the grader's channel")
                            raise ProtocolError(str(exc)) from None
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise SandboxTimeout("timeout")
            self._buffer += self._recv_some(remaining, first and self.pid is None)

    def _recv_first(self) -> bytes:
        """The first bytes the worker sends (its greeting); a host that learns something from them overrides this."""
        return self.channel.recv(1 << 20)

    def _recv_some(self, timeout: float, first: bool) -> bytes:
        self.channel.settimeout(max(timeout, 0.001))
        try:
            data = self._recv_first() if first else self.channel.recv(1 << 20)
        except TimeoutError:
            raise SandboxTimeout("timeout") from None
        except OSError as exc:
            self._wait_briefly_for_exit()
            raise SandboxDied(self._death_message(str(exc)), self.exit_code) from None
        if not data:
            self._wait_briefly_for_exit()
            raise SandboxDied(self._death_message(), self.exit_code)
        return data
