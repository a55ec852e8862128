"""Grading written answers through a real portal on loopback: claims, concurrent TAs, shared rubric changes,
authorisation (also with guessed ids), release hiding the TAs' scores, and regrade requests.

The tests of this module share one portal and go in order: uploads, grading, release, regrade requests.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Iterator

import pytest
from manual_course import MODEL_ANSWER, build_manual_course, student_notebook

from portal.conftest import RunningPortal, add_people, signed_in, start_portal
from portal.httpclient import Browser, submission_id

PART = "q3_explain"
BASE = f"/staff/assignments/demo/manual/{PART}"
ANSWERS = {"alice": MODEL_ANSWER, "bob": "They are equal.", "carol": "It is commutative, e.g. $2+3=3+2$."}


@pytest.fixture(scope="module")
def portal(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningPortal]:
    tmp = tmp_path_factory.mktemp("manual-http")
    course = build_manual_course(tmp / "course")
    db = tmp / "portal.db"
    tokens = add_people(db, [*ANSWERS, "eve"], ["tara", "tom"])
    with start_portal(course, db, tmp / "files", max_per_hour=None) as running:
        running.tokens = tokens
        subs = {}
        for who, answer in ANSWERS.items():
            browser = signed_in(running, who)
            subs[who] = submission_id(browser.upload("/assignments/demo/submit", "demo.ipynb",
                                                     student_notebook(course, answer)))
        for who, sid in subs.items():
            assert signed_in(running, who).wait_done(sid)["state"] == "graded"
        running.subs = subs  # type: ignore[attr-defined]
        yield running


def answer_ids(ta: Browser) -> dict[str, int]:
    """Student to the answer id (gradebook submission id) on the part's list."""
    page = ta.get(BASE).text
    return {m.group(2): int(m.group(1)) for m in re.finditer(rf'href="{BASE}/answers/(\d+)">(\w+)', page)}


def form_fields(page: str) -> dict[str, str]:
    return {name: value for name, value in re.findall(r'<input type="hidden" name="(\w+)" value="([^"]*)"', page)}


def item_ids(page: str) -> list[str]:
    return re.findall(r'name="item" value="(\d+)"', page)


def save(ta: Browser, aid: int, items: list[str], comment: str = "", *, action: str = "save",
         page: str | None = None) -> tuple[int, str]:
    page = page or ta.get(f"{BASE}/answers/{aid}").text
    fields = form_fields(page)
    body = [("csrf_token", fields["csrf_token"]), ("version", fields["version"]),
            ("answer_sha256", fields["answer_sha256"]), ("adjustment", "0"), ("comment", comment), ("action", action),
            *(("item", i) for i in items)]
    import urllib.parse

    reply = ta.request("POST", f"{BASE}/answers/{aid}", urllib.parse.urlencode(body).encode(),
                       {"Content-Type": "application/x-www-form-urlencoded"})
    return reply.status, reply.text


def grades(portal: RunningPortal) -> dict[str, dict]:
    from grader.records.gradebook import Gradebook

    with Gradebook(portal.db) as book:
        return {g["student"]: g for g in book.effective_scores("demo")}


# --------------------------------------------------------------------- authorisation


def test_students_never_reach_grading_pages_even_by_guessing_ids(portal: RunningPortal) -> None:
    eve = signed_in(portal, "eve")
    for path in ["/staff/assignments/demo/manual", BASE, f"{BASE}/next", f"{BASE}/rubric", "/staff/regrades",
                 "/staff/regrades/1", *(f"{BASE}/answers/{i}" for i in range(1, 6))]:
        assert eve.get(path).status == 403, path
    token = eve.csrf("/")
    for path in [f"{BASE}/answers/1", f"{BASE}/answers/1/claim", f"{BASE}/next", f"{BASE}/rubric",
                 f"{BASE}/rubric/1", "/staff/regrades/1", "/staff/assignments/demo/manual/hide-names"]:
        reply = eve.post(path, {"csrf_token": token, "item": "1", "points": "9", "description": "x",
                                "action": "accept", "score": "2", "reply": "ok"}, csrf_from=None)
        assert reply.status == 403, path
    for sid in portal.subs.values():  # type: ignore[attr-defined]
        assert eve.get(f"/submissions/{sid}").status == 404
    assert grades(portal)["alice"]["pending"] == 2.0  # nothing eve sent was saved
    tara = signed_in(portal, "tara")
    assert tara.get(f"{BASE}/answers/999").status == 404
    assert tara.get("/staff/assignments/demo/manual/no_such_part").status == 404
    assert tara.get("/staff/assignments/a_missing_assignment/manual").status == 404


# --------------------------------------------------------------------- two TAs at once


def test_two_tas_are_handed_different_answers(portal: RunningPortal) -> None:
    tara, tom = signed_in(portal, "tara"), signed_in(portal, "tom")
    # "next" is a POST (it claims); a GET of it claims nothing and lands on the list.
    assert tara.get(f"{BASE}/next").location.endswith(BASE)
    first, second = tara.post(f"{BASE}/next", {}, csrf_from=BASE), tom.post(f"{BASE}/next", {}, csrf_from=BASE)
    assert first.status == second.status == 303
    assert first.location != second.location
    # Tara looking at Tom's answer is told he has it open.
    page = tara.get(second.location).text
    assert "tom opened this answer" in page
    assert "Answer" in page and "graded" in page


def test_a_stale_save_is_refused_and_the_other_grading_kept(portal: RunningPortal) -> None:
    tara, tom = signed_in(portal, "tara"), signed_in(portal, "tom")
    aid = answer_ids(tara)["bob"]
    tara_page, tom_page = tara.get(f"{BASE}/answers/{aid}").text, tom.get(f"{BASE}/answers/{aid}").text
    items = item_ids(tom_page)
    assert save(tom, aid, [items[0]], "Tom: too short.", page=tom_page)[0] == 303
    status, text = save(tara, aid, [items[1]], "Tara's view.", page=tara_page)
    assert status == 409 and "tom saved a grading of this answer" in text and "was not saved" in text
    assert grades(portal)["bob"]["checks"][PART] == 1.0 and grades(portal)["bob"]["manual"][PART]["grader"] == "tom"
    # From the page she is shown now (version 1), Tara can grade on top of Tom's grading.
    assert save(tara, aid, [items[0], items[1]], "Both.", page=text)[0] == 303
    assert grades(portal)["bob"]["checks"][PART] == 2.0


def test_changing_a_rubric_item_rescores_every_answer_that_has_it(portal: RunningPortal) -> None:
    tara = signed_in(portal, "tara")
    ids = answer_ids(tara)
    items = item_ids(tara.get(f"{BASE}/answers/{ids['carol']}").text)
    assert save(tara, ids["carol"], [items[0]], "Give a reason.")[0] == 303
    before = grades(portal)
    assert (before["bob"]["checks"][PART], before["carol"]["checks"][PART]) == (2.0, 1.0)
    reply = tara.post(f"{BASE}/rubric/{items[0]}", {"description": "Says that a + b = b + a for numbers",
                                                     "points": "0.5", "action": "save"}, csrf_from=f"{BASE}/rubric")
    assert reply.status == 303
    after = grades(portal)
    assert (after["bob"]["checks"][PART], after["carol"]["checks"][PART]) == (1.5, 0.5)
    history = tara.get(f"{BASE}/rubric").text
    assert "+1 → +0.5" in history and re.search(r"tara</td>\s*<td>.*\+1 → \+0.5</td>\s*<td class=\"num\">2</td>",
                                                 history, re.S)


# --------------------------------------------------------------------- release, feedback, regrades


def test_manual_scores_stay_hidden_until_release(portal: RunningPortal) -> None:
    tara, alice = signed_in(portal, "tara"), signed_in(portal, "alice")
    ids = answer_ids(tara)
    items = item_ids(tara.get(f"{BASE}/answers/{ids['alice']}").text)
    assert save(tara, ids["alice"], items[:2], "Clear, with an example.")[0] == 303
    sid = portal.subs["alice"]  # type: ignore[attr-defined]
    before = alice.get(f"/submissions/{sid}").text
    assert "waiting for a TA" in before and "Clear, with an example." not in before
    assert "Gives an example" not in before
    assert 'id="grade"' not in alice.get("/assignments/demo").text
    # Regrade requests open with the release.
    alice.post("/assignments/demo/regrade-requests", {"target": PART, "message": "early"},
               csrf_from="/assignments/demo")
    assert "open when the course staff release" in alice.get("/assignments/demo").text
    assert tara.post("/staff/assignments/demo/release", {}, csrf_from="/staff/assignments/demo").status == 303
    after = alice.get(f"/submissions/{sid}").text
    assert "Clear, with an example." in after and "Gives an example" in after and "waiting for a TA" not in after
    assert "Score: 5.5 / 6" in after  # 4 from the checks, 0.5 + 1 from the rubric (item 1 is now worth 0.5)
    page = alice.get("/assignments/demo").text
    assert re.search(r'class="big">5.5 / 6<', page) and "regrade-form" in page
    # Bob's answer is graded too; a student who is not graded yet would see the pending points.
    assert "Score: 5.5 / 6" in signed_in(portal, "bob").get(f"/submissions/{portal.subs['bob']}").text  # type: ignore[attr-defined]


def test_a_regrade_request_answered_with_a_new_score_reaches_the_export(portal: RunningPortal) -> None:
    carol, tara = signed_in(portal, "carol"), signed_in(portal, "tara")
    reply = carol.post("/assignments/demo/regrade-requests", {"target": PART, "message": "I gave 2+3=3+2."},
                       csrf_from="/assignments/demo")
    assert reply.status == 303
    page = carol.get("/assignments/demo").text
    assert "I gave 2+3=3+2." in page and ">open<" in page
    listing = tara.get("/staff/regrades").text
    rid = int(re.search(r'href="/staff/regrades/(\d+)"', listing).group(1))
    detail = tara.get(f"/staff/regrades/{rid}").text
    assert "I gave 2+3=3+2." in detail and "It is commutative" in detail  # the request and the rendered answer
    assert tara.post(f"/staff/regrades/{rid}", {"action": "accept", "score": "2", "reply": "Yes, you did."},
                     csrf_from=f"/staff/regrades/{rid}").status == 303
    assert grades(portal)["carol"]["checks"][PART] == 2.0
    page = carol.get("/assignments/demo").text
    assert "Yes, you did." in page and ">accepted<" in page and re.search(r'class="big">6 / 6<', page)
    exported = tara.get("/staff/assignments/demo/grades.csv")
    rows = {r["student"]: r for r in csv.DictReader(io.StringIO(exported.text))}
    assert rows["carol"][PART] == "2" and rows["carol"]["final_score"] == "6"
    # A declined request needs a reply, and the student sees it.
    carol.post("/assignments/demo/regrade-requests", {"target": "answer", "message": "?"},
               csrf_from="/assignments/demo")
    rid2 = max(int(x) for x in re.findall(r'href="/staff/regrades/(\d+)"', tara.get("/staff/regrades").text))
    tara.post(f"/staff/regrades/{rid2}", {"action": "decline", "reply": ""}, csrf_from=f"/staff/regrades/{rid2}")
    assert "Write the student a reply" in tara.get(f"/staff/regrades/{rid2}").text
    tara.post(f"/staff/regrades/{rid2}", {"action": "decline", "reply": "ANSWER is 42: full marks already."},
              csrf_from=f"/staff/regrades/{rid2}")
    assert "ANSWER is 42: full marks already." in carol.get("/assignments/demo").text


def test_hidden_names_hide_who_wrote_an_answer(portal: RunningPortal) -> None:
    tara = signed_in(portal, "tara")
    tara.post("/staff/assignments/demo/manual/hide-names", {"hide": "1", "next": BASE}, csrf_from=BASE)
    listing = tara.get(BASE).text
    assert "Answer 1" in listing and not any(f">{who}<" in listing or f">{who} (" in listing for who in ANSWERS)
    page = tara.get(tara.post(f"{BASE}/next", {}, csrf_from=BASE).location or f"{BASE}/answers/1").text
    assert not any(who.title() in page for who in ANSWERS)
    tara.post("/staff/assignments/demo/manual/hide-names", {"hide": "0", "next": BASE}, csrf_from=BASE)
    assert "alice" in tara.get(BASE).text
