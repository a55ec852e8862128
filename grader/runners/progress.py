"""Batch progress for a person watching: a live bar on a terminal, plain lines otherwise."""

from __future__ import annotations

import sys
import time
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.progress import Progress as RichProgress


class Progress:
    """Counts graded, failed (unreadable) and errored submissions as events arrive."""

    def __init__(self, total: int, label: str = "grading", stream: Any = None) -> None:
        self.total = total
        self.label = label
        self.stream = stream or sys.stderr
        self.counts = {"graded": 0, "failed": 0, "errored": 0, "skipped": 0}
        self.started = time.monotonic()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._bar: RichProgress | None = None
        self._task: Any = None

    def __enter__(self) -> Progress:
        return self

    def _open_bar(self) -> None:
        # The live bar refreshes from a thread of its own: it starts with the first grading, after the batch
        # has forked its workers (grader.runners.pool forks only from a process with a single thread).
        if self.tty and self._bar is None:
            self._bar = RichProgress(
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("{task.fields[counts]}"), TimeElapsedColumn(), TextColumn("ETA"),
                TimeRemainingColumn(), console=Console(file=self.stream), transient=False)
            self._bar.__enter__()
            self._task = self._bar.add_task(self.label, total=self.total, counts=self._counts_text())
            self._bar.update(self._task, completed=sum(self.counts.values()))

    def __exit__(self, *exc: object) -> None:
        self._open_bar()  # a batch with nothing to grade still shows its counts
        if self._bar is not None:
            self._bar.__exit__(None, None, None)

    def _counts_text(self) -> str:
        c = self.counts
        return (f"[green]{c['graded']} graded[/] [red]{c['failed']} failed[/] "
                f"[magenta]{c['errored']} with errors[/] [dim]{c['skipped']} skipped[/]")

    def event(self, kind: str, sub: Any, result: Any) -> None:
        """Receive a batch event: ``skip``, ``start`` or ``done``."""
        if kind == "start":
            self._open_bar()
            return
        if kind == "skip":
            self.counts["skipped"] += 1
        elif result is not None and result.status == "failed":
            self.counts["failed"] += 1
        elif result is not None and any(t.status in ("error", "timeout") for t in result.tests):
            self.counts["errored"] += 1
        else:
            self.counts["graded"] += 1
        done = sum(self.counts.values())
        if kind != "skip":
            self._open_bar()
        if self._bar is not None:
            self._bar.update(self._task, completed=done, counts=self._counts_text())
            return
        if self.tty:
            return  # skipped before the bar opens: counted, shown when it does
        elapsed = time.monotonic() - self.started
        eta = elapsed / max(done - self.counts["skipped"], 1) * (self.total - done)
        what = "skipped (already graded)" if kind == "skip" else (
            f"{result.score:g}/{result.max_score:g} {result.status}" if result is not None else "")
        print(f"[{done}/{self.total}] {sub.student}: {what}  (elapsed {elapsed:.0f} s, ETA {eta:.0f} s)",
              file=self.stream, flush=True)
