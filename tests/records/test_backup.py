"""``rlgrade backup`` and ``rlgrade restore``: consistent copies of a gradebook in use, and putting one back."""

from __future__ import annotations

import sqlite3
import stat
import threading
import time
from pathlib import Path

import pytest
from conftest import build_course, make_notebook
from test_cli import rlgrade

from grader.core.errors import GradebookError, UsageError
from grader.core.results import CheckResult, SubmissionResult
from grader.records.backup import backup, describe, restore
from grader.records.gradebook import Gradebook


def _small_gradebook(db: Path) -> None:
    with Gradebook(db) as book:
        for student in ("ana", "ben"):
            check = CheckResult("q1", "q1", 1.0, 2.0, "failed", "", "visible")
            book.record(SubmissionResult("hw", "1", student, f"{student}.ipynb", student * 8, "graded", [check]))
        book.add_override("hw", "ana", "q1", 2.0, "regrade request", "ta")


def test_backup_and_restore_from_the_command_line(tmp_path: Path) -> None:
    db = tmp_path / "grades.db"
    _small_gradebook(db)
    code, out, err = rlgrade("backup", str(db), str(tmp_path / "backups") + "/")
    assert code == 0, err
    (copy,) = (tmp_path / "backups").glob("grades-*.db")
    assert stat.S_IMODE(copy.stat().st_mode) == 0o600  # it holds every student's work
    assert "graded submissions 2, overrides 1" in out
    assert not Path(f"{copy}-wal").exists()  # one self-contained file

    with Gradebook(db) as book:  # changes made after the backup ...
        book.add_override("hw", "ben", "q1", 0.0, "copied", "ta")
    code, out, err = rlgrade("restore", str(copy), str(db))
    assert code == 0, err
    assert "kept in" in out
    with Gradebook(db) as book:  # ... are gone; the backup's content is back
        assert [(o.student, o.score) for o in book.overrides("hw")] == [("ana", 2.0)]
        assert [r["score"] for r in book.effective_scores("hw")] == [2.0, 1.0]
    (kept,) = tmp_path.glob("grades.db.before-restore-*.db")
    assert len(describe(kept).counts) and describe(kept).counts["overrides"] == 2


def test_backup_refuses_what_is_not_a_gradebook(tmp_path: Path) -> None:
    (tmp_path / "junk.db").write_bytes(b"not sqlite at all")
    with pytest.raises(GradebookError, match="not an rlgrade gradebook"):
        backup(tmp_path / "junk.db", tmp_path / "copy.db")
    with pytest.raises(UsageError, match="no gradebook at"):
        backup(tmp_path / "missing.db", tmp_path / "copy.db")
    with pytest.raises(UsageError, match="does not exist"):
        _small_gradebook(tmp_path / "g.db")
        backup(tmp_path / "g.db", tmp_path / "nowhere" / "copy.db")
    assert not (tmp_path / "copy.db").exists()


def test_restore_is_refused_while_the_portal_serves(tmp_path: Path) -> None:
    from grader.records.locks import server_lock

    db = tmp_path / "portal.db"
    _small_gradebook(db)
    copy = backup(db, tmp_path / "copy.db").path
    with server_lock(db):
        with pytest.raises(UsageError, match="stop the portal"):
            restore(copy, db)


def test_backup_during_a_rush_then_restore_finds_every_graded_submission_and_override(tmp_path: Path) -> None:
    from portal.conftest import add_people, start_portal
    from portal.httpclient import Browser, submission_id

    from grader.records.portal_store import PortalStore

    course = build_course(tmp_path / "course")  # one small assignment: one sandbox host to warm
    db, files = tmp_path / "portal.db", tmp_path / "files"
    students = [f"s{i}" for i in range(6)]
    tokens = add_people(db, students, ["ta"])
    snapshots: list[tuple[Path, set[int], set[tuple[str, str, float]]]] = []
    uploaded: list[int] = []

    def rush(base: str) -> None:
        for round_ in range(2):
            for i, who in enumerate(students):
                browser = Browser(base)
                browser.sign_in(tokens[who])
                path = tmp_path / f"{who}-{round_}.ipynb"
                make_notebook(["def add(a, b):\n    return a + b", f"ANSWER = {42 if (i + round_) % 2 else 7}"], path)
                uploaded.append(submission_id(browser.upload("/assignments/demo/submit", path.name, path.read_bytes())))

    with start_portal(course, db, files, max_per_hour=None) as portal:
        thread = threading.Thread(target=rush, args=(portal.base,))
        thread.start()
        with Gradebook(db) as book:
            while thread.is_alive() or portal.store.counts()["queued"] + portal.store.counts()["running"]:
                graded = {s.id for s in portal.store.submissions(states=("graded",))}
                for row in book.current("demo"):
                    if not book.overrides("demo", row.student):
                        book.add_override("demo", row.student, "answer", 1.0, "accepted by hand", "ta")
                known = {(o.student, o.check_name, o.score) for o in book.overrides("demo")}
                copy = backup(db, tmp_path / f"backup-{len(snapshots)}.db").path
                snapshots.append((copy, graded, known))
                time.sleep(0.2)
        thread.join()
    assert len(uploaded) == 12
    mid_rush = [snap for snap in snapshots if 0 < len(snap[1]) < len(uploaded)]
    assert mid_rush, "no backup was taken while some uploads were graded and others waiting"

    for copy, graded, known in snapshots:  # each copy holds what was done before it started, consistently
        conn = sqlite3.connect(copy)
        assert conn.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        in_copy = {r[0] for r in conn.execute("SELECT id FROM portal_submissions WHERE state = 'graded'")}
        assert graded <= in_copy
        # A submission marked graded always has its gradebook row (the row is written first).
        orphans = conn.execute("SELECT COUNT(*) FROM portal_submissions p LEFT JOIN submissions s "
                               "ON s.id = p.gradebook_id WHERE p.state = 'graded' AND s.id IS NULL").fetchone()[0]
        assert orphans == 0
        overrides = {tuple(r) for r in conn.execute("SELECT student, check_name, score FROM overrides")}
        assert known <= overrides
        conn.close()

    copy, graded, known = mid_rush[0]
    code, _out, err = rlgrade("restore", str(copy), str(db))
    assert code == 0, err
    with PortalStore(db) as store:
        store.requeue_running(reason="restored")  # as `rlgrade serve` does on start
        held = {s.id: s.state for s in store.submissions()}
    assert graded <= {i for i, state in held.items() if state == "graded"} and set(held) <= set(uploaded)
    with start_portal(course, db, files, max_per_hour=None) as portal:
        deadline = time.monotonic() + 60
        while portal.store.counts()["queued"] + portal.store.counts()["running"]:
            assert time.monotonic() < deadline, "the uploads of the backup were not graded after the restore"
            time.sleep(0.1)
        assert {s.id for s in portal.store.submissions(states=("graded",))} == set(held)
    with PortalStore(db) as store, Gradebook(db) as book:
        assert known <= {(o.student, o.check_name, o.score) for o in book.overrides("demo")}
        assert {r.student for r in book.current("demo")} == {s.student for s in store.submissions()}
