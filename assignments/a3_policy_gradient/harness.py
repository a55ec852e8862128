"""Grader helpers for Assignment 3 that run on the student's side of the boundary.

The checks send this file's text with ``ctx.student.harness(code)``; its
functions are then called as ``harness:NAME`` with the student's functions
and network passed by reference. It holds no secrets: no expected value and
no reference solution, only the fixed protocol that the notebook's
instructor cells also show (the network architecture, the optimiser, the
batch update). The grader imports the same file in its own process to build
identical networks for the reference computations.

Everything returned is plain data (numbers, lists, dicts, numpy arrays), so
it crosses the boundary unchanged. Student code that raises inside a helper
surfaces as a ``StudentCodeError`` of the helper's call, which the checks
reword.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import nn

STATE_DIM = 4
"""CartPole-v1 observations: cart position, cart velocity, pole angle, pole angular velocity."""
N_ACTIONS = 2
"""CartPole-v1 actions: push left (0), push right (1)."""
HIDDEN_SIZE = 16
"""Width of the one hidden layer of the policy and value networks (fixed by the instructor's cell)."""

# ----------------------------------------------------------------- the fixed networks


def make_policy_network() -> nn.Sequential:
    """The policy network of the notebook's instructor cell: logits of the two actions."""
    return nn.Sequential(nn.Linear(STATE_DIM, HIDDEN_SIZE), nn.ReLU(), nn.Linear(HIDDEN_SIZE, N_ACTIONS))


def make_value_network() -> nn.Sequential:
    """The state-value network of the notebook's instructor cell: one number per state."""
    return nn.Sequential(nn.Linear(STATE_DIM, HIDDEN_SIZE), nn.ReLU(), nn.Linear(HIDDEN_SIZE, 1))


def fixed_init_(net: nn.Module, phase: float = 0.0) -> nn.Module:
    """Set every parameter to a fixed, RNG-free pattern, so that losses and gradients can be compared exactly.

    Parameter ``k`` (in ``net.parameters()`` order) gets ``2.5 sin(0.73 i + 1.3 k + phase) / sqrt(fan_in)``
    for its entries ``i = 0, 1, ...``: not constant (a constant network gives every action the same
    probability, and the entropy's gradient vanishes there), but the same on every machine.
    """
    with torch.no_grad():
        for k, p in enumerate(net.parameters()):
            i = torch.arange(p.numel(), dtype=torch.float64)
            fan_in = p.shape[1] if p.dim() == 2 else p.shape[0]
            values = 2.5 * torch.sin(0.73 * i + 1.3 * k + phase) / math.sqrt(fan_in)
            p.copy_(values.reshape(p.shape).to(p.dtype))
    return net


def architecture_problem(net: Any, expected: nn.Module, name: str) -> str | None:
    """Why ``net`` is not the instructor's network ``expected`` (``None`` if it is)."""
    if not isinstance(net, nn.Module):
        return f"`{name}` should be the torch network made by the instructor's cell, got a {type(net).__name__}."
    got = [(type(m).__name__, tuple(p.shape for p in m.parameters(recurse=False)))
           for m in net.modules() if m is not net]
    want = [(type(m).__name__, tuple(p.shape for p in m.parameters(recurse=False)))
            for m in expected.modules() if m is not expected]
    if type(net) is not type(expected) or got != want:
        return (f"`{name}` is not the network of the instructor's cell ({expected}); the grader trains that "
                "network, so run the instructor's cell as given and do not redefine the name.")
    return None


def _states_tensor(states: Any) -> torch.Tensor:
    return torch.as_tensor(np.asarray(states, dtype=np.float32))


def probs_of(net: nn.Module, states: Any) -> np.ndarray:
    """Action probabilities of ``net`` for a batch of states, computed by the grader's code."""
    with torch.no_grad():
        return torch.softmax(net(_states_tensor(states)), dim=-1).double().numpy()


# ----------------------------------------------------------------- unit-check probes


def probe_model(model: Any, phase: float, states: Any) -> dict[str, Any]:
    """Give the student's ``model`` fixed weights and return its probabilities (and logits) for ``states``."""
    problem = architecture_problem(model, make_policy_network(), "model")
    if problem:
        return {"problem": problem}
    fixed_init_(model, phase)
    with torch.no_grad():
        logits = model(_states_tensor(states)).double()
    # The probabilities normalised over the batch instead of the actions: the usual mistake, for a hint.
    return {"problem": None, "probs": probs_of(model, states), "logits": logits.numpy(),
            "batch_probs": torch.softmax(logits, dim=0).numpy()}


def call_one_hot(fn: Any, labels: Any, ndims: int, dtype: str) -> dict[str, Any]:
    """Call ``to_one_hot`` on a torch tensor of ``labels`` (the kind ``train_on_session`` passes)."""
    out = fn(torch.as_tensor(np.asarray(labels), dtype=getattr(torch, dtype)), ndims)
    if not isinstance(out, torch.Tensor):
        return {"is_tensor": False, "type": type(out).__name__}
    return {"is_tensor": True, "dtype": str(out.dtype).replace("torch.", ""), "value": out.detach().double().numpy()}


def _loss_summary(loss: Any, params: list[torch.nn.Parameter]) -> dict[str, Any]:
    if not isinstance(loss, torch.Tensor):
        return {"is_tensor": False, "type": type(loss).__name__}
    info: dict[str, Any] = {"is_tensor": True, "shape": tuple(loss.shape), "requires_grad": bool(loss.requires_grad),
                            "value": float(loss.detach().double().reshape(-1)[0]) if loss.numel() else None}
    if loss.numel() == 1 and loss.requires_grad:
        grads = torch.autograd.grad(loss.reshape(()), params, retain_graph=True, allow_unused=True)
        info["grads"] = [None if g is None else g.detach().double().numpy() for g in grads]
    return info


def _session(session: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    states, actions, rewards = session
    return (np.asarray(states, dtype=np.float32), np.asarray(actions, dtype=np.int64),
            np.asarray(rewards, dtype=np.float32))


def loss_report(fn: Any, session: Any, gamma: float, entropy_coefs: list[float], phase: float) -> list[dict]:
    """Call ``compute_loss`` on a fixed-weight network for each entropy coefficient; value and gradients."""
    net = fixed_init_(make_policy_network(), phase)
    params = list(net.parameters())
    reports = []
    for coef in entropy_coefs:
        states, actions, rewards = _session(session)
        reports.append(_loss_summary(fn(net, states, actions, rewards, gamma=gamma, entropy_coef=coef), params))
    return reports


def baseline_report(fn: Any, session: Any, gamma: float, entropy_coef: float, phases: tuple[float, float]
                    ) -> dict[str, Any]:
    """Call ``compute_baseline_losses`` on fixed-weight networks; each loss's gradients towards both networks."""
    policy = fixed_init_(make_policy_network(), phases[0])
    value = fixed_init_(make_value_network(), phases[1])
    states, actions, rewards = _session(session)
    out = fn(policy, value, states, actions, rewards, gamma=gamma, entropy_coef=entropy_coef)
    if not isinstance(out, (tuple, list)) or len(out) != 2:
        return {"pair": False, "type": type(out).__name__}
    params = list(policy.parameters()) + list(value.parameters())
    n_policy = len(list(policy.parameters()))
    report: dict[str, Any] = {"pair": True, "n_policy_params": n_policy}
    for key, loss in zip(("policy_loss", "value_loss"), out, strict=True):
        report[key] = _loss_summary(loss, params)
    return report
