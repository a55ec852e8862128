"""Pieces of the portal without a server: cookies behind a proxy, deadlines, the public view of a result."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import pytest

from grader.core.results import CheckResult, SubmissionResult
from grader.course.config import Course
from grader.portal.app import PortalSettings, create_app
from grader.portal.deadlines import schedule
from grader.portal.pages import public_result, visible_points, with_bar
from grader.records.gradebook import Gradebook
from grader.records.portal_store import PortalStore


@pytest.mark.parametrize(("behind_proxy", "secure"), [(True, True), (False, False)])
def test_cookie_is_secure_over_https_behind_a_trusted_proxy(tmp_path: Path, portal_course: Path,
                                                            behind_proxy: bool, secure: bool) -> None:
    db = tmp_path / "portal.db"
    with PortalStore(db) as store, Gradebook(db) as book:
        app = create_app(PortalSettings(portal_course, db, tmp_path / "files", behind_proxy=behind_proxy), store, book)
        reply = app.test_client().get("/signin", headers={"X-Forwarded-Proto": "https"})
        cookie = reply.headers["Set-Cookie"]
        assert ("; Secure" in cookie) is secure
        assert "HttpOnly" in cookie and "SameSite=Lax" in cookie


def test_schedules(portal_course: Path) -> None:
    course = Course(portal_course)
    now = dt.datetime.now(dt.UTC)
    a1, demo, closed = (schedule(course.load(n)) for n in ("a1_math", "demo", "demo_closed"))
    assert a1.is_open(now) and not a1.is_late(now) and a1.closes is None
    assert demo.is_open(now) and demo.is_late(now)
    assert "10% of the points off per started day late" in demo.describe()
    assert not closed.is_open(now) and closed.closes < now


def test_public_result_hides_everything_about_hidden_checks() -> None:
    visible = CheckResult("q1", "q1", 1.0, 2.0, "failed", "expected 3", "visible")
    hidden = CheckResult("q1_secret", "q1", 0.0, 3.0, "failed", "hidden input 17", "hidden")
    result = SubmissionResult("hw", "1", "ana", "a.ipynb", "ab", "graded", [visible, hidden],
                              seeds={"base": 1, "q1": 2, "q1_secret": 3}, raw_output="printed 17")
    public = public_result(result)
    # No check's seed at all (issue 23: the attempt seed is the staff's), only the notebook run's.
    assert [t.name for t in public.tests] == ["q1"] and public.seeds == {"base": 1}
    assert public.raw_output == "" and "hidden checks have run too" in public.notes[-1]
    assert visible_points(result) == (1.0, 2.0)
    assert result.tests == [visible, hidden]  # the original is unchanged


def test_bar_is_escaped() -> None:
    page = with_bar("<html><body>\n<h1>x</h1></body></html>", [("/a?b=<c>", "<b>me</b>")], "<i>")
    assert "&lt;b&gt;me&lt;/b&gt;" in page and "<b>me" not in page and "&lt;i&gt;" in page
    assert page.index("<nav") < page.index("<h1>")
