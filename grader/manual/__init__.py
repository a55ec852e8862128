"""Manual grading: written answers graded by TAs with shared rubrics, and regrade requests.

An assignment may declare *manual parts* (``[[manual]]`` in ``assignment.toml``,
:class:`grader.course.config.ManualPart`): an answer cell of the notebook, marked in
the solution notebook with the metadata ``{"rlgrade": {"manual": NAME}}``,
points, and an initial rubric. Grading a submission records each part as a
``pending`` entry holding the student's answer; a TA's grading, kept in the
gradebook file, decides its score later.

Modules, one job each:

- :mod:`~grader.manual.answers`: find and copy a submission's answer cells (plain data);
- :mod:`~grader.records.manual_tables`: the tables in the gradebook file and the hooks the gradebook calls;
- :mod:`~grader.records.manual_store`: rubrics (shared items, history), gradings (claims, versions), regrade requests;
- :mod:`~grader.manual.render`: an answer as HTML for TAs (markdown with maths, code with outputs);
- :mod:`~grader.manual.offline`: CSV export and import for TAs who grade offline.

Importing this package loads nothing but the module asked for. The rubric, grading and regrade tables
themselves live with every other table of the gradebook file (:mod:`grader.records.manual_store`).

May import: :mod:`grader.core`, :mod:`grader.course`, :mod:`grader.records`.
"""

from __future__ import annotations

from typing import Any

__all__ = ["GradingConflict", "ManualBook", "export_csv", "extract_answer", "import_csv", "render_answer"]


def __getattr__(name: str) -> Any:
    if name in ("ManualBook", "GradingConflict"):
        from grader.records import manual_store as store
        return getattr(store, name)
    if name == "extract_answer":
        from grader.manual.answers import extract_answer
        return extract_answer
    if name == "render_answer":
        from grader.manual.render import render_answer
        return render_answer
    if name in ("export_csv", "import_csv"):
        from grader.manual import offline
        return getattr(offline, name)
    raise AttributeError(name)
