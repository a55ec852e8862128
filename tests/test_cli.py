"""The ``rlgrade`` command, run in-process with ``--course`` pointing at a throwaway course."""

from __future__ import annotations

import argparse
import csv
import io
import sqlite3
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest
from conftest import SOLUTION_CELLS, build_course, make_notebook
from rich.console import Console

import grader.cli as cli
from grader.authoring.strip_solutions import write_template

RIGHT_ADD = "def add(a, b):\n    return a + b"


def rlgrade(*args: str) -> tuple[int, str, str]:
    """Run ``rlgrade ARGS``; return (exit code, stdout, stderr).

    Tables go to a wide console so that assertions do not depend on line
    wrapping; error messages go through the command's own stderr console.
    """
    out, err = io.StringIO(), io.StringIO()
    wide = Console(file=out, width=300, highlight=False, color_system=None)
    saved = cli.console
    cli.console = wide
    try:
        with redirect_stdout(out), redirect_stderr(err):
            code = cli.main(list(args))
    finally:
        cli.console = saved
    return code, out.getvalue(), err.getvalue()


def grades(path: Path) -> dict[str, dict[str, str]]:
    with path.open() as f:
        return {row["student"]: row for row in csv.DictReader(f)}


def db_rows(path: Path) -> int:
    with sqlite3.connect(path) as conn:
        return int(conn.execute("SELECT COUNT(*) FROM submissions").fetchone()[0])


@pytest.fixture(scope="module")
def course(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_course(tmp_path_factory.mktemp("cli") / "course")


@pytest.fixture(scope="module")
def subs(tmp_path_factory: pytest.TempPathFactory, course: Path) -> Path:
    folder = tmp_path_factory.mktemp("subs")
    private, public = course / "reference_solutions" / "demo", course / "assignments" / "demo"
    (folder / "alice.ipynb").write_bytes((private / "demo_solution.ipynb").read_bytes())
    (folder / "bob.ipynb").write_bytes((public / "demo.ipynb").read_bytes())
    make_notebook([RIGHT_ADD, "ANSWER = 41"], folder / "carol.ipynb")
    return folder


@pytest.fixture(scope="module")
def graded(tmp_path_factory: pytest.TempPathFactory, course: Path, subs: Path) -> tuple[Path, int, str, str]:
    out = tmp_path_factory.mktemp("out")
    code, stdout, stderr = rlgrade("--course", str(course), "grade", "demo", str(subs), "--out", str(out),
                                   "--workers", "1")
    return out, code, stdout, stderr


EXPECTED = {"alice": ("4", "graded", "1", "2", "1"), "bob": ("0", "graded", "0", "0", "0"),
            "carol": ("3", "graded", "1", "2", "0")}


# --------------------------------------------------------------------- grade

@pytest.mark.slow

def test_grade_writes_every_output(graded: tuple[Path, int, str, str]) -> None:
    out, code, _stdout, stderr = graded
    assert code == 0, stderr
    for student in EXPECTED:
        assert (out / "results" / f"{student}.json").is_file()
        assert (out / "feedback" / f"{student}.html").is_file()
    assert (out / "gradebook.db").is_file() and db_rows(out / "gradebook.db") == 3
    table = grades(out / "grades.csv")
    with (out / "grades.csv").open() as f:
        header = next(csv.reader(f))
    assert header[:7] == ["student", "score", "max_score", "status", "add_small", "add_random", "answer"]
    assert {s: (r["score"], r["status"], r["add_small"], r["add_random"], r["answer"]) for s, r in table.items()} \
        == EXPECTED
    assert all(r["max_score"] == "4" for r in table.values())

@pytest.mark.slow

def test_grade_prints_a_score_table_and_progress(graded: tuple[Path, int, str, str]) -> None:
    out, _, stdout, stderr = graded
    assert "3 graded now" in stdout
    for student in EXPECTED:
        assert student in stdout
    assert str(out / "grades.csv") in stdout
    assert "[3/3]" in stderr  # one progress line per submission when stderr is not a terminal

@pytest.mark.slow

def test_grade_resumes_and_no_resume_regrades_in_place(graded: tuple[Path, int, str, str], course: Path,
                                                       subs: Path) -> None:
    out = graded[0]
    code, stdout, _ = rlgrade("--course", str(course), "grade", "demo", str(subs), "--out", str(out))
    assert code == 0
    assert "3 submission(s) already graded earlier were skipped" in stdout
    assert "0 graded now" in stdout
    before = grades(out / "grades.csv")
    code, stdout, _ = rlgrade("--course", str(course), "grade", "demo", str(subs), "--out", str(out),
                              "--no-resume", "--workers", "1")
    assert code == 0 and "3 graded now" in stdout and "skipped" not in stdout
    assert db_rows(out / "gradebook.db") == 3
    assert {s: r["score"] for s, r in grades(out / "grades.csv").items()} == \
           {s: r["score"] for s, r in before.items()}

@pytest.mark.slow

def test_two_workers_give_the_same_grades(graded: tuple[Path, int, str, str], course: Path, subs: Path,
                                          tmp_path: Path) -> None:
    code, _, stderr = rlgrade("--course", str(course), "grade", "demo", str(subs), "--out", str(tmp_path / "two"),
                              "--workers", "2")
    assert code == 0, stderr
    one, two = grades(graded[0] / "grades.csv"), grades(tmp_path / "two" / "grades.csv")
    assert {s: {k: v for k, v in r.items() if k != "submitted_at"} for s, r in one.items()} == \
           {s: {k: v for k, v in r.items() if k != "submitted_at"} for s, r in two.items()}

@pytest.mark.slow

def test_grade_one_file_as_a_given_student(course: Path, subs: Path, tmp_path: Path) -> None:
    code, _, stderr = rlgrade("--course", str(course), "grade", "demo", str(subs / "carol.ipynb"),
                              "--student", "Carol Dupré", "--out", str(tmp_path))
    assert code == 0, stderr
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == ["Carol_Dupre.json"]
    assert grades(tmp_path / "grades.csv")["Carol_Dupre"]["score"] == "3"


def test_unknown_assignment_is_a_one_line_error(course: Path, subs: Path, tmp_path: Path) -> None:
    code, stdout, stderr = rlgrade("--course", str(course), "grade", "dmeo", str(subs), "--out", str(tmp_path))
    assert code == 2
    assert stdout == ""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert "unknown assignment 'dmeo'; did you mean 'demo'?" in lines[0]
    assert "Traceback" not in stderr
    assert not (tmp_path / "gradebook.db").exists()


@pytest.mark.parametrize("case", ["missing path", "empty folder", "student for a folder", "bad course"])
def test_usage_errors_exit_2(course: Path, subs: Path, tmp_path: Path, case: str) -> None:
    (tmp_path / "empty").mkdir()
    args = {
        "missing path": (["--course", str(course), "grade", "demo", str(tmp_path / "nope")], "no such file or folder"),
        "empty folder": (["--course", str(course), "grade", "demo", str(tmp_path / "empty")], "no notebooks to grade"),
        "student for a folder": (["--course", str(course), "grade", "demo", str(subs), "--student", "x"],
                                 "--student applies to a single notebook"),
        "bad course": (["--course", str(tmp_path / "empty"), "grade", "demo", str(subs)], "no assignments/ folder"),
    }
    argv, words = args[case]
    code, _, stderr = rlgrade(*argv, "--out", str(tmp_path / "out"))
    assert code == 2
    assert words in stderr and "Traceback" not in stderr
    assert len(stderr.strip().splitlines()) == 1


def test_paths_with_markup_characters_are_shown_as_they_are(course: Path, tmp_path: Path) -> None:
    missing = tmp_path / "hw[red]" / "x[/]y.ipynb"
    code, _, stderr = rlgrade("--course", str(course), "grade", "demo", str(missing), "--out", str(tmp_path / "o"))
    assert code == 2
    assert str(missing) in stderr


@pytest.mark.timeout(15)
def test_a_negative_worker_count_is_refused(course: Path, subs: Path, tmp_path: Path) -> None:
    code, _, stderr = rlgrade("--course", str(course), "grade", "demo", str(subs / "carol.ipynb"), "--out",
                              str(tmp_path), "--workers", "-1")
    assert code == 2 and "--workers" in stderr


def test_grade_without_paths_is_an_argument_error(course: Path, tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as info:
        rlgrade("--course", str(course), "grade", "demo", "--out", str(tmp_path))
    assert info.value.code == 2


def test_grade_without_out_is_an_argument_error(course: Path, subs: Path) -> None:
    with pytest.raises(SystemExit) as info:
        rlgrade("--course", str(course), "grade", "demo", str(subs))
    assert info.value.code == 2


# --------------------------------------------------------------------- list and validate


def test_list(course: Path) -> None:
    code, stdout, _ = rlgrade("--course", str(course), "list")
    assert code == 0
    line = next(x for x in stdout.splitlines() if "Demo assignment" in x)
    assert [c.strip() for c in line.strip("│ ").split("│")] == ["demo", "Demo assignment", "2", "3", "4"]

@pytest.mark.slow

def test_validate_a_good_assignment(course: Path) -> None:
    code, stdout, stderr = rlgrade("--course", str(course), "validate", "demo")
    assert code == 0, stdout + stderr
    assert "FAILED" not in stdout
    for requirement in ("template matches the solution", "solution gets full marks",
                        "template gets 0 without grader errors", "solution regrade is identical",
                        "template regrade is identical"):
        assert requirement in stdout
    assert stdout.strip().endswith("valid")

@pytest.mark.slow

def test_validate_catches_a_broken_solution(tmp_path: Path) -> None:
    root = build_course(tmp_path / "course")
    private, public = root / "reference_solutions" / "demo", root / "assignments" / "demo"
    cells = [(k, s.replace("\\n", "\n").replace("return a + b", "return a - b")) for k, s in SOLUTION_CELLS]
    make_notebook(cells, private / "demo_solution.ipynb")
    write_template(private / "demo_solution.ipynb", public / "demo.ipynb")
    code, stdout, _ = rlgrade("--course", str(root), "validate", "demo")
    assert code == 1
    row = next(x for x in stdout.splitlines() if "solution gets full marks" in x)
    assert "FAILED" in row and "1/4" in row and "add_small" in row
    assert "not valid" in stdout
    template_row = next(x for x in stdout.splitlines() if "template gets 0" in x)
    assert "ok" in template_row


def test_validate_an_unknown_assignment(course: Path) -> None:
    code, _, stderr = rlgrade("--course", str(course), "validate", "nope")
    assert code == 2 and "unknown assignment 'nope'" in stderr


# --------------------------------------------------------------------- check


HIDDEN_TRAP = '''
from pathlib import Path
Path({marker!r}).write_text("hidden checks were imported")

def check_add_random(ctx):
    Path({marker!r}).write_text("a hidden check ran")
'''


@pytest.fixture(scope="module")
def trapped(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A course whose hidden checks leave a file behind if they are ever imported or run."""
    base = tmp_path_factory.mktemp("trap")
    root = build_course(base / "course")
    marker = base / "hidden-ran.txt"
    (root / "reference_solutions" / "demo" / "hidden_checks.py").write_text(HIDDEN_TRAP.format(marker=str(marker)))
    return root, marker

@pytest.mark.slow

def test_check_runs_only_public_checks(trapped: tuple[Path, Path], tmp_path: Path) -> None:
    root, marker = trapped
    nb = tmp_path / "mine.ipynb"
    make_notebook(["def add(a, b):\n    raise ValueError('bad [/] value [b]: q[s][a]')", "ANSWER = 41"], nb)
    code, stdout, stderr = rlgrade("--course", str(root), "check", str(nb), "--assignment", "demo")
    assert code == 0, stderr
    assert "add_small" in stdout and "answer" in stdout
    assert "add_random" not in stdout
    assert not marker.exists(), marker.read_text() if marker.exists() else ""
    assert "expected 42, got 41" in stdout
    assert "bad [/] value [b]: q[s][a]" in stdout  # the student's text, not rich markup
    assert "0 of 2 public checks pass" in stdout
    assert "Hidden checks run when the course grades your submission" in stdout
    # The mode it ran in is always said (issue 24): the grader's sandbox, or a plain process and why.
    assert "Your notebook ran in the grader's sandbox" in stdout or "Your notebook ran in a plain separate" in stdout

@pytest.mark.slow

def test_check_counts_cells_as_submit_does(trapped: tuple[Path, Path], tmp_path: Path) -> None:
    """Issue 24: `check` said "ran 18 code cells" where the submit manifest said 16 executed and 2 skipped."""
    import nbformat

    root, _ = trapped
    nb = make_notebook([RIGHT_ADD, "ANSWER = 42", "import time\ntime.sleep(0)  # a demo cell"])
    nb.cells[2].metadata["tags"] = ["skip-grading"]
    nbformat.write(nb, str(tmp_path / "mine.ipynb"))
    code, stdout, _ = rlgrade("--course", str(root), "check", str(tmp_path / "mine.ipynb"), "--assignment", "demo")
    assert code == 0
    assert "ran 2 code cell(s) from top to bottom (1 skipped: marked skip-grading)" in stdout, stdout


def test_check_one_question(trapped: tuple[Path, Path], tmp_path: Path) -> None:
    root, marker = trapped
    nb = tmp_path / "mine.ipynb"
    make_notebook([RIGHT_ADD, "ANSWER = 42"], nb)
    code, stdout, _ = rlgrade("--course", str(root), "check", str(nb), "--assignment", "demo", "--question", "q2")
    assert code == 0
    assert "answer" in stdout and "add_small" not in stdout
    assert "1 of 1 public checks pass" in stdout
    assert not marker.exists()


def test_check_an_unknown_question(course: Path, tmp_path: Path) -> None:
    nb = tmp_path / "mine.ipynb"
    make_notebook([RIGHT_ADD], nb)
    code, _, stderr = rlgrade("--course", str(course), "check", str(nb), "--assignment", "demo", "--question", "q9")
    assert code == 2 and "no question or public check 'q9'" in stderr and "q1, q2" in stderr

@pytest.mark.slow

def test_check_infers_the_longest_matching_assignment(tmp_path: Path) -> None:
    import shutil

    root = build_course(tmp_path / "course")
    for side in ("assignments", "reference_solutions"):
        shutil.copytree(root / side / "demo", root / side / "demo2")
    (root / "assignments" / "demo2" / "demo.ipynb").rename(root / "assignments" / "demo2" / "demo2.ipynb")
    nb = tmp_path / "demo2_alice.ipynb"
    make_notebook([RIGHT_ADD, "ANSWER = 42"], nb)
    code, stdout, stderr = rlgrade("--course", str(root), "check", str(nb))
    assert code == 0, stderr
    assert "demo2_alice.ipynb (demo2): ran 2 code cell(s)" in stdout


def test_check_cannot_guess_the_assignment(course: Path, tmp_path: Path) -> None:
    nb = tmp_path / "homework.ipynb"
    make_notebook([RIGHT_ADD], nb)
    code, _, stderr = rlgrade("--course", str(course), "check", str(nb))
    assert code == 2 and "pass --assignment NAME" in stderr


def test_check_an_unreadable_notebook(course: Path, tmp_path: Path) -> None:
    nb = tmp_path / "demo_broken.ipynb"
    nb.write_bytes(b'{"cells": [')
    code, stdout, stderr = rlgrade("--course", str(course), "check", str(nb))
    assert code == 1
    assert "could not be checked" in stderr and "not valid JSON" in stderr
    assert stdout == ""


def test_check_a_missing_notebook(course: Path, tmp_path: Path) -> None:
    code, _, stderr = rlgrade("--course", str(course), "check", str(tmp_path / "nope.ipynb"), "--assignment", "demo")
    assert code == 2 and "no such notebook" in stderr


def test_no_command_is_an_argument_error() -> None:
    with pytest.raises(SystemExit) as info:
        rlgrade()
    assert info.value.code == 2


def _leaf_parsers(parser: argparse.ArgumentParser, words: tuple[str, ...] = ()):
    """Every full command (``grade``, ``roster import``, ...) with its parser."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _leaf_parsers(sub, (*words, name))
            return
    yield words, parser


def test_course_is_accepted_after_every_command(tmp_path: Path) -> None:
    leaves = list(_leaf_parsers(cli.build_parser()))
    assert ("roster", "import") in [w for w, _ in leaves] and len(leaves) > 15
    for words, parser in leaves:
        args = []
        for action in parser._actions:
            if not action.option_strings and action.nargs != "*":
                args.append("1")  # a value every positional accepts (names, paths, scores)
            elif action.option_strings and action.required:
                args += [action.option_strings[0], "1"]
        parsed = cli.build_parser().parse_args([*words, *args, "--course", str(tmp_path)])
        assert parsed.course == str(tmp_path), words


def test_roster_import_takes_course_after_the_command(course: Path, tmp_path: Path) -> None:
    roster = tmp_path / "roster.csv"
    roster.write_text("student_id,name,email\nana,Ana,ana@example.edu\n")
    code, out, err = rlgrade("roster", "import", str(roster), "--db", str(tmp_path / "portal.db"),
                             "--course", str(course))
    assert code == 0, err
    assert "ana" in out and "#token=" in out

# --------------------------------------------------------------------- the student commands, as a student runs them


def run_rlgrade(*args: str, cwd: Path, env_extra: dict[str, str] | None = None) -> tuple[int, str, str]:
    """``rlgrade ARGS`` in a real process, its output piped (no terminal), no course in the environment."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "RLGRADE_COURSE"}
    env.update(env_extra or {})
    proc = subprocess.run([sys.executable, "-m", "grader.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300, check=False)
    return proc.returncode, proc.stdout, proc.stderr


@pytest.fixture(scope="module")
def bundle(tmp_path_factory: pytest.TempPathFactory, course: Path) -> Path:
    from grader.course.config import Course
    from grader.release.bundle import release_assignment

    return release_assignment(Course(course).load("demo"), tmp_path_factory.mktemp("download") / "demo").out_dir


def test_check_without_a_terminal_cuts_nothing_and_shows_progress(bundle: Path, tmp_path: Path) -> None:
    long = "a message that goes on " * 20 + "and ends here"
    make_notebook([f"def add(a, b):\n    raise ValueError({long!r})", "ANSWER = 41"], bundle / "demo.ipynb")
    code, out, err = run_rlgrade("check", "demo.ipynb", cwd=bundle)
    assert code == 0, err
    assert "ran 2 code cell(s)" in out and "FAIL add_small  0/1" in out and "FAIL answer  0/1" in out
    assert long in out and "…" not in out
    assert "0 of 2 public checks pass (0 of 2 points). Hidden checks run when the course grades" in out


def test_check_and_submit_find_the_bundle_from_the_notebooks_folder(bundle: Path, tmp_path: Path) -> None:
    make_notebook([RIGHT_ADD, "ANSWER = 42"], bundle / "demo.ipynb")
    code, out, err = run_rlgrade("check", str(bundle / "demo.ipynb"), cwd=bundle.parent)  # from the parent folder
    assert code == 0 and "2 of 2 public checks pass" in out, err
    elsewhere = tmp_path / "desktop"
    elsewhere.mkdir()
    (elsewhere / "demo.ipynb").write_bytes((bundle / "demo.ipynb").read_bytes())
    code, out, err = run_rlgrade("check", "demo.ipynb", cwd=elsewhere)
    assert code == 2 and "cannot find the checks of demo.ipynb" in err and "the folder you downloaded" in err
    assert "course directory" not in err


def test_submit_exit_statuses(bundle: Path, tmp_path: Path) -> None:
    make_notebook(["def add(a, b):\n    return a + b", "raise NotImplementedError()", "ANSWER = 42"],
                  bundle / "demo.ipynb")
    code, out, err = run_rlgrade("submit", "demo.ipynb", "--student", "ann", cwd=bundle)
    assert code == 9, err
    assert "Written with warnings" in err and "Code cell [2] (cell 2 of the notebook)" in err
    assert "raised NotImplementedError" in err and "Upload this file:" in out
    assert "Kernel is running over TCP" not in err
    assert (bundle / "demo-ann-submission.zip").is_file()
    code, out, err = run_rlgrade("submit", "demo.ipynb", "--student", "ann", "--strict", cwd=bundle)
    assert code == 8 and "raised NotImplementedError" in err
    (bundle / "demo.ipynb").write_text("not a notebook")
    code, out, err = run_rlgrade("submit", "demo.ipynb", cwd=bundle)
    assert code == 4, err


def test_check_skip_training_leaves_out_the_performance_checks(tmp_path: Path) -> None:
    root = build_course(tmp_path / "course")
    toml = root / "assignments" / "demo" / "assignment.toml"
    toml.write_text(toml.read_text().replace('function = "check_answer"',
                                             'function = "check_answer"\nkind = "performance"'))
    nb = make_notebook([RIGHT_ADD, "ANSWER = 42"], tmp_path / "demo.ipynb")
    assert nb.cells
    code, out, _ = rlgrade("--course", str(root), "check", str(tmp_path / "demo.ipynb"), "--skip-training")
    assert code == 0 and "add_small" in out and "answer" not in out.replace("(demo)", "")
    assert "without the training checks" in out and "1 of 1 public checks pass" in out


def test_demo_grades_every_assignments_examples_in_one_run(tmp_path: Path) -> None:
    import shutil

    root = build_course(tmp_path / "course")
    for folder in ("assignments", "reference_solutions"):
        shutil.copytree(root / folder / "demo", root / folder / "demo_b")
    (root / "assignments" / "demo_b" / "demo.ipynb").rename(root / "assignments" / "demo_b" / "demo_b.ipynb")
    (root / "reference_solutions" / "demo_b" / "demo_solution.ipynb").rename(
        root / "reference_solutions" / "demo_b" / "demo_b_solution.ipynb")
    for name in ("demo", "demo_b"):
        examples = root / "reference_solutions" / name / "examples"
        examples.mkdir()
        (examples / "full_marks.ipynb").write_bytes((root / "reference_solutions" / name /
                                                     f"{name}_solution.ipynb").read_bytes())
        make_notebook([RIGHT_ADD, "ANSWER = 41"], examples / "half.ipynb")
    code, stdout, stderr = rlgrade("--course", str(root), "demo", "--out", str(tmp_path / "out"), "--workers", "2")
    assert code == 0, stderr
    for name in ("demo", "demo_b"):
        assert f"{name}/full_marks: 4/4 graded" in stderr and f"{name}/half: 3/4 graded" in stderr
        assert f"({name})" in stdout
        assert grades(tmp_path / "out" / name / "grades.csv").keys() == {"full_marks", "half"}
