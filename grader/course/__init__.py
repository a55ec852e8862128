"""Authored inputs turned into frozen objects: what a course and an assignment are.

Owns: ``assignment.toml`` as one validated schema (:mod:`~grader.course.config`), loading a course's
Python modules (:mod:`~grader.course.loading`), per-student parameters and their rendering
(:mod:`~grader.course.parameters`, :mod:`~grader.course.per_student`), reading notebooks
(:mod:`~grader.course.notebook`) and rosters (:mod:`~grader.course.roster`).

May import: :mod:`grader.core`.
"""
