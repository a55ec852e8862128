"""Reference implementations for Assignment 2 (``a2_cem_qlearning``).

Private: this module lives in ``reference_solutions/`` and is imported only by the hidden checks (in the
grader process), by ``calibrate.py`` and by the tests. It never reaches students.

The names and signatures are the ones the notebook asks for (and the ones public RL courses use):

* Part 1, tabular CEM on Taxi: ``initialize_policy``, ``generate_session``, ``select_elites``,
  ``get_new_policy``, ``smooth_policy``.
* Part 2, approximate CEM on CartPole: ``MLPPolicy`` (``predict_probs``, ``partial_fit``) and
  ``cem_update`` (CEM over the weights of a policy).
* Part 3, tabular Q-learning: ``QLearningAgent`` and ``EVSarsaAgent``.

``calibrate.py`` and ``tests/assignments/test_a2_variants.py`` build a student namespace from this module's
globals and swap one definition to make a known-wrong variant, so every definition here reads only
module globals that a notebook also defines (``np``, ``torch``, ``random``, ``N_STATES``, ...).
"""

from __future__ import annotations

import random
from collections import defaultdict
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

N_STATES = 500
"""Taxi-v4 has 500 states ..."""
N_ACTIONS = 6
"""... and 6 actions."""

# ====================================================================== part 1: tabular CEM


def initialize_policy(n_states: int, n_actions: int) -> np.ndarray:
    """The uniform stochastic policy: an ``(n_states, n_actions)`` array, every row ``1 / n_actions``."""
    return np.full((n_states, n_actions), 1.0 / n_actions)


def generate_session(env: Any, policy: np.ndarray, t_max: int = 10**4) -> tuple[list[int], list[int], float]:
    """Play one episode, sampling ``a ~ policy[s]``; stop at termination, truncation or ``t_max`` steps.

    Returns ``(states, actions, total_reward)``: the states visited (before each action), the actions
    taken and the undiscounted sum of rewards.
    """
    states, actions = [], []
    total_reward = 0.0
    s, _ = env.reset()
    for _ in range(t_max):
        a = int(np.random.choice(len(policy[s]), p=policy[s]))
        new_s, r, terminated, truncated, _ = env.step(a)
        states.append(int(s))
        actions.append(a)
        total_reward += float(r)
        s = new_s
        if terminated or truncated:
            break
    return states, actions, total_reward


def select_elites(states_batch: Sequence[Sequence[int]], actions_batch: Sequence[Sequence[int]],
                  rewards_batch: Sequence[float], percentile: float) -> tuple[list[int], list[int]]:
    """States and actions of every session whose reward is ``>=`` the ``percentile``-th percentile.

    The sessions keep their order and are concatenated (one flat list of states, one of actions).
    The threshold is ``np.percentile(rewards_batch, percentile)`` (linear interpolation).
    """
    threshold = np.percentile(np.asarray(rewards_batch, dtype=float), percentile)
    elite_states: list[int] = []
    elite_actions: list[int] = []
    for states, actions, reward in zip(states_batch, actions_batch, rewards_batch, strict=True):
        if reward >= threshold:
            elite_states.extend(int(s) for s in states)
            elite_actions.extend(int(a) for a in actions)
    return elite_states, elite_actions


def get_new_policy(elite_states: Sequence[int], elite_actions: Sequence[int], n_states: int = N_STATES,
                   n_actions: int = N_ACTIONS) -> np.ndarray:
    """``pi(a | s)`` = the share of elite pairs in state ``s`` that took ``a``; unvisited states uniform."""
    counts = np.zeros((n_states, n_actions))
    np.add.at(counts, (np.asarray(elite_states, dtype=np.int64), np.asarray(elite_actions, dtype=np.int64)), 1.0)
    visits = counts.sum(axis=1, keepdims=True)
    return np.where(visits > 0, counts / np.maximum(visits, 1.0), 1.0 / n_actions)


def smooth_policy(policy: np.ndarray, new_policy: np.ndarray, learning_rate: float) -> np.ndarray:
    """``learning_rate * new_policy + (1 - learning_rate) * policy``: keeps some of the old policy."""
    return learning_rate * np.asarray(new_policy, dtype=float) + (1.0 - learning_rate) * np.asarray(policy, dtype=float)


# ====================================================================== part 2: approximate CEM


class MLPPolicy(nn.Module):
    """A softmax policy ``pi(a | s)`` given by an MLP, fitted to elite pairs by maximum likelihood."""

    def __init__(self, state_dim: int, n_actions: int, hidden_sizes: Sequence[int] = (20, 20),
                 learning_rate: float = 1e-2) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = state_dim
        for hidden in hidden_sizes:
            layers += [nn.Linear(width, hidden), nn.Tanh()]
            width = hidden
        layers.append(nn.Linear(width, n_actions))
        self.net = nn.Sequential(*layers)
        self.optimizer = torch.optim.Adam(self.parameters(), lr=learning_rate)

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """Logits, shape ``(batch, n_actions)``."""
        return self.net(states)

    def predict_probs(self, states: Any) -> np.ndarray:
        """Action probabilities for a batch of states: a numpy array ``(batch, n_actions)``."""
        with torch.no_grad():
            x = torch.as_tensor(np.asarray(states, dtype=np.float32))
            return torch.softmax(self(x), dim=-1).numpy()

    def partial_fit(self, elite_states: Any, elite_actions: Any) -> float:
        """One optimizer step on the mean negative log-likelihood of the elite actions; returns that loss."""
        x = torch.as_tensor(np.asarray(elite_states, dtype=np.float32))
        y = torch.as_tensor(np.asarray(elite_actions, dtype=np.int64))
        loss = F.cross_entropy(self(x), y)
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return float(loss.item())


def cem_update(population: Any, returns: Any, elite_frac: float) -> tuple[np.ndarray, np.ndarray]:
    """Refit ``N(mu, sigma)`` to the best ``elite_frac`` of a population of weight vectors.

    ``population`` has shape ``(N, d)`` and ``returns`` shape ``(N,)``. The number of elites is
    ``max(1, round(elite_frac * N))``; ``mu`` is their mean and ``sigma`` their (population,
    ``ddof=0``) standard deviation, per dimension.
    """
    population = np.asarray(population, dtype=float)
    returns = np.asarray(returns, dtype=float)
    n_elite = max(1, round(elite_frac * len(returns)))
    elites = population[np.argsort(returns)[len(returns) - n_elite:]]
    return elites.mean(axis=0), elites.std(axis=0)


# ====================================================================== part 3: Q-learning


class QLearningAgent:
    """Tabular Q-learning with an epsilon-greedy behaviour policy."""

    def __init__(self, alpha: float, epsilon: float, discount: float,
                 get_legal_actions: Callable[[Any], Sequence[int]]) -> None:
        self.get_legal_actions = get_legal_actions
        self._qvalues: defaultdict[Any, defaultdict[Any, float]] = defaultdict(lambda: defaultdict(float))
        self.alpha = alpha
        self.epsilon = epsilon
        self.discount = discount

    def get_qvalue(self, state: Any, action: Any) -> float:
        """``Q(s, a)``; 0 for pairs never updated."""
        return self._qvalues[state][action]

    def set_qvalue(self, state: Any, action: Any, value: float) -> None:
        self._qvalues[state][action] = value

    def get_value(self, state: Any) -> float:
        """``V(s) = max_a Q(s, a)`` over the legal actions (0 when there are none)."""
        actions = list(self.get_legal_actions(state))
        if not actions:
            return 0.0
        return max(self.get_qvalue(state, a) for a in actions)

    def update(self, state: Any, action: Any, reward: float, next_state: Any) -> None:
        """``Q(s, a) <- (1 - alpha) Q(s, a) + alpha (r + discount * V(s'))``."""
        target = reward + self.discount * self.get_value(next_state)
        self.set_qvalue(state, action, (1 - self.alpha) * self.get_qvalue(state, action) + self.alpha * target)

    def get_best_action(self, state: Any) -> Any:
        """The legal action with the largest Q-value (the first one among ties); ``None`` without actions."""
        actions = list(self.get_legal_actions(state))
        if not actions:
            return None
        return max(actions, key=lambda a: self.get_qvalue(state, a))

    def get_action(self, state: Any) -> Any:
        """Epsilon-greedy: with probability epsilon a uniformly random legal action, else the best one."""
        actions = list(self.get_legal_actions(state))
        if not actions:
            return None
        if random.random() < self.epsilon:  # noqa: S311 - exploration, not cryptography
            return random.choice(actions)  # noqa: S311
        return self.get_best_action(state)


class EVSarsaAgent(QLearningAgent):
    """Expected-value SARSA: ``V(s)`` is the expectation of ``Q(s, .)`` under the epsilon-greedy policy."""

    def get_value(self, state: Any) -> float:
        actions = list(self.get_legal_actions(state))
        if not actions:
            return 0.0
        q = np.array([self.get_qvalue(state, a) for a in actions], dtype=float)
        probs = np.full(len(actions), self.epsilon / len(actions))
        probs[int(np.argmax(q))] += 1.0 - self.epsilon
        return float(probs @ q)
