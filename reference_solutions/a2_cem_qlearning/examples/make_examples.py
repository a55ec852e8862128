"""Write the example submissions of Assignment 2, used by the tests and the README's demo batch.

Each example is the solution notebook as a student would hand it in (no solution markers left), with
some cells replaced:

* ``full_marks.ipynb``: every answer right.
* ``partial.ipynb``: parts 1 and 3.1-3.2 right; part 2 and expected-value SARSA left as in the template.
* ``wrong_elites.ipynb``: right everywhere except a known-wrong variant: ``select_elites`` keeps the
  *worst* sessions (``<=``), which the unit checks and the grader's CEM training both catch.
* ``broken.ipynb``: right answers, but the ``MLPPolicy`` cell has a syntax error, the ``EVSarsaAgent``
  cell raises ``NameError`` (a typo in the base class), and the ``skip-grading`` Q-learning training
  cell would loop forever (the grader does not run it).

The scores they should get are in ``EXPECTED.md`` and asserted by ``tests/assignments/test_a2_content.py``.

    .venv/bin/python reference_solutions/a2_cem_qlearning/examples/make_examples.py
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parent
SOLUTION = HERE.parent / "a2_cem_qlearning_solution.ipynb"

_MARKER = re.compile(r"^[ \t]*### (BEGIN|END) SOLUTION[ \t]*\n", re.M)
_NAME = re.compile(r"^(?:def|class) (\w+)", re.M)

TEMPLATE = "template"
"""Replacement meaning: the cell as the template has it (the student left it unanswered)."""

Replacement = str | Callable[[str], str]


def cell_key(source: str) -> str | None:
    """The first function or class a code cell defines (how the examples name the cells they change)."""
    match = _NAME.search(source)
    return match.group(1) if match else None


def without_markers(source: str) -> str:
    """The solution's code with the marker lines removed: what a student who got it right hands in."""
    return _MARKER.sub("", source)


def _template_cells(solution: nbformat.NotebookNode) -> list[str]:
    from grader.authoring.strip_solutions import make_template  # noqa: PLC0415

    return [cell.source for cell in make_template(solution).cells]


def fill(solution: nbformat.NotebookNode, replacements: dict[str, Replacement]) -> nbformat.NotebookNode:
    """The solution notebook with markers removed and the cells named in ``replacements`` changed.

    A replacement is ``TEMPLATE`` (the template's cell), or a function of the marker-free solution source
    (a small edit that makes a known mistake). Cells are named by :func:`cell_key`, skip-grading cells too.
    """
    out = nbformat.from_dict(solution)
    templates = _template_cells(solution)
    unknown = set(replacements)
    for index, cell in enumerate(out.cells):
        if cell.cell_type != "code":
            continue
        key = cell_key(cell.source)
        source = without_markers(cell.source)
        if key in replacements:
            unknown.discard(key)
            change = replacements[key]
            source = templates[index] if change == TEMPLATE else change(source)  # type: ignore[operator]
        cell.source = source
        cell.outputs, cell.execution_count = [], None
    if unknown:
        raise KeyError(f"no code cell defines {sorted(unknown)}")
    return out


def _edit(old: str, new: str) -> Callable[[str], str]:
    def apply(source: str) -> str:
        if old not in source:
            raise ValueError(f"{old!r} not found in the cell")
        return source.replace(old, new, 1)

    return apply


PARTIAL: dict[str, Replacement] = {
    "MLPPolicy": TEMPLATE,
    "cem_update": TEMPLATE,
    "EVSarsaAgent": TEMPLATE,
}

WRONG_ELITES: dict[str, Replacement] = {
    "select_elites": _edit("if reward >= reward_threshold:", "if reward <= reward_threshold:"),
}

BROKEN: dict[str, Replacement] = {
    # A missing colon: the cell does not compile, so MLPPolicy is never defined.
    "MLPPolicy": _edit("def forward(self, states):", "def forward(self, states)"),
    # A typo in the base class: the class statement raises NameError, so EVSarsaAgent is undefined.
    "EVSarsaAgent": _edit("class EVSarsaAgent(QLearningAgent):", "class EVSarsaAgent(QLearningAgnet):"),
    # The student's own Q-learning run never stops: harmless, the grader skips the cell.
    "play_and_train": _edit("for _ in range(3000):", "while True:"),
}

EXAMPLES: dict[str, dict[str, Replacement]] = {
    "full_marks": {},
    "partial": PARTIAL,
    "wrong_elites": WRONG_ELITES,
    "broken": BROKEN,
}


def main() -> None:
    solution = nbformat.read(SOLUTION, as_version=4)
    for name, replacements in EXAMPLES.items():
        nb = fill(solution, replacements)
        nbformat.validate(nb)
        path = HERE / f"{name}.ipynb"
        nbformat.write(nb, path)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
