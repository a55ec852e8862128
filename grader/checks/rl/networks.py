"""The grader's own copies of a training's torch networks: it holds the weights the student side only borrows.

A policy-gradient training (:mod:`grader.checks.rl.pg`) keeps the policy (and value) network in the
grader's process: the student side is sent the weights before each batch and each loss, answers the
actions, probabilities and gradients, and the grader applies the optimiser step to its own copy. The
copy comes from the assignment's public harness module (``model_factory = "harness:NAME"``: the
instructor's file, imported here as trusted code) or, for a factory defined in the notebook, from the
description the student side gives of the network it built (``nn.Sequential`` of torch's own layers,
rebuilt layer by layer: no code of the student's runs here).
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from grader.core.outcomes import CheckFailed
from grader.course.loading import load_module

__all__ = ["flat_weights", "grader_network", "harness_module", "shapes_of"]

def harness_module(path: Path) -> ModuleType:
    """The assignment's harness file imported in the grader's process (once per file content)."""
    name = "rlgrade_harness_" + hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    return sys.modules.get(name) or load_module(path, name)


def _layer(torch: Any, spec: Any) -> Any:
    nn = torch.nn
    if not isinstance(spec, dict) or not isinstance(spec.get("type"), str):
        raise ValueError("a layer description is not a table")
    kind = spec["type"]
    if kind == "Linear":
        inputs, outputs = int(spec["inputs"]), int(spec["outputs"])
        if not (0 < inputs <= 100_000 and 0 < outputs <= 100_000):
            raise ValueError("a Linear layer's sizes are out of range")
        return nn.Linear(inputs, outputs, bias=bool(spec.get("bias", True)))
    if kind == "LeakyReLU":
        return nn.LeakyReLU(float(spec.get("negative_slope", 0.01)))
    if kind in ("ReLU", "Tanh", "Sigmoid", "ELU", "GELU", "SiLU", "Softplus", "Identity"):
        return getattr(nn, kind)()
    raise ValueError(f"layer {kind!r} is not one the grader rebuilds")


def grader_network(factory: str, harness: ModuleType | None, described: Any, shapes: Any, what: str,
                   seed: int) -> Any:
    """The grader's network for ``factory`` (``harness:NAME`` of ``harness``, or a notebook name), from ``seed``.

    ``described`` and ``shapes`` are what the student side reported of the network it built; the grader's
    copy must have the same parameter shapes, or the training cannot be held here (a :class:`CheckFailed`
    that says why).
    """
    import torch  # noqa: PLC0415 - only policy-gradient trainings need torch (a second to import)

    torch.manual_seed(seed)
    if factory.startswith("harness:"):
        if harness is None:
            raise CheckFailed(f"{what}: the factory {factory} needs the protocol's harness module")
        net = getattr(harness, factory.removeprefix("harness:"))()
    else:
        if not isinstance(described, dict) or "layers" not in described:
            why = described.get("unsupported") if isinstance(described, dict) else "it could not be described"
            raise CheckFailed(f"{what}: the grader trains a copy of the network {factory}() makes, and cannot copy "
                              f"this one: {why}. Build it as torch.nn.Sequential of torch's layers, or give the "
                              "factory in the assignment's harness module (model_factory = \"harness:NAME\").")
        try:
            net = torch.nn.Sequential(*(_layer(torch, layer) for layer in described["layers"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckFailed(f"{what}: the description of the network {factory}() makes is not usable: {exc}") \
                from None
    if shapes_of(net) != [list(map(int, s)) for s in shapes]:
        raise CheckFailed(f"{what}: the network {factory}() makes on your side has parameters of shapes {shapes}, "
                          f"the instructor's has {shapes_of(net)}: run the instructor's cell as given.")
    return net


def shapes_of(net: Any) -> list[list[int]]:
    """The parameter shapes of a network, in ``parameters()`` order."""
    return [list(p.shape) for p in net.parameters()]


def flat_weights(net: Any) -> list[np.ndarray]:
    """The weights as float32 arrays (what the student side is sent), in ``parameters()`` order."""
    return [p.detach().numpy().astype(np.float32, copy=True) for p in net.parameters()]
