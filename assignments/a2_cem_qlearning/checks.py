"""Public checks of Assignment 2 (``a2_cem_qlearning``): the CEM / Q-learning lab.

Students can read and run these (``rlgrade check``). The **unit checks** live here (milliseconds each):
the student's functions on fixed inputs whose expected outputs are written below, and statistical checks
with a stated tolerance. The hidden checks (not shipped) compare the same functions with the reference on
random inputs.

The **performance checks** are declared in ``assignment.toml`` alone (``[checks.training]``): the grader
trains an agent with the student's functions in its own loop, with the framework's protocols
(``grader.checks.rl``: tabular CEM, CEM with an MLP, CEM over weights, tabular TD), and evaluates it on 100
seeded episodes in environments that live in the grader process. Their thresholds come from
``reference_solutions/a2_cem_qlearning/calibrate.py``; the table it produced is in
``docs/calibration/a2_cem_qlearning.md``.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

from grader.checks import CheckContext, CheckFailed, MissingName, as_array, as_number, describe
from grader.checks.rl import TabularModel, env_pool
from grader.envs.make import resolve_env_id
from grader.core.seeding import derive_seed
from grader.core.wire import Ref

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


def _same(actual: Any, expected: Any, atol: float = 1e-9) -> bool:
    a, e = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    return a.shape == e.shape and bool(np.allclose(a, e, rtol=1e-6, atol=atol))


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


def _shared_env(game: str) -> Any:
    return env_pool(game, 1)[0]


TAXI_DELIVERY_ACTIONS = (
    "4444000000000000500033330000000000003000000022220000000002000000222200000000020000004444000000000500"
    "1111000000000000100011110000000000001000000011110000000001000000111100000000010000001111000000000100"
    "1111222200002222120211112222333322221232333311113333222231323333111133330000313033331111333300003130"
    "1111111100001111110111111111111111111111111111111111111111111111111111110000111011111111111100001110"
    "1111111144441111115111111111111111111111111111111111111111111111111111114444111511111111111133331113"
)
"""A deterministic Taxi-v4 policy that delivers the passenger from every start: the action of state ``s`` is
digit ``s``. Stored, not computed here: computing it is value iteration, an answer of assignment 1
(``tests/assignments/test_a2_content.py`` checks that it is still optimal for the installed gymnasium)."""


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
