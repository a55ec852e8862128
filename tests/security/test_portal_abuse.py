"""B5 of issue 23, the portal's half: one signed-in student must not tie up the portal, over real HTTP.

The attacks, built here with nbformat:

- a notebook of 1,000 code cells, the last 201 with ``"metadata": {"collapsed": "yes"}`` (113 KB), whose
  repairs made validation run again and again: 282 s of CPU in a request thread;
- 100,000 trivial cells (11 MB, under the 20 MB limit): accepted after seconds of CPU in the request thread;
- refused uploads were never counted against the upload allowance (validation ran before ``enqueue``), so
  the two above could be sent without limit.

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
from nbformat.v4 import new_code_cell, new_notebook
from portal.conftest import RunningPortal, add_people, build_portal_course, start_portal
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


def signed_in(portal: RunningPortal, who: str) -> Browser:
    browser = Browser(portal.base)
    browser.sign_in(portal.tokens[who])
    return browser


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
    # Not even checked any more: a costly notebook is turned away before any check.
    status, page, wall, cpu = timed_upload(mallory, collapsed_notebook(), "again.ipynb")
    assert status == 429 and wall < 2.0 and cpu < REQUEST_CPU_S
    with sqlite3.connect(portal.db) as conn:
        assert conn.execute("SELECT COUNT(*) FROM portal_submissions WHERE student = 'mallory'").fetchone()[0] == 0
        refused = conn.execute("SELECT COUNT(*) FROM portal_upload_attempts WHERE student = 'mallory' "
                               "AND outcome = 'refused'").fetchone()[0]
    assert refused == MAX_PER_HOUR


def test_an_accepted_upload_counts_once(portal: RunningPortal) -> None:
    alice = signed_in(portal, "alice")
    before = uploads_left(alice)
    sid = submission_id(alice.upload("/assignments/demo/submit", "good.ipynb", good_notebook()))
    assert uploads_left(alice) == before - 1
    assert alice.wait_done(sid)["state"] == "graded"
