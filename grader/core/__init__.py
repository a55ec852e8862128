"""Leaf types and rules every stage shares: errors, check outcomes, results, seeds, budgets, the wire format.

Owns: the exception tree (:mod:`~grader.core.errors`, the sandbox's errors included), how a check reports
(:mod:`~grader.core.outcomes`), results as data (:mod:`~grader.core.results`), the one place seeds are
derived (:mod:`~grader.core.seeding`), CPU-time and step budgets, the plain-data wire format and the names
it carries (:mod:`~grader.core.wire`, :mod:`~grader.core.targets`), optional extras, SVG charts, Python
source in a normal form no-op edits cannot change (:mod:`~grader.core.code_form`, for copy detection).

May import: the standard library and numpy only; nothing else of ``grader``.
"""
