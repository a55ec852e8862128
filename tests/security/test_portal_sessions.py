"""B4 of issue 23: signing out, ``rlgrade roster reset`` and staff's "sign out everywhere" end sessions
server-side, over real HTTP.

The attack: save the ``rlgrade_session`` cookie, sign out, send the saved cookie again. Before, ``GET /`` was
200 as the student (with a fresh CSRF token) for the cookie's 14 days, because sign-out only cleared a
stateless signed cookie. Now every session carries its user's session epoch, which each of these bumps.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from portal.conftest import (
    RunningPortal,
    add_people,
    build_portal_course,
    run_portal_command,
    signed_in,
    start_portal,
)
from portal.httpclient import Browser


@pytest.fixture(scope="module")
def portal(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningPortal]:
    tmp = tmp_path_factory.mktemp("sessions")
    course = build_portal_course(tmp / "course")
    db = tmp / "portal.db"
    tokens = add_people(db, ["alice", "bob", "carol", "dave", "erin"], ["tara"])
    with start_portal(course, db, tmp / "files") as running:
        running.tokens = tokens
        yield running


def replay(portal: RunningPortal, saved: dict[str, str]) -> Browser:
    """An attacker's client that sends a copy of a saved cookie."""
    return Browser(portal.base, cookies=dict(saved))


def assert_refused(portal: RunningPortal, saved: dict[str, str]) -> None:
    """The saved cookie signs no one in: pages send it to sign-in, JSON answers 401, and posts are refused."""
    thief = replay(portal, saved)
    page = thief.get("/")
    assert page.status == 302 and page.location.endswith("/signin"), (page.status, page.text[:300])
    assert thief.get("/assignments/demo").location.endswith("/signin")
    # The cookie carried a CSRF token: it does not let the copy post either.
    thief = replay(portal, saved)
    assert thief.get("/submissions/1/status.json", headers={"Accept": "application/json"}).status == 401
    thief = replay(portal, saved)
    assert thief.get("/staff/").status in (302, 403)


def test_a_cookie_saved_before_sign_out_is_refused_after_it(portal: RunningPortal) -> None:
    alice = signed_in(portal, "alice")
    assert alice.get("/").status == 200
    saved = dict(alice.cookies)
    assert "rlgrade_session" in saved
    assert replay(portal, saved).get("/").status == 200  # the copy works while alice is signed in
    reply = alice.post("/signout", {}, csrf_from="/")
    assert reply.status == 303 and reply.location.endswith("/signin")
    assert_refused(portal, saved)
    # Signing in again with the link works, and gives a new session.
    again = signed_in(portal, "alice")
    assert again.get("/").status == 200 and again.cookies["rlgrade_session"] != saved["rlgrade_session"]
    assert_refused(portal, saved)


def test_sign_out_ends_the_sessions_of_every_browser(portal: RunningPortal) -> None:
    laptop, phone = signed_in(portal, "bob"), signed_in(portal, "bob")
    saved = dict(phone.cookies)
    laptop.post("/signout", {}, csrf_from="/")
    assert_refused(portal, saved)
    assert phone.get("/").location.endswith("/signin")


def test_a_cookie_saved_before_a_roster_reset_is_refused(portal: RunningPortal) -> None:
    carol = signed_in(portal, "carol")
    saved = dict(carol.cookies)
    done = run_portal_command("roster", "reset", "carol", "--db", str(portal.db))
    assert done.returncode == 0, done.stderr
    assert_refused(portal, saved)
    old_link = Browser(portal.base).post("/signin", {"token": portal.tokens["carol"]})
    assert old_link.status == 403  # the old link is dead too


def test_staff_sign_out_everywhere_from_the_roster_page(portal: RunningPortal) -> None:
    dave1, dave2, tara = signed_in(portal, "dave"), signed_in(portal, "dave"), signed_in(portal, "tara")
    saved = [dict(dave1.cookies), dict(dave2.cookies)]
    roster = tara.get("/staff/roster").text
    assert 'action="/staff/people/dave/sign-out"' in roster and "Sign out everywhere" in roster
    reply = tara.post("/staff/people/dave/sign-out", {"next": "/staff/roster"}, csrf_from="/staff/roster")
    assert reply.status == 303 and reply.location.endswith("/staff/roster")
    assert "dave is signed out everywhere" in tara.get("/staff/roster").text
    for cookies in saved:
        assert_refused(portal, cookies)
    assert tara.get("/staff/").status == 200  # the member of staff stays signed in
    # dave's link still works (sign-out everywhere is not a reset).
    assert signed_in(portal, "dave").get("/").status == 200
    # The history page has the button too; an unknown person is 404; a student cannot use it.
    assert 'id="sign-out-everywhere"' in tara.get("/staff/students/dave").text
    assert tara.post("/staff/people/nobody/sign-out", {}, csrf_from="/staff/roster").status == 404
    erin = signed_in(portal, "erin")
    assert erin.post("/staff/people/dave/sign-out", {}, csrf_from="/").status == 403


def test_sign_out_everywhere_from_the_command_line(portal: RunningPortal, tmp_path: Path) -> None:
    erin = signed_in(portal, "erin")
    saved = dict(erin.cookies)
    done = run_portal_command("roster", "sign-out", "erin", "--db", str(portal.db))
    assert done.returncode == 0, done.stderr
    assert "erin is signed out everywhere" in done.stdout
    assert_refused(portal, saved)
    assert signed_in(portal, "erin").get("/").status == 200  # the link keeps working
    unknown = run_portal_command("roster", "sign-out", "nobody", "--db", str(portal.db))
    assert unknown.returncode != 0 and "nobody" in unknown.stderr + unknown.stdout
