"""The student's commands: ``rlgrade check`` (and a notebook's ``check()``) and ``rlgrade submit``.

May import: everything below it, up to :mod:`grader.runners`.
"""

from grader._moved import forward_attributes

# 0.1's module ``grader.student`` is now ``grader.student.check``: its names still resolve here, with a warning.
__getattr__ = forward_attributes("grader.student", "grader.student.check")
