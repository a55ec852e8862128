"""Instructors' tools: scaffolds, the solution -> template step, validation, mutants, the nbgrader import.

Owns: ``rlgrade new`` (:mod:`~grader.authoring.scaffold`), stripping solutions
(:mod:`~grader.authoring.strip_solutions`), one notebook builder for scaffolds and build scripts
(:mod:`~grader.authoring.notebook_builder`), ``rlgrade validate`` and ``--mutants``
(:mod:`~grader.authoring.validate`, :mod:`~grader.authoring.mutants`), ``rlgrade import-nbgrader``
(:mod:`~grader.authoring.nbgrader_import`).

May import: everything below it, up to :mod:`grader.outputs`.
"""
