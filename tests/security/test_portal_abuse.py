"""B5 of issue 23, the portal's half: one signed-in student must not tie up the portal, over real HTTP.

The attacks, built here with nbformat:

- a notebook of 1,000 code cells, the last 201 with ``"metadata": {"collapsed": "yes"}`` (113 KB), whose
  repairs made validation run again and again: 282 s of CPU in a request thread;
- 100,000 trivial cells (11 MB, under the 20 MB limit): accepted after seconds of CPU in the request thread;
- refused uploads were never counted against the upload allowance (validation ran before ``enqueue``), so
  the two above could be sent without limit;
- merely opening a grading page (a GET) claimed that answer for 10 minutes.

The web server of these tests runs in this process (``start_portal``), so this process's CPU time is what
the request threads spent; the upload checkers are child processes, not counted in it.
"""

from __future__ import annotations

import json
import re
import resource
import secrets
import sqlite3
import threading
import time
from collections.abc import Iterator

import nbformat
import pytest
from manual_course import build_manual_course, student_notebook
from nbformat.v4 import new_code_cell, new_notebook
from portal.conftest import RunningPortal, add_people, build_portal_course, signed_in, start_portal
from portal.httpclient import Browser, Reply, submission_id

MAX_PER_HOUR = 4
REQUEST_CPU_S = 1.0
"""The most CPU the web server may spend on one upload, whatever the notebook."""


def collapsed_notebook(cells: int = 1000, damaged: int = 201) -> bytes:
    """The red team's notebook: ``damaged`` cells with an invalid ``collapsed`` value, each needing a repair."""
    nb = new_notebook()
    nb.cells = [new_code_cell(f"x{i} = {i}") for i in range(cells)]
    for cell in nb.cells[cells - damaged:]:
        cell.metadata["collapsed"] = "yes"
    return json.dumps(nb).encode()


def trivial_notebook(cells: int = 100_000) -> bytes:
    nb = new_notebook()
    nb.cells = [new_code_cell("") for _ in range(cells)]
    return json.dumps(nb).encode()


def good_notebook(answer: int = 42) -> bytes:
    nb = new_notebook()
    nb.cells = [new_code_cell("def add(a, b):\n    return a + b"), new_code_cell(f"ANSWER = {answer}")]
    return nbformat.writes(nb).encode()


def cpu_of_this_process() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


@pytest.fixture(scope="module")
def portal(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningPortal]:
    tmp = tmp_path_factory.mktemp("abuse")
    course = build_portal_course(tmp / "course")
    db = tmp / "portal.db"
    tokens = add_people(db, ["mallory", "mel", "mo", "alice"], ["tara"])
    with start_portal(course, db, tmp / "files", max_per_hour=MAX_PER_HOUR) as running:
        running.tokens = tokens
        yield running


def timed_upload(browser: Browser, data: bytes, name: str, *, timeout: float = 40.0) -> tuple[int, str, float, float]:
    """``(status, page, wall seconds, CPU seconds of the web server)`` of one upload to ``demo``."""
    csrf = browser.csrf("/")
    before, start = cpu_of_this_process(), time.monotonic()
    reply = _upload_with_timeout(browser, data, name, csrf, timeout)
    return reply.status, reply.text, time.monotonic() - start, cpu_of_this_process() - before


def _upload_with_timeout(browser: Browser, data: bytes, name: str, csrf: str, timeout: float) -> Reply:
    """As ``Browser.upload``, with a timeout: on the portal before these fixes, a costly upload took minutes."""
    boundary = "----rlgrade" + secrets.token_hex(8)
    body = (f'--{boundary}\r\nContent-Disposition: form-data; name="csrf_token"\r\n\r\n{csrf}\r\n'
            f'--{boundary}\r\nContent-Disposition: form-data; name="notebook"; filename="{name}"\r\n'
            "Content-Type: application/octet-stream\r\n\r\n").encode() + data + f"\r\n--{boundary}--\r\n".encode()
    return browser.request("POST", "/assignments/demo/submit", body,
                           {"Content-Type": f"multipart/form-data; boundary={boundary}"}, timeout=timeout)


def uploads_left(browser: Browser) -> int:
    match = re.search(r"(\d+) of \d+ uploads left this hour", browser.get("/assignments/demo").text)
    return int(match.group(1)) if match else 0


# --------------------------------------------------------------------- costly notebooks


def test_a_notebook_of_100000_cells_is_refused_in_milliseconds(portal: RunningPortal) -> None:
    data = trivial_notebook()
    assert 10e6 < len(data) < 20 * 2**20  # under the upload limit
    mallory = signed_in(portal, "mallory")
    status, page, wall, cpu = timed_upload(mallory, data, "many.ipynb")
    assert status == 400, page[:500]
    assert "100,000 cells" in page and "up to 2,000" in page
    assert cpu < REQUEST_CPU_S, f"the web server spent {cpu:.2f} s of CPU on one upload"
    assert wall < 5.0, f"{wall:.1f} s to refuse it"
    assert uploads_left(mallory) == MAX_PER_HOUR - 1  # and it counted


def test_a_notebook_that_makes_validation_repeat_is_cut_off(portal: RunningPortal) -> None:
    data = collapsed_notebook()
    assert len(data) < 150_000
    mel = signed_in(portal, "mel")
    status, page, wall, cpu = timed_upload(mel, data, "collapsed.ipynb")
    # Whatever the notebook reader makes of it (refused as too costly to check, or repaired quickly), the
    # web server spends no CPU on it and the student is answered within the checker's budget.
    assert cpu < REQUEST_CPU_S, f"the web server spent {cpu:.2f} s of CPU on one upload"
    assert wall < 30.0
    assert status in (303, 400), page[:500]
    if status == 400:
        assert "s of CPU the portal allows" in page or "damaged" in page or "not valid" in page, page[:2000]
    assert uploads_left(mel) == MAX_PER_HOUR - 1


def test_two_costly_uploads_at_once_hold_one_checker_and_other_pages_stay_fast(portal: RunningPortal) -> None:
    mo, alice = signed_in(portal, "mo"), signed_in(portal, "alice")
    data = collapsed_notebook()
    results: list[tuple[int, str, float, float]] = []
    threads = [threading.Thread(target=lambda: results.append(timed_upload(mo, data, "c.ipynb"))) for _ in range(2)]
    for t in threads:
        t.start()
    time.sleep(0.3)
    # While mo's uploads are being checked, alice's pages answer at once.
    page_s = []
    for _ in range(10):
        start = time.monotonic()
        assert alice.get("/").status == 200
        page_s.append(time.monotonic() - start)
    for t in threads:
        t.join(60)
    assert sorted(page_s)[5] < 0.5, page_s
    assert len(results) == 2 and all(r[0] in (303, 400) for r in results)
    if all(r[0] == 400 for r in results):
        assert any("still being checked" in r[1] for r in results) or all(r[2] < 30 for r in results)
    assert uploads_left(mo) == MAX_PER_HOUR - 2


def test_a_student_who_keeps_sending_costly_notebooks_is_refused_unchecked() -> None:
    """With the upload limit off or high, a student's checks may still use only so much CPU in ten minutes."""
    from grader.portal.upload_check import NotebookChecker

    # Tiny budgets, so that a notebook of 1,999 honest cells (tens of milliseconds) stands for a costly one.
    checker = NotebookChecker(processes=1, cpu_budget_s=0.01, student_cpu_s=0.05)
    costly = json.dumps(nbformat.v4.new_notebook(cells=[new_code_cell(f"x = {i}") for i in range(1999)])).encode()
    try:
        verdicts, answered_s = [], []
        for _ in range(20):
            start = time.monotonic()
            verdicts.append(checker.check(costly, "c.ipynb", owner="mallory"))
            answered_s.append(time.monotonic() - start)
            if "the most the portal gives one student in 10 minutes" in (verdicts[-1].message or ""):
                break
        *checked, stopped = verdicts
        assert checked and all(not v.ok and "s of CPU the portal allows" in (v.message or "") for v in checked)
        # Stopped once the allowance was spent, not before.
        assert sum(v.cpu_s for v in checked) >= 0.05 > sum(v.cpu_s for v in checked[:-1])
        assert "the most the portal gives one student" in (stopped.message or ""), verdicts
        assert not stopped.ok and stopped.cpu_s == 0 and answered_s[-1] < 0.5  # unchecked
        assert checker.check(good_notebook(), "good.ipynb", owner="alice").ok  # others are checked as usual
    finally:
        checker.close()


# --------------------------------------------------------------------- the allowance


def test_refused_uploads_count_against_the_allowance(portal: RunningPortal) -> None:
    mallory = signed_in(portal, "mallory")
    left = uploads_left(mallory)
    for k in range(left):
        status, page, _, _ = timed_upload(mallory, b'{"cells": [' + b"{}," * k, f"broken{k}.ipynb")
        assert status == 400, page[:300]
    assert uploads_left(mallory) == 0
    # The allowance is spent: even a good notebook waits, with a clear message; nothing was queued.
    reply = mallory.upload("/assignments/demo/submit", "good.ipynb", good_notebook())
    assert reply.status == 429
    assert f"You have uploaded {MAX_PER_HOUR} notebooks in the last hour" in reply.text
    assert "refused count too" in reply.text
    # Not even checked any more: costly notebooks are turned away before any check (a big one before its
    # body is parsed).
    for data in (collapsed_notebook(), trivial_notebook()):
        status, page, wall, cpu = timed_upload(mallory, data, "again.ipynb")
        assert status == 429 and "refused count too" in page and wall < 2.0 and cpu < REQUEST_CPU_S
    with sqlite3.connect(portal.db) as conn:
        assert conn.execute("SELECT COUNT(*) FROM portal_submissions WHERE student = 'mallory'").fetchone()[0] == 0
        refused = conn.execute("SELECT COUNT(*) FROM portal_upload_attempts WHERE student = 'mallory' "
                               "AND outcome = 'refused'").fetchone()[0]
    assert refused == MAX_PER_HOUR
    # Staff see them on the student's history.
    history = signed_in(portal, "tara").get("/staff/students/mallory").text
    assert 'id="refused"' in history and "100,000 cells" in history


def test_an_accepted_upload_counts_once(portal: RunningPortal) -> None:
    alice = signed_in(portal, "alice")
    before = uploads_left(alice)
    sid = submission_id(alice.upload("/assignments/demo/submit", "good.ipynb", good_notebook()))
    assert uploads_left(alice) == before - 1
    assert alice.wait_done(sid)["state"] == "graded"


# --------------------------------------------------------------------- claims of written answers


PART = "q3_explain"
BASE = f"/staff/assignments/demo/manual/{PART}"


@pytest.fixture(scope="module")
def manual_portal(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningPortal]:
    tmp = tmp_path_factory.mktemp("abuse-manual")
    course = build_manual_course(tmp / "course")
    db = tmp / "portal.db"
    tokens = add_people(db, ["ann", "ben"], ["tara", "tom"])
    with start_portal(course, db, tmp / "files", max_per_hour=None) as running:
        running.tokens = tokens
        for who in ("ann", "ben"):
            student = signed_in(running, who)
            sid = submission_id(student.upload("/assignments/demo/submit", "demo.ipynb",
                                               student_notebook(course, f"{who}: a + b = b + a")))
            assert student.wait_done(sid)["state"] == "graded"
        yield running


def answer_ids(ta: Browser) -> list[int]:
    """The answers on the part's list, in its order."""
    return list(dict.fromkeys(int(i) for i in re.findall(rf'href="{BASE}/answers/(\d+)"', ta.get(BASE).text)))


def claims(portal: RunningPortal) -> list[tuple[str, str]]:
    with sqlite3.connect(portal.db) as conn:
        return conn.execute("SELECT student, claimed_by FROM manual_claims ORDER BY student").fetchall()


def test_opening_grading_pages_claims_nothing(manual_portal: RunningPortal) -> None:
    tom = signed_in(manual_portal, "tom")
    ids = answer_ids(tom)
    assert len(ids) == 2
    pages = [tom.get(f"{BASE}/answers/{aid}") for aid in ids]  # reading every answer, as a TA (or a prefetcher) might
    tom.get(f"{BASE}/next")
    assert claims(manual_portal) == []
    for page in pages:
        assert page.status == 200 and re.search(r'id="claimed"[^>]* hidden>', page.text)  # no one holds it
    # So Tara is handed the first answer, which Tom only looked at.
    tara = signed_in(manual_portal, "tara")
    first = tara.post(f"{BASE}/next", {}, csrf_from=BASE)
    assert first.status == 303 and first.location.endswith(f"/answers/{ids[0]}")
    assert claims(manual_portal) == [("ann", "tara")]


def test_the_first_edit_claims_and_next_never_hands_out_the_same_answer(manual_portal: RunningPortal) -> None:
    tara, tom = signed_in(manual_portal, "tara"), signed_in(manual_portal, "tom")
    ids = answer_ids(tom)
    page = tom.get(f"{BASE}/answers/{ids[1]}").text
    assert f'data-claim="{BASE}/answers/{ids[1]}/claim"' in page
    token = re.search(r'name="csrf_token" value="([^"]+)"', page).group(1)
    # What the page's script sends on the first tick of an item:
    mine = tom.request("POST", f"{BASE}/answers/{ids[1]}/claim", b"",
                       {"X-CSRF-Token": token, "Accept": "application/json"}).json()
    assert mine == {"claimed": True, "held_by": None}
    theirs = tom.request("POST", f"{BASE}/answers/{ids[0]}/claim", b"",
                         {"X-CSRF-Token": token, "Accept": "application/json"}).json()
    assert theirs == {"claimed": False, "held_by": "tara"}  # tara holds ann's since the test above
    assert "tara opened this answer" in tom.get(f"{BASE}/answers/{ids[0]}").text
    # Both answers are held: "next" hands nothing more to anyone else.
    una = tara.post(f"{BASE}/next", {"after": str(ids[0])}, csrf_from=BASE)
    assert una.location.endswith(f"/answers/{ids[0]}")  # her own claim is no obstacle
    assert tom.post(f"{BASE}/next", {}, csrf_from=BASE).location.endswith(f"/answers/{ids[1]}")
    # A claim needs the CSRF token like every post.
    assert tom.request("POST", f"{BASE}/answers/{ids[1]}/claim", b"", {"Accept": "application/json"}).status == 400
