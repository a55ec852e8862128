"""Training protocols as ``assignment.toml`` declares them: each protocol's fields, checked at load time.

A performance check with a ``[checks.training]`` table names a protocol and its numbers::

    [checks.training]
    protocol = "tabular_td"
    agent = "QLearningAgent"
    update_rule = "q_learning"
    agent_kwargs = { alpha = 0.1, epsilon = 0.5, discount = 0.99 }
    env = "FrozenLake-v1"
    n_episodes = 5000
    max_env_steps = 600000
    thresholds = [0.4, 0.6, 0.7]

The declarations here are the schema: every key is a field of the protocol's dataclass, so an unknown
key is refused when the assignment loads, with a "did you mean". The training itself is the grader's
(:mod:`grader.checks.rl`): each protocol there extends its declaration with how it trains.
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass, field
from typing import Any

from grader.core.errors import ConfigError

__all__ = ["DECLARATIONS", "MLP_ACTIVATIONS", "UPDATE_RULES", "declaration_from_table", "play_ahead_field"]

UPDATE_RULES = ("q_learning", "sarsa", "expected_sarsa")
"""The tabular TD update rules a ``tabular_td`` protocol may declare (``update_rule``)."""
MLP_ACTIVATIONS = ("tanh", "relu")
"""The hidden-layer activations of an ``mlp_cem`` protocol's declared network."""


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def play_ahead_field() -> Any:
    """A protocol's ``play_ahead`` field: ``True`` or ``False`` forces either way; ``None`` (the default) plays
    ahead where the student's code runs in another process. Not recorded in a result: it changes none."""
    return field(default=None, metadata={"recorded": False})


@dataclass(frozen=True)
class TabularTDDeclaration:
    """Training of a tabular TD agent class in the grader's environments (see the module docstring)."""

    agent: str
    """The notebook's agent class (``QLearningAgent``)."""
    env: str
    """gymnasium id of a discrete environment (``Taxi-v4``)."""
    n_episodes: int
    """Training episodes in all (over every stream)."""
    thresholds: tuple[float, ...]
    """Evaluation mean returns, each earning an equal share of the points."""
    max_env_steps: int
    """Environment steps the training may use; more is a timeout (a correct agent needs far fewer)."""
    agent_kwargs: dict[str, Any] = field(default_factory=dict)
    """Constructor keyword arguments (``alpha``, ``epsilon``, ``discount``)."""
    update_rule: str = ""
    """The rule every ``update`` must follow: ``q_learning``, ``sarsa`` or ``expected_sarsa`` (:data:`UPDATE_RULES`).
    The grader builds the evaluated table from the ``Q(s, a)`` the agent reports after each update and checks
    each against this rule, with ``alpha`` and ``discount`` from ``agent_kwargs`` (:mod:`grader.checks.rl.audit`)."""
    legal_actions_kwarg: str | None = None
    """The constructor argument that receives ``state -> list of actions`` (``get_legal_actions``), if any."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Passed to ``gymnasium.make`` (``is_slippery``, ``map_name``)."""
    epsilon: float = 0.1
    """Exploration at the start of training."""
    epsilon_decay: float = 1.0
    """Factor per finished episode."""
    epsilon_min: float = 0.0
    epsilon_attr: str = "epsilon"
    """The agent's attribute the grader sets before every choice."""
    table_method: str = "get_qvalue"
    """How the grader reads the learnt table for evaluation."""
    n_streams: int = 10
    """Episodes run side by side (one round trip per step serves them all)."""
    eval_episodes: int = 100
    eval_epsilon: float = 0.0
    """Exploration while evaluating (0: greedy); random actions are drawn by the grader."""
    attempts: int = 2
    play_ahead: bool | None = play_ahead_field()
    """The training played ahead by the student side, a chunk of ``PLAY_AHEAD_ENV_STEPS``
    (:mod:`grader.checks.rl.td`) per round trip, and replayed; in process the step-by-step loop is faster."""

    kind = "tabular_td"

    def required(self) -> tuple[str, ...]:
        return (self.agent,)

    def __post_init__(self) -> None:
        problem = self.problem()
        if problem:
            raise TypeError(problem)  # declaration_from_table says where

    def problem(self) -> str | None:
        """Why this declaration cannot be audited (``None`` when it can)."""
        if self.update_rule not in UPDATE_RULES:
            return (f"protocol 'tabular_td' needs update_rule = one of {', '.join(map(repr, UPDATE_RULES))} (the rule "
                    f"the grader audits every update against), got {self.update_rule!r}")
        missing = [k for k in ("alpha", "discount") if not _is_number(self.agent_kwargs.get(k))]
        if missing:
            return (f"protocol 'tabular_td' audits the {self.update_rule} rule with agent_kwargs alpha and discount; "
                    f"agent_kwargs has no number for {', '.join(missing)}")
        return None

    def label(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.agent_kwargs.items())
        return f"{self.agent}({args})"


@dataclass(frozen=True)
class TabularCEMDeclaration:
    """Tabular CEM on a discrete environment with the student's four functions (see the module docstring)."""

    env: str
    n_iterations: int
    thresholds: tuple[float, ...]
    n_sessions: int = 500
    """Sessions per iteration."""
    percentile: float = 30.0
    learning_rate: float = 0.5
    """Passed to ``smooth_policy``."""
    functions: dict[str, str] = field(default_factory=lambda: {
        "initialize_policy": "initialize_policy", "select_elites": "select_elites",
        "get_new_policy": "get_new_policy", "smooth_policy": "smooth_policy"})
    """The notebook's names of the four functions (the course's names by default)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_episodes: int = 100
    max_env_steps: int = 0
    """0: the protocol's own bound (every session at the step limit), which cannot be exceeded."""
    attempts: int = 2

    kind = "tabular_cem"

    def required(self) -> tuple[str, ...]:
        return tuple(self.functions[k] for k in ("select_elites", "get_new_policy", "smooth_policy"))


@dataclass(frozen=True)
class WeightsCEMDeclaration:
    """CEM over the weights of a linear two-action policy with the student's ``cem_update`` (module docstring)."""

    env: str
    thresholds: tuple[float, ...]
    max_iterations: int
    target: float
    """Training stops at the first iteration whose population averages at least this."""
    population: int = 100
    elite_frac: float = 0.2
    initial_std: float = 1.0
    function: str = "cem_update"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_episodes: int = 100
    max_env_steps: int = 0
    """0: the protocol's own bound (every episode at the step limit)."""
    attempts: int = 2

    kind = "weights_cem"

    def required(self) -> tuple[str, ...]:
        return (self.function,)


@dataclass(frozen=True)
class MlpCEMDeclaration:
    """Approximate CEM with the student's agent class: ``predict_probs`` and ``partial_fit`` (module docstring)."""

    agent: str
    env: str
    thresholds: tuple[float, ...]
    target: float
    """Training stops at the first iteration whose sessions average at least this; that network is graded."""
    max_iterations: int
    agent_kwargs: dict[str, Any] = field(default_factory=dict)
    """Constructor keywords, after the positional ``(state_dim, n_actions)``."""
    n_sessions: int = 100
    percentile: float = 70.0
    fit_steps: int = 10
    """``partial_fit`` calls (optimizer steps) per iteration, all on the same elite pairs."""
    predict: str = "predict_probs"
    fit: str = "partial_fit"
    activation: str = "tanh"
    """The declared network: ``Linear`` layers of ``agent_kwargs["hidden_sizes"]`` with this activation between
    them (``tanh``, ``relu``), then ``n_actions`` logits; ``partial_fit`` takes one Adam step
    (``agent_kwargs["learning_rate"]``) on the elites' mean cross-entropy. The grader holds a copy of the
    agent's weights, checks every step's probabilities and every fit against it, and evaluates it."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_episodes: int = 100
    max_env_steps: int = 0
    """0: the protocol's own bound (every session at the step limit): a run that never reaches the target
    may use it all, and that must not be a timeout."""
    attempts: int = 2
    play_ahead: bool | None = play_ahead_field()
    """Each iteration's sessions played ahead by the student side and replayed (one round trip per iteration
    instead of one per step; :mod:`grader.checks.rl.replay`)."""

    kind = "mlp_cem"

    def required(self) -> tuple[str, ...]:
        return (self.agent,)

    def __post_init__(self) -> None:
        problem = self.problem()
        if problem:
            raise TypeError(problem)  # declaration_from_table says where

    def problem(self) -> str | None:
        """Why the declared network cannot be rebuilt by the grader (``None`` when it can)."""
        if self.activation not in MLP_ACTIVATIONS:
            return f"protocol 'mlp_cem' activation must be one of {', '.join(map(repr, MLP_ACTIVATIONS))}"
        sizes = self.agent_kwargs.get("hidden_sizes")
        if not isinstance(sizes, (tuple, list)) or not all(isinstance(n, int) and n > 0 for n in sizes):
            return "protocol 'mlp_cem' needs agent_kwargs hidden_sizes, a list of layer widths (the declared network)"
        if not _is_number(self.agent_kwargs.get("learning_rate")):
            return "protocol 'mlp_cem' needs agent_kwargs learning_rate, a number (the declared Adam step)"
        return None


@dataclass(frozen=True)
class ReinforceDeclaration:
    """REINFORCE with the student's losses (see the module docstring)."""

    env: str
    thresholds: tuple[float, ...]
    loss: str = "compute_loss"
    """The student's loss: ``loss(model, states, actions, rewards, gamma=, entropy_coef=)``; with a baseline
    ``loss(model, value_model, states, actions, rewards, gamma=, entropy_coef=) -> (policy_loss, value_loss)``."""
    baseline: bool = False
    model: str = "model"
    """The notebook's policy network, re-initialised in place (the student's ``predict_probs`` uses it)."""
    model_factory: str = "make_policy_network"
    """The instructor cell's factory of the policy network: a notebook name, or ``harness:NAME`` for a function
    of the assignment's ``harness`` module (then a student who redefines the notebook's factory changes
    nothing: ``model`` must still be that network)."""
    value_factory: str = "make_value_network"
    """The factory of the value network (with a baseline), likewise."""
    harness: str | None = None
    """A public file of the assignment (``harness.py``) installed on the student's side before training; the
    grader imports it too, to build its own copies of ``harness:`` factories' networks."""
    audit_loss: str | None = None
    """The reference implementation's loss the gradients are audited against (``compute_loss``), called as
    the student's is: ``fn(net, states, actions, rewards, gamma=, entropy_coef=)`` returns the loss tensor
    (or ``(loss, gradients)``); with a baseline ``fn(policy, value, ...)`` returns ``(policy_loss,
    value_loss)`` (or ``{"policy_grads": ..., "value_grads": ...}``). ``None``: the gradients are not
    audited (docs/authoring.md, *What a training check certifies*)."""
    predict: str = "predict_probs"
    sample: str = "sample_actions"
    lr: float = 0.03
    value_lr: float = 0.01
    gamma: float = 0.99
    entropy_coef: float = 0.01
    sessions_per_update: int = 10
    target: float = 475.0
    window: int = 100
    max_episodes: int = 1500
    min_training_mean: float = 100.0
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_episodes: int = 100
    max_env_steps: int = 0
    """0: the protocol's own bound (every episode at the step limit)."""
    attempts: int = 2
    play_ahead: bool | None = play_ahead_field()
    """Each batch of sessions played ahead by the student side and replayed (one round trip per batch instead
    of one per step; :mod:`grader.checks.rl.replay`)."""

    kind = "reinforce"

    def required(self) -> tuple[str, ...]:
        names: tuple[str, ...] = (self.model, self.model_factory, self.predict, self.sample, self.loss)
        names = (*names, self.value_factory) if self.baseline else names
        return tuple(n for n in names if not n.startswith("harness:"))


DECLARATIONS: dict[str, type] = {
    d.kind: d for d in (TabularTDDeclaration, TabularCEMDeclaration, WeightsCEMDeclaration, MlpCEMDeclaration,
                        ReinforceDeclaration)}
"""Protocol names, as ``[checks.training] protocol = ...`` names them."""


def declaration_from_table(table: dict[str, Any], where: str) -> Any:
    """The protocol a ``[checks.training]`` table declares; every key checked against the dataclass."""
    table = dict(table)
    name = table.pop("protocol", None)
    if name not in DECLARATIONS:
        close = difflib.get_close_matches(str(name), list(DECLARATIONS), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"{where}: training protocol {name!r} is not known{hint} "
                          f"(one of: {', '.join(DECLARATIONS)})")
    cls = DECLARATIONS[name]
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
    for key, raw in table.items():
        value = raw
        if key == "thresholds" or (isinstance(raw, list) and "tuple" in str(fields[key].type)):
            if not isinstance(raw, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                    for v in raw):
                raise ConfigError(f"{where}: {key} must be a list of numbers, got {raw!r}")
            value = tuple(float(v) for v in raw)
        elif isinstance(raw, dict):
            # TOML has no tuples: a list inside keyword arguments (hidden_sizes = [20, 20]) becomes one.
            value = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
        values[key] = value
    if not values.get("thresholds"):
        raise ConfigError(f"{where}: thresholds must list at least one number")
    try:
        declaration = cls(**values)
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return declaration
