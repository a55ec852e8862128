"""Grading on a Dask cluster, for classes too large for one machine.

Each Dask task grades one submission in a sandbox on its worker and returns
the result; the client (the machine running ``rlgrade grade --dask ...``) is
the only writer of the gradebook and the output folder, exactly as with local
worker processes. The notebook's bytes travel with the task, so workers need
no access to the submissions; they do need the course directory at the same
path (hidden checks and references are loaded from it on the worker) and the
same rlgrade installation. See ``docs/distributed.md``.

A worker may run several tasks at once, one per thread: each thread's grader
counts only its own CPU time (``time.thread_time``) and its own sandbox's in
the submission's budgets (:mod:`grader.core.budgets`), so the other threads'
work does not make a submission time out.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from grader.core.extras import require
from grader.core.results import SubmissionResult
from grader.course.config import Assignment
from grader.engine.grading import AssignmentGrader
from grader.runners.finish import infrastructure_failure

_local = threading.local()


def _grader_for(assignment: Assignment, require_isolation: bool) -> Any:
    """One warm grader per worker thread and assignment version (kept between tasks)."""

    key = (str(assignment.public_dir), assignment.version, require_isolation)
    cache = getattr(_local, "graders", None)
    if cache is None:
        cache = _local.graders = {}
    if key not in cache:
        cache[key] = AssignmentGrader(assignment, require_isolation=require_isolation)
    return cache[key]


def require_dask() -> None:
    """Fail with the extra to install (``rlgrade[dask]``) when the Dask client is missing.

    Raises:
        MissingDependency: ``distributed`` is not installed.
    """

    require("distributed", "grading on a Dask cluster (--dask)")


def grade_task(assignment: Assignment, data: bytes, path_label: str, student: str,
               require_isolation: bool = True) -> SubmissionResult:
    """The Dask task: grade one notebook given as bytes."""
    return _grader_for(assignment, require_isolation).grade_bytes(data, path_label, student)


def run_on_dask(address: str | Any, assignment: Assignment, tasks: list[tuple[Any, str, str, str]], *,
                require_isolation: bool = True, max_in_flight: int | None = None
                ) -> Iterator[tuple[Any, SubmissionResult]]:
    """Grade ``(key, path, student, sha256)`` tasks on a cluster; yield results as they finish.

    ``address`` is a scheduler address (``tcp://host:8786``) or an existing
    ``distributed.Client``. At most ``max_in_flight`` notebooks (default: twice
    the cluster's threads) are in flight, so the client's memory stays flat.
    """
    require_dask()
    from distributed import Client, as_completed  # noqa: PLC0415 - the optional [dask] extra

    own = not isinstance(address, Client)
    client = address if isinstance(address, Client) else Client(address)
    try:
        threads = sum(client.nthreads().values()) or 1
        limit = max_in_flight or 2 * threads
        queue = list(tasks)
        futures: dict[Any, tuple[Any, str, str, str]] = {}
        done_iter = as_completed()

        def submit_next() -> None:
            key, path, student, sha = queue.pop(0)
            data = Path(path).read_bytes()
            fut = client.submit(grade_task, assignment, data, path, student, require_isolation,
                                key=f"rlgrade-{assignment.name}-{student}-{sha[:12]}", pure=False)
            futures[fut] = (key, path, student, sha)
            done_iter.add(fut)

        while queue and len(futures) < limit:
            submit_next()
        for fut in done_iter:
            key, path, student, sha = futures.pop(fut)
            try:
                result = fut.result()
            except Exception as exc:
                result = infrastructure_failure(assignment, student, path, sha,
                                                f"the Dask task failed: {type(exc).__name__}: {exc}")
            fut.release()
            yield key, result
            if queue:
                submit_next()
    finally:
        if own:
            client.close()
