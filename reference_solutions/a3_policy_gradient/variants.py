"""Known-wrong variants of the Assignment 3 solution, and the in-process student side they run in.

A variant replaces the solution region of some answer cells of the solution notebook (the cells
that define a name, as a student would edit them). The calibration script
(``calibrate.py``), the tests (``tests/assignments/test_a3_variants.py``) and the example submissions
(``examples/make_examples.py``) all build their notebooks with :func:`fill` and run them with
:func:`local_student`: the notebook's graded cells executed in-process, behind
:class:`grader.boundary.local.LocalStudent`, so that the real check functions see exactly the plain data they
would see across the sandbox boundary.

Each variant lists the checks it must fail (score below full marks). The learning checks appear
there for the variants that stop the policy from learning and for those whose loss is not the declared
one: graded, the gradient audit against the reference's loss stops their training
(``grader.checks.rl.audit``); in a student's own check, without the reference, they still learn. The
calibration table (``docs/calibration/a3_policy_gradient.md``) shows how each fares in training.
"""

from __future__ import annotations

import re
import textwrap
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import nbformat

from grader.boundary.local import LocalStudent
from grader.course.notebook import code_cells

HERE = Path(__file__).resolve().parent
SOLUTION = HERE / "a3_policy_gradient_solution.ipynb"

BEGIN, END = "### BEGIN SOLUTION", "### END SOLUTION"
STUB = "# YOUR CODE HERE\nraise NotImplementedError()"
_REGION = re.compile(r"^([ \t]*)### BEGIN SOLUTION[ \t]*\n(.*?)^[ \t]*### END SOLUTION[ \t]*$", re.M | re.S)


# ----------------------------------------------------------------- notebooks


def answer_name(source: str) -> str | None:
    """The name a code cell answers: the function it defines or the variable its solution assigns."""
    if BEGIN not in source:
        return None
    match = re.search(r"^def (\w+)\(", source, re.M) or re.search(rf"{BEGIN}\n(?:#.*\n)*(\w+) =", source)
    return match.group(1) if match else None


def replace_region(source: str, body: str | None) -> str:
    """Replace the solution region of ``source`` by ``body`` (``None``: keep the solution, drop the markers)."""
    def repl(match: re.Match[str]) -> str:
        indent = match.group(1)
        text = textwrap.dedent(match.group(2)).strip("\n") if body is None else textwrap.dedent(body).strip("\n")
        return textwrap.indent(text, indent, lambda line: bool(line.strip()))

    return _REGION.sub(repl, source)


def fill(answers: Mapping[str, str | None], nb: nbformat.NotebookNode | None = None) -> nbformat.NotebookNode:
    """The solution notebook with the answer to each name in ``answers`` replaced; no markers left."""
    out = nbformat.from_dict(nb if nb is not None else nbformat.read(SOLUTION, as_version=4))
    unknown = set(answers)
    for cell in out.cells:
        if cell.cell_type == "markdown":  # a written answer (graded by a TA): the model answer, markers removed
            cell.source = "\n".join(line for line in cell.source.split("\n")
                                    if line.strip() not in ("<!-- BEGIN SOLUTION -->", "<!-- END SOLUTION -->"))
            continue
        if cell.cell_type != "code":
            continue
        name = answer_name(cell.source)
        if name is None:
            continue
        unknown.discard(name)
        cell.source = replace_region(cell.source, answers.get(name))
        cell.outputs, cell.execution_count = [], None
    if unknown:
        raise KeyError(f"no solution cell answers {sorted(unknown)}")
    return out


def local_student(nb: nbformat.NotebookNode) -> LocalStudent:
    """Run the notebook's graded cells in-process, as the grader would (a failing cell is skipped)."""
    ns: dict[str, Any] = {"__name__": "__notebook__"}
    for cell in code_cells(nb):
        if cell.skip:
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                exec(compile(cell.source, f"<cell {cell.label}>", "exec"), ns)  # noqa: S102 - our own notebooks
        except Exception:  # noqa: S112 - a broken cell is part of some examples; the grader goes on too
            continue
    return LocalStudent(ns)


# ----------------------------------------------------------------- the known-wrong variants

_LOSS_HEAD = """
states = torch.as_tensor(np.asarray(states), dtype=torch.float32)
actions = torch.as_tensor(np.asarray(actions), dtype=torch.int64)
returns = np.asarray(get_cumulative_rewards(rewards, gamma))
returns = (returns - returns.mean()) / (returns.std() + 1e-8)
returns = torch.as_tensor(returns, dtype=torch.float32)
logits = model(states)
log_probs = torch.log_softmax(logits, dim=-1)
probs = torch.exp(log_probs)
log_probs_for_actions = torch.sum(log_probs * to_one_hot(actions, logits.shape[-1]), dim=1)
entropy = -torch.sum(probs * log_probs, dim=1).mean()
J_hat = torch.mean(log_probs_for_actions * returns)
"""

_BASELINE_HEAD = """
states = torch.as_tensor(np.asarray(states), dtype=torch.float32)
actions = torch.as_tensor(np.asarray(actions), dtype=torch.int64)
values = value_model(states).reshape(-1)
returns = torch.as_tensor(get_cumulative_rewards(rewards, gamma), dtype=torch.float32)
advantages = compute_advantages(rewards, values.detach().numpy(), gamma)
advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
advantages = torch.as_tensor(advantages, dtype=torch.float32)
"""

_BASELINE_TAIL = """
logits = model(states)
log_probs = torch.log_softmax(logits, dim=-1)
probs = torch.exp(log_probs)
log_probs_for_actions = torch.sum(log_probs * to_one_hot(actions, logits.shape[-1]), dim=1)
entropy = -torch.sum(probs * log_probs, dim=1).mean()
value_loss = torch.mean((values - returns) ** 2)
"""

SIGN_FLIP = {
    # J_hat is minimised instead of maximised: the policy learns to drop the pole.
    "compute_loss": _LOSS_HEAD + "return J_hat - entropy_coef * entropy",
    "compute_baseline_losses": _BASELINE_HEAD + _BASELINE_TAIL + """
policy_loss = torch.mean(log_probs_for_actions * advantages) - entropy_coef * entropy
return policy_loss, value_loss
""",
}

NO_DISCOUNT = {
    # gamma is ignored: G_t is the plain sum of the rewards from t on.
    "get_cumulative_rewards": "return np.cumsum(np.asarray(rewards, dtype=np.float64)[::-1])[::-1].copy()",
}

ENTROPY_WRONG_SIGN = {
    # The entropy is penalised instead of rewarded: the policy is pushed to be deterministic early.
    "compute_loss": _LOSS_HEAD + "return -J_hat + entropy_coef * entropy",
    "compute_baseline_losses": _BASELINE_HEAD + _BASELINE_TAIL + """
policy_loss = -torch.mean(log_probs_for_actions * advantages) + entropy_coef * entropy
return policy_loss, value_loss
""",
}

BASELINE_LEAK = {
    # The advantages are computed in torch from `values` itself, not from values.detach(): the policy
    # loss's gradient flows into the value network.
    "compute_baseline_losses": """
states = torch.as_tensor(np.asarray(states), dtype=torch.float32)
actions = torch.as_tensor(np.asarray(actions), dtype=torch.int64)
values = value_model(states).reshape(-1)
returns = torch.as_tensor(get_cumulative_rewards(rewards, gamma), dtype=torch.float32)
advantages = returns - values
advantages = (advantages - advantages.mean()) / (advantages.std(unbiased=False) + 1e-8)
""" + _BASELINE_TAIL + """
policy_loss = -torch.mean(log_probs_for_actions * advantages) - entropy_coef * entropy
return policy_loss, value_loss
""",
}

WRONG_AXIS = {
    # The returns are kept as a column (T, 1) to broadcast against the log-probabilities, and normalised
    # along axis 1, of length 1: every normalised return is 0 and only the entropy bonus is left.
    "compute_loss": """
states = torch.as_tensor(np.asarray(states), dtype=torch.float32)
actions = torch.as_tensor(np.asarray(actions), dtype=torch.int64)
returns = torch.as_tensor(get_cumulative_rewards(rewards, gamma), dtype=torch.float32)[:, None]
returns = (returns - returns.mean(dim=1, keepdim=True)) / (returns.std(dim=1, unbiased=False, keepdim=True) + 1e-8)
logits = model(states)
log_probs = torch.log_softmax(logits, dim=-1)
probs = torch.exp(log_probs)
log_probs_for_actions = torch.sum(log_probs * to_one_hot(actions, logits.shape[-1]), dim=1, keepdim=True)
entropy = -torch.sum(probs * log_probs, dim=1).mean()
return -torch.mean(log_probs_for_actions * returns) - entropy_coef * entropy
""",
    "compute_baseline_losses": """
states = torch.as_tensor(np.asarray(states), dtype=torch.float32)
actions = torch.as_tensor(np.asarray(actions), dtype=torch.int64)
values = value_model(states).reshape(-1)
returns = torch.as_tensor(get_cumulative_rewards(rewards, gamma), dtype=torch.float32)
advantages = torch.as_tensor(compute_advantages(rewards, values.detach().numpy(), gamma),
                             dtype=torch.float32)[:, None]
advantages = (advantages - advantages.mean(dim=1, keepdim=True)) / (
    advantages.std(dim=1, unbiased=False, keepdim=True) + 1e-8)
""" + _BASELINE_TAIL + """
policy_loss = -torch.mean(log_probs_for_actions[:, None] * advantages) - entropy_coef * entropy
return policy_loss, value_loss
""",
}

UNNORMALISED = {
    # Not a bug the issue names, but a common omission: raw returns-to-go as the weights. Right in
    # principle (REINFORCE is unbiased without a baseline), wrong against the notebook's definition.
    "compute_loss": _LOSS_HEAD.replace("returns = (returns - returns.mean()) / (returns.std() + 1e-8)\n", "")
    + "return -J_hat - entropy_coef * entropy",
}


@dataclass(frozen=True)
class Variant:
    """A known-wrong solution and the checks that must catch it."""

    name: str
    answers: Mapping[str, str | None]
    description: str
    fails: frozenset[str]
    """Checks this variant must not get full marks on; every other check must still pass."""
    learning: tuple[str, ...] = field(default=("q6_reinforce_learns", "q9_baseline_learns"))
    """Learning checks the calibration runs this variant through (those its answers can affect)."""


VARIANTS: dict[str, Variant] = {v.name: v for v in (
    Variant("sign_flip", SIGN_FLIP, "the policy-gradient term with the wrong sign (both losses)",
            frozenset({"q5_loss_value", "q5_loss_and_gradient", "q5_loss_edge_cases", "q6_reinforce_learns",
                       "q8_baseline_values", "q8_baseline_gradients", "q9_baseline_learns"})),
    Variant("no_discount", NO_DISCOUNT, "get_cumulative_rewards ignores gamma",
            frozenset({"q3_course_example", "q3_fixed_cases", "q3_random", "q5_loss_value", "q5_loss_and_gradient",
                       "q5_loss_edge_cases", "q7_advantages_simple", "q7_advantages_random", "q8_baseline_values",
                       "q8_baseline_gradients", "q6_reinforce_learns", "q9_baseline_learns"})),
    Variant("entropy_wrong_sign", ENTROPY_WRONG_SIGN, "the entropy bonus added to the loss (both losses)",
            frozenset({"q5_entropy_term", "q5_loss_and_gradient", "q5_loss_edge_cases", "q8_baseline_values",
                       "q8_baseline_gradients", "q6_reinforce_learns", "q9_baseline_learns"})),
    Variant("baseline_leak", BASELINE_LEAK, "advantages from values without .detach(): the baseline gets the "
            "policy loss's gradient", frozenset({"q8_no_leak"}), learning=("q9_baseline_learns",)),
    Variant("wrong_axis", WRONG_AXIS, "returns (and advantages) normalised along an axis of length 1: all zero",
            frozenset({"q5_loss_value", "q5_loss_and_gradient", "q5_loss_edge_cases", "q6_reinforce_learns",
                       "q8_baseline_values", "q8_baseline_gradients", "q9_baseline_learns"})),
    Variant("unnormalised", UNNORMALISED, "(informative) raw returns-to-go, not normalised",
            frozenset({"q5_loss_value", "q5_loss_and_gradient", "q5_loss_edge_cases", "q6_reinforce_learns"}),
            learning=("q6_reinforce_learns",)),
)}
