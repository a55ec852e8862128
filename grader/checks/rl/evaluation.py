"""Evaluating a policy in environments the grader owns, many episodes at once.

The environment always lives in the grader process. A student policy is only
ever asked "which actions for these observations?" (:class:`PolicyQuery`),
for many episodes at once in lockstep, so one round trip over the sandbox
boundary serves a whole batch of episodes. Episode seeds come from the
check's seed, so a regrade replays the same episodes; the environments come
from a per-thread pool (:func:`env_pool`) and are reset with each episode's
seed, which forgets everything before it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from grader.core.outcomes import CheckFailed
from grader.core.values import as_array
from grader.envs.fast import CartPoleBatch, fast_env_pool, step_all
from grader.envs.make import env_pool, episode_seeds, validate_actions

__all__ = ["EvalResult", "PolicyQuery", "env_pool", "evaluate_policy", "greedy_from_probs", "greedy_from_table"]


class PolicyQuery(Protocol):
    """Anything that maps a batch of observations to a batch of actions."""

    def __call__(self, observations: np.ndarray) -> Any: ...


class Deadline(Protocol):
    def check_time(self) -> None: ...


@dataclass
class EvalResult:
    """Per-episode outcome of an evaluation."""

    returns: np.ndarray
    lengths: np.ndarray
    seeds: list[int]
    wall_s: float = 0.0

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns))

    @property
    def sem(self) -> float:
        """Standard error of the mean return."""
        return float(np.std(self.returns, ddof=1) / math.sqrt(len(self.returns))) if len(self.returns) > 1 else 0.0

    def details(self) -> dict[str, Any]:
        return {"episodes": len(self.returns), "mean_return": round(self.mean, 4), "std_return": round(self.std, 4),
                "standard_error": round(self.sem, 4), "min_return": float(np.min(self.returns)),
                "max_return": float(np.max(self.returns)), "mean_length": float(np.mean(self.lengths)),
                "returns": [float(r) for r in self.returns]}


def evaluate_policy(act: PolicyQuery, env_id: str, seed: int, n_episodes: int = 100, *,
                    ctx: Deadline | None = None, env_kwargs: dict[str, Any] | None = None,
                    who: str = "your policy", max_steps: int | None = None) -> EvalResult:
    """Run ``n_episodes`` seeded episodes in lockstep, asking ``act`` for a batch of actions per step.

    Args:
        act: returns one action per observation row (the rows are the episodes still running).
        env_id: gymnasium id (resolved with a helpful error for old ids).
        seed: the check's evaluation seed; episode ``i`` resets with ``derive_seed(seed, "episode", i)``.
        n_episodes: number of episodes.
        ctx: anything with ``check_time()``, called every step (the check's budget).
        env_kwargs: passed to ``gymnasium.make``.
        who: how to name the policy in error messages.
        max_steps: extra cap on steps per episode (on top of the env's own limit).
    """

    started = time.monotonic()
    seeds = episode_seeds(seed, n_episodes)
    envs = fast_env_pool(env_id, n_episodes, env_kwargs)
    obs = [env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)]
    space = envs[0].action_space
    if CartPoleBatch.fits(envs):
        def choose(batch: np.ndarray) -> np.ndarray:
            if ctx is not None:
                ctx.check_time()
            return validate_actions(act(batch), space, len(batch), who=who)

        lengths, _, _ = CartPoleBatch(envs).play(obs, choose, record=False, max_steps=max_steps)
        # CartPole's return: 1.0 a step.
        return EvalResult(lengths.astype(np.float64), lengths, seeds, time.monotonic() - started)
    returns = np.zeros(n_episodes)
    lengths = np.zeros(n_episodes, dtype=np.int64)
    active = list(range(n_episodes))
    while active:
        if ctx is not None:
            ctx.check_time()
        batch = np.stack([np.asarray(obs[i]) for i in active])
        actions = validate_actions(act(batch), space, len(active), who=who)
        still = []
        for i, (obs[i], reward, terminated, truncated) in zip(active, step_all(envs, active, actions), strict=True):
            returns[i] += float(reward)
            lengths[i] += 1
            if not (terminated or truncated or (max_steps is not None and lengths[i] >= max_steps)):
                still.append(i)
        active = still
    return EvalResult(returns, lengths, seeds, time.monotonic() - started)


def greedy_from_probs(probs_fn: Callable[[np.ndarray], Any], *, who: str = "predict_probs") -> PolicyQuery:
    """A policy query that picks the most probable action of a probability-returning function."""

    def act(observations: np.ndarray) -> np.ndarray:
        probs = as_array(probs_fn(observations), what=f"{who}(states)")
        if probs.ndim != 2 or probs.shape[0] != len(observations):
            raise CheckFailed(f"{who}(states) should return one row of action probabilities per state: "
                              f"shape ({len(observations)}, n_actions), got {probs.shape}")
        return np.argmax(probs, axis=1)

    return act


def greedy_from_table(table: np.ndarray) -> PolicyQuery:
    """The greedy policy of a (n_states, n_actions) table held in the grader (CEM policy, Q-table)."""
    table = np.asarray(table, dtype=float)

    def act(observations: np.ndarray) -> np.ndarray:
        return np.argmax(table[np.asarray(observations, dtype=np.int64)], axis=1)

    return act
