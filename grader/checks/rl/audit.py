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

__all__ = ["ExplorationAudit", "PolicyAudit", "TabularRule", "TrainingRuleBroken", "audit_tabular_cem",
           "audit_weights_cem"]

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
        rows, alpha, discount, rule = self._rows, self.alpha, self.discount, self.rule
        for k, (s, a, r, s2, term, got) in enumerate(zip(states, actions, rewards, next_states, terminated, values,
                                                         strict=True)):
            a2 = next_actions[k] if next_actions is not None else -1
            before = rows[s][a]
            if term and self.terminated_keyword:
                target = r
            elif rule == "q_learning":  # the common case inline: this loop runs once per training step
                target = r + discount * max(rows[s2])
            else:
                target = r + discount * self._value(s2, epsilon, a2)
            want = before + alpha * (target - before)
            if not abs(got - want) <= 1e-6 + 1e-6 * abs(want):  # also false for NaN
                raise TrainingRuleBroken(
                    f"{where}: after update(state={s}, action={a}, reward={r:g}, next_state={s2}"
                    + (f", next_action={a2}" if self.rule == "sarsa" else "") + "), "
                    f"get_qvalue({s}, {a}) is {got!r}, but the declared {self.rule.replace('_', ' ')} rule "
                    f"{_RULE_TEXT[self.rule]} on the Q-values your agent held before this step (Q(s,a) = {before:.6g}) "
                    f"gives {want:.10g}.")
            rows[s][a] = got
        self.updates += len(values)

    def off_greedy(self, states: list[int], actions: list[int]) -> int:
        """How many of these actions are not of largest Q-value in their state (ties count as greedy)."""
        rows = self._rows
        return sum(rows[s][a] != max(rows[s]) for s, a in zip(states, actions, strict=True))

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

    def count(self, choices: int, off_greedy: int, epsilon: float) -> None:
        """``choices`` actions chosen with ``epsilon``, ``off_greedy`` of them outside the greedy set."""
        self.choices += choices
        self.off_greedy += off_greedy
        self.expected += epsilon * choices
        self.variance += epsilon * (1.0 - epsilon) * choices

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


def _softmax_rows(logits: np.ndarray) -> np.ndarray:
    shifted = logits - logits.max(axis=1, keepdims=True)
    e = np.exp(shifted)
    return e / e.sum(axis=1, keepdims=True)


class PolicyAudit:
    """A policy-gradient training's commitments checked against the network the grader holds.

    * every step's probabilities (``predict_probs``) must be the softmax of the grader's network at the
      weights it sent, on that step's states (to 1e-4);
    * the sampled actions (``sample_actions``) must be draws from them: the log-likelihood of the actions
      taken is compared with its expectation under the probabilities, over the whole training (a z-score
      beyond 6 cannot come from sampling; always picking the likeliest action, or an oracle's, does);
    * the gradient of a seeded, private sample of updates must be the declared loss's (the instructor's
      reference, run here on the grader's own network and the same batch) within 10% of its size: a
      convention the question text leaves open (the standard deviation's ``ddof``) fits, a gradient made
      to steer the weights anywhere else does not.
    """

    def __init__(self, predict: str, sample: str) -> None:
        self.predict, self.sample = predict, sample
        self.steps = 0
        self._loglik = self._expected = self._variance = 0.0
        self.gradients_checked = 0

    def rollout(self, logits: np.ndarray, states: np.ndarray, probs: Any, actions: np.ndarray, where: str) -> None:
        """One batch's committed probabilities and actions, against ``logits`` of the grader's network."""
        want = _softmax_rows(np.asarray(logits, dtype=np.float64))
        try:
            got = np.asarray(probs, dtype=np.float64)
        except (TypeError, ValueError):
            raise TrainingRuleBroken(f"{where}: {self.predict}(states) did not give numbers.") from None
        if got.shape != want.shape:
            raise TrainingRuleBroken(f"{where}: {self.predict}(states) gave shape {got.shape} for {len(states)} "
                                     f"states; the network's probabilities have shape {want.shape}.")
        bad = np.flatnonzero(~np.all(np.abs(got - want) <= 1e-4, axis=1))
        if bad.size:
            k = int(bad[0])
            raise TrainingRuleBroken(
                f"{where}: {self.predict} gave {np.round(got[k], 6).tolist()} for the state "
                f"{np.round(states[k], 4).tolist()}, but the network with the weights the grader sent gives "
                f"{np.round(want[k], 6).tolist()} ({bad.size} of {len(states)} states differ): the probabilities "
                "must come from the network.")
        p = np.clip(want, 1e-12, 1.0)
        logp = np.log(p)
        taken = logp[np.arange(len(actions)), actions]
        mean = (p * logp).sum(axis=1)
        self._loglik += float(taken.sum())
        self._expected += float(mean.sum())
        self._variance += float(((p * logp * logp).sum(axis=1) - mean * mean).clip(0.0).sum())
        self.steps += len(actions)

    def check_sampling(self, where: str) -> None:
        """The z-score of the actions' log-likelihood over the training so far (see the class docstring)."""
        if self._variance <= 1e-9:
            return
        z = (self._loglik - self._expected) / math.sqrt(self._variance)
        if abs(z) > 6.0:
            how = "more" if z > 0 else "less"
            raise TrainingRuleBroken(
                f"{where}: the actions {self.sample} chose over {self.steps:,} steps are far {how} likely under "
                f"the probabilities {self.predict} gave than draws from them can be (z = {z:.1f}): "
                f"{self.sample} must sample each action from its row of probabilities.")

    def gradient(self, got: list[np.ndarray], want: list[np.ndarray], what: str, where: str) -> None:
        """One audited update: the committed gradient against the declared loss's."""
        diff = math.sqrt(sum(float(((np.asarray(g, np.float64) - w) ** 2).sum()) for g, w in zip(got, want,
                                                                                               strict=True)))
        size = math.sqrt(sum(float((np.asarray(w, np.float64) ** 2).sum()) for w in want))
        n = sum(int(np.size(w)) for w in want)
        self.gradients_checked += 1
        if diff > 0.1 * size and diff > 1e-5 * math.sqrt(n):
            raise TrainingRuleBroken(
                f"{where}: the gradient of {what} at the grader's weights on this batch of sessions differs from "
                f"the declared loss's by {diff / max(size, 1e-12):.0%} of its size.")

    def details(self) -> dict[str, Any]:
        z = (self._loglik - self._expected) / math.sqrt(self._variance) if self._variance > 1e-9 else 0.0
        return {"steps_checked": self.steps, "sampling_z": round(z, 2), "gradients_checked": self.gradients_checked}


def _pair_counts(states: np.ndarray, actions: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    counts = np.zeros(shape)
    np.add.at(counts, (states, actions), 1.0)
    return counts


def audit_tabular_cem(policy: np.ndarray, states: np.ndarray, actions: np.ndarray, lengths: np.ndarray,
                      returns: np.ndarray, percentile: float, learning_rate: float, elite_states: Any,
                      elite_actions: Any, new_policy: np.ndarray, smoothed: np.ndarray, names: list[str],
                      where: str) -> None:
    """One tabular CEM iteration's three results against the declared rule, on exactly its sessions.

    * ``select_elites``: the state-action pairs of the sessions whose return is at least the
      ``percentile``-th percentile of the returns (``>`` is accepted too: both readings of "the best");
    * ``get_new_policy``: the share of those pairs in each state that took each action, unvisited states
      uniform;
    * ``smooth_policy``: ``learning_rate * new + (1 - learning_rate) * policy``.
    """
    shape = policy.shape
    try:
        got_s = np.asarray(elite_states, dtype=np.int64).reshape(-1)
        got_a = np.asarray(elite_actions, dtype=np.int64).reshape(-1)
    except (TypeError, ValueError):
        raise TrainingRuleBroken(f"{where}: {names[0]} did not return states and actions as integers.") from None
    if got_s.shape != got_a.shape or (got_s.size and (got_s.min() < 0 or got_s.max() >= shape[0] or
                                                      got_a.min() < 0 or got_a.max() >= shape[1])):
        raise TrainingRuleBroken(f"{where}: {names[0]} returned elite states and actions that are not pairs of "
                                 "this environment's states and actions.")
    got = _pair_counts(got_s, got_a, shape)
    threshold = np.percentile(returns, percentile)
    session_of = np.repeat(np.arange(len(lengths)), lengths)
    readings = []
    for keep in (returns >= threshold, returns > threshold):
        mask = keep[session_of]
        readings.append(_pair_counts(states[mask], actions[mask], shape))
    if not any(np.array_equal(got, want) for want in readings):
        raise TrainingRuleBroken(
            f"{where}: {names[0]} returned {int(got.sum())} elite pairs, which are not the pairs of the sessions "
            f"whose return is at least the {percentile:g}th percentile of this batch ({threshold:g}: "
            f"{int(readings[0].sum())} pairs).")
    visits = got.sum(axis=1, keepdims=True)
    want_new = np.where(visits > 0, got / np.maximum(visits, 1.0), 1.0 / shape[1])
    if not np.allclose(new_policy, want_new, rtol=0.0, atol=1e-6):
        s = int(np.argwhere(~np.isclose(new_policy, want_new, rtol=0.0, atol=1e-6))[0][0])
        raise TrainingRuleBroken(
            f"{where}: {names[1]} gave the row {np.round(new_policy[s], 6).tolist()} for state {s}, but the elite "
            f"pairs it was given make it {np.round(want_new[s], 6).tolist()} (the share of each action among the "
            "state's elite pairs; uniform where no elite visited).")
    want_smooth = learning_rate * new_policy + (1.0 - learning_rate) * policy
    if not np.allclose(smoothed, want_smooth, rtol=0.0, atol=1e-6):
        s = int(np.argwhere(~np.isclose(smoothed, want_smooth, rtol=0.0, atol=1e-6))[0][0])
        raise TrainingRuleBroken(
            f"{where}: {names[2]} gave the row {np.round(smoothed[s], 6).tolist()} for state {s}, but "
            f"{learning_rate:g} * new + {1 - learning_rate:g} * old is {np.round(want_smooth[s], 6).tolist()}.")


def _elite_sets(returns: np.ndarray, elite_frac: float) -> list[np.ndarray]:
    """The index sets the usual readings of "the best ``elite_frac``" pick (ties broken the usual ways)."""
    n = len(returns)
    sets = []
    counts = {min(n, max(1, f(elite_frac * n))) for f in (math.floor, round, math.ceil)}
    for count in sorted(counts):
        sets.append(np.argsort(returns)[n - count:])
        sets.append(np.argsort(returns, kind="stable")[n - count:])
        sets.append(np.argsort(-returns, kind="stable")[:count])
        sets.append(np.argsort(-returns)[:count])
    sets.append(np.flatnonzero(returns >= np.percentile(returns, 100.0 * (1.0 - elite_frac))))
    return sets


def audit_weights_cem(population: np.ndarray, returns: np.ndarray, elite_frac: float, mu: np.ndarray,
                      sigma: np.ndarray, function: str, where: str) -> None:
    """``cem_update``'s ``mu`` and ``sigma`` against the mean and standard deviation of the population's elites.

    The elites are the best ``elite_frac`` of the population: ``floor``, ``round`` or ``ceil`` of
    ``elite_frac * N`` weight vectors (at least one), ties at the boundary broken any of the usual ways, or
    every vector at or above the ``1 - elite_frac`` percentile; ``sigma`` with ``ddof`` 0 or 1.
    """
    for elite in _elite_sets(returns, elite_frac):
        chosen = population[elite]
        if not np.allclose(mu, chosen.mean(axis=0), rtol=1e-6, atol=1e-9):
            continue
        for ddof in (0, 1):
            if len(chosen) > ddof and np.allclose(sigma, chosen.std(axis=0, ddof=ddof), rtol=1e-6, atol=1e-9):
                return
    raise TrainingRuleBroken(
        f"{where}: {function} returned mu = {np.round(mu, 4).tolist()} and sigma = {np.round(sigma, 4).tolist()}, "
        f"which are not the mean and standard deviation of the best {elite_frac:g} of the population it was "
        "given.")
