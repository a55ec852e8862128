"""Compute the numbers pinned in the public checks (``checks.PINNED``) from the reference.

The public checks must not contain the method, only its results on their fixed cases, and the
results of a few usual mistakes (to name them in the feedback). ``tests/assignments/test_a3_content.py`` asserts
that ``checks.PINNED`` equals :func:`pinned_values`; after changing a fixed case, run

    .venv/bin/python reference_solutions/a3_policy_gradient/public_values.py --write

which rewrites the ``PINNED = {...}`` block of ``assignments/a3_policy_gradient/checks.py`` (without
``--write`` it only prints the values).
"""

from __future__ import annotations

import importlib.util
import pprint
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
PUBLIC = HERE.parent.parent / "assignments" / "a3_policy_gradient"


def _load(name: str, path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def pinned_values() -> dict[str, Any]:
    """The right values of the public checks' fixed cases, and those of the mistakes they name."""
    ref = _load("a3_reference_for_pins", HERE / "reference.py")
    checks = _load("a3_checks_for_pins", PUBLIC / "checks.py")
    net = checks.HARNESS.fixed_init_(checks.HARNESS.make_policy_network(), checks.FIXED_PHASE)
    states, actions, rewards, gamma = checks.STATES, checks.ACTIONS, checks.REWARDS, checks.GAMMA
    n_steps = len(rewards)
    with torch.no_grad():
        lp = ref._log_probs(ref._double(net), states)

    def loss(weights: np.ndarray, coef: float = 0.0) -> float:
        with torch.no_grad():
            return float(ref._pg_loss(lp, actions, np.asarray(weights, dtype=float), coef))

    returns = ref.get_cumulative_rewards(rewards, gamma)
    forward = np.zeros(n_steps)
    acc = 0.0
    for t in range(n_steps):
        acc = float(rewards[t]) + gamma * acc
        forward[t] = acc
    right = loss(ref.normalise(returns))
    entropy = ref.mean_entropy(net, states)
    coef = checks.ENTROPY_CHECK_COEF
    sampled = float(-lp[np.arange(n_steps), actions].mean())
    return {
        "loss": {
            "right": right,
            "sign": -right,
            "unnormalised": loss(returns),
            "ddof1": loss((returns - returns.mean()) / (returns.std(ddof=1) + ref.NORM_EPS)),
            "undiscounted": loss(ref.normalise(ref.get_cumulative_rewards(rewards, 1.0))),
            "sum": n_steps * right,
            "forward": loss(ref.normalise(forward)),
        },
        "entropy": {
            "right": -coef * entropy,
            "sign": coef * entropy,
            "sum": -coef * n_steps * entropy,
            "sampled": -coef * sampled,
        },
        "advantages": ref.compute_advantages([1.0, 1.0, 1.0], [0.5, 1.0, 0.2], 0.9).round(12).tolist(),
        "bandit": ref.bandit_gradient_samples(checks.BANDIT_LOGITS, checks.BANDIT_ACTIONS, checks.BANDIT_REWARDS,
                                              1.0).tolist(),
        "bandit_experiment": _bandit_experiment(ref, checks),
    }


def _bandit_experiment(ref: ModuleType, checks: ModuleType) -> dict[str, list[float]]:
    """The policy and the exact policy gradient of the unbiasedness experiment's bandit."""
    probs = ref.softmax(np.asarray(checks.BANDIT_EXPERIMENT["logits"], dtype=float))
    means = np.asarray(checks.BANDIT_EXPERIMENT["arm_means"], dtype=float)
    return {"probs": probs.tolist(), "exact_gradient": (probs * (means - probs @ means)).tolist()}


def pinned_block(values: dict[str, Any]) -> str:
    """The ``PINNED = {...}`` assignment of ``checks.py`` for ``values``."""
    text = pprint.pformat(values, sort_dicts=False, width=105).replace("-0.0,", "0.0,").replace("-0.0]", "0.0]")
    lines = text[1:-1].split("\n")
    lines = ["    " + lines[0]] + ["   " + line for line in lines[1:]]
    return ("PINNED: dict[str, Any] = {\n    # Written by reference_solutions/a3_policy_gradient/public_values.py "
            "(a test keeps them in sync).\n" + "\n".join(lines) + ",\n}\n")


def write_pins(path: Path = PUBLIC / "checks.py") -> None:
    source = path.read_text(encoding="utf-8")
    start = source.index("PINNED: dict[str, Any] = {")
    end = source.index("\n}\n", start) + 3
    path.write_text(source[:start] + pinned_block(pinned_values()) + source[end:], encoding="utf-8")


if __name__ == "__main__":
    if "--write" in sys.argv[1:]:
        write_pins()
        print(f"updated {PUBLIC / 'checks.py'}")
    else:
        pprint.pprint(pinned_values(), sort_dicts=False, width=110)
