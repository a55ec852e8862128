"""What one kind of scaffolded assignment is made of: the texts of its files and its solution notebook's cells.

A kind's texts are the files as an instructor would write them, with three fields filled in when an
assignment is scaffolded: ``{name}`` (the assignment), ``{seed}`` (its base seed) and ``{kind}``. Only
these are replaced, so the texts keep their own braces (dicts, f-strings) as they are.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from grader.authoring.notebook_builder import code, markdown

if TYPE_CHECKING:  # nbformat is imported when a notebook is made, not for `rlgrade --help`
    import nbformat

__all__ = ["HIDDEN_DOCSTRING", "Kind", "check_cell", "fill", "intro"]

HIDDEN_DOCSTRING = '''\
"""Hidden checks of {name}: private, they run only when grading and never reach students.

Hidden checks may compare with the reference implementation, ``ctx.reference`` (reference.py
beside this file). ``ctx.expect_close`` names the input that failed but not the expected value.
Draw random inputs from ``ctx.rng``: it is seeded per check and per student, so a regrade draws
the same inputs.
"""
'''
"""The opening of an RL kind's ``hidden_checks.py``."""


@dataclass(frozen=True)
class Kind:
    """One kind of assignment ``rlgrade new --kind`` can scaffold."""

    name: str
    """As ``--kind`` names it: ``basic``, ``tabular-rl``, ``policy-gradient``."""
    summary: str
    """One line for ``rlgrade new --help``."""
    toml: str
    """``assignments/NAME/assignment.toml``."""
    checks: str
    """``assignments/NAME/checks.py``: the public checks."""
    hidden_checks: str
    """``reference_solutions/NAME/hidden_checks.py``."""
    reference: str
    """``reference_solutions/NAME/reference.py``."""
    cells: Callable[[str], list[nbformat.NotebookNode]]
    """The solution notebook's cells after the author's notes, for an assignment name."""
    notes: str = ""
    """Lines added to the author's notes: what is particular to this kind."""
    next_step: str = ""
    """A sentence ``rlgrade new`` prints after the usual "edit, then validate"."""


def fill(text: str, **fields: object) -> str:
    """``text`` with each ``{field}`` replaced by its value; every other brace stays as it is.

    >>> fill("def f(): return {'a': 1}  # {name}", name="a4")
    "def f(): return {'a': 1}  # a4"
    """
    for key, value in fields.items():
        text = text.replace("{" + key + "}", str(value))
    return text


def check_cell(cell_id: str, question: str, title: str) -> nbformat.NotebookNode:
    """The cell a student runs to see the public checks of one question (never graded)."""
    return code(f"# Run the public checks of question {title} (this cell is not graded).\n"
                f'from grader import check\n\ncheck("{question}")', id=cell_id, skip=True)


def intro(title: str, names: str = "the functions") -> nbformat.NotebookNode:
    """The notebook's first cell: its title and how to answer (``names``: what the grader calls by name)."""
    return markdown(f"""
# {title}

Write your answers where a cell says `# YOUR CODE HERE`, and delete the `raise NotImplementedError()`
line below it. Keep the names and arguments of {names}: the grader calls them by name. Before you
submit, restart the kernel and run all cells: the grader runs the notebook from top to bottom.
""", id="intro")
