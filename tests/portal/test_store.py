"""The portal's tables: the queue's claims, the rate limit, tokens, and the gradebook left untouched."""

from __future__ import annotations

import datetime as dt
import sqlite3
import threading
from pathlib import Path

import pytest

from grader.records.gradebook import Gradebook
from grader.records.portal_store import PortalStore, RateLimited, hash_token


class Clock:
    def __init__(self) -> None:
        self.now = dt.datetime(2025, 3, 1, 12, 0, tzinfo=dt.UTC)

    def __call__(self) -> dt.datetime:
        return self.now


@pytest.fixture
def store(tmp_path: Path) -> PortalStore:
    s = PortalStore(tmp_path / "portal.db")
    for sid in ("ana", "ben"):
        s.add_user(sid, sid.title(), "", "student")
    yield s
    s.close()


def test_portal_tables_leave_the_gradebook_alone(tmp_path: Path) -> None:
    db = tmp_path / "grades.db"
    Gradebook(db).close()
    with sqlite3.connect(db) as conn:
        before = conn.execute("SELECT name, sql FROM sqlite_master ORDER BY name").fetchall()
        meta = conn.execute("SELECT * FROM meta").fetchall()
    PortalStore(db).close()
    PortalStore(db).close()  # idempotent
    with sqlite3.connect(db) as conn:
        after = conn.execute("SELECT name, sql FROM sqlite_master ORDER BY name").fetchall()
        assert conn.execute("SELECT * FROM meta").fetchall() == meta
    added = sorted(set(after) - set(before))
    assert set(before) <= set(after)
    assert added and all(name.startswith(("portal_", "sqlite_autoindex_portal_")) for name, _ in added)
    with Gradebook(db) as book:  # still a gradebook of the current schema
        assert book.students("a1") == []


def test_each_queued_submission_is_claimed_by_exactly_one_worker(tmp_path: Path) -> None:
    db = tmp_path / "portal.db"
    with PortalStore(db) as setup:
        setup.add_user("ana", "Ana", "", "student")
        ids = {setup.enqueue("hw", "ana", f"{i}.ipynb", b"{}", max_per_hour=None) for i in range(40)}
    claimed: list[int] = []
    lock = threading.Lock()

    def worker(name: str) -> None:
        with PortalStore(db) as mine:  # each worker its own connection, as in separate processes
            while (job := mine.claim(name)) is not None:
                with lock:
                    claimed.append(job.submission.id)
                assert mine.finish(job.submission.id, name, state="graded", score=1.0)

    threads = [threading.Thread(target=worker, args=(f"w{i}",)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert sorted(claimed) == sorted(ids)
    with PortalStore(db) as check:
        assert [len(check.gradings(i)) for i in sorted(ids)] == [1] * len(ids)


def test_only_the_claim_holder_finishes_and_requeue_counts_attempts(store: PortalStore) -> None:
    sid = store.enqueue("hw", "ana", "a.ipynb", b"{}", max_per_hour=None)
    job = store.claim("w1")
    assert job is not None and job.data == b"{}" and job.submission.attempts == 1
    assert store.claim("w2") is None
    assert store.requeue_running("w1") == (1, 0)  # w1 died: back in the queue
    assert store.claim("w2").submission.id == sid
    assert not store.finish(sid, "w1", state="graded")  # the old worker's late answer is dropped
    assert store.finish(sid, "w2", state="graded", score=2.0)
    assert store.submission(sid).state == "graded" and store.gradings(sid)[0][1] == "w2"
    # A notebook that kills its worker every time ends up failed, not in the queue for ever.
    other = store.enqueue("hw", "ben", "b.ipynb", b"{}", max_per_hour=None)
    for attempt in range(1, 4):
        assert store.claim(f"x{attempt}").submission.id == other
        requeued, failed = store.requeue_running(f"x{attempt}", max_attempts=3)
        assert (requeued, failed) == ((1, 0) if attempt < 3 else (0, 1))
    assert store.submission(other).state == "failed" and "3 attempts" in store.submission(other).internal_error
    # A server stopped on purpose does not count the try.
    third = store.enqueue("hw", "ben", "c.ipynb", b"{}", max_per_hour=None)
    store.claim("y")
    store.requeue_running("y", count_attempt=False)
    assert store.submission(third).attempts == 0 and store.submission(third).state == "queued"


def test_regrade_requeues_only_finished_submissions(store: PortalStore) -> None:
    sid = store.enqueue("hw", "ana", "a.ipynb", b"{}", max_per_hour=None)
    assert not store.regrade(sid, "tara")  # still queued
    store.claim("w")
    store.finish(sid, "w", state="graded", score=1.0)
    assert store.regrade(sid, "tara")
    sub = store.submission(sid)
    assert sub.state == "queued" and sub.requested_by == "tara" and sub.attempts == 0


def test_rate_limit_is_a_sliding_hour(tmp_path: Path) -> None:
    clock = Clock()
    with PortalStore(tmp_path / "portal.db", clock=clock) as store:
        store.add_user("ana", "Ana", "", "student")
        assert store.uploads_left("ana", 2) == (2, None)
        store.enqueue("hw", "ana", "1.ipynb", b"{}", max_per_hour=2)
        clock.now += dt.timedelta(minutes=20)
        store.enqueue("hw", "ana", "2.ipynb", b"{}", max_per_hour=2)
        left, freed = store.uploads_left("ana", 2)
        assert left == 0 and freed == dt.datetime(2025, 3, 1, 13, 0, tzinfo=dt.UTC)
        with pytest.raises(RateLimited) as refused:
            store.enqueue("hw", "ana", "3.ipynb", b"{}", max_per_hour=2)
        assert refused.value.next_allowed == dt.datetime(2025, 3, 1, 13, 0, tzinfo=dt.UTC)
        assert "13:00 UTC" in refused.value.message
        clock.now = dt.datetime(2025, 3, 1, 13, 0, 1, tzinfo=dt.UTC)
        store.enqueue("hw", "ana", "3.ipynb", b"{}", max_per_hour=2)  # the first one left the window
        assert store.uploads_left("ana", None) == (None, None)


def test_tokens_hashed_and_reset_ends_sessions(store: PortalStore) -> None:
    token = store.add_user("tara", "Tara", "t@example.edu", "staff")
    user = store.user_by_token(token)
    assert user is not None and user.is_staff and user.session_epoch == 0
    with sqlite3.connect(store.path) as conn:
        assert conn.execute("SELECT token_hash FROM portal_users WHERE id = 'tara'").fetchone()[0] == hash_token(token)
    new = store.reset_token("tara")
    assert store.user_by_token(token) is None
    assert store.user_by_token(new).session_epoch == 1
    assert store.user_by_token("") is None and store.user_by_token("x" * 10_000) is None
    with pytest.raises(Exception, match="already someone"):
        store.add_user("tara", "Tara", "", "staff")


def test_secret_key_is_kept(tmp_path: Path) -> None:
    db = tmp_path / "portal.db"
    with PortalStore(db) as a:
        first = a.secret_key()
    with PortalStore(db) as b:
        assert b.secret_key() == first and len(first) == 64


def test_release_and_counts(store: PortalStore) -> None:
    assert store.released("hw") is None
    store.release("hw", "tara")
    store.release("hw", "tom")  # releasing twice keeps the first release
    assert store.released("hw").released_by == "tara"
    store.unrelease("hw")
    assert store.released("hw") is None
    store.enqueue("hw", "ana", "a.ipynb", b"{}", max_per_hour=None)
    assert store.counts() == {"queued": 1, "running": 0, "graded": 0, "failed": 0}
