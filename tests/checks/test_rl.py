"""The framework's training protocols (grader/checks/rl), on small environments, in-process.

The student is a namespace behind :class:`grader.boundary.local.LocalStudent` (every value still crosses the
wire format); the sandboxed runs are the course's (tests/assignments/test_a2_content.py,
tests/assignments/test_a3_content.py) and the scaffolds' (tests/authoring/test_scaffold.py).
"""

from __future__ import annotations

import base64
import dataclasses
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from grader.boundary.local import LocalStudent
from grader.checks.context import CheckContext
from grader.checks.rl import (
    StudentSide,
    TabularCEM,
    TabularTD,
    declared_check,
    protocol_from_table,
)
from grader.checks.rl import td as td_module
from grader.checks.rl.audit import ExplorationAudit, TabularRule
from grader.core.errors import ConfigError
from grader.core.results import CheckResult
from grader.course.config import CheckSpec, load_assignment
from grader.engine.check_run import run_check

Q_AGENT = '''
import random
from collections import defaultdict


class QLearningAgent:
    def __init__(self, alpha, epsilon, discount, get_legal_actions):
        self.q = defaultdict(lambda: defaultdict(lambda: 1.0))  # optimistic: every path gets tried
        self.alpha, self.epsilon, self.discount, self.legal = alpha, epsilon, discount, get_legal_actions
        self.calls = []

    def get_qvalue(self, s, a):
        return self.q[s][a]

    def get_value(self, s):
        return max(self.q[s][a] for a in self.legal(s))

    def update(self, s, a, r, s2, terminated):
        self.calls.append(terminated)
        target = r + (0.0 if terminated else self.discount * self.get_value(s2))
        self.q[s][a] = (1 - self.alpha) * self.q[s][a] + self.alpha * target

    def get_best_action(self, s):
        return max(self.legal(s), key=lambda a: self.q[s][a])

    def get_action(self, s):
        if random.random() < self.epsilon:
            return random.choice(self.legal(s))
        return self.get_best_action(s)
'''

SARSA_AGENT = Q_AGENT.replace("class QLearningAgent", "class SarsaAgent").replace(
    '''    def update(self, s, a, r, s2, terminated):
        self.calls.append(terminated)
        target = r + (0.0 if terminated else self.discount * self.get_value(s2))''',
    '''    def update(self, s, a, r, s2, next_action):
        self.calls.append(next_action)
        self.last_next = next_action
        target = r + self.discount * self.q[s2][next_action]''').replace(
    '''    def get_action(self, s):
        if random.random()''', '''    def get_action(self, s):
        self.asked = getattr(self, "asked", 0) + 1
        if random.random()''')

FROZEN = {"env": "FrozenLake-v1", "env_kwargs": {"is_slippery": False}}


def td(**changes: Any) -> TabularTD:
    base = TabularTD(agent="QLearningAgent", update_rule="q_learning", n_episodes=400, thresholds=(0.5, 0.9),
                     max_env_steps=50_000,
                     agent_kwargs={"alpha": 0.5, "epsilon": 1.0, "discount": 0.95},
                     legal_actions_kwarg="get_legal_actions", epsilon=1.0, epsilon_decay=0.99, eval_episodes=20,
                     **FROZEN)
    return dataclasses.replace(base, **changes)


def namespace(*sources: str) -> dict[str, Any]:
    ns: dict[str, Any] = {"__name__": "__notebook__"}
    for source in sources:
        exec(textwrap.dedent(source), ns)
    return ns


class InAnotherProcess(LocalStudent):
    """In process, but saying it is not: the protocols then choose what they do across a sandbox's boundary."""

    separate_process = True


def grade(protocol: Any, ns: dict[str, Any], seed: int = 7, budget: float = 120,
          student: type[LocalStudent] = LocalStudent) -> CheckResult:
    spec = CheckSpec("training", "q", 10.0, "visible", "training", kind="performance", training=protocol)
    ctx = CheckContext(spec=spec, student=student(ns), seed=seed, assignment="x",
                       deadline=time.monotonic() + budget)
    return run_check(spec, declared_check(protocol), ctx)


def comparable(result: CheckResult) -> tuple[Any, ...]:
    return result.status, result.score, result.output, result.details


# --------------------------------------------------------------------- declaring a protocol


def test_a_training_table_becomes_its_protocol() -> None:
    protocol = protocol_from_table({"protocol": "tabular_td", "agent": "A", "env": "Taxi-v4", "n_episodes": 10,
                                    "thresholds": [1, 2.5], "max_env_steps": 100, "update_rule": "q_learning",
                                    "agent_kwargs": {"sizes": [20, 20], "alpha": 0.5, "discount": 1}}, "here")
    assert isinstance(protocol, TabularTD) and protocol.thresholds == (1.0, 2.5)
    assert protocol.agent_kwargs == {"sizes": (20, 20), "alpha": 0.5, "discount": 1}  # TOML has no tuples


@pytest.mark.parametrize(("table", "message"), [
    ({"protocol": "tabular-td"}, "did you mean 'tabular_td'"),
    ({"protocol": "tabular_td", "agent": "A", "env": "E", "n_episodes": 1, "thresholds": [1], "max_env_steps": 1,
      "n_episode": 3}, "did you mean 'n_episodes'"),
    ({"protocol": "tabular_td", "agent": "A", "env": "E", "thresholds": [1]}, "needs n_episodes, max_env_steps"),
    ({"protocol": "tabular_td", "agent": "A", "env": "E", "n_episodes": 1, "thresholds": [1], "max_env_steps": 1,
      "agent_kwargs": {"alpha": 0.5, "discount": 0.9}}, "needs update_rule = one of 'q_learning'"),
    ({"protocol": "tabular_td", "agent": "A", "env": "E", "n_episodes": 1, "thresholds": [1], "max_env_steps": 1,
      "update_rule": "sarsa", "agent_kwargs": {"alpha": 0.5}}, "agent_kwargs has no number for discount"),
    ({"protocol": "weights_cem", "env": "E", "max_iterations": 1, "target": 1, "thresholds": []}, "at least one"),
    ({"protocol": "weights_cem", "env": "E", "max_iterations": 1, "target": 1, "thresholds": ["high"]},
     "list of numbers"),
])
def test_a_wrong_training_table_is_a_config_error(table: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        protocol_from_table(table, "assignment.toml: checks[3]")


def test_a_declared_check_needs_no_function(tmp_path: Path) -> None:
    public = tmp_path / "assignments" / "fl"
    public.mkdir(parents=True)
    (public / "checks.py").write_text("")
    toml = '''title = "FrozenLake"
seed = 1
[[questions]]
id = "q1"
title = "1. Q-learning"
[[checks]]
name = "frozen"
question = "q1"
points = 6
[checks.training]
protocol = "tabular_td"
agent = "QLearningAgent"
update_rule = "q_learning"
agent_kwargs = { alpha = 0.5, epsilon = 1.0, discount = 0.95 }
env = "FrozenLake-v1"
env_kwargs = { is_slippery = false }
n_episodes = 100
max_env_steps = 10000
thresholds = [0.5, 0.9]
'''
    (public / "assignment.toml").write_text(toml)
    spec = load_assignment(public, tmp_path / "reference_solutions" / "fl").check("frozen")
    assert spec.kind == "performance" and spec.training.env_kwargs == {"is_slippery": False}
    (public / "assignment.toml").write_text(toml.replace('points = 6', 'points = 6\nfunction = "check_frozen"'))
    with pytest.raises(ConfigError, match="remove function"):
        load_assignment(public, tmp_path / "reference_solutions" / "fl")
    (public / "assignment.toml").write_text(toml.replace('points = 6', 'points = 6\nkind = "unit"'))
    with pytest.raises(ConfigError, match='kind = "performance"'):
        load_assignment(public, tmp_path / "reference_solutions" / "fl")


# --------------------------------------------------------------------- tabular TD


def test_q_learning_is_trained_and_its_table_evaluated_by_the_grader() -> None:
    ns = namespace(Q_AGENT)
    first = grade(td(), ns)
    assert first.status == "passed" and first.score == 10.0, first.output
    assert comparable(first) == comparable(grade(td(), namespace(Q_AGENT)))  # a regrade is identical
    (attempt,) = first.details["attempts"]
    assert attempt["evaluation"]["episodes"] == 20 and attempt["training"]["episodes"] == 400
    assert first.details["graded_mean"] == 1.0 and first.details["top_threshold"] == 0.9
    assert first.details["protocol"]["name"] == "tabular_td"
    (curve,) = first.artifacts
    svg = base64.b64decode(curve.data_b64).decode()
    assert curve.mime == "image/svg+xml" and svg.startswith("<svg") and "<polyline" in svg
    assert svg.count('stroke-dasharray="6 4" stroke-width="1"') == 2  # one dashed line per threshold
    assert "meets 2 of 2 thresholds" in first.output


def test_terminated_is_passed_where_update_takes_it() -> None:
    ns = namespace(Q_AGENT)
    protocol = td(n_episodes=30, thresholds=(0.0,))
    spec = CheckSpec("training", "q", 10.0, "visible", "training", kind="performance", training=protocol)
    ctx = CheckContext(spec=spec, student=LocalStudent(ns), seed=3, assignment="x", deadline=time.monotonic() + 60)
    protocol.attempt(ctx, StudentSide(ctx), 3)
    # The agent the helpers trained, as they keep it on the student's side (in-process here).
    seen = ctx.student.harness_ns["rlgrade_rl"]._RUN["agent"].calls  # type: ignore[attr-defined]
    # Every episode ends in the goal or a hole (terminated=True), or at the step limit (truncated, not terminated).
    assert set(seen) == {True, False} and 0 < seen.count(True) <= 30


def test_sarsa_gets_the_next_action_it_will_take() -> None:
    ns = namespace(SARSA_AGENT)
    protocol = td(agent="SarsaAgent", update_rule="sarsa", n_episodes=20, thresholds=(0.0,), n_streams=3)
    spec = CheckSpec("training", "q", 10.0, "visible", "training", kind="performance", training=protocol)
    ctx = CheckContext(spec=spec, student=LocalStudent(ns), seed=5, assignment="x", deadline=time.monotonic() + 60)
    attempt = protocol.attempt(ctx, StudentSide(ctx), 5)
    agent = ctx.student.harness_ns["rlgrade_rl"]._RUN["agent"]  # type: ignore[attr-defined]
    assert agent.calls and all(isinstance(a, int) and 0 <= a < 4 for a in agent.calls)
    # One get_action per step for the next action (used by update and then taken), plus one per episode start.
    steps = attempt.details["training"]["env_steps"]
    assert agent.asked == steps + 20


def test_student_errors_name_the_function_and_the_episode_never_the_helpers() -> None:
    raising = Q_AGENT.replace("        self.calls.append(terminated)\n",
                              "        self.calls.append(terminated)\n        if len(self.calls) > 40:\n"
                              "            raise KeyError(s)\n")
    result = grade(td(attempts=1), namespace(raising))
    assert result.status == "failed" and result.score == 0
    assert "In the grader's training of QLearningAgent(alpha=0.5, epsilon=1.0, discount=0.95), episode" \
        in result.output
    assert "your `update` raised KeyError" in result.output and "harness" not in result.output
    assert "rlgrade_rl" not in result.output and "td_step" not in result.output
    wrong = Q_AGENT.replace("        return self.get_best_action(s)\n", "        return 'left'\n").replace(
        "return random.choice(self.legal(s))", "return 'left'")
    result = grade(td(attempts=1), namespace(wrong))
    assert "your `get_action` returned something the grader cannot use" in result.output
    assert "harness" not in result.output
    result = grade(td(attempts=1), namespace("x = 1"))
    assert result.status == "failed" and "`QLearningAgent` is not defined" in result.output
    unfinished = Q_AGENT.replace("        self.calls.append(terminated)\n", "        raise NotImplementedError\n")
    result = grade(td(attempts=1), namespace(unfinished))
    assert "your `update` is not implemented yet" in result.output


def test_a_first_attempt_that_runs_out_of_steps_is_recorded() -> None:
    result = grade(td(max_env_steps=200), namespace(Q_AGENT))
    assert result.status == "timeout" and result.score == 0
    (attempt,) = result.details["attempts"]
    assert attempt["fraction"] == 0.0 and "200 environment steps" in attempt["timeout"]
    assert attempt["training"]["episodes_finished"] < 400


def test_a_second_attempt_runs_only_when_the_first_falls_short() -> None:
    slow = grade(td(n_episodes=40, thresholds=(0.5, 0.9)), namespace(Q_AGENT), seed=11)
    fractions = [a["fraction"] for a in slow.details["attempts"]]
    assert len(fractions) == 2 or fractions == [1.0]
    if len(fractions) == 2:
        assert fractions[0] < 1.0 and "best of 2 attempts" in slow.output


# --------------------------------------------------------------------- tabular TD played ahead and replayed


def everything(result: CheckResult) -> tuple[Any, ...]:
    return (*comparable(result), [(a.name, a.mime, a.data_b64, a.caption) for a in result.artifacts])


@pytest.mark.parametrize(("source", "changes", "chunk"), [
    (Q_AGENT, {}, None),
    (Q_AGENT, {}, 7),  # many chunks of two or three steps: every chunk boundary, the next chunk played meanwhile
    (SARSA_AGENT, {"agent": "SarsaAgent", "update_rule": "sarsa", "n_streams": 3}, 5),
    (Q_AGENT, {"env": "Taxi-v4", "env_kwargs": {}, "n_episodes": 60, "thresholds": (-250.0, -100.0),
               "epsilon_decay": 0.95, "epsilon_min": 0.05}, 400),
    (Q_AGENT, {"env_kwargs": {"is_slippery": True}, "n_episodes": 150, "n_streams": 4}, 50),  # stochastic steps
])
def test_a_training_played_ahead_is_the_step_by_step_one(source: str, changes: dict[str, Any], chunk: int | None,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    if chunk is not None:
        monkeypatch.setattr(td_module, "PLAY_AHEAD_ENV_STEPS", chunk)
    ahead = grade(td(play_ahead=True, **changes), namespace(source))
    stepwise = grade(td(play_ahead=False, **changes), namespace(source))
    assert ahead.status in ("passed", "failed") and ahead.details["attempts"][0]["training"]["env_steps"] > 0
    assert everything(ahead) == everything(stepwise)
    assert "play_ahead" not in ahead.details["protocol"]  # how the grader ran it, not what was graded


@pytest.mark.parametrize("broken", [
    ("        self.calls.append(terminated)\n",
     "        self.calls.append(terminated)\n        if len(self.calls) > 40:\n            raise KeyError(s)\n"),
    ("        return self.get_best_action(s)\n",
     "        return 9 if len(self.calls) > 30 else self.get_best_action(s)\n"),
    ("        return self.get_best_action(s)\n", "        return 'left'\n"),
    ("        self.calls.append(terminated)\n", "        raise NotImplementedError\n"),
    ("    def get_action(self, s):\n", "    def get_action(self, s):\n        if len(self.calls) > 50:\n"
                                       "            import time; time.sleep(0.02)\n"),
], ids=["update-raises", "action-outside-the-space", "action-not-a-number", "not-implemented", "slow"])
def test_a_failing_training_played_ahead_fails_as_the_step_by_step_one(broken: tuple[str, str],
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(td_module, "PLAY_AHEAD_ENV_STEPS", 30)
    source = Q_AGENT.replace(*broken).replace("return random.choice(self.legal(s))",
                                              "return random.choice(self.legal(s)) if len(self.calls) < 30 else 9"
                                              if "return 9" in broken[1] else "return random.choice(self.legal(s))")
    assert source != Q_AGENT
    runs = [grade(td(attempts=1, play_ahead=ahead), namespace(source), budget=1.5 if "sleep" in source else 120)
            for ahead in (True, False)]
    if "sleep" in source:  # stopped by the check's time, wherever it was: the same kind of result
        assert [r.status for r in runs] == ["timeout", "timeout"], [r.output for r in runs]
        return
    assert runs[0].status == "failed" and comparable(runs[0]) == comparable(runs[1]), [r.output for r in runs]


def test_a_training_out_of_env_steps_played_ahead_stops_where_the_step_by_step_one_does() -> None:
    ahead, stepwise = (grade(td(max_env_steps=200, play_ahead=p), namespace(Q_AGENT)) for p in (True, False))
    assert ahead.status == "timeout" and comparable(ahead) == comparable(stepwise)
    assert ahead.details["attempts"][0]["training"]["episodes_finished"] < 400


def test_a_student_side_that_plays_other_transitions_is_caught_and_trained_again_step_by_step(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The student side's copy of the environments is the student's to change: the grader's replay finds out."""
    from grader.envs import fast as fastenv

    honest = grade(td(play_ahead=False), namespace(Q_AGENT))
    made = fastenv.new_env_pool

    def generous_pool(*args: Any, **kwargs: Any) -> list[Any]:
        envs = made(*args, **kwargs)
        for env in envs:
            step = env.step
            env.step = lambda a, step=step: (lambda s, r, t, tr, i: (s, r + 1.0, t, tr, i))(*step(a))
        return envs

    monkeypatch.setattr(fastenv, "new_env_pool", generous_pool)
    caught = grade(td(play_ahead=True), namespace(Q_AGENT))
    assert "disagreed with the grader's environments at episode 1; the training was run again from the start, " \
        "one round trip per step" in caught.output
    assert (caught.status, caught.score, caught.details) == (honest.status, honest.score, honest.details)
    # By default a training is played ahead only when the student's code is in another process.
    assert everything(grade(td(), namespace(Q_AGENT))) == everything(honest)
    assert everything(grade(td(), namespace(Q_AGENT), student=InAnotherProcess)) == everything(caught)

    def no_pool(*args: Any, **kwargs: Any) -> list[Any]:
        raise RuntimeError("the environment is registered in the grader's process only")

    monkeypatch.setattr(fastenv, "new_env_pool", no_pool)
    assert everything(grade(td(play_ahead=True), namespace(Q_AGENT))) == everything(honest)  # nothing to say


@pytest.mark.parametrize("transcript", [
    {"actions": 3, "next_states": 1, "rewards": 0.0, "ends": 0, "steps": 1},  # scalars, not arrays
    {"actions": [0], "next_states": 1, "rewards": [0.0], "ends": [0], "steps": 1},
    {"actions": [0, 1], "next_states": [[1]], "rewards": [0.0], "ends": [0], "steps": 1},
    {"actions": [0], "next_states": [1, 2], "rewards": [0.0], "ends": [0], "steps": 1},
    {"actions": [0], "steps": "many"},
    {"actions": [0] * 10, "next_states": [999] * 10, "rewards": [0.0] * 10, "ends": [0] * 10,
     "steps": 1},  # states the grader's environments never give
], ids=["scalars", "a-scalar", "nested", "lengths", "no-steps", "other-states"])
def test_a_forged_td_transcript_is_a_divergence_never_a_grader_error(transcript: dict[str, Any]) -> None:
    from grader.checks.rl.replay import Diverged
    from grader.core.step_budget import StepBudget
    from grader.envs.fast import new_env_pool
    from grader.envs.streams import EpisodeStreams

    protocol = td()
    spec = CheckSpec("training", "q", 10.0, "visible", "training", kind="performance", training=protocol)
    ctx = CheckContext(spec=spec, student=LocalStudent({}), seed=1, assignment="x", deadline=time.monotonic() + 60)
    streams = EpisodeStreams(new_env_pool(protocol.env, protocol.n_streams, protocol.env_kwargs), 20, 1)
    audit = td_module._Audit(TabularRule("q_learning", 16, 4, alpha=0.5, discount=0.95, terminated_keyword=True,
                                         label="QLearningAgent"), ExplorationAudit("get_action"), 1.0, False)
    if isinstance(transcript.get("next_states"), list):  # with what an honest side reports per update, too
        transcript = {**transcript, "values": [0.0] * len(transcript["next_states"]),
                      "next_actions": [-1] * len(transcript["next_states"])}
    with pytest.raises(Diverged):
        protocol._replay(transcript, streams, StepBudget(ctx, 1000), audit)


def test_a_value_in_process_that_cannot_cross_the_wire_is_the_students_failure() -> None:
    """LocalStudent answers a value the wire refuses as the sandbox's worker does, not with the wire's exception."""
    from grader.core.outcomes import UnanswerableCall

    student = LocalStudent(namespace("def nested():\n    x = 1\n    for _ in range(80):\n        x = [x]\n"
                                     "    return x\n"))
    with pytest.raises(UnanswerableCall, match="could not be sent as plain data: value nested too deeply"):
        student.call("nested")


# --------------------------------------------------------------------- tabular CEM on a stochastic environment

CEM_FUNCTIONS = '''
import numpy as np


def initialize_policy(n_states, n_actions):
    return np.full((n_states, n_actions), 1.0 / n_actions)


def select_elites(states_batch, actions_batch, rewards_batch, percentile):
    threshold = np.percentile(rewards_batch, percentile)
    keep = [i for i, r in enumerate(rewards_batch) if r >= threshold]
    return [s for i in keep for s in states_batch[i]], [a for i in keep for a in actions_batch[i]]


def get_new_policy(elite_states, elite_actions, n_states=16, n_actions=4):
    counts = np.zeros((n_states, n_actions))
    for s, a in zip(elite_states, elite_actions):
        counts[s, a] += 1
    visits = counts.sum(axis=1, keepdims=True)
    return np.where(visits > 0, counts / np.maximum(visits, 1), 1.0 / n_actions)


def smooth_policy(policy, new_policy, learning_rate):
    return learning_rate * np.asarray(new_policy) + (1 - learning_rate) * np.asarray(policy)
'''


def test_tabular_cem_samples_a_stochastic_environment_in_the_grader() -> None:
    protocol = TabularCEM(env="FrozenLake-v1", n_iterations=3, n_sessions=50, thresholds=(0.0,), eval_episodes=10,
                          env_kwargs={"is_slippery": True})
    result = grade(protocol, namespace(CEM_FUNCTIONS))
    assert result.status == "passed", result.output
    training = result.details["attempts"][0]["training"]
    assert len(training["batch_mean_return"]) == 3 and training["env_steps"] > 50
    assert comparable(result) == comparable(grade(protocol, namespace(CEM_FUNCTIONS)))
    broken = CEM_FUNCTIONS.replace("    return learning_rate * np.asarray(new_policy)",
                                   "    return np.zeros((16, 4))\n    return learning_rate * np.asarray(new_policy)")
    result = grade(protocol, namespace(broken))
    assert result.status == "failed" and "iteration 1" in result.output and "smooth_policy" in result.output
    assert np.isfinite(result.score)


# --------------------------------------------------------------------- validate --seeds


def test_the_seed_sweep_reports_pass_rate_spread_and_margin_in_standard_errors(tmp_path: Path) -> None:
    from conftest import make_notebook

    from grader.authoring.validate import seed_sweep

    public, private = tmp_path / "assignments" / "fl", tmp_path / "reference_solutions" / "fl"
    public.mkdir(parents=True)
    private.mkdir(parents=True)
    (public / "checks.py").write_text("")
    (public / "assignment.toml").write_text('''title = "FrozenLake"
seed = 1
[[questions]]
id = "q1"
title = "1. Q-learning"
[[checks]]
name = "frozen"
question = "q1"
points = 6
[checks.training]
protocol = "tabular_td"
agent = "QLearningAgent"
update_rule = "q_learning"
agent_kwargs = { alpha = 0.5, epsilon = 1.0, discount = 0.95 }
legal_actions_kwarg = "get_legal_actions"
env = "FrozenLake-v1"
env_kwargs = { is_slippery = false }
epsilon = 1.0
epsilon_decay = 0.99
n_episodes = 400
eval_episodes = 20
max_env_steps = 50000
thresholds = [0.5, 0.9]
''')
    make_notebook([Q_AGENT], private / "fl_solution.ipynb")
    assignment = load_assignment(public, private)
    (item,) = seed_sweep(assignment, 3)
    figures = item.figures
    assert item.ok and figures["full_marks"] == 3 and figures["seeds"] == 3
    assert figures["graded"] == (1.0, 1.0, 1.0) and figures["top_threshold"] == 0.9
    assert figures["lowest_margin"] == pytest.approx(0.1)
    assert figures["lowest_margin_in_se"] is None  # every episode succeeded: no spread, no standard error
    assert "3/3 full marks" in item.details and "top threshold 0.9" in item.details


# --------------------------------------------------------------------- the fast environments


@pytest.mark.parametrize(("env_id", "kwargs"), [("Taxi-v4", {}), ("CliffWalking-v1", {}), ("CartPole-v1", {}),
                                                ("FrozenLake-v1", {"is_slippery": True}),
                                                ("FrozenLake-v1", {"is_slippery": False})])
def test_fast_environments_give_the_episodes_of_the_real_ones(env_id: str, kwargs: dict[str, Any]) -> None:
    from grader.checks.rl import fast_env_pool
    from grader.envs.make import make_env

    fast = fast_env_pool(env_id, 2, kwargs)[1]
    real = make_env(env_id, 0, **kwargs)
    rng = np.random.default_rng(1)
    n_actions = int(real.action_space.n)
    for episode in range(4):
        seed = 1000 + episode
        (a, _), (b, _) = fast.reset(seed=seed), real.reset(seed=seed)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        for _ in range(600):
            action = int(rng.integers(n_actions))
            got, want = fast.step(action), real.step(action)
            np.testing.assert_array_equal(np.asarray(got[0]), np.asarray(want[0]))
            assert got[1:4] == (float(want[1]), bool(want[2]), bool(want[3]))
            if want[2] or want[3]:
                break
    with pytest.raises(ValueError, match="with a seed"):
        fast.reset(seed=None)  # type: ignore[arg-type]


@pytest.mark.parametrize(("env_id", "kwargs"), [("Taxi-v4", {}), ("CliffWalking-v1", {}),
                                                 ("FrozenLake-v1", {"is_slippery": False})])
def test_toy_text_resets_drawn_from_the_seed_are_gymnasiums(env_id: str, kwargs: dict[str, Any]) -> None:
    from grader.envs.fast import fast_env_pool
    from grader.envs.make import make_env

    fast = fast_env_pool(env_id, 1, kwargs)[0]
    assert fast._start_cdf is not None  # the path under test
    real = make_env(env_id, 0, **kwargs)
    for seed in [*range(300), *range(2**31 - 300, 2**31), 10**12, 2**63]:
        (a, info_a), (b, info_b) = fast.reset(seed=seed), real.reset(seed=seed)
        assert a == b and type(a) is int
        assert info_a.keys() == info_b.keys()
        for key in info_a:
            np.testing.assert_array_equal(info_a[key], info_b[key])


def test_cartpole_episodes_stepped_together_are_bit_for_bit_gymnasiums() -> None:
    """step_all's one numpy computation for a CartPole pool: every observation, state, reward and end as
    gymnasium's CartPoleEnv.step gives them one by one, over 160 long episodes (20,000+ steps)."""
    from grader.envs.fast import fast_env_pool, step_all
    from grader.envs.make import make_env

    n = 40
    pool = fast_env_pool("CartPole-v1", n)
    real = [make_env("CartPole-v1", 0) for _ in range(n)]
    rng = np.random.default_rng(7)
    steps = 0
    for round_ in range(4):
        seeds = [int(s) for s in rng.integers(0, 2**31 - 1, n)]
        for fast, env, seed in zip(pool, real, seeds, strict=True):
            (a, _), (b, _) = fast.reset(seed=seed), env.reset(seed=seed)
            np.testing.assert_array_equal(a, b)
        active = list(range(n))
        obs = [np.asarray(env.unwrapped.state) for env in real]
        noise = 0.02 * (round_ + 1)  # a balancing policy, more or less noisy: long episodes, some truncated at 500
        while active:
            actions = [int((obs[i][2] + 0.5 * obs[i][3] > 0) ^ (rng.random() < noise)) for i in active]
            together = step_all(pool, active, actions)
            still = []
            for i, a, got in zip(active, actions, together, strict=True):
                want = real[i].step(a)
                steps += 1
                assert got[0].tobytes() == want[0].tobytes()
                assert pool[i].env.unwrapped.state.tobytes() == real[i].unwrapped.state.tobytes()
                assert (got[1], got[2], got[3]) == (float(want[1]), bool(want[2]), bool(want[3]))
                obs[i] = real[i].unwrapped.state
                if not (got[2] or got[3]):
                    still.append(i)
            active = still
    assert steps > 20_000
    # An action CartPole does not have goes through the environment itself, which refuses it.
    pool[0].reset(seed=1)
    pool[1].reset(seed=2)
    with pytest.raises(AssertionError, match="invalid"):
        step_all(pool, [0, 1], [1, 2])


def test_a_cartpole_batch_is_bit_for_bit_gymnasiums_and_writes_its_state_back() -> None:
    """CartPoleBatch (lockstep loops' array stepping): every observation and end as gymnasium's CartPoleEnv.step
    gives them, over 160 long episodes; after sync() each environment holds gymnasium's state and step count."""
    from grader.envs.fast import CartPoleBatch, fast_env_pool
    from grader.envs.make import make_env

    n = 40
    pool = fast_env_pool("CartPole-v1", n)
    real = [make_env("CartPole-v1", 0) for _ in range(n)]
    rng = np.random.default_rng(11)
    steps = 0
    for round_ in range(4):
        seeds = [int(s) for s in rng.integers(0, 2**31 - 1, n)]
        for fast, env, seed in zip(pool, real, seeds, strict=True):
            fast.reset(seed=seed)
            env.reset(seed=seed)
        together = CartPoleBatch(pool)
        active = np.arange(n)
        noise = 0.02 * (round_ + 1)
        while active.size:
            state = [real[i].unwrapped.state for i in active]
            actions = np.array([int((s[2] + 0.5 * s[3] > 0) ^ (rng.random() < noise)) for s in state])
            obs, terminated, truncated = together.step(active, actions)
            for j, i in enumerate(active):
                want = real[i].step(int(actions[j]))
                steps += 1
                assert obs[j].tobytes() == want[0].tobytes()
                assert (bool(terminated[j]), bool(truncated[j])) == (bool(want[2]), bool(want[3]))
            active = active[~(terminated | truncated)]
        together.sync()
        for fast, env in zip(pool, real, strict=True):
            assert fast.env.unwrapped.state.tobytes() == env.unwrapped.state.tobytes()
            assert fast.env.unwrapped.steps_beyond_terminated == env.unwrapped.steps_beyond_terminated
            assert fast._t == env._elapsed_steps
    assert steps > 20_000
    with pytest.raises(ValueError, match="just reset"):
        CartPoleBatch(pool)  # every episode of the last round ended, some terminated
    for i, fast in enumerate(pool):
        fast.reset(seed=i)
    with pytest.raises(ValueError, match="0 or 1"):
        CartPoleBatch(pool).step(np.arange(2), np.array([1, 2]))
    assert not CartPoleBatch.fits(fast_env_pool("Taxi-v4", 3))


def test_lockstep_sessions_on_arrays_give_the_sessions_of_the_loop_over_episodes(monkeypatch: pytest.MonkeyPatch
                                                                                ) -> None:
    """MlpCEM's sessions: with CartPoleBatch and with step_all's loop, the same states, actions and returns."""
    from grader.checks.rl import cem
    from grader.core.step_budget import StepBudget
    from grader.envs.fast import CartPoleBatch, fast_env_pool

    class Ctx:
        deadline = float("inf")
        budget = None

        def check_time(self) -> None:
            pass

    def run() -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, int]:
        rng = np.random.default_rng(3)
        weights = np.array([0.3, 1.0, 4.0, 2.0])

        def act(batch: np.ndarray) -> np.ndarray:
            p = 1 / (1 + np.exp(-(batch @ weights)))
            return (rng.random(len(batch)) < p).astype(np.int64)

        budget = StepBudget(Ctx(), 10**7)
        states, actions, returns = cem.lockstep_sessions(Ctx(), fast_env_pool("CartPole-v1", 30), list(range(30)), act,
                                                         budget)
        return states, actions, returns, budget.used

    together = run()
    monkeypatch.setattr(CartPoleBatch, "fits", staticmethod(lambda envs: False))
    one_by_one = run()
    assert together[3] == one_by_one[3] > 30 * 20
    np.testing.assert_array_equal(together[2], one_by_one[2])
    assert len(together[0]) == len(one_by_one[0]) == 30
    for a, b, c, d in zip(together[0], one_by_one[0], together[1], one_by_one[1], strict=True):
        assert a.dtype == b.dtype == np.float32 and a.tobytes() == b.tobytes()
        assert c.dtype == d.dtype == np.int64 and c.tobytes() == d.tobytes()
