"""Many episodes of a deterministic toy-text environment at once, simulated with numpy from its table."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from grader.envs.make import env_pool, make_env

__all__ = ["TabularModel"]


@dataclass(frozen=True)
class TabularModel:
    """The transition table of a deterministic toy-text environment, for simulating many episodes at once.

    Built from the ``P`` table of the grader's own environment (:func:`grader.envs.make.make_env`); start
    states come from that environment's seeded ``reset``. Simulating 500 Taxi sessions in lockstep with
    numpy is about 50 times faster than stepping 500 environments one step at a time, and gives the same
    trajectories (``tests/checks/test_rl.py`` checks this against ``env.step``).
    """

    env_id: str
    next_state: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray
    max_steps: int

    @property
    def n_states(self) -> int:
        return int(self.next_state.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.next_state.shape[1])

    @staticmethod
    def deterministic(env_id: str, env_kwargs: dict[str, Any] | None = None) -> bool:
        """Whether ``env_id`` has a transition table with one outcome per state and action."""
        try:
            TabularModel.of(env_id, tuple(sorted((env_kwargs or {}).items())))
        except (RuntimeError, AttributeError, TypeError):
            return False
        return True

    @staticmethod
    @functools.cache
    def of(env_id: str, env_kwargs: tuple[tuple[str, Any], ...] = ()) -> TabularModel:
        env = make_env(env_id, 0, **dict(env_kwargs))
        table = env.unwrapped.P  # type: ignore[attr-defined]  # toy-text envs expose their transition table
        n_s, n_a = int(env.observation_space.n), int(env.action_space.n)  # type: ignore[attr-defined]
        next_state = np.zeros((n_s, n_a), dtype=np.int64)
        reward = np.zeros((n_s, n_a))
        terminal = np.zeros((n_s, n_a), dtype=bool)
        for s in range(n_s):
            for a in range(n_a):
                outcomes = table[s][a]
                if len(outcomes) != 1 or outcomes[0][0] != 1.0:
                    raise RuntimeError(f"{env_id} is not deterministic at state {s}, action {a}")
                _, next_state[s, a], reward[s, a], terminal[s, a] = outcomes[0]
        max_steps = env.spec.max_episode_steps if env.spec else None
        env.close()
        return TabularModel(env_id, next_state, reward, terminal, int(max_steps or 10**4))

    def starts(self, seeds: Sequence[int]) -> np.ndarray:
        """Start states of seeded episodes: ``reset(seed=s)`` of the grader's env (one env serves all)."""
        env = env_pool(self.env_id, 1)[0]
        return np.array([env.reset(seed=s)[0] for s in seeds], dtype=np.int64)

    def rollouts(self, policy: np.ndarray, starts: np.ndarray, rng: np.random.Generator
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sessions of a stochastic policy, sampled in the grader: states, actions (padded), returns, lengths."""
        n, t_max = len(starts), self.max_steps
        states = np.zeros((n, t_max), dtype=np.int64)
        actions = np.zeros((n, t_max), dtype=np.int64)
        returns = np.zeros(n)
        lengths = np.zeros(n, dtype=np.int64)
        s = starts.copy()
        alive = np.ones(n, dtype=bool)
        cumulative = np.cumsum(policy, axis=1)
        cumulative[:, -1] = 1.0  # rounding must never make the last action unreachable
        for t in range(t_max):
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            here = s[idx]
            a = (rng.random(idx.size)[:, None] < cumulative[here]).argmax(axis=1)
            states[idx, t], actions[idx, t] = here, a
            returns[idx] += self.reward[here, a]
            lengths[idx] += 1
            s[idx] = self.next_state[here, a]
            alive[idx] = ~self.terminal[here, a]
        return states, actions, returns, lengths
