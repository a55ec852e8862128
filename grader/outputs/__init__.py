"""What grading produces for people: feedback pages, the class report, LMS exports, similarity, copies.

Presentation and export only: nothing here grades or changes a score.

May import: everything below :mod:`grader.engine`, and the engine's result types through :mod:`grader.core`.
"""
