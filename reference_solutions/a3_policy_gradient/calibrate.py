"""Calibrate Assignment 3's checks: the reference over many seeds, and the known-wrong variants.

Runs the *same* check functions the grader runs (``grader.engine.grading.load_checks``), through
``grader.engine.grading.run_check``, against notebooks executed in-process behind
``grader.boundary.local.LocalStudent`` (see ``variants.py``). Each "seed" is a student id
(``calibration-000``, ...): the grader derives every seed of a check from the assignment's base seed,
the check's name and the student id, so calibration seed ``i`` replays exactly what grading student
``calibration-i`` would do. Torch runs on one thread, as in the sandbox.

    nice -n 10 .venv/bin/python reference_solutions/a3_policy_gradient/calibrate.py \\
        --seeds 50 --variant-seeds 20 --out docs/calibration/a3_policy_gradient.md

writes the Markdown table (committed) and the raw numbers as JSON
(``reference_solutions/a3_policy_gradient/calibration.json``). It takes about 40 minutes on one core
of the course machine; ``--only reference`` or ``--only sign_flip,wrong_axis`` runs a part.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib.metadata
import importlib.util
import json
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict
from pathlib import Path
from types import ModuleType
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from grader.checks.context import CheckContext  # noqa: E402
from grader.course.config import Assignment, find_course  # noqa: E402
from grader.engine.check_modules import LoadedChecks, load_checks  # noqa: E402
from grader.engine.check_run import run_check  # noqa: E402
from grader.boundary.local import LocalStudent  # noqa: E402
from grader.core.results import CheckResult  # noqa: E402
from grader.core.seeding import SeedPlan  # noqa: E402

LEARNING = ("q6_reinforce_learns", "q9_baseline_learns")


def _load(name: str, path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


VARIANTS = _load("a3_policy_gradient_variants", HERE / "variants.py")


def grade_check(assignment: Assignment, checks: LoadedChecks, student: LocalStudent, student_id: str,
                name: str) -> tuple[CheckResult, float]:
    """One check, exactly as the grader runs it for ``student_id`` (but in-process); with its wall time."""
    spec = assignment.check(name)
    plan = SeedPlan(assignment.seed, assignment.name, student_id)
    budget = spec.timeout_s or assignment.limits.check_timeout_s
    ctx = CheckContext.of(assignment, spec, student, plan.check(name), reference=checks.reference,
                          deadline=time.monotonic() + budget)
    started = time.monotonic()
    result = run_check(spec, checks.functions[name], ctx)
    return result, time.monotonic() - started


def _learning_row(result: CheckResult, wall: float) -> dict[str, Any]:
    attempts = result.details.get("attempts", [])
    return {
        "fraction": result.score / result.max_score, "status": result.status, "wall_s": round(wall, 2),
        "attempts": [{"seed": a["seed"], "fraction": a["fraction"], "episodes": a["training"]["episodes"],
                      "reached_at": a["training"]["target_reached_at"],
                      "best_rolling": a["training"]["best_rolling_mean"],
                      "eval_mean": a["evaluation"]["mean_return"], "eval_min": a["evaluation"]["min_return"]}
                     for a in attempts if "evaluation" in a],
        "message": result.output[:300],
    }


def run_solution(assignment: Assignment, checks: LoadedChecks, label: str, answers: Any, *,
                 n_seeds: int, learning: tuple[str, ...], log: Any) -> dict[str, Any]:
    """Every check over ``n_seeds`` student ids for one solution (the reference or a variant)."""
    student = VARIANTS.local_student(VARIANTS.fill(answers))
    unit = [c.name for c in assignment.checks if c.name not in LEARNING]
    out: dict[str, Any] = {"unit": {name: [] for name in unit}, "learning": {name: [] for name in learning}}
    for i in range(n_seeds):
        sid = f"calibration-{i:03d}"
        for name in unit:
            result, _ = grade_check(assignment, checks, student, sid, name)
            out["unit"][name].append(result.score / result.max_score)
        for name in learning:
            result, wall = grade_check(assignment, checks, student, sid, name)
            row = _learning_row(result, wall)
            out["learning"][name].append(row)
            log(f"{label:20s} {sid} {name:20s} {row['fraction']:.2f} "
                + " | ".join(f"ep {a['episodes']} reached {a['reached_at']} eval {a['eval_mean']:.1f}"
                             for a in row["attempts"]) + f"  ({wall:.1f} s)")
    return out


# ----------------------------------------------------------------- the report


def _q(values: list[float], digits: int = 0) -> str:
    if not values:
        return "-"
    fmt = f"{{:.{digits}f}}"
    return " / ".join(fmt.format(v) for v in (min(values), statistics.median(values), max(values)))


def _upper_95(k: int, n: int) -> float:
    """One-sided 95% upper confidence bound of a rate with ``k`` events in ``n`` trials (Wilson score)."""
    if n == 0:
        return 1.0
    if k == 0:
        return 1 - 0.05 ** (1 / n)  # exact (Clopper-Pearson) for no events: about 3 / n
    z, p = 1.645, k / n
    centre = p + z * z / (2 * n)
    spread = z * ((p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5)
    return min(1.0, (centre + spread) / (1 + z * z / n))


def _learning_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    first = [r["attempts"][0] for r in rows if r["attempts"]]
    every = [a for r in rows for a in r["attempts"]]
    reached = [a["reached_at"] for a in every if a["reached_at"] is not None]
    return {
        "n": len(rows),
        "full": sum(r["fraction"] >= 1.0 for r in rows),
        "first_full": sum(a["fraction"] >= 1.0 for a in first),
        "retries": sum(len(r["attempts"]) > 1 for r in rows),
        "mean_fraction": statistics.mean(r["fraction"] for r in rows) if rows else 0.0,
        "attempts": len(every),
        "attempts_full": sum(a["fraction"] >= 1.0 for a in every),
        "attempts_reached": len(reached),
        "episodes": reached,
        "eval_graded": [max(r["attempts"], key=lambda a: a["fraction"])["eval_mean"] for r in rows if r["attempts"]],
        "eval_first": [a["eval_mean"] for a in first],
        "best_rolling": [a["best_rolling"] for a in every],
        "wall": [r["wall_s"] for r in rows],
    }


def report(assignment: Assignment, results: dict[str, Any], n_seeds: int, n_variant_seeds: int) -> str:
    protocol = {k: v for k, v in asdict(assignment.check("q6_reinforce_learns").training).items()
                if k not in ("loss", "baseline")}
    lines = [
        f"# Calibration of Assignment 3 (`{assignment.name}`, version {assignment.version})",
        "",
        "Generated by `reference_solutions/a3_policy_gradient/calibrate.py`, which runs the grader's own check",
        "functions (`grader.engine.grading.load_checks`, `grader.engine.grading.run_check`) in-process against",
        "`grader.boundary.local.LocalStudent`. Seed *i* is student id `calibration-i`: every seed of a check derives",
        "from the assignment's base seed, the check's name and the student id, so these runs replay what",
        "grading those students would do. Torch on one thread, as in the sandbox.",
        "",
        f"Run of {dt.date.today().isoformat()} on {platform.machine()} with {os.cpu_count()} cores (shared), "
        f"python {platform.python_version()}, torch {importlib.metadata.version('torch')}, "
        f"gymnasium {importlib.metadata.version('gymnasium')}, numpy {importlib.metadata.version('numpy')}.",
        "",
        "## The learning protocol (`[checks.training]` of `q6_reinforce_learns`; `q9_baseline_learns` adds "
        "the baseline)",
        "",
        "| setting | value |",
        "|---|---|",
    ]
    lines += [f"| `{k}` | {v} |" for k, v in protocol.items()]
    lines += [
        "",
        "Batches of `sessions_per_update` episodes run in lockstep in grader-owned environments (played",
        "ahead by the student side and replayed); the grader holds the networks and the Adam optimisers, the",
        "student side computes the gradient of the mean of its per-session losses at the grader's weights, and",
        "every step's probabilities, the sampled actions and a private sample of the gradients are audited",
        "(`grader.checks.rl.audit`). Training stops when the mean of the last 100 training returns reaches the",
        "target; the grader's network at that moment is evaluated greedily on 100 episodes seeded from the",
        "course's private secret. Without the target within the episode budget, the snapshot with the best",
        "rolling mean is evaluated. Each threshold met by the evaluation mean earns a quarter of the points, unless the best",
        "mean of 100 training returns stayed below `min_training_mean` (no learning: then nothing). A run",
        "short of full marks is repeated once with a second seed (`grader.checks.rl.best_of_attempts`); both",
        "attempts are recorded in the result.",
        "",
    ]
    ref = results.get("reference")
    if ref:
        lines += [f"## The reference solution ({n_seeds} seeds)", "",
                  "| check | full marks (with retry) | first attempt full | retries | episodes to target "
                  "(min / median / max, all attempts) | greedy eval of the graded snapshot (min / median / max) "
                  "| in-process wall s (min / median / max) |",
                  "|---|---|---|---|---|---|---|"]
        for name, rows in ref["learning"].items():
            s = _learning_summary(rows)
            lines.append(f"| `{name}` | {s['full']}/{s['n']} | {s['first_full']}/{s['n']} | {s['retries']} | "
                         f"{_q(s['episodes'])} ({s['attempts_reached']} of {s['attempts']} attempts reached it) | "
                         f"{_q(s['eval_graded'], 1)} | {_q(s['wall'], 1)} |")
        lines += [""]
        for name, rows in ref["learning"].items():
            s = _learning_summary(rows)
            k, n = s["attempts"] - s["attempts_full"], s["attempts"]
            p, upper = k / n, _upper_95(k, n)
            lines.append(f"* `{name}`: {k} of {n} attempts fell short of full marks (p = {p:.3f}, 95% upper bound "
                         f"{upper:.3f}). With the retry on an independent seed the failure rate is about p^2 = "
                         f"{p * p:.4f}, at most {upper * upper:.4f}: a pass rate of at least "
                         f"{100 * (1 - upper * upper):.1f}%.")
        bad_unit = {n: v for n, v in ref["unit"].items() if min(v) < 1.0}
        lines += ["", f"Unit checks: all {len(ref['unit'])} at full marks on every seed." if not bad_unit else
                  f"Unit checks below full marks: {sorted(bad_unit)}", ""]
    variants = {k: v for k, v in results.items() if k != "reference"}
    if variants:
        lines += [f"## Known-wrong variants ({n_variant_seeds} seeds each)", "",
                  "| variant | what is wrong | unit checks failed on every seed (must fail) | other unit checks "
                  "| learning check: full marks / mean fraction of points / greedy eval of the graded snapshot "
                  "(min / median / max) / best mean of 100 training returns, all attempts (min / median / max) |",
                  "|---|---|---|---|---|"]
        for label, res in variants.items():
            variant = VARIANTS.VARIANTS[label]
            must = sorted(n for n in variant.fails if n not in LEARNING)
            caught = [n for n in must if max(res["unit"][n]) < 1.0]
            missed = [n for n in must if max(res["unit"][n]) >= 1.0]
            others = [n for n in res["unit"] if n not in variant.fails and min(res["unit"][n]) < 1.0]
            cells = []
            for name, rows in res["learning"].items():
                s = _learning_summary(rows)
                expect = "must fail" if name in variant.fails else "not expected to fail"
                cells.append(f"`{name}` ({expect}): {s['full']}/{s['n']} / {s['mean_fraction']:.2f} / "
                             f"{_q(s['eval_graded'], 1)} / {_q(s['best_rolling'], 1)}")
            lines.append(f"| `{label}` | {variant.description} | {len(caught)} of {len(must)}: "
                         f"{', '.join(f'`{n}`' for n in caught)}{' MISSED: ' + ', '.join(missed) if missed else ''} | "
                         f"{'all pass' if not others else 'also failed: ' + ', '.join(others)} | "
                         f"{'<br>'.join(cells)} |")
        lines += [""]
    lines += [
        "## Reading the numbers",
        "",
        "* The thresholds 100, 200, 300 and 400 on the greedy evaluation sit far above a random policy",
        "  (about 22) and the sign-flipped policy (about 9), and the top one below the lowest evaluation of",
        "  a reference snapshot at the target; evaluating the snapshot *at the target* (not after a fixed",
        "  budget) is what keeps REINFORCE's late collapses from costing points.",
        "* A network that never learned can still play well greedily by luck (a random deterministic policy",
        "  sometimes balances the pole: in a first run of this calibration, the zero-signal `wrong_axis` loss",
        "  once evaluated at 120.5 and earned a quarter). Hence `min_training_mean`: the training returns",
        "  themselves must show learning before the evaluation counts.",
        "* With the retry, a correct solution fails only if two independent attempts both fall short: about",
        "  p^2 for a per-attempt rate p (the bullets under the reference's table give p and its 95% upper bound).",
        "* The named bugs are caught by name in the unit checks (the loss and its gradient on fixed-weight",
        "  networks, the entropy term's sign and scale, the baseline's gradient). Training alone catches only",
        "  those that stop learning (the sign flip, the zeroed returns of the wrong axis): ignoring the",
        "  discount, a wrong-signed entropy bonus of 0.01 or a leaking baseline still learn CartPole, as the",
        "  table shows, so the learning checks give them their points and the unit checks take theirs.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=50, help="seeds of the reference solution")
    parser.add_argument("--variant-seeds", type=int, default=20, help="seeds of each known-wrong variant")
    parser.add_argument("--only", default="", help="comma-separated: reference and/or variant names")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "calibration" / "a3_policy_gradient.md")
    parser.add_argument("--json", type=Path, default=HERE / "calibration.json", help="where the raw numbers go")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    assignment = find_course(ROOT).load("a3_policy_gradient")
    checks = load_checks(assignment)
    wanted = [x for x in args.only.split(",") if x] or ["reference", *VARIANTS.VARIANTS]
    results: dict[str, Any] = {}
    started = time.monotonic()

    def log(message: str) -> None:
        print(f"[{time.monotonic() - started:7.1f} s] {message}", flush=True)

    for label in wanted:
        if label == "reference":
            results[label] = run_solution(assignment, checks, label, {}, n_seeds=args.seeds, learning=LEARNING,
                                          log=log)
        else:
            variant = VARIANTS.VARIANTS[label]
            results[label] = run_solution(assignment, checks, label, variant.answers, n_seeds=args.variant_seeds,
                                          learning=variant.learning, log=log)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report(assignment, results, args.seeds, args.variant_seeds) + "\n", encoding="utf-8")
    args.json.write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    log(f"wrote {args.out} and {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
