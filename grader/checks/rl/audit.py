"""Training integrity: the points of a training check certify that the student's code, as declared, learnt.

Student code can tell which of the grader's helpers is calling it (it may walk
``sys._getframe``), so nothing the student side reports about *the result* of
a training can be trusted on its own: a ``get_qvalue`` that answers a
precomputed optimal table, a loss that writes a hand-made controller into the
network. Two rules close that door, for every protocol:

1. **The artifact that is evaluated is the grader's.** The student side only
   commits to per-step values in its transcript (the new ``Q(s, a)`` after every
   ``update``; the probabilities behind every sampled action; the gradient of
   every loss); the grader builds the table, holds the weights and applies the
   optimiser step itself, and evaluates what *it* built. Reading the result
   back from the student side (``td_table``, the snapshot's probabilities) is
   gone.
2. **Committed values are audited against the declared rule** on exactly the
   inputs of their step, computed by trusted code in the grader's process: the
   update rule the protocol declares (Q-learning, SARSA, expected SARSA), the
   elite selection, refit and smoothing of CEM, the network's softmax, the
   instructor's reference loss. The audit needs nothing from the student side
   after the commitment, so it cannot be told apart from training: a student
   side that behaves differently when it detects the harness commits values
   the rule does not give, and the check scores 0 with :class:`TrainingRuleBroken`.

Where the rule is a formula the grader checks every step (it costs less than a
round trip); where it needs the reference (a loss's gradient), a seeded sample
of updates, drawn from the course's private secret so the student side cannot
know which.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from grader.core.outcomes import CheckFailed
from grader.course.training import UPDATE_RULES

__all__ = ["ExplorationAudit", "TabularRule", "TrainingRuleBroken"]

_RULE_TEXT = {
    "q_learning": "Q(s,a) + alpha (r + discount max_a' Q(s',a') - Q(s,a))",
    "sarsa": "Q(s,a) + alpha (r + discount Q(s',a') - Q(s,a)), a' the next action",
    "expected_sarsa": "Q(s,a) + alpha (r + discount E_pi Q(s',.) - Q(s,a)), pi epsilon-greedy",
}


class TrainingRuleBroken(CheckFailed):
    """The student side's training did not follow the declared rule: the check earns nothing."""

    def __init__(self, detail: str) -> None:
        super().__init__(
            "The training did not follow the declared rule, so this training check earns no points. " + detail +
            " The grader builds what it evaluates from the values your code reported at every step and checks "
            "them against the rule the assignment declares; your own functions must compute them the same way "
            "whoever calls them.")


def _close(got: float, want: float) -> bool:
    # Float64 updates agree to ~1e-15 whatever the order of operations; 1e-6 also admits float32 tables.
    return math.isfinite(got) and abs(got - want) <= 1e-6 + 1e-6 * abs(want)


class TabularRule:
    """The grader's Q-table, built from the values a tabular TD agent reported, each checked against its rule.

    Q-values start at one constant, what the agent reports for ``Q(0, 0)`` before training (0 for the
    course's agents; an optimistic agent's constant): a table of different starting values could hide a
    solution in it. After every
    ``update(s, a, r, s', ...)`` the student side reports ``Q(s, a)`` as its
    ``get_qvalue`` then answers; the grader computes what the declared rule gives
    from the table *it* holds (the values reported before) and the step's
    transition, and keeps the reported value only if they agree.
    """

    def __init__(self, rule: str, n_states: int, n_actions: int, *, alpha: float, discount: float,
                 terminated_keyword: bool, label: str, initial: float = 0.0) -> None:
        if rule not in UPDATE_RULES:
            raise ValueError(f"unknown update rule {rule!r}")
        if not math.isfinite(initial):
            raise TrainingRuleBroken(f"Before training, {label} reported Q(0, 0) = {initial!r}: Q-values must start "
                                     "at a finite number.")
        self.rule = rule
        self._rows: list[list[float]] = [[float(initial)] * n_actions for _ in range(n_states)]
        self.alpha, self.discount = float(alpha), float(discount)
        self.terminated_keyword = terminated_keyword
        self.label = label
        self.n_actions = n_actions
        self.updates = 0

    def _value(self, state: int, epsilon: float, next_action: int) -> float:
        row = self._rows[state]
        if self.rule == "q_learning":
            return max(row)
        if self.rule == "sarsa":
            return row[next_action] if 0 <= next_action < self.n_actions else math.nan
        return epsilon * sum(row) / self.n_actions + (1.0 - epsilon) * max(row)

    def apply(self, states: list[int], actions: list[int], rewards: list[float], next_states: list[int],
              terminated: list[bool], values: list[float], *, epsilon: float, next_actions: list[int] | None,
              where: str) -> None:
        """Check and keep one lockstep step's reported values, in the order ``update`` was called."""
        if len(values) != len(states):
            raise TrainingRuleBroken(f"{where}: the student side reported {len(values)} Q-values for "
                                     f"{len(states)} updates.")
        for k, (s, a, r, s2, term, got) in enumerate(zip(states, actions, rewards, next_states, terminated, values,
                                                         strict=True)):
            a2 = next_actions[k] if next_actions is not None else -1
            before = self._rows[s][a]
            target = r if (term and self.terminated_keyword) else r + self.discount * self._value(s2, epsilon, a2)
            want = before + self.alpha * (target - before)
            if not _close(got, want):
                raise TrainingRuleBroken(
                    f"{where}: after update(state={s}, action={a}, reward={r:g}, next_state={s2}"
                    + (f", next_action={a2}" if self.rule == "sarsa" else "") + f") of {self.label}, "
                    f"get_qvalue({s}, {a}) is {got!r}, but the declared {self.rule.replace('_', ' ')} rule "
                    f"{_RULE_TEXT[self.rule]} on the Q-values your agent held before this step (Q(s,a) = {before:.6g}) "
                    f"gives {want:.10g}.")
            self._rows[s][a] = got
            self.updates += 1

    def greedy(self, state: int) -> set[int]:
        """The actions of largest Q-value in ``state`` (ties included), in the grader's table."""
        row = self._rows[state]
        best = max(row)
        return {a for a, q in enumerate(row) if q == best}

    def result(self) -> np.ndarray:
        """The table the training built: what the grader evaluates."""
        return np.asarray(self._rows, dtype=np.float64)


class ExplorationAudit:
    """Counts actions off the greedy set of the grader's table against what epsilon-greedy allows.

    An epsilon-greedy choice leaves the greedy set with probability at most
    epsilon (random among all actions: ``epsilon (1 - k / n)``; random among the
    others: ``epsilon``). A behaviour policy that plays other actions far more
    often (an oracle's actions whenever the harness calls) fails this bound,
    which sits 5 standard deviations and 20 actions above the largest honest
    mean: an honest agent fails it with probability below one in a million.
    """

    def __init__(self, label: str) -> None:
        self.label = label
        self.off_greedy = 0
        self.expected = 0.0
        self.variance = 0.0
        self.choices = 0

    def record(self, off_greedy: bool, epsilon: float) -> None:
        self.choices += 1
        self.off_greedy += off_greedy
        self.expected += epsilon
        self.variance += epsilon * (1.0 - epsilon)

    def check(self, where: str) -> None:
        bound = self.expected + 5.0 * math.sqrt(self.variance) + 20.0
        if self.off_greedy > bound:
            raise TrainingRuleBroken(
                f"{where}: {self.label} took {self.off_greedy:,} of its {self.choices:,} actions outside the greedy "
                f"actions of the Q-values it reported, where epsilon-greedy exploration explains at most about "
                f"{self.expected:,.0f}; get_action must choose from the agent's own Q-values.")

    def details(self) -> dict[str, Any]:
        return {"choices": self.choices, "off_greedy": self.off_greedy, "epsilon_greedy_mean_at_most":
                round(self.expected, 1)}
