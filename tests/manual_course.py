"""A throwaway course whose ``demo`` assignment has a written part graded by TAs (shared by the manual tests)."""

from __future__ import annotations

import json
from pathlib import Path

import nbformat
from conftest import build_course

MANUAL_TOML = """
[[questions]]
id = "q3"
title = "Explain"

[[manual]]
name = "q3_explain"
question = "q3"
points = 2
description = "Why is add commutative?"

[[manual.rubric]]
description = "Says that a + b = b + a for numbers"
points = 1

[[manual.rubric]]
description = "Gives an example"
points = 1

[[manual.rubric]]
description = "Claims it fails for floats"
points = -1
"""

MODEL_ANSWER = "Because $a + b = b + a$ for real numbers, e.g. $1 + 2 = 2 + 1$."


def build_manual_course(root: Path) -> Path:
    """``build_course`` plus question 3: a markdown answer cell marked ``q3_explain``, 2 points, three items."""
    from grader.authoring.strip_solutions import write_template

    build_course(root)
    public, private = root / "assignments" / "demo", root / "reference_solutions" / "demo"
    with (public / "assignment.toml").open("a") as f:
        f.write(MANUAL_TOML)
    solution = private / "demo_solution.ipynb"
    nb = nbformat.read(solution, as_version=4)
    question = nbformat.v4.new_markdown_cell("## Question 3\nExplain in a sentence why `add(a, b) == add(b, a)`.")
    question["id"] = "q3-text"
    answer = nbformat.v4.new_markdown_cell(f"<!-- BEGIN SOLUTION -->\n{MODEL_ANSWER}\n<!-- END SOLUTION -->")
    answer["id"] = "q3-answer"
    answer.metadata["rlgrade"] = {"manual": "q3_explain"}
    nb.cells += [question, answer]
    nbformat.write(nb, solution)
    write_template(solution, public / "demo.ipynb")
    return root


def student_notebook(course: Path, answer: str | None, *, right: bool = True) -> bytes:
    """A student's copy of the template: code answered (right or wrong), the written answer set (``None``: left
    as in the template)."""
    nb = json.loads((course / "assignments" / "demo" / "demo.ipynb").read_text())
    for cell in nb["cells"]:
        src = "".join(cell["source"])
        if cell["cell_type"] == "code" and "def add" in src:
            cell["source"] = "def add(a, b):\n    return a + b" if right else "def add(a, b):\n    return a - b"
        elif cell["cell_type"] == "code" and "raise NotImplementedError" in src:
            cell["source"] = "ANSWER = 42"
        elif (cell.get("metadata") or {}).get("rlgrade", {}).get("manual") and answer is not None:
            cell["source"] = answer
    return json.dumps(nb).encode()
