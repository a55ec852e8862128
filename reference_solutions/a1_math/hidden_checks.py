"""Hidden checks of Assignment 1 (``a1_math``).

Private: they run in the grader process with ``ctx.reference`` set to
``reference.py`` and never reach students. Their messages say which kind of
input failed (and show the input) but never the expected value. Random
inputs come from ``ctx.rng``, which is seeded per check and student, so a
regrade draws the same inputs. The data of questions 1b, 3b and 5 are the
student's own parameters, ``ctx.variant`` (``parameters.py``): the expected
answers are computed from them with the reference.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from grader.checks import CheckContext, CheckFailed, Partial, as_number, describe, expect_close
from grader.core.wire import Opaque

LONG_EPISODE_STEPS = 20_000
LONG_EPISODE_SECONDS = 10.0
"""Budget of ``returns_to_go`` on a long episode: the O(T) recursion needs milliseconds,
a pure-Python O(T^2) double loop about a minute."""

# ----------------------------------------------------------------- input generators


def _rewards(rng: np.random.Generator, max_len: int = 30) -> Any:
    """A random reward sequence, sent as a list or as an array (students must accept both)."""
    rewards = rng.normal(0.0, 2.0, size=int(rng.integers(1, max_len + 1))).round(3)
    return rewards.tolist() if rng.random() < 0.5 else rewards


def _mdp(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random finite MDP ``(P, R)`` with 2 to 6 states and 1 to 4 actions; rows of P are sparse-ish."""
    n_states, n_actions = int(rng.integers(2, 7)), int(rng.integers(1, 5))
    P = rng.dirichlet(np.full(n_states, 0.5), size=(n_states, n_actions))
    R = rng.normal(0.0, 1.0, size=(n_states, n_actions))
    return P, R


def _policy(rng: np.random.Generator, n_states: int, n_actions: int) -> np.ndarray:
    return rng.dirichlet(np.ones(n_actions), size=n_states)


def _pair(value: Any, what: str) -> tuple[Any, Any]:
    if isinstance(value, Opaque) or not isinstance(value, (tuple, list)) or len(value) != 2:
        raise CheckFailed(f"{what} should return a pair (two values), got {describe(value)}.")
    return value[0], value[1]


def _options(ctx: CheckContext) -> set[int]:
    value = ctx.student.get("markov_states")
    if isinstance(value, Opaque) or not isinstance(value, (set, list, tuple)) or not all(
            isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in value):
        raise CheckFailed("markov_states should be a set of option numbers such as {2, 5} "
                          "(the public check q4_format says what is wrong).")
    return {int(v) for v in value}


# ----------------------------------------------------------------- question 1


def check_q1_value_correct(ctx: CheckContext) -> None:
    """``G0_value`` is the discounted return of the student's own robot episode in question 1b."""
    rewards, gamma = ctx.variant["rewards_q1"], ctx.variant["gamma_q1"]
    expected = ctx.reference.discounted_return(rewards, gamma)
    try:
        ctx.expect_close(ctx.student.get("G0_value"), expected, what="G0_value")
    except CheckFailed as exc:
        exc.message += (f" Your episode has the rewards {describe(rewards)} at steps 0 to {len(rewards) - 1} and "
                        f"gamma = {gamma}: G_0 = sum_t gamma^t r_t, with the first reward not discounted.")
        raise


def check_q1_function_random(ctx: CheckContext) -> None:
    """``discounted_return`` agrees with the reference on 25 random episodes."""
    ctx.expect_equivalent("discounted_return", ctx.reference.discounted_return,
                          lambda rng: (_rewards(rng), float(rng.uniform(0.0, 1.0))), n=25)


def check_q1_function_edge_cases(ctx: CheckContext) -> None:
    """``discounted_return`` on an empty episode, a single reward, gamma = 0, gamma = 1 and integer arrays."""
    cases = [([], 0.9), (np.zeros(0), 0.5), ([3.5], 0.5), ([1.0, 2.0, 3.0], 0.0), ([1.0, 2.0, 3.0], 1.0),
             (np.array([1, 0, 0, 4]), 0.5)]
    ctx.expect_equivalent("discounted_return", ctx.reference.discounted_return, cases)


# ----------------------------------------------------------------- question 2


def check_q2_random(ctx: CheckContext) -> None:
    """``returns_to_go`` agrees with the reference on 25 random episodes."""
    ctx.expect_equivalent("returns_to_go", ctx.reference.returns_to_go,
                          lambda rng: (_rewards(rng, 50), float(rng.uniform(0.0, 1.0))), n=25)


def check_q2_edge_cases(ctx: CheckContext) -> None:
    """``returns_to_go`` on an empty episode, a single reward, gamma = 0, gamma = 1 and integer arrays."""
    cases = [([], 0.9), ([2.5], 0.3), ([1.0, -2.0, 3.0], 0.0), ([1.0, -2.0, 3.0], 1.0),
             (np.array([0, 0, 1, 0, 0, 1, 0]), 0.5)]
    ctx.expect_equivalent("returns_to_go", ctx.reference.returns_to_go, cases)


def check_q2_long_episode(ctx: CheckContext) -> Partial | None:
    """``returns_to_go`` is right on a 20000-step episode, and fast (half the points if right but slow)."""
    rewards = ctx.rng.normal(0.0, 1.0, size=LONG_EPISODE_STEPS).round(3)
    start = time.monotonic()
    got = ctx.student.call("returns_to_go", rewards, 0.99)
    elapsed = time.monotonic() - start  # not stored in ctx.details: a regrade must give an identical result
    ctx.expect_close(got, ctx.reference.returns_to_go(rewards, 0.99),
                     what=f"returns_to_go on an episode of {LONG_EPISODE_STEPS} steps")
    if elapsed > LONG_EPISODE_SECONDS:
        return Partial(0.5, f"returns_to_go is right on an episode of {LONG_EPISODE_STEPS} steps but took "
                            f"{elapsed:.1f} s (the budget is {LONG_EPISODE_SECONDS:.0f} s): compute all the "
                            "returns in one backward pass with G_t = r_t + gamma * G_{t+1}.")
    return None


# ----------------------------------------------------------------- question 3


def check_q3_function_random(ctx: CheckContext) -> None:
    """``infinite_constant_return`` agrees with the reference on 25 random (r, gamma)."""
    ctx.expect_equivalent("infinite_constant_return", ctx.reference.infinite_constant_return,
                          lambda rng: (float(rng.uniform(-10, 10)), float(rng.uniform(0.0, 0.999))), n=25)


def check_q3_edge_cases(ctx: CheckContext) -> None:
    """``infinite_constant_return`` for r = 0, gamma = 0 (only the first reward counts) and gamma near 1."""
    cases = [(0.0, 0.5), (3.0, 0.0), (-2.0, 0.0), (1.0, 0.999), (4, 0.5)]
    ctx.expect_equivalent("infinite_constant_return", ctx.reference.infinite_constant_return, cases)


def check_q3_steps_correct(ctx: CheckContext) -> None:
    """``steps_to_99_percent`` is the smallest T whose truncated return reaches 99% of the infinite one."""
    expected = ctx.reference.steps_to_fraction(ctx.variant["gamma_q3"], ctx.reference.Q3_FRACTION)
    got = as_number(ctx.student.get("steps_to_99_percent"), what="steps_to_99_percent")
    if got != expected:
        raise CheckFailed(f"steps_to_99_percent = {describe(got)} is not the expected answer. The first T rewards "
                          "r_0, ..., r_{T-1} sum to r (1 - gamma^T) / (1 - gamma): find the smallest integer T "
                          f"with 1 - gamma^T >= 0.99 for your gamma_q3 = {ctx.variant['gamma_q3']}, and check it by "
                          "summing numerically.")


# ----------------------------------------------------------------- question 4


def check_q4_maze(ctx: CheckContext) -> None:
    """``markov_states`` picks exactly the Markov ones among the maze's options 1 to 4."""
    maze = ctx.reference.MAZE_OPTIONS
    if _options(ctx) & maze != ctx.reference.MARKOV_STATES & maze:
        raise CheckFailed("Your choice among the maze options 1 to 4 is not right. For each one ask: given this "
                          "state and the action, can anything that happened earlier change what happens next "
                          "(think of the agent standing in front of the door)?")


def check_q4_pong(ctx: CheckContext) -> None:
    """``markov_states`` picks exactly the Markov ones among the Pong options 5 and 6."""
    pong = ctx.reference.PONG_OPTIONS
    if _options(ctx) & pong != ctx.reference.MARKOV_STATES & pong:
        raise CheckFailed("Your choice among the Pong options 5 and 6 is not right. Ask whether the state tells "
                          "where the ball will be at the next step.")


# ----------------------------------------------------------------- question 5


def check_q5_value_correct(ctx: CheckContext) -> None:
    """``V_pi`` is the value of the policy ``pi`` of the student's own cleaning robot."""
    P, R, pi, gamma = ctx.reference.robot_mdp(ctx.variant)
    ctx.expect_close(ctx.student.get("V_pi"), ctx.reference.policy_evaluation(P, R, pi, gamma), what="V_pi")


def check_q5_function_random(ctx: CheckContext) -> None:
    """``policy_evaluation`` agrees with the reference on 20 random MDPs and policies."""
    def case(rng: np.random.Generator) -> tuple[Any, ...]:
        P, R = _mdp(rng)
        return P, R, _policy(rng, *R.shape), float(rng.uniform(0.0, 0.95))

    ctx.expect_equivalent("policy_evaluation", ctx.reference.policy_evaluation, case, n=20, rtol=1e-6, atol=1e-8)


def check_q5_function_edge_cases(ctx: CheckContext) -> None:
    """``policy_evaluation`` with gamma = 0, gamma = 0.999 (a long horizon), a one-state MDP and integer arrays."""
    P, R = _mdp(ctx.rng)
    policy = _policy(ctx.rng, *R.shape)
    deterministic = np.eye(R.shape[1], dtype=np.int64)[ctx.rng.integers(0, R.shape[1], size=R.shape[0])]
    cases = [
        (P, R, policy, 0.0),
        (P, R, policy, 0.999),
        (np.ones((1, 2, 1)), np.array([[1.0, 3.0]]), np.array([[0.25, 0.75]]), 0.5),
        (P, np.round(R * 3).astype(np.int64), deterministic, 0.9),
    ]
    ctx.expect_equivalent("policy_evaluation", ctx.reference.policy_evaluation, cases, rtol=1e-6, atol=1e-8)


# ----------------------------------------------------------------- question 6


def _value_iteration_cases(rng: np.random.Generator, n: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    return [(*_mdp(rng), float(rng.uniform(0.5, 0.95))) for _ in range(n)]


def _vi_tolerance(gamma: float, tol: float) -> float:
    """How far value iteration stopped at ``tol`` may be from V* (with a margin for other stopping rules)."""
    return 10.0 * tol / (1.0 - gamma) + 1e-9


def check_q6_values_random(ctx: CheckContext) -> None:
    """``value_iteration`` finds V* (within its tolerance) on 15 random MDPs."""
    tol = 1e-9
    for i, (P, R, gamma) in enumerate(_value_iteration_cases(ctx.rng, 15), 1):
        ctx.check_time()
        what = f"V_star of value_iteration on random MDP {i} of 15 ({R.shape[0]} states, {R.shape[1]} actions)"
        values, _ = _pair(ctx.student.call("value_iteration", P, R, gamma, tol), what)
        expect_close(values, ctx.reference.optimal_values(P, R, gamma), what=what, rtol=0.0,
                     atol=_vi_tolerance(gamma, tol), reveal=False)


def _delayed_reward_chain() -> tuple[np.ndarray, np.ndarray, float]:
    """Three states in a row; the big reward is at the end, and the first step towards it pays nothing.

    Greedy for the immediate reward stays in state 0 forever (V = 10); walking on is worth 24.3. Random
    small MDPs alone would let that usual mistake through for some students' seeds: often the myopic
    policy happens to be optimal on all of them.
    """
    P, R = np.zeros((3, 2, 3)), np.zeros((3, 2))
    P[0, 0, 0], R[0, 0] = 1.0, 1.0  # stay: a small reward
    P[0, 1, 1] = 1.0                # walk on: nothing yet
    P[1, 0, 0], R[1, 0] = 1.0, 0.5  # back
    P[1, 1, 2] = 1.0                # walk on
    P[2, 0, 2], R[2, 0] = 1.0, 3.0  # the big reward, forever
    P[2, 1, 0] = 1.0
    return P, R, 0.9


def check_q6_policy_optimal(ctx: CheckContext) -> None:
    """The greedy policy of ``value_iteration`` is optimal on a delayed-reward chain and 15 random MDPs.

    Any optimal action counts.
    """
    tol = 1e-9
    for i, (P, R, gamma) in enumerate([_delayed_reward_chain(), *_value_iteration_cases(ctx.rng, 15)]):
        ctx.check_time()
        n_states, n_actions = R.shape
        what = (f"greedy_policy of value_iteration on random MDP {i} of 15 ({n_states} states, {n_actions} actions)"
                if i else "greedy_policy of value_iteration on a chain whose big reward comes after a step that "
                          "pays nothing")
        _, policy = _pair(ctx.student.call("value_iteration", P, R, gamma, tol), what)
        _expect_optimal(ctx, policy, (P, R, gamma), what)


def _expect_optimal(ctx: CheckContext, policy: Any, mdp: tuple[np.ndarray, np.ndarray, float], what: str) -> None:
    """Fail unless ``policy`` takes an optimal action (by the exact Q*) in every state of ``mdp = (P, R, gamma)``."""
    P, R, gamma = mdp
    n_states, n_actions = R.shape
    actions = ctx.expect_shape(policy, (n_states,), what=what)
    if (actions != np.round(actions)).any() or (actions < 0).any() or (actions >= n_actions).any():
        raise CheckFailed(f"{what} should hold one action index in 0..{n_actions - 1} per state, "
                          f"got {describe(policy)}.")
    values = ctx.reference.optimal_values(P, R, gamma)
    q = ctx.reference.q_values(P, R, values, gamma)
    chosen = q[np.arange(n_states), actions.astype(int)]
    bad = np.flatnonzero(chosen < q.max(axis=1) - 1e-6 * (1.0 + np.abs(values)))
    if bad.size:
        raise CheckFailed(f"{what}: the action in state {int(bad[0])} is not optimal. The greedy policy takes "
                          "argmax_a of R(s, a) + gamma * sum_s' P(s, a, s') V(s') (the one-step look-ahead).")


def check_q6_edge_cases(ctx: CheckContext) -> None:
    """``value_iteration`` with gamma = 0, with a single action, and on the student's own cleaning robot."""
    random_P, random_R = _mdp(ctx.rng)
    robot_P, robot_R, _, robot_gamma = ctx.reference.robot_mdp(ctx.variant)
    cases = (("gamma = 0", (random_P, random_R, 0.0)),
             ("an MDP with a single action", (random_P[:, :1], random_R[:, :1], 0.8)),
             ("the cleaning robot", (robot_P, robot_R, robot_gamma)))
    tol = 1e-9
    for label, (P, R, gamma) in cases:
        ctx.check_time()
        what = f"value_iteration with {label}"
        values, policy = _pair(ctx.student.call("value_iteration", P, R, gamma, tol), what)
        expect_close(values, ctx.reference.optimal_values(P, R, gamma), what=f"V_star of {what}", rtol=0.0,
                     atol=_vi_tolerance(gamma, tol), reveal=False)
        _expect_optimal(ctx, policy, (P, R, gamma), f"greedy_policy of {what}")


# ----------------------------------------------------------------- question 7


def check_q7_random(ctx: CheckContext) -> None:
    """``tabular_cem_update`` agrees with the reference on 20 random sets of elite pairs."""
    def case(rng: np.random.Generator) -> tuple[Any, ...]:
        n_states, n_actions, n_pairs = int(rng.integers(1, 11)), int(rng.integers(1, 7)), int(rng.integers(1, 41))
        states = rng.integers(0, n_states, size=n_pairs)
        actions = rng.integers(0, n_actions, size=n_pairs)
        if rng.random() < 0.5:
            return states.tolist(), actions.tolist(), n_states, n_actions
        return states, actions, n_states, n_actions

    ctx.expect_equivalent("tabular_cem_update", ctx.reference.tabular_cem_update, case, n=20)


def check_q7_unvisited_uniform(ctx: CheckContext) -> None:
    """``tabular_cem_update`` keeps unvisited states uniform, also when there are no elite pairs at all."""
    cases = [([1, 4, 4, 1, 4], [3, 0, 0, 2, 1], 6, 4), ([], [], 3, 5), ([2], [0], 3, 3)]
    ctx.expect_equivalent("tabular_cem_update", ctx.reference.tabular_cem_update, cases)


# ----------------------------------------------------------------- question 8


def _compare_gaussian(actual: Any, expected: tuple[np.ndarray, np.ndarray], what: str) -> None:
    mean, std = _pair(actual, what)
    expect_close(mean, expected[0], what=f"the mean of {what}", reveal=False)
    expect_close(std, expected[1], what=f"the std of {what}", reveal=False)


def check_q8_random(ctx: CheckContext) -> None:
    """``gaussian_cem_update`` agrees with the reference on 20 random elite sets."""
    def case(rng: np.random.Generator) -> np.ndarray:
        n, d = int(rng.integers(2, 31)), int(rng.integers(1, 7))
        return rng.normal(rng.normal(0, 5, size=d), rng.uniform(0.1, 3, size=d), size=(n, d))

    ctx.expect_equivalent("gaussian_cem_update", ctx.reference.gaussian_cem_update, case, n=20,
                          compare=_compare_gaussian)


def check_q8_single_elite(ctx: CheckContext) -> None:
    """With a single elite the maximum-likelihood std is 0 (not NaN)."""
    cases = [np.array([[1.5, -2.0, 0.0]])]
    ctx.expect_equivalent("gaussian_cem_update", ctx.reference.gaussian_cem_update, cases,
                          compare=_compare_gaussian)


def _cross_entropy(elites: np.ndarray, mean: np.ndarray, std: np.ndarray) -> float:
    """``-(1/M) sum_i log N(x_i; mean, diag(std^2))`` without the constant ``log(2 pi) / 2`` per dimension."""
    return float(np.sum(np.mean((elites - mean) ** 2, axis=0) / (2 * std**2) + np.log(std)))


def check_q8_is_minimiser(ctx: CheckContext) -> None:
    """The returned (mean, std) minimise the cross-entropy to the elites: nudging any of them makes it larger."""
    nudge = 0.01
    for i in range(1, 11):
        ctx.check_time()
        n, d = int(ctx.rng.integers(3, 11)), int(ctx.rng.integers(1, 4))
        elites = ctx.rng.normal(ctx.rng.normal(0, 3, size=d), ctx.rng.uniform(0.5, 2.0, size=d), size=(n, d))
        what = f"gaussian_cem_update on random elite set {i} of 10 ({n} elites, d = {d})"
        mean, std = _pair(ctx.student.call("gaussian_cem_update", elites), what)
        mean = ctx.expect_shape(mean, (d,), what=f"the mean of {what}")
        std = ctx.expect_shape(std, (d,), what=f"the std of {what}")
        if not (std > 0).all():
            raise CheckFailed(f"the std of {what} is {describe(std)}: it should be positive, the elites differ.")
        base = _cross_entropy(elites, mean, std)
        for j in range(d):
            for label, dm, fs in (("mean", nudge, 1.0), ("mean", -nudge, 1.0), ("std", 0.0, 1 + nudge),
                                  ("std", 0.0, 1 - nudge)):
                m2, s2 = mean.copy(), std.copy()
                m2[j] += dm * std[j]
                s2[j] *= fs
                if _cross_entropy(elites, m2, s2) < base - 1e-12:
                    raise CheckFailed(
                        f"{what}: changing the {label} of dimension {j} by 1% lowers the cross-entropy "
                        "-(1/M) sum log q(x), so your parameters do not minimise it. Set its derivatives with "
                        "respect to mu_j and sigma_j to zero.\n  input: " + describe(elites))


# ----------------------------------------------------------------- question 9


def _log_softmax(logits: np.ndarray) -> np.ndarray:
    z = logits - logits.max()
    return z - np.log(np.exp(z).sum())


def _finite_difference_grad(logits: np.ndarray, a: int, h: float = 1e-5) -> np.ndarray:
    """Central differences of ``log softmax(logits)[a]``: independent of any closed form."""
    grad = np.zeros_like(logits)
    for j in range(logits.size):
        step = np.zeros_like(logits)
        step[j] = h
        grad[j] = (_log_softmax(logits + step)[a] - _log_softmax(logits - step)[a]) / (2 * h)
    return grad


def check_q9_finite_differences(ctx: CheckContext) -> None:
    """``grad_log_softmax`` matches finite differences of log pi(a) on 20 random logit vectors."""
    for i in range(1, 21):
        ctx.check_time()
        k = int(ctx.rng.integers(2, 9))
        logits = ctx.rng.normal(0.0, 3.0, size=k)
        a = int(ctx.rng.integers(0, k))
        got = ctx.student.call("grad_log_softmax", logits.copy(), a)
        what = f"grad_log_softmax on random input {i} of 20"
        try:
            expect_close(got, _finite_difference_grad(logits, a), what=what, rtol=1e-5, atol=1e-6, reveal=False)
        except CheckFailed as exc:
            exc.message += (f"\n  input: logits={describe(logits)}, a={a}\n  It does not match the finite "
                            "differences (log pi(a; logits + h e_j) - log pi(a; logits - h e_j)) / 2h.")
            raise


def check_q9_large_logits(ctx: CheckContext) -> None:
    """``grad_log_softmax`` stays finite and right for logits in the hundreds (exp would overflow)."""
    cases = [(np.array([1000.0, 999.0, 0.0]), 1), (np.array([-1000.0, -1001.0, -1002.0]), 2),
             (np.array([800.0, 0.0]), 0)]
    try:
        ctx.expect_equivalent("grad_log_softmax", ctx.reference.grad_log_softmax, cases, atol=1e-9)
    except CheckFailed as exc:
        exc.message += ("\n  Hint: np.exp(1000) overflows; softmax(logits) = softmax(logits - max(logits)), "
                        "so subtract the largest logit before exponentiating.")
        raise


def check_q9_properties(ctx: CheckContext) -> None:
    """The gradient sums to 0, is positive for the chosen action and negative for the others."""
    for i in range(1, 11):
        ctx.check_time()
        k = int(ctx.rng.integers(2, 7))
        logits = ctx.rng.normal(0.0, 2.0, size=k)
        a = int(ctx.rng.integers(0, k))
        grad = ctx.expect_shape(ctx.student.call("grad_log_softmax", logits, a), (k,),
                                what=f"grad_log_softmax on random input {i} of 10")
        others = np.delete(grad, a)
        if abs(grad.sum()) > 1e-8 or not 0 < grad[a] < 1 or not ((others < 0) & (others > -1)).all():
            raise CheckFailed(f"grad_log_softmax(logits={describe(logits)}, a={a}) = {describe(grad)}: the gradient "
                              "of log pi(a) should sum to 0 (probabilities sum to 1), lie in (0, 1) for the chosen "
                              "action (raising its logit makes it likelier) and in (-1, 0) for the others.")


# ----------------------------------------------------------------- question 10


def check_q10_random(ctx: CheckContext) -> None:
    """``reinforce_bandit_estimate`` agrees with the reference on 20 random batches of bandit samples."""
    def case(rng: np.random.Generator) -> tuple[Any, ...]:
        k, n = int(rng.integers(2, 7)), int(rng.integers(2, 51))
        logits = rng.normal(0.0, 1.5, size=k)
        z = np.exp(logits - logits.max())
        actions = rng.choice(k, size=n, p=z / z.sum())
        rewards = rng.normal(rng.normal(0, 2, size=k)[actions], 1.0)
        return logits, actions.tolist(), rewards.tolist()

    ctx.expect_equivalent("reinforce_bandit_estimate", ctx.reference.reinforce_bandit_estimate, case, n=20)


def check_q10_edge_cases(ctx: CheckContext) -> None:
    """``reinforce_bandit_estimate`` with one sample, all-zero rewards, large logits and array inputs."""
    cases = [
        (np.array([0.3, -0.2, 1.0]), [2], [1.5]),
        (np.array([0.3, -0.2, 1.0]), [0, 1, 2, 2], [0.0, 0.0, 0.0, 0.0]),
        (np.array([800.0, 0.0, -800.0]), [0, 0, 1], [1.0, 2.0, -1.0]),
        (np.array([1.0, 2.0]), np.array([1, 0, 1, 1]), np.array([1.0, -1.0, 0.5, 2.0])),
    ]
    ctx.expect_equivalent("reinforce_bandit_estimate", ctx.reference.reinforce_bandit_estimate, cases)
