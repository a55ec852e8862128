"""Grading one submission: run the notebook in a sandbox, run the trusted checks, build the result.

Owns: :class:`~grader.engine.grading.AssignmentGrader` (a warm sandbox host per assignment, one submission's
run from its cells to its result), an assignment's check functions (:mod:`~grader.engine.check_modules`),
running one check (:func:`~grader.engine.check_run.run_check`), and putting locked cells back before a run
(:mod:`~grader.engine.lock_cells`).

May import: everything below it: core, envs, course, sandbox, boundary, checks, records, manual.
"""
