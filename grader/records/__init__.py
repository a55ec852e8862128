"""The SQLite file: every table a course's grading writes, behind one connection layer.

Owns: the connection, error mapping, schema registry and locking (:mod:`~grader.records.sqlite`); the
gradebook of results (:mod:`~grader.records.gradebook`); manual grading's and the portal's tables
(:mod:`~grader.records.manual_tables`, :mod:`~grader.records.manual_store`,
:mod:`~grader.records.portal_store`); scoring of late submissions (:mod:`~grader.records.scoring`);
backups (:mod:`~grader.records.backup`).

May import: :mod:`grader.core`, :mod:`grader.course`.
"""
