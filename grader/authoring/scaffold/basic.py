"""The ``basic`` kind: one function (the discounted return) with a public check, a hidden check and a reference."""

from __future__ import annotations

from typing import TYPE_CHECKING

from grader.authoring.notebook_builder import code, markdown
from grader.authoring.scaffold.kind import Kind, check_cell, intro

if TYPE_CHECKING:  # nbformat is imported when a notebook is made, not for `rlgrade --help`
    import nbformat

__all__ = ["BASIC"]

_TOML = """\
# {name}: scaffolded by `rlgrade new {name}`. Edit it freely; `rlgrade validate {name}` says when the
# assignment is right (the solution gets full marks, the blank template 0, regrades are identical).
#
# Each [[checks]] entry names a function: in checks.py beside this file for visibility = "visible"
# (students read and run those), in reference_solutions/{name}/hidden_checks.py for "hidden" (they run
# only when grading). Points are per check; a question's score is the sum of its checks' points.
# Bump `version` whenever checks or points change: results and the gradebook are keyed by it.

title = "{name}: a first question"
version = "1"
seed = {seed}                # base seed; each check's seed is derived from it, per student
preload = ["numpy"]          # imported once per sandbox, before any notebook runs

[limits]
cell_timeout_s = 30          # one notebook cell
submission_timeout_s = 300   # the whole notebook and all of its checks
check_timeout_s = 30         # one check; a [[checks]] entry may set its own timeout_s

# [files]
# data = ["data/episodes.csv"]   # public data files (paths inside this folder), copied next to the notebook

[[questions]]
id = "q1_discounted_return"
title = "1. The discounted return"

[[checks]]
name = "q1_small_cases"
question = "q1_discounted_return"
points = 1
visibility = "visible"
function = "check_q1_small_cases"
description = "discounted_return on three small episodes"

[[checks]]
name = "q1_random_episodes"
question = "q1_discounted_return"
points = 2
visibility = "hidden"
function = "check_q1_random_episodes"
description = "discounted_return agrees with the reference on random episodes"
"""

_CHECKS = '''\
"""Public checks of {name}: students can read them and run them with `rlgrade check`.

A check is a plain function of a CheckContext, named in assignment.toml. It reaches the
student's code only through ``ctx.student`` (``call`` a function, ``get`` a variable) and gets
plain data back. It passes by returning, fails by raising CheckFailed (the message is shown to
the student) and gives partial credit by returning a fraction or ``Partial(fraction, message)``.
Public checks may show the expected value when they fail: they are there to learn from.
"""

from __future__ import annotations

from grader.checks import CheckContext, as_number


def check_q1_small_cases(ctx: CheckContext) -> None:
    """``discounted_return`` on episodes small enough to work out by hand."""
    cases = [([1.0, 1.0], 0.5, 1.5), ([1.0, 2.0, 3.0], 0.9, 5.23), ([], 0.9, 0.0)]
    for rewards, gamma, expected in cases:
        what = f"discounted_return({rewards}, {gamma})"
        got = as_number(ctx.student.call("discounted_return", rewards, gamma), what=what)
        ctx.expect_close(got, expected, what=what)
'''

_HIDDEN = '''\
"""Hidden checks of {name}: private, they run only when grading and never reach students.

Hidden checks may compare with the reference implementation, ``ctx.reference`` (reference.py
beside this file). ``ctx.expect_close`` and ``ctx.expect_equivalent`` name the input that failed
but not the expected value. Draw random inputs from ``ctx.rng``: it is seeded per check and per
student, so a regrade draws the same inputs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from grader.checks import CheckContext


def _episode(rng: np.random.Generator) -> tuple[Any, float]:
    """A random episode (possibly empty) and a discount in [0, 1)."""
    rewards = rng.normal(0.0, 2.0, size=int(rng.integers(0, 25))).round(3)
    return rewards.tolist(), float(rng.uniform(0.0, 1.0))


def check_q1_random_episodes(ctx: CheckContext) -> None:
    """``discounted_return`` agrees with the reference on 20 random episodes."""
    ctx.expect_equivalent("discounted_return", ctx.reference.discounted_return, _episode, n=20)
'''

_REFERENCE = '''\
"""Reference implementation of {name}.

Private: only the hidden checks use it (as ``ctx.reference``), in the grader process. Keep the
names and arguments of the notebook's functions. `rlgrade validate {name} --mutants` mutates this
code (and the solution notebook's answers) to find what the checks miss.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def discounted_return(rewards: Sequence[float], gamma: float) -> float:
    """``G_0 = sum_t gamma^t r_t``; 0.0 for an empty episode."""
    weights = gamma ** np.arange(len(rewards))
    return float(np.dot(weights, np.asarray(rewards, dtype=float)))
'''

_QUESTION = r"""
## 1. The discounted return (3 points)

An episode gives rewards $r_0, r_1, \dots, r_{T-1}$. Its discounted return is
$G_0 = \sum_{t=0}^{T-1} \gamma^t r_t$ (and $0$ for an empty episode).

Write `discounted_return(rewards, gamma)`: `rewards` is a list or a 1-D array, return $G_0$ as a float.
"""

_ANSWER = '''
def discounted_return(rewards, gamma):
    """The discounted return G_0 of one episode's rewards."""
    ### BEGIN SOLUTION
    g = 0.0
    for r in reversed(list(rewards)):
        g = r + gamma * g  # G_t = r_t + gamma G_{t+1}
    return float(g)
    ### END SOLUTION
'''


def _cells(name: str) -> list[nbformat.NotebookNode]:
    return [
        intro(name),
        code("import numpy as np", id="imports", locked=True),
        markdown(_QUESTION, id="q1-text"),
        code(_ANSWER, id="q1-answer"),
        check_cell("q1-check", "q1_discounted_return", "1"),
    ]


BASIC = Kind(
    name="basic",
    summary="one function (the discounted return): a public check, a hidden check against the reference",
    toml=_TOML, checks=_CHECKS, hidden_checks=_HIDDEN, reference=_REFERENCE, cells=_cells,
)
