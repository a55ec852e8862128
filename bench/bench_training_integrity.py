"""What training integrity costs: every training check of the a2 and a3 full-marks examples, played ahead, with
the code of a baseline revision and with this checkout, alternating, in CPU seconds.

Each run is a fresh process (the two revisions' modules cannot share one) that executes the example notebook
in process (each revision with its own course files), then runs each training check as the grader does across
a sandbox's boundary: the student side plays ahead (``separate_process``) and every value crosses the wire
format, but both sides are in one process, so the process's CPU time is the grading CPU of both sides
together (machine load changes wall time, not that). The audits of this checkout (the grader's table, its
networks and optimisers, the rule checks) are included; the baseline's student-side training is what they
replace. Goal: within 1.2x.

Usage::

    .venv/bin/python bench/bench_training_integrity.py --baseline 22d81a8 [--rounds 3] [--only qlearning_taxi]

Prints per check the median CPU seconds of each revision and their ratio, then the ratio of the sums, and the
scores (which may differ: the evaluation episodes are private now).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHECKS = {"a2_cem_qlearning": ["cem_taxi_training", "deep_cem_cartpole", "weights_cem_cartpole", "qlearning_taxi",
                               "ev_sarsa_cliffwalking"],
          "a3_policy_gradient": ["q6_reinforce_learns", "q9_baseline_learns"]}

RUN = r'''
import dataclasses, json, sys, time, warnings
warnings.simplefilter("ignore")
import torch
torch.set_num_threads(1)
from grader.boundary.local import LocalStudent, namespace_of_notebook
from grader.checks.context import CheckContext
from grader.core.seeding import SeedPlan
from grader.course.config import Course
from grader.engine.check_modules import load_checks
from grader.engine.check_run import run_check


class AcrossTheBoundary(LocalStudent):
    separate_process = True  # the protocols play ahead, as through a sandbox


name, checks = sys.argv[1], sys.argv[2].split(",")
from pathlib import Path
assignment = Course(Path(sys.argv[3])).load(name)
loaded = load_checks(assignment)
ns = namespace_of_notebook(assignment.private_dir / "examples" / "full_marks.ipynb")
fields = {f.name for f in dataclasses.fields(CheckContext)}
out = {}
for check in checks:
    spec = assignment.check(check)
    extra = {}
    if "evaluation_secret" in fields:
        extra.update(evaluation_secret=assignment.evaluation_secret, audit_reference=loaded.reference)
    ctx = CheckContext(spec=spec, student=AcrossTheBoundary(ns), seed=SeedPlan(assignment.seed, name, "bench").check(
        check), assignment=name, deadline=time.monotonic() + 3600, data_dir=assignment.public_dir, **extra)
    started = time.process_time()
    result = run_check(spec, loaded.functions[check], ctx)
    out[check] = {"cpu": time.process_time() - started, "score": result.score, "status": result.status}
print(json.dumps(out))
'''


def _run(tree: Path, assignment: str, checks: list[str]) -> dict[str, dict]:
    proc = subprocess.run([sys.executable, "-c", RUN, assignment, ",".join(checks), str(tree)], cwd=tree,
                          env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1"},
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"the run in {tree} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, help="git revision to compare with (e.g. the one before)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--only", default="", help="comma-separated check names (default: all seven)")
    args = parser.parse_args()
    only = set(filter(None, args.only.split(",")))
    selected = {a: [c for c in cs if not only or c in only] for a, cs in CHECKS.items()}
    selected = {a: cs for a, cs in selected.items() if cs}
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "baseline"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base), args.baseline],
                       check=True)
        try:
            cpu: dict[str, dict[str, list[float]]] = {"baseline": {}, "current": {}}
            scores: dict[str, dict[str, float]] = {"baseline": {}, "current": {}}
            for k in range(args.rounds):
                for label, tree in (("baseline", base), ("current", ROOT)) if k % 2 == 0 else \
                        (("current", ROOT), ("baseline", base)):
                    for assignment, checks in selected.items():
                        for check, row in _run(tree, assignment, checks).items():
                            cpu[label].setdefault(check, []).append(row["cpu"])
                            scores[label][check] = row["score"]
                print(f"round {k + 1} of {args.rounds} done", file=sys.stderr)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)
    print(f"{'check':24} {'baseline CPU s':>15} {'current CPU s':>14} {'ratio':>6}   scores (baseline, current)")
    total_base = total_now = 0.0
    for checks in selected.values():
        for check in checks:
            b, c = statistics.median(cpu["baseline"][check]), statistics.median(cpu["current"][check])
            total_base, total_now = total_base + b, total_now + c
            print(f"{check:24} {b:15.2f} {c:14.2f} {c / b:6.2f}   {scores['baseline'][check]:g}, "
                  f"{scores['current'][check]:g}")
    print(f"{'all':24} {total_base:15.2f} {total_now:14.2f} {total_now / total_base:6.2f}   (goal: <= 1.2)")


if __name__ == "__main__":
    main()
