"""Hidden checks of Assignment 2 (``a2_cem_qlearning``): random inputs against the reference.

Private: students see only these checks' names, points and status. Inputs come from the check's seeded
RNG (``ctx.rng``), so a regrade draws the same ones. Messages never state the expected value; they say
which kind of input failed and show it. The public checks (``assignments/a2_cem_qlearning/checks.py``)
install the student-side helper functions these checks call (``harness:...``); the hidden checks install
the same code again, so every check also runs alone.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from grader.checks import CheckContext, CheckFailed, MissingName, as_array, as_number, describe
from grader.checks.numeric import expect_close, expect_equal
from grader.core.wire import Ref

_PUBLIC_NAME = "rlgrade_course.a2_cem_qlearning.checks"


def _public() -> ModuleType:
    """The public checks module (for its student-side helper code), loaded once."""
    module = sys.modules.get(_PUBLIC_NAME)
    if module is None:
        path = Path(__file__).resolve().parents[2] / "assignments" / "a2_cem_qlearning" / "checks.py"
        spec = importlib.util.spec_from_file_location(_PUBLIC_NAME, path)
        if spec is None or spec.loader is None:
            raise RuntimeError(f"cannot load {path}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[_PUBLIC_NAME] = module
        spec.loader.exec_module(module)
    return module


def _harness(ctx: CheckContext) -> None:
    ctx.student.harness(_public().HARNESS)


# ----------------------------------------------------------------- part 1


def check_generate_session_sampling(ctx: CheckContext) -> None:
    """Actions are sampled from ``policy[s]``: 20 sessions of 200 steps with ``pi = (0.7, 0.3, 0, 0, 0, 0)``.

    The frequency of action 0 over the 4000 actions must be within 0.04 of 0.7 (5.5 standard errors).
    """
    _harness(ctx)
    if not ctx.student.has("generate_session"):
        raise MissingName("generate_session")
    policy = np.zeros((500, 6))
    policy[:, 0], policy[:, 1] = 0.7, 0.3  # south / north only: the episode never ends before the 200-step limit
    counts = as_array(ctx.student.call("harness:taxi_action_counts", Ref("generate_session"),
                                       _public().env_id("taxi"), policy, derive(ctx, "sampling"), 20, 200),
                      what="the actions of 20 sessions")
    total = counts.sum()
    if total != 20 * 200:
        raise CheckFailed(f"20 sessions with t_max = 200 of a policy that never delivers should take 4000 actions "
                          f"in all, yours took {int(total)}.")
    if counts[2:].sum() > 0:
        raise CheckFailed("the policy gives actions 2 to 5 probability 0, but your sessions took them "
                          f"{int(counts[2:].sum())} times: sample a ~ policy[s].")
    freq = counts[0] / total
    if abs(freq - 0.7) > 0.04:
        raise CheckFailed(f"with pi(. | s) = (0.7, 0.3, 0, 0, 0, 0) your sessions took action 0 in {freq:.3f} of the "
                          "steps; it should be about 0.7 (within 0.04). Sample with np.random.choice(n_actions, "
                          "p=policy[s]).")


def derive(ctx: CheckContext, *names: object) -> int:
    from grader.core.seeding import derive_seed  # noqa: PLC0415

    return derive_seed(ctx.seed, *names)


def _session_batch(rng: np.random.Generator) -> tuple[list[list[int]], list[list[int]], list[float], float]:
    n = int(rng.integers(2, 30))
    lengths = rng.integers(1, 12, size=n)
    states = [rng.integers(0, 500, size=k).tolist() for k in lengths]
    actions = [rng.integers(0, 6, size=k).tolist() for k in lengths]
    # Taxi-like rewards: whole numbers with many ties, so that ">=" and ">" differ.
    rewards = rng.integers(-20, 10, size=n).astype(float).tolist()
    percentile = float(rng.choice([0, 10, 25, 30, 50, 70, 90, 100]))
    return states, actions, rewards, percentile


def _compare_elites(actual: Any, expected: Any, what: str) -> None:
    if not isinstance(actual, (tuple, list)) or len(actual) != 2:
        raise CheckFailed(f"{what} should return a pair (elite_states, elite_actions), got {describe(actual)}.")
    for part, got, exp in (("elite states", actual[0], expected[0]), ("elite actions", actual[1], expected[1])):
        got_list = [] if isinstance(got, (list, tuple)) and not got else as_array(got, what=what).reshape(-1).tolist()
        expect_equal([int(x) for x in got_list], list(exp), what=f"the {part} of {what}", reveal=False)


def check_select_elites_random(ctx: CheckContext) -> None:
    """``select_elites`` agrees with the reference on 25 random batches with integer rewards (many ties)."""
    ctx.expect_equivalent("select_elites", ctx.reference.select_elites, _session_batch, n=25, compare=_compare_elites)


def check_get_new_policy_random(ctx: CheckContext) -> None:
    """``get_new_policy`` agrees with the reference on 20 random elite sets, and on an empty one."""
    def case(rng: np.random.Generator) -> tuple[list[int], list[int]]:
        n = int(rng.integers(1, 300))
        # Few distinct states, so that rows get several visits and most states none.
        states = rng.choice(rng.integers(0, 500, size=int(rng.integers(1, 40))), size=n).tolist()
        return states, rng.integers(0, 6, size=n).tolist()

    ctx.expect_equivalent("get_new_policy", ctx.reference.get_new_policy, case, n=20, atol=1e-9)
    ctx.expect_equivalent("get_new_policy", ctx.reference.get_new_policy, [([], [])], atol=1e-9)


def check_smooth_policy_random(ctx: CheckContext) -> None:
    """``smooth_policy`` agrees with the reference on 10 random pairs of policies and learning rates."""
    def case(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
        shape = (int(rng.integers(1, 20)), int(rng.integers(2, 7)))
        return rng.dirichlet(np.ones(shape[1]), size=shape[0]), rng.dirichlet(np.ones(shape[1]), size=shape[0]), \
            float(rng.uniform(0.05, 0.95))

    ctx.expect_equivalent("smooth_policy", ctx.reference.smooth_policy, case, n=10)


# ----------------------------------------------------------------- part 2


def check_mlp_partial_fit_random(ctx: CheckContext) -> None:
    """For three other network sizes, ``partial_fit`` returns the NLL and 30 steps lower it on random elites."""
    for k, (state_dim, n_actions, hidden) in enumerate(((3, 4, (16,)), (8, 2, (32, 16)), (5, 3, (20, 20)))):
        ctx.check_time()
        agent = ctx.student.new("MLPPolicy", state_dim, n_actions, hidden_sizes=hidden, learning_rate=0.01)
        states = ctx.rng.normal(size=(50, state_dim)).astype(np.float32)
        actions = ctx.rng.integers(0, n_actions, size=50)
        what = f"MLPPolicy({state_dim}, {n_actions}, hidden_sizes={hidden}).partial_fit on random elites (case {k + 1})"
        probs = as_array(agent.call("predict_probs", states), what=f"predict_probs in case {k + 1}")
        if probs.shape != (50, n_actions):
            raise CheckFailed(f"{what}: predict_probs should return shape (50, {n_actions}), got {probs.shape}.")
        nll = float(-np.mean(np.log(probs[np.arange(50), actions])))
        first = as_number(agent.call("partial_fit", states, actions), what=f"the loss returned by {what}")
        if not math.isclose(first, nll, rel_tol=1e-4, abs_tol=1e-6):
            raise CheckFailed(f"{what}: the returned loss {first:.6f} is not the mean negative log-likelihood of the "
                              "elite actions before the step.")
        for _ in range(29):
            last = as_number(agent.call("partial_fit", states, actions), what=f"the loss returned by {what}")
        if not last < first - 0.05:
            raise CheckFailed(f"{what}: 30 steps should lower the loss clearly (it went from {first:.4f} to "
                              f"{last:.4f}).")
        agent.release()


def _compare_gaussian(actual: Any, expected: Any, what: str) -> None:
    if not isinstance(actual, (tuple, list)) or len(actual) != 2:
        raise CheckFailed(f"{what} should return a pair (mu, sigma), got {describe(actual)}.")
    expect_close(actual[0], expected[0], what=f"mu of {what}", reveal=False)
    expect_close(actual[1], expected[1], what=f"sigma of {what}", reveal=False)


def check_cem_update_random(ctx: CheckContext) -> None:
    """``cem_update`` agrees with the reference on 20 random populations, and keeps one elite at least."""
    def case(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
        n, d = int(rng.integers(5, 80)), int(rng.integers(1, 12))
        # elite_frac * n never ends in .5, where rounding conventions differ.
        frac = float(rng.choice([0.1, 0.2, 0.25, 0.3, 0.5]))
        while abs(frac * n - math.floor(frac * n) - 0.5) < 1e-9:
            n += 1
        return rng.normal(0, 2, size=(n, d)), rng.normal(100, 50, size=n), frac

    ctx.expect_equivalent("cem_update", ctx.reference.cem_update, case, n=20, compare=_compare_gaussian)
    single = [(np.array([[1.0, 2.0], [3.0, -1.0], [0.5, 0.5]]), np.array([1.0, 5.0, 2.0]), 0.1)]
    ctx.expect_equivalent("cem_update", ctx.reference.cem_update, single, compare=_compare_gaussian)


# ----------------------------------------------------------------- part 3


def _reference_agent(ctx: CheckContext, cls: str, *, alpha: float, epsilon: float, discount: float,
                     n_actions: int) -> Any:
    return getattr(ctx.reference, cls)(alpha, epsilon, discount, lambda s: list(range(n_actions)))


def _stream_check(ctx: CheckContext, cls: str, n_streams: int) -> None:
    _harness(ctx)
    for k in range(n_streams):
        ctx.check_time()
        n_states, n_actions = int(ctx.rng.integers(2, 6)), int(ctx.rng.choice([2, 3, 4]))
        alpha, discount = float(ctx.rng.uniform(0.1, 0.9)), float(ctx.rng.uniform(0.5, 0.99))
        epsilon = float(ctx.rng.uniform(0.05, 0.5))
        n = int(ctx.rng.integers(20, 60))
        stream = [(int(ctx.rng.integers(0, n_states)), int(ctx.rng.integers(0, n_actions)),
                   float(np.round(ctx.rng.normal(0, 2), 2)), int(ctx.rng.integers(0, n_states))) for _ in range(n)]
        agent = ctx.student.new(cls, alpha=alpha, epsilon=epsilon, discount=discount,
                                get_legal_actions=Ref(f"harness:legal_actions_{n_actions}"))
        tables = ctx.student.call("harness:update_stream", agent.ref, stream, n_states, n_actions)
        reference = _reference_agent(ctx, cls, alpha=alpha, epsilon=epsilon, discount=discount, n_actions=n_actions)
        what = (f"{cls}(alpha={alpha:.3f}, epsilon={epsilon:.3f}, discount={discount:.3f}) on random stream {k + 1} "
                f"of {n_streams} ({n_states} states, {n_actions} actions)")
        for i, transition in enumerate(stream):
            reference.update(*transition)
            expected = [[reference.get_qvalue(s, a) for a in range(n_actions)] for s in range(n_states)]
            try:
                expect_close(tables[i], expected, what=f"{what}: Q after update #{i + 1} {transition}", reveal=False)
            except CheckFailed as exc:
                exc.message += f"\n  stream so far: {stream[: i + 1]}"
                raise
        agent.release()


def check_qlearning_update_random(ctx: CheckContext) -> None:
    """Five random streams of transitions (random alpha, discount): every Q after every update matches."""
    _stream_check(ctx, "QLearningAgent", 5)


def check_ev_sarsa_random(ctx: CheckContext) -> None:
    """``EVSarsaAgent.get_value`` on 10 random Q-tables (no ties), then three random update streams."""
    _harness(ctx)
    for k in range(10):
        n_actions, epsilon = int(ctx.rng.choice([2, 3, 4])), float(ctx.rng.uniform(0.0, 1.0))
        table = ctx.rng.normal(0, 3, size=(3, n_actions))
        agent = ctx.student.new("EVSarsaAgent", alpha=0.5, epsilon=epsilon, discount=0.9,
                                get_legal_actions=Ref(f"harness:legal_actions_{n_actions}"))
        ctx.student.call("harness:set_qvalues", agent.ref, table.tolist())
        got = ctx.student.call("harness:values_of", agent.ref, [0, 1, 2])
        reference = _reference_agent(ctx, "EVSarsaAgent", alpha=0.5, epsilon=epsilon, discount=0.9, n_actions=n_actions)
        for s in range(3):
            for a in range(n_actions):
                reference.set_qvalue(s, a, float(table[s, a]))
        expected = [reference.get_value(s) for s in range(3)]
        expect_close(got, expected, what=f"EVSarsaAgent(epsilon={epsilon:.3f}).get_value on random Q-table {k + 1} "
                     f"of 10 ({n_actions} actions)\n  Q: {np.round(table, 4).tolist()}", reveal=False)
        agent.release()
    _stream_check(ctx, "EVSarsaAgent", 3)
