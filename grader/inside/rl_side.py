"""The student side of the grader's training protocols.

The protocols of :mod:`grader.checks.rl` send this file's text to the sandbox
with ``ctx.student.harness(...)`` and call its functions as ``harness:NAME``.
It holds no secrets (no expected value, no reference code): only the fixed
loop around the student's own functions, so that one round trip serves a
whole lockstep step (feed the last transitions to ``update`` and choose the
next actions, for every stream at once).

Every call of a student function goes through :func:`_student`: when it
raises, the helper returns a plain report naming the student's function
(``{"raised": {"function": "update", ...}}``) instead of raising, so the
grader can say "your ``update`` raised ..." and never name these helpers.
Values cross back as numpy arrays, not lists of numpy scalars.
"""

# This module is executed in the sandbox's harness namespace: keep it to the
# standard library, numpy, and (imported only where a protocol needs it) torch.

from __future__ import annotations

import inspect
import traceback
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from grader.envs.streams import EpisodeStreams

_RUN: dict[str, Any] = {}
"""The training run in progress (one per check; reinstalling this module starts afresh)."""


class _Raised(Exception):
    """A student function raised; carries the report for the grader."""

    def __init__(self, report: dict[str, Any]) -> None:
        super().__init__(report.get("function"))
        self.report = report


def _report(function: str, exc: BaseException) -> dict[str, Any]:
    try:
        from grader.inside.shell import format_student_traceback  # the sandbox's own formatter

        lines = format_student_traceback(exc)
    except Exception:
        lines = [s.rstrip("\n") for s in traceback.format_exception_only(type(exc), exc)]
    try:
        evalue = str(exc)[:4000]
    except Exception:
        evalue = "<unprintable>"
    return {"function": function, "ename": type(exc).__name__, "evalue": evalue, "traceback": lines}


def _student(function: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
    """Call a student function; an ``Exception`` becomes :class:`_Raised` naming ``function``."""
    try:
        return fn(*args, **kwargs)
    except Exception as exc:
        raise _Raised(_report(function, exc)) from None


def _answer(fn: Any, *args: Any) -> dict[str, Any]:
    """Run a helper: ``{"value": ...}``, or ``{"raised": report}`` when a student function raised."""
    try:
        return {"value": fn(*args)}
    except _Raised as exc:
        return {"raised": exc.report}


# --------------------------------------------------------------------- playing a training ahead of the grader


def _training_step(fn: Any) -> dict[str, Any]:
    """Run one step of a training in progress, as :func:`_answer` does.

    The grader may send the next steps before it has read this one's reply
    (pipelining). Once a student function has raised, or a step was
    interrupted by the grader's time limit, the steps already sent run no
    student code and report the same failure: the student's code runs exactly
    as far as it would if the grader had waited for every reply.
    """
    if "raised" in _RUN:
        return {"raised": _RUN["raised"]}
    try:
        reply = _answer(fn)
    except BaseException as exc:  # the grader's KeyboardInterrupt (its time limit): nothing more runs
        _RUN["raised"] = _report("training", exc)
        raise
    if "raised" in reply:
        _RUN["raised"] = reply["raised"]
    return reply


def _as_sent(value: Any) -> Any:
    """``value`` as the other side of the wire would receive it (the arrays, types and copies a request makes)."""
    from grader.core import wire
    return wire.decode_frame_bytes(wire.encode_frame({"v": value}))["v"]


class _Invalid(Exception):
    """An answer the grader's replay rejects: the episodes stop at that step (the grader says why)."""


def play_start(env_id: str, env_kwargs: dict[str, Any], n_sessions: int, actions_seed: int | None) -> dict[str, Any]:
    """Make this side's copy of a protocol's lockstep environments, to play its training ahead of the grader.

    The environments, and with ``actions_seed`` a copy of the generator the grader samples actions
    with. ``{"unavailable": reason}`` when the environments cannot be made here (nothing has run: the
    grader plays step by step instead).
    """
    try:
        from grader.envs.fast import new_env_pool
        envs = new_env_pool(env_id, n_sessions, env_kwargs)
    except Exception as exc:  # e.g. an environment registered only in the grader's process
        return {"value": {"unavailable": f"{type(exc).__name__}: {exc}"}}
    _RUN.update(play_envs=envs, play_rng=None if actions_seed is None else np.random.default_rng(actions_seed))
    return {"value": None}


def _play_sessions(seeds: Any, ask: Any, accept: Any) -> dict[str, Any]:
    """Play one episode per seed in lockstep, as the grader's loop would (see :mod:`grader.checks.rl.replay`).

    ``ask(states)`` is the student's answer for a step's batch of states, ``accept(answer, states)`` the
    actions the grader would take from it (its validation: a ``CheckFailed`` ends the transcript there).
    The transcript: every step's states, stacked (``observations``), their counts (``steps``) and the
    answers as the wire delivers them (``answers``); when the student's code raises, it ends before that
    step and carries the report as ``raised``, and when an answer is not plain data, the reason as
    ``unsendable``.
    """
    from grader.core.outcomes import CheckFailed
    from grader.envs.lockstep import lockstep_sessions
    envs = _RUN["play_envs"]
    observations: list[np.ndarray] = []
    answers: list[Any] = []
    transcript: dict[str, Any] = {}

    def act(batch: np.ndarray) -> np.ndarray:
        raw = ask(np.asarray(_as_sent(batch), dtype=np.float32))
        try:
            answer = _as_sent(raw)
        except ValueError as exc:  # the wire's WireError: the round trip's reply could not be sent either
            from grader.core import wire
            transcript["unsendable"] = f"{wire.NOT_PLAIN_DATA}: {exc}"
            raise _Invalid from None
        observations.append(batch.copy())
        answers.append(answer)  # a copy: the student's code may reuse the array it returned
        try:
            return accept(answer, batch)
        except CheckFailed:
            raise _Invalid from None

    try:
        lockstep_sessions(None, envs[:len(seeds)], [int(s) for s in seeds], act, _Unlimited())
    except _Raised as exc:
        transcript["raised"] = exc.report
    except _Invalid:
        pass
    width = envs[0].observation_space.shape[0]
    transcript.update(observations=np.concatenate(observations) if observations else np.zeros((0, width), np.float32),
                      steps=[len(o) for o in observations], answers=answers)
    return {"value": transcript}


class _Unlimited:
    """The step budget of this side's episodes: the grader's replay counts the steps against the real one."""

    def spend(self, n: int = 1) -> None:
        pass


# --------------------------------------------------------------------- tabular TD agents


def _td_agent(cls: Any, label: str, kwargs: dict[str, Any], legal_kwarg: str | None, n_actions: int) -> Any:
    kwargs = dict(kwargs)
    if legal_kwarg:
        legal = list(range(n_actions))

        def legal_actions(state: Any) -> list[int]:
            return legal

        kwargs[legal_kwarg] = legal_actions
    return _student(label, cls, **kwargs)


def td_start(cls: Any, label: str, kwargs: dict[str, Any], legal_kwarg: str | None, n_actions: int,
             epsilon_attr: str, table_method: str) -> dict[str, Any]:
    """Make the student's agent; say how its ``update`` wants its arguments.

    After every ``update(s, a, ...)`` the loop reads the new ``Q(s, a)`` with ``table_method``: the value the
    grader's table takes (and audits) for that step.
    """

    def start() -> dict[str, Any]:
        agent = _td_agent(cls, label, kwargs, legal_kwarg, n_actions)
        try:
            params = list(inspect.signature(agent.update).parameters)
        except (TypeError, ValueError, AttributeError):
            params = []
        done_kw = next((p for p in params if p in ("terminated", "done", "is_terminal", "terminal")), None)
        sarsa = "next_action" in params
        _RUN.clear()
        read_q = getattr(agent, table_method)
        _RUN.update(agent=agent, done_kw=done_kw, sarsa=sarsa, epsilon_attr=epsilon_attr, read_q=read_q,
                    table_method=table_method)
        # The value every entry starts at (0, or an optimistic constant): the grader's table starts there too.
        initial = _qvalue(_student(table_method, read_q, 0, 0))
        return {"update_parameters": params, "terminated_keyword": done_kw, "sarsa": sarsa, "initial": initial}

    return _answer(start)


def _action(value: Any, function: str = "get_action") -> int:
    """An action the student's function returned, as an int (else a report naming the function)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        if not (isinstance(value, (float, np.floating)) and float(value).is_integer()):
            raise _Raised({"function": function, "ename": "TypeError", "traceback": [],
                           "evalue": f"it should return an action (an int), got {value!r:.80}"})
    return int(value)


def _act(agent: Any, states: Any) -> np.ndarray:
    return np.asarray([_action(_student("get_action", agent.get_action, int(s))) for s in states], dtype=np.int64)


def td_actions(states: Any, epsilon: float) -> dict[str, Any]:
    """The agent's (exploring) actions for the first states of every stream."""

    def act() -> np.ndarray:
        agent = _RUN["agent"]
        setattr(agent, _RUN["epsilon_attr"], epsilon)
        return _act(agent, states)

    return _training_step(act)


def td_step(states: Any, actions: Any, rewards: Any, next_states: Any, terminated: Any, next_obs: Any,
            from_transition: Any, epsilon: float) -> dict[str, Any]:
    """One lockstep step: feed every stream's transition to ``update`` (in order), then choose the next actions.

    ``next_obs[j]`` is a state some stream acts in next; ``from_transition[j]`` is the index of the transition
    whose next state it is, or -1 for the first state of a new episode. For SARSA-style agents
    (``update(..., next_action)``) the action chosen in a transition's next state is both the one ``update``
    sees and the one the stream takes next. The value: ``actions`` (the next ones), ``values`` (``Q(s, a)``
    after each update) and ``next_actions`` (what each update was given as ``next_action``, -1 without).
    """

    def step() -> dict[str, np.ndarray]:
        chosen, values, next_actions = _feed_and_choose(states, actions, rewards, next_states, terminated, next_obs,
                                                        from_transition, epsilon)
        return {"actions": chosen, "values": np.asarray(values, dtype=np.float64),
                "next_actions": np.asarray(next_actions, dtype=np.int64)}

    return _training_step(step)


def _qvalue(value: Any) -> float:
    """A Q-value the agent reported, as a float (else a report naming the function)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        raise _Raised({"function": _RUN["table_method"], "ename": "TypeError", "traceback": [],
                       "evalue": f"it should return a number, got {value!r:.80}"}) from None


def _feed_and_choose(states: Any, actions: Any, rewards: Any, next_states: Any, terminated: Any, next_obs: Any,
                     from_transition: Any, epsilon: float) -> tuple[np.ndarray, list[float], list[int]]:
    """The student calls of one lockstep step (see :func:`td_step`); raises :class:`_Raised`."""
    agent, read_q = _RUN["agent"], _RUN["read_q"]
    done_kw, sarsa, attr, method = _RUN["done_kw"], _RUN["sarsa"], _RUN["epsilon_attr"], _RUN["table_method"]
    if sarsa:
        setattr(agent, attr, epsilon)
    chosen: dict[int, int] = {}
    values: list[float] = []
    next_actions: list[int] = []
    for i, (s, a, r, s2, term) in enumerate(zip(states, actions, rewards, next_states, terminated, strict=True)):
        kwargs: dict[str, Any] = {}
        if done_kw:
            kwargs[done_kw] = bool(term)
        if sarsa:
            chosen[i] = kwargs["next_action"] = _action(_student("get_action", agent.get_action, int(s2)))
        _student("update", agent.update, int(s), int(a), float(r), int(s2), **kwargs)
        values.append(_qvalue(_student(method, read_q, int(s), int(a))))
        next_actions.append(chosen.get(i, -1))
    setattr(agent, attr, epsilon)
    return (np.asarray([chosen[int(k)] if sarsa and int(k) >= 0 else
                        _action(_student("get_action", agent.get_action, int(o)))
                        for o, k in zip(next_obs, from_transition, strict=True)], dtype=np.int64),
            values, next_actions)


def td_play_start(n_episodes: int, seed: int, max_env_steps: int, epsilon: float, epsilon_decay: float,
                  epsilon_min: float) -> dict[str, Any]:
    """Start playing the whole training ahead of the grader, in the environments of :func:`play_start`.

    This side runs the grader's lockstep loop (``TabularTD._train_lockstep``) with its own copy of the
    environments, :func:`td_play` a chunk at a time; the grader replays every step in its own and compares.
    Chooses the first actions.
    """
    from grader.envs.streams import EpisodeStreams
    def start() -> None:
        streams = EpisodeStreams(_RUN["play_envs"], n_episodes, seed)
        space = streams.envs[0].action_space
        agent = _RUN["agent"]
        setattr(agent, _RUN["epsilon_attr"], epsilon)
        _RUN.update(streams=streams, actions_ok=(int(space.start), int(space.start) + int(space.n)),
                    env_steps_left=max_env_steps, schedule=(epsilon, epsilon_decay, epsilon_min),
                    chosen=_act(agent, streams.observations(streams.active())))

    return _training_step(start)


def td_play(n_steps: int) -> dict[str, Any]:
    """Play up to ``n_steps`` more lockstep steps of the training started by :func:`td_play_start`.

    The value is the transcript the grader replays: every action taken, in
    step and stream order (``actions``), and what this side's environments
    answered to the ``steps`` steps played (``next_states``, ``rewards``,
    ``ends``), and per update the agent's new ``Q(s, a)`` (``values``) and the
    ``next_action`` it was given (``next_actions``, -1 without); ``more`` when
    the training goes on. A step whose actions are
    outside the action space, or that would go past the budget of
    environment steps, is not played: its actions end the transcript (the
    grader's replay stops there with the reason). When a student function
    raises, the transcript ends with the step before it and carries the
    report as ``raised``.
    """
    actions: list[int] = []
    next_states: list[int] = []
    rewards: list[float] = []
    ends: list[int] = []
    values: list[float] = []
    next_actions: list[int] = []
    played = 0

    def play() -> bool:
        nonlocal played
        streams: EpisodeStreams = _RUN["streams"]  # as td_play_start left it
        low, high = _RUN["actions_ok"]
        epsilon, decay, floor = _RUN["schedule"]
        while played < n_steps:
            active = streams.active()
            if not active:
                return False
            chosen = [int(a) for a in _RUN["chosen"]]
            actions.extend(chosen)
            if any(not low <= a < high for a in chosen) or len(chosen) > _RUN["env_steps_left"]:
                return False
            _RUN["env_steps_left"] -= len(chosen)
            done = streams.play(active, chosen)
            played += 1
            next_states.extend(done.next_states)
            rewards.extend(done.rewards)
            ends.extend(done.ends)
            following = streams.active()
            _RUN["chosen"], step_values, step_next = _feed_and_choose(
                *done.arrays(), streams.observations(following),
                np.asarray([done.position.get(i, -1) for i in following]),
                max(floor, epsilon * decay ** len(streams.returns)))
            values.extend(step_values)
            next_actions.extend(step_next)
        return bool(streams.active())

    reply = _training_step(play)
    transcript: dict[str, Any] = {
        "actions": np.asarray(actions, dtype=np.int64), "steps": played,
        "next_states": np.asarray(next_states, dtype=np.int64), "rewards": np.asarray(rewards, dtype=np.float64),
        "ends": np.asarray(ends, dtype=np.int8), "values": np.asarray(values, dtype=np.float64),
        "next_actions": np.asarray(next_actions, dtype=np.int64), "more": reply.get("value") is True}
    if "raised" in reply:
        transcript["raised"] = reply["raised"]
    return {"value": transcript}


# --------------------------------------------------------------------- tabular CEM


def cem_iteration(select_elites: Any, get_new_policy: Any, smooth_policy: Any, names: list[str], policy: Any,
                  flat_states: Any, flat_actions: Any, lengths: Any, rewards: Any, percentile: float,
                  learning_rate: float) -> dict[str, Any]:
    """One CEM update with the student's three functions; sessions are lists, as generate_session's are."""

    def iteration() -> tuple[Any, ...]:
        ends = np.cumsum(lengths)[:-1]
        states_batch = [part.tolist() for part in np.split(np.asarray(flat_states), ends)]
        actions_batch = [part.tolist() for part in np.split(np.asarray(flat_actions), ends)]
        rewards_batch = [float(r) for r in rewards]
        elites = _student(names[0], select_elites, states_batch, actions_batch, rewards_batch, percentile)
        if not isinstance(elites, (tuple, list)) or len(elites) != 2:
            raise _Raised({"function": names[0], "ename": "TypeError", "traceback": [],
                           "evalue": "it should return a pair (elite_states, elite_actions), got "
                                     f"{type(elites).__name__}"})
        elite_states, elite_actions = elites
        new_policy = _student(names[1], get_new_policy, elite_states, elite_actions)
        smoothed = _student(names[2], smooth_policy, policy, new_policy, learning_rate)
        # The elite pairs too: the grader audits all three results against the declared rule.
        return (np.asarray(new_policy, dtype=float), np.asarray(smoothed, dtype=float), len(elite_states),
                len(elite_actions), np.asarray(elite_states), np.asarray(elite_actions))

    return _answer(iteration)


# --------------------------------------------------------------------- an agent with predict_probs / partial_fit


def _module_weights(agent: Any) -> list[np.ndarray]:
    import torch
    if not isinstance(agent, torch.nn.Module):
        raise _Raised({"function": type(agent).__name__, "ename": "TypeError", "traceback": [],
                       "evalue": "the agent should be a torch.nn.Module (the grader holds a copy of its weights)"})
    with torch.no_grad():
        return [p.detach().to(torch.float32).numpy().copy() for p in agent.parameters()]


def mlp_weights(agent: Any) -> dict[str, Any]:
    """The agent's weights, one float32 array per parameter in ``parameters()`` order (the grader's copy)."""
    return _answer(lambda: _module_weights(agent))


def fit_steps(agent: Any, method: str, states: Any, actions: Any, n_steps: int) -> dict[str, Any]:
    """``n_steps`` calls of the agent's ``method`` (``partial_fit``) on the same elite pairs: their losses and the
    weights after them (the grader checks them against its own optimiser's steps and keeps them)."""

    def fit() -> dict[str, Any]:
        fn = getattr(agent, method)
        losses = np.asarray([float(_student(method, fn, states, actions)) for _ in range(n_steps)], dtype=np.float64)
        return {"losses": losses, "weights": _module_weights(agent)}

    return _answer(fit)


def probs_of(agent: Any, method: str, states: Any) -> dict[str, Any]:
    """The agent's action probabilities for a batch of states (``predict_probs``)."""
    return _answer(lambda: _student(method, getattr(agent, method), np.asarray(states, dtype=np.float32)))


def cem_play(agent: Any, method: str, n_actions: int, seeds: Any) -> dict[str, Any]:
    """One approximate-CEM iteration's sessions: the agent's ``method`` (``predict_probs``) at every step, the
    actions sampled with this side's copy of the grader's generator."""
    from grader.envs.lockstep import checked_probabilities, sample_actions
    fn, rng = getattr(agent, method), _RUN["play_rng"]
    return _play_sessions(seeds, lambda states: _student(method, fn, states),
                          lambda probs, states: sample_actions(
                              checked_probabilities(probs, len(states), n_actions, method), rng))


# --------------------------------------------------------------------- policy gradients (torch)

_LAYERS = {"Linear", "ReLU", "Tanh", "Sigmoid", "ELU", "LeakyReLU", "GELU", "SiLU", "Softplus", "Identity"}
"""The layers a network described by :func:`_describe` may hold (rebuilt by :mod:`grader.checks.rl.networks`)."""


def _architecture(net: Any) -> list[Any]:
    return [(type(m).__name__, tuple(tuple(p.shape) for p in m.parameters(recurse=False)))
            for m in net.modules() if m is not net]


def _describe(net: Any) -> dict[str, Any]:
    """The network as plain data the grader can rebuild: an ``nn.Sequential`` of known layers, else why not."""
    import torch
    if type(net) is not torch.nn.Sequential:
        return {"unsupported": f"it is a {type(net).__name__}, not a torch.nn.Sequential"}
    layers: list[dict[str, Any]] = []
    for m in net:
        kind = type(m).__name__
        if kind not in _LAYERS or not type(m).__module__.startswith("torch.nn.modules."):  # torch's own class
            return {"unsupported": f"it holds a {kind} layer (the grader rebuilds {', '.join(sorted(_LAYERS))})"}
        layer: dict[str, Any] = {"type": kind}
        if kind == "Linear":
            layer.update(inputs=int(m.in_features), outputs=int(m.out_features),  # type: ignore[arg-type]
                         bias=m.bias is not None)
        elif kind == "LeakyReLU":
            layer["negative_slope"] = float(m.negative_slope)  # type: ignore[arg-type]
        layers.append(layer)
    return {"layers": layers}


def _load_weights(net: Any, weights: Any) -> None:
    """Copy the grader's weights into ``net``, parameter by parameter (the grader holds the network)."""
    import torch
    with torch.no_grad():
        for p, w in zip(net.parameters(), weights, strict=True):
            p.copy_(torch.as_tensor(np.asarray(w, dtype=np.float32)).reshape(p.shape))
            p.grad = None


def pg_start(model: Any, model_name: str, factory: Any, factory_name: str, value_factory: Any,
             value_factory_name: str, with_value: bool) -> dict[str, Any]:
    """Check that the notebook's policy network is its instructor factory's; make the value network (with one).

    The grader holds the weights and the optimisers (:mod:`grader.checks.rl.pg`): this side only loads the
    weights it is sent before each batch of sessions and each loss. Returns a problem message when the
    network is not the instructor's, and the networks' shapes and descriptions for the grader's copies.
    """
    import torch  # only the policy-gradient protocol needs it

    def start() -> dict[str, Any]:
        if not isinstance(model, torch.nn.Module):
            return {"problem": f"`{model_name}` should be the torch network made by the instructor's cell, got a "
                               f"{type(model).__name__}."}
        fresh = _student(factory_name, factory)
        if type(fresh) is not type(model) or _architecture(fresh) != _architecture(model):
            return {"problem": f"`{model_name}` is not the network of the instructor's cell ({factory_name}()); the "
                               "grader trains that network, so run the instructor's cell as given and do not "
                               "redefine the name."}
        model.train()
        _RUN.clear()
        _RUN.update(model=model)
        reply: dict[str, Any] = {"problem": None, "shapes": [list(p.shape) for p in model.parameters()],
                                 "network": _describe(fresh)}
        if with_value:
            value = _student(value_factory_name, value_factory)
            if not isinstance(value, torch.nn.Module):
                return {"problem": f"{value_factory_name}() should make a torch network, got a "
                                   f"{type(value).__name__}."}
            _RUN.update(value=value)
            reply.update(value_shapes=[list(p.shape) for p in value.parameters()], value_network=_describe(value))
        return reply

    return _answer(start)


def _pg_answer(predict_probs: Any, sample_actions: Any, names: list[str], states: np.ndarray) -> dict[str, Any]:
    probs = _student(names[0], predict_probs, states)
    actions = _student(names[1], sample_actions, probs)
    try:  # committed with the actions: the grader checks them against its own network's probabilities
        committed = np.asarray(probs, dtype=np.float64)
    except (TypeError, ValueError, RuntimeError):
        raise _Raised({"function": names[0], "ename": "TypeError", "traceback": [],
                       "evalue": f"it should return a numpy array of probabilities, got {type(probs).__name__}"}
                      ) from None
    return {"actions": np.asarray(actions), "probs": committed}


def pg_act(predict_probs: Any, sample_actions: Any, names: list[str], states: Any, weights: Any) -> dict[str, Any]:
    """One lockstep step: the student's probabilities and sampled actions for a batch of states.

    ``weights``: the grader's current weights, loaded first (``None``: unchanged since the last call).
    """

    def act() -> dict[str, Any]:
        if weights is not None:
            _load_weights(_RUN["model"], weights)
        return _pg_answer(predict_probs, sample_actions, names, np.asarray(states, dtype=np.float32))

    return _answer(act)


def pg_play(predict_probs: Any, sample_actions: Any, names: list[str], seeds: Any, weights: Any) -> dict[str, Any]:
    """One batch of sessions with the grader's ``weights``, :func:`pg_act` choosing every step's actions
    (see :func:`_play_sessions`)."""
    from grader.envs.make import validate_actions
    space = _RUN["play_envs"][0].action_space
    try:
        _load_weights(_RUN["model"], weights)
    except Exception as exc:  # the student's code may have changed the network since
        return {"value": {"raised": _report("training", exc), "observations": np.zeros((0, 1), np.float32),
                          "steps": [], "answers": []}}

    def accept(answer: Any, states: np.ndarray) -> np.ndarray:
        chosen = answer.get("actions") if isinstance(answer, dict) else None
        return validate_actions(chosen, space, len(states), who=f"{names[1]}({names[0]}(states))")

    return _play_sessions(seeds, lambda states: _pg_answer(predict_probs, sample_actions, names, states), accept)


def _scalar(loss: Any, what: str) -> Any:
    import torch
    if not isinstance(loss, torch.Tensor) or loss.numel() != 1 or not loss.requires_grad:
        kind = type(loss).__name__ if not isinstance(loss, torch.Tensor) else \
            f"a tensor of shape {tuple(loss.shape)}" + ("" if loss.requires_grad else " that does not require grad")
        raise _Raised({"function": what, "ename": "TypeError", "traceback": [],
                       "evalue": f"it should return a scalar torch tensor connected to the network, got {kind}"})
    return loss.reshape(())


def _session(session: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    states, actions, rewards = session
    return (np.asarray(states, dtype=np.float32), np.asarray(actions, dtype=np.int64),
            np.asarray(rewards, dtype=np.float32))


def _gradients(net: Any) -> list[np.ndarray]:
    return [np.zeros(tuple(p.shape), dtype=np.float32) if p.grad is None else
            p.grad.detach().to(dtype=p.dtype).numpy().astype(np.float32, copy=True) for p in net.parameters()]


def pg_train(loss_fn: Any, loss_name: str, sessions: list[Any], gamma: float, entropy_coef: float,
             weights: Any, value_weights: Any) -> dict[str, Any]:
    """The gradient of one update: the mean of the student's per-session losses, at the grader's weights.

    Nothing is stepped here: the grader checks the gradient and applies its own Adam step to the weights it
    holds. The value: ``loss`` (the mean), ``grads`` (one array per policy parameter) and, with a baseline,
    ``value_grads``.
    """
    import torch

    def train() -> dict[str, Any]:
        model, value = _RUN["model"], _RUN.get("value")
        _load_weights(model, weights)
        if value is None:
            losses = [_scalar(_student(loss_name, loss_fn, model, *_session(s), gamma=gamma,
                                       entropy_coef=entropy_coef), loss_name) for s in sessions]
            total = torch.stack(losses).mean()
        else:
            _load_weights(value, value_weights)
            policy_losses, value_losses = [], []
            for s in sessions:
                out = _student(loss_name, loss_fn, model, value, *_session(s), gamma=gamma, entropy_coef=entropy_coef)
                if not isinstance(out, (tuple, list)) or len(out) != 2:
                    raise _Raised({"function": loss_name, "ename": "TypeError", "traceback": [],
                                   "evalue": "it should return a pair (policy_loss, value_loss)"})
                policy_losses.append(_scalar(out[0], f"{loss_name} (policy_loss)"))
                value_losses.append(_scalar(out[1], f"{loss_name} (value_loss)"))
            total = torch.stack(policy_losses).mean() + torch.stack(value_losses).mean()
        _student(loss_name, total.backward)
        reply: dict[str, Any] = {"loss": float(total.detach()), "grads": _gradients(model)}
        if value is not None:
            reply["value_grads"] = _gradients(value)
        return reply

    return _answer(train)
