"""The staff pages of a large class: pages, search, pass rates over everyone, a bounded number of queries."""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from grader.core.results import CheckResult, SubmissionResult
from grader.portal.app import PortalSettings, create_app
from grader.records.gradebook import Gradebook
from grader.records.portal_store import PortalStore

CSRF = re.compile(r'name="csrf_token" value="([^"]+)"')


@dataclass
class Staff:
    client: Any
    store: PortalStore
    book: Gradebook
    statements: list[str]


def _result(student: str, i: int) -> SubmissionResult:
    # Student i passes add_small when i is even; answer always; add_random never.
    checks = [CheckResult("add_small", "q1", 1.0 if i % 2 == 0 else 0.0, 1.0, "passed", "", "visible"),
              CheckResult("add_random", "q1", 0.0, 2.0, "failed", "", "hidden"),
              CheckResult("answer", "q2", 1.0, 1.0, "passed", "", "visible")]
    return SubmissionResult("demo", "1", student, f"{student}.ipynb", f"{i:064x}", "graded", checks)


def _class(db: Path, size: int) -> str:
    with PortalStore(db) as store, Gradebook(db) as book:
        store.import_students([(f"s{i:04d}", f"Student {i}", f"s{i:04d}@example.edu") for i in range(size)])
        for i in range(size - 5):  # five students have not handed anything in
            book.record(_result(f"s{i:04d}", i))
        book.record(_result("zz_not_on_roster", 0))  # graded by a batch run, not in the roster
        book.add_override("demo", "s0001", "add_small", 1.0, "accepted by hand", "ta")
        return store.add_user("ta", "Tara", "ta@example.edu", "staff")


@pytest.fixture
def staff(portal_course: Path, tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Staff]:
    db = tmp_path / "portal.db"
    token = _class(db, getattr(request, "param", 150))
    statements: list[str] = []
    with PortalStore(db) as store, Gradebook(db) as book:
        app = create_app(PortalSettings(portal_course, db, tmp_path / "files"), store, book)
        client = app.test_client()
        csrf = CSRF.search(client.get("/signin").text).group(1)
        assert client.post("/signin", data={"token": token, "csrf_token": csrf}).status_code == 303
        # The test client runs requests in this thread: these are the connections the views use.
        store.db.connection().set_trace_callback(statements.append)
        book.db.connection().set_trace_callback(statements.append)
        yield Staff(client, store, book, statements)


def _rows(html: str) -> list[str]:
    body = html.split('id="gradebook"', 1)[1].split("</table>", 1)[0]
    return re.findall(r'<td class="mono"><a href="/staff/students/([^"?]+)', body)


def test_the_gradebook_shows_a_page_of_students_and_pass_rates_over_all(staff: Staff) -> None:
    first = staff.client.get("/staff/assignments/demo").text
    assert _rows(first) == [f"s{i:04d}" for i in range(100)]
    assert "1–100 of 151" in first and 'rel="next" href="/staff/assignments/demo?page=2"' in first
    second = staff.client.get("/staff/assignments/demo?page=2").text
    assert _rows(second) == [f"s{i:04d}" for i in range(100, 150)] + ["zz_not_on_roster"]
    assert "nothing graded" in second  # the five who handed nothing in
    rates = first.split('id="pass-rates"', 1)[1]
    # add_small: 73 even students of 145 graded, the one not on the roster, and s0001's override.
    assert re.search(r"add_small.*?(\d+) / (\d+)", rates, re.S).groups() == ("75", "146")
    assert re.search(r"answer.*?(\d+) / (\d+)", rates, re.S).groups() == ("146", "146")
    assert staff.client.get("/staff/assignments/demo?page=99").status_code == 200  # clamped to the last page


def test_search_finds_students_by_id_name_or_email(staff: Staff) -> None:
    assert _rows(staff.client.get("/staff/assignments/demo?q=s014").text) == [f"s{i:04d}" for i in range(140, 150)]
    assert _rows(staff.client.get("/staff/assignments/demo?q=Student 7").text)[:2] == ["s0007", "s0070"]
    assert _rows(staff.client.get("/staff/assignments/demo?q=zz_").text) == ["zz_not_on_roster"]
    assert "No student matches" in staff.client.get("/staff/assignments/demo?q=nobody%25").text
    roster = staff.client.get("/staff/roster?q=s0149%40example").text
    assert "s0149" in roster and "s0148" not in roster


@pytest.mark.parametrize("path", ["/staff/", "/staff/assignments/demo", "/staff/assignments/demo?page=2",
                                  "/staff/roster", "/staff/queue", "/staff/students/s0003"])
def test_staff_pages_make_the_same_queries_for_a_small_and_a_large_class(
        portal_course: Path, tmp_path: Path, path: str) -> None:
    counts = []
    for size in (30, 300):
        db = tmp_path / f"class-{size}.db"
        token = _class(db, size)
        with PortalStore(db) as store, Gradebook(db) as book:
            client = create_app(PortalSettings(portal_course, db, tmp_path / "files"), store, book).test_client()
            csrf = CSRF.search(client.get("/signin").text).group(1)
            client.post("/signin", data={"token": token, "csrf_token": csrf})
            statements: list[str] = []
            store.db.connection().set_trace_callback(statements.append)
            book.db.connection().set_trace_callback(statements.append)
            assert client.get(path).status_code == 200
            counts.append(len([s for s in statements if not s.startswith(("BEGIN", "COMMIT"))]))
    assert counts[0] == counts[1], f"{path}: {counts[0]} queries for 30 students, {counts[1]} for 300"

