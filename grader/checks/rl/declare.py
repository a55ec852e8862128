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
import difflib
import itertools
from typing import Any

from grader.core.outcomes import MissingName, Partial
from grader.checks.rl.attempts import best_of_attempts
from grader.checks.rl.calls import StudentSide
from grader.checks.rl.cem import MlpCEM, TabularCEM, WeightsCEM
from grader.checks.rl.pg import Reinforce
from grader.checks.rl.td import TabularTD
from grader.core.errors import ConfigError

__all__ = ["PROTOCOLS", "declared_check", "protocol_from_table", "train"]

PROTOCOLS: dict[str, type] = {"tabular_td": TabularTD, "tabular_cem": TabularCEM, "weights_cem": WeightsCEM,
                              "mlp_cem": MlpCEM, "reinforce": Reinforce}
"""Protocol names, as ``[checks.training] protocol = ...`` names them."""


def protocol_from_table(table: dict[str, Any], where: str) -> Any:
    """The protocol a ``[checks.training]`` table declares; every key checked against the dataclass."""
    table = dict(table)
    name = table.pop("protocol", None)
    if name not in PROTOCOLS:
        close = difflib.get_close_matches(str(name), list(PROTOCOLS), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"{where}: training protocol {name!r} is not known{hint} (one of: {', '.join(PROTOCOLS)})")
    cls = PROTOCOLS[name]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        hints = [f"{k!r}" + (f" (did you mean {c[0]!r}?)" if (c := difflib.get_close_matches(k, fields, n=1)) else "")
                 for k in unknown]
        raise ConfigError(f"{where}: unknown key(s) for protocol {name!r}: {', '.join(hints)}; known: "
                          f"{', '.join(fields)}")
    missing = [f.name for f in fields.values() if f.name not in table and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"{where}: protocol {name!r} needs {', '.join(missing)}")
    values: dict[str, Any] = {}
    for key, value in table.items():
        if key == "thresholds" or (isinstance(value, list) and "tuple" in str(fields[key].type)):
            if not isinstance(value, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                      for v in value):
                raise ConfigError(f"{where}: {key} must be a list of numbers, got {value!r}")
            value = tuple(float(v) for v in value)
        elif isinstance(value, dict):
            # TOML has no tuples: a list inside keyword arguments (hidden_sizes = [20, 20]) becomes one.
            value = {k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
        values[key] = value
    if not values.get("thresholds"):
        raise ConfigError(f"{where}: thresholds must list at least one number")
    try:
        return cls(**values)
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def train(ctx: Any, protocol: Any) -> Partial:
    """Run ``protocol`` in a check: the names it needs, its attempts (the documented retry), its details.

    The details say what ``rlgrade validate --seeds`` summarises: the protocol, every attempt (seed,
    fraction, training figures, evaluation with its returns and standard error) and, at the top level,
    the graded attempt's mean, its standard error and its margin over the top threshold in standard
    errors.
    """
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

    def check_training(ctx: Any) -> Partial:
        return train(ctx, protocol)

    check_training.__doc__ = f"The {protocol.kind} training protocol, as declared in assignment.toml."
    check_training.protocol = protocol  # type: ignore[attr-defined]
    return check_training
