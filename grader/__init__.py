"""rlgrade: an autograder for reinforcement-learning notebooks.

Student code runs in a sandbox; checks, scores and evaluation environments
stay in the grader process. The main entry points:

- :func:`grade_submission` grades one notebook file;
- :class:`AssignmentGrader` grades many with one warm sandbox;
- :func:`check` runs an assignment's public checks from inside a notebook.

Importing this package is cheap: the heavy modules load on first use, so that
``from grader import check`` costs nothing in a student's kernel.
"""

from __future__ import annotations

from typing import Any

from grader import _moved

_moved.install()

__all__ = ["AssignmentGrader", "check", "grade_submission", "load_assignment"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name in ("AssignmentGrader", "grade_submission"):
        from grader.engine import grading
        return getattr(grading, name)
    if name == "load_assignment":
        from grader.course.config import load_assignment
        return load_assignment
    raise AttributeError(name)


def check(question: str | None = None, notebook: str | None = None) -> Any:
    """Run the public checks of ``question`` on the notebook being edited.

    Inside the grader's sandbox this does nothing (the grader runs every check
    itself). Elsewhere it saves nothing and changes nothing: it grades the
    notebook file as saved on disk.
    """
    import os
    if os.environ.get("RLGRADE_SANDBOX") == "1":
        return None
    from grader.student.check import check_in_notebook
    return check_in_notebook(question, notebook)
