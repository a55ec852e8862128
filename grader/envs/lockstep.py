"""Sessions played in lockstep: one episode per environment, every running episode asked for at once.

The grader's CEM and REINFORCE trainings play their sessions this way, and so does the student side when it
plays a batch ahead (:mod:`grader.inside.rl_side`): one copy of the loop, so the two agree step for step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from grader.core.outcomes import CheckFailed
from grader.core.step_budget import StepCounter
from grader.core.values import as_array, describe
from grader.envs.fast import CartPoleBatch, step_all


def checked_probabilities(raw: Any, n: int, n_actions: int, who: str) -> np.ndarray:
    """``raw`` as ``n`` rows of ``n_actions`` probabilities, or a :class:`CheckFailed` naming ``who``."""
    probs = as_array(raw, what=f"{who}(states)")
    if probs.shape != (n, n_actions):
        raise CheckFailed(f"{who}(states) should return shape ({n}, {n_actions}), got {probs.shape}.")
    # np.allclose(sums, 1.0, atol=1e-4) written out (|sum - 1| <= atol + rtol): allclose's generality
    # was a tenth of the grader's time in a CEM check, which asks this of every step's batch.
    if not np.isfinite(probs).all() or (probs < 0).any() or \
            not (np.abs(probs.sum(axis=1) - 1.0) <= 1e-4 + 1e-5).all():
        raise CheckFailed(f"{who}(states) should return probability rows (non-negative, summing to 1), got "
                          f"{describe(probs)}.")
    return probs


def sample_actions(probs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action per row of ``probs``, drawn with ``rng`` (one uniform number a row)."""
    cumulative = np.cumsum(probs, axis=1)
    cumulative[:, -1] = 1.0
    return (rng.random(len(probs))[:, None] < cumulative).argmax(axis=1)


def lockstep_sessions(ctx: Any, envs: list[Any], seeds: Sequence[int], act: Callable[[np.ndarray], np.ndarray],
                      budget: StepCounter) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Play one episode per env (grader side), asking ``act`` for all running episodes at once."""
    n = len(envs)
    obs = [env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)]
    if CartPoleBatch.fits(envs):
        return _lockstep_together(CartPoleBatch(envs), obs, act, budget)
    states: list[list[np.ndarray]] = [[] for _ in range(n)]
    actions: list[list[int]] = [[] for _ in range(n)]
    returns = np.zeros(n)
    active = list(range(n))
    while active:
        # One conversion for the whole batch (the same float32 values as converting each row).
        batch = np.asarray(np.stack([obs[i] for i in active]), dtype=np.float32)
        chosen = np.asarray(act(batch)).tolist()
        budget.spend(len(active))
        still = []
        for j, (i, (obs[i], reward, terminated, truncated)) in enumerate(
                zip(active, step_all(envs, active, chosen), strict=True)):
            states[i].append(batch[j])
            actions[i].append(int(chosen[j]))
            returns[i] += float(reward)
            if not (terminated or truncated):
                still.append(i)
        active = still
    return [np.stack(s) for s in states], [np.asarray(a, dtype=np.int64) for a in actions], returns


def _lockstep_together(together: CartPoleBatch, first: list[np.ndarray], act: Callable[[np.ndarray], np.ndarray],
                       budget: StepCounter) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """:func:`lockstep_sessions` on a :class:`CartPoleBatch`: the same sessions, with no loop over episodes."""

    def choose(batch: np.ndarray) -> np.ndarray:
        chosen = np.asarray(act(batch)).astype(np.int64)
        budget.spend(len(batch))
        return chosen

    lengths, states, actions = together.play(first, choose)
    return states, actions, lengths.astype(np.float64)  # CartPole's return: 1.0 a step
