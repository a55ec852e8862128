"""Reinforcement-learning checks: training protocols, grader-owned evaluation, thresholds, budgets, curves.

The grader trains with the student's functions in its own loop, in environments
the student never touches, and evaluates the result in fresh seeded episodes.
A protocol is a frozen dataclass (its numbers) with one method that runs one
attempt; :func:`train` runs it in a check with the documented retry, and
``[checks.training]`` in ``assignment.toml`` declares one without Python
(:mod:`grader.checks.rl.declare`). The protocols:

* :class:`TabularTD`: Q-learning, SARSA, expected SARSA, any class with ``get_action`` / ``update``;
* :class:`TabularCEM`, :class:`WeightsCEM`, :class:`MlpCEM`: the cross-entropy method on a policy
  table, over linear-policy weights, and with an MLP fitted to the elites;
* :class:`Reinforce`: REINFORCE with or without a learned baseline, with the student's losses.

The building blocks are public too: :func:`evaluate_policy` (lockstep episodes,
one round trip per step for all of them), :func:`env_pool`, :class:`TabularModel`,
:func:`score_thresholds`, :func:`best_of_attempts`, :class:`StepBudget`,
:func:`learning_curve_png`, and :class:`StudentSide` for a custom protocol's
calls to the student's side. See ``docs/authoring.md`` (RL checks).

This ``__init__`` is the facade course authors import; code inside ``grader`` imports the defining modules.
A protocol's declaration (the fields ``assignment.toml`` may set) is :mod:`grader.course.training`; what the
student side runs when it plays a training ahead is :mod:`grader.inside.rl_side`.

May import: :mod:`grader.core`, :mod:`grader.envs`, :mod:`grader.course`, :mod:`grader.boundary` and the rest
of :mod:`grader.checks`.
"""

from grader.checks.rl.attempts import Attempt, best_of_attempts, score_thresholds
from grader.checks.rl.calls import StudentSide, student_error
from grader.checks.rl.cem import MlpCEM, TabularCEM, WeightsCEM, linear_actions
from grader.checks.rl.curves import add_curve, learning_curve_png
from grader.checks.rl.declare import PROTOCOLS, declared_check, protocol_from_table, train
from grader.checks.rl.evaluation import (
    EvalResult,
    PolicyQuery,
    env_pool,
    evaluate_policy,
    greedy_from_probs,
    greedy_from_table,
)
from grader.checks.rl.pg import Reinforce
from grader.checks.rl.td import TabularTD
from grader.core.step_budget import StepBudget
from grader.envs.fast import FastEnv, fast_env_pool
from grader.envs.lockstep import lockstep_sessions
from grader.envs.tabular import TabularModel

__all__ = [
    "PROTOCOLS", "Attempt", "EvalResult", "FastEnv", "MlpCEM", "PolicyQuery", "Reinforce", "StepBudget", "StudentSide",
    "TabularCEM", "TabularModel", "TabularTD", "WeightsCEM", "add_curve", "best_of_attempts", "declared_check",
    "env_pool", "evaluate_policy", "fast_env_pool", "greedy_from_probs", "greedy_from_table", "learning_curve_png",
    "linear_actions", "lockstep_sessions", "protocol_from_table", "score_thresholds", "student_error", "train",
]
