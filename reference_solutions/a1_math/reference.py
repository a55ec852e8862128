"""Reference implementations for Assignment 1 (``a1_math``).

Private: this module lives in ``reference_solutions/`` and is only imported by
the hidden checks, in the grader process. It never reaches students.

Conventions (the same as in the notebook): an episode's rewards are
``r_0, ..., r_{T-1}``, where ``r_t`` is the reward received after action
``a_t``; the return from step ``t`` is ``G_t = sum_k gamma^k r_{t+k}``.
MDPs are arrays ``P[s, a, s']`` (transition probabilities), ``R[s, a]``
(expected immediate reward) and policies ``policy[s, a] = pi(a | s)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

# ----------------------------------------------------------------- question data
# The numbers of questions 1b, 3b, 5 and 7 are per-student parameters (``parameters.py``): the hidden
# checks read them from ``ctx.variant`` and compute the expected answers with the functions below.

Q3_FRACTION = 0.99
"""Fraction of the infinite return the truncated return must reach."""

MAZE_OPTIONS = frozenset({1, 2, 3, 4})
"""Question 4's options about the key-and-door maze."""
PONG_OPTIONS = frozenset({5, 6})
"""Question 4's options about the simplified Pong."""
MARKOV_STATES = frozenset({1, 3, 4, 6})
"""Answer of question 4: the options whose state representation is Markov."""


def robot_mdp(p: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The cleaning-robot MDP of questions 5 and 6 with a student's parameters ``p``: ``(P, R, pi, gamma)``.

    States: 0 = battery high, 1 = battery low, 2 = battery flat.
    Actions: 0 = clean, 1 = go to the dock and recharge. The notebook's data cell builds the same arrays.
    """
    P = np.zeros((3, 2, 3))
    P[0, 0] = [p["p_stay_high"], p["p_drain"], 0.0]  # cleaning drains a full battery now and then
    P[0, 1] = [1.0, 0.0, 0.0]
    P[1, 0] = [0.0, p["p_stay_low"], p["p_flat"]]  # cleaning on a low battery may flatten it
    P[1, 1] = [1.0, 0.0, 0.0]
    P[2, 0] = [0.0, 0.0, 1.0]  # a flat robot cannot move
    P[2, 1] = [1.0, 0.0, 0.0]  # ... until someone carries it to the dock
    R = np.array([[p["r_clean"], 0.0],
                  [p["r_clean"], 0.0],
                  [0.0, p["r_rescue"]]])
    pi = np.array([[p["pi_high_clean"], p["pi_high_recharge"]],
                   [p["pi_low_clean"], p["pi_low_recharge"]],
                   [0.0, 1.0]])
    return P, R, pi, float(p["robot_gamma"])


# ----------------------------------------------------------------- returns


def discounted_return(rewards: Sequence[float], gamma: float) -> float:
    """``G_0 = sum_t gamma^t r_t`` (0.0 for an empty episode)."""
    r = np.asarray(rewards, dtype=float).reshape(-1)
    return float(np.sum(r * gamma ** np.arange(r.size)))


def returns_to_go(rewards: Sequence[float], gamma: float) -> np.ndarray:
    """``G_t`` for every step, by the backward recursion ``G_t = r_t + gamma G_{t+1}``."""
    r = np.asarray(rewards, dtype=float).reshape(-1)
    out = np.zeros(r.size)
    g = 0.0
    for t in range(r.size - 1, -1, -1):
        g = r[t] + gamma * g
        out[t] = g
    return out


def infinite_constant_return(r: float, gamma: float) -> float:
    """``sum_{k>=0} gamma^k r = r / (1 - gamma)``; raises ``ValueError`` unless ``0 <= gamma < 1``."""
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"the infinite return converges only for 0 <= gamma < 1, got gamma={gamma}")
    return float(r) / (1.0 - gamma)


def steps_to_fraction(gamma: float, fraction: float) -> int:
    """Smallest ``T`` with ``sum_{k<T} gamma^k >= fraction / (1 - gamma)``, i.e. ``gamma^T <= 1 - fraction``."""
    return math.ceil(math.log(1.0 - fraction) / math.log(gamma))


# ----------------------------------------------------------------- dynamic programming


def policy_evaluation(P: np.ndarray, R: np.ndarray, policy: np.ndarray, gamma: float) -> np.ndarray:
    """Solve the Bellman expectation equation ``V = R_pi + gamma P_pi V`` exactly."""
    P, R, policy = (np.asarray(x, dtype=float) for x in (P, R, policy))
    r_pi = np.sum(policy * R, axis=1)
    p_pi = np.einsum("sa,sat->st", policy, P)
    return np.linalg.solve(np.eye(len(r_pi)) - gamma * p_pi, r_pi)


def q_values(P: np.ndarray, R: np.ndarray, V: np.ndarray, gamma: float) -> np.ndarray:
    """``Q[s, a] = R[s, a] + gamma sum_s' P[s, a, s'] V[s']``."""
    return np.asarray(R, dtype=float) + gamma * np.asarray(P, dtype=float) @ np.asarray(V, dtype=float)


def value_iteration(P: np.ndarray, R: np.ndarray, gamma: float, tol: float = 1e-8) -> tuple[np.ndarray, np.ndarray]:
    """Iterate the Bellman optimality operator from ``V = 0`` until the sup-norm change is below ``tol``.

    Returns ``(V, policy)``: the last iterate and the actions greedy with respect to it.
    """
    P, R = np.asarray(P, dtype=float), np.asarray(R, dtype=float)
    V = np.zeros(R.shape[0])
    while True:
        V_new = q_values(P, R, V, gamma).max(axis=1)
        done = np.max(np.abs(V_new - V)) < tol
        V = V_new
        if done:
            break
    return V, q_values(P, R, V, gamma).argmax(axis=1).astype(np.int64)


# ----------------------------------------------------------------- cross-entropy method


def tabular_cem_update(elite_states: Sequence[int], elite_actions: Sequence[int],
                       n_states: int, n_actions: int) -> np.ndarray:
    """``pi(a | s)`` = share of elite pairs in state ``s`` that took ``a``; unvisited states uniform."""
    counts = np.zeros((n_states, n_actions))
    np.add.at(counts, (np.asarray(elite_states, dtype=int), np.asarray(elite_actions, dtype=int)), 1.0)
    visits = counts.sum(axis=1, keepdims=True)
    uniform = np.full((n_states, n_actions), 1.0 / n_actions)
    return np.where(visits > 0, counts / np.maximum(visits, 1.0), uniform)


def gaussian_cem_update(elites: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Maximum-likelihood diagonal Gaussian of the elites: per-dimension mean and population std."""
    x = np.asarray(elites, dtype=float)
    return x.mean(axis=0), x.std(axis=0, ddof=0)


# ----------------------------------------------------------------- policy gradients


def softmax(logits: np.ndarray) -> np.ndarray:
    """Numerically stable softmax over the last axis."""
    z = np.asarray(logits, dtype=float)
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


def grad_log_softmax(logits: np.ndarray, a: int) -> np.ndarray:
    """Gradient of ``log softmax(logits)[a]`` with respect to the logits: ``onehot(a) - softmax(logits)``."""
    g = -softmax(logits)
    g[int(a)] += 1.0
    return g


def reinforce_bandit_estimate(logits: np.ndarray, actions: Sequence[int], rewards: Sequence[float]) -> np.ndarray:
    """``(1/N) sum_i r_i grad log pi(a_i)`` for a softmax policy over the bandit's arms."""
    pi = softmax(logits)
    a = np.asarray(actions, dtype=int)
    r = np.asarray(rewards, dtype=float)
    onehot = np.eye(pi.size)[a]
    return np.mean(r[:, None] * (onehot - pi), axis=0)


def optimal_values(P: np.ndarray, R: np.ndarray, gamma: float, max_iter: int = 1000) -> np.ndarray:
    """``V*`` by policy iteration: exact up to linear-solve round-off (used to judge value iteration)."""
    P, R = np.asarray(P, dtype=float), np.asarray(R, dtype=float)
    n_states, n_actions = R.shape
    actions = np.zeros(n_states, dtype=int)
    for _ in range(max_iter):
        V = policy_evaluation(P, R, np.eye(n_actions)[actions], gamma)
        Q = q_values(P, R, V, gamma)
        best = Q.argmax(axis=1)
        # Switch only on a real improvement, so that ties cannot make it cycle.
        improve = Q[np.arange(n_states), best] > Q[np.arange(n_states), actions] + 1e-12 * (1 + np.abs(V))
        if not improve.any():
            return V
        actions = np.where(improve, best, actions)
    raise RuntimeError("policy iteration did not converge")
