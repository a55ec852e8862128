"""Calibrate the performance checks of Assignment 2: the reference over many seeds, and known-wrong variants.

Runs the SAME check functions the grader runs (``grader.engine.grading.run_check`` over
``grader.boundary.local.LocalStudent``), on a namespace built from ``reference.py`` with one definition swapped
per variant (``variants.py``), with the seeds the grader would give students named ``calib-000``,
``calib-001``, ... It writes

* ``docs/calibration/a2_cem_qlearning.md``: the protocols, the reference's pass rate and score margins,
  the wrong variants' scores, and which unit checks each variant fails;
* ``calibration_results.json`` next to this file: every run's numbers (first and second attempt).

Usage (heavy: run it niced, alone)::

    nice -n 10 .venv/bin/python reference_solutions/a2_cem_qlearning/calibrate.py --seeds 40 --variant-seeds 10 \
        --seeds-for deep_cem_cartpole=100

Options: ``--seeds-for CHECK=N`` runs the reference over more seeds for one check, ``--only CHECK[,CHECK]``
limits the performance checks, ``--no-variants`` skips the variants, ``--no-write`` prints the tables
without writing the files.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent.parent))

import variants as V  # noqa: E402

DOC = HERE.parent.parent / "docs" / "calibration" / "a2_cem_qlearning.md"
RESULTS = HERE / "calibration_results.json"


def graded_value(attempt: dict[str, Any]) -> float | None:
    evaluation = attempt.get("evaluation") or {}
    return evaluation.get("mean_return")


def summarise(result: Any) -> dict[str, Any]:
    """The numbers of one check run: score, status, and per attempt the graded value and its standard error."""
    attempts = []
    for attempt in result.details.get("attempts", []):
        evaluation = attempt.get("evaluation") or {}
        returns = np.asarray(evaluation.get("returns", []), dtype=float)
        sem = float(returns.std(ddof=1) / np.sqrt(len(returns))) if len(returns) > 1 else 0.0
        training = attempt.get("training", {})
        attempts.append({"seed": attempt["seed"], "fraction": attempt["fraction"], "value": graded_value(attempt),
                         "sem": round(sem, 4), "env_steps": training.get("env_steps"),
                         "iterations": training.get("iterations", training.get("episodes")),
                         "reached_target_at": training.get("reached_target_at")})
    return {"status": result.status, "fraction": round(result.score / result.max_score, 6),
            "duration_s": round(result.duration_s, 2), "attempts": attempts,
            "message": result.output.splitlines()[0][:300] if result.output else ""}


def run_many(course: V.Course, check: str, variant: V.Variant | None, n: int, log: Any) -> list[dict[str, Any]]:
    runs = []
    label = variant.name if variant else "reference"
    for i in range(n):
        student = f"calib-{i:03d}"
        result = course.run(check, V.namespace(variant), student)
        runs.append({"student": student, **summarise(result)})
        first = runs[-1]["attempts"][0]["value"] if runs[-1]["attempts"] else None
        print(f"{check:24s} {label:26s} {student} {result.status:8s} score {runs[-1]['fraction']:.3f} "
              f"first {first} ({result.duration_s:.1f} s)", file=log, flush=True)
    return runs


def unit_table(course: V.Course) -> dict[str, list[str]]:
    """For every variant, the unit checks (and only those) it fails, with the seed of student calib-000."""
    performance = set(course.protocols)
    out = {}
    for variant in V.VARIANTS.values():
        failed = []
        for name in V.checks_using(course, variant):
            if name in performance:
                continue
            result = course.run(name, V.namespace(variant), "calib-000")
            if result.score < result.max_score:
                failed.append(name)
        out[variant.name] = failed
    return out


# ---------------------------------------------------------------------- report


def _fmt(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _protocol_rows(course: V.Course) -> list[str]:
    rows = ["| check | points | protocol | env-step budget | time budget (CPU) | thresholds (a third each) |",
            "|---|---|---|---|---|---|"]
    for name, p in course.protocols.items():
        spec = course.spec(name)
        fields = {k: v for k, v in asdict(p).items() if k not in ("thresholds", "max_env_steps", "attempts")}
        text = ", ".join(f"{k}={v}" for k, v in fields.items())
        rows.append(f"| `{name}` | {spec.points:g} | {text} | {p.max_env_steps:,} | {spec.timeout_s:g} s "
                    f"of CPU (both attempts) | {', '.join(f'{t:g}' for t in p.thresholds)} |")
    return rows


def _reference_rows(course: V.Course, data: dict[str, Any]) -> list[str]:
    rows = ["| check | seeds | full marks (with retry) | full marks at the first attempt | retries | graded value, "
            "first attempt: min / median / max | lowest margin over the top threshold | in standard errors | "
            "env steps (max) | time per check (max) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, runs in data["reference"].items():
        p = course.protocols[name]
        firsts = [r["attempts"][0] for r in runs if r["attempts"]]
        values: list[float] = [a["value"] for a in firsts if a["value"] is not None]
        full = sum(r["fraction"] >= 1.0 for r in runs)
        first_full = sum(a["fraction"] >= 1.0 for a in firsts)
        retries = sum(len(r["attempts"]) > 1 for r in runs)
        margins = [(a["value"] - p.thresholds[-1], a["sem"]) for a in firsts if a["value"] is not None]
        low, sem = min(margins) if margins else (None, None)
        in_se = f"{low / sem:.1f}" if low is not None and sem else "-"
        steps = max((a["env_steps"] or 0 for r in runs for a in r["attempts"]), default=0)
        rows.append(f"| `{name}` | {len(runs)} | {full}/{len(runs)} ({100 * full / len(runs):.0f}%) | {first_full}/"
                    f"{len(runs)} | {retries} | {_fmt(min(values))} / {_fmt(statistics.median(values))} / "
                    f"{_fmt(max(values))} | {_fmt(low)} | {in_se} | {steps:,} | "
                    f"{max(r['duration_s'] for r in runs):.1f} s |")
    return rows


def _variant_rows(course: V.Course, data: dict[str, Any]) -> list[str]:
    rows = ["| check | variant | seeds | score: min / median / max (fraction of the points) | full marks | graded "
            "value, best attempt: median / max | status |", "|---|---|---|---|---|---|---|"]
    for name, by_variant in data["variants"].items():
        for vname, runs in by_variant.items():
            fractions = [r["fraction"] for r in runs]
            values = [[a["value"] for a in r["attempts"] if a["value"] is not None] for r in runs]
            best: list[float] = [max(v) for v in values if v]
            statuses = sorted({r["status"] for r in runs})
            rows.append(f"| `{name}` | `{vname}`: {V.VARIANTS[vname].description} | {len(runs)} | "
                        f"{min(fractions):.2f} / {statistics.median(fractions):.2f} / {max(fractions):.2f} | "
                        f"{sum(f >= 1.0 for f in fractions)}/{len(runs)} | "
                        f"{_fmt(statistics.median(best)) if best else '-'} / {_fmt(max(best)) if best else '-'} | "
                        f"{', '.join(statuses)} |")
    return rows


def _unit_rows(data: dict[str, Any]) -> list[str]:
    rows = ["| variant | fails these unit checks | must fail (tests/assignments/test_a2_variants.py) | seed-dependent |",
            "|---|---|---|---|"]
    for vname, failed in data["unit"].items():
        variant = V.VARIANTS[vname]
        rows.append(f"| `{vname}`: {variant.description} | {', '.join(f'`{x}`' for x in failed) or 'none'} | "
                    f"{', '.join(f'`{x}`' for x in sorted(variant.fails)) or 'none (a right variant)'} | "
                    f"{', '.join(f'`{x}`' for x in sorted(variant.unsure)) or '-'} |")
    return rows


HEADER = """# Calibration of Assignment 2 (`a2_cem_qlearning`)

Written by `reference_solutions/a2_cem_qlearning/calibrate.py` (do not edit by hand; rerun it). It runs
the **same check functions** the grader runs (`grader.engine.grading.run_check`), in-process through
`grader.boundary.local.LocalStudent` (values still cross the wire format), on a namespace built from
`reference.py` with one definition swapped per variant (`variants.py`). Students are named `calib-000`,
`calib-001`, ...; each gets the seeds the grader would derive for that name, so every run here is the
run the grader would make for such a student.

**Pass rule.** Each threshold met earns a third of the check's points. A run that does not meet every
threshold is repeated once with a second seed (`grader.checks.rl.best_of_attempts`); the better run
counts and both are recorded in the result's details and plotted in the feedback.

**Why these protocols.** Grading one submission must take well under 3 minutes on 2 cores, so every
protocol is the cheapest one that still separates right from wrong with a margin:

* *Tabular CEM on Taxi* samples its 500 sessions per iteration from the student's policy table with
  numpy, in lockstep, on the transition table of the grader's Taxi (start states from the grader's
  seeded `reset`; the table replays `env.step` exactly, as `tests/assignments/test_a2_content.py` checks). Greedy
  play of a CEM table is brittle (a start state whose row never learned loops until the 200-step limit,
  costing about 2 points of mean return), hence a top threshold of -5 rather than 7.
* *Approximate CEM* stops at the first batch averaging 300 and grades that network greedily; the greedy
  policy is usually much better than the sampled batch (median about 450). About one run in 25 collapses
  instead (its batches never reach 300 and its greedy policy scores 150 to 230): the second seed is there
  for those.
* *CEM over weights* stops when the population averages 300; mu, the mean of the elites, then scores
  about 500.
* *Q-learning on Taxi* runs 3000 episodes (1000 leave start states unlearned), ten side by side.
* *EV-SARSA on CliffWalking* is evaluated **while exploring** (epsilon 0.2, random actions drawn by the
  grader): greedy play cannot tell it from Q-learning, whose greedy path along the cliff edge is even
  shorter (-13), but which loses about -100 per episode as soon as it explores.

**Budgets.** The env-step budget bounds the grader's own loop; exceeding it ends the check with status
`timeout` (its partial learning curve is still recorded). For the three CEM checks it is the
protocol's own bound (every episode at the step limit) and cannot be exceeded; for Q-learning and
EV-SARSA, whose episode count is fixed but whose episodes last as long as the agent takes to reach the
goal, it is about 4 times what the reference uses at most, so an agent that never learns to reach the
goal is stopped early (a `timeout`, without a second attempt). The time budget is the check's
`timeout_s` in CPU seconds (the sandbox's processes and the grader's own thread, so a busy machine does
not change a verdict), for both attempts together, with a wall-clock safety cap of `wall_cap_factor`
times it.
"""


def write_report(course: V.Course, data: dict[str, Any]) -> str:
    env = data["environment"]
    lines = [HEADER,
             f"Run on {env['date']} ({env['machine']}, numpy {env['numpy']}, torch {env['torch']}, gymnasium "
             f"{env['gymnasium']}, torch threads 1) with {data['n_seeds']} reference seeds"
             + "".join(f" ({n} for `{c}`)" for c, n in data.get("seeds_for", {}).items())
             + f" and {data['n_variant_seeds']} seeds per variant; {env['minutes']:.0f} minutes in all, on a "
             "machine shared with other jobs (the times are upper bounds).", "",
             "## Protocols", "", *_protocol_rows(course), "",
             "## The reference", "",
             "The graded value is the mean return over the 100 evaluation episodes. The margin is the lowest "
             "first-attempt value minus the top threshold, also in units of that run's standard error of the "
             "mean.", "", *_reference_rows(course, data), "",
             "## Known-wrong variants (and right ones written differently)", "",
             "Each variant fails the performance checks below with the score shown (a variant listed with full "
             "marks is caught by the unit checks instead, see the last table).", "",
             *_variant_rows(course, data), "",
             "## Unit checks failed by each variant", "", *_unit_rows(data), ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=40)
    parser.add_argument("--variant-seeds", type=int, default=10)
    parser.add_argument("--seeds-for", action="append", default=[], metavar="CHECK=N")
    parser.add_argument("--only", default="")
    parser.add_argument("--no-variants", action="store_true")
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--report-only", action="store_true",
                        help="rewrite the markdown from calibration_results.json without running anything")
    args = parser.parse_args(argv)
    if args.report_only:
        DOC.write_text(write_report(V.Course.load(), json.loads(RESULTS.read_text(encoding="utf-8"))),
                       encoding="utf-8")
        print(f"wrote {DOC}")
        return 0
    torch.set_num_threads(1)
    started = time.monotonic()
    course = V.Course.load()
    checks = [c for c in course.protocols if not args.only or c in args.only.split(",")]
    seeds_for = {k: int(v) for k, v in (item.split("=") for item in args.seeds_for)}
    data: dict[str, Any] = {"n_seeds": args.seeds, "n_variant_seeds": args.variant_seeds, "seeds_for": seeds_for,
                            "reference": {}, "variants": {}, "unit": {}}
    for check in checks:
        data["reference"][check] = run_many(course, check, None, seeds_for.get(check, args.seeds), sys.stderr)
        if args.no_variants:
            continue
        data["variants"][check] = {}
        for variant in V.VARIANTS.values():
            if check in V.checks_using(course, variant):
                data["variants"][check][variant.name] = run_many(course, check, variant, args.variant_seeds,
                                                                 sys.stderr)
    data["unit"] = unit_table(course)
    import gymnasium  # noqa: PLC0415

    data["environment"] = {"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, "
                           f"{__import__('os').cpu_count()} cores", "numpy": np.__version__,
                           "torch": torch.__version__, "gymnasium": gymnasium.__version__,
                           "minutes": (time.monotonic() - started) / 60}
    report = write_report(course, data)
    if args.no_write:
        print(report)
        return 0
    DOC.parent.mkdir(parents=True, exist_ok=True)
    DOC.write_text(report, encoding="utf-8")
    RESULTS.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {DOC} and {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
