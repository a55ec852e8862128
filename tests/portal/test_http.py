"""The portal through a real server on loopback: sign-in, upload, queue, grading, feedback, and refusals."""

from __future__ import annotations

import re
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import make_notebook

from portal.conftest import A1_FULL_MARKS, RunningPortal, add_people, signed_in, start_portal
from portal.httpclient import Browser, submission_id

STUDENTS = ["alice", "bob", "carol", "dave", "erin", "rita"]
MAX_PER_HOUR = 3
MAX_UPLOAD_MB = 1.0


@pytest.fixture(scope="module")
def portal(portal_course: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningPortal]:
    tmp = tmp_path_factory.mktemp("portal-http")
    db = tmp / "portal.db"
    tokens = add_people(db, STUDENTS, ["tara"])
    with start_portal(portal_course, db, tmp / "files", max_per_hour=MAX_PER_HOUR,
                      max_upload_mb=MAX_UPLOAD_MB) as running:
        running.tokens = tokens
        yield running


def demo_notebook(tmp_path: Path, answer: int = 42, name: str = "demo.ipynb") -> bytes:
    path = tmp_path / name
    make_notebook(["def add(a, b):\n    return a + b", f"ANSWER = {answer}"], path)
    return path.read_bytes()


# --------------------------------------------------------------------- sign-in and sessions


def test_sign_in_sets_a_safe_cookie_and_a_bad_token_is_refused(portal: RunningPortal) -> None:
    browser = Browser(portal.base)
    assert browser.get("/").status == 302  # not signed in: to the sign-in page
    assert browser.get("/").location.endswith("/signin")
    refused = browser.post("/signin", {"token": "not-a-token"})
    assert refused.status == 403 and "not valid" in refused.text
    reply = browser.sign_in(portal.tokens["alice"])
    assert reply.location.endswith("/")
    cookie = browser.set_cookie_headers[-1]
    assert "HttpOnly" in cookie and "SameSite=Lax" in cookie
    assert "Secure" not in cookie  # plain http on loopback; behind an https proxy it is set
    home = browser.get("/")
    assert home.status == 200 and "Assignment 1" in home.text and "Alice" in home.text
    assert "script-src 'self'" in home.headers["content-security-policy"]
    assert home.headers["x-frame-options"] == "DENY"
    assert home.headers["cache-control"] == "no-store"
    # Signing out ends the session.
    browser.post("/signout", {}, csrf_from="/")
    assert browser.get("/").status == 302


def test_a_new_token_ends_the_old_sessions(portal: RunningPortal) -> None:
    from grader.records.portal_store import PortalStore

    browser = signed_in(portal, "erin")
    assert browser.get("/").status == 200
    with PortalStore(portal.db) as store:
        portal.tokens["erin"] = store.reset_token("erin")
    assert browser.get("/").status == 302
    assert signed_in(portal, "erin").get("/").status == 200


def test_tokens_are_stored_hashed(portal: RunningPortal) -> None:
    with sqlite3.connect(portal.db) as conn:
        stored = [r[0] for r in conn.execute("SELECT token_hash FROM portal_users")]
    assert all(re.fullmatch(r"[0-9a-f]{64}", h) for h in stored)
    assert not set(portal.tokens.values()) & set(stored)


# --------------------------------------------------------------------- upload, queue, grading, feedback


def test_upload_is_graded_and_public_feedback_shown(portal: RunningPortal, capsys: pytest.CaptureFixture[str]
                                                    ) -> None:
    browser = signed_in(portal, "alice")
    data = A1_FULL_MARKS.read_bytes()
    started = time.monotonic()
    sid = submission_id(browser.upload("/assignments/a1_math/submit", "a1_math.ipynb", data))
    status = browser.wait_done(sid)
    page = browser.get(f"/submissions/{sid}")
    elapsed = time.monotonic() - started
    assert status["state"] == "graded"
    assert page.status == 200
    # Public checks in full; nothing of the hidden ones (names, scores, seeds) before the release.
    assert "q1_value_is_number" in page.text and "q6_simple" in page.text
    assert "q1_value_correct" not in page.text and "q4_maze" not in page.text
    assert "Score: 30 / 30" in page.text and "4 more points from written answers" in page.text
    assert "release the grades" in page.text
    assert page.headers["content-security-policy"].startswith("default-src 'none'")
    # The gradebook holds the full result, hidden checks included, with the server's submission time.
    with sqlite3.connect(portal.db) as conn:
        score, submitted_at = conn.execute(
            "SELECT score, submitted_at FROM submissions WHERE student = 'alice' AND assignment = 'a1_math'"
        ).fetchone()
        uploaded = conn.execute("SELECT submitted_at FROM portal_submissions WHERE id = ?", (sid,)).fetchone()[0]
    assert score == 96.0  # the written answer 4b (4 points) waits for a TA
    assert submitted_at[:19] == uploaded[:19]
    # The history lists the attempt, with the public score only.
    history = browser.get("/assignments/a1_math").text
    assert f">{sid}<" in history and "30 / 30" in history and "96 / 100" not in history
    # The uploaded file can be downloaded back, unchanged.
    assert browser.get(f"/submissions/{sid}/notebook").body == data
    with capsys.disabled():
        print(f"\n[portal] a1_math upload -> visible public feedback over HTTP: {elapsed:.2f} s")


def test_each_student_downloads_their_own_notebook(portal: RunningPortal) -> None:
    import json

    from grader.course.config import Course
    from grader.course.parameters import ParameterSource

    a1 = Course(portal.course).load("a1_math")
    page = signed_in(portal, "alice").get("/assignments/a1_math").text
    assert 'href="/assignments/a1_math/notebook"' in page and "The numbers in this notebook are your own" in page
    for student in ("alice", "bob"):
        reply = signed_in(portal, student).get("/assignments/a1_math/notebook")
        assert reply.status == 200
        assert reply.headers["content-disposition"] == f'attachment; filename="a1_math_{student}.ipynb"'
        meta = json.loads(reply.body)["metadata"]["rlgrade"]
        assert meta["student"] == student and meta["parameters"] == ParameterSource(a1).draw(student).as_dict()
    staff = signed_in(portal, "tara").get("/assignments/a1_math/notebook")
    assert staff.status == 200 and staff.body == a1.template_notebook.read_bytes()
    assert signed_in(portal, "alice").get("/assignments/nope/notebook").status == 404
    assert Browser(portal.base).get("/assignments/a1_math/notebook").status == 302  # signed out: sign in first


def test_status_moves_from_queued_to_graded(portal: RunningPortal, tmp_path: Path) -> None:
    browser = signed_in(portal, "carol")
    sid = submission_id(browser.upload("/assignments/demo/submit", "demo.ipynb", demo_notebook(tmp_path)))
    page = browser.get(f"/submissions/{sid}")
    if "Graded" not in page.text:  # still waiting or running: the page polls the JSON endpoint
        assert "data-status-url" in page.text
        seen = browser.get(f"/submissions/{sid}/status.json").json()["state"]
        assert seen in ("queued", "running", "graded")
    assert browser.wait_done(sid)["state"] == "graded"


def test_late_policy_uses_server_time_and_release_shows_hidden_checks(portal: RunningPortal, tmp_path: Path) -> None:
    """``demo`` was due 2 days 1 hour ago with 10% off per started day: 3 days, 30% of 4 points."""
    student = signed_in(portal, "dave")
    sid = submission_id(student.upload("/assignments/demo/submit", "demo.ipynb", demo_notebook(tmp_path)))
    student.wait_done(sid)
    before = student.get(f"/submissions/{sid}")
    assert "add_small" in before.text and "add_random" not in before.text
    assert "late" in before.text  # the late note
    with sqlite3.connect(portal.db) as conn:
        late_days, penalty = conn.execute(
            "SELECT late_days, penalty FROM submissions WHERE student = 'dave' AND assignment = 'demo'").fetchone()
    assert 2.0 < late_days < 2.1 and penalty == pytest.approx(1.2)

    staff = signed_in(portal, "tara")
    assert staff.post("/staff/assignments/demo/release", {}, csrf_from="/staff/assignments/demo").status == 303
    try:
        after = student.get(f"/submissions/{sid}")
        assert "add_random" in after.text and "Score: 4 / 4" in after.text
        page = student.get("/assignments/demo").text
        assert "2.8 / 4" in page  # 4 points minus the 30% late penalty
    finally:
        staff.post("/staff/assignments/demo/unrelease", {}, csrf_from="/staff/assignments/demo")
    assert "add_random" not in student.get(f"/submissions/{sid}").text


# --------------------------------------------------------------------- who may see what


def test_a_student_cannot_see_another_students_submission(portal: RunningPortal, tmp_path: Path) -> None:
    alice = signed_in(portal, "alice")
    sid = submission_id(alice.upload("/assignments/demo/submit", "mine.ipynb", demo_notebook(tmp_path, 41)))
    alice.wait_done(sid)
    bob = signed_in(portal, "bob")
    missing = bob.get("/submissions/999999")
    assert missing.status == 404
    for path in (f"/submissions/{sid}", f"/submissions/{sid}/status.json", f"/submissions/{sid}/notebook"):
        reply = bob.get(path)
        assert reply.status == 404, path
        assert "mine.ipynb" not in reply.text and "alice" not in reply.text.lower()
    # Guessing every id nearby answers exactly like an id that does not exist.
    for guess in range(1, sid + 3):
        reply = bob.get(f"/submissions/{guess}")
        assert reply.status == 404 and reply.body == missing.body
    # Nor do bob's own pages mention alice's attempts.
    assert "mine.ipynb" not in bob.get("/assignments/demo").text
    assert "mine.ipynb" not in bob.get("/").text


def test_a_student_cannot_reach_staff_pages(portal: RunningPortal) -> None:
    bob = signed_in(portal, "bob")
    for path in ("/staff/", "/staff/queue", "/staff/queue.json", "/staff/assignments/a1_math",
                 "/staff/assignments/a1_math/grades.csv", "/staff/students/alice", "/staff/submissions/1",
                 "/staff/roster", "/staff/assignments/a1_math/report"):
        assert bob.get(path).status == 403, path
    for path in ("/staff/assignments/a1_math/release", "/staff/submissions/1/regrade",
                 "/staff/assignments/a1_math/regrade"):
        assert bob.post(path, {}, csrf_from="/").status == 403, path
    anonymous = Browser(portal.base)
    assert anonymous.get("/staff/").status == 302
    assert anonymous.get("/submissions/1/status.json").status == 401


def test_staff_pages(portal: RunningPortal, tmp_path: Path) -> None:
    staff = signed_in(portal, "tara")
    erin = signed_in(portal, "erin")
    sid = submission_id(erin.upload("/assignments/demo/submit", "demo.ipynb", demo_notebook(tmp_path, 0)))
    erin.wait_done(sid)
    queue = staff.get("/staff/queue")
    assert queue.status == 200 and "Waiting" in queue.text and "Finished" in queue.text
    book = staff.get("/staff/assignments/demo").text
    assert 'id="pass-rates"' in book and "add_random" in book and "erin" in book
    history = staff.get("/staff/students/erin?assignment=demo").text
    assert f">{sid}<" in history
    full = staff.get(f"/staff/submissions/{sid}").text
    assert "add_random" in full and "staff copy" in full
    csv_reply = staff.get("/staff/assignments/demo/grades.csv")
    assert csv_reply.headers["content-type"].startswith("text/csv")
    lines = csv_reply.text.splitlines()
    assert lines[0].startswith("student,score,max_score,status,add_small,add_random,answer")
    assert any(line.startswith("erin,3,") for line in lines)  # ANSWER = 0: 1 + 2 of 4 points
    # Regrade: the same file goes through the queue again and is graded once more.
    assert staff.post(f"/staff/submissions/{sid}/regrade", {}, csrf_from="/staff/queue").status == 303
    assert erin.wait_done(sid)["state"] == "graded"
    from grader.records.portal_store import PortalStore

    with PortalStore(portal.db) as store:
        assert len(store.gradings(sid)) == 2


def test_class_report_when_available(portal: RunningPortal) -> None:
    report = pytest.importorskip("grader.outputs.report", reason="grader/outputs/report.py is not there")
    if not hasattr(report, "write_class_report"):
        pytest.skip("grader.outputs.report has no write_class_report")
    staff = signed_in(portal, "tara")
    made = staff.post("/staff/assignments/a1_math/report", {}, csrf_from="/staff/assignments/a1_math")
    assert made.status == 303, made.text[:2000]
    page = staff.get("/staff/assignments/a1_math/report")
    assert page.status == 200 and "<html" in page.text


# --------------------------------------------------------------------- refusals


def test_too_large_upload_is_refused(portal: RunningPortal) -> None:
    browser = signed_in(portal, "bob")
    big = b'{"cells": [], "metadata": {}, "nbformat": 4, "nbformat_minor": 5, "pad": "' + b"x" * int(
        1.2 * 1024 * 1024) + b'"}'
    reply = browser.upload("/assignments/a1_math/submit", "big.ipynb", big)
    assert reply.status == 413
    assert "larger than the 1 MB" in reply.text and "Clear Output" in reply.text
    assert not _uploads_of(portal, "bob", "big.ipynb")


@pytest.mark.parametrize(("content", "expected"), [
    (b"%PDF-1.4 not a notebook", "PDF"),
    (b"print('hello')\n", "notebook"),
    (b'{"cells": [', "JSON"),
])
def test_a_file_that_is_not_a_notebook_is_refused(portal: RunningPortal, content: bytes, expected: str) -> None:
    browser = signed_in(portal, "bob")
    reply = browser.upload("/assignments/a1_math/submit", "homework.ipynb", content)
    assert reply.status == 400
    message = re.search(r'<p class="alert" role="alert" id="upload-error">(.*?)</p>', reply.text, re.S)
    assert message and expected in message.group(1), reply.text[:3000]
    assert not _uploads_of(portal, "bob", "homework.ipynb")


def test_no_file_and_closed_assignment_are_refused(portal: RunningPortal, tmp_path: Path) -> None:
    browser = signed_in(portal, "bob")
    reply = browser.post("/assignments/a1_math/submit", {}, csrf_from="/")
    assert reply.status == 400 and "Choose your notebook" in reply.text
    closed = browser.upload("/assignments/demo_closed/submit", "demo.ipynb", demo_notebook(tmp_path))
    assert closed.status == 403 and "closed" in closed.text
    assert browser.upload("/assignments/nope/submit", "demo.ipynb", demo_notebook(tmp_path)).status == 404


def test_rate_limit_refuses_with_the_next_allowed_time(portal: RunningPortal, tmp_path: Path) -> None:
    browser = signed_in(portal, "rita")
    ids = [submission_id(browser.upload("/assignments/demo/submit", f"try{i}.ipynb", demo_notebook(tmp_path, i)))
           for i in range(MAX_PER_HOUR)]
    refused = browser.upload("/assignments/demo/submit", "one-more.ipynb", demo_notebook(tmp_path, 99))
    assert refused.status == 429
    first = _uploads_of(portal, "rita", "try0.ipynb")[0][1]
    next_at = first[11:16]  # HH:MM of the first upload, one hour later
    hour = (int(next_at[:2]) + 1) % 24
    assert f"{hour:02d}:{next_at[3:]} UTC" in refused.text
    assert f"You have uploaded {MAX_PER_HOUR} notebooks in the last hour" in refused.text
    assert not _uploads_of(portal, "rita", "one-more.ipynb")
    page = browser.get("/assignments/demo").text
    assert "Next upload at" in page and 'type="file"' not in page
    for sid in ids:
        browser.wait_done(sid)


def test_csrf_token_is_required_on_every_post(portal: RunningPortal, tmp_path: Path) -> None:
    bob = signed_in(portal, "bob")
    staff = signed_in(portal, "tara")
    no_token = bob.upload("/assignments/demo/submit", "csrf.ipynb", demo_notebook(tmp_path), csrf=None)
    assert no_token.status == 400 and "reload the page" in no_token.text
    wrong = bob.upload("/assignments/demo/submit", "csrf.ipynb", demo_notebook(tmp_path), csrf="x" * 43)
    assert wrong.status == 400
    # A token from another session (the attacker's own) does not work either.
    theirs = signed_in(portal, "carol").csrf("/")
    assert bob.upload("/assignments/demo/submit", "csrf.ipynb", demo_notebook(tmp_path), csrf=theirs).status == 400
    assert not _uploads_of(portal, "bob", "csrf.ipynb")
    assert staff.post("/staff/assignments/a1_math/release", {}, csrf_from=None).status == 400
    assert Browser(portal.base).post("/signin", {"token": portal.tokens["bob"]}, csrf_from=None).status == 400
    assert bob.post("/signout", {}, csrf_from=None).status == 400
    with sqlite3.connect(portal.db) as conn:
        assert conn.execute("SELECT COUNT(*) FROM portal_releases WHERE assignment = 'a1_math'").fetchone()[0] == 0


def test_online_backup_while_the_portal_runs(portal: RunningPortal, tmp_path: Path) -> None:
    from grader.records.gradebook import Gradebook
    from grader.records.portal_store import PortalStore

    copy = tmp_path / "backup.db"
    with sqlite3.connect(portal.db) as conn:
        conn.execute("VACUUM INTO ?", (str(copy),))
        uploads = conn.execute("SELECT COUNT(*) FROM portal_uploads").fetchone()[0]
    with Gradebook(copy) as book, PortalStore(copy) as store:
        assert "alice" in book.students("a1_math")
        assert store.user_by_token(portal.tokens["alice"]).id == "alice"
        assert sum(store.counts().values()) == uploads > 0


def _uploads_of(portal: RunningPortal, student: str, filename: str) -> list[tuple[int, str]]:
    with sqlite3.connect(portal.db) as conn:
        return conn.execute("SELECT id, submitted_at FROM portal_submissions WHERE student = ? AND filename = ?",
                            (student, filename)).fetchall()
