"""Environments for the grader's training and evaluation loops, stepped without their per-step overhead.

A gymnasium environment made by :func:`grader.envs.make_env` is wrapped in
``TimeLimit(OrderEnforcing(PassiveEnvChecker(env)))``; a toy-text one also
computes an action mask and samples its one possible outcome at every step.
The grader's loops step millions of times, so :func:`fast_env_pool` gives
environments that behave exactly the same for them, for less:

* for a deterministic toy-text environment (Taxi, CliffWalking, FrozenLake
  without slipping) the step is a lookup in its transition table
  (:class:`~grader.checks.rl.tabular.TabularModel`), and every environment of
  the pool resets through one real environment (a reset with a seed depends on
  nothing but the seed);
* any other environment is stepped unwrapped, its step limit counted here.

The same seeds give the same episodes as :func:`~grader.checks.rl.evaluation.env_pool`'s
environments (``tests/test_rl.py`` compares them step by step). Only
``reset(seed=...)`` is allowed: an unseeded reset would continue a stream
shared by the pool.
"""

from __future__ import annotations

import functools
import threading
from typing import Any

from grader.checks.rl.tabular import TabularModel
from grader.envs import make_env
from grader.seeding import derive_seed

__all__ = ["FastEnv", "fast_env_pool"]


class FastEnv:
    """One environment of a :func:`fast_env_pool` (``reset(seed=)`` and ``step`` only)."""

    def __init__(self, env: Any, model: TabularModel | None) -> None:
        self.env = env
        self.model = model
        self._raw = env.unwrapped
        self._limit = env.spec.max_episode_steps if env.spec is not None else None
        self._t = 0
        self._s = 0
        self.spec = env.spec
        self.action_space = env.action_space
        self.observation_space = env.observation_space

    def reset(self, *, seed: int) -> tuple[Any, dict[str, Any]]:
        if seed is None:
            raise ValueError("a fast environment resets with a seed only")
        obs, info = self.env.reset(seed=seed)
        self._t = 0
        if self.model is not None:
            self._s = int(obs)
        return obs, info

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        self._t += 1
        if self.model is not None:
            s, a = self._s, int(action)
            self._s = int(self.model.next_state[s, a])
            obs, reward, terminated, truncated = self._s, float(self.model.reward[s, a]), \
                bool(self.model.terminal[s, a]), False
        else:
            obs, reward, terminated, truncated, _ = self._raw.step(action)
        if self._limit is not None and self._t >= self._limit:
            truncated = True
        return obs, reward, terminated, truncated, {}

    def close(self) -> None:
        pass


def fast_env_pool(env_id: str, n: int, env_kwargs: dict[str, Any] | None = None) -> list[FastEnv]:
    """``n`` environments for the grader's loops, made once per thread (see the module docstring)."""
    key = tuple(sorted((env_kwargs or {}).items()))
    return _pool(env_id, n, key, threading.get_ident())


@functools.cache
def _pool(env_id: str, n: int, kwargs: tuple[tuple[str, Any], ...], thread: int) -> list[FastEnv]:
    if TabularModel.deterministic(env_id, dict(kwargs)):
        model = TabularModel.of(env_id, kwargs)
        shared = make_env(env_id, derive_seed(0, env_id, "fast-pool"), **dict(kwargs))
        return [FastEnv(shared, model) for _ in range(n)]
    return [FastEnv(make_env(env_id, derive_seed(0, env_id, "fast-pool", i), **dict(kwargs)), None)
            for i in range(n)]
