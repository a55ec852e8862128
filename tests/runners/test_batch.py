"""Batches: collect submissions, grade them in worker processes, write every output, resume."""

from __future__ import annotations

import csv
import json
import sqlite3
import sys
import threading
from pathlib import Path
from typing import Any

import pytest
from conftest import build_course, make_notebook

from grader.core.errors import UsageError
from grader.course.config import Assignment, Course
from grader.intake.submissions import Submission, collect_submissions
from grader.records.gradebook import Gradebook
from grader.runners.batch import BatchGrader, BatchSummary

RIGHT_ADD = "def add(a, b):\n    return a + b"
EXPECTED = {"alice": (4.0, "graded"), "bob": (0.0, "graded"), "carol": (3.0, "graded"), "dave": (0.0, "failed")}


def make_submissions(folder: Path, assignment: Assignment) -> Path:
    """alice: the solution; bob: the blank template; carol: half right; dave: not a notebook."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "alice.ipynb").write_bytes(assignment.solution_notebook.read_bytes())
    (folder / "bob.ipynb").write_bytes(assignment.template_notebook.read_bytes())
    make_notebook([RIGHT_ADD, "ANSWER = 41"], folder / "carol.ipynb")
    (folder / "dave.ipynb").write_bytes(b"\x00 not a notebook")
    return folder


def rows(db: Path) -> list[tuple[str, str, float]]:
    with sqlite3.connect(db) as conn:
        return sorted(conn.execute("SELECT student, sha256, score FROM submissions").fetchall())


def scores(summary: BatchSummary) -> dict[str, tuple[float, str]]:
    return {student: (score, status) for student, score, _max, status in summary.results}


@pytest.fixture(scope="module")
def assignment(tmp_path_factory: pytest.TempPathFactory) -> Assignment:
    return Course(build_course(tmp_path_factory.mktemp("batch") / "course")).load("demo")


@pytest.fixture(scope="module")
def subs(tmp_path_factory: pytest.TempPathFactory, assignment: Assignment) -> Path:
    return make_submissions(tmp_path_factory.mktemp("subs") / "submissions", assignment)


@pytest.fixture(scope="module")
def first_run(tmp_path_factory: pytest.TempPathFactory, assignment: Assignment, subs: Path
              ) -> tuple[Path, BatchSummary, list[tuple[str, str]]]:
    out = tmp_path_factory.mktemp("out")
    events: list[tuple[str, str]] = []
    summary = BatchGrader(assignment, out, workers=1).run(
        collect_submissions([subs]), on_event=lambda kind, sub, result: events.append((kind, sub.student)))
    return out, summary, events


# --------------------------------------------------------------------- collecting


def test_collect_expands_folders_and_skips_checkpoints(tmp_path: Path) -> None:
    make_notebook(["x = 1"], tmp_path / "a" / "ana.ipynb")
    make_notebook(["x = 1"], tmp_path / "b" / "ana.ipynb")
    make_notebook(["x = 1"], tmp_path / "a" / ".ipynb_checkpoints" / "ana-checkpoint.ipynb")
    (tmp_path / "a" / "notes.txt").write_text("not a notebook")
    subs = collect_submissions([tmp_path])
    assert [(s.path.relative_to(tmp_path).as_posix(), s.student) for s in subs] == [
        ("a/ana.ipynb", "ana"), ("b/ana.ipynb", "ana-2")]
    assert all(len(s.sha256) == 64 for s in subs)


def test_collect_files_and_a_student_id(tmp_path: Path) -> None:
    path = tmp_path / "hw1 final.ipynb"
    make_notebook(["x = 1"], path)
    assert [s.student for s in collect_submissions([path])] == ["hw1_final"]
    assert [s.student for s in collect_submissions([path], student="Émile Zoé")] == ["Emile_Zoe"]


@pytest.mark.parametrize("case", ["missing", "empty folder", "student for many"])
def test_collect_refuses(tmp_path: Path, case: str) -> None:
    if case == "missing":
        paths, student, words = [tmp_path / "nope"], None, "no such file or folder"
    elif case == "empty folder":
        (tmp_path / "empty").mkdir()
        paths, student, words = [tmp_path / "empty"], None, "no notebooks to grade"
    else:
        make_notebook(["x = 1"], tmp_path / "a.ipynb")
        make_notebook(["x = 1"], tmp_path / "b.ipynb")
        paths, student, words = [tmp_path], "ana", "--student applies to a single notebook"
    with pytest.raises(UsageError, match=words) as info:
        collect_submissions(paths, student)
    assert info.value.exit_code == 2


# --------------------------------------------------------------------- one batch

@pytest.mark.slow

def test_batch_scores_and_counts(first_run: tuple[Path, BatchSummary, list]) -> None:
    _, summary, events = first_run
    assert scores(summary) == EXPECTED
    assert (summary.graded, summary.failed, summary.errored, summary.skipped) == (3, 1, 0, 0)
    assert sorted(s for k, s in events if k == "done") == sorted(EXPECTED)
    assert sorted(s for k, s in events if k == "start") == sorted(EXPECTED)
    assert summary.wall_s > 0

@pytest.mark.slow

def test_batch_writes_results_feedback_csv_and_gradebook(first_run: tuple[Path, BatchSummary, list]) -> None:
    out, _, _ = first_run
    for student, (score, status) in EXPECTED.items():
        data = json.loads((out / "results" / f"{student}.json").read_text())
        assert (data["student"], data["score"], data["max_score"], data["status"]) == (student, score, 4.0, status)
        page = (out / "feedback" / f"{student}.html").read_text()
        assert student in page and "<html" in page.lower()
    with (out / "grades.csv").open() as f:
        table = list(csv.DictReader(f))
    assert list(table[0])[:7] == ["student", "score", "max_score", "status", "add_small", "add_random", "answer"]
    assert {r["student"]: (float(r["score"]), r["status"]) for r in table} == EXPECTED
    carol = next(r for r in table if r["student"] == "carol")
    assert (carol["add_small"], carol["add_random"], carol["answer"]) == ("1", "2", "0")
    with Gradebook(out / "gradebook.db") as book:
        assert book.students("demo") == sorted(EXPECTED)
        assert book.result("demo", "carol").score == 3.0

@pytest.mark.slow

def test_a_second_run_resumes(first_run: tuple[Path, BatchSummary, list], assignment: Assignment,
                              subs: Path) -> None:
    out, _, _ = first_run
    before = rows(out / "gradebook.db")
    stamp = (out / "results" / "alice.json").stat().st_mtime_ns
    events: list[str] = []
    summary = BatchGrader(assignment, out, workers=1).run(collect_submissions([subs]),
                                                          on_event=lambda kind, sub, result: events.append(kind))
    assert summary.skipped == 4 and summary.results == []
    assert events == ["skip"] * 4
    assert rows(out / "gradebook.db") == before
    assert (out / "results" / "alice.json").stat().st_mtime_ns == stamp
    assert (out / "grades.csv").is_file()

@pytest.mark.slow

def test_no_resume_regrades_without_duplicating_rows(tmp_path: Path, assignment: Assignment, subs: Path) -> None:
    out = tmp_path / "out"
    BatchGrader(assignment, out, workers=1).run(collect_submissions([subs / "alice.ipynb", subs / "carol.ipynb"]))
    before = rows(out / "gradebook.db")
    with Gradebook(out / "gradebook.db") as book:
        graded_at = book.result("demo", "alice").graded_at
    summary = BatchGrader(assignment, out, workers=1, resume=False).run(
        collect_submissions([subs / "alice.ipynb", subs / "carol.ipynb"]))
    assert summary.skipped == 0 and sorted(s for s, *_ in summary.results) == ["alice", "carol"]
    assert rows(out / "gradebook.db") == before  # same rows, replaced in place
    with Gradebook(out / "gradebook.db") as book:
        assert book.result("demo", "alice").graded_at >= graded_at
        assert [len(book.history("demo", s)) for s in ("alice", "carol")] == [1, 1]

@pytest.mark.slow

def test_a_changed_file_is_graded_again(tmp_path: Path, assignment: Assignment) -> None:
    folder = tmp_path / "subs"
    make_notebook([RIGHT_ADD, "ANSWER = 41"], folder / "erin.ipynb")
    out = tmp_path / "out"
    BatchGrader(assignment, out, workers=1).run(collect_submissions([folder]))
    make_notebook([RIGHT_ADD, "ANSWER = 42"], folder / "erin.ipynb")
    summary = BatchGrader(assignment, out, workers=1).run(collect_submissions([folder]))
    assert summary.skipped == 0 and scores(summary) == {"erin": (4.0, "graded")}
    with Gradebook(out / "gradebook.db") as book:
        assert [r.score for r in book.history("demo", "erin")] == [4.0, 3.0]
    assert json.loads((out / "results" / "erin.json").read_text())["score"] == 4.0

@pytest.mark.slow

def test_two_workers_give_the_same_scores_as_one(tmp_path: Path, assignment: Assignment, subs: Path,
                                                 first_run: tuple[Path, BatchSummary, list]) -> None:
    _, one, _ = first_run
    two = BatchGrader(assignment, tmp_path / "out", workers=2).run(collect_submissions([subs]))
    assert scores(two) == scores(one) == EXPECTED
    for student in EXPECTED:
        a = json.loads((first_run[0] / "results" / f"{student}.json").read_text())
        b = json.loads((tmp_path / "out" / "results" / f"{student}.json").read_text())
        assert [(t["name"], t["score"], t["status"], t["output"]) for t in a["tests"]] == \
               [(t["name"], t["score"], t["status"], t["output"]) for t in b["tests"]]
        assert a["seeds"] == b["seeds"]

@pytest.mark.slow

def test_a_check_with_a_bug_does_not_stop_the_batch(tmp_path: Path, subs: Path) -> None:
    root = build_course(tmp_path / "course")
    (root / "assignments" / "demo" / "checks.py").write_text(
        "def check_add_small(ctx):\n    raise KeyError('oops')\n\n"
        "def check_answer(ctx):\n    ctx.expect_equal(ctx.student.get('ANSWER'), 42, what='ANSWER')\n")
    assignment = Course(root).load("demo")
    summary = BatchGrader(assignment, tmp_path / "out", workers=1).run(
        collect_submissions([subs / "alice.ipynb", subs / "carol.ipynb"]))
    assert scores(summary) == {"alice": (3.0, "graded"), "carol": (2.0, "graded")}
    assert summary.errored == 2
    data = json.loads((tmp_path / "out" / "results" / "alice.json").read_text())
    add_small = data["tests"][0]
    assert add_small["status"] == "error" and "KeyError" in add_small["internal_error"]

@pytest.mark.slow

def test_submission_ids_are_file_names(tmp_path: Path, assignment: Assignment) -> None:
    make_notebook([RIGHT_ADD, "ANSWER = 42"], tmp_path / "subs" / "Zoé Müller.ipynb")
    sub = collect_submissions([tmp_path / "subs"])[0]
    assert isinstance(sub, Submission) and sub.student == "Zoe_Muller"
    BatchGrader(assignment, tmp_path / "out", workers=1).run([sub])
    assert (tmp_path / "out" / "results" / "Zoe_Muller.json").is_file()
    assert (tmp_path / "out" / "feedback" / "Zoe_Muller.html").is_file()


def test_submit_zips_are_graded_as_their_students_with_the_intakes_notes(tmp_path: Path,
                                                                          assignment: Assignment) -> None:
    """A TA's folder of `rlgrade submit` zips: ids from the manifests; a damaged zip is that student's result."""
    from conftest import make_zip, submit_zip

    from grader.intake.downloads import collect

    uploads = tmp_path / "uploads"
    uploads.mkdir()
    right = f"{RIGHT_ADD}\nANSWER = 42"
    submit_zip(uploads / "demo-student42-submission.zip", "student42", right, notebook="demo.ipynb")
    broken = submit_zip(uploads / "demo-eve-submission.zip", "eve", right, notebook="demo.ipynb")
    make_zip(broken, {"demo.ipynb": b"{}", "manifest.json": __import__("zipfile").ZipFile(
        uploads / "demo-student42-submission.zip").read("manifest.json")})
    out = tmp_path / "graded"
    subs = collect([uploads], out / "intake", notebook_name="demo.ipynb")
    summary = BatchGrader(assignment, out, workers=1).run(subs)
    assert scores(summary) == {"student42": (4.0, "graded"), "demo-eve": (0.0, "failed")}
    eve = json.loads((out / "results" / "demo-eve.json").read_text())
    assert any("does not match its manifest" in note for note in eve["notes"])


# --------------------------------------------------------------------- worker pool

def test_batch_workers_are_forked_from_the_batch_before_it_starts_a_thread(
        tmp_path: Path, assignment: Assignment, subs: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The pool starts before the batch's own thread (output imports), so on Linux its workers are forked."""
    import grader.runners.pool

    if threading.active_count() > 1:
        pytest.skip(f"another test left {threading.active_count() - 1} thread(s) running in this process")
    methods: list[str] = []
    real = grader.runners.pool.start_method

    def recording() -> str:
        methods.append(real())
        return methods[-1]

    monkeypatch.setattr(grader.runners.pool, "start_method", recording)
    summary = BatchGrader(assignment, tmp_path / "out", workers=2).run(collect_submissions([subs]))
    assert scores(summary) == EXPECTED
    # Asked once by the batch (to start the sandbox probe early when it will fork), then once per worker.
    assert methods == ["fork" if sys.platform == "linux" else "spawn"] * 3


def test_workers_are_spawned_beside_another_thread() -> None:
    from grader.runners.pool import start_method

    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        assert start_method() == "spawn"
    finally:
        stop.set()
        other.join()


def test_spawned_workers_grade_as_forked_ones(tmp_path: Path, assignment: Assignment, subs: Path,
                                              first_run: tuple[Path, BatchSummary, list],
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import grader.runners.pool

    monkeypatch.setattr(grader.runners.pool, "start_method", lambda: "spawn")
    spawned = BatchGrader(assignment, tmp_path / "out", workers=2).run(collect_submissions([subs]))
    assert scores(spawned) == scores(first_run[1]) == EXPECTED
    for student in EXPECTED:
        a = json.loads((first_run[0] / "results" / f"{student}.json").read_text())
        b = json.loads((tmp_path / "out" / "results" / f"{student}.json").read_text())
        assert [(t["name"], t["score"], t["output"]) for t in a["tests"]] == \
               [(t["name"], t["score"], t["output"]) for t in b["tests"]]
        assert a["seeds"] == b["seeds"]


def test_the_next_submission_goes_out_before_a_result_is_handed_over(assignment: Assignment, subs: Path) -> None:
    """While the batch stores one result (feedback page, gradebook), the worker already grades the next."""
    from grader.runners.pool import WorkerPool

    files = sorted(subs.glob("*.ipynb"))[:3]
    pool = WorkerPool(assignment, 1, forbidden=(subs.resolve(),), require_isolation=True)
    busy = [pool.busy for _key, _result in pool.run([(i, str(f), f.stem, "") for i, f in enumerate(files)])]
    assert busy == [1, 1, 0]


def test_batches_of_two_assignments_share_one_pool_and_grade_as_alone(
        tmp_path: Path, assignment: Assignment, subs: Path, first_run: tuple[Path, BatchSummary, list],
        monkeypatch: pytest.MonkeyPatch) -> None:
    import grader.runners.pool
    from grader.runners.batch import grade_batches

    pools: list[int] = []
    real_init = grader.runners.pool.WorkerPool.__init__

    def counting_init(pool: grader.runners.pool.WorkerPool, *args: Any, **kwargs: Any) -> None:
        real_init(pool, *args, **kwargs)
        pools.append(len(pool.parts))

    monkeypatch.setattr(grader.runners.pool.WorkerPool, "__init__", counting_init)
    other = Course(build_course(tmp_path / "course2")).load("demo")
    events: list[tuple[str, str]] = []
    one, two = grade_batches(
        [(BatchGrader(assignment, tmp_path / "one", workers=2), collect_submissions([subs])),
         (BatchGrader(other, tmp_path / "two", workers=2), collect_submissions([subs]))],
        on_event=lambda kind, sub, result: events.append((kind, sub.student)))
    assert pools == [2]  # one pool, over both assignments
    assert scores(one) == scores(two) == EXPECTED
    assert sorted(events) == sorted([("start", s) for s in EXPECTED] * 2 + [("done", s) for s in EXPECTED] * 2)
    for out in (tmp_path / "one", tmp_path / "two"):
        assert (out / "grades.csv").is_file() and (out / "report.html").is_file()
        for student in EXPECTED:
            a = json.loads((first_run[0] / "results" / f"{student}.json").read_text())
            b = json.loads((out / "results" / f"{student}.json").read_text())
            assert [(t["name"], t["score"], t["output"]) for t in a["tests"]] == \
                   [(t["name"], t["score"], t["output"]) for t in b["tests"]]
            assert a["seeds"] == b["seeds"]
    # Each batch resumes on its own: a second run grades nothing.
    again = grade_batches([(BatchGrader(assignment, tmp_path / "one", workers=2), collect_submissions([subs])),
                           (BatchGrader(other, tmp_path / "two", workers=2), collect_submissions([subs]))])
    assert [(s.skipped, s.results) for s in again] == [(4, []), (4, [])] and pools == [2]


def test_the_live_progress_bar_starts_its_thread_only_once_grading_starts() -> None:
    """Its refresh thread must not exist when the batch forks its workers (after the skips, before 'start')."""
    import io

    from grader.runners.progress import Progress

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    sub = Submission(Path("alice.ipynb"), "alice")
    before = threading.active_count()
    screen = Terminal()
    with Progress(2, label="demo", stream=screen) as progress:
        progress.event("skip", sub, None)
        assert threading.active_count() == before
        progress.event("start", sub, None)
        assert threading.active_count() == before + 1
    assert "1 skipped" in screen.getvalue()
