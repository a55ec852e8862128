"""Isolation: where student code runs, with limits, no network, and nothing of the grader's in reach.

Owns: the typed interface the rest of the grader uses (:mod:`~grader.sandbox.interface`: ``Sandbox`` and
``Host`` Protocols), the Linux host (:mod:`~grader.sandbox.host`: a zygote, :mod:`~grader.sandbox.zygote`,
forks each notebook into fresh user, mount, pid and network namespaces; :mod:`~grader.sandbox.linux` and
:mod:`~grader.sandbox.control` are its system calls and control messages), the portable host for other
systems (:mod:`~grader.sandbox.portable`), and the choice between them (:mod:`~grader.sandbox.hosts`).
Knows nothing of grading.

May import: :mod:`grader.core`, :mod:`grader.course` (limits), and :mod:`grader.inside` (what the sandboxed
process runs).
"""
