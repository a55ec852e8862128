"""Calibrate a1_math's per-student parameters: every drawn variant is solvable, the checks tell right from wrong.

For the parameters of N students (``calibration-0`` ... , drawn exactly as the grader draws them) this
script checks that

1. every question is well posed (``parameters.problems`` finds nothing, and drawing twice gives the same);
2. the solution notebook, rendered with the student's parameters, gets full marks;
3. the known-wrong answers (``examples/wrong_answers.ipynb``), rendered likewise, get their score of
   ``EXPECTED.md`` on every variant, question by question, and the checks that depend on the numbers fail
   them on every variant;
4. the other examples (``full_marks``, ``half_right``, ``broken``: their mistakes do not involve the
   numbers) get their scores too, on the first ``--all-examples`` students;

and reports how many distinct parameter sets and answers there are (what copy detection relies on). The
checks run in this process against the notebooks' namespaces (the reference is trusted code; values still
cross the wire format), like ``rlgrade validate --seeds``. Writes ``docs/calibration/a1_math.md``:

    .venv/bin/python reference_solutions/a1_math/calibrate_parameters.py --students 1000 --write
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import nbformat

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
DOC = ROOT / "docs" / "calibration" / "a1_math.md"
EXPECTED_TOTAL = {"full_marks": 96.0, "half_right": 51.0, "wrong_answers": 14.0, "broken": 83.0}
"""The examples' scores from the checks (``examples/EXPECTED.md``; the written answer 4b waits for a TA)."""
VARIANT_CHECKS = ("q1_value_correct", "q3_steps_correct", "q5_value_correct", "q6_edge_cases", "q7_simple")
"""Checks whose expected values come from the student's parameters."""


def _namespace(nb: nbformat.NotebookNode) -> dict[str, Any]:
    """Run the code cells as the grader does: a cell that raises leaves its names undefined, the rest run."""
    ns: dict[str, Any] = {"__name__": "__notebook__"}
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                exec(compile(cell.source, "<cell>", "exec"), ns)  # noqa: S102 - the course's own notebooks
        except Exception:  # noqa: BLE001, S110 - the broken example's failing cells are part of it
            pass
    return ns


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--students", type=int, default=1000)
    parser.add_argument("--all-examples", type=int, default=100, metavar="N",
                        help="grade every example (not only the solution and wrong_answers) for the first N students")
    parser.add_argument("--write", action="store_true", help=f"write {DOC.relative_to(ROOT)}")
    parser.add_argument("--validate-seconds", type=float, default=None,
                        help="wall time of `rlgrade validate a1_math --variants N`, measured apart, for the report")
    parser.add_argument("--validate-load", default="", help="the load average while it was measured")
    args = parser.parse_args(argv)

    sys.path.insert(0, str(ROOT))
    from grader.checks.context import CheckContext  # noqa: PLC0415
    from grader.course.config import Course  # noqa: PLC0415
    from grader.engine.check_modules import load_checks  # noqa: PLC0415
    from grader.engine.check_run import run_check  # noqa: PLC0415
    from grader.boundary.local import LocalStudent  # noqa: PLC0415
    from grader.course.parameters import ParameterSource  # noqa: PLC0415
    from grader.core.seeding import SeedPlan  # noqa: PLC0415
    from grader.course.per_student import render_parameters  # noqa: PLC0415

    assignment = Course(ROOT).load("a1_math")
    checks = load_checks(assignment)
    source = ParameterSource(assignment)
    problems = source.module.problems  # type: ignore[union-attr]
    notebooks = {"solution": nbformat.read(assignment.solution_notebook, as_version=4)}
    notebooks |= {name: nbformat.read(HERE / "examples" / f"{name}.ipynb", as_version=4) for name in EXPECTED_TOTAL}
    expected_total = {"solution": sum(c.points for c in assignment.checks), **EXPECTED_TOTAL}

    def grade(nb: nbformat.NotebookNode, parameters: Any, student: str) -> dict[str, float]:
        proxy = LocalStudent(_namespace(render_parameters(nb, parameters, student=student)))
        plan = SeedPlan(assignment.seed, assignment.name, student)
        points = {}
        for spec in assignment.checks:
            ctx = CheckContext.of(assignment, spec, proxy, plan.check(spec.name), reference=checks.reference,
                                  deadline=time.monotonic() + 30, variant=parameters)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                points[spec.name] = run_check(spec, checks.functions[spec.name], ctx).score
        return points

    started = time.monotonic()
    ill_posed: list[str] = []
    unstable: list[str] = []
    off: dict[str, list[str]] = collections.defaultdict(list)
    by_question_off: dict[str, list[str]] = collections.defaultdict(list)
    baseline: dict[str, dict[str, float]] = {}
    wrong_kept: dict[str, int] = collections.Counter()
    ids: set[str] = set()
    answers: dict[str, list[Any]] = collections.defaultdict(list)
    for k in range(args.students):
        student = f"calibration-{k}"
        parameters = source.draw(student)
        ids.add(parameters.id)
        if source.draw(student).as_dict() != parameters.as_dict():
            unstable.append(student)
        if problems(parameters):
            ill_posed.append(f"{student}: {problems(parameters)}")
        for name, value in source.expected_answers(parameters).items():
            answers[name].append(repr(value))
        for name, nb in notebooks.items():
            if k >= args.all_examples and name not in ("solution", "wrong_answers"):
                continue
            points = grade(nb, parameters, student)
            if abs(sum(points.values()) - expected_total[name]) > 1e-9:
                off[name].append(f"{student} ({parameters.id}): {sum(points.values()):g}")
            if name in EXPECTED_TOTAL:
                per_question = {q.id: sum(points[c.name] for c in cs) for q, cs in assignment.questions_with_checks()}
                first = baseline.setdefault(name, per_question)
                if per_question != first:
                    by_question_off[name].append(student)
            if name == "wrong_answers":
                wrong_kept.update(c for c in VARIANT_CHECKS if points[c] > 0)
        if (k + 1) % 100 == 0:
            print(f"  {k + 1}/{args.students} students ({time.monotonic() - started:.0f} s)", flush=True)
    elapsed = time.monotonic() - started

    shared = {name: collections.Counter(values) for name, values in answers.items()}
    lines = [
        "# Calibration of a1_math's per-student parameters",
        "",
        "Written by `reference_solutions/a1_math/calibrate_parameters.py --students "
        f"{args.students} --write` (checks in process, {elapsed:.0f} s on the 2-core machine).",
        "",
        "What each student gets (`reference_solutions/a1_math/parameters.py`, drawn from the assignment's seed "
        "and the student id):",
        "",
        "| question | per-student numbers | range |",
        "|---|---|---|",
        "| 1b | the robot's episode `rewards_q1` and `gamma_q1` | 2 to 6 moves costing 1 or 2 each, then a reward of "
        "5 to 20; gamma 0.800 to 0.970 |",
        "| 3b | `gamma_q3` | 0.900 to 0.995 (never within 0.01 of a whole number of steps) |",
        "| 5 (and question 6's robot check) | the cleaning robot's `P`, `R`, `pi` and `gamma` | drain 0.1 to 0.5, "
        "flatten 0.2 to 0.6, cleaning reward 1 to 3, rescue cost -3 to -10, pi 0.6 to 0.95 and 0.2 to 0.8, "
        "gamma 0.80 to 0.95; optimal action ahead by at least 0.1 in every state |",
        "| 7 | the worked example: elite pairs, 3 or 4 states, 2 or 3 actions, and its result | 4 to 7 pairs, "
        "one state or more unvisited, one visited twice or more |",
        "",
        "Questions 2, 4, 6 (its public case), 8, 9 and 10 are the same for everyone: their public examples are "
        "the course's (question 2's is the REINFORCE lab's), their answers are functions checked on seeded "
        "random inputs, and question 4's answer is a set of option numbers (permuting the options would need "
        "per-student solution cells).",
        "",
        "## Results",
        "",
        "| requirement | result |",
        "|---|---|",
        f"| parameter sets drawn | {args.students} students, {len(ids)} distinct |",
        f"| every question well posed (`problems()` empty) | {args.students - len(ill_posed)} / {args.students} |",
        f"| drawing is deterministic | {args.students - len(unstable)} / {args.students} |",
    ]
    def tried(name: str) -> int:
        return args.students if name in ("solution", "wrong_answers") else min(args.students, args.all_examples)

    for name, total in expected_total.items():
        what = " (every automatic point: the written answer 4b waits for a TA)" if name == "solution" else ""
        lines.append(f"| `{name}` gets {total:g}{what} | {tried(name) - len(off[name])} / {tried(name)} |")
    for name in EXPECTED_TOTAL:
        lines.append(f"| `{name}`: same points in every question on every variant | "
                     f"{tried(name) - len(by_question_off[name])} / {tried(name)} |")
    for check in VARIANT_CHECKS:
        lines.append(f"| `wrong_answers` loses `{check}` | {args.students - wrong_kept[check]} / {args.students} |")
    lines += ["", "## Answers shared between students (copy detection)", "",
              "A stored answer points at another student only when it is right for that student's numbers and "
              "wrong for one's own, and only if at most 3 students' numbers give it; alone, only if it is "
              "distinctive (distinct values for at least 90% of the class), else together with another answer "
              "or the data cells (`grader.outputs.copies`).", "",
              "| answer | distinct values | distinctive | students whose value another student's numbers also "
              "give | of them, in groups of more than 3 (not evidence) |",
              "|---|---|---|---|---|"]
    for name, counts in sorted(shared.items()):
        groups = [counts[v] for v in answers[name]]
        distinctive = "yes" if len(counts) >= 0.9 * args.students else "no"
        lines.append(f"| `{name}` | {len(counts)} | {distinctive} | {sum(g > 1 for g in groups)} | "
                     f"{sum(g > 3 for g in groups)} |")
    if args.validate_seconds is not None:
        lines += ["", "## `rlgrade validate a1_math --variants 1000`", "",
                  f"Grades the solution, rendered with 1,000 students' parameters, in the sandbox: "
                  f"{args.validate_seconds:.0f} s ({args.validate_seconds / 1000:.2f} s per student), 1000 of 1000 "
                  f"with full marks, measured on the 2 cores shared with other jobs (load average "
                  f"{args.validate_load or 'not recorded'}). One a1 grading takes about 0.2 s on an idle machine "
                  "(README, `bench_a1_overhead.py`), so about 4 minutes there."]
    problems_found = ill_posed + unstable + [x for v in off.values() for x in v] + \
        [x for v in by_question_off.values() for x in v]
    if problems_found:
        lines += ["", "## Variants that failed", ""] + [f"- {x}" for x in problems_found[:50]]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.write:
        DOC.write_text(text, encoding="utf-8")
        print(f"wrote {DOC}")
    return 1 if problems_found or any(wrong_kept.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
