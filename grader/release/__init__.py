"""``rlgrade release``: the bundle students download, checked for leaks before it is written.

Owns: the bundle (:mod:`~grader.release.bundle`), the public ``assignment.toml``
(:mod:`~grader.release.public_toml`), rlgrade's own wheel (:mod:`~grader.release.wheel`), the leak check
of public code against private code (:mod:`~grader.release.code_likeness`), per-student notebooks
(:mod:`~grader.release.student_notebooks`).

May import: everything below it, up to :mod:`grader.authoring`.
"""

from grader._moved import forward_attributes

# 0.1's module ``grader.release`` is now ``grader.release.bundle``: its names still resolve here, with a warning.
__getattr__ = forward_attributes("grader.release", "grader.release.bundle")
