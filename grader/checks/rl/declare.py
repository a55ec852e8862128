"""Performance checks declared in ``assignment.toml``: a training protocol by name, and its numbers.

A check with a ``[checks.training]`` table needs no Python::

    [[checks]]
    name = "qlearning_frozenlake"
    question = "q2"
    points = 10
    kind = "performance"
    timeout_s = 120

    [checks.training]
    protocol = "tabular_td"
    agent = "QLearningAgent"
    update_rule = "q_learning"
    env = "FrozenLake-v1"
    env_kwargs = { is_slippery = true }
    agent_kwargs = { alpha = 0.1, epsilon = 0.5, discount = 0.99 }
    epsilon_decay = 0.999
    n_episodes = 5000
    max_env_steps = 600000
    thresholds = [0.4, 0.6, 0.7]

The keys are the fields of the protocol's dataclass (:data:`PROTOCOLS`), checked
when the assignment is loaded. :func:`train` is what such a check runs, and
what a check written in Python calls to use a protocol with a twist.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

from grader.checks.rl.attempts import best_of_attempts
from grader.checks.rl.calls import StudentSide
from grader.checks.rl.cem import MlpCEM, TabularCEM, WeightsCEM
from grader.checks.rl.pg import Reinforce
from grader.checks.rl.td import TabularTD
from grader.core.outcomes import MissingName, Partial
from grader.course.training import declaration_from_table

__all__ = ["PROTOCOLS", "declared_check", "implementation", "protocol_from_table", "train"]

PROTOCOLS: dict[str, type] = {"tabular_td": TabularTD, "tabular_cem": TabularCEM, "weights_cem": WeightsCEM,
                              "mlp_cem": MlpCEM, "reinforce": Reinforce}
"""Protocol names, as ``[checks.training] protocol = ...`` names them."""


def implementation(protocol: Any) -> Any:
    """The training of a declared protocol: its class from :data:`PROTOCOLS`, with the declaration's fields."""
    cls = PROTOCOLS[protocol.kind]
    if isinstance(protocol, cls):
        return protocol
    return cls(**{f.name: getattr(protocol, f.name) for f in dataclasses.fields(protocol)})


def protocol_from_table(table: dict[str, Any], where: str) -> Any:
    """The protocol a ``[checks.training]`` table declares (:func:`grader.course.training.declaration_from_table`),
    ready to train."""
    return implementation(declaration_from_table(table, where))


def train(ctx: Any, protocol: Any) -> Partial:
    """Run ``protocol`` in a check: the names it needs, its attempts (the documented retry), its details.

    The details say what ``rlgrade validate --seeds`` summarises: the protocol, every attempt (seed,
    fraction, training figures, evaluation with its returns and standard error) and, at the top level,
    the graded attempt's mean, its standard error and its margin over the top threshold in standard
    errors.
    """
    protocol = implementation(protocol)
    for name in protocol.required():
        if not ctx.student.has(name):
            raise MissingName(name)
    side = StudentSide(ctx, getattr(protocol, "harness", None))
    # What was graded; a field marked ``recorded: False`` says how the grader ran it, which changes no result.
    unrecorded = {f.name for f in dataclasses.fields(protocol) if not f.metadata.get("recorded", True)}
    ctx.details["protocol"] = {"name": protocol.kind, **{k: v for k, v in dataclasses.asdict(protocol).items()
                                                         if k not in unrecorded}}
    numbers = itertools.count(1)
    try:
        return best_of_attempts(ctx, lambda seed: protocol.attempt(ctx, side, seed, next(numbers)),
                                attempts=protocol.attempts)
    finally:
        _summary(ctx, protocol)


def _summary(ctx: Any, protocol: Any) -> None:
    attempts = ctx.details.get("attempts") or []
    graded = attempts[ctx.details.get("best_attempt", 0)] if attempts else {}
    evaluation = graded.get("evaluation") or {}
    if "mean_return" not in evaluation:
        return
    top = max(protocol.thresholds)
    mean, sem = float(evaluation["mean_return"]), float(evaluation.get("standard_error", 0.0))
    ctx.details.update(graded_mean=mean, graded_standard_error=sem, top_threshold=top,
                       margin_in_standard_errors=round((mean - top) / sem, 3) if sem > 0 else None)


def declared_check(protocol: Any) -> Any:
    """The check function of a performance check declared with ``[checks.training]``."""

    protocol = implementation(protocol)

    def check_training(ctx: Any) -> Partial:
        return train(ctx, protocol)

    check_training.__doc__ = f"The {protocol.kind} training protocol, as declared in assignment.toml."
    check_training.protocol = protocol  # type: ignore[attr-defined]
    return check_training
