"""The ``rlgrade`` command: argument parsing and printing only.

Every command calls into the library (``grader.runners.batch``, ``grader.engine.grading``,
``grader.authoring.validate``); errors the user can fix are one-line messages with a
non-zero exit status, never tracebacks.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from grader.core.errors import GraderError, UsageError
from grader.course.config import Course, find_course


def _console(stderr: bool = False) -> Console:
    """A console that never cuts text: without a terminal (a log, a CI job, a pipe) lines are as long as they need."""
    stream = sys.stderr if stderr else sys.stdout
    width = None if stream.isatty() else 10_000
    return Console(stderr=stderr, highlight=False, soft_wrap=True, width=width)


console = _console()
err_console = _console(stderr=True)

SUBMIT_WRITTEN_WITH_WARNINGS = 9
"""Exit status of ``rlgrade submit`` when the zip was written but some cells failed (8: refused, nothing written)."""

STATUS_STYLE = {"passed": "green", "failed": "red", "error": "magenta", "timeout": "yellow", "skipped": "dim",
                "graded": "green"}


def _course(args: argparse.Namespace) -> Course:
    return find_course(getattr(args, "course", None))


def cmd_list(args: argparse.Namespace) -> int:
    course = _course(args)
    table = Table(title=f"Assignments in {course.root}")
    for col in ("name", "title", "questions", "checks", "points"):
        table.add_column(col, justify="right" if col in ("questions", "checks", "points") else "left")
    for name in course.assignment_names():
        a = course.load(name)
        table.add_row(a.name, a.title, str(len(a.questions)), str(len(a.checks)), f"{a.max_score:g}")
    console.print(table)
    return 0


def _score_table(rows: list[tuple[str, float, float, str]], title: str) -> Table:
    table = Table(title=title)
    table.add_column("student")
    table.add_column("score", justify="right")
    table.add_column("max", justify="right")
    table.add_column("status")
    for student, score, max_score, status in sorted(rows):
        style = STATUS_STYLE.get(status, "")
        table.add_row(escape(student), f"{score:g}", f"{max_score:g}", f"[{style}]{status}[/]")
    return table


def cmd_grade(args: argparse.Namespace) -> int:
    from grader.intake.submissions import collect_submissions
    from grader.runners.batch import BatchGrader
    from grader.runners.progress import Progress
    course = _course(args)
    assignment = course.load(args.assignment)
    out = Path(args.out)
    _check_workers(args.workers)
    if args.student:
        subs = collect_submissions([Path(p) for p in args.paths], args.student)
    else:
        from grader.intake.downloads import collect
        subs = collect([Path(p) for p in args.paths], out / "intake", lms=args.lms,
                       notebook_name=assignment.template_notebook.name)
    batch = BatchGrader(assignment, out, Path(args.db) if args.db else None, workers=args.workers,
                        resume=not args.no_resume, require_isolation=not args.allow_weak_sandbox,
                        db_timeout_s=args.db_timeout, dask=args.dask)
    with Progress(len(subs), label=assignment.name) as progress:
        summary = batch.run(subs, on_event=progress.event)
    console.print(_score_table(summary.results, f"{assignment.title}: {len(summary.results)} graded now"))
    if assignment.manual:
        console.print(f"{assignment.manual_points:g} of the {assignment.max_score:g} points are written answers graded "
                      f"by TAs: see `rlgrade manual status {assignment.name} --db {batch.db_path}`.")
    if summary.skipped:
        console.print(f"{summary.skipped} submission(s) already graded earlier were skipped "
                      "(same file, same assignment version); pass --no-resume to grade them again.")
    console.print(f"Grades: {out / 'grades.csv'}   Feedback: {out / 'feedback'}/   "
                  f"Results: {out / 'results'}/   Gradebook: {batch.db_path}")
    report = getattr(summary, "report_path", None)
    if report:
        console.print(f"Class report: {report}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """Grade the bundled example submissions of every assignment (the README's main job).

    All the assignments' examples go to one worker pool (grader.runners.batch.grade_batches), so that a worker
    done with one assignment's examples starts on the next one's while the others still train.
    """
    import dataclasses

    from grader.intake.submissions import collect_submissions
    from grader.runners.batch import BatchGrader, grade_batches
    from grader.runners.progress import Progress
    course = _course(args)
    out = Path(args.out)
    _check_workers(args.workers)
    names = args.assignments or course.assignment_names()
    jobs = []
    for name in names:
        assignment = course.load(name)
        examples = assignment.private_dir / "examples"
        if not examples.is_dir() or not any(examples.glob("*.ipynb")):
            console.print(f"{name}: no example submissions in {examples}; skipped")
            continue
        batch = BatchGrader(assignment, out / name, workers=args.workers, resume=not args.no_resume,
                            require_isolation=not args.allow_weak_sandbox)
        jobs.append((batch, collect_submissions([examples])))
    if not jobs:
        console.print("no example submissions found")
        return 0
    owners = {id(sub): batch.assignment.name for batch, subs in jobs for sub in subs}

    with Progress(sum(len(subs) for _b, subs in jobs), label=", ".join(b.assignment.name for b, _s in jobs)
                  ) as progress:
        def event(kind: str, sub: Any, result: Any) -> None:
            # Example names repeat across assignments (full_marks, broken): say whose each one is.
            progress.event(kind, dataclasses.replace(sub, student=f"{owners[id(sub)]}/{sub.student}"), result)

        summaries = grade_batches(jobs, on_event=event)
    for (batch, _subs), summary in zip(jobs, summaries, strict=True):
        name = batch.assignment.name
        rows = summary.results or _rows_from_gradebook(batch)
        console.print(_score_table(rows, f"{batch.assignment.title} ({name})"))
        console.print(f"  feedback: {out / name / 'feedback'}/   grades: {out / name / 'grades.csv'}")
        if summary.report_path:
            console.print(f"  class report: {summary.report_path}")
    return 0


def _rows_from_gradebook(batch: object) -> list[tuple[str, float, float, str]]:
    from grader.records.gradebook import Gradebook
    with Gradebook(batch.db_path) as book:  # type: ignore[attr-defined]
        return [(r["student"], r["score"], r["max_score"], r["status"])
                for r in book.effective_scores(batch.assignment.name)]  # type: ignore[attr-defined]


def _check_workers(workers: int | None) -> None:
    if workers is not None and workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")


def cmd_validate(args: argparse.Namespace) -> int:
    from grader.authoring.validate import validate_assignment
    course = _course(args)
    assignment = course.load(args.assignment)
    report = validate_assignment(assignment, require_isolation=not args.allow_weak_sandbox)
    if args.seeds:
        from grader.authoring.validate import seed_sweep
        sweep = seed_sweep(assignment, args.seeds, console=console)
        report.items.extend(sweep)
        _print_sweep([item.figures for item in sweep if item.figures], args.seeds)
    if args.variants:
        from grader.authoring.validate import parameter_sweep
        report.items.extend(parameter_sweep(assignment, args.variants, require_isolation=not args.allow_weak_sandbox,
                                            console=console))
    if args.mutants:
        from grader.authoring.mutants import mutation_report
        sources = {"auto": None, "both": ("reference", "notebook")}.get(args.mutate, (args.mutate,))
        mutants = mutation_report(assignment, max_mutants=args.max_mutants, time_budget_s=args.mutants_budget,
                                  max_check_seconds=args.max_check_seconds, functions=args.mutants_function,
                                  sources=sources, training=not args.no_training)
        for line in mutants.describe():
            console.print(escape(str(line)))
    table = Table(title=f"Validation of {assignment.name}")
    table.add_column("requirement")
    table.add_column("result")
    table.add_column("details")
    for item in report.items:
        table.add_row(escape(item.name), "[green]ok[/]" if item.ok else "[red]FAILED[/]", escape(item.details))
    console.print(table)
    console.print("[green]valid[/]" if report.ok else "[red]not valid[/]")
    return 0 if report.ok else 1


def _print_sweep(rows: list[dict[str, Any]], n_seeds: int) -> None:
    """The performance checks' figures over the seeds: what choosing thresholds needs."""

    def mmm(v: Any) -> str:
        return "-" if not v else f"{v[0]:.3g} / {v[1]:.3g} / {v[2]:.3g}"

    table = Table(title=f"Performance checks of the solution over {n_seeds} seeds")
    for col in ("check", "full marks", "at 1st attempt", "retried", "graded value min/med/max",
                "1st attempts min/med/max", "top threshold", "lowest margin", "in SE", "s/check"):
        table.add_column(col, justify="left" if col == "check" else "right")
    for r in rows:
        table.add_row(escape(r["check"]), f"{r['full_marks']}/{r['seeds']}", str(r["first_attempt_full"]),
                      str(r["retries"]), mmm(r["graded"]), mmm(r["first"]),
                      "-" if r["top_threshold"] is None else f"{r['top_threshold']:g}",
                      "-" if r["lowest_margin"] is None else f"{r['lowest_margin']:+.3g}",
                      "-" if r["lowest_margin_in_se"] is None else f"{r['lowest_margin_in_se']:+.1f}",
                      f"{r['max_seconds']:.1f}")
    console.print(table)


def _authoring_root(args: argparse.Namespace) -> Path:
    """Course root for commands that may create it (new, import-nbgrader)."""
    import os

    from grader.course.config import COURSE_ENV_VAR
    return Path(getattr(args, "course", None) or os.environ.get(COURSE_ENV_VAR) or Path.cwd())


def cmd_new(args: argparse.Namespace) -> int:
    from grader.authoring.scaffold import KINDS, new_assignment
    root = _authoring_root(args)
    path = new_assignment(root, args.name, args.kind)
    console.print(escape(f"Created {path} and {root / 'reference_solutions' / args.name} ({args.kind}). Next: edit "
                         f"the solution notebook, then `rlgrade --course {root} validate {args.name}`. "
                         + KINDS[args.kind].next_step).rstrip())
    return 0


def _kind_names() -> list[str]:
    from grader.authoring.scaffold import KINDS
    return list(KINDS)


def _kinds_help() -> str:
    from grader.authoring.scaffold import KINDS
    return "kinds:\n" + "\n".join(f"  {k.name:16} {k.summary}" for k in KINDS.values())


def cmd_import_nbgrader(args: argparse.Namespace) -> int:
    from grader.authoring.nbgrader_import import import_nbgrader
    root = _authoring_root(args)
    imported = import_nbgrader(Path(args.source), args.name, root, overwrite=args.force)
    console.print(f"Imported {args.source} as {args.name}: {len(imported.checks)} checks in {imported.public_dir}")
    for note in imported.notes:
        console.print(f"  note: {escape(str(note))}")
    return 0


def cmd_release(args: argparse.Namespace) -> int:
    from grader.release.bundle import release_assignment
    assignment = _course(args).load(args.assignment)
    out = Path(args.out) if args.out else Path("release") / assignment.name
    students = None
    if args.roster:  # per-student notebooks (grader.release.student_notebooks)
        from grader.release.student_notebooks import roster_ids
        students = roster_ids(Path(args.roster))
    elif assignment.parameters is not None:
        console.print(f"  note: {assignment.name} has per-student parameters, but without --roster every student "
                      "gets the common template's numbers (the grader restores each student's own before grading): "
                      "pass --roster roster.csv to write each student's own notebook.")
    report = release_assignment(assignment, out, force=args.force, students=students)
    for note in report.notes:
        console.print(f"  note: {escape(str(note))}")
    console.print(f"Released {assignment.name} to {out}: {len(report.files)} files, leak check passed.")
    return 0


def cmd_submit(args: argparse.Namespace) -> int:
    from grader.course.config import find_course_of_notebook
    from grader.student.submit import submit_notebook
    path = Path(args.notebook)
    out = Path(args.out) if args.out else path.resolve().parent
    course = find_course_of_notebook(path, getattr(args, "course", None))
    done = submit_notebook(path, course, out, args.assignment, student_id=args.student,
                           cell_timeout_s=args.cell_timeout, strict=args.strict)
    for warning in done.warnings:
        err_console.print(f"[yellow]note:[/] {escape(warning)}")
    if not done.failures:
        console.print(f"Your notebook ran top to bottom. Upload this file: {done.path}")
        return 0
    err_console.print(f"[yellow]Written with warnings:[/] {len(done.failures)} cell(s) did not run to the end, as "
                      "they will not when the course grades the notebook:")
    for failure in done.failures:
        err_console.print(f"  - {escape(failure.describe(done.titles))}")
    if done.questions:
        err_console.print("These questions will lose the points of the checks that need those cells: "
                          + escape("; ".join(done.questions)) + ".")
    err_console.print("You can upload the zip as it is (the other questions are graded as usual), or fix the "
                      "cells and run `rlgrade submit` again.")
    console.print(f"Upload this file: {done.path}")
    return SUBMIT_WRITTEN_WITH_WARNINGS


def cmd_check(args: argparse.Namespace) -> int:
    from grader.course.config import find_course_of_notebook
    from grader.student.check import HIDDEN_CHECKS_NOTE, check_notebook, infer_assignment
    path = Path(args.notebook)
    course = find_course_of_notebook(path, getattr(args, "course", None))
    marks = {"passed": "[green]PASS[/]", "failed": "[red]FAIL[/]", "error": "[magenta]ERROR[/]",
             "timeout": "[yellow]TIMEOUT[/]", "skipped": "[dim]SKIP[/]"}
    def on_event(kind: str, data: Any) -> None:
        # One line per check as it finishes: a check that trains an agent takes a while.
        if kind == "executed":
            skipped = data.get("skipped", 0)
            left_out = f" ({skipped} skipped: marked skip-grading)" if skipped else ""
            console.print(f"{escape(path.name)} ({escape(assignment)}): ran {data['cells']} code cell(s) from top to "
                          f"bottom{left_out}; its public checks"
                          f"{' (without the training checks)' if args.skip_training else ''}:")
        elif kind == "regrade":
            console.print("  [yellow]the machine was too busy for the time limits: checking again from the start[/]")
        elif kind == "check":
            took = f" ({data.duration_s:.1f} s)" if data.duration_s >= 1.0 else ""
            console.print(f"  {marks.get(data.status, data.status)} {escape(data.name)}  "
                          f"{data.score:g}/{data.max_score:g}{took}")

    if not path.is_file():
        raise UsageError(f"no such notebook: {path}")
    assignment = args.assignment or infer_assignment(path, course)
    result = check_notebook(path, course, assignment=assignment, question=args.question,
                            skip_training=args.skip_training, on_event=on_event)
    if result.status == "failed":
        err_console.print(f"[red]This notebook could not be checked:[/] {escape(result.error or '')}")
        return 1
    # The messages in full, never in a table: long messages and names must not be cut.
    checks = [t for t in result.tests if not t.manual]
    problems = [t for t in checks if t.status != "passed"]
    if problems:
        console.print("\nWhat to fix:")
        for t in problems:
            console.print(f"\n[bold]{escape(t.name)}[/] ({t.status}, {t.score:g}/{t.max_score:g})")
            for line in (t.output or "(no message)").splitlines():
                console.print(f"    {escape(line)}")
    written = [t for t in result.tests if t.manual]
    if written:
        console.print("\nWritten answers (graded by the course staff, not by these checks):")
        for t in written:
            console.print(f"  {escape(t.name)} ({t.max_score:g} points): {escape(t.output)}")
    passed = sum(t.status == "passed" for t in checks)
    score = sum(t.score for t in checks)
    most = sum(t.max_score for t in checks)
    console.print(f"\n{passed} of {len(checks)} public checks pass ({score:g} of {most:g} points). "
                  f"{HIDDEN_CHECKS_NOTE}")
    sandbox = result.sandbox or {}
    # Say which mode ran, always (the README promises it): students compare runs on different machines.
    if sandbox.get("mode") == "namespaces":
        console.print("[dim]Your notebook ran in the grader's sandbox (Linux namespaces), as the course grades it.[/]")
    else:
        console.print(f"[dim]Your notebook ran in a plain separate process, not in the grader's sandbox "
                      f"({escape(str(sandbox.get('reason', 'no sandbox on this machine')))}); the checks and their "
                      "scores are the same.[/]")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from grader.outputs.exports import export_all
    from grader.records.gradebook import Gradebook
    course = _course(args)
    assignment = course.load(args.assignment)
    out = Path(args.out)
    db = Path(args.db) if args.db else out / "gradebook.db"
    if not db.is_file():
        raise UsageError(f"no gradebook at {db}; pass --db PATH (the file `rlgrade grade` wrote)")
    with Gradebook(db) as book:
        summary = export_all(book, assignment, out, roster=Path(args.roster) if args.roster else None,
                             id_column=args.id_column)
    console.print(f"Exported {assignment.name} to {out}: grades.csv, gradescope/, canvas.csv")
    canvas = getattr(summary, "canvas", None)
    if canvas is not None:
        if getattr(canvas, "missing_id", False):
            console.print("[yellow]canvas.csv: set \\[canvas] assignment_id in assignment.toml, or Canvas will "
                          "create a new column instead of filling the assignment's.[/]")
        for label in ("unmatched", "needs_review"):
            items = getattr(canvas, label, None)
            if items:
                console.print(f"canvas.csv {label.replace('_', ' ')}: {escape(', '.join(map(str, items)))}")
        waiting = getattr(canvas, "manual_pending", None)
        if waiting:
            console.print(f"canvas.csv leaves empty the students whose written answers wait for a TA "
                          f"({len(waiting)}: {escape(', '.join(waiting[:10]))}{' ...' if len(waiting) > 10 else ''}); "
                          f"see `rlgrade manual status {assignment.name} --db {db}`.")
    return 0


def cmd_override(args: argparse.Namespace) -> int:
    import getpass

    from grader.outputs.exports import write_grades_csv
    from grader.records.gradebook import Gradebook
    course = _course(args)
    assignment = course.load(args.assignment)
    if args.check not in {m.name for m in assignment.manual}:
        assignment.check(args.check)  # a clear error for an unknown check
    db = Path(args.db)
    if not db.is_file():
        raise UsageError(f"no gradebook at {db}")
    author = args.author or getpass.getuser()
    with Gradebook(db) as book:
        book.add_override(assignment.name, args.student, args.check, args.score, args.reason, author)
        if args.out:
            write_grades_csv(book, assignment, Path(args.out) / "grades.csv")
    console.print(f"Override recorded: {escape(args.student)} {escape(args.check)} = {args.score:g} "
                  f"by {escape(author)} ({escape(args.reason)}); it applies in every export.")
    return 0


def cmd_backup(args: argparse.Namespace) -> int:
    from grader.records.backup import backup
    info = backup(Path(args.db), args.out)  # a str: a trailing / (a folder) must survive
    console.print(f"Backed up {escape(args.db)} to {escape(info.summary())}.")
    return 0


def cmd_restore(args: argparse.Namespace) -> int:
    from grader.records.backup import restore
    info, kept = restore(Path(args.backup), Path(args.db))
    console.print(f"Restored {escape(args.db)} from {escape(info.summary())}.")
    if kept is not None:
        console.print(f"What {escape(args.db)} held before is kept in {escape(str(kept))}.")
    if info.counts.get("queued or running uploads"):
        console.print("Uploads that were waiting or being graded when the backup was taken are graded when the "
                      "portal starts.")
    return 0


def cmd_manual(args: argparse.Namespace) -> int:
    """`rlgrade manual status|export|import|rubric`: manual parts graded by TAs, offline."""
    import getpass

    from grader.manual.offline import export_csv, import_csv
    from grader.records.gradebook import Gradebook
    from grader.records.manual_store import ManualBook
    assignment = _course(args).load(args.assignment)
    if not assignment.manual:
        raise UsageError(f"{assignment.name} has no manual parts: add [[manual]] tables to its assignment.toml "
                         "(see docs/manual_grading.md)")
    db = Path(args.db)
    if not db.is_file():
        raise UsageError(f"no gradebook at {db}; pass --db PATH (the file `rlgrade grade` or `rlgrade serve` uses)")
    with Gradebook(db) as book:
        manual = ManualBook(book)
        manual.ensure(assignment)
        if args.manual_command == "export":
            out = Path(args.out) if args.out else Path(f"{assignment.name}-manual.csv")
            rows = export_csv(manual, assignment, out, parts=args.part or None)
            console.print(f"Wrote {rows} answers to {out}. Tick rubric items with x, fill in adjustment and comment, "
                          f"then: rlgrade manual import {assignment.name} {out} --db {db}")
        elif args.manual_command == "import":
            report = import_csv(manual, assignment, Path(args.file), grader=args.grader or getpass.getuser(),
                                force=args.force)
            console.print(f"Imported {report.saved} grading(s); {report.unchanged} unchanged; "
                          f"{len(report.skipped)} skipped.")
            for line in report.skipped:
                console.print(f"  skipped: {escape(line)}")
            if args.out:
                from grader.outputs.exports import write_grades_csv
                write_grades_csv(book, assignment, Path(args.out) / "grades.csv")
        elif args.manual_command == "rubric":
            for part in assignment.manual:
                console.print(f"[bold]{part.name}[/] ({part.points:g} points, scored {part.scoring}ly)")
                for k, item in enumerate(manual.rubric(assignment.name, part.name), start=1):
                    console.print(f"  {k}. [{item.id}] {item.points:+g}  {escape(item.description)}")
                for change in manual.history(assignment.name, part.name):
                    if change.author == "assignment.toml":
                        continue
                    console.print(f"  {change.created_at[:16]} {escape(change.author)} {change.action} item "
                                  f"{change.item_id}: {change.old_points} -> {change.new_points} "
                                  f"({change.affected} grading(s) re-scored)")
        else:
            table = Table(title=f"Manual parts of {assignment.name}")
            for col in ("part", "points", "answers", "graded", "changed", "waiting", "regrades"):
                table.add_column(col, justify="left" if col == "part" else "right")
            requests = manual.requests(assignment=assignment.name, state="open")
            for part in assignment.manual:
                answers = manual.answers(assignment.name, part.name)
                count = {k: sum(r.status == k for r in answers) for k in ("graded", "changed", "ungraded")}
                table.add_row(part.name, f"{part.points:g}", str(len(answers)), str(count["graded"]),
                              str(count["changed"]), str(count["changed"] + count["ungraded"]),
                              str(sum(r.target == part.name for r in requests)))
            console.print(table)
    return 0


def build_parser() -> argparse.ArgumentParser:
    course_help = "course directory (default: $RLGRADE_COURSE, the current directory, or the bundled course)"
    parser = argparse.ArgumentParser(prog="rlgrade", description="Autograder for reinforcement-learning notebooks.")
    parser.add_argument("--course", help=course_help)
    # --course is accepted after the command too (`rlgrade validate NAME --course DIR`).
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--course", help=course_help, default=argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add = sub.add_parser

    def add_parser(name: str, **kwargs: Any) -> argparse.ArgumentParser:
        return _add(name, parents=[common], **kwargs)

    sub.add_parser = add_parser  # type: ignore[method-assign]

    p = sub.add_parser("list", help="list the course's assignments and their points")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("grade", help="grade notebooks (files or folders) into an output folder")
    p.add_argument("assignment")
    p.add_argument("paths", nargs="+", metavar="PATH")
    p.add_argument("--out", required=True, help="output folder: results/, feedback/, grades.csv")
    p.add_argument("--db", help="gradebook file (default: OUT/gradebook.db)")
    p.add_argument("--student", help="student id, for a single notebook")
    p.add_argument("--lms", choices=("auto", "canvas", "moodle", "gradescope", "plain"), default="auto",
                   help="format of a downloaded LMS export (default: detect)")
    p.add_argument("--workers", type=int, default=None, help="parallel workers (default: number of cores)")
    p.add_argument("--no-resume", action="store_true", help="grade again submissions already in the gradebook")
    p.add_argument("--allow-weak-sandbox", action="store_true",
                   help="run even where namespaces are unavailable (only for trusted notebooks)")
    p.add_argument("--dask", metavar="ADDRESS", help="grade on a Dask cluster (e.g. tcp://scheduler:8786)")
    p.add_argument("--db-timeout", type=float, default=30.0, metavar="SECONDS",
                   help="how long to wait for a gradebook locked by another process (default 30)")
    p.set_defaults(func=cmd_grade)

    p = sub.add_parser("export", help="write grades.csv, Gradescope results and a Canvas CSV from the gradebook")
    p.add_argument("assignment")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--db", help="gradebook file (default: OUT/gradebook.db)")
    p.add_argument("--roster", help="Canvas roster CSV to match students")
    p.add_argument("--id-column", default="ID", choices=("ID", "SIS User ID", "SIS Login ID"))
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("override", help="adjust one check's score by hand, with a reason (kept in every export)")
    p.add_argument("assignment")
    p.add_argument("student")
    p.add_argument("check")
    p.add_argument("score", type=float)
    p.add_argument("--reason", required=True)
    p.add_argument("--author", help="who decided (default: your user name)")
    p.add_argument("--db", required=True, help="the gradebook file")
    p.add_argument("--out", help="also rewrite OUT/grades.csv")
    p.set_defaults(func=cmd_override)

    p = sub.add_parser("manual", help="written answers graded by TAs: progress, CSV export/import, rubrics")
    msub = p.add_subparsers(dest="manual_command", metavar="ACTION")
    msub.required = True
    for action, text in (("status", "how many answers of each manual part are graded"),
                         ("export", "write a CSV to grade offline (rubric items as columns to tick)"),
                         ("import", "save the gradings of a filled-in CSV (never overwrites newer ones)"),
                         ("rubric", "print each part's rubric and its history")):
        mp = msub.add_parser(action, help=text, parents=[common])
        mp.add_argument("assignment")
        if action == "import":
            mp.add_argument("file", help="the CSV written by `rlgrade manual export`")
            mp.add_argument("--grader", help="who graded (default: your user name)")
            mp.add_argument("--force", action="store_true",
                            help="let the file win over gradings saved since the export")
            mp.add_argument("--out", help="also rewrite OUT/grades.csv")
        if action == "export":
            mp.add_argument("--out", help="the CSV file (default: ASSIGNMENT-manual.csv)")
            mp.add_argument("--part", action="append", help="only this manual part (repeatable)")
        mp.add_argument("--db", required=True, help="the gradebook file")
    p.set_defaults(func=cmd_manual)

    p = sub.add_parser("demo", help="grade the bundled example submissions of every assignment")
    p.add_argument("assignments", nargs="*", metavar="ASSIGNMENT", help="default: all")
    p.add_argument("--out", default="out", help="output folder (default: out/)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--no-resume", action="store_true")
    p.add_argument("--allow-weak-sandbox", action="store_true")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("validate", help="check that the solution gets full marks and the template 0")
    p.add_argument("assignment")
    p.add_argument("--allow-weak-sandbox", action="store_true")
    p.add_argument("--seeds", type=int, metavar="N",
                   help="also run the reference's performance checks over N seeds: pass rate and margins")
    p.add_argument("--variants", type=int, metavar="N",
                   help="also grade the solution with the per-student parameters of N students: full marks on each")
    p.add_argument("--mutants", action="store_true",
                   help="also grade automatic mutants of the reference (and of the solution notebook's answers) and "
                        "report those no check caught, and those only a training check caught")
    p.add_argument("--max-mutants", type=int, default=None, metavar="N", help="stop after this many mutants")
    p.add_argument("--mutants-budget", type=float, default=300.0, metavar="SECONDS",
                   help="total time for the mutants, training checks included (default: 300)")
    p.add_argument("--max-check-seconds", type=float, default=30.0, metavar="SECONDS",
                   help="budget of one check run: checks slower than this on the unmutated code are left out "
                        "(default: 30)")
    p.add_argument("--mutants-function", action="append", metavar="NAME",
                   help="mutate only this function (a top-level name, Class.method or a method name); repeatable")
    p.add_argument("--mutate", choices=("auto", "reference", "notebook", "both"), default="auto",
                   help="what to mutate: reference.py, the solution notebook's answers, or both (auto: both when "
                        "the assignment has training checks, else reference.py)")
    p.add_argument("--no-training", action="store_true",
                   help="judge mutants with the unit checks only (training checks are the slow part)")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("new", help="scaffold a new assignment that validates out of the box",
                       formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_kinds_help())
    p.add_argument("name")
    p.add_argument("--kind", default="basic", choices=_kind_names(), help="what to scaffold (default: basic)")
    p.set_defaults(func=cmd_new)

    p = sub.add_parser("import-nbgrader", help="turn an nbgrader source notebook into an rlgrade assignment")
    p.add_argument("source")
    p.add_argument("name")
    p.add_argument("--force", action="store_true", help="overwrite an existing assignment of that name")
    p.set_defaults(func=cmd_import_nbgrader)

    p = sub.add_parser("release", help="write the student bundle (fails if anything private would leak)")
    p.add_argument("assignment")
    p.add_argument("--out", help="output folder (default: release/ASSIGNMENT)")
    p.add_argument("--force", action="store_true", help="replace an existing bundle folder")
    p.add_argument("--roster", metavar="CSV",
                   help="write one notebook per student (their own parameters) instead of the common template; "
                        "the roster CSV of `rlgrade roster import` (student id, name, e-mail)")
    p.set_defaults(func=cmd_release)

    p = sub.add_parser("submit", help="run your notebook top to bottom and pack it for upload")
    p.add_argument("notebook")
    p.add_argument("--assignment")
    p.add_argument("--student", help="your student id (written in the manifest)")
    p.add_argument("--out", help="where to write the archive: a folder, or a FILE.zip (default: beside the notebook)")
    p.add_argument("--cell-timeout", type=float, default=None, metavar="SECONDS")
    p.add_argument("--strict", action="store_true",
                   help="refuse a notebook with a cell that raises or times out (default: write it, with warnings)")
    p.epilog = ("Exit status: 0 the zip was written; 9 it was written with warnings (cells that failed: their "
                "questions lose points); 8 refused, nothing written (the notebook's process died, or it belongs to "
                "another assignment); 4 not a notebook; 2 a wrong name or path.")
    p.set_defaults(func=cmd_submit)

    p = sub.add_parser("backup", help="copy a gradebook (with the portal's tables) while it is in use")
    p.add_argument("db", metavar="DB", help="the gradebook file (the portal's --db)")
    p.add_argument("out", metavar="OUT", help="the backup file, or a folder for DB-YYYYmmdd-HHMMSS.db")
    p.set_defaults(func=cmd_backup)

    p = sub.add_parser("restore", help="put a backup back in place of a gradebook (stop the portal first)")
    p.add_argument("backup", metavar="BACKUP", help="a file written by rlgrade backup")
    p.add_argument("db", metavar="DB", help="the gradebook file to replace (its old content is kept beside it)")
    p.set_defaults(func=cmd_restore)

    from grader.portal.cli import add_parsers
    add_parsers(sub)  # `serve` and `roster import|add-staff|reset|sign-out|list`

    p = sub.add_parser("check", help="run the public checks on your notebook")
    p.add_argument("notebook")
    p.add_argument("--assignment", help="assignment name (default: read from the notebook)")
    p.add_argument("--question", help="only the checks of this question")
    p.add_argument("--skip-training", action="store_true",
                   help="leave out the checks that train an agent (unit checks only: seconds instead of minutes)")
    p.set_defaults(func=cmd_check)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``rlgrade`` command."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except GraderError as exc:
        err_console.print(f"[red]rlgrade:[/] {escape(exc.message)}")
        return exc.exit_code
    except OSError as exc:
        where = f" ({exc.filename})" if exc.filename else ""
        reason = escape(exc.strerror or str(exc))
        err_console.print(f"[red]rlgrade:[/] cannot write the outputs{escape(where)}: {reason}. "
                          "Free some space or choose another --out; graded submissions are saved, run again to "
                          "resume.")
        return 7
    except KeyboardInterrupt:
        err_console.print("[yellow]rlgrade: interrupted; graded submissions are saved, run again to resume[/]")
        return 130


if __name__ == "__main__":
    sys.exit(main())
