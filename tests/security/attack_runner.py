"""Grade notebooks with the demo course and print each result as one JSON line.

Used by the sandbox tests to run the grader in a separate process, as root or
as an unprivileged user: ``python tests/attack_runner.py COURSE NOTEBOOK...``.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path


def main() -> None:
    course_dir, *notebooks = sys.argv[1:]
    from grader.course.config import Course
    from grader.engine.grading import AssignmentGrader

    assignment = Course(Path(course_dir)).load("demo")
    with AssignmentGrader(assignment, forbidden=tuple(Path(n).parent for n in notebooks)) as grader:
        for nb in notebooks:
            result = grader.grade_file(Path(nb))
            data = result.to_json()
            data["executed_notebook"] = result.executed_notebook
            data["raw_output"] = result.raw_output
            data["grader_uid"] = os.geteuid()
            print(json.dumps(data), flush=True)


if __name__ == "__main__":
    main()
