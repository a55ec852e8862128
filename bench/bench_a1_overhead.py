"""How long one a1_math submission takes to grade, and how much of it is rlgrade's own overhead.

Measured in one process, alternating the two ways of grading the same
solution notebook so machine noise hits both alike:

- sandboxed: ``AssignmentGrader.grade_file`` (warm worker: the sandbox host is
  started once; each submission gets a fresh sandbox, runs its cells, then the
  42 checks over the plain-data channel);
- baseline: the notebook's cells executed in this process and the same check
  functions run against it with ``LocalStudent`` (no sandbox, no channel).

The framework's overhead is the difference. Also printed: the one-off cost of
starting the sandbox host (paid once per worker per batch).

Run: ``.venv/bin/python bench/bench_a1_overhead.py [--rounds 5]``
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from grader.boundary.local import LocalStudent, namespace_of_notebook
from grader.checks.context import CheckContext
from grader.core.seeding import SeedPlan
from grader.course.config import find_course
from grader.engine.check_modules import load_checks
from grader.engine.check_run import run_check
from grader.engine.grading import AssignmentGrader


def grade_in_process(assignment, checks, notebook: Path) -> float:
    """Execute the notebook and run every check in this process; return the score."""
    ns = namespace_of_notebook(notebook)
    proxy = LocalStudent(ns)
    plan = SeedPlan(assignment.seed, assignment.name, "bench")
    total = 0.0
    for spec in assignment.checks:
        ctx = CheckContext.of(assignment, spec, proxy, plan.check(spec.name), reference=checks.reference,
                              deadline=time.monotonic() + 60)
        total += run_check(spec, checks.functions[spec.name], ctx).score
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    assignment = find_course().load("a1_math")
    notebook = assignment.solution_notebook
    checks = load_checks(assignment)

    t0 = time.perf_counter()
    grader = AssignmentGrader(assignment)
    _ = grader.host  # start the warm sandbox host
    host_start = time.perf_counter() - t0
    grader.grade_file(notebook, "warmup")
    grade_in_process(assignment, checks, notebook)

    sandboxed, baseline = [], []
    for _ in range(args.rounds):
        t = time.perf_counter()
        result = grader.grade_file(notebook, "bench")
        sandboxed.append(time.perf_counter() - t)
        t = time.perf_counter()
        score = grade_in_process(assignment, checks, notebook)
        baseline.append(time.perf_counter() - t)
    grader.close()
    if result.score != score:
        raise SystemExit(f"scores differ: sandboxed {result.score} vs in-process {score}")
    s, b = statistics.median(sandboxed), statistics.median(baseline)
    print(f"a1_math solution, {len(assignment.checks)} checks, {args.rounds} rounds (medians):")
    print(f"  sandboxed grading (warm host):  {s:.3f} s per submission")
    print(f"  in-process baseline:            {b:.3f} s per submission")
    print(f"  framework overhead:             {s - b:.3f} s per submission ({(s - b) / s:.0%} of the time)")
    print(f"  ratio sandboxed / in-process:   {s / b:.2f}x")
    print(f"  sandbox host start (once per worker): {host_start:.3f} s")


if __name__ == "__main__":
    main()
