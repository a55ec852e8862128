"""Episodes run side by side in lockstep: the bookkeeping both sides of a tabular training follow.

The grader's training of a tabular agent (:mod:`grader.checks.rl.td`) and the
student side's play-ahead of that training (``td_play`` in
:mod:`grader.inside.rl_side`) step their own copies of the
environments through :class:`EpisodeStreams`: which stream starts which
episode, with which seed, and what is recorded of every step is this one
piece of code on both sides, so the grader can replay the student side's
steps and compare them with its own, value for value.

Nothing here is secret: the student side imports it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from grader.core.seeding import derive_seed

__all__ = ["EpisodeStreams", "Transitions"]


class Transitions:
    """What one lockstep step did in some streams, in stream order."""

    def __init__(self) -> None:
        self.states: list[int] = []
        self.actions: list[int] = []
        self.rewards: list[float] = []
        self.next_states: list[int] = []
        self.terminated: list[bool] = []
        self.ends: list[int] = []
        """Per transition: 0 the episode goes on, 1 terminated, 2 truncated, 3 both."""
        self.position: dict[int, int] = {}
        """Stream -> index of its transition, for a stream that goes on from that transition's next state."""

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``states, actions, rewards, next_states, terminated``, as ``update`` is fed them."""
        return (np.asarray(self.states, dtype=np.int64), np.asarray(self.actions, dtype=np.int64),
                np.asarray(self.rewards, dtype=np.float64), np.asarray(self.next_states, dtype=np.int64),
                np.asarray(self.terminated, dtype=bool))


class EpisodeStreams:
    """``len(envs)`` streams playing ``n_episodes`` episodes in all, each new episode on the next free stream.

    Episode ``k`` (counted over all streams, in the order they start) is reset
    with ``derive_seed(seed, "episode", k)``. A stream with no episode left has
    ``obs[i] is None``.
    """

    def __init__(self, envs: Sequence[Any], n_episodes: int, seed: int) -> None:
        self.envs = list(envs)
        self.n_episodes = n_episodes
        self.seed = seed
        self.obs: list[int | None] = [None] * len(self.envs)
        self.returns: list[float] = []
        """The return of every finished episode, in the order they finished."""
        self._episode_return = [0.0] * len(self.envs)
        self._started = 0
        for i in range(len(self.envs)):
            self._start(i)

    def _start(self, i: int) -> None:
        if self._started >= self.n_episodes:
            self.obs[i] = None
            return
        self.obs[i] = int(self.envs[i].reset(seed=derive_seed(self.seed, "episode", self._started))[0])
        self._episode_return[i] = 0.0
        self._started += 1

    def active(self) -> list[int]:
        """The streams with an episode in progress, in stream order."""
        return [i for i, o in enumerate(self.obs) if o is not None]

    def observations(self, streams: Sequence[int]) -> np.ndarray:
        return np.asarray([self.obs[i] for i in streams], dtype=np.int64)

    def play(self, streams: Sequence[int], actions: Sequence[int] | np.ndarray) -> Transitions:
        """Step each of ``streams`` with its action; an episode that ends starts the next one on its stream."""
        done = Transitions()
        for i, a in zip(streams, actions, strict=True):
            s2, reward, terminated, truncated, _ = self.envs[i].step(int(a))
            done.states.append(int(self.obs[i]))  # type: ignore[arg-type]  # active streams only: set (no cast per step)
            done.actions.append(int(a))
            done.rewards.append(float(reward))
            done.next_states.append(int(s2))
            done.terminated.append(bool(terminated))
            done.ends.append(int(bool(terminated)) | int(bool(truncated)) << 1)
            self._episode_return[i] += float(reward)
            if terminated or truncated:
                self.returns.append(self._episode_return[i])
                self._start(i)
            else:
                self.obs[i] = int(s2)
                done.position[i] = len(done.states) - 1
        return done
