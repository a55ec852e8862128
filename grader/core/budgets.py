"""Time budgets of cells, checks and submissions: CPU time, with a wall-clock safety cap.

A busy machine (a TA's laptop running other work, a Dask worker grading on
several threads, a shared CI runner) stretches the wall-clock time a
computation takes, not the CPU time it needs. A budget in CPU seconds
therefore gives a correct submission the same verdict however loaded the
machine is. What a budget counts is the work done for one submission:

- the CPU time of every process of its sandbox, which the grader reads from
  outside (``Sandbox.cpu_time``, from ``/proc``), never a number the student
  side reports;
- the CPU time of the grading thread itself (grader-side environments,
  evaluation and training loops), from ``time.thread_time``: per thread, so
  the other threads of a multi-threaded Dask worker do not count;
- a fixed charge for every cell the grader runs, :data:`CELL_CHARGE_S`
  (:meth:`CpuMeter.charge`). A cell costs the grading machine more than the CPU
  time those two clocks see: the round trip to the sandbox (each side waits
  for the other: no CPU clock counts it), and the grader's work on the cell
  before and after the run (reading and checking it, its record, its part of
  the feedback page), all outside any budget. For a notebook of ordinary cells
  this is nothing; 100,000 one-line cells held a grading worker for 17 minutes
  on under 100 s of measured CPU time. The charge is work done, not time
  measured: the same notebook is charged the same however loaded the machine.

Code that waits (``time.sleep``, ``input()``, a lock) uses no CPU time, so
every budget also has a wall-clock *safety cap* of ``Limits.wall_cap_factor``
times its CPU seconds. A cap that runs out is recorded on the
:class:`CpuMeter`; the grading loop (:mod:`grader.engine.grading`) treats the first
one as an infrastructure timeout (the machine may have been too busy) and
grades the submission again from the start, and a second one as the student's
timeout.

Where a sandbox's CPU time cannot be read (the portable sandbox of macOS and
Windows laptops has no ``/proc``), a meter made with ``wall_only=True``
measures wall-clock seconds instead: budgets are then wall-clock budgets, as
they used to be everywhere, with no separate cap.

A meter and its budgets belong to the thread that grades (``thread_time``
reads the calling thread): read them from that thread only.

>>> meter = CpuMeter()
>>> budget = Budget(meter, 5.0, what="the check", cap_factor=4.0)
>>> budget.expired() is None and 0.0 < budget.remaining() <= 5.0
True
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

CELL_CHARGE_S = 0.01
"""What every cell run counts against its submission's budget besides the CPU time measured (10 ms: about
ten times what the unmeasured part of a one-line cell costs on a grading machine). 18 cells: 0.18 s of a
300 s budget; 100,000 one-line cells: 1,000 s, so they stop at a 300 s budget after about 30,000 cells."""
SAMPLE_INTERVAL_S = 0.02
"""CPU time is read at most this often (reading a sandbox's ``/proc`` entries costs tens of microseconds)."""
WAIT_SLICE_S = 0.1
"""A wait for the sandbox looks at its budget at least this often."""
_LOOK_INTERVAL_S = 0.002
"""What :meth:`Budget.poll` aims at between two looks at the clock (a clock read costs up to 5 us)."""
_MAX_STRIDE = 4096


class CpuMeter:
    """CPU seconds spent so far on one submission: its sandboxes' processes, the grading thread, and the charges.

    Args:
        wall_only: measure wall-clock seconds instead (where the sandbox's CPU
            time cannot be read).

    Attributes:
        cap_hit: the first wall-clock safety cap found expired on any budget
            of this meter (``None`` while none has).
    """

    def __init__(self, *, wall_only: bool = False) -> None:
        self.wall_only = wall_only
        self.cap_hit: Expiry | None = None
        self._wall0 = time.monotonic()
        self._thread0 = time.thread_time()
        self._sandbox: Callable[[], float] | None = None
        self._sandbox_last = 0.0
        self._retired = 0.0
        self._charged = 0.0
        self._value = 0.0
        self._sampled_at = -math.inf

    def attach(self, sandbox_cpu: Callable[[], float] | None) -> None:
        """Count a (new) sandbox's CPU time from now on; the sandboxes it replaces stay counted."""
        if self._sandbox is not None:
            self._sandbox_last = self._sandbox()
        self._retired += self._sandbox_last
        self._sandbox_last = 0.0
        self._sandbox = sandbox_cpu
        self._sampled_at = -math.inf

    def charge(self, seconds: float) -> None:
        """Count ``seconds`` of work that no clock read here measures (:data:`CELL_CHARGE_S` per cell run).

        It counts at once, in every budget of this meter.
        """
        self._charged += seconds
        self._value += seconds

    @property
    def charged(self) -> float:
        """The seconds charged so far with :meth:`charge`."""
        return self._charged

    def now(self, *, fresh: bool = False) -> float:
        """Seconds spent so far, sampled at most every :data:`SAMPLE_INTERVAL_S` unless ``fresh``."""
        t = time.monotonic()
        if fresh or t - self._sampled_at >= SAMPLE_INTERVAL_S:
            if self.wall_only:
                self._value = t - self._wall0 + self._charged
            else:
                if self._sandbox is not None:
                    self._sandbox_last = self._sandbox()
                self._value = (self._retired + self._sandbox_last + (time.thread_time() - self._thread0)
                               + self._charged)
            self._sampled_at = t
        return self._value


@dataclass(frozen=True)
class Expiry:
    """Which budget ran out, and whether it was its CPU time or its wall-clock safety cap."""

    budget: Budget
    cap: bool
    """The wall-clock safety cap ran out while CPU time was left (the code waited, or the machine was busy)."""


class Budget:
    """A budget of ``seconds`` of CPU time (of ``meter``), capped at ``cap_factor`` times that in wall-clock time.

    Args:
        meter: what is counted (one submission's sandboxes and grading thread).
        seconds: the CPU seconds this budget allows (wall-clock seconds with a ``wall_only`` meter).
        what: what the budget belongs to, for messages ("the check", "the submission").
        cap_factor: the safety cap, as a multiple of ``seconds`` of wall-clock time.
        parent: an enclosing budget with the same meter (a cell's or a check's is inside the
            submission's); this one runs out when its parent does.
    """

    def __init__(self, meter: CpuMeter, seconds: float, *, what: str, cap_factor: float,
                 parent: Budget | None = None) -> None:
        self.meter = meter
        self.seconds = float(seconds)
        self.what = what
        self.cap_factor = float(cap_factor)
        if parent is not None and parent.meter is not meter:
            raise ValueError("a budget and its parent must count with the same meter")
        self.parent = parent
        self._start = meter.now(fresh=True)
        wall = math.inf if meter.wall_only else self.seconds * self.cap_factor
        self.cap_s = wall
        """The safety cap in wall-clock seconds (infinite with a ``wall_only`` meter: the budget is the cap)."""
        self._cap_at = time.monotonic() + wall
        self._countdown = 1
        self._stride = 1
        self._looked_at = time.monotonic()

    @classmethod
    def wall(cls, seconds: float, what: str = "the request") -> Budget:
        """A plain wall-clock budget (the grader's own waits: starting a sandbox, copying files)."""
        return cls(CpuMeter(wall_only=True), seconds, what=what, cap_factor=1.0)

    @property
    def in_cpu_time(self) -> bool:
        """``True`` when the budget counts CPU time, ``False`` when it counts wall-clock time."""
        return not self.meter.wall_only

    def used(self) -> float:
        """Seconds of this budget used so far."""
        return self.meter.now() - self._start

    def _chain(self) -> list[Budget]:
        chain: list[Budget] = []
        budget: Budget | None = self
        while budget is not None:
            chain.append(budget)
            budget = budget.parent
        return chain

    def remaining(self) -> float:
        """Seconds left: the least of the CPU time left here and in the parents, and of their caps' wall time."""
        spent, now = self.meter.now(), time.monotonic()
        return min(min(b.seconds - (spent - b._start), b._cap_at - now) for b in self._chain())

    def expired(self, *, fresh: bool = False) -> Expiry | None:
        """The budget (this one or a parent) that ran out, CPU time before caps; ``None`` while none has.

        A cap found expired is recorded on the meter (``meter.cap_hit``), whoever looks.
        """
        spent, now = self.meter.now(fresh=fresh), time.monotonic()
        chain = self._chain()
        for b in chain:
            if spent - b._start >= b.seconds:
                return Expiry(b, cap=False)
        for b in chain:
            if now >= b._cap_at:
                expiry = Expiry(b, cap=True)
                if self.meter.cap_hit is None:
                    self.meter.cap_hit = expiry
                return expiry
        return None

    def poll(self) -> Expiry | None:
        """:meth:`expired`, cheap enough for every step of a loop: it reads the clocks only every few calls.

        The number of calls between two looks adapts so that a look comes about every
        couple of milliseconds however fast or slow the loop is.
        """
        self._countdown -= 1
        if self._countdown > 0:
            return None
        now = time.monotonic()
        elapsed = max(now - self._looked_at, 1e-9)
        self._looked_at = now
        self._stride = int(max(1, min(self._stride * _LOOK_INTERVAL_S / elapsed, 2 * self._stride, _MAX_STRIDE)))
        self._countdown = self._stride
        return self.expired()

    def wait_slice(self) -> float:
        """How long a wait may block before it looks at this budget again (seconds, > 0)."""
        return max(min(WAIT_SLICE_S, self.remaining()), 0.001)

    def describe(self) -> str:
        """``"10 s of CPU time"`` (or ``"10 s"`` for a wall-clock budget): for messages, never measured values."""
        return f"{self.seconds:g} s of CPU time" if self.in_cpu_time else f"{self.seconds:g} s"
