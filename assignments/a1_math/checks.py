"""Public checks of Assignment 1 (``a1_math``).

Students can read and run these. Each one tries a small case whose answer is
stated in the message when it fails, and recognises the usual mistakes to say
where to look. The hidden checks (not shipped) try many more inputs.

Every function takes a :class:`~grader.checks.CheckContext`; ``assignment.toml``
gives its points. A check passes by returning, and fails by raising
:class:`~grader.checks.CheckFailed`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from grader.checks import CheckContext, CheckFailed, StudentCodeError, as_array, as_number, describe
from grader.core.wire import Opaque

# ----------------------------------------------------------------- helpers


def _same(actual: np.ndarray | float, expected: Any, rtol: float = 1e-6, atol: float = 1e-9) -> bool:
    """True when ``actual`` has the shape of ``expected`` and equals it within tolerance."""
    a, e = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    return a.shape == e.shape and bool(np.allclose(a, e, rtol=rtol, atol=atol))


def _first_hint(actual: np.ndarray | float, candidates: Sequence[tuple[Any, str]]) -> str:
    """The explanation attached to the first known wrong answer that ``actual`` matches, if any."""
    for wrong, hint in candidates:
        if _same(actual, wrong):
            return " " + hint
    return ""


def _pair(value: Any, what: str) -> tuple[Any, Any]:
    """Unpack a returned ``(first, second)`` pair, with a clear message when it is something else."""
    if isinstance(value, Opaque) or not isinstance(value, (tuple, list)) or len(value) != 2:
        raise CheckFailed(f"{what} should return a pair (two values, e.g. `return a, b`), got {describe(value)}.")
    return value[0], value[1]


def _int_options(value: Any, name: str) -> set[int]:
    if isinstance(value, Opaque) or not isinstance(value, (set, list, tuple)):
        raise CheckFailed(f"`{name}` should be a set of option numbers such as {{2, 5}}, got {describe(value)}.")
    options: set[int] = set()
    for item in value:
        if isinstance(item, (bool, np.bool_)) or not isinstance(item, (int, np.integer)):
            raise CheckFailed(f"`{name}` should hold option numbers (ints such as 2), but it holds {describe(item)}.")
        options.add(int(item))
    if len(options) != len(value):
        raise CheckFailed(f"`{name}` lists an option twice: {describe(value)}.")
    return options


# ----------------------------------------------------------------- question 1


def check_q1_value_is_number(ctx: CheckContext) -> None:
    """``G0_value`` is a single real number."""
    as_number(ctx.student.get("G0_value"), what="G0_value")


def _return_hints(rewards: Sequence[float], gamma: float) -> list[tuple[float, str]]:
    r = np.asarray(rewards, dtype=float)
    t = np.arange(r.size)
    return [
        (float(np.sum(gamma ** (t + 1) * r)),
         "Did you start the discount at gamma^0? The first reward r_0 is not discounted."),
        (float(np.sum(gamma ** (r.size - 1 - t) * r)),
         "The discount gamma^t grows with the step t counted from the start of the episode; "
         "it looks like you counted from the end."),
        (float(np.sum(r)), "It looks like gamma was not applied: reward r_t is multiplied by gamma^t."),
    ]


def check_q1_function_simple(ctx: CheckContext) -> None:
    """``discounted_return`` on three small episodes."""
    cases = [([1.0, 1.0], 0.5, 1.5), ([1.0, 2.0, 3.0], 0.9, 5.23), ([5.0], 0.9, 5.0)]
    for rewards, gamma, expected in cases:
        what = f"discounted_return({rewards}, {gamma})"
        got = as_number(ctx.student.call("discounted_return", rewards, gamma), what=what)
        if not _same(got, expected):
            hint = _first_hint(got, _return_hints(rewards, gamma))
            raise CheckFailed(f"{what}: expected {expected}, got {describe(got)}.{hint}")


# ----------------------------------------------------------------- question 2


def check_q2_course_example(ctx: CheckContext) -> None:
    """``returns_to_go([0, 0, 1, 0, 0, 1, 0], 0.9)``: the example of the course's REINFORCE lab."""
    rewards = [0, 0, 1, 0, 0, 1, 0]
    expected = np.array([1.40049, 1.5561, 1.729, 0.81, 0.9, 1.0, 0.0])
    what = "returns_to_go([0, 0, 1, 0, 0, 1, 0], 0.9)"
    raw = ctx.student.call("returns_to_go", rewards, 0.9)
    got = as_array(raw, what=what)
    if got.shape != expected.shape:
        raise CheckFailed(f"{what} should return one return per step, an array of shape {expected.shape}; "
                          f"got shape {got.shape}.")
    if _same(got, expected):
        return
    if isinstance(raw, np.ndarray) and raw.dtype.kind in "biu":
        hint = (" Your array holds integers, so the returns were truncated: an array made with "
                "np.zeros_like(rewards) takes the integer dtype of the rewards. Use np.zeros(len(rewards)).")
    else:
        hint = _first_hint(got, [
            (expected[::-1], "Your values are in reverse order: reverse the list you built backwards."),
            (expected - np.array(rewards),
             "G_t includes the reward r_t of step t itself: G_t = r_t + gamma * G_{t+1}."),
            (np.cumsum(np.array(rewards)[::-1])[::-1], "It looks like gamma was not applied."),
        ]) or " Use G_t = r_t + gamma * G_{t+1}, starting from the last step with G_T = 0."
    raise CheckFailed(f"{what}: expected {describe(expected)}, got {describe(got)}.{hint}")


# ----------------------------------------------------------------- question 3


def check_q3_function_simple(ctx: CheckContext) -> None:
    """``infinite_constant_return`` on three simple cases."""
    for r, gamma, expected in ((1.0, 0.5, 2.0), (2.0, 0.9, 20.0), (-1.0, 0.0, -1.0)):
        what = f"infinite_constant_return({r}, {gamma})"
        got = as_number(ctx.student.call("infinite_constant_return", r, gamma), what=what)
        if not _same(got, expected):
            hint = _first_hint(got, [
                (r * gamma / (1 - gamma), "The series starts with r itself (gamma^0 r), not with gamma r."),
                (1 / (1 - gamma), "Multiply the geometric series by the reward r."),
            ])
            raise CheckFailed(f"{what}: expected {expected}, got {describe(got)}.{hint}")


def check_q3_diverges(ctx: CheckContext) -> None:
    """``infinite_constant_return`` raises ``ValueError`` when the series diverges (gamma >= 1)."""
    for gamma in (1.0, 1.5):
        what = f"infinite_constant_return(1.0, {gamma})"
        try:
            got = ctx.student.call("infinite_constant_return", 1.0, gamma)
        except StudentCodeError as exc:
            if exc.ename == "ValueError":
                continue
            raise CheckFailed(f"{what} raised {exc.ename}; it should raise ValueError. Test gamma before "
                              "dividing, e.g. `if not 0 <= gamma < 1: raise ValueError(...)`.") from None
        raise CheckFailed(f"{what} returned {describe(got)}: for gamma >= 1 the series r + gamma r + ... "
                          "diverges, so the function should raise ValueError.")


def check_q3_steps_is_int(ctx: CheckContext) -> None:
    """``steps_to_99_percent`` is a positive whole number."""
    value = ctx.student.get("steps_to_99_percent")
    number = as_number(value, what="steps_to_99_percent")
    if number != int(number) or number < 1:
        raise CheckFailed(f"steps_to_99_percent should be a positive whole number of steps, got {describe(value)}. "
                          "Round up: the smallest T that reaches 99% is an integer.")


# ----------------------------------------------------------------- question 4


def check_q4_format(ctx: CheckContext) -> None:
    """``markov_states`` is a set of option numbers between 1 and 6."""
    options = _int_options(ctx.student.get("markov_states"), "markov_states")
    unknown = sorted(o for o in options if not 1 <= o <= 6)
    if unknown:
        raise CheckFailed(f"markov_states holds {unknown}, but the options are numbered 1 to 6.")


# ----------------------------------------------------------------- question 5


def check_q5_value_shape(ctx: CheckContext) -> None:
    """``V_pi`` holds one finite value per state of the robot (shape (3,))."""
    values = ctx.expect_shape(ctx.student.get("V_pi"), (3,), what="V_pi")
    if not np.isfinite(values).all():
        raise CheckFailed(f"V_pi should hold finite values, got {describe(values)}.")


def check_q5_function_simple(ctx: CheckContext) -> None:
    """``policy_evaluation`` on a one-state MDP and on a two-state chain."""
    # Expected values and the values of the usual mistake (P_pi transposed) are stored, not computed: the
    # public checks ship to students and must not hold the method.
    one = (np.ones((1, 1, 1)), np.array([[1.0]]), np.array([[1.0]]), 0.5, np.array([2.0]), np.array([2.0]),
           "a single state that gives reward 1 forever, gamma = 0.5")
    # State 1 is absorbing and pays 1 per step; in state 0, action 0 stays and action 1 moves to state 1.
    P = np.zeros((2, 2, 2))
    P[0, 0, 0] = P[0, 1, 1] = P[1, 0, 1] = P[1, 1, 1] = 1.0
    R = np.array([[0.0, 0.0], [1.0, 1.0]])
    policy = np.array([[0.5, 0.5], [0.5, 0.5]])
    two = (P, R, policy, 0.5, np.array([2.0 / 3.0, 2.0]), np.array([0.0, 2.0]),
           "a two-state chain: state 1 pays 1 per step forever, state 0 moves there with probability 1/2")
    for P, R, policy, gamma, expected, transposed, story in (one, two):
        what = f"policy_evaluation on {story}"
        got = ctx.expect_shape(ctx.student.call("policy_evaluation", P, R, policy, gamma), expected.shape, what=what)
        if not _same(got, expected):
            hint = _first_hint(got, [(
                transposed,
                "P_pi(s, s') = sum_a pi(a|s) P(s, a, s') has the current state s as its row: check your "
                "einsum indices or transposes.")]) or " V_pi must satisfy V_pi = R_pi + gamma * P_pi @ V_pi."
            raise CheckFailed(f"{what}: expected {describe(expected)}, got {describe(got)}.{hint}")


# ----------------------------------------------------------------- question 6


def check_q6_simple(ctx: CheckContext) -> None:
    """``value_iteration`` on a two-state MDP where waiting for the bigger reward pays off."""
    # State 0: action 0 stays and pays 1, action 1 moves to state 1 and pays 0.
    # State 1: action 0 stays and pays 2, action 1 moves to state 0 and pays 0.
    P = np.zeros((2, 2, 2))
    P[0, 0, 0] = P[0, 1, 1] = P[1, 0, 1] = P[1, 1, 0] = 1.0
    R = np.array([[1.0, 0.0], [2.0, 0.0]])
    what = "value_iteration on the two-state MDP (gamma = 0.9, tol = 1e-10)"
    values, policy = _pair(ctx.student.call("value_iteration", P, R, 0.9, 1e-10), what)
    expected_v = np.array([18.0, 20.0])
    got_v = ctx.expect_shape(values, (2,), what=f"V_star of {what}")
    if not _same(got_v, expected_v, atol=1e-6):
        raise CheckFailed(f"V_star of {what}: expected {describe(expected_v)}, got {describe(got_v)}. "
                          "Staying in state 1 forever is worth 2 / (1 - 0.9) = 20; from state 0 the best is to "
                          "move there: 0 + 0.9 * 20 = 18. Use "
                          "V(s) = max_a (R(s, a) + gamma * sum_s' P(s, a, s') V(s')).")
    if isinstance(policy, Opaque) or not isinstance(policy, np.ndarray | list | tuple):
        raise CheckFailed(f"greedy_policy of {what} should be an integer array, got {describe(policy)}.")
    arr = np.asarray(policy)
    if arr.shape != (2,) or arr.dtype.kind not in "iu":
        raise CheckFailed(f"greedy_policy of {what} should be an integer array of shape (2,), got {describe(policy)} "
                          f"(dtype {arr.dtype}). np.argmax returns integers; use .astype(int) otherwise.")
    if arr.tolist() != [1, 0]:
        hint = _first_hint(arr, [
            ([0, 0], "That is greedy for the immediate reward only: take argmax_a of "
                     "R(s, a) + gamma * sum_s' P(s, a, s') V(s'), the one-step look-ahead."),
            ([0, 1], "That is the worst action in each state: use argmax, not argmin."),
        ])
        raise CheckFailed(f"greedy_policy of {what}: expected [1, 0], got {describe(policy)}.{hint}")


# ----------------------------------------------------------------- question 7


def check_q7_simple(ctx: CheckContext) -> None:
    """``tabular_cem_update`` on the question's example (the student's own: ``ctx.variant``), with an unvisited state.

    The example, its result and the elite counts (for the hints) are stored in the student's parameters.
    """
    v = ctx.variant
    states, actions, n_states, n_actions = v["q7_states"], v["q7_actions"], v["q7_n_states"], v["q7_n_actions"]
    expected, counts = np.array(v["q7_policy"]), np.array(v["q7_counts"])
    what = f"tabular_cem_update({states}, {actions}, {n_states}, {n_actions})"
    got = ctx.expect_shape(ctx.student.call("tabular_cem_update", states, actions, n_states, n_actions),
                           (n_states, n_actions), what=what)
    if _same(got, expected):
        return
    unvisited = [s for s in range(n_states) if counts[s].sum() == 0]
    hint = _first_hint(got, [
        (counts, "These are counts: divide each row by the number of elite pairs in that state."),
        (np.where(counts.sum(axis=1, keepdims=True) > 0, expected, 0.0),
         f"State {unvisited[0]} appears in no elite pair: its row should stay uniform, 1 / n_actions."),
        (counts / len(states), "Normalise per state (each row sums to 1), not by the total number of pairs."),
    ])
    raise CheckFailed(f"{what}: expected {describe(expected)}, got {describe(got)}.{hint}")


def check_q7_rows_are_distributions(ctx: CheckContext) -> None:
    """On random elites, ``tabular_cem_update`` returns non-negative rows that sum to 1."""
    n_states, n_actions, n_pairs = 6, 4, 15
    states = ctx.rng.integers(0, n_states - 1, size=n_pairs).tolist()  # the last state is never visited
    actions = ctx.rng.integers(0, n_actions, size=n_pairs).tolist()
    what = f"tabular_cem_update({states}, {actions}, {n_states}, {n_actions})"
    got = ctx.expect_shape(ctx.student.call("tabular_cem_update", states, actions, n_states, n_actions),
                           (n_states, n_actions), what=what)
    if (got < 0).any() or not np.allclose(got.sum(axis=1), 1.0):
        raise CheckFailed(f"{what}: every row of the policy must be a probability distribution (entries >= 0 "
                          f"that sum to 1); your row sums are {describe(got.sum(axis=1))}.")


# ----------------------------------------------------------------- question 8


def check_q8_simple(ctx: CheckContext) -> None:
    """``gaussian_cem_update`` on three elites in two dimensions."""
    elites = np.array([[0.0, 1.0], [2.0, 1.0], [4.0, 1.0]])
    what = "gaussian_cem_update([[0, 1], [2, 1], [4, 1]])"
    mean, std = _pair(ctx.student.call("gaussian_cem_update", elites), what)
    expected_mean, expected_std = np.array([2.0, 1.0]), np.array([np.sqrt(8 / 3), 0.0])
    got_mean = ctx.expect_shape(mean, (2,), what=f"the mean of {what} (one entry per dimension)")
    got_std = ctx.expect_shape(std, (2,), what=f"the std of {what} (one entry per dimension)")
    if not _same(got_mean, expected_mean):
        raise CheckFailed(f"the mean of {what}: expected {describe(expected_mean)}, got {describe(got_mean)}. "
                          "Average over the elites, i.e. over axis 0.")
    if not _same(got_std, expected_std):
        hint = _first_hint(got_std, [
            (np.array([2.0, 0.0]), "That is the std with ddof=1 (dividing by M - 1). The minimiser of the "
                                   "cross-entropy is the maximum-likelihood estimate, which divides by M (ddof=0)."),
            (np.array([8 / 3, 0.0]), "That is the variance: return its square root, the standard deviation."),
        ])
        raise CheckFailed(f"the std of {what}: expected {describe(expected_std)}, got {describe(got_std)}.{hint}")


# ----------------------------------------------------------------- question 9


Q9_CASES = [
    # (logits, a, softmax(logits), the gradient onehot(a) - softmax(logits))
    ([0.0, 0.0, 0.0], 0, [1 / 3, 1 / 3, 1 / 3], [2 / 3, -1 / 3, -1 / 3]),
    ([1.0, 2.0, 3.0], 2, [0.09003057317038046, 0.24472847105479764, 0.6652409557748218],
     [-0.09003057317038046, -0.24472847105479764, 0.3347590442251782]),
]
"""Stored values (not computed here: the public checks must not hold the method)."""


def check_q9_simple(ctx: CheckContext) -> None:
    """``grad_log_softmax`` on equal logits and on logits [1, 2, 3]."""
    for logits, a, softmax_values, gradient in Q9_CASES:
        probs, expected = np.array(softmax_values), np.array(gradient)
        what = f"grad_log_softmax({logits}, {a})"
        got = ctx.expect_shape(ctx.student.call("grad_log_softmax", np.array(logits), a), expected.shape, what=what)
        if not _same(got, expected):
            hint = _first_hint(got, [
                (-expected, "The sign is flipped: the gradient of log pi(a) is onehot(a) - softmax(logits)."),
                (probs[a] * expected, "That is the gradient of pi(a) itself; the gradient of log pi(a) "
                                      "divides it by pi(a) (the log-derivative trick)."),
                (np.eye(len(logits))[a], "The normalising term log sum_b exp(logits_b) depends on every logit "
                                         "too: its gradient is softmax(logits)."),
            ])
            raise CheckFailed(f"{what}: expected {describe(expected)}, got {describe(got)}.{hint}")


# ----------------------------------------------------------------- question 10


def check_q10_simple(ctx: CheckContext) -> None:
    """``reinforce_bandit_estimate`` on three samples of a two-armed bandit with equal logits."""
    logits, actions, rewards = np.zeros(2), [0, 1, 0], [1.0, 0.0, 2.0]
    expected = np.array([0.5, -0.5])
    what = "reinforce_bandit_estimate([0, 0], [0, 1, 0], [1.0, 0.0, 2.0])"
    got = ctx.expect_shape(ctx.student.call("reinforce_bandit_estimate", logits, actions, rewards), (2,), what=what)
    if not _same(got, expected):
        hint = _first_hint(got, [
            (3 * expected, "That is the sum over the samples: the estimate is their mean."),
            (-expected, "The sign is flipped: grad log pi(a) = onehot(a) - softmax(logits)."),
        ])
        raise CheckFailed(f"{what}: expected {describe(expected)}, got {describe(got)}.{hint}")
