"""Many submissions: the batch, its worker processes, Dask, progress, and the one after-grading step.

Owns: ``rlgrade grade`` (:mod:`~grader.runners.batch`), worker processes with a watchdog
(:mod:`~grader.runners.pool`), grading on a Dask cluster (:mod:`~grader.runners.distributed`), progress
lines (:mod:`~grader.runners.progress`), and recording a graded result with its feedback page
(:mod:`~grader.runners.finish`), which the batch, Dask and the portal share.

May import: everything below it, up to :mod:`grader.release`.
"""
