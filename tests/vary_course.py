"""The ``vary`` course: a small course with per-student parameters, shared by the tests that need one.

``vary`` asks for ``triple(v)`` and for ``ANSWER``, three times the student's own ``X``. ``X`` and the public
example (``k`` and its result ``k_times_3``) are per-student parameters drawn by the course's private
``parameters.py``; the data cell defining ``X`` is locked and rendered for each student.
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from conftest import make_notebook

from grader.course.config import Course
from grader.course.per_student import render_parameters

TOML = """
title = "Per-student demo"
version = "1"
seed = 7
preload = ["numpy"]

[parameters]
module = "parameters.py"

[limits]
cell_timeout_s = 10
submission_timeout_s = 60
check_timeout_s = 10

[[questions]]
id = "q1"
title = "Triple"

[[checks]]
name = "example"
question = "q1"
points = 1
visibility = "visible"
function = "check_example"

[[checks]]
name = "answer"
question = "q1"
points = 2
visibility = "hidden"
function = "check_answer"
"""

PUBLIC = '''
def check_example(ctx):
    k = ctx.variant["k"]
    ctx.expect_close(ctx.student.call("triple", k), ctx.variant["k_times_3"], what=f"triple({k})")
'''

HIDDEN = '''
def check_answer(ctx):
    ctx.expect_close(ctx.student.get("ANSWER"), ctx.reference.triple(ctx.variant["x"]), what="ANSWER")
'''

REFERENCE = "def triple(v):\n    return 3 * v\n"

PARAMETERS = '''
DEFAULTS = {"x": 1.5, "k": 2, "k_times_3": 6}


def make_variant(rng):
    k = int(rng.integers(1, 10))
    return {"x": round(float(rng.uniform(1.0, 9.0)), 2), "k": k, "k_times_3": 3 * k}


def answers(p):
    return {"ANSWER": 3 * p["x"]}
'''

SOLUTION_ANSWER = "### BEGIN SOLUTION\nANSWER = triple(X)\n### END SOLUTION"


def build_vary_course(root: Path, *, answer: str = SOLUTION_ANSWER) -> Course:
    """Write the ``vary`` course under ``root`` (``answer``: the solution's answer cell)."""
    public, private = root / "assignments" / "vary", root / "reference_solutions" / "vary"
    public.mkdir(parents=True)
    private.mkdir(parents=True)
    (public / "assignment.toml").write_text(TOML)
    (public / "checks.py").write_text(PUBLIC)
    (private / "hidden_checks.py").write_text(HIDDEN)
    (private / "reference.py").write_text(REFERENCE)
    (private / "parameters.py").write_text(PARAMETERS)
    nb = make_notebook([
        ("markdown", "# Triple\n\nYour number is {{x}} (example: {{k}} gives {{k_times_3!s}})."),
        "import numpy as np",
        "# Your number (do not edit).\nX = {{x}}",
        "def triple(v):\n    ### BEGIN SOLUTION\n    return 3 * v\n    ### END SOLUTION",
        answer,
    ])
    nb.cells[0].metadata["rlgrade"] = {"parameterised_source": nb.cells[0].source}
    nb.cells[2].metadata["rlgrade"] = {"locked": True, "parameterised_source": nb.cells[2].source}
    nb = render_parameters(nb, {"x": 1.5, "k": 2, "k_times_3": 6})
    nbformat.write(nb, str(private / "vary_solution.ipynb"))
    from grader.authoring.strip_solutions import write_template

    write_template(private / "vary_solution.ipynb", public / "vary.ipynb")
    return Course(root)
