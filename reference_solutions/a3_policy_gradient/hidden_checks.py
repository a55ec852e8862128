"""Hidden checks of Assignment 3 (``a3_policy_gradient``).

Private: they run in the grader process with ``ctx.reference`` set to ``reference.py`` and never
reach students. Their messages say which kind of input failed but never the expected value. Inputs
come from ``ctx.rng`` (seeded per check and student), so a regrade draws the same inputs.

They reuse the public checks' helpers (the harness, the scalar-loss checks), loaded from
``assignments/a3_policy_gradient/checks.py`` next to this course's ``reference_solutions/``.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from grader.checks import CheckContext, CheckFailed, describe
from grader.core.wire import Opaque


def _load_public() -> ModuleType:
    path = Path(__file__).resolve().parents[2] / "assignments" / "a3_policy_gradient" / "checks.py"
    name = "a3_policy_gradient_public_checks_for_hidden"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


PUBLIC = _load_public()
H = PUBLIC.HARNESS
PARAM_NAMES = ("the first layer's weight", "the first layer's bias", "the output layer's weight",
               "the output layer's bias")
LOSS_TOL = {"rtol": 1e-6, "atol": 1e-6}
"""The loss: float32 arithmetic against the float64 reference."""
GRAD_TOL = {"rtol": 1e-4, "atol": 1e-6}
"""Gradients: float32 against float64, entries of order 0.01 to 1."""
LOSS_GAMMAS, LOSS_COEFS = (0.9, 0.99, 0.95, 1.0, 0.8, 0.99), (0.01, 0.05, 0.0, 0.01, 0.05, 0.02)
"""Discounts and entropy coefficients of the six random sessions (fixed, so every student gets both kinds)."""
BASELINE_GAMMAS, BASELINE_COEFS = (0.9, 0.99, 0.95, 1.0, 0.99), (0.01, 0.05, 0.0, 0.02, 0.01)


# ----------------------------------------------------------------- inputs


def random_session(rng: np.random.Generator, n_steps: int | None = None, kind: int | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random session: CartPole-like states, random actions, rewards of one of three kinds."""
    n = int(rng.integers(2, 61)) if n_steps is None else n_steps
    states = (rng.normal(size=(n, 4)) * np.array([0.5, 1.0, 0.1, 1.0])).astype(np.float32)
    actions = rng.integers(0, 2, size=n).astype(np.int64)
    kind = int(rng.integers(3)) if kind is None else kind
    if kind == 0:
        rewards = np.ones(n)  # CartPole
    elif kind == 1:
        rewards = rng.normal(0.0, 1.0, size=n).round(2)
    else:
        rewards = rng.integers(0, 3, size=n).astype(float)
    return states, actions, rewards.astype(np.float32)


def _describe_session(session: Any, gamma: float, coef: float | None = None) -> str:
    states, _, rewards = session
    text = f"a session of {len(states)} steps with rewards {describe(np.asarray(rewards))}, gamma = {gamma:g}"
    return text + (f", entropy_coef = {coef:g}" if coef is not None else "")


def _expect_grads(ctx: CheckContext, got: list[Any], expected: list[np.ndarray], what: str) -> None:
    for name, g, e in zip(PARAM_NAMES, got, expected, strict=True):
        if g is None:
            raise CheckFailed(f"{what}: the loss has no gradient towards {name} of the network passed in.")
        ctx.expect_close(np.asarray(g), e, what=f"{what}: the gradient towards {name}", **GRAD_TOL)


# ----------------------------------------------------------------- question 1


def check_q1_probs_stable(ctx: CheckContext) -> None:
    """``predict_probs`` matches the network on 50 random states and stays finite for huge logits."""
    PUBLIC.require(ctx, "model", "predict_probs")
    PUBLIC.install_harness(ctx)
    for label, scale, phase in (("50 random states", 1.0, 0.7), ("states 300 times larger than usual", 300.0, 1.1)):
        states = (ctx.rng.normal(size=(50 if scale == 1.0 else 5, 4)) * scale).astype(np.float32)
        report = PUBLIC.harness_call(ctx, "probe_model", PUBLIC.student_ref("model"), phase, states,
                                     doing="While the grader gave `model` fixed weights")
        if report.get("problem"):
            raise CheckFailed(str(report["problem"]))
        what = f"predict_probs on {label} (fixed weights in `model`)"
        got = ctx.expect_shape(ctx.student.call("predict_probs", states), (len(states), 2), what=what)
        try:
            ctx.expect_close(got, np.asarray(report["probs"]), what=what, rtol=1e-5, atol=1e-5)
        except CheckFailed as exc:
            if scale > 1.0:
                exc.message += (" For large logits exp() overflows: use torch.softmax, which subtracts the "
                                "largest logit first.")
            raise


# ----------------------------------------------------------------- question 2


def check_q2_sample_general(ctx: CheckContext) -> None:
    """``sample_actions`` with 3 and 4 actions, float32 rows, and an action of probability 0."""
    for row in ([0.2, 0.3, 0.5], [0.1, 0.0, 0.6, 0.3]):
        kinds = np.array(row, dtype=np.float32)
        probs = np.tile(kinds, (3000, 1))
        what = f"sample_actions on 3000 copies of the row {row}"
        got = ctx.student.call("sample_actions", probs)
        arr = np.asarray(got) if not isinstance(got, Opaque) else np.asarray([])
        if arr.shape != (3000,) or arr.dtype.kind not in "iu":
            raise CheckFailed(f"{what} should return 3000 integer actions, got {describe(got)}.")
        if arr.min() < 0 or arr.max() >= len(row):
            raise CheckFailed(f"{what}: actions must lie in 0..{len(row) - 1}, got {int(arr.min())}..{int(arr.max())}.")
        freq = np.bincount(arr, minlength=len(row)) / len(arr)
        if any(p == 0 and f > 0 for p, f in zip(row, freq, strict=True)):
            raise CheckFailed(f"{what}: an action of probability 0 was drawn.")
        if not np.allclose(freq, row, atol=0.03):
            raise CheckFailed(f"{what}: the action frequencies {describe(freq.round(3))} are too far from the "
                              "row's probabilities (tolerance 0.03). The function must work for any number of "
                              "actions.")


# ----------------------------------------------------------------- question 3


def check_q3_fixed_cases(ctx: CheckContext) -> None:
    """``get_cumulative_rewards`` on a 500-step CartPole episode, gamma 0 and 1, one reward, integer arrays."""
    cases = [(np.ones(500, dtype=np.float32), 0.99), ([1.0, 2.0, 3.0], 0.0), ([1.0, 2.0, 3.0], 1.0), ([5.0], 0.9),
             (np.array([0, 0, 1, 0, 2]), 0.5), ([-1.0, 0.5, 2.0, -3.0], 0.95)]
    ctx.expect_equivalent("get_cumulative_rewards", ctx.reference.get_cumulative_rewards, cases, atol=1e-6)


def check_q3_random(ctx: CheckContext) -> None:
    """``get_cumulative_rewards`` agrees with the reference on 20 random episodes."""
    def case(rng: np.random.Generator) -> tuple[Any, float]:
        rewards = rng.normal(0.0, 2.0, size=int(rng.integers(1, 80))).round(3)
        return (rewards.tolist() if rng.random() < 0.5 else rewards), float(rng.uniform(0.0, 1.0))

    ctx.expect_equivalent("get_cumulative_rewards", ctx.reference.get_cumulative_rewards, case, n=20, atol=1e-8)


# ----------------------------------------------------------------- question 4


def check_q4_one_hot_cases(ctx: CheckContext) -> None:
    """``to_one_hot`` of int32 labels, of a single label, and with more classes than labels used."""
    PUBLIC.require(ctx, "to_one_hot")
    for labels, ndims, dtype in (([1, 0, 1, 1], 2, "int32"), ([3], 4, "int64"), ([4, 0, 2], 5, "int64")):
        got = PUBLIC.one_hot_of(ctx, labels, ndims, dtype)
        ctx.expect_close(got, ctx.reference.to_one_hot(labels, ndims),
                         what=f"to_one_hot(torch.tensor({labels}, dtype=torch.{dtype}), {ndims})")


# ----------------------------------------------------------------- question 5


def check_q5_loss_and_gradient(ctx: CheckContext) -> None:
    """``compute_loss`` and its gradient match the reference on 6 random sessions (fixed-weight networks)."""
    PUBLIC.require(ctx, "compute_loss")
    PUBLIC.install_harness(ctx)
    for i, (gamma, coef) in enumerate(zip(LOSS_GAMMAS, LOSS_COEFS, strict=True)):
        session = random_session(ctx.rng)
        phase = float(ctx.rng.uniform(0.0, 3.0))
        report = PUBLIC.loss_reports(ctx, "compute_loss", session, gamma, [coef], phase=phase)[0]
        net = H.fixed_init_(H.make_policy_network(), phase)
        value, grads = ctx.reference.compute_loss(net, *session, gamma=gamma, entropy_coef=coef)
        what = f"compute_loss on random session {i + 1} of 6 ({_describe_session(session, gamma, coef)})"
        ctx.expect_close(report["value"], value, what=what, **LOSS_TOL)
        _expect_grads(ctx, report["grads"], grads, what)


def check_q5_loss_edge_cases(ctx: CheckContext) -> None:
    """``compute_loss`` on a one-step session, with gamma = 0, and on a full 500-step CartPole episode."""
    PUBLIC.require(ctx, "compute_loss")
    PUBLIC.install_harness(ctx)
    cases = [("a session of a single step", random_session(ctx.rng, 1, 0), 0.99, 0.01),
             ("gamma = 0 (every return is its own reward)", random_session(ctx.rng, 12, 2), 0.0, 0.01),
             ("a full 500-step CartPole episode", random_session(ctx.rng, 500, 0), 0.99, 0.01)]
    for label, session, gamma, coef in cases:
        what = f"compute_loss on {label}"
        try:
            report = PUBLIC.loss_reports(ctx, "compute_loss", session, gamma, [coef], phase=0.3)[0]
            net = H.fixed_init_(H.make_policy_network(), 0.3)
            value, grads = ctx.reference.compute_loss(net, *session, gamma=gamma, entropy_coef=coef)
            ctx.expect_close(report["value"], value, what=what, **LOSS_TOL)
            _expect_grads(ctx, report["grads"], grads, what)
        except PUBLIC.StudentRaised:
            raise
        except CheckFailed as exc:
            if len(session[0]) == 1:
                exc.message = (f"{exc.message} With one step the std of the returns is 0, so every "
                               "normalised return is 0 (np.std; torch's default G.std() is NaN there) and the "
                               "loss is just -entropy_coef * entropy.")
            raise


# ----------------------------------------------------------------- question 7


def check_q7_advantages_random(ctx: CheckContext) -> None:
    """``compute_advantages`` agrees with the reference on 15 random sessions (also gamma = 0 and 1)."""
    def case(rng: np.random.Generator) -> tuple[Any, Any, float]:
        n = int(rng.integers(1, 60))
        return (rng.normal(0.0, 1.0, size=n).round(2), rng.normal(0.0, 3.0, size=n).astype(np.float32),
                float(rng.choice([0.0, 0.5, 0.9, 0.99, 1.0])))

    ctx.expect_equivalent("compute_advantages", ctx.reference.compute_advantages, case, n=15, atol=1e-5)


# ----------------------------------------------------------------- question 8


def _baseline_cases(ctx: CheckContext) -> list[tuple[Any, dict[str, Any], str]]:
    PUBLIC.require(ctx, "compute_baseline_losses")
    PUBLIC.install_harness(ctx)
    out = []
    for i, (gamma, coef) in enumerate(zip(BASELINE_GAMMAS, BASELINE_COEFS, strict=True)):
        session = random_session(ctx.rng, int(ctx.rng.integers(2, 80)))
        phases = (float(ctx.rng.uniform(0.0, 3.0)), float(ctx.rng.uniform(0.0, 3.0)))
        report = PUBLIC.baseline_report(ctx, session, gamma, coef, phases)
        policy = H.fixed_init_(H.make_policy_network(), phases[0])
        value = H.fixed_init_(H.make_value_network(), phases[1])
        expected = ctx.reference.compute_baseline_losses(policy, value, *session, gamma=gamma, entropy_coef=coef)
        what = f"compute_baseline_losses on random session {i + 1} of 5 ({_describe_session(session, gamma, coef)})"
        out.append((report, expected, what))
    return out


def check_q8_baseline_values(ctx: CheckContext) -> None:
    """The policy and value losses match the reference on 5 random sessions."""
    for report, expected, what in _baseline_cases(ctx):
        ctx.expect_close(report["value_loss"]["value"], expected["value_loss"], what=f"{what}: value_loss",
                         **LOSS_TOL)
        ctx.expect_close(report["policy_loss"]["value"], expected["policy_loss"], what=f"{what}: policy_loss",
                         **LOSS_TOL)


def check_q8_baseline_gradients(ctx: CheckContext) -> None:
    """Each loss's gradient towards its own network matches the reference on 5 random sessions."""
    for report, expected, what in _baseline_cases(ctx):
        n = int(report["n_policy_params"])
        _expect_grads(ctx, report["policy_loss"]["grads"][:n], expected["policy_grads"], f"{what}: policy_loss")
        got = report["value_loss"]["grads"][n:]
        for name, g, e in zip(PARAM_NAMES, got, expected["value_grads"], strict=True):
            if g is None:
                raise CheckFailed(f"{what}: value_loss has no gradient towards {name} of the value network.")
            ctx.expect_close(np.asarray(g), e, what=f"{what}: value_loss's gradient towards {name} of the value "
                                                    "network", rtol=1e-4, atol=1e-5 * max(1.0, float(np.abs(e).max())))


# ----------------------------------------------------------------- question 10


def check_q10_answer(ctx: CheckContext) -> None:
    """``unbiased_baselines`` is the set of options whose baseline keeps the estimate unbiased."""
    value = ctx.student.get("unbiased_baselines")
    if isinstance(value, Opaque) or not isinstance(value, (set, frozenset, list, tuple)) or not all(
            isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in value):
        raise CheckFailed("unbiased_baselines should be a set of option numbers (the public check "
                          "q10_answer_format says what is wrong).")
    if {int(v) for v in value} != set(ctx.reference.UNBIASED_BASELINES):
        raise CheckFailed(f"unbiased_baselines = {describe(value)} is not the right set. A baseline keeps the "
                          "estimate unbiased when E[b_i grad log pi(a_i)] = 0, which holds when b_i does not "
                          "depend on the arm a_i pulled in that same sample. Try each option with your "
                          "bandit_gradient_samples and compare the mean with the exact gradient.")

