"""Grades on a busy machine: one submission graded quiet and oversubscribed, in one run; and what budgets cost.

1. The cost of the budgets themselves, against a baseline measured in the same
   run: ``ctx.check_time()`` (called at every step of the grader's training
   loops) against an empty method call, and one reading of a sandbox's CPU time.
2. With ``--grade``: an example submission (default: a2's full marks) graded on
   the machine as it is, then again with ``--factor`` x cores CPU-bound
   processes competing (default 3), and the per-check results compared (score,
   status, message, details). Prints both wall times, their ratio and whether
   every check came out the same.

Run: ``.venv/bin/python bench/bench_load.py [--grade] [--assignment a2_cem_qlearning] [--example full_marks]
[--questions p3_agent,p3_ev_sarsa] [--factor 3]``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from typing import Any

from grader.checks.context import CheckContext
from grader.core.budgets import Budget, CpuMeter
from grader.course.config import CheckSpec, find_course
from grader.engine.grading import AssignmentGrader


def per_call_ns(fn: Any, n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n * 1e9


def budget_costs(n: int = 1_000_000) -> None:
    spec = CheckSpec("bench", "q", 1.0, "visible", "bench")
    meter = CpuMeter()
    ctx = CheckContext(spec=spec, student=None, seed=1, assignment="bench",  # type: ignore[arg-type]
                       budget=Budget(meter, 3600.0, what="the check", cap_factor=4.0))

    class Empty:
        def check_time(self) -> None:
            return None

    empty = Empty()
    base = min(per_call_ns(empty.check_time, n) for _ in range(3))
    cost = min(per_call_ns(ctx.check_time, n) for _ in range(3))
    clock = min(per_call_ns(time.monotonic, n // 10) for _ in range(3))
    print(f"ctx.check_time(): {cost:.0f} ns per call; an empty method call: {base:.0f} ns "
          f"(ratio {cost / base:.2f}); one time.monotonic(): {clock:.0f} ns")


def sandbox_cpu_cost(assignment: Any) -> None:
    with AssignmentGrader(assignment) as g:
        box = g.host.spawn(assignment.limits, {})
        try:
            box.cpu_time()
            us = min(per_call_ns(box.cpu_time, 2000) for _ in range(3)) / 1000
        finally:
            box.close()
    print(f"Sandbox.cpu_time(): {us:.1f} us per reading (read at most every 20 ms)")


def grade(assignment: Any, example: Any, only: set[str] | None) -> tuple[Any, float]:
    with AssignmentGrader(assignment, only=only) as g:
        _ = g.host
        start = time.monotonic()
        result = g.grade_file(example, "bench-load")
        return result, time.monotonic() - start


def compare(quiet: Any, loaded: Any) -> list[str]:
    def rows(result: Any) -> dict[str, tuple[Any, ...]]:
        return {t.name: (t.score, t.status, t.output, t.details) for t in result.tests}

    a, b = rows(quiet), rows(loaded)
    return [name for name in a if a[name] != b.get(name)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grade", action="store_true", help="also grade quiet and oversubscribed")
    parser.add_argument("--assignment", default="a2_cem_qlearning")
    parser.add_argument("--example", default="full_marks")
    parser.add_argument("--questions", default="", help="comma-separated question ids (default: every check)")
    parser.add_argument("--factor", type=int, default=3, help="CPU-bound processes per core")
    args = parser.parse_args()
    assignment = find_course().load(args.assignment)
    budget_costs()
    sandbox_cpu_cost(assignment)
    if not args.grade:
        return
    example = assignment.private_dir / "examples" / f"{args.example}.ipynb"
    questions = {q for q in args.questions.split(",") if q}
    only = {c.name for c in assignment.checks if c.question in questions} if questions else None
    quiet, quiet_s = grade(assignment, example, only)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    # Each burner in a session of its own: the autogroup scheduler shares the CPU between sessions first, and the
    # sandbox is a session of its own, so burners in this one would hardly slow it.
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
               for _ in range(args.factor * cores)]
    try:
        loaded, loaded_s = grade(assignment, example, only)
    finally:
        for proc in burners:
            proc.kill()
            proc.wait()
    differ = compare(quiet, loaded)
    print(f"{args.assignment} {args.example} ({len(quiet.tests)} checks): {quiet_s:.1f} s as the machine is, "
          f"{loaded_s:.1f} s with {len(burners)} CPU-bound processes on {cores} cores (x{loaded_s / quiet_s:.2f})")
    print(f"  scores {quiet.score:g} and {loaded.score:g}; per-check results "
          + ("identical" if not differ else f"DIFFER in {', '.join(differ)}")
          + f"; notes of the loaded grading: {loaded.notes or 'none'}")


if __name__ == "__main__":
    main()
