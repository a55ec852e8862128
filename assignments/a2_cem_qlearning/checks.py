"""Public checks of Assignment 2 (``a2_cem_qlearning``): the CEM / Q-learning lab.

Students can read and run these (``rlgrade check``). Two kinds of checks live here:

* **Unit checks** (milliseconds each): the student's functions on fixed inputs whose expected outputs
  are written below, and statistical checks with a stated tolerance. The hidden checks (not shipped)
  compare the same functions with the reference on random inputs.
* **Performance checks**: the grader trains an agent with the student's functions inside a loop the
  grader owns (the protocols ``CEM_TAXI``, ``DEEP_CEM``, ``WEIGHTS_CEM``, ``Q_TAXI`` and
  ``EV_SARSA_CLIFF`` below: fixed hyperparameters, seeds derived from the check's seed, an
  environment-step budget; the wall-clock budget is ``timeout_s`` in ``assignment.toml``), then
  evaluates the trained policy on 100 seeded episodes in an environment that lives in the grader
  process. The student's code only ever sees observations and returns actions (or probabilities,
  tables, weights): plain data across the sandbox boundary. Each threshold met earns an equal share
  of the points; a run that falls short is repeated once with a second seed and the better run
  counts (both are recorded and plotted in the feedback).

The thresholds come from ``reference_solutions/a2_cem_qlearning/calibrate.py``; the table it produced
is in ``docs/calibration/a2_cem_qlearning.md``.
"""

from __future__ import annotations

import functools
import math
import re
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from grader.checks import CheckContext, CheckFailed, MissingName, as_array, as_number, describe
from grader.checks.outcomes import CheckTimeout, Partial
from grader.checks.rl import (
    Attempt,
    EvalResult,
    StepBudget,
    best_of_attempts,
    evaluate_policy,
    greedy_from_probs,
    greedy_from_table,
    learning_curve_png,
    score_thresholds,
)
from grader.envs import episode_seeds, make_env, resolve_env_id, validate_actions
from grader.seeding import derive_seed
from grader.wire import Ref

# ====================================================================== environments

ENV_IDS = {"taxi": "Taxi-v4", "cartpole": "CartPole-v1", "cliff": "CliffWalking-v1"}
"""Every environment of the assignment, in one place. ``Taxi-v3`` and ``CliffWalking-v0`` are gone
from gymnasium 1.4; :func:`env_id` says so (and names the new id) if an old one is ever put here."""


def env_id(key: str) -> str:
    """The gymnasium id of one of the assignment's environments, checked against the installed gymnasium."""
    return resolve_env_id(ENV_IDS[key])


# ====================================================================== the student side's helpers

HARNESS = '''
import numpy as np


def legal_actions_2(state):
    return [0, 1]


def legal_actions_3(state):
    return [0, 1, 2]


def legal_actions_4(state):
    return [0, 1, 2, 3]


def legal_actions_6(state):
    return [0, 1, 2, 3, 4, 5]


def taxi_session(generate_session, env_id, policy, seed, t_max):
    """Seed a fresh env, then let the student's generate_session play one episode in it."""
    import gymnasium as gym
    env = gym.make(env_id)
    env.reset(seed=seed)
    return generate_session(env, policy, t_max)


def taxi_action_counts(generate_session, env_id, policy, seed, n_sessions, t_max):
    import gymnasium as gym
    env = gym.make(env_id)
    env.reset(seed=seed)
    counts = np.zeros(len(policy[0]), dtype=np.int64)
    for _ in range(n_sessions):
        _, actions, _ = generate_session(env, policy, t_max)
        for a in actions:
            counts[int(a)] += 1
    return counts


def cem_iteration(select_elites, get_new_policy, smooth_policy, policy, flat_states, flat_actions, lengths,
                  rewards, percentile, learning_rate):
    """One CEM update with the student's three functions; sessions become lists, like generate_session's."""
    ends = np.cumsum(lengths)[:-1]
    states_batch = [part.tolist() for part in np.split(flat_states, ends)]
    actions_batch = [part.tolist() for part in np.split(flat_actions, ends)]
    rewards_batch = [float(r) for r in rewards]
    elite_states, elite_actions = select_elites(states_batch, actions_batch, rewards_batch, percentile)
    n_states, n_actions = len(elite_states), len(elite_actions)
    new_policy = get_new_policy(elite_states, elite_actions)
    smoothed = smooth_policy(policy, new_policy, learning_rate)
    return np.asarray(new_policy, dtype=float), np.asarray(smoothed, dtype=float), n_states, n_actions


def fit_steps(agent, states, actions, n_steps):
    return [agent.partial_fit(states, actions) for _ in range(n_steps)]


def td_act(agent, observations, epsilon):
    agent.epsilon = epsilon
    return [agent.get_action(int(s)) for s in observations]


def td_step(agent, states, actions, rewards, next_states, observations, epsilon):
    """Feed a batch of transitions to update (in order), then choose the next actions."""
    for s, a, r, s2 in zip(states, actions, rewards, next_states):
        agent.update(int(s), int(a), float(r), int(s2))
    agent.epsilon = epsilon
    return [agent.get_action(int(s)) for s in observations]


def best_actions(agent, observations):
    return [agent.get_best_action(int(s)) for s in observations]


def q_table(agent, n_states, n_actions):
    return [[float(agent.get_qvalue(s, a)) for a in range(n_actions)] for s in range(n_states)]


def update_stream(agent, transitions, n_states, n_actions):
    """Q-tables after each transition of a stream."""
    tables = []
    for s, a, r, s2 in transitions:
        agent.update(int(s), int(a), float(r), int(s2))
        tables.append(q_table(agent, n_states, n_actions))
    return tables


def set_qvalues(agent, table):
    for s, row in enumerate(table):
        for a, value in enumerate(row):
            agent.set_qvalue(s, a, float(value))


def values_of(agent, states):
    return [agent.get_value(int(s)) for s in states]


def repeat_get_action(agent, state, n):
    return [agent.get_action(state) for _ in range(n)]
'''


def install_harness(ctx: CheckContext) -> None:
    ctx.student.harness(HARNESS)


def _require(ctx: CheckContext, *names: str) -> None:
    """Fail with the usual message if the notebook lacks a name the check passes by reference."""
    for name in names:
        if not ctx.student.has(name):
            raise MissingName(name)


_HARNESS_CALL = re.compile(r"`harness:(\w+)\(\.\.\.\)`")


def _during(what: str, exc: CheckFailed) -> CheckFailed:
    """Say where in the grader's protocol the student's code failed (and not which helper called it)."""
    exc.message = f"{what}: " + _HARNESS_CALL.sub("your code (called by the grader's helper `\\1`)", exc.message)
    return exc


def _hcall(ctx: CheckContext, helper: str, *args: Any) -> Any:
    """Call a harness helper; a failure in the student's code it calls is reported as the student's."""
    try:
        return ctx.student.call(f"harness:{helper}", *args)
    except CheckFailed as exc:
        exc.message = _HARNESS_CALL.sub("your code (called by the grader's helper `\\1`)", exc.message)
        raise


# ====================================================================== small helpers


def _pair(value: Any, what: str) -> tuple[Any, Any]:
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise CheckFailed(f"{what} should return a pair (two values, e.g. `return a, b`), got {describe(value)}.")
    return value[0], value[1]


def _int_list(value: Any, what: str) -> list[int]:
    if isinstance(value, (list, tuple)) and len(value) == 0:
        return []
    arr = as_array(value, what=what).reshape(-1)
    if not np.all(arr == np.round(arr)):
        raise CheckFailed(f"{what} should hold whole numbers (states or actions), got {describe(value)}.")
    return [int(x) for x in arr]


def _distribution_table(value: Any, shape: tuple[int, int], what: str, hint: str = "") -> np.ndarray:
    """A policy table: the right shape, non-negative, every row summing to 1 (within 1e-6)."""
    table = as_array(value, what=what)
    if table.shape != shape:
        raise CheckFailed(f"{what} should have shape {shape}, got shape {table.shape}.")
    if not np.isfinite(table).all():
        raise CheckFailed(f"{what} holds inf or NaN.")
    if (table < -1e-12).any():
        s, a = np.argwhere(table < -1e-12)[0]
        raise CheckFailed(f"{what} holds a negative probability at state {s}, action {a}: {table[s, a]:.6g}.")
    sums = table.sum(axis=1)
    bad = np.flatnonzero(np.abs(sums - 1.0) > 1e-6)
    if bad.size:
        s = int(bad[0])
        raise CheckFailed(f"{what}: every row should be a probability distribution, but row {s} sums to "
                          f"{sums[s]:.6g} ({bad.size} rows do not sum to 1).{hint}")
    return np.clip(table, 0.0, None)


def _same(actual: Any, expected: Any, atol: float = 1e-9) -> bool:
    a, e = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    return a.shape == e.shape and bool(np.allclose(a, e, rtol=1e-6, atol=atol))


def _round(values: Sequence[float] | np.ndarray, digits: int = 3) -> list[float]:
    return [round(float(v), digits) for v in values]


# ====================================================================== part 1: tabular CEM (unit checks)


def check_initialize_policy(ctx: CheckContext) -> None:
    """``initialize_policy`` returns the uniform policy for Taxi's sizes and for a small case."""
    for n_states, n_actions in ((500, 6), (3, 4)):
        what = f"initialize_policy({n_states}, {n_actions})"
        table = ctx.expect_shape(ctx.student.call("initialize_policy", n_states, n_actions), (n_states, n_actions),
                                 what=what)
        if not np.allclose(table, 1.0 / n_actions, rtol=0, atol=1e-12):
            raise CheckFailed(f"{what} should be uniform: every entry 1 / n_actions = {1 / n_actions:.6g}, "
                              f"got {describe(table)}.")


def _taxi_table() -> TabularModel:
    return TabularModel.of(env_id("taxi"))


TAXI_DELIVERY_ACTIONS = (
    "4444000000000000500033330000000000003000000022220000000002000000222200000000020000004444000000000500"
    "1111000000000000100011110000000000001000000011110000000001000000111100000000010000001111000000000100"
    "1111222200002222120211112222333322221232333311113333222231323333111133330000313033331111333300003130"
    "1111111100001111110111111111111111111111111111111111111111111111111111110000111011111111111100001110"
    "1111111144441111115111111111111111111111111111111111111111111111111111114444111511111111111133331113"
)
"""A deterministic Taxi-v4 policy that delivers the passenger from every start: the action of state ``s`` is
digit ``s``. Stored, not computed here: computing it is value iteration, an answer of assignment 1
(``tests/test_a2_content.py`` checks that it is still optimal for the installed gymnasium)."""


def _delivery_actions() -> np.ndarray:
    return np.array([int(d) for d in TAXI_DELIVERY_ACTIONS], dtype=np.int64)


def _session_problem(states: list[int], actions: list[int], total: float, acts: np.ndarray, start: int,
                     t_max: int, model: TabularModel) -> str | None:
    """What is wrong with a session that the deterministic policy ``acts`` played from ``start``, or ``None``.

    Judged against Taxi's transition table, all steps at once: the first state is the one ``reset`` gave,
    every action is the policy's, every state is where the previous action led, the episode ends at the
    first terminal step, else at Taxi's step limit or ``t_max``, and the total is the sum of the rewards.
    """
    if len(states) != len(actions):
        return (f"{len(states)} states but {len(actions)} actions; record one state (the one the action was taken "
                "in) per action.")
    if not actions:
        return "the session is empty: play at least one step."
    s, a = np.asarray(states), np.asarray(actions)
    if s.min() < 0 or s.max() >= model.n_states or a.min() < 0 or a.max() >= model.n_actions:
        return (f"the states should be 0..{model.n_states - 1} and the actions 0..{model.n_actions - 1}, got "
                f"states {describe(states)} and actions {describe(actions)}.")
    if s[0] != start:
        hint = " Record the state *before* each action, starting with the one env.reset() returned." \
            if s[0] == model.next_state[start, acts[start]] else " Start from the state env.reset() returns."
        return f"state 0 should be {start} (what env.reset() returned), got {s[0]}.{hint}"
    chosen = acts[s]
    wrong = np.flatnonzero(a != chosen)
    if wrong.size:
        i = int(wrong[0])
        return (f"in state {s[i]} the policy puts probability 1 on action {chosen[i]}, but your session took action "
                f"{a[i]}. Sample the action from policy[s], e.g. np.random.choice(n_actions, p=policy[s]).")
    led_to = model.next_state[s[:-1], a[:-1]]
    moved = np.flatnonzero(led_to != s[1:])
    if moved.size:
        i = int(moved[0]) + 1
        hint = " Record the state *before* each action, and move on to the state env.step returned." \
            if i + 1 < len(s) and s[i] == model.next_state[led_to[i - 1], a[i]] else ""
        return (f"state {i} should be {led_to[i - 1]} (where action {a[i - 1]} leads from state {s[i - 1]}), got "
                f"{s[i]}.{hint}")
    ends = np.flatnonzero(model.terminal[s, a])
    length = int(ends[0]) + 1 if ends.size else min(t_max, model.max_steps)
    if len(a) != length:
        hint = ""
        if len(a) > length and ends.size:
            hint = (" Stop when `terminated or truncated` is true: the episode terminates when the passenger is "
                    "delivered.")
        elif len(a) > length and t_max > model.max_steps:
            hint = f" Stop when `terminated or truncated` is true: Taxi truncates episodes after {model.max_steps} steps."
        elif len(a) > length:
            hint = f" Play at most t_max = {t_max} steps."
        return f"the episode should last {length} steps, yours has {len(a)}.{hint}"
    expected_total = float(model.reward[s, a].sum())
    if not math.isclose(total, expected_total, abs_tol=1e-9):
        return f"total_reward should be {expected_total:g} (the sum of the rewards), got {total:g}."
    return None


def check_generate_session(ctx: CheckContext) -> None:
    """``generate_session`` plays deterministic policies exactly as the grader's own Taxi env does.

    Three episodes in a Taxi env seeded by the grader: a policy that delivers (the episode terminates with
    the +20 delivery), a policy that never delivers with ``t_max`` larger than Taxi's 200-step limit (it must
    stop when the episode is truncated), and the same with ``t_max = 7``.
    """
    install_harness(ctx)
    _require(ctx, "generate_session")
    model = _taxi_table()
    wander = np.array([s % 4 for s in range(model.n_states)])  # only moves: never delivers
    cases = [("a policy that delivers the passenger", _delivery_actions(), 1000),
             ("a policy that never delivers", wander, 1000), ("a policy that never delivers", wander, 7)]
    env = _shared_env(env_id("taxi"))
    for k, (label, acts, t_max) in enumerate(cases):
        seed = derive_seed(ctx.seed, "session", k)
        policy = np.eye(model.n_actions)[acts]
        what = f"generate_session(env, policy, t_max={t_max}) with {label}"
        got = _hcall(ctx, "taxi_session", Ref("generate_session"), env_id("taxi"), policy, seed, t_max)
        if not isinstance(got, (tuple, list)) or len(got) != 3:
            raise CheckFailed(f"{what} should return three values (states, actions, total_reward), got "
                              f"{describe(got)}.")
        states = _int_list(got[0], f"the states of {what}")
        actions = _int_list(got[1], f"the actions of {what}")
        total = as_number(got[2], what=f"the total reward of {what}")
        env.reset(seed=seed)  # as the harness does before calling generate_session, which resets again
        start = int(env.reset()[0])
        problem = _session_problem(states, actions, total, acts, start, t_max, model)
        if problem:
            raise CheckFailed(f"{what}: {problem}")


SELECT_ELITES_CASE: dict[str, list[Any]] = {
    "states_batch": [[1, 2, 3], [4, 2, 0, 2], [3, 1], [5, 6, 7, 8, 9], [0, 0, 4], [7]],
    "actions_batch": [[0, 2, 4], [3, 2, 0, 1], [3, 3], [1, 1, 0, 5, 5], [4, 4, 2], [2]],
    "rewards_batch": [-3.0, 5.0, -3.0, 10.0, 7.0, -8.0],
}
"""Six sessions; the 30th percentile of the rewards is -3, a tie between sessions 0 and 2."""
SELECT_ELITES_EXPECTED = {
    0: ([1, 2, 3, 4, 2, 0, 2, 3, 1, 5, 6, 7, 8, 9, 0, 0, 4, 7], [0, 2, 4, 3, 2, 0, 1, 3, 3, 1, 1, 0, 5, 5, 4, 4, 2, 2]),
    30: ([1, 2, 3, 4, 2, 0, 2, 3, 1, 5, 6, 7, 8, 9, 0, 0, 4], [0, 2, 4, 3, 2, 0, 1, 3, 3, 1, 1, 0, 5, 5, 4, 4, 2]),
    90: ([5, 6, 7, 8, 9], [1, 1, 0, 5, 5]),
    100: ([5, 6, 7, 8, 9], [1, 1, 0, 5, 5]),
}


def check_select_elites(ctx: CheckContext) -> None:
    """``select_elites`` on six sessions at percentiles 0, 30, 90 and 100 (exact outputs)."""
    case = SELECT_ELITES_CASE
    for percentile, (exp_states, exp_actions) in SELECT_ELITES_EXPECTED.items():
        what = f"select_elites(states_batch, actions_batch, rewards_batch={case['rewards_batch']}, {percentile})"
        got = _pair(ctx.student.call("select_elites", case["states_batch"], case["actions_batch"],
                                     case["rewards_batch"], percentile), what)
        states = _int_list(got[0], f"the elite states of {what}")
        actions = _int_list(got[1], f"the elite actions of {what}")
        if states == exp_states and actions == exp_actions:
            continue
        threshold = float(np.percentile(case["rewards_batch"], percentile))
        kept = [i for i, r in enumerate(case["rewards_batch"]) if r >= threshold]
        hint = (f" The threshold is np.percentile(rewards_batch, {percentile}) = {threshold:g}; keep every session "
                f"whose reward is >= it (sessions {kept}, ties included), states and actions in session order.")
        strict = [i for i, r in enumerate(case["rewards_batch"]) if r > threshold]
        strict_states = [s for i in strict for s in case["states_batch"][i]]
        if states == strict_states and strict != kept:
            hint += " Yours looks like `>`: sessions that tie with the threshold are elites too."
        worst = [i for i, r in enumerate(case["rewards_batch"]) if r <= threshold]
        if states == [s for i in worst for s in case["states_batch"][i]] and worst != kept:
            hint += " Yours kept the *worst* sessions."
        raise CheckFailed(f"{what}: expected elite states {exp_states} and actions {exp_actions}, got {states} and "
                          f"{actions}.{hint}")


GET_NEW_POLICY_CASE = ([1, 2, 2, 2, 3, 3, 1, 499], [0, 1, 1, 2, 5, 5, 3, 4])
"""Elite pairs: state 1 took actions 0 and 3, state 2 took 1, 1, 2, state 3 took 5 twice, state 499 took 4."""


def _get_new_policy_expected() -> np.ndarray:
    expected = np.full((500, 6), 1 / 6)
    expected[1] = [0.5, 0, 0, 0.5, 0, 0]
    expected[2] = [0, 2 / 3, 1 / 3, 0, 0, 0]
    expected[3] = [0, 0, 0, 0, 0, 1]
    expected[499] = [0, 0, 0, 0, 1, 0]
    return expected


def check_get_new_policy(ctx: CheckContext) -> None:
    """``get_new_policy`` on eight elite pairs: visited rows are action frequencies, the others stay uniform."""
    states, actions = GET_NEW_POLICY_CASE
    what = f"get_new_policy({states}, {actions})"
    got = ctx.expect_shape(ctx.student.call("get_new_policy", states, actions), (500, 6), what=what)
    expected = _get_new_policy_expected()
    if _same(got, expected):
        return
    visited = sorted(set(states))
    for s in visited:
        if not _same(got[s], expected[s]):
            hint = ""
            if _same(got[s] / max(got[s].sum(), 1e-12), expected[s]):
                hint = " Divide the counts by the number of elite visits of the state."
            raise CheckFailed(f"{what}: row {s} should be {describe(expected[s])} (how often each action was taken "
                              f"in state {s} among the elite pairs), got {describe(got[s])}.{hint}")
    s = next(s for s in range(500) if not _same(got[s], expected[s]))
    raise CheckFailed(f"{what}: state {s} has no elite pair, so its row should stay uniform (1/6 each), got "
                      f"{describe(got[s])}. A row of zeros is not a probability distribution: the policy could not "
                      "be sampled there.")


SMOOTH_CASE = ([[0.2, 0.3, 0.5], [1 / 3, 1 / 3, 1 / 3]], [[1.0, 0.0, 0.0], [0.0, 0.5, 0.5]], 0.25)
SMOOTH_EXPECTED = [[0.4, 0.225, 0.375], [0.25, 0.375, 0.375]]


def check_smooth_policy(ctx: CheckContext) -> None:
    """``smooth_policy(policy, new_policy, 0.25)`` is ``0.25 * new_policy + 0.75 * policy``."""
    policy, new_policy, lr = SMOOTH_CASE
    what = f"smooth_policy(policy={policy}, new_policy={new_policy}, learning_rate={lr})"
    got = ctx.expect_shape(ctx.student.call("smooth_policy", np.array(policy), np.array(new_policy), lr), (2, 3),
                           what=what)
    if _same(got, SMOOTH_EXPECTED):
        return
    hint = ""
    if _same(got, lr * np.array(policy) + (1 - lr) * np.array(new_policy)):
        hint = " The learning rate weighs the *new* policy: lr * new_policy + (1 - lr) * policy."
    elif _same(got, new_policy):
        hint = " Without smoothing the policy jumps to the elites' frequencies and loses actions for good."
    raise CheckFailed(f"{what}: expected {SMOOTH_EXPECTED}, got {describe(got)}.{hint}")


# ====================================================================== part 2: approximate CEM (unit checks)


def _probs(ctx: CheckContext, agent: Any, states: np.ndarray, n_actions: int, what: str) -> np.ndarray:
    probs = as_array(agent.call("predict_probs", states), what=what)
    if probs.shape != (len(states), n_actions):
        raise CheckFailed(f"{what} should return one row of {n_actions} action probabilities per state: shape "
                          f"({len(states)}, {n_actions}), got {probs.shape}.")
    if not np.isfinite(probs).all() or (probs < 0).any() or not np.allclose(probs.sum(axis=1), 1.0, atol=1e-5):
        raise CheckFailed(f"{what}: every row should be a probability distribution (non-negative, summing to 1), "
                          f"got {describe(probs)}. Apply a softmax over the actions (dim=-1), not over the batch.")
    return probs


def check_mlp_predict_probs(ctx: CheckContext) -> None:
    """``MLPPolicy(...).predict_probs`` returns a probability row per state, for two sizes of network."""
    for state_dim, n_actions, batch in ((4, 2, 5), (6, 3, 1)):
        agent = ctx.student.new("MLPPolicy", state_dim, n_actions, hidden_sizes=(20, 20), learning_rate=0.01)
        states = ctx.rng.normal(size=(batch, state_dim)).astype(np.float32)
        _probs(ctx, agent, states, n_actions,
               f"MLPPolicy({state_dim}, {n_actions}).predict_probs(states of shape {states.shape})")
        agent.release()


def _toy_classification(rng: np.random.Generator, n: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """States whose best action is the sign of their first coordinate: easy to fit by maximum likelihood."""
    states = rng.normal(size=(n, 4)).astype(np.float32)
    return states, (states[:, 0] > 0).astype(np.int64)


def check_mlp_partial_fit(ctx: CheckContext) -> None:
    """``partial_fit`` returns the mean negative log-likelihood of the elite actions and lowers it.

    The loss it returns must equal ``-mean(log predict_probs(states)[i, actions[i]])`` computed just
    before the step (relative tolerance 1e-4), and 100 steps on 64 easy pairs must fit them (mean
    probability of the elite action above 0.9).
    """
    agent = ctx.student.new("MLPPolicy", 4, 2, hidden_sizes=(20, 20), learning_rate=0.01)
    states, actions = _toy_classification(ctx.rng)
    what = "MLPPolicy(4, 2).partial_fit(elite_states, elite_actions)"
    before = _probs(ctx, agent, states, 2, "predict_probs(elite_states)")
    nll = float(-np.mean(np.log(before[np.arange(len(actions)), actions])))
    loss = as_number(agent.call("partial_fit", states, actions), what=f"the value returned by {what}")
    if not math.isclose(loss, nll, rel_tol=1e-4, abs_tol=1e-6):
        hint = " It looks like the sign is flipped: minimise the *negative* log-likelihood." \
            if math.isclose(loss, -nll, rel_tol=1e-4) else ""
        raise CheckFailed(f"{what} should return the loss it minimised, the mean negative log-likelihood "
                          f"-mean(log pi(a_i | s_i)) = {nll:.6f} (computed from predict_probs before the step), got "
                          f"{loss:.6f}.{hint}")
    for _ in range(99):
        agent.call("partial_fit", states, actions)
    after = _probs(ctx, agent, states, 2, "predict_probs(elite_states)")
    fit = float(np.mean(after[np.arange(len(actions)), actions]))
    if fit < 0.9:
        raise CheckFailed(f"after 100 calls of {what} on 64 pairs whose action is the sign of the first state "
                          f"coordinate, the mean probability of the elite actions is {fit:.3f} (it was "
                          f"{np.mean(before[np.arange(len(actions)), actions]):.3f}); it should exceed 0.9. Each "
                          "call should take one optimizer step that *lowers* the loss: zero the gradients, "
                          "loss.backward(), optimizer.step().")


CEM_UPDATE_CASE = (
    [[0.5, -1.0, 2.0], [1.5, 0.0, -1.0], [-0.5, 2.0, 0.0], [2.5, 1.0, 1.0], [0.0, -2.0, 3.0],
     [1.0, 0.5, -0.5], [3.0, -1.5, 0.5], [-1.0, 1.5, 2.5], [2.0, 0.0, 1.5], [0.5, 2.5, -2.0]],
    [12.0, 30.0, 7.0, 25.0, 18.0, 40.0, 9.0, 33.0, 21.0, 15.0],
    0.3,
)
"""Ten weight vectors in 3 dimensions; the best 30% are rows 5, 7 and 1."""
CEM_UPDATE_EXPECTED = ([0.5, 2 / 3, 1 / 3], [1.0801234497346435, 0.6236095644623235, 1.5456030825826172])


def check_cem_update(ctx: CheckContext) -> None:
    """``cem_update`` on ten weight vectors with ``elite_frac = 0.3``: mean and std of the best three."""
    population, returns, frac = CEM_UPDATE_CASE
    what = f"cem_update(population (10 x 3), returns={returns}, elite_frac={frac})"
    mu, sigma = _pair(ctx.student.call("cem_update", np.array(population), np.array(returns), frac), what)
    mu = ctx.expect_shape(mu, (3,), what=f"mu of {what}")
    sigma = ctx.expect_shape(sigma, (3,), what=f"sigma of {what}")
    exp_mu, exp_sigma = (np.array(x) for x in CEM_UPDATE_EXPECTED)
    pop = np.array(population)
    if not _same(mu, exp_mu):
        hint = ""
        if _same(mu, pop[np.argsort(returns)[:3]].mean(axis=0)):
            hint = " Yours averaged the *worst* three: keep the largest returns."
        elif _same(mu, pop.mean(axis=0)):
            hint = " Yours averaged the whole population: keep only the best round(elite_frac * N) vectors."
        raise CheckFailed(f"{what}: mu should be {describe(exp_mu)} (the mean of rows 5, 7 and 1, the best three), "
                          f"got {describe(mu)}.{hint}")
    if not _same(sigma, exp_sigma):
        hint = ""
        if _same(sigma, exp_sigma**2):
            hint = " That is the variance: sigma is its square root."
        elif _same(sigma, pop[[5, 7, 1]].std(axis=0, ddof=1)):
            hint = " Use the maximum-likelihood (ddof=0) standard deviation, np.std's default."
        raise CheckFailed(f"{what}: sigma should be {describe(exp_sigma)} (the per-dimension std of the best three), "
                          f"got {describe(sigma)}.{hint}")


# ====================================================================== part 3: Q-learning (unit checks)

Q_STREAM = [(0, 1, 1.0, 1), (1, 0, -1.0, 2), (0, 1, 0.0, 0), (1, 1, 2.0, 0), (2, 0, 0.5, 1), (0, 0, -2.0, 1),
            (2, 1, -1.0, 2)]
"""Transitions ``(s, a, r, s')`` on three states with two actions, fed to ``update`` in order."""
Q_STREAM_EXPECTED = [
    [[0.0, 0.5], [0.0, 0.0], [0.0, 0.0]],
    [[0.0, 0.5], [-0.5, 0.0], [0.0, 0.0]],
    [[0.0, 0.475], [-0.5, 0.0], [0.0, 0.0]],
    [[0.0, 0.475], [-0.5, 1.21375], [0.0, 0.0]],
    [[0.0, 0.475], [-0.5, 1.21375], [0.7961875, 0.0]],
    [[-0.4538125, 0.475], [-0.5, 1.21375], [0.7961875, 0.0]],
    [[-0.4538125, 0.475], [-0.5, 1.21375], [0.7961875, -0.141715625]],
]
"""Q-values after each transition with alpha = 0.5 and discount = 0.9."""


def _new_agent(ctx: CheckContext, cls: str, *, alpha: float, epsilon: float, discount: float, n_actions: int) -> Any:
    return ctx.student.new(cls, alpha=alpha, epsilon=epsilon, discount=discount,
                           get_legal_actions=Ref(f"harness:legal_actions_{n_actions}"))


def check_qlearning_basics(ctx: CheckContext) -> None:
    """``get_value`` is the max over the legal actions and ``get_best_action`` its argmax."""
    install_harness(ctx)
    agent = _new_agent(ctx, "QLearningAgent", alpha=0.5, epsilon=0.0, discount=0.9, n_actions=4)
    table = [[1.0, 3.0, -2.0, 0.5], [-1.0, -3.0, -0.5, -2.0]]
    _hcall(ctx, "set_qvalues", agent.ref, table)
    for s, row in enumerate(table):
        value = as_number(agent.call("get_value", s), what=f"get_value({s}) with Q({s}, .) = {row}")
        if not math.isclose(value, max(row), abs_tol=1e-12):
            raise CheckFailed(f"get_value({s}) with Q({s}, .) = {row} should be max_a Q({s}, a) = {max(row)}, got "
                              f"{value:g}.")
        best = agent.call("get_best_action", s)
        if not isinstance(best, (int, np.integer)) or int(best) != int(np.argmax(row)):
            raise CheckFailed(f"get_best_action({s}) with Q({s}, .) = {row} should be action {int(np.argmax(row))}, "
                              f"got {describe(best)}.")


def check_qlearning_update(ctx: CheckContext) -> None:
    """A fixed stream of seven transitions fed to ``update`` (alpha 0.5, discount 0.9), Q compared after each."""
    install_harness(ctx)
    agent = _new_agent(ctx, "QLearningAgent", alpha=0.5, epsilon=0.0, discount=0.9, n_actions=2)
    tables = _hcall(ctx, "update_stream", agent.ref, Q_STREAM, 3, 2)
    for k, (transition, expected) in enumerate(zip(Q_STREAM, Q_STREAM_EXPECTED, strict=True)):
        got = np.asarray(tables[k], dtype=float)
        if _same(got, expected):
            continue
        s, a, r, s2 = transition
        first = tuple(int(i) for i in np.argwhere(~np.isclose(got, expected, rtol=1e-6, atol=1e-9))[0])
        raise CheckFailed(
            f"after update #{k + 1} of the stream, update({s}, {a}, {r}, {s2}) with alpha = 0.5 and discount = 0.9: "
            f"Q{first} should be {expected[first[0]][first[1]]:g}, got {got[first]:g}.\n"
            f"  stream so far: {Q_STREAM[: k + 1]}\n  expected Q: {expected}\n  yours:      {got.tolist()}\n"
            "  The update is Q(s, a) <- (1 - alpha) Q(s, a) + alpha (r + discount * max_a' Q(s', a')).")


EPSILON_SAMPLES = 10_000
EPSILON_TOLERANCE = 0.025
"""Each action's frequency over 10,000 calls must be within 0.025 of its probability (over 5 standard errors)."""


def check_epsilon_greedy(ctx: CheckContext) -> None:
    """``get_action`` is epsilon-greedy: action frequencies over 10,000 calls within 0.025 of the policy's.

    With probability epsilon the action is uniform among *all* legal actions (the best one included), so with
    epsilon = 0.2 and 4 actions the best action has probability 0.85 and each other one 0.05. With
    epsilon = 0 it is always the best action.
    """
    install_harness(ctx)
    row = [0.0, 2.0, 1.0, -1.0]
    for epsilon in (0.2, 0.0):
        agent = _new_agent(ctx, "QLearningAgent", alpha=0.5, epsilon=epsilon, discount=0.9, n_actions=4)
        _hcall(ctx, "set_qvalues", agent.ref, [row])
        actions = np.asarray(_hcall(ctx, "repeat_get_action", agent.ref, 0, EPSILON_SAMPLES))
        if actions.shape != (EPSILON_SAMPLES,) or not np.isin(actions, [0, 1, 2, 3]).all():
            raise CheckFailed(f"get_action should return one of the legal actions 0..3, got {describe(actions)}.")
        freq = np.bincount(actions.astype(np.int64), minlength=4) / EPSILON_SAMPLES
        expected = np.full(4, epsilon / 4)
        expected[1] += 1 - epsilon
        if np.max(np.abs(freq - expected)) > EPSILON_TOLERANCE:
            hint = ""
            if epsilon > 0 and abs(freq[1] - (1 - epsilon)) <= EPSILON_TOLERANCE:
                hint = (" The best action seems to be left out of the random choice: explore uniformly among all "
                        "legal actions.")
            raise CheckFailed(f"get_action with epsilon = {epsilon} and Q(0, .) = {row}: over {EPSILON_SAMPLES} calls "
                              f"the action frequencies were {np.round(freq, 4).tolist()}, expected "
                              f"{expected.tolist()} within {EPSILON_TOLERANCE}.{hint}")
        agent.release()


EV_SARSA_CASE = ([[1.0, 3.0, -2.0, 0.5]], 0.2)
EV_SARSA_EXPECTED = 2.525
"""0.8 * 3 + 0.05 * (1 + 3 - 2 + 0.5): the best action gets 1 - epsilon + epsilon / 4, the others epsilon / 4."""


def check_ev_sarsa_value(ctx: CheckContext) -> None:
    """``EVSarsaAgent.get_value`` is the expectation of Q under the epsilon-greedy policy."""
    install_harness(ctx)
    table, epsilon = EV_SARSA_CASE
    agent = _new_agent(ctx, "EVSarsaAgent", alpha=0.5, epsilon=epsilon, discount=0.9, n_actions=4)
    _hcall(ctx, "set_qvalues", agent.ref, table)
    what = f"EVSarsaAgent(epsilon={epsilon}).get_value(0) with Q(0, .) = {table[0]}"
    value = as_number(agent.call("get_value", 0), what=what)
    if math.isclose(value, EV_SARSA_EXPECTED, abs_tol=1e-9):
        return
    hint = ""
    if math.isclose(value, 3.0):
        hint = " That is max_a Q (Q-learning): EV-SARSA averages Q over the epsilon-greedy policy."
    elif math.isclose(value, float(np.mean(table[0]))):
        hint = " That is the uniform average: the best action has probability 1 - epsilon + epsilon / n_actions."
    raise CheckFailed(f"{what} should be sum_a pi(a | 0) Q(0, a) = {EV_SARSA_EXPECTED}, got {value:g}.{hint}")


# ====================================================================== performance: shared machinery


def _env_pool(game: str, n: int) -> list[Any]:
    """``n`` grader-side envs made by ``grader.envs.make_env``, reused by every check of this process (and thread).

    Every episode starts with ``reset(seed=...)``, which forgets everything before it, so reuse cannot
    change a result; it saves time: making a Taxi env costs 15 to 30 ms (it builds its transition table).
    """
    return _pool(game, n, threading.get_ident())


@functools.cache
def _pool(game: str, n: int, thread: int) -> list[Any]:
    return [make_env(game, derive_seed(0, game, "pool", i)) for i in range(n)]


def _shared_env(game: str) -> Any:
    return _env_pool(game, 1)[0]


@dataclass(frozen=True)
class TabularModel:
    """The transition table of a deterministic toy-text environment, for simulating many episodes at once.

    Built from the ``P`` table of the grader's own environment (``grader.envs.make_env``); start states
    come from that environment's seeded ``reset``. Simulating 500 Taxi sessions in lockstep with numpy
    is about 50 times faster than stepping 500 environments one step at a time, and gives the same
    trajectories (``tests/test_a2_content.py`` checks this against ``env.step``).
    """

    env_id: str
    next_state: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray
    max_steps: int

    @property
    def n_states(self) -> int:
        return int(self.next_state.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.next_state.shape[1])

    @staticmethod
    @functools.cache
    def of(env_id: str) -> TabularModel:
        env = make_env(env_id, 0)
        table = env.unwrapped.P  # type: ignore[attr-defined]  # toy-text envs expose their transition table
        n_s, n_a = int(env.observation_space.n), int(env.action_space.n)  # type: ignore[attr-defined]
        next_state = np.zeros((n_s, n_a), dtype=np.int64)
        reward = np.zeros((n_s, n_a))
        terminal = np.zeros((n_s, n_a), dtype=bool)
        for s in range(n_s):
            for a in range(n_a):
                outcomes = table[s][a]
                if len(outcomes) != 1 or outcomes[0][0] != 1.0:
                    raise RuntimeError(f"{env_id} is not deterministic at state {s}, action {a}")
                _, next_state[s, a], reward[s, a], terminal[s, a] = outcomes[0]
        max_steps = env.spec.max_episode_steps if env.spec else None
        env.close()
        return TabularModel(env_id, next_state, reward, terminal, int(max_steps or 10**4))

    def starts(self, seeds: Sequence[int]) -> np.ndarray:
        """Start states of seeded episodes: ``reset(seed=s)`` of the grader's env (one env serves all)."""
        env = _shared_env(self.env_id)
        return np.array([env.reset(seed=s)[0] for s in seeds], dtype=np.int64)

    def rollouts(self, policy: np.ndarray, starts: np.ndarray, rng: np.random.Generator
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sessions of a stochastic policy, sampled in the grader: states, actions (padded), returns, lengths."""
        n, t_max = len(starts), self.max_steps
        states = np.zeros((n, t_max), dtype=np.int64)
        actions = np.zeros((n, t_max), dtype=np.int64)
        returns = np.zeros(n)
        lengths = np.zeros(n, dtype=np.int64)
        s = starts.copy()
        alive = np.ones(n, dtype=bool)
        cumulative = np.cumsum(policy, axis=1)
        cumulative[:, -1] = 1.0  # rounding must never make the last action unreachable
        for t in range(t_max):
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            here = s[idx]
            a = (rng.random(idx.size)[:, None] < cumulative[here]).argmax(axis=1)
            states[idx, t], actions[idx, t] = here, a
            returns[idx] += self.reward[here, a]
            lengths[idx] += 1
            s[idx] = self.next_state[here, a]
            alive[idx] = ~self.terminal[here, a]
        return states, actions, returns, lengths


def _curve_artifact(ctx: CheckContext, name: str, values: Sequence[float], *, title: str, xlabel: str,
                    ylabel: str, thresholds: Sequence[float], caption: str, smooth: int = 0,
                    marker: int | None = None) -> None:
    png = learning_curve_png(list(values), title=title, xlabel=xlabel, ylabel=ylabel, threshold=list(thresholds),
                             smooth=smooth, marker=marker)
    ctx.artifact(name, png, caption)


def _attempt(ctx: CheckContext, seed: int, ev: EvalResult, thresholds: Sequence[float], what: str, *,
             training: dict[str, Any]) -> Attempt:
    """Score one run and say in the check's output (shown to the student) what the evaluation returned."""
    partial = score_thresholds(ev.mean, thresholds, what=what)
    ctx.log(f"Run with seed {seed}: {training['env_steps']:,} environment steps of training; evaluation over "
            f"{len(ev.returns)} episodes: mean {ev.mean:.2f} (standard error {ev.sem:.2f}), min {ev.returns.min():g}, "
            f"max {ev.returns.max():g}.\n  returns: " + " ".join(f"{r:g}" for r in ev.returns))
    details = {"training": training, "evaluation": ev.details()}
    return Attempt(seed, partial.fraction, partial.message, details)


def _timeout(ctx: CheckContext, exc: CheckTimeout, training: dict[str, Any], hint: str) -> CheckTimeout:
    ctx.details["training_when_stopped"] = training
    return CheckTimeout(f"{exc}. {hint}")


# ====================================================================== performance: tabular CEM on Taxi


@dataclass(frozen=True)
class CemTaxiProtocol:
    """Tabular CEM on Taxi with the student's ``initialize_policy``, ``select_elites``, ``get_new_policy``
    and ``smooth_policy``; sessions are sampled by the grader from the student's policy table."""

    env: str = "taxi"
    n_sessions: int = 500
    """Sessions per iteration (each up to Taxi's 200 steps)."""
    percentile: float = 30.0
    learning_rate: float = 0.5
    n_iterations: int = 70
    """A fixed number of iterations (the batch mean reaches about 0 after 45; greedy play improves until ~60)."""
    eval_episodes: int = 100
    thresholds: tuple[float, ...] = (-100.0, -30.0, -5.0)
    """Greedy mean return over 100 episodes; each one earns a third. The optimum is about 7.9."""
    max_env_steps: int = 70 * 500 * 200
    """The protocol's own bound (every session at Taxi's step limit); it cannot be exceeded."""
    attempts: int = 2


CEM_TAXI = CemTaxiProtocol()


def _cem_taxi_attempt(ctx: CheckContext, seed: int) -> Attempt:
    p = CEM_TAXI
    ctx.student.seed(seed)
    model = TabularModel.of(env_id(p.env))
    shape = (model.n_states, model.n_actions)
    rng = np.random.default_rng(derive_seed(seed, "actions"))
    budget = StepBudget(ctx, p.max_env_steps)
    try:
        policy = _distribution_table(ctx.student.call("initialize_policy", *shape), shape,
                                     f"initialize_policy({shape[0]}, {shape[1]})")
    except CheckFailed as exc:
        raise _during("Before training", exc) from None
    curve: list[float] = []
    elites: list[int] = []
    for it in range(p.n_iterations):
        ctx.check_time()
        starts = model.starts(episode_seeds(derive_seed(seed, "iteration", it), p.n_sessions))
        states, actions, returns, lengths = model.rollouts(policy, starts, rng)
        budget.spend(int(lengths.sum()))
        ran = np.arange(model.max_steps)[None, :] < lengths[:, None]  # row-major: sessions stay in order
        where = f"In the grader's CEM training, iteration {it + 1}"
        try:
            out = _hcall(ctx, "cem_iteration", Ref("select_elites"), Ref("get_new_policy"),
                                   Ref("smooth_policy"), policy, states[ran], actions[ran], lengths, returns,
                                   p.percentile, p.learning_rate)
            new_policy, smoothed, n_states, n_actions = out
            if n_states != n_actions:
                raise CheckFailed(f"select_elites returned {n_states} elite states but {n_actions} elite actions")
            _distribution_table(new_policy, shape, "the policy get_new_policy returned",
                                " Rows of states no elite visited should stay uniform.")
            policy = _distribution_table(smoothed, shape, "the policy smooth_policy returned")
        except CheckFailed as exc:
            raise _during(where, exc) from None
        curve.append(float(returns.mean()))
        elites.append(int(n_states))
    ev = evaluate_policy(greedy_from_table(policy), model.env_id, derive_seed(seed, "evaluation"), p.eval_episodes,
                         ctx=ctx, who="the greedy policy of your CEM table")
    training = {"iterations": p.n_iterations, "env_steps": budget.used, "batch_mean_return": _round(curve),
                "elite_pairs": elites}
    _curve_artifact(
        ctx, f"cem_taxi_seed{seed}.png", curve, title=f"Tabular CEM on {model.env_id} (seed {seed}): greedy "
        f"evaluation {ev.mean:.2f}", xlabel="CEM iteration (500 sessions)", ylabel="mean session reward",
        thresholds=p.thresholds, caption=f"Mean reward of the 500 sampled sessions per iteration. Dashed lines: the "
        f"thresholds {list(p.thresholds)} for the greedy policy's mean return over {p.eval_episodes} episodes "
        f"after training ({ev.mean:.2f}).")
    return _attempt(ctx, seed, ev, p.thresholds, f"Greedy mean return of your CEM policy after {p.n_iterations} "
                    f"iterations, over {p.eval_episodes} episodes", training=training)


def check_cem_taxi_training(ctx: CheckContext) -> Partial:
    """Tabular CEM on Taxi-v4 trained by the grader with your functions; the greedy policy is evaluated."""
    install_harness(ctx)
    _require(ctx, "select_elites", "get_new_policy", "smooth_policy")
    return best_of_attempts(ctx, lambda seed: _cem_taxi_attempt(ctx, seed), attempts=CEM_TAXI.attempts)


# ====================================================================== performance: lockstep episodes


def _probabilities(raw: Any, n: int, n_actions: int, who: str) -> np.ndarray:
    probs = as_array(raw, what=f"{who}(states)")
    if probs.shape != (n, n_actions):
        raise CheckFailed(f"{who}(states) should return shape ({n}, {n_actions}), got {probs.shape}.")
    if not np.isfinite(probs).all() or (probs < 0).any() or not np.allclose(probs.sum(axis=1), 1.0, atol=1e-4):
        raise CheckFailed(f"{who}(states) should return probability rows (non-negative, summing to 1), got "
                          f"{describe(probs)}.")
    return probs


def _sample(probs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    cumulative = np.cumsum(probs, axis=1)
    cumulative[:, -1] = 1.0
    return (rng.random(len(probs))[:, None] < cumulative).argmax(axis=1)


def _lockstep_sessions(ctx: CheckContext, envs: list[Any], seeds: Sequence[int],
                       act: Callable[[np.ndarray], np.ndarray], budget: StepBudget
                       ) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Play one episode per env (grader side), asking ``act`` for all running episodes at once."""
    n = len(envs)
    obs = [env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)]
    states: list[list[np.ndarray]] = [[] for _ in range(n)]
    actions: list[list[int]] = [[] for _ in range(n)]
    returns = np.zeros(n)
    active = list(range(n))
    while active:
        ctx.check_time()
        batch = np.stack([np.asarray(obs[i], dtype=np.float32) for i in active])
        chosen = act(batch)
        budget.spend(len(active))
        still = []
        for j, i in enumerate(active):
            a = int(chosen[j])
            states[i].append(batch[j])
            actions[i].append(a)
            obs[i], reward, terminated, truncated, _ = envs[i].step(a)
            returns[i] += float(reward)
            if not (terminated or truncated):
                still.append(i)
        active = still
    return [np.stack(s) for s in states], [np.asarray(a, dtype=np.int64) for a in actions], returns


# ====================================================================== performance: deep CEM on CartPole


@dataclass(frozen=True)
class DeepCemProtocol:
    """Approximate CEM on CartPole: the student's ``MLPPolicy`` gives action probabilities (the grader samples
    from them), the grader keeps the sessions at or above the 70th percentile, and the student's
    ``partial_fit`` fits the network to the elite pairs."""

    env: str = "cartpole"
    hidden_sizes: tuple[int, ...] = (20, 20)
    learning_rate: float = 0.01
    n_sessions: int = 100
    percentile: float = 70.0
    fit_steps: int = 10
    """``partial_fit`` calls (optimizer steps) per iteration, all on the same elite pairs."""
    target: float = 300.0
    """Training stops at the first iteration whose 100 sessions average at least this; that policy is graded."""
    max_iterations: int = 40
    eval_episodes: int = 100
    thresholds: tuple[float, ...] = (100.0, 200.0, 300.0)
    """Greedy (argmax of predict_probs) mean return over 100 episodes; the maximum is 500."""
    max_env_steps: int = 40 * 100 * 500
    """The protocol's own bound (every session at CartPole's 500-step limit): a run that never reaches the
    target may use up to about a million steps, and that must not be a timeout."""
    attempts: int = 2


DEEP_CEM = DeepCemProtocol()


def _deep_cem_attempt(ctx: CheckContext, seed: int) -> Attempt:
    p = DEEP_CEM
    ctx.student.seed(seed)
    cartpole = env_id(p.env)
    envs = _env_pool(cartpole, p.n_sessions)
    obs_dim, n_actions = int(envs[0].observation_space.shape[0]), int(envs[0].action_space.n)
    rng = np.random.default_rng(derive_seed(seed, "actions"))
    budget = StepBudget(ctx, p.max_env_steps)
    try:
        agent = ctx.student.new("MLPPolicy", obs_dim, n_actions, hidden_sizes=p.hidden_sizes,
                                learning_rate=p.learning_rate)
    except CheckFailed as exc:
        raise _during("Creating MLPPolicy(4, 2, hidden_sizes=(20, 20), learning_rate=0.01)", exc) from None

    def sample(batch: np.ndarray) -> np.ndarray:
        return _sample(_probabilities(agent.call("predict_probs", batch), len(batch), n_actions, "predict_probs"), rng)

    curve: list[float] = []
    losses: list[float] = []
    reached = None
    try:
        for it in range(p.max_iterations):
            where = f"In the grader's CEM training, iteration {it + 1}"
            try:
                states, actions, returns = _lockstep_sessions(
                    ctx, envs, episode_seeds(derive_seed(seed, "iteration", it), p.n_sessions), sample, budget)
                curve.append(float(returns.mean()))
                if returns.mean() >= p.target:
                    reached = it + 1
                    break
                elite = returns >= np.percentile(returns, p.percentile)
                elite_states = np.concatenate([states[i] for i in np.flatnonzero(elite)])
                elite_actions = np.concatenate([actions[i] for i in np.flatnonzero(elite)])
                out = _hcall(ctx, "fit_steps", agent.ref, elite_states, elite_actions, p.fit_steps)
                losses.append(round(as_number(out[-1], what="the loss partial_fit returned"), 5))
            except CheckFailed as exc:
                raise _during(where, exc) from None
    except CheckTimeout as exc:
        raise _timeout(ctx, exc, {"batch_mean_return": _round(curve)},
                       "Look for slow code in predict_probs or partial_fit.") from None
    ev = evaluate_policy(greedy_from_probs(lambda o: agent.call("predict_probs", o)), cartpole,
                         derive_seed(seed, "evaluation"), p.eval_episodes, ctx=ctx,
                         who="the greedy policy argmax predict_probs(s)")
    stop = f"reached the target {p.target:g} at iteration {reached}" if reached else \
        f"did not reach the target {p.target:g} in {p.max_iterations} iterations"
    training = {"iterations": len(curve), "reached_target_at": reached, "env_steps": budget.used,
                "batch_mean_return": _round(curve), "last_loss": losses}
    _curve_artifact(
        ctx, f"deep_cem_seed{seed}.png", curve, title=f"Approximate CEM on {cartpole} (seed {seed}): greedy "
        f"evaluation {ev.mean:.1f}", xlabel="CEM iteration (100 sessions)", ylabel="mean session return",
        thresholds=p.thresholds, marker=reached, caption=f"Mean return of the 100 sampled sessions per iteration; "
        f"training {stop}. Dashed lines: the thresholds {list(p.thresholds)} for the greedy policy's mean return "
        f"over {p.eval_episodes} episodes ({ev.mean:.1f}).")
    agent.release()
    return _attempt(ctx, seed, ev, p.thresholds, f"Greedy mean return of your MLP policy (training {stop}), over "
                    f"{p.eval_episodes} episodes", training=training)


def check_deep_cem_cartpole(ctx: CheckContext) -> Partial:
    """Approximate CEM with your ``MLPPolicy`` on CartPole-v1, trained by the grader; greedy evaluation."""
    install_harness(ctx)
    return best_of_attempts(ctx, lambda seed: _deep_cem_attempt(ctx, seed), attempts=DEEP_CEM.attempts)


# ====================================================================== performance: CEM over weights


@dataclass(frozen=True)
class WeightsCemProtocol:
    """CEM over the weights of a linear CartPole policy, ``a = 1 if w[:4] . s + w[4] > 0 else 0``: the grader
    samples the population from ``N(mu, diag(sigma^2))`` and plays one episode per weight vector; the
    student's ``cem_update`` refits ``mu`` and ``sigma`` to the elites."""

    env: str = "cartpole"
    population: int = 100
    elite_frac: float = 0.2
    initial_std: float = 1.0
    target: float = 300.0
    """Training stops at the first iteration whose population averages at least this; mu, the mean of the
    elites, is then far better than the average (about 500 in calibration)."""
    max_iterations: int = 25
    eval_episodes: int = 100
    thresholds: tuple[float, ...] = (100.0, 300.0, 450.0)
    """Mean return of the linear policy with weights ``mu`` over 100 episodes; the maximum is 500."""
    max_env_steps: int = 25 * 100 * 500
    """The protocol's own bound (every episode at CartPole's 500-step limit)."""
    attempts: int = 2


WEIGHTS_CEM = WeightsCemProtocol()


def linear_actions(weights: np.ndarray, observations: np.ndarray) -> np.ndarray:
    """Actions of linear policies: row ``i`` of ``weights`` acts on row ``i`` of ``observations``."""
    weights = np.atleast_2d(weights)
    scores = np.einsum("nd,nd->n", observations, weights[:, :-1]) + weights[:, -1]
    return (scores > 0).astype(np.int64)


def _weights_cem_attempt(ctx: CheckContext, seed: int) -> Attempt:
    p = WEIGHTS_CEM
    ctx.student.seed(seed)
    cartpole = env_id(p.env)
    envs = _env_pool(cartpole, p.population)
    dim = int(envs[0].observation_space.shape[0]) + 1
    rng = np.random.default_rng(derive_seed(seed, "population"))
    budget = StepBudget(ctx, p.max_env_steps)
    mu, sigma = np.zeros(dim), np.full(dim, p.initial_std)
    curve: list[float] = []
    reached = None
    for it in range(p.max_iterations):
        weights = mu + sigma * rng.standard_normal((p.population, dim))
        returns = _linear_rollouts(ctx, envs, episode_seeds(derive_seed(seed, "iteration", it), p.population),
                                   weights, budget)
        curve.append(float(returns.mean()))
        what = f"cem_update(population ({p.population} x {dim}), returns, {p.elite_frac}) at iteration {it + 1}"
        try:
            new_mu, new_sigma = _pair(ctx.student.call("cem_update", weights, returns, p.elite_frac), what)
            new_mu = ctx.expect_shape(new_mu, (dim,), what=f"mu returned by {what}")
            new_sigma = ctx.expect_shape(new_sigma, (dim,), what=f"sigma returned by {what}")
        except CheckFailed as exc:
            raise _during("In the grader's CEM training", exc) from None
        if not (np.isfinite(new_mu).all() and np.isfinite(new_sigma).all()) or (new_sigma < 0).any():
            raise CheckFailed(f"{what} returned mu = {describe(new_mu)}, sigma = {describe(new_sigma)}: both must be "
                              "finite and sigma non-negative.")
        mu, sigma = new_mu, new_sigma
        if returns.mean() >= p.target:
            reached = it + 1
            break
    final_mu = mu.copy()
    ev = evaluate_policy(lambda o: linear_actions(np.repeat(final_mu[None], len(o), 0), o), cartpole,
                         derive_seed(seed, "evaluation"), p.eval_episodes, ctx=ctx, who="the linear policy of mu")
    stop = f"reached the target {p.target:g} at iteration {reached}" if reached else \
        f"did not reach the target {p.target:g} in {p.max_iterations} iterations"
    training = {"iterations": len(curve), "reached_target_at": reached, "env_steps": budget.used,
                "population_mean_return": _round(curve), "final_mu": _round(final_mu, 5),
                "final_sigma": _round(sigma, 5)}
    _curve_artifact(
        ctx, f"weights_cem_seed{seed}.png", curve, title=f"CEM over linear-policy weights on {cartpole} "
        f"(seed {seed}): evaluation of mu {ev.mean:.1f}", xlabel=f"CEM iteration (population {p.population})",
        ylabel="mean population return", thresholds=p.thresholds, marker=reached,
        caption=f"Mean return of the {p.population} sampled weight vectors per iteration; training {stop}. Dashed "
        f"lines: the thresholds {list(p.thresholds)} for the mean return of the policy with weights mu over "
        f"{p.eval_episodes} episodes ({ev.mean:.1f}).")
    return _attempt(ctx, seed, ev, p.thresholds, f"Mean return of the linear policy with your final mu (training "
                    f"{stop}), over {p.eval_episodes} episodes", training=training)


def _linear_rollouts(ctx: CheckContext, envs: list[Any], seeds: Sequence[int], weights: np.ndarray,
                     budget: StepBudget) -> np.ndarray:
    """One episode per weight vector, all in lockstep (the policies are computed in the grader)."""
    obs = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)]).astype(np.float64)
    returns = np.zeros(len(envs))
    active = np.arange(len(envs))
    while active.size:
        ctx.check_time()
        chosen = linear_actions(weights[active], obs[active])
        budget.spend(int(active.size))
        still = []
        for i, a in zip(active, chosen, strict=True):
            obs[i], reward, terminated, truncated, _ = envs[i].step(int(a))
            returns[i] += float(reward)
            if not (terminated or truncated):
                still.append(i)
        active = np.asarray(still, dtype=np.int64)
    return returns


def check_weights_cem_cartpole(ctx: CheckContext) -> Partial:
    """CEM over linear-policy weights on CartPole-v1 with your ``cem_update``; the policy of mu is evaluated."""
    return best_of_attempts(ctx, lambda seed: _weights_cem_attempt(ctx, seed), attempts=WEIGHTS_CEM.attempts)


# ====================================================================== performance: TD learning


@dataclass(frozen=True)
class TdProtocol:
    """Tabular TD training of the student's agent class in the grader's environments.

    ``n_streams`` episodes run side by side in lockstep (one round trip per step serves them all); each
    transition is fed to ``update`` in a fixed order, then ``get_action`` picks the next actions.
    ``epsilon`` is set to ``epsilon * epsilon_decay ** (episodes finished)`` before every choice.
    """

    agent: str
    env: str
    n_actions: int
    n_episodes: int
    alpha: float
    epsilon: float
    epsilon_decay: float
    discount: float
    thresholds: tuple[float, ...]
    max_env_steps: int
    """Environment steps the training may use; a correct agent needs far fewer (see the calibration)."""
    eval_epsilon: float = 0.0
    """Exploration while evaluating (0: greedy); random actions are drawn by the grader."""
    n_streams: int = 10
    eval_episodes: int = 100
    attempts: int = 2


Q_TAXI = TdProtocol(agent="QLearningAgent", env="taxi", n_actions=6, n_episodes=3000, alpha=0.5, epsilon=0.25,
                    epsilon_decay=0.995, discount=0.99, thresholds=(0.0, 5.0, 6.5), max_env_steps=250_000)
"""Q-learning on Taxi: 3000 episodes (1000 leave some start states unlearned); greedy evaluation."""

EV_SARSA_CLIFF = TdProtocol(agent="EVSarsaAgent", env="cliff", n_actions=4, n_episodes=500, alpha=0.25, epsilon=0.2,
                            epsilon_decay=1.0, discount=0.99, thresholds=(-90.0, -70.0, -55.0), max_env_steps=60_000,
                            eval_epsilon=0.2)
"""Expected-value SARSA on CliffWalking (200-step limit): evaluated *with* its exploration (epsilon 0.2).

Greedy play cannot tell EV-SARSA from Q-learning here: both reach the goal, Q-learning by the shorter path
along the cliff edge (-13). The point of EV-SARSA is a policy that stays safe while it explores: with
epsilon = 0.2 its path away from the edge returns about -30 on average, Q-learning's about -100."""


def _td_train(ctx: CheckContext, p: TdProtocol, agent: Any, seed: int, *, budget: StepBudget,
              returns: list[float]) -> None:
    game = env_id(p.env)
    envs = _env_pool(game, p.n_streams)
    space = envs[0].action_space
    obs: list[int | None] = [None] * p.n_streams
    ep_return = [0.0] * p.n_streams
    started = 0

    def start(i: int) -> None:
        nonlocal started
        if started >= p.n_episodes:
            obs[i] = None
            return
        obs[i] = int(envs[i].reset(seed=derive_seed(seed, "episode", started))[0])
        ep_return[i] = 0.0
        started += 1

    for i in range(p.n_streams):
        start(i)
    active = [i for i in range(p.n_streams) if obs[i] is not None]
    chosen = _hcall(ctx, "td_act", agent.ref, [obs[i] for i in active], p.epsilon)
    while active:
        ctx.check_time()
        acts = validate_actions(chosen, space, len(active), who="get_action")
        budget.spend(len(active))
        batch: tuple[list[int], list[int], list[float], list[int]] = ([], [], [], [])
        for i, a in zip(active, acts, strict=True):
            s = obs[i]
            s2, reward, terminated, truncated, _ = envs[i].step(int(a))
            for column, value in zip(batch, (s, int(a), float(reward), int(s2)), strict=True):
                column.append(value)  # type: ignore[attr-defined]
            ep_return[i] += float(reward)
            if terminated or truncated:
                returns.append(ep_return[i])
                start(i)
            else:
                obs[i] = int(s2)
        active = [i for i in range(p.n_streams) if obs[i] is not None]
        epsilon = p.epsilon * p.epsilon_decay ** len(returns)
        chosen = _hcall(ctx, "td_step", agent.ref, *batch, [obs[i] for i in active], epsilon)


def _td_attempt(ctx: CheckContext, p: TdProtocol, seed: int) -> Attempt:
    ctx.student.seed(seed)
    game = env_id(p.env)
    budget = StepBudget(ctx, p.max_env_steps)
    label = f"{p.agent}(alpha={p.alpha}, epsilon={p.epsilon}, discount={p.discount})"
    try:
        agent = _new_agent(ctx, p.agent, alpha=p.alpha, epsilon=p.epsilon, discount=p.discount, n_actions=p.n_actions)
    except CheckFailed as exc:
        raise _during(f"Creating {label}", exc) from None
    returns: list[float] = []
    try:
        _td_train(ctx, p, agent, seed, budget=budget, returns=returns)
    except CheckFailed as exc:
        raise _during(f"In the grader's training of {label}, episode {len(returns) + 1}", exc) from None
    except CheckTimeout as exc:
        raise _timeout(ctx, exc, {"episodes_finished": len(returns), "episode_returns": _round(returns, 1)},
                       f"Training stopped after {len(returns)} of {p.n_episodes} episodes. Episodes that never "
                       "reach the goal run to the 200-step limit; a correct agent needs far fewer steps. Check "
                       "update and get_value.") from None
    explore = np.random.default_rng(derive_seed(seed, "evaluation", "exploration"))
    space = _shared_env(game).action_space

    def act(observations: np.ndarray) -> np.ndarray:
        best = validate_actions(_hcall(ctx, "best_actions", agent.ref, observations.tolist()),
                                space, len(observations), who="get_best_action")
        if p.eval_epsilon <= 0:
            return best
        random_actions = explore.integers(0, p.n_actions, size=len(observations))
        return np.where(explore.random(len(observations)) < p.eval_epsilon, random_actions, best)

    try:
        ev = evaluate_policy(act, game, derive_seed(seed, "evaluation"), p.eval_episodes, ctx=ctx,
                             who="get_best_action")
    except CheckFailed as exc:
        raise _during("Evaluating your trained agent", exc) from None
    mode = "greedy" if p.eval_epsilon <= 0 else f"epsilon-greedy (epsilon {p.eval_epsilon:g}, random actions drawn " \
        "by the grader)"
    training = {"episodes": len(returns), "env_steps": budget.used, "last_100_mean": round(
        float(np.mean(returns[-100:])), 3)}
    smooth = 50 if len(returns) >= 50 else 0
    _curve_artifact(
        ctx, f"{p.agent}_{p.env}_seed{seed}.png", returns,
        title=f"{p.agent} on {game} (seed {seed}): {mode.split(maxsplit=1)[0]} evaluation {ev.mean:.2f}",
        xlabel="training episode", ylabel="episode return", smooth=smooth,
        thresholds=p.thresholds, caption=f"Return of every training episode (exploring with epsilon) and the mean "
        f"of the last 50. Dashed lines: the thresholds {list(p.thresholds)} for the {mode} mean return over "
        f"{p.eval_episodes} episodes after training ({ev.mean:.2f}).")
    agent.release()
    return _attempt(ctx, seed, ev, p.thresholds, f"{mode.capitalize()} mean return of your agent after "
                    f"{p.n_episodes} training episodes, over {p.eval_episodes} episodes", training=training)


def check_qlearning_taxi(ctx: CheckContext) -> Partial:
    """Q-learning on Taxi-v4, 3000 episodes run by the grader with your ``QLearningAgent``; greedy evaluation."""
    install_harness(ctx)
    return best_of_attempts(ctx, lambda seed: _td_attempt(ctx, Q_TAXI, seed), attempts=Q_TAXI.attempts)


def check_ev_sarsa_cliffwalking(ctx: CheckContext) -> Partial:
    """Expected-value SARSA on CliffWalking-v1 with your ``EVSarsaAgent``; evaluated while exploring."""
    install_harness(ctx)
    return best_of_attempts(ctx, lambda seed: _td_attempt(ctx, EV_SARSA_CLIFF, seed),
                            attempts=EV_SARSA_CLIFF.attempts)


PROTOCOLS = {"cem_taxi_training": CEM_TAXI, "deep_cem_cartpole": DEEP_CEM, "weights_cem_cartpole": WEIGHTS_CEM,
             "qlearning_taxi": Q_TAXI, "ev_sarsa_cliffwalking": EV_SARSA_CLIFF}
"""Performance checks (by name in ``assignment.toml``) and their protocols: calibrate.py reports them."""
