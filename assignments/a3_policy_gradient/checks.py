"""Public checks of Assignment 3 (``a3_policy_gradient``): REINFORCE and a baseline on CartPole-v1.

Students can read and run these. The unit checks try fixed cases whose expected values are pinned
below (numbers only: the method is the student's to write) and recognise the usual mistakes. The
learning checks train the student's functions inside the grader's own loop and evaluate the result
in environments the grader owns; they are public so that students see their learning curve.

Losses and gradients are compared on networks with fixed, RNG-free weights
(``harness.fixed_init_``), built on the student's side by ``harness.py``, which these checks install
with ``ctx.student.harness``. The grader imports the same file to build identical networks.

The learning checks (questions 6 and 9) are declared in ``assignment.toml`` alone: the framework's
REINFORCE protocol (``grader.checks.rl.Reinforce``) trains the student's losses on the notebook's own
networks in the grader's loop, stops at a rolling mean of 475 and evaluates that snapshot greedily on 100
grader-seeded episodes; a run that falls short is repeated once with a second seed. Calibration:
``reference_solutions/a3_policy_gradient/calibrate.py`` and ``docs/calibration/a3_policy_gradient.md``.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from grader.checks import CheckContext, CheckFailed, MissingName, StudentCodeError, describe
from grader.core.wire import Opaque, Ref

# ----------------------------------------------------------------- the harness

HARNESS_FILE = Path(__file__).resolve().with_name("harness.py")
HARNESS_SOURCE = HARNESS_FILE.read_text(encoding="utf-8")


def _load_harness() -> ModuleType:
    spec = importlib.util.spec_from_file_location("a3_policy_gradient_harness", HARNESS_FILE)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {HARNESS_FILE}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


HARNESS = _load_harness()
"""The harness imported in the grader's process: the same networks and fixed initialisation."""


def install_harness(ctx: CheckContext) -> None:
    """Define the harness helpers on the student's side (again: a fresh state for this check)."""
    ctx.student.harness(HARNESS_SOURCE)


def student_ref(name: str) -> Ref:
    """Pass one of the notebook's names (a function, the ``model``) as an argument of a harness call."""
    return Ref(name)


def require(ctx: CheckContext, *names: str) -> None:
    """Fail with the usual message if the notebook does not define every one of ``names``."""
    for name in names:
        if not ctx.student.has(name):
            raise MissingName(name)


class StudentRaised(CheckFailed):
    """The student's code raised inside a harness call (as opposed to returning a wrong value)."""


def reworded(exc: StudentCodeError, doing: str) -> StudentRaised:
    """A student error raised inside a harness call, told in terms of what the grader was doing."""
    if exc.ename == "NotImplementedError":
        head = f"{doing}: a function it needs is not implemented yet (it still raises NotImplementedError)."
    else:
        head = f"{doing}: your code raised {exc.ename}: {exc.evalue}"
    return StudentRaised("\n".join([head, *exc.traceback]))


def harness_call(ctx: CheckContext, name: str, *args: Any, doing: str) -> Any:
    """Call ``harness:name``; a student error becomes a :class:`CheckFailed` saying what was being done."""
    try:
        return ctx.student.call(f"harness:{name}", *args)
    except StudentCodeError as exc:
        raise reworded(exc, doing) from None


# ----------------------------------------------------------------- fixed cases and pinned values

STATES = np.array([
    [0.10, -0.80, 0.05, 1.20],
    [0.08, 0.40, -0.10, -0.60],
    [-0.20, 1.10, 0.12, -1.50],
    [0.30, -0.30, -0.04, 0.90],
    [-0.05, 0.60, 0.15, -0.20],
    [0.25, -1.20, -0.08, 1.40],
], dtype=np.float32)
"""Six CartPole-like states: the fixed session of the public loss checks."""
ACTIONS = np.array([0, 1, 0, 1, 1, 0], dtype=np.int64)
REWARDS = np.array([1.0, 0.0, 2.0, 1.0, 0.0, 1.0], dtype=np.float32)
GAMMA = 0.9
SESSION = (STATES, ACTIONS, REWARDS)
ENTROPY_CHECK_COEF = 0.1
"""Entropy coefficient of the entropy check: loss(0.1) - loss(0) must be -0.1 times the mean entropy."""
FIXED_PHASE = 0.0
"""Phase of ``harness.fixed_init_`` for the public checks (the hidden checks use others)."""

PINNED: dict[str, Any] = {
    # Written by reference_solutions/a3_policy_gradient/public_values.py (a test keeps them in sync).
    'loss': {'right': 0.09417370033420984,
             'sign': -0.09417370033420984,
             'unnormalised': 1.7432446409735507,
             'ddof1': 0.08596843338850291,
             'undiscounted': 0.08044326191090603,
             'sum': 0.565042202005259,
             'forward': 0.009397106857377066},
    'entropy': {'right': -0.06687776221688303,
                'sign': 0.06687776221688303,
                'sum': -0.4012665733012982,
                'sampled': -0.0671063999116278},
    'advantages': [2.21, 0.9, 0.8],
    'bandit': [[0.0, 0.0, 0.0],
               [0.24472847105479764, 0.6652409557748218, -0.9099694268296196],
               [-0.24472847105479764, 0.3347590442251782, -0.09003057317038046],
               [-0.4894569421095953, 0.6695180884503564, -0.18006114634076092]],
    'bandit_experiment': {'probs': [0.506480391055654, 0.3071958857184984, 0.1863237232258476],
                          'exact_gradient': [-0.43869662893651185,
                                             0.0411129299559275,
                                             0.39758369898058316]},
}

LOSS_HINTS = {
    "sign": "The sign is flipped: REINFORCE maximises J_hat = mean_t log pi(a_t|s_t) G_t, so the loss to "
            "minimise is -J_hat (minus the entropy bonus).",
    "unnormalised": "It looks like the returns were not normalised: use (G - G.mean()) / (G.std() + 1e-8) "
                    "over the steps of the session.",
    "ddof1": "That is the normalisation with the sample standard deviation (ddof=1, torch's default "
             "G.std()). Use the population one: np.std(G), or G.std(unbiased=False) in torch.",
    "undiscounted": "It looks like gamma was not applied: the returns-to-go are G_t = r_t + gamma * G_{t+1}.",
    "sum": "That is the sum over the steps: take the mean over the T steps of the session.",
    "forward": "The returns seem to accumulate the rewards of the past steps: G_t sums r_t, r_{t+1}, ... "
               "(the future), so compute it backwards from the last step.",
}
ENTROPY_HINTS = {
    "sign": "The entropy bonus has the wrong sign: the loss should subtract entropy_coef * entropy, so that "
            "minimising the loss keeps the policy exploring (higher entropy).",
    "sum": "That is entropy_coef times the sum of the entropies over the steps: use their mean.",
    "sampled": "That is -log pi(a_t|s_t) of the sampled actions, not the entropy of the whole distribution: "
               "H(pi(.|s)) = -sum_a pi(a|s) log pi(a|s), for every action a.",
}

# ----------------------------------------------------------------- helpers


def _same(actual: Any, expected: Any, rtol: float = 1e-6, atol: float = 1e-6) -> bool:
    a, e = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    return a.shape == e.shape and bool(np.allclose(a, e, rtol=rtol, atol=atol))


def _hint(actual: Any, candidates: dict[str, Any], hints: dict[str, str], **tol: float) -> str:
    for key, value in candidates.items():
        if key in hints and _same(actual, value, **tol):
            return " " + hints[key]
    return ""


def _probe(ctx: CheckContext, states: np.ndarray, phase: float) -> dict[str, np.ndarray]:
    """``model``'s probabilities, logits and batch-normalised probabilities for ``states``, with fixed weights."""
    report = harness_call(ctx, "probe_model", student_ref("model"), phase, states,
                          doing="While the grader gave `model` fixed weights")
    if report.get("problem"):
        raise CheckFailed(str(report["problem"]))
    return {key: np.asarray(report[key], dtype=float) for key in ("probs", "logits", "batch_probs")}


def _probs_of_model(ctx: CheckContext, states: np.ndarray, phase: float) -> tuple[np.ndarray, np.ndarray]:
    probe = _probe(ctx, states, phase)
    return probe["probs"], probe["logits"]


def loss_reports(ctx: CheckContext, name: str, session: Any, gamma: float, coefs: Sequence[float], *, phase: float
                 ) -> list[dict[str, Any]]:
    """``harness.loss_report`` for the student's ``name``; checks that each result is a usable scalar loss."""
    reports = harness_call(ctx, "loss_report", student_ref(name), session, gamma, list(coefs), phase,
                           doing=f"While the grader called {name} on a network with fixed weights")
    for coef, report in zip(coefs, reports, strict=True):
        scalar_loss_problem(report, f"{name}(..., entropy_coef={coef:g})")
    return reports


def scalar_loss_problem(report: dict[str, Any], what: str) -> None:
    """Fail unless ``report`` (from the harness) describes a finite scalar tensor connected to the network."""
    if not report.get("is_tensor"):
        raise CheckFailed(f"{what} should return a torch tensor (the loss to call .backward() on), got a "
                          f"{report.get('type')}. Compute it with torch operations on the network's output.")
    shape = tuple(report.get("shape") or ())
    if int(np.prod(shape)) != 1:
        raise CheckFailed(f"{what} should return a single number (a tensor of shape ()), got shape {shape}: "
                          "take the mean over the steps.")
    if not report.get("requires_grad"):
        raise CheckFailed(f"{what} returned a tensor that does not require grad: the loss must be computed from "
                          "the network's output with torch operations (no .numpy(), .item() or torch.no_grad() "
                          "on the way).")
    value = report.get("value")
    if value is None or not math.isfinite(float(value)):
        raise CheckFailed(f"{what} is {value}: look for a log of 0 (use torch.log_softmax) or a division by 0.")


def _grads_all_missing(grads: list[Any] | None) -> bool:
    return grads is None or all(g is None or not np.any(np.asarray(g)) for g in grads)


# ----------------------------------------------------------------- question 1: predict_probs


def check_q1_probs_shape(ctx: CheckContext) -> None:
    """``predict_probs`` returns one probability row per state, each summing to 1."""
    for n in (7, 1):
        states = ctx.rng.normal(0.0, 0.5, size=(n, 4)).astype(np.float32)
        what = f"predict_probs(states) for {n} state{'s' if n > 1 else ''} of shape ({n}, 4)"
        got = ctx.student.call("predict_probs", states)
        if isinstance(got, Opaque):
            raise CheckFailed(f"{what} should return a numpy array, got {describe(got)}.")
        probs = ctx.expect_shape(got, (n, 2), what=what)
        if (probs < 0).any() or (probs > 1).any():
            raise CheckFailed(f"{what}: probabilities must lie in [0, 1], got {describe(probs)}. Apply a softmax "
                              "to the network's logits.")
        if not np.allclose(probs.sum(axis=1), 1.0, atol=1e-5):
            raise CheckFailed(f"{what}: every row should sum to 1, the row sums are {describe(probs.sum(axis=1))}. "
                              "Take the softmax over the actions (the last axis), not over the batch.")


def check_q1_probs_match_network(ctx: CheckContext) -> None:
    """``predict_probs`` is the softmax of ``model``'s logits (``model`` given fixed weights by the grader)."""
    require(ctx, "model", "predict_probs")
    install_harness(ctx)
    states = ctx.rng.normal(0.0, 1.0, size=(6, 4)).astype(np.float32)
    probe = _probe(ctx, states, FIXED_PHASE)
    expected, logits = probe["probs"], probe["logits"]
    what = "predict_probs(states) with the grader's fixed weights in `model`"
    got = ctx.expect_shape(ctx.student.call("predict_probs", states), expected.shape, what=what)
    if not _same(got, expected, rtol=1e-5, atol=1e-5):
        hint = _hint(got, {"logits": logits, "log_probs": np.log(expected), "batch": probe["batch_probs"]}, {
            "logits": "These are the logits: return their softmax, the probabilities.",
            "log_probs": "These look like log-probabilities: return the probabilities (softmax, not log_softmax).",
            "batch": "The softmax was taken over the batch axis: use dim=-1 (the actions).",
        }, rtol=1e-4, atol=1e-4) or (" predict_probs must return the softmax of the logits of `model`, the network "
                                      "of the instructor cell.")
        raise CheckFailed(f"{what}: expected {describe(expected)}, got {describe(got)}.{hint}")


# ----------------------------------------------------------------- question 2: sample_actions


def _actions(ctx: CheckContext, probs: np.ndarray, what: str) -> np.ndarray:
    got = ctx.student.call("sample_actions", probs)
    try:
        arr = np.asarray(got)
    except (TypeError, ValueError):
        arr = np.asarray([])
    if isinstance(got, Opaque) or arr.shape != (len(probs),) or arr.dtype.kind not in "iu":
        raise CheckFailed(f"{what} should return {len(probs)} integer actions (an int array of shape "
                          f"({len(probs)},)), got {describe(got)}.")
    return arr.astype(np.int64)


def check_q2_sample_shape(ctx: CheckContext) -> None:
    """``sample_actions`` returns one integer action per row; certain rows give their certain action."""
    probs = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    what = "sample_actions([[1, 0], [0, 1], [1, 0], [0, 1]])"
    got = _actions(ctx, probs, what)
    if got.tolist() != [0, 1, 0, 1]:
        raise CheckFailed(f"{what}: expected [0, 1, 0, 1] (each row puts all its probability on one action), "
                          f"got {got.tolist()}.")
    _actions(ctx, np.array([[0.5, 0.5]]), "sample_actions([[0.5, 0.5]])")


def check_q2_sample_frequencies(ctx: CheckContext) -> None:
    """Over 12000 rows, ``sample_actions`` draws each row's actions with that row's probabilities."""
    kinds = np.array([[0.9, 0.1], [0.3, 0.7], [0.5, 0.5]])
    n = 4000
    probs = np.tile(kinds, (n, 1))
    got = _actions(ctx, probs, "sample_actions(probs) on 12000 rows")
    freq = np.array([np.mean(got[k::3] == 1) for k in range(3)])
    ctx.details["frequency_of_action_1"] = {str(kinds[k].tolist()): round(float(freq[k]), 4) for k in range(3)}
    if np.all(np.isclose(freq, kinds[:, 1], atol=0.03)):
        return
    if np.all(got == got[0]):
        hint = " Every row got the same action: draw one action per row, each from its own distribution."
    elif np.allclose(freq, (kinds[:, 1] > 0.5).astype(float), atol=0.01):
        hint = " That is the most probable action of each row (argmax): sample from the distribution instead."
    else:
        hint = " Draw action a with probability probs[i, a] in row i, e.g. with np.random.choice(n_actions, p=row)."
    rows = ", ".join(f"{kinds[k].tolist()}: {freq[k]:.3f} (expected {kinds[k, 1]:.1f})" for k in range(3))
    raise CheckFailed(f"sample_actions on 4000 copies each of three rows: the frequency of action 1 was {rows}, "
                      f"outside the tolerance of 0.03.{hint}")


# ----------------------------------------------------------------- question 3: get_cumulative_rewards


def check_q3_course_example(ctx: CheckContext) -> None:
    """``get_cumulative_rewards([0, 0, 1, 0, 0, 1, 0], 0.9)``: the course's example."""
    rewards = [0, 0, 1, 0, 0, 1, 0]
    expected = np.array([1.40049, 1.5561, 1.729, 0.81, 0.9, 1.0, 0.0])
    what = "get_cumulative_rewards([0, 0, 1, 0, 0, 1, 0], gamma=0.9)"
    got = ctx.expect_shape(ctx.student.call("get_cumulative_rewards", rewards, 0.9), (7,), what=what)
    if _same(got, expected, atol=1e-8):
        return
    hints = {
        "ints": (np.array([1, 1, 1, 0, 0, 1, 0]), "The values were truncated to integers: build the output as a "
                 "float array (np.zeros(len(rewards)) is float; np.zeros_like of integer rewards is not)."),
        "undiscounted": (np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 0.0]),
                         "gamma was not applied: G_t = r_t + gamma * G_{t+1}."),
        "forward": (np.array([0.0, 0.0, 1.0, 0.9, 0.81, 1.729, 1.5561]),
                    "The returns accumulate from the start: G_t sums the rewards from step t onwards, so go "
                    "backwards from the last step (or reverse the result)."),
    }
    hint = next((" " + text for value, text in hints.values() if _same(got, value, atol=1e-8)), "")
    raise CheckFailed(f"{what}: expected {describe(expected)}, got {describe(got)}.{hint}")


# ----------------------------------------------------------------- question 4: to_one_hot


def one_hot_of(ctx: CheckContext, labels: Sequence[int], ndims: int, dtype: str = "int64") -> np.ndarray:
    """The student's ``to_one_hot`` of a torch tensor of ``labels`` (via the harness), as floats."""
    install_harness(ctx)
    what = f"to_one_hot(torch.tensor({list(labels)}, dtype=torch.{dtype}), {ndims})"
    report = harness_call(ctx, "call_one_hot", student_ref("to_one_hot"), np.asarray(labels), ndims, dtype,
                          doing=f"While the grader called {what}")
    if not report.get("is_tensor"):
        raise CheckFailed(f"{what} should return a torch tensor, got a {report.get('type')}.")
    if not str(report.get("dtype", "")).startswith(("float", "bfloat")):
        raise CheckFailed(f"{what} should return a float tensor (it multiplies log-probabilities), got dtype "
                          f"{report.get('dtype')}. Use torch.zeros(...) (float) or .float().")
    return ctx.expect_shape(report["value"], (len(labels), ndims), what=what)


def check_q4_one_hot_simple(ctx: CheckContext) -> None:
    """``to_one_hot`` of three labels in three classes."""
    require(ctx, "to_one_hot")
    expected = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    got = one_hot_of(ctx, [0, 2, 1], 3)
    if not _same(got, expected):
        raise CheckFailed(f"to_one_hot(torch.tensor([0, 2, 1]), 3): expected {describe(expected)}, got "
                          f"{describe(got)}. Row i has a single 1, in column y[i].")


# ----------------------------------------------------------------- question 5: compute_loss


def check_q5_loss_is_scalar(ctx: CheckContext) -> None:
    """``compute_loss`` returns a finite scalar tensor whose gradient reaches the network passed to it."""
    require(ctx, "compute_loss")
    install_harness(ctx)
    report = loss_reports(ctx, "compute_loss", SESSION, GAMMA, [0.01], phase=FIXED_PHASE)[0]
    if _grads_all_missing(report.get("grads")):
        raise CheckFailed("compute_loss(model, ...) returned a loss with no gradient towards the network passed "
                          "as its first argument: compute the logits with that argument (`model(states)`), "
                          "not with another network.")


def check_q5_loss_value(ctx: CheckContext) -> None:
    """The REINFORCE term of ``compute_loss`` on a fixed session (entropy_coef = 0), to 1e-6."""
    require(ctx, "compute_loss")
    install_harness(ctx)
    report = loss_reports(ctx, "compute_loss", SESSION, GAMMA, [0.0], phase=FIXED_PHASE)[0]
    got, expected = float(report["value"]), PINNED["loss"]["right"]
    what = "compute_loss on the fixed six-step session (gamma = 0.9, entropy_coef = 0)"
    if abs(got - expected) <= 1e-6 + 1e-6 * abs(expected):
        return
    hint = _hint(got, PINNED["loss"], LOSS_HINTS, rtol=1e-4, atol=1e-7)
    if not hint and abs(got) < 1e-7:
        hint = (" The loss is 0: after your normalisation every weight G_t is 0. Normalise the returns of the "
                "session as one array of T numbers (mean and std over the steps, not over an axis of length 1).")
    raise CheckFailed(f"{what}: expected {describe(expected)}, got {describe(got)}.{hint}")


def check_q5_entropy_term(ctx: CheckContext) -> None:
    """The entropy bonus: ``compute_loss(c=0.1) - compute_loss(c=0)`` is -0.1 times the mean entropy."""
    require(ctx, "compute_loss")
    install_harness(ctx)
    without, with_bonus = loss_reports(ctx, "compute_loss", SESSION, GAMMA, [0.0, ENTROPY_CHECK_COEF],
                                       phase=FIXED_PHASE)
    got = float(with_bonus["value"]) - float(without["value"])
    expected = PINNED["entropy"]["right"]
    what = (f"compute_loss(..., entropy_coef={ENTROPY_CHECK_COEF}) - compute_loss(..., entropy_coef=0) on the "
            "fixed session")
    ctx.details["entropy_term"] = {"got": round(got, 8), "expected": round(expected, 8)}
    if abs(got - expected) <= 2e-6:
        return
    hint = _hint(got, PINNED["entropy"], ENTROPY_HINTS, rtol=1e-3, atol=1e-6)
    if not hint and abs(got) < 1e-7:
        hint = " The loss does not change with entropy_coef: subtract entropy_coef * (mean entropy) from it."
    raise CheckFailed(f"{what}: expected {describe(expected)} (= -{ENTROPY_CHECK_COEF} x the mean entropy of the "
                      f"policy over the six states), got {describe(got)}.{hint}")


# ----------------------------------------------------------------- question 7: compute_advantages


def check_q7_advantages_simple(ctx: CheckContext) -> None:
    """``compute_advantages([1, 1, 1], [0.5, 1.0, 0.2], 0.9)``."""
    rewards, values = [1.0, 1.0, 1.0], np.array([0.5, 1.0, 0.2])
    expected = np.array(PINNED["advantages"])
    what = "compute_advantages([1, 1, 1], values=[0.5, 1.0, 0.2], gamma=0.9)"
    got = ctx.expect_shape(ctx.student.call("compute_advantages", rewards, values, 0.9), (3,), what=what)
    if _same(got, expected, atol=1e-8):
        return
    returns = np.array([2.71, 1.9, 1.0])
    hint = _hint(got, {"returns": returns, "sign": -expected}, {
        "returns": "These are the returns G_t: subtract the baseline V(s_t).",
        "sign": "The sign is flipped: the advantage is G_t - V(s_t).",
    }, atol=1e-8)
    raise CheckFailed(f"{what}: expected {describe(expected)}, got {describe(got)}.{hint}")


# ----------------------------------------------------------------- question 8: the baseline's losses


def baseline_report(ctx: CheckContext, session: Any, gamma: float, coef: float, phases: tuple[float, float]
                    ) -> dict[str, Any]:
    """``harness.baseline_report`` for the student's ``compute_baseline_losses``, checked to be two scalar losses."""
    report = harness_call(ctx, "baseline_report", student_ref("compute_baseline_losses"), session, gamma, coef,
                          phases, doing="While the grader called compute_baseline_losses on networks with fixed "
                                        "weights")
    if not report.get("pair"):
        raise CheckFailed("compute_baseline_losses should return a pair (policy_loss, value_loss), got a "
                          f"{report.get('type')}.")
    for key in ("policy_loss", "value_loss"):
        scalar_loss_problem(report[key], f"the {key} of compute_baseline_losses")
    return report


def check_q8_no_leak(ctx: CheckContext) -> None:
    """The baseline gets no gradient from the policy loss, and the policy none from the value loss."""
    require(ctx, "compute_baseline_losses")
    install_harness(ctx)
    report = baseline_report(ctx, SESSION, GAMMA, 0.01, (FIXED_PHASE, 0.5))
    n = int(report["n_policy_params"])
    policy_grads, value_grads = report["policy_loss"]["grads"], report["value_loss"]["grads"]
    leaks = {"value network from the policy loss": policy_grads[n:],
             "policy network from the value loss": value_grads[:n]}
    ctx.details["gradient_norms"] = {
        name: float(sum(0.0 if g is None else float(np.sum(np.asarray(g) ** 2)) for g in grads) ** 0.5)
        for name, grads in {"policy_loss->policy": policy_grads[:n], "policy_loss->value": policy_grads[n:],
                            "value_loss->policy": value_grads[:n], "value_loss->value": value_grads[n:]}.items()}
    if not _grads_all_missing(leaks["value network from the policy loss"]):
        raise CheckFailed("The baseline leaks gradient: policy_loss.backward() changes the value network. The "
                          "advantages G_t - V(s_t) must be constants for the policy loss: compute them from "
                          "values.detach() (or from numpy values), so that only value_loss trains the baseline.")
    if not _grads_all_missing(leaks["policy network from the value loss"]):
        raise CheckFailed("value_loss has a gradient towards the policy network: it should only depend on "
                          "value_model(states) and the returns.")
    if _grads_all_missing(policy_grads[:n]):
        raise CheckFailed("policy_loss has no gradient towards the policy network passed as the first argument: "
                          "compute log pi(a|s) from model(states).")
    if _grads_all_missing(value_grads[n:]):
        raise CheckFailed("value_loss has no gradient towards the value network passed as the second argument: "
                          "compute V(s) = value_model(states) with gradient (no .detach() there).")


# ----------------------------------------------------------------- question 10: the bandit


BANDIT_LOGITS = np.array([0.0, 1.0, -1.0])
BANDIT_ACTIONS = np.array([0, 2, 1, 1])
BANDIT_REWARDS = np.array([1.0, 0.0, 2.0, 3.0])


def check_q10_samples_simple(ctx: CheckContext) -> None:
    """``bandit_gradient_samples`` on four pulls of a three-armed bandit with baseline 1."""
    expected = np.array(PINNED["bandit"])
    what = "bandit_gradient_samples([0, 1, -1], [0, 2, 1, 1], [1, 0, 2, 3], baseline=1.0)"
    got = ctx.expect_shape(ctx.student.call("bandit_gradient_samples", BANDIT_LOGITS, BANDIT_ACTIONS,
                                            BANDIT_REWARDS, 1.0), (4, 3), what=what)
    if _same(got, expected, atol=1e-8):
        return
    unshifted = expected * (BANDIT_REWARDS / np.where(BANDIT_REWARDS == 1.0, 1.0, BANDIT_REWARDS - 1.0))[:, None]
    hint = ""
    if _same(got, -expected, atol=1e-8):
        hint = " The sign is flipped: grad log pi(a) = onehot(a) - softmax(logits)."
    elif _same(got[1:], unshifted[1:], atol=1e-8):
        hint = " The baseline was not subtracted: use r_i - b."
    raise CheckFailed(f"{what}: expected {describe(expected)}, got {describe(got)}. Row i is "
                      f"(r_i - b) * (onehot(a_i) - softmax(logits)).{hint}")


BANDIT_EXPERIMENT = {"logits": [0.5, 0.0, -0.5], "arm_means": [11.0, 12.0, 14.0]}
"""The three-armed bandit of the unbiasedness experiment: its policy's logits and the arms' mean rewards."""


def bandit_experiment(ctx: CheckContext, n: int = 20000) -> dict[str, Any]:
    """Estimate the gradient of a three-armed bandit with the student's estimator and several baselines."""
    logits = np.array(BANDIT_EXPERIMENT["logits"])
    arm_means = np.array(BANDIT_EXPERIMENT["arm_means"])
    probs = np.array(PINNED["bandit_experiment"]["probs"])  # softmax(logits), stored: the method is the student's
    exact = np.array(PINNED["bandit_experiment"]["exact_gradient"])
    actions = ctx.rng.choice(3, size=n, p=probs)
    rewards = arm_means[actions] + ctx.rng.normal(0.0, 1.0, size=n)
    earlier = float(np.mean(arm_means[ctx.rng.choice(3, size=200, p=probs)] + ctx.rng.normal(0.0, 1.0, size=200)))
    out: dict[str, Any] = {"exact_gradient": exact.round(5).tolist(), "samples": n, "baselines": {}}
    for label, baseline in (("b = 0", 0.0), ("b = 5", 5.0), (f"b = {earlier:.3f} (an earlier batch's mean)", earlier)):
        what = f"bandit_gradient_samples(... {n} pulls ..., baseline={baseline:g})"
        samples = ctx.expect_shape(ctx.student.call("bandit_gradient_samples", logits, actions, rewards, baseline),
                                   (n, 3), what=what)
        mean = samples.mean(axis=0)
        sem = samples.std(axis=0, ddof=1) / math.sqrt(n)
        out["baselines"][label] = {"mean": mean.round(5).tolist(), "standard_error": sem.round(5).tolist(),
                                   "total_variance": round(float(samples.var(axis=0).sum()), 5),
                                   "within_5_standard_errors": bool(np.all(np.abs(mean - exact) <= 5 * sem + 1e-12))}
    return out


def check_q10_unbiased_on_a_bandit(ctx: CheckContext) -> None:
    """With a constant baseline, the mean of the student's estimates matches the exact gradient; variance drops."""
    result = bandit_experiment(ctx)
    ctx.details["experiment"] = result
    rows = result["baselines"]
    for label, row in rows.items():
        if not row["within_5_standard_errors"]:
            raise CheckFailed(f"On a three-armed bandit with rewards around 12, the mean of your {result['samples']} "
                              f"estimates with {label} is {row['mean']}, more than 5 standard errors "
                              f"({row['standard_error']}) from the exact gradient {result['exact_gradient']}. Each "
                              "row should be (r_i - b) * (onehot(a_i) - softmax(logits)).")
    variances = [row["total_variance"] for row in rows.values()]
    if not variances[2] < variances[0]:
        raise CheckFailed(f"With a baseline close to the mean reward the estimates should vary much less than "
                          f"with b = 0; your total variances: {variances}. Subtract the baseline from each reward.")


def check_q10_answer_format(ctx: CheckContext) -> None:
    """``unbiased_baselines`` is a set of option numbers from 1 to 5."""
    value = ctx.student.get("unbiased_baselines")
    if isinstance(value, Opaque) or not isinstance(value, (set, frozenset, list, tuple)):
        raise CheckFailed(f"`unbiased_baselines` should be a set of option numbers such as {{1, 4}}, got "
                          f"{describe(value)}.")
    for item in value:
        if isinstance(item, (bool, np.bool_)) or not isinstance(item, (int, np.integer)) or not 1 <= int(item) <= 5:
            raise CheckFailed(f"`unbiased_baselines` should hold option numbers 1 to 5 (ints), but it holds "
                              f"{describe(item)}.")

