"""The student's commands: ``rlgrade check`` (and a notebook's ``check()``) and ``rlgrade submit``.

May import: everything below it, up to :mod:`grader.runners`.
"""
