"""Per-student parameters of Assignment 1 (``a1_math``): the numbers of its data questions.

Private: the grader calls :func:`make_variant` with a generator seeded from the assignment's seed and
the student id (``[parameters]`` in ``assignment.toml``), and :func:`answers` to notice a submission
holding another student's answers. What is drawn is data, not method:

* question 1b: the robot's episode (``rewards_q1``: a cost per move, then a reward at the goal) and
  its discount ``gamma_q1``;
* question 3b: the discount ``gamma_q3`` of the "99% of the infinite return" question;
* question 5 (and the robot case of question 6's hidden checks): the cleaning robot's transition
  probabilities, rewards, policy ``pi`` and discount;
* question 7: the worked example (elite pairs, numbers of states and actions, and its result).

Every parameter is shown to the student (in the notebook's data cells and text), so none of them is
an answer; :func:`make_variant` computes the example of question 7's result because the question
prints it. Each draw is checked by :func:`problems` and drawn again if a question would be
ill-posed for it: ``reference_solutions/a1_math/calibrate_parameters.py`` shows that 1,000 draws
are all solvable and that the solution gets full marks on every one of them.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from collections.abc import Mapping
from fractions import Fraction
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
MAX_DRAWS = 200
"""Draws tried before giving up (about 1 in 20 is rejected)."""
MIN_GAP = 0.01
"""Smallest distance between a right answer and a usual mistake's (so that a check can tell them apart)."""
MIN_ACTION_GAP = 0.1
"""Smallest advantage of the robot's optimal action over the other, in every state: the optimal policy is unique."""
MIN_ROUNDING_MARGIN = 0.01
"""log(0.01) / log(gamma_q3) stays this far from a whole number: rounding up or down is never a tie."""


def _reference() -> ModuleType:
    name = "rlgrade_course.a1_math.reference"
    if name in sys.modules:  # the grader loaded it already (the hidden checks use the same module)
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, HERE / "reference.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


REF = _reference()

DEFAULTS: dict[str, Any] = {
    "rewards_q1": [-1.0, -1.0, -1.0, 10.0],
    "gamma_q1": 0.9,
    "gamma_q3": 0.99,
    "p_stay_high": 0.7, "p_drain": 0.3, "p_stay_low": 0.6, "p_flat": 0.4,
    "r_clean": 2.0, "r_rescue": -5.0,
    "pi_high_clean": 0.9, "pi_high_recharge": 0.1, "pi_low_clean": 0.5, "pi_low_recharge": 0.5,
    "robot_gamma": 0.9,
    "q7_states": [0, 0, 1, 0], "q7_actions": [1, 1, 0, 0], "q7_n_states": 3, "q7_n_actions": 2,
    "q7_policy": [[1 / 3, 2 / 3], [1.0, 0.0], [0.5, 0.5]],
    "q7_policy_text": "[[1/3, 2/3], [1, 0], [1/2, 1/2]]",
    "q7_counts": [[1.0, 2.0], [1.0, 0.0], [0.0, 0.0]],
}
"""The numbers of the common template (the course's original ones); a student's own are drawn."""


def _two(x: float) -> float:
    return round(float(x), 2)


def _fraction_text(counts: np.ndarray) -> str:
    rows = []
    for row in counts:
        total = row.sum()
        cells = [Fraction(1, len(row))] * len(row) if total == 0 else [Fraction(int(c), int(total)) for c in row]
        rows.append("[" + ", ".join(str(c) if c.denominator != 1 else str(c.numerator) for c in cells) + "]")
    return "[" + ", ".join(rows) + "]"


def _q7_example(rng: np.random.Generator) -> dict[str, Any]:
    n_states, n_actions = int(rng.integers(3, 5)), int(rng.integers(2, 4))
    unvisited = int(rng.integers(0, n_states))
    visited = [s for s in range(n_states) if s != unvisited]
    n_pairs = int(rng.integers(4, 8))
    states = [int(s) for s in rng.choice(visited, size=n_pairs)]
    actions = [int(a) for a in rng.integers(0, n_actions, size=n_pairs)]
    counts = np.zeros((n_states, n_actions))
    np.add.at(counts, (states, actions), 1.0)
    return {"q7_states": states, "q7_actions": actions, "q7_n_states": n_states, "q7_n_actions": n_actions,
            "q7_policy": REF.tabular_cem_update(states, actions, n_states, n_actions).tolist(),
            "q7_policy_text": _fraction_text(counts), "q7_counts": counts.tolist()}


def _draw(rng: np.random.Generator) -> dict[str, Any]:
    moves, cost, goal = int(rng.integers(2, 7)), float(rng.choice([1.0, 2.0])), float(rng.integers(5, 21))
    p_drain, p_flat = _two(rng.uniform(0.1, 0.5)), _two(rng.uniform(0.2, 0.6))
    pi_high, pi_low = _two(rng.uniform(0.6, 0.95)), _two(rng.uniform(0.2, 0.8))
    return {
        "rewards_q1": [-cost] * moves + [goal],
        "gamma_q1": round(float(rng.uniform(0.8, 0.97)), 3),  # 3 places: G_0 is then (almost) everyone's own
        "gamma_q3": round(float(rng.uniform(0.9, 0.995)), 3),
        "p_stay_high": _two(1 - p_drain), "p_drain": p_drain, "p_stay_low": _two(1 - p_flat), "p_flat": p_flat,
        "r_clean": float(rng.choice([1.0, 2.0, 3.0])), "r_rescue": -float(rng.integers(3, 11)),
        "pi_high_clean": pi_high, "pi_high_recharge": _two(1 - pi_high),
        "pi_low_clean": pi_low, "pi_low_recharge": _two(1 - pi_low),
        "robot_gamma": _two(rng.uniform(0.8, 0.95)),
        **_q7_example(rng),
    }


def problems(p: Mapping[str, Any]) -> list[str]:
    """Why these parameters would make a question ill-posed (empty: every question is well-defined)."""
    found = []
    rewards, gamma = np.asarray(p["rewards_q1"], dtype=float), float(p["gamma_q1"])
    g0 = REF.discounted_return(rewards, gamma)
    t = np.arange(rewards.size)
    usual = {"gamma^(t+1)": float(np.sum(gamma ** (t + 1) * rewards)), "no discount": float(np.sum(rewards)),
             "counted from the end": float(np.sum(gamma ** (rewards.size - 1 - t) * rewards))}
    found += [f"q1: G_0 = {g0:.4g} is within {MIN_GAP} of the mistake {k!r}" for k, v in usual.items()
              if abs(v - g0) < MIN_GAP]
    ratio = math.log(1 - REF.Q3_FRACTION) / math.log(float(p["gamma_q3"]))
    if abs(ratio - round(ratio)) < MIN_ROUNDING_MARGIN:
        found.append(f"q3: log(0.01) / log(gamma_q3) = {ratio:.4f} is nearly whole: rounding up or down ties")
    P, R, pi, robot_gamma = REF.robot_mdp(p)
    if not (np.allclose(P.sum(axis=2), 1.0) and np.allclose(pi.sum(axis=1), 1.0)):
        found.append("q5: a row of P or of pi does not sum to 1")
    if not 0 < robot_gamma < 1:
        found.append(f"q5: the robot's gamma {robot_gamma} is not in (0, 1)")
    V = REF.policy_evaluation(P, R, pi, robot_gamma)
    transposed = np.linalg.solve(np.eye(3) - robot_gamma * np.einsum("sa,sat->st", pi, P).T, np.sum(pi * R, axis=1))
    if np.max(np.abs(transposed - V)) < MIN_GAP or np.max(np.abs(R.max(axis=1) - V)) < MIN_GAP:
        found.append("q5: V_pi is too close to a usual mistake's value (P_pi transposed, or R.max)")
    q = REF.q_values(P, R, REF.optimal_values(P, R, robot_gamma), robot_gamma)
    gap = float(np.min(np.abs(q[:, 0] - q[:, 1])))
    if gap < MIN_ACTION_GAP:
        found.append(f"q6: the robot's optimal policy is not clear-cut (smallest action gap {gap:.3g})")
    counts = np.asarray(p["q7_counts"])
    if counts.sum(axis=1).max() < 2 or not (counts.sum(axis=1) == 0).any():
        found.append("q7: the example needs a state visited twice and an unvisited state")
    return found


def make_variant(rng: np.random.Generator) -> dict[str, Any]:
    """One student's parameters: the first draw from ``rng`` for which :func:`problems` finds nothing."""
    for _ in range(MAX_DRAWS):
        p = _draw(rng)
        if not problems(p):
            return p
    raise RuntimeError(f"no well-posed parameters in {MAX_DRAWS} draws: the ranges in make_variant are too narrow")


def answers(p: Mapping[str, Any]) -> dict[str, Any]:
    """What the notebook's stored answers should be for these parameters (to notice copied ones)."""
    P, R, pi, gamma = REF.robot_mdp(p)
    return {
        "G0_value": REF.discounted_return(p["rewards_q1"], p["gamma_q1"]),
        "steps_to_99_percent": REF.steps_to_fraction(p["gamma_q3"], REF.Q3_FRACTION),
        "V_pi": REF.policy_evaluation(P, R, pi, gamma).tolist(),
    }
