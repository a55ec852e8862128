"""Parallel speed-up of a batch: 2 worker processes against 1, on the same submissions, in one run.

Grades a batch of a1_math submissions (copies of the bundled examples, each
made unique so nothing is skipped) once with ``--workers 1`` and once with
``--workers 2``, alternating the order over rounds, and prints the ratio of
wall times. Goal on a 2-core machine: at least 1.8x.

Run: ``.venv/bin/python bench/bench_workers.py [--n 24] [--rounds 2]``
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from grader.course.config import find_course
from grader.intake.submissions import collect_submissions
from grader.runners.batch import BatchGrader


def make_batch(assignment, n: int, where: Path) -> list:
    examples = sorted((assignment.private_dir / "examples").glob("*.ipynb"))
    where.mkdir(parents=True)
    for i in range(n):
        src = examples[i % len(examples)]
        nb = json.loads(src.read_text())
        nb.setdefault("metadata", {})["bench_copy"] = i  # a distinct sha256 per copy
        (where / f"student{i:03d}.ipynb").write_text(json.dumps(nb))
    return collect_submissions([where])


def timed(assignment, subs, workers: int, out: Path) -> float:
    start = time.perf_counter()
    BatchGrader(assignment, out, workers=workers, resume=False).run(subs)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--assignment", default="a1_math")
    parser.add_argument("--n", type=int, default=24)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    assignment = find_course().load(args.assignment)
    tmp = Path(tempfile.mkdtemp(prefix="rlgrade-bench-"))
    try:
        subs = make_batch(assignment, args.n, tmp / "subs")
        one, two = [], []
        for r in range(args.rounds):
            order = (1, 2) if r % 2 == 0 else (2, 1)
            for w in order:
                t = timed(assignment, subs, w, tmp / f"out-{w}-{r}")
                (one if w == 1 else two).append(t)
        t1, t2 = statistics.median(one), statistics.median(two)
        print(f"{args.assignment}: {args.n} submissions, {args.rounds} rounds (medians, wall clock incl. worker start)")
        print(f"  1 worker:  {t1:.2f} s  ({t1 / args.n:.3f} s per submission)")
        print(f"  2 workers: {t2:.2f} s  ({t2 / args.n:.3f} s per submission)")
        print(f"  speed-up 2 vs 1 workers: {t1 / t2:.2f}x")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
