"""The boundary cost of grader-run training: the same check in process and through the sandbox, in one run.

1. ``a2_cem_qlearning``'s Q-learning check on Taxi (3000 episodes in lockstep, played ahead by the student side)
   on the reference solution: in process (``grader.boundary.local.LocalStudent``: values still cross the wire
   format) and through the sandbox (``AssignmentGrader`` grading the full-marks example with only that
   check). Goal: the sandbox within 1.5x of in process.
2. One a2 full-marks submission graded whole through the sandbox (goal: 20 s on an idle 2-core machine).
3. With ``--baseline REV``: the a2 and a3 example batches (``rlgrade demo``) with the code of REV (a git
   revision of this repository, checked out in a temporary worktree) and with this checkout, alternating
   over ``--rounds`` rounds in this run (medians); goal: 30% faster (ratio <= 0.7), same scores.

Usage::

    .venv/bin/python bench/bench_rl_boundary.py [--repeat 3] [--baseline e776d2d [--rounds 3] [--demo-only]]

Part 1 alternates ``--repeat`` rounds (in process, then sandboxed) and reports the median of the rounds'
ratios: the machine is shared and its speed drifts within minutes.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

CHECK = "qlearning_taxi"


def in_process() -> Callable[[], tuple[float, str]]:
    """A function that runs the check once in process: its time and output."""
    from grader.boundary.local import LocalStudent, namespace_of_notebook
    from grader.checks.context import CheckContext
    from grader.core.seeding import SeedPlan
    from grader.course.config import Course
    from grader.engine.check_modules import load_checks
    from grader.engine.check_run import run_check

    course = Course(ROOT)
    a2 = course.load("a2_cem_qlearning")
    checks = load_checks(a2, hidden=False)
    ns = namespace_of_notebook(a2.private_dir / "examples" / "full_marks.ipynb")
    spec = a2.check(CHECK)

    def once() -> tuple[float, str]:
        ctx = CheckContext.of(a2, spec, LocalStudent(ns), SeedPlan(a2.seed, a2.name, "full_marks").check(CHECK),
                              deadline=time.monotonic() + 600)
        started = time.perf_counter()
        result = run_check(spec, checks.functions[CHECK], ctx)
        elapsed = time.perf_counter() - started
        assert result.status == "passed", result.output
        return elapsed, result.output

    return once


@contextlib.contextmanager
def through_sandbox(only: set[str] | None) -> Iterator[Callable[[], tuple[float, float, str]]]:
    """A function that grades the full-marks notebook once: the check's time (as its result records it), the
    whole grading's, and the check's output."""
    from grader.course.config import Course
    from grader.engine.grading import AssignmentGrader

    a2 = Course(ROOT).load("a2_cem_qlearning")
    notebook = a2.private_dir / "examples" / "full_marks.ipynb"
    with AssignmentGrader(a2, hidden=True, only=only) as grader:
        grader.host  # noqa: B018 - warm the sandbox host first: starting it is not part of grading

        def once() -> tuple[float, float, str]:
            started = time.perf_counter()
            result = grader.grade_file(notebook, "full_marks")
            total = time.perf_counter() - started
            test = next(t for t in result.tests if t.name == CHECK)
            assert test.status == "passed", test.output
            if only is None:
                assert result.score == result.max_score, \
                    [(t.name, t.output) for t in result.tests if t.score < t.max_score]
            return test.duration_s, total, test.output

        yield once


def demo(tree: Path, out: Path) -> tuple[float, str]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    started = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "grader.cli", "--course", str(tree), "demo", "a2_cem_qlearning",
                           "a3_policy_gradient", "--out", str(out), "--no-resume"], env=env, capture_output=True,
                          text=True, check=False, cwd=tree)
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        raise SystemExit(proc.stdout[-2000:] + proc.stderr[-2000:])
    scores = " ".join(re.findall(r"│ (\w+)\s+│\s+(\d+) │", proc.stdout) and
                      [f"{s}={v}" for s, v in re.findall(r"│ (\w+)\s+│\s+(\d+) │", proc.stdout)])
    return wall, scores


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--baseline", metavar="REV", help="also time the a2 + a3 demo against this revision")
    parser.add_argument("--rounds", type=int, default=3, help="alternating demo runs of each (default 3)")
    parser.add_argument("--demo-only", action="store_true", help="only the demo comparison (with --baseline)")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    if not args.demo_only:
        # Alternating, in one process: the machine's speed drifts by 2-3x within minutes (other tenants), so each
        # round's ratio compares two runs made seconds apart; the median of the rounds is the figure.
        local_once = in_process()
        locals_, boxed, ratios, same = [], [], [], True
        with through_sandbox({CHECK}) as boxed_once:
            for _ in range(args.repeat):
                local, local_output = local_once()
                box, _, box_output = boxed_once()
                locals_.append(local)
                boxed.append(box)
                ratios.append(box / local)
                same = same and local_output == box_output
        print(f"Q-learning on Taxi ({CHECK}), reference solution, {args.repeat} alternating rounds:")
        print(f"  in process: {', '.join(f'{t:.2f}' for t in locals_)} s   through the sandbox: "
              f"{', '.join(f'{t:.2f}' for t in boxed)} s")
        print(f"  ratio per round {', '.join(f'{r:.2f}' for r in ratios)}, median {statistics.median(ratios):.2f}x "
              f"(goal <= 1.5x); the check's output {'identical' if same else 'DIFFERS'} in process and sandboxed")
        with through_sandbox(None) as whole:
            _, total, _ = whole()
        print(f"One a2 full-marks submission graded whole through the sandbox: {total:.1f} s (goal <= 20 s idle)")
    if args.baseline:
        with tempfile.TemporaryDirectory() as tmp:
            old = Path(tmp) / "baseline"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old), args.baseline],
                           check=True, capture_output=True)
            try:
                befores, afters = [], []
                for i in range(args.rounds):
                    # Alternating, the order flipped each round: a noisy neighbour slows both alike.
                    order = [("before", old), ("after", ROOT)]
                    for which, tree in order if i % 2 == 0 else order[::-1]:
                        wall, scores = demo(tree, Path(tmp) / f"out-{which}-{i}")
                        (befores if which == "before" else afters).append(wall)
                        if which == "before":
                            scores_before = scores
                        else:
                            scores_after = scores
                before, after = statistics.median(befores), statistics.median(afters)
            finally:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)], check=False,
                               capture_output=True)
                shutil.rmtree(old, ignore_errors=True)
        print(f"a2 + a3 example batches (rlgrade demo), median of {args.rounds} alternating rounds: "
              f"{args.baseline}: {before:.0f} s, this checkout: {after:.0f} s, "
              f"ratio {after / before:.2f} (goal <= 0.70)")
        print(f"  runs {args.baseline}: {', '.join(f'{w:.0f}' for w in befores)} s; "
              f"this checkout: {', '.join(f'{w:.0f}' for w in afters)} s")
        print(f"  scores {args.baseline}: {scores_before}")
        print(f"  scores now:      {scores_after}")


if __name__ == "__main__":
    main()
