"""Tests for grader/records/gradebook.py: idempotent records, history, overrides, export, locking."""

from __future__ import annotations

import csv
import json
import sqlite3
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from grader.core.errors import GradebookError
from grader.core.results import MAX_CELL_RECORDS, MAX_RESULT_BYTES, CellRun, CheckResult, SubmissionResult
from grader.records.gradebook import SCHEMA_VERSION, Gradebook

# Holds a write lock on the gradebook from another process: it says "locked" once
# it has the lock, then keeps it for HOLD seconds, or until stdin is closed.
LOCKER = textwrap.dedent("""
    import sqlite3, sys, time
    path, hold = sys.argv[1], float(sys.argv[2])
    conn = sqlite3.connect(path, isolation_level=None)
    conn.execute("BEGIN EXCLUSIVE")
    print("locked", flush=True)
    if hold < 0:
        sys.stdin.read()
    else:
        time.sleep(hold)
    conn.execute("COMMIT")
    conn.close()
""")


def check(name: str, score: float, max_score: float = 2.0, question: str = "q1") -> CheckResult:
    status = "passed" if score == max_score else "failed"
    return CheckResult(name=name, question=question, score=score, max_score=max_score, status=status,
                       output=f"{name} output", visibility="visible")


def result(student: str = "alice", sha256: str = "aaa", scores: tuple[float, float] = (2.0, 1.0),
           graded_at: str = "2024-03-02T10:00:00+00:00", version: str = "1",
           assignment: str = "hw1") -> SubmissionResult:
    return SubmissionResult(
        assignment=assignment, assignment_version=version, student=student,
        submission_path=f"submissions/{student}.ipynb", sha256=sha256, status="graded",
        tests=[check("q1_value", scores[0]), check("q2_policy", scores[1], question="q2")],
        seeds={"base": 7}, environment={"python": "3.11"}, notes=["on time"], duration_s=1.5,
        graded_at=graded_at,
    )


def failed(student: str, sha256: str, graded_at: str = "2024-03-02T10:00:00+00:00") -> SubmissionResult:
    return SubmissionResult(assignment="hw1", assignment_version="1", student=student,
                            submission_path=f"{student}.txt", sha256=sha256, status="failed",
                            error="not a notebook: rename it to .ipynb", graded_at=graded_at)


@pytest.fixture
def gb(tmp_path: Path) -> Iterator[Gradebook]:
    with Gradebook(tmp_path / "db" / "grades.db") as book:
        yield book


def test_open_creates_folder_schema_and_wal(tmp_path: Path) -> None:
    path = tmp_path / "deep" / "er" / "grades.db"
    with Gradebook(path) as book:
        assert book.schema_version == SCHEMA_VERSION
    conn = sqlite3.connect(path)
    try:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    finally:
        conn.close()
    assert {"meta", "submissions", "check_results", "overrides"} <= tables
    with Gradebook(path) as book:  # reopening is a no-op migration
        assert book.students("hw1") == []


def test_record_round_trips_the_result(gb: Gradebook) -> None:
    res = result()
    sid = gb.record(res, submitted_at="2024-03-01T23:00:00Z")
    assert sid > 0
    stored = gb.result("hw1", "alice")
    assert stored is not None
    assert stored.to_json() == res.to_json()
    (row,) = gb.current("hw1")
    assert (row.id, row.student, row.sha256, row.score, row.max_score) == (sid, "alice", "aaa", 3.0, 4.0)
    assert row.submitted_at == "2024-03-01T23:00:00+00:00"  # normalised to UTC
    assert row.path == "submissions/alice.ipynb" and row.status == "graded" and row.duration_s == 1.5
    assert gb.result("hw1", "bob") is None
    assert gb.result("hw2", "alice") is None


def test_regrading_the_same_file_replaces_it(gb: Gradebook) -> None:
    first = gb.record(result(scores=(0.0, 0.0)), submitted_at="2024-03-01T12:00:00+00:00")
    second = gb.record(result(scores=(2.0, 2.0), graded_at="2024-03-05T10:00:00+00:00"))
    assert first == second
    (row,) = gb.history("hw1", "alice")
    assert row.score == 4.0
    assert row.graded_at == "2024-03-05T10:00:00+00:00"
    assert row.submitted_at == "2024-03-01T12:00:00+00:00"  # None on regrade keeps the known time
    assert gb.effective_scores("hw1")[0]["checks"] == {"q1_value": 2.0, "q2_policy": 2.0}
    conn = sqlite3.connect(gb.path)
    try:
        assert conn.execute("SELECT COUNT(*) FROM check_results").fetchone()[0] == 2
    finally:
        conn.close()


def test_new_file_adds_history_and_latest_submission_counts(gb: Gradebook) -> None:
    gb.record(result(sha256="v1", scores=(2.0, 2.0)), submitted_at="2024-03-01T10:00:00+00:00")
    gb.record(result(sha256="v3", scores=(1.0, 0.0)), submitted_at="2024-03-03T10:00:00+00:00")
    # Graded last but submitted in between: it does not count.
    gb.record(result(sha256="v2", scores=(0.0, 0.0), graded_at="2024-03-09T10:00:00+00:00"),
              submitted_at="2024-03-02T10:00:00+00:00")
    assert [r.sha256 for r in gb.history("hw1", "alice")] == ["v3", "v2", "v1"]
    (current,) = gb.current("hw1")
    assert current.sha256 == "v3" and current.score == 1.0
    stored = gb.result("hw1", "alice")
    assert stored is not None and stored.sha256 == "v3"
    older = gb.result("hw1", "alice", sha256="v1")
    assert older is not None and older.score == 4.0
    assert gb.effective_scores("hw1")[0]["n_attempts"] == 3


def test_unknown_submission_time_falls_back_to_grading_time(gb: Gradebook) -> None:
    gb.record(result(sha256="old"), submitted_at="2024-03-01T10:00:00+00:00")
    gb.record(result(sha256="new", graded_at="2024-03-04T10:00:00+00:00"))
    assert gb.current("hw1")[0].sha256 == "new"
    # Same time stamps: the later grading, then the later row, wins.
    gb.record(result(student="bob", sha256="b1", graded_at="2024-03-04T10:00:00+00:00"))
    gb.record(result(student="bob", sha256="b2", graded_at="2024-03-04T10:00:00+00:00"))
    assert [r.sha256 for r in gb.current("hw1")] == ["new", "b2"]


def test_time_offsets_are_compared_as_times(gb: Gradebook) -> None:
    gb.record(result(sha256="utc"), submitted_at="2024-03-01T12:00:00+00:00")
    # 13:00 in UTC+2 is 11:00 UTC: earlier, although it sorts later as text.
    gb.record(result(sha256="cest"), submitted_at="2024-03-01T13:00:00+02:00")
    assert gb.current("hw1")[0].sha256 == "utc"
    with pytest.raises(GradebookError, match="not an ISO 8601 time"):
        gb.record(result(sha256="bad"), submitted_at="yesterday")


def test_has_result_is_keyed_by_version_and_file(gb: Gradebook) -> None:
    gb.record(result(sha256="aaa", version="1"))
    assert gb.has_result("hw1", "1", "aaa")
    assert gb.has_result("hw1", "1", "aaa", student="alice")
    assert not gb.has_result("hw1", "1", "aaa", student="bob")
    assert not gb.has_result("hw1", "2", "aaa")
    assert not gb.has_result("hw1", "1", "bbb")
    assert not gb.has_result("hw2", "1", "aaa")


def test_students_and_assignments_are_separate(gb: Gradebook) -> None:
    gb.record(result(student="carol"))
    gb.record(result(student="alice"))
    gb.record(result(student="alice", sha256="bbb"))
    gb.record(result(student="zed", assignment="hw2"))
    assert gb.students("hw1") == ["alice", "carol"]
    assert gb.students("hw2") == ["zed"]
    assert [r.student for r in gb.current("hw1")] == ["alice", "carol"]


def test_duplicate_check_names_are_refused(gb: Gradebook) -> None:
    res = result()
    res.tests.append(check("q1_value", 1.0))
    with pytest.raises(GradebookError, match="duplicate checks"):
        gb.record(res)
    assert gb.students("hw1") == []


def test_overrides_apply_and_survive_regrading(gb: Gradebook) -> None:
    gb.record(result(scores=(0.5, 1.0)))
    gb.record(result(student="bob", scores=(2.0, 2.0)))
    gb.add_override("hw1", "alice", "q1_value", 1.5, "partial credit for the derivation", "prof")
    gb.add_override("hw1", "alice", "q1_value", 2.0, "on second thought, full marks", "prof")
    alice, bob = gb.effective_scores("hw1")
    assert alice["score"] == 3.0 and alice["checks"]["q1_value"] == 2.0 and alice["overridden"]
    assert bob["score"] == 4.0 and not bob["overridden"]
    assert alice["max_score"] == 4.0
    assert set(alice) >= {"student", "score", "max_score", "status", "sha256", "submitted_at", "graded_at",
                          "n_attempts", "overridden"}
    gb.record(result(scores=(0.0, 1.0), graded_at="2024-03-07T10:00:00+00:00"))  # regrade, same file
    assert gb.effective_scores("hw1")[0]["score"] == 3.0
    history = gb.overrides("hw1")
    assert [(o.student, o.score, o.author, o.sha256) for o in history] == [("alice", 1.5, "prof", "aaa"),
                                                                          ("alice", 2.0, "prof", "aaa")]
    assert gb.overrides("hw1", "bob") == []
    # The stored result itself is untouched: overrides are applied on top.
    stored = gb.result("hw1", "alice")
    assert stored is not None and stored.tests[0].score == 0.0


@pytest.mark.parametrize(("student", "check_name", "score", "reason", "message"), [
    ("nobody", "q1_value", 1.0, "why", "no graded submission"),
    ("alice", "q9_missing", 1.0, "why", "has no check 'q9_missing'"),
    ("alice", "q1_value", 2.5, "why", r"outside 0\.\.2"),
    ("alice", "q1_value", -0.1, "why", r"outside 0\.\.2"),
    ("alice", "q1_value", float("nan"), "why", "finite"),
    ("alice", "q1_value", 1.0, "  ", "needs a reason"),
])
def test_bad_overrides_are_refused(gb: Gradebook, student: str, check_name: str, score: float, reason: str,
                                   message: str) -> None:
    gb.record(result())
    with pytest.raises(GradebookError, match=message):
        gb.add_override("hw1", student, check_name, score, reason, "prof")
    assert gb.overrides("hw1") == []


def test_failed_submission_scores_zero(gb: Gradebook) -> None:
    gb.record(failed("dave", "ddd"))
    (row,) = gb.effective_scores("hw1")
    assert (row["score"], row["max_score"], row["status"], row["checks"]) == (0.0, 0.0, "failed", {})
    stored = gb.result("hw1", "dave")
    assert stored is not None and stored.error == "not a notebook: rename it to .ipynb"


def test_export_csv(gb: Gradebook, tmp_path: Path) -> None:
    gb.record(result(student="bob", scores=(2.0, 0.5)), submitted_at="2024-03-01T09:30:00+00:00")
    gb.record(result(student="alice", scores=(1.0, 1.0)), late_days=1.5, penalty=0.1)
    gb.record(failed("carol", "ccc"))
    gb.add_override("hw1", "alice", "q2_policy", 2.0, "grader bug", "ta")
    out = tmp_path / "out" / "grades.csv"
    gb.export_csv("hw1", out)
    assert out.read_text(encoding="utf-8") == (
        "student,score,max_score,status,q1_value,q2_policy,submitted_at,sha256\n"
        "alice,3,4,graded,1,2,,aaa\n"
        "bob,2.5,4,graded,2,0.5,2024-03-01T09:30:00+00:00,aaa\n"
        "carol,0,0,failed,,,,ccc\n"
    )
    assert [p.name for p in out.parent.iterdir()] == ["grades.csv"]  # no temporary file left behind
    gb.export_csv("hw1", out, checks=["q2_policy"])
    with out.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["student", "score", "max_score", "status", "q2_policy", "submitted_at", "sha256"]
    assert [r["q2_policy"] for r in rows] == ["2", "0.5", ""]
    late = gb.effective_scores("hw1")[0]
    assert (late["late_days"], late["penalty"]) == (1.5, 0.1)


def test_two_gradebooks_on_one_file_and_threads(tmp_path: Path) -> None:
    path = tmp_path / "grades.db"
    with Gradebook(path) as one, Gradebook(path) as two:
        def write(book: Gradebook, name: str) -> None:
            for i in range(20):
                book.record(result(student=f"{name}{i % 5}", sha256=f"{name}-{i}"))

        threads = [threading.Thread(target=write, args=(book, name))
                   for book, name in ((one, "a"), (two, "b"), (one, "c"))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert len(two.students("hw1")) == 15
        assert sum(len(one.history("hw1", s)) for s in one.students("hw1")) == 60


def _hold_lock(path: Path, hold_s: float) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-c", LOCKER, str(path), str(hold_s)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    if proc.stdout.readline().strip() != "locked":
        proc.kill()
        proc.communicate()
        pytest.fail("the locking process did not get its lock")
    return proc


def test_long_lock_in_another_process_gives_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "grades.db"
    with Gradebook(path) as book:
        book.record(result(student="bob"))
    with _hold_lock(path, -1) as proc:
        try:
            # Opening an existing gradebook and reading need no write lock (WAL).
            with Gradebook(path, timeout_s=0.2, retries=2) as book:
                assert book.students("hw1") == ["bob"]
                start = time.monotonic()
                with pytest.raises(GradebookError) as info:
                    book.record(result())
                assert time.monotonic() - start >= 0.6  # three attempts of 0.2 s each, plus pauses
                assert book.students("hw1") == ["bob"]
        finally:
            proc.communicate("")  # closing stdin releases the lock
    message = str(info.value)
    assert f"the gradebook {path} is locked by another process (another rlgrade run?)" in message
    assert "wait for it to finish or pass --db to use another file" in message
    assert info.value.exit_code == 6
    with Gradebook(path) as book:  # once the lock is gone, writing works again
        book.record(result())
        assert book.students("hw1") == ["alice", "bob"]


def test_short_lock_in_another_process_is_waited_out(tmp_path: Path) -> None:
    path = tmp_path / "grades.db"
    Gradebook(path).close()
    with _hold_lock(path, 0.5) as proc, Gradebook(path, timeout_s=10) as book:
        start = time.monotonic()
        book.record(result())
        assert time.monotonic() - start >= 0.2  # it did wait for the other process
        proc.communicate()
        assert proc.returncode == 0
        assert book.students("hw1") == ["alice"]


def test_locked_writes_are_retried(tmp_path: Path) -> None:
    path = tmp_path / "grades.db"
    Gradebook(path).close()
    # Each attempt waits 0.1 s; the pauses between attempts (0.05, 0.2, 0.8 s) outlast the lock.
    with _hold_lock(path, 0.4) as proc, Gradebook(path, timeout_s=0.1, retries=3) as book:
        book.record(result())
        proc.communicate()
        assert book.students("hw1") == ["alice"]


def test_a_file_that_is_not_a_database(tmp_path: Path) -> None:
    path = tmp_path / "grades.db"
    path.write_text("student,score\nalice,3\n" * 50, encoding="utf-8")
    with pytest.raises(GradebookError, match="is not an SQLite gradebook") as info:
        Gradebook(path)
    assert "pass --db" in str(info.value)
    assert path.read_text(encoding="utf-8").startswith("student,score")  # left as it was


def test_a_folder_is_not_a_gradebook(tmp_path: Path) -> None:
    with pytest.raises(GradebookError, match="is a folder"):
        Gradebook(tmp_path)


def test_a_newer_schema_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "grades.db"
    Gradebook(path).close()
    conn = sqlite3.connect(path)
    with conn:
        conn.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION + 1),))
    conn.close()
    with pytest.raises(GradebookError, match="newer than this rlgrade"):
        Gradebook(path)


def test_a_full_disk_gives_a_clear_error_and_keeps_earlier_results(gb: Gradebook) -> None:
    gb.record(result(student="bob"))
    conn = gb.db.connection()
    assert conn is not None
    # SQLite reports a database that reached max_page_count exactly as a full disk.
    pages = conn.execute("PRAGMA page_count").fetchone()[0]
    conn.execute(f"PRAGMA max_page_count = {pages}")
    big = result()
    big.tests[0].output = "x" * 200_000
    with pytest.raises(GradebookError, match="is full; free some space"):
        gb.record(big)
    assert gb.students("hw1") == ["bob"]


def test_a_closed_gradebook_says_so(tmp_path: Path) -> None:
    book = Gradebook(tmp_path / "grades.db")
    book.close()
    book.close()
    with pytest.raises(GradebookError, match="is closed"):
        book.students("hw1")


def test_check_score_counts_match_effective_scores_with_overrides(gb: Gradebook) -> None:
    gb.record(result("alice", "a1", scores=(2.0, 1.0)), submitted_at="2024-03-01T10:00:00+00:00")
    gb.record(result("alice", "a2", scores=(0.0, 1.0)), submitted_at="2024-03-02T10:00:00+00:00")  # counts
    gb.record(result("bob", "b1", scores=(2.0, 2.0)))
    gb.record(result("carol", "c1", scores=(1.0, 0.0)))
    gb.add_override("hw1", "alice", "q1_value", 2.0, "regrade", "ta")
    gb.add_override("hw1", "carol", "q2_policy", 1.5, "partial", "ta")
    gb.add_override("hw1", "carol", "q2_policy", 2.0, "on second thought", "ta")  # the latest wins
    counts = gb.check_score_counts("hw1")
    assert counts == {"q1_value": {2.0: 2, 1.0: 1}, "q2_policy": {1.0: 1, 2.0: 2}}
    for name, by_score in counts.items():
        scores = [row["checks"][name] for row in gb.effective_scores("hw1")]
        assert by_score == {s: scores.count(s) for s in set(scores)}
    assert [r["student"] for r in gb.effective_scores("hw1", students=["carol", "nobody", "alice"])] == \
        ["alice", "carol"]
    assert gb.effective_scores("hw1", students=[]) == [] and gb.count_students("hw1") == 3


def test_a_result_too_large_to_store_is_stored_cut_with_a_note(gb: Gradebook) -> None:
    res = result()
    res.cells = [CellRun(i, "ok", 0.001) for i in range(100_000)]
    gb.record(res)
    stored = gb.result("hw1", "alice")
    assert stored is not None
    assert len(json.dumps(stored.to_json())) <= MAX_RESULT_BYTES
    assert len(stored.cells) == MAX_CELL_RECORDS and stored.score == res.score
    assert stored.notes[0] == "on time" and stored.notes[-1].startswith("This result was too large to keep whole")
    assert len(res.cells) == 100_000 and res.notes == ["on time"]
