"""Dask against local grading: a distributed.LocalCluster with 2 workers vs 2 local worker processes.

Grades the same batch of a1_math submissions (copies of the bundled examples,
each made unique) both ways, alternating over rounds, and prints the wall
times and their ratio. On one 2-core machine Dask cannot be faster; the ratio
shows what the distributed path costs (scheduling, shipping notebooks and
results) before it pays off across machines.

Run: ``.venv/bin/python bench/bench_dask.py [--n 24] [--rounds 2]``
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_workers import make_batch

from grader.course.config import find_course
from grader.runners.batch import BatchGrader


def main() -> None:
    import distributed

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--assignment", default="a1_math")
    parser.add_argument("--n", type=int, default=24)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    assignment = find_course().load(args.assignment)
    tmp = Path(tempfile.mkdtemp(prefix="rlgrade-bench-dask-"))
    try:
        subs = make_batch(assignment, args.n, tmp / "subs")
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                      silence_logs=40) as cluster, distributed.Client(cluster) as client:
            # Warm the Dask workers once (each starts its sandbox host on its first task).
            BatchGrader(assignment, tmp / "warm", resume=False, dask=client).run(subs[:2])
            local, dask = [], []
            for r in range(args.rounds):
                for mode in (("local", "dask") if r % 2 == 0 else ("dask", "local")):
                    t = time.perf_counter()
                    BatchGrader(assignment, tmp / f"{mode}-{r}", workers=2, resume=False,
                                dask=client if mode == "dask" else None).run(subs)
                    (local if mode == "local" else dask).append(time.perf_counter() - t)
        tl, td = statistics.median(local), statistics.median(dask)
        print(f"{args.assignment}: {args.n} submissions, {args.rounds} rounds (medians)")
        print(f"  local, 2 worker processes (incl. their start): {tl:.2f} s ({tl / args.n:.3f} s per submission)")
        print(f"  Dask LocalCluster, 2 workers (warm):           {td:.2f} s ({td / args.n:.3f} s per submission)")
        print(f"  ratio dask / local: {td / tl:.2f}x")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
