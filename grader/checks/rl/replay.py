"""The grader's replay of episodes the student side played ahead in its own copy of the environments.

A protocol that plays a batch of episodes in lockstep, asking the student's code for every step's
batch of states (``predict_probs``, ``pg_act``), can let the student side play the whole batch
itself (``play_sessions`` in :mod:`grader.checks.rl.student_side`) and send back a transcript: the
states of every step and what the student's code answered to them. The grader then runs its own
lockstep loop in its own environments with :meth:`SessionReplay.answer` standing in for the round
trip: it compares the states its environments give with the ones the student side asked about, and
hands back the recorded answer, which the protocol validates and uses exactly as it would a
round trip's. One round trip per batch instead of one per step; the grader's episodes, budget and
messages are its own.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from grader.checks.rl.calls import student_error

__all__ = ["SessionReplay", "SessionsDiverged"]


class SessionsDiverged(Exception):
    """The student side's play-ahead does not match the grader's replay (a changed environment, or tampering)."""


class SessionReplay:
    """One transcript of ``play_sessions``, answered step by step to the grader's own lockstep loop."""

    def __init__(self, played: Any, where: str, what: str) -> None:
        """``where`` prefixes a student error's message; ``what`` names the batch in divergence messages."""
        self.where, self.what = where, what
        if not isinstance(played, dict) or not isinstance(played.get("answers"), list):
            raise self._diverged("sent a malformed transcript")
        try:
            self.observations = np.asarray(played["observations"])
            self.steps = [int(n) for n in played["steps"]]
        except (KeyError, TypeError, ValueError):
            raise self._diverged("sent a malformed transcript") from None
        self.answers, self.raised = played["answers"], played.get("raised")
        if len(self.steps) != len(self.answers) or sum(self.steps) != len(self.observations):
            raise self._diverged("sent a malformed transcript")
        self.step, self.row = 0, 0

    def _diverged(self, how: str) -> SessionsDiverged:
        return SessionsDiverged(f"the student side's copy of {self.what} {how}")

    def answer(self, batch: np.ndarray) -> Any:
        """What the student's code answered to ``batch``, this step's states in the grader's environments."""
        if self.step == len(self.answers):
            if isinstance(self.raised, dict):
                raise student_error(self.where, self.raised)
            raise self._diverged("stopped before the grader's")
        seen = self.observations[self.row:self.row + self.steps[self.step]]
        if seen.dtype != batch.dtype or not np.array_equal(seen, batch):
            raise self._diverged("disagreed with the grader's environments")
        raw = self.answers[self.step]
        self.step, self.row = self.step + 1, self.row + len(batch)
        return raw

    def finished(self) -> None:
        """After the grader's episodes have all ended: the student side played no step more than they did."""
        if self.step != len(self.answers):
            raise self._diverged("went on after the grader's ended")
