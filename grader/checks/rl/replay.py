"""Trainings played ahead by the student side and replayed by the grader.

A protocol that trains in lockstep asks the student's code about every step's batch of states; through
the sandbox each question is a round trip. Played ahead, the student side runs the protocol's lockstep
loop itself, in its own copy of the environments, and sends back a transcript; the grader replays the
same steps in its own environments, compares them, and validates and counts every answer as a round
trip's. The training the grader records is its own and equals the step-by-step one call for call.

This module holds what the protocols (``tabular_td``, ``mlp_cem``, ``reinforce``) share:
the ``play_ahead`` setting (:func:`grader.course.training.play_ahead_field`), :func:`with_play_ahead` (when
to play ahead,
and the step-by-step training again when a transcript disagrees: :class:`Diverged`),
:func:`start_playing` (the student side's copy of the environments) and :class:`SessionReplay`, the
replay of a batch of episodes played by ``_play_sessions`` in :mod:`grader.inside.rl_side`
(``mlp_cem`` and ``reinforce``: :meth:`SessionReplay.answer` stands in for the round trip in the
grader's own lockstep loop). ``tabular_td`` replays its own transcripts (``TabularTD._replay``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from grader.checks.rl.calls import StudentSide, student_error, unsendable_error

__all__ = ["Diverged", "SessionReplay", "start_playing", "with_play_ahead"]

T = TypeVar("T")


class Diverged(Exception):
    """The student side's play-ahead does not match the grader's replay (a changed environment, or tampering)."""


def with_play_ahead(ctx: Any, seed: int, play_ahead: bool | None, train: Callable[[bool], T]) -> T:
    """``train(ahead)`` for one attempt; when the replay finds the student side's transcript wrong, the attempt is
    trained again from the start step by step, and the check's output says so."""
    ahead = play_ahead if play_ahead is not None else bool(ctx.student.separate_process)
    try:
        return train(ahead)
    except Diverged as exc:
        if not ahead:
            raise
        ctx.log(f"In this attempt, {exc}; the training was run again from the start, one round "
                "trip per step.")
        return train(False)


def start_playing(side: StudentSide, env_id: str, env_kwargs: dict[str, Any], n: int, actions_seed: int | None,
                  *, where: str) -> bool:
    """Make the student side's copy of ``n`` environments (and of the grader's action generator, seeded with
    ``actions_seed``); ``False`` when they cannot be made there (nothing has run: train step by step)."""
    ready = side.call("play_start", env_id, env_kwargs, n, actions_seed, where=where)
    return not (isinstance(ready, dict) and "unavailable" in ready)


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
        self.answers, self.raised, self.unsendable = played["answers"], played.get("raised"), played.get("unsendable")
        if len(self.steps) != len(self.answers) or sum(self.steps) != len(self.observations):
            raise self._diverged("sent a malformed transcript")
        self.step, self.row = 0, 0

    def _diverged(self, how: str) -> Diverged:
        return Diverged(f"the student side's copy of {self.what} {how}")

    def answer(self, batch: np.ndarray) -> Any:
        """What the student's code answered to ``batch``, this step's states in the grader's environments."""
        if self.step == len(self.answers):
            if isinstance(self.raised, dict):
                raise student_error(self.where, self.raised)
            if isinstance(self.unsendable, str):
                raise unsendable_error(self.where, self.unsendable)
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
