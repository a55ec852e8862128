"""Faults of the grader's own environment: a locked gradebook, a full disk, a hung grading worker."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from conftest import REPO, build_course, make_notebook

from grader.cli import main
from grader.course.config import Course
from grader.intake.submissions import collect_submissions
from grader.runners.batch import BatchGrader


def _subs(tmp_path: Path, n: int = 2) -> Path:
    for i in range(n):
        make_notebook(["def add(a, b):\n    return a + b", "ANSWER = 42"], tmp_path / "subs" / f"s{i}.ipynb")
    return tmp_path / "subs"


def _hold_lock(db: Path, seconds: float) -> subprocess.Popen:
    code = textwrap.dedent(f"""
        import sqlite3, sys, time
        conn = sqlite3.connect({str(db)!r}, isolation_level=None)
        conn.execute("BEGIN EXCLUSIVE")
        print("locked", flush=True)
        time.sleep({seconds})
        conn.execute("ROLLBACK")
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_locked_gradebook_gives_a_clear_error(course_dir: Path, tmp_path: Path, capsys) -> None:
    subs = _subs(tmp_path)
    out = tmp_path / "out"
    args = ["--course", str(course_dir), "grade", "demo", str(subs), "--out", str(out), "--workers", "1"]
    assert main(args) == 0  # creates the gradebook
    holder = _hold_lock(out / "gradebook.db", 60)
    try:
        capsys.readouterr()
        code = main([*args, "--no-resume", "--db-timeout", "1.5"])
    finally:
        holder.kill()
        holder.wait()
        holder.stdout.close()
    err = capsys.readouterr().err
    assert code == 6
    assert "locked" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) <= 3


def test_briefly_locked_gradebook_is_waited_for(course_dir: Path, tmp_path: Path) -> None:
    subs = _subs(tmp_path)
    out = tmp_path / "out"
    args = ["--course", str(course_dir), "grade", "demo", str(subs), "--out", str(out), "--workers", "1"]
    assert main(args) == 0
    holder = _hold_lock(out / "gradebook.db", 1.0)
    try:
        assert main([*args, "--no-resume", "--db-timeout", "20"]) == 0
    finally:
        holder.wait()
        holder.stdout.close()


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a tiny tmpfs needs root")
def test_full_disk_gives_a_clear_error_and_no_half_written_files(course_dir: Path, tmp_path: Path) -> None:
    subs = _subs(tmp_path, 3)
    small = tmp_path / "small"
    small.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=40k", "tmpfs", str(small)], check=True)
    try:
        proc = subprocess.run([sys.executable, "-m", "grader", "--course", str(course_dir), "grade", "demo",
                               str(subs), "--out", str(small / "out"), "--workers", "1"],
                              capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)},
                              check=False)
        assert proc.returncode != 0
        assert "Traceback" not in proc.stderr
        assert "space" in proc.stderr.lower() or "disk" in proc.stderr.lower(), proc.stderr
        leftovers = [p for p in (small / "out").rglob("*") if p.is_file() and p.name.endswith(".tmp")]
        assert leftovers == []
        for result in (small / "out" / "results").glob("*.json") if (small / "out" / "results").exists() else []:
            assert result.read_text().rstrip().endswith("}")
    finally:
        subprocess.run(["umount", str(small)], check=False)


HANGING_CHECK = '''
def check_add_random(ctx):
    import time
    if ctx.student.call("add", 1, 1) == 2 and ctx.student.get("ANSWER") == 7:
        while True:  # a bug in the instructor's check: never returns, never asks the sandbox
            time.sleep(0.01)
'''


def test_hung_worker_is_replaced_and_the_batch_goes_on(tmp_path: Path) -> None:
    course_dir = build_course(tmp_path / "course")
    (course_dir / "reference_solutions" / "demo" / "hidden_checks.py").write_text(HANGING_CHECK)
    toml = course_dir / "assignments" / "demo" / "assignment.toml"
    # The watchdog waits for the longest a grading can last (two gradings, each up to the submission's
    # wall-clock cap of 5 s x 2), plus its margin.
    toml.write_text(toml.read_text().replace("submission_timeout_s = 120",
                                             "submission_timeout_s = 5\nwall_cap_factor = 2"))
    assignment = Course(course_dir).load("demo")
    make_notebook(["def add(a, b):\n    return a + b", "ANSWER = 7"], tmp_path / "subs" / "hangs.ipynb")
    make_notebook(["def add(a, b):\n    return a + b", "ANSWER = 42"], tmp_path / "subs" / "fine.ipynb")
    batch = BatchGrader(assignment, tmp_path / "out", workers=1, watchdog_margin_s=3)
    started = time.monotonic()
    summary = batch.run(collect_submissions([tmp_path / "subs"]))
    assert time.monotonic() - started < 90
    by_student = {s: (score, status) for s, score, _, status in summary.results}
    assert by_student["fine"] == (4.0, "graded")
    assert by_student["hangs"][1] == "failed"
    from grader.records.gradebook import Gradebook

    with Gradebook(tmp_path / "out" / "gradebook.db") as book:
        assert book.students("demo") == ["fine"]  # the hung one will be graded again on the next run
