"""Bounded memory: the batch process's memory does not grow with the number of submissions.

Grades N copies of the a1_math examples (each made unique) with the default
worker count, sampling the resident memory of the batch process (the one that
writes the gradebook) and of the whole process tree (batch + workers +
zygotes + sandboxes) every 0.5 s. Prints the memory after the first 10% of the
batch against the end (the ratio should stay near 1) and the peak of the tree
(it must fit the machine: 24 GiB here).

Run: ``.venv/bin/python bench/bench_batch_memory.py [--n 1000]``
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

from grader.course.config import find_course
from grader.intake.submissions import collect_submissions
from grader.runners.batch import BatchGrader, default_workers


def rss(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return 0


def tree_rss(root: int) -> int:
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
                children.setdefault(ppid, []).append(int(entry))
            except (OSError, ValueError, IndexError):
                continue
    total, stack = 0, [root]
    while stack:
        pid = stack.pop()
        total += rss(pid)
        stack.extend(children.get(pid, []))
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--assignment", default="a1_math")
    args = parser.parse_args()
    assignment = find_course().load(args.assignment)
    tmp = Path(tempfile.mkdtemp(prefix="rlgrade-mem-"))
    examples = sorted((assignment.private_dir / "examples").glob("*.ipynb"))
    (tmp / "subs").mkdir()
    for i in range(args.n):
        nb = json.loads(examples[i % len(examples)].read_text())
        nb.setdefault("metadata", {})["copy"] = i
        (tmp / "subs" / f"s{i:04d}.ipynb").write_text(json.dumps(nb))
    subs = collect_submissions([tmp / "subs"])
    samples: list[tuple[int, int, int]] = []  # (done, self rss, tree rss)
    done = [0]
    stop = threading.Event()

    def sample() -> None:
        while not stop.wait(0.5):
            samples.append((done[0], rss(os.getpid()), tree_rss(os.getpid())))

    def on_event(kind: str, sub, result) -> None:
        if kind == "done":
            done[0] += 1

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    start = time.perf_counter()
    summary = BatchGrader(assignment, tmp / "out", resume=False).run(subs, on_event=on_event)
    wall = time.perf_counter() - start
    stop.set()
    sampler.join()
    mib = 1024 * 1024

    def at(fraction: float) -> int:
        """Batch process RSS when that fraction of the submissions was done (while grading)."""
        grading = [s for s in samples if s[0] < args.n]
        return next((s[1] for s in grading if s[0] >= args.n * fraction), grading[-1][1])

    print(f"{args.n} submissions of {args.assignment}, {default_workers()} workers, {wall:.0f} s "
          f"({wall / args.n:.3f} s per submission); graded {summary.graded}, failed {summary.failed}")
    print(f"  batch process RSS while grading: {at(0.1) / mib:.0f} MiB at 10%, {at(0.5) / mib:.0f} MiB at 50%, "
          f"{at(0.9) / mib:.0f} MiB at 90% (ratio 90%/10%: {at(0.9) / at(0.1):.2f})")
    print(f"  after the class report (similarity over all {args.n}, plots): {samples[-1][1] / mib:.0f} MiB")
    print(f"  whole tree RSS peak: {max(s[2] for s in samples) / mib:.0f} MiB")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
