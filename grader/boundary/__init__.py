"""The grader <-> student channel: the student's names as seen from the trusted side.

Owns: the proxy a check talks to (:mod:`~grader.boundary.proxy`), the student in a sandbox
(:mod:`~grader.boundary.sandboxed`) and the in-process stand-in used by ``validate``, mutants and a
notebook's own ``check()`` (:mod:`~grader.boundary.local`).

May import: :mod:`grader.core`, :mod:`grader.course`, :mod:`grader.sandbox`.
"""
