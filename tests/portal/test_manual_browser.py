"""Grading written answers in headless Chromium, end to end.

Two students' notebooks are uploaded; a TA grades both written answers with the keyboard only (rubric keys,
``c`` for the comment, ``j`` for save-and-next), changes a rubric item's points (both answers are re-scored),
and releases the grades; a student sees the rubric items and the comment, files a regrade request; the TA
accepts it; the export holds the new score. Every new page is saved as a PNG in ``$RLGRADE_ARTIFACTS``
(default: this test's tmp folder), and the folder is printed.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator
from pathlib import Path

import pytest
from manual_course import build_manual_course, student_notebook

from portal.conftest import RunningPortal, add_people, start_portal
from portal.httpclient import Browser, submission_id
from portal.test_browser import CHROMEDRIVER, CHROMIUM, driver, screenshot, shots, sign_in_by_link, sign_out

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()),
                       reason="headless Chromium is not installed: apt-get install -y chromium chromium-driver"),
]
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support import expected_conditions as ec  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

__all__ = ["driver", "shots"]  # fixtures shared with test_browser.py
PART = "q3_explain"
ANSWERS = {
    "alice": "Addition of numbers commutes: $a + b = b + a$, for example $$\\sum_{i=1}^{2} i = 1 + 2 = 2 + 1.$$",
    "bob": "Because **floats** are not exact, `add` is only commutative for integers.",
}


@pytest.fixture(scope="module")
def portal(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningPortal]:
    tmp = tmp_path_factory.mktemp("manual-browser")
    course = build_manual_course(tmp / "course")
    db = tmp / "portal.db"
    tokens = add_people(db, list(ANSWERS), ["tara"])
    with start_portal(course, db, tmp / "files") as running:
        running.tokens = tokens
        for who, answer in ANSWERS.items():
            student = Browser(running.base)
            student.sign_in(tokens[who])
            sid = submission_id(student.upload("/assignments/demo/submit", "demo.ipynb",
                                               student_notebook(course, answer)))
            assert student.wait_done(sid)["state"] == "graded"
        yield running


def keys(driver: object, *sequence: str) -> None:
    from selenium.webdriver.common.action_chains import ActionChains

    chain = ActionChains(driver)
    for key in sequence:
        chain.send_keys(key)
    chain.perform()


def test_ta_grades_with_the_keyboard_releases_and_answers_a_regrade_request(
        portal: RunningPortal, driver: object, shots: Path, capsys: pytest.CaptureFixture[str]) -> None:
    wait = WebDriverWait(driver, 30)
    sign_in_by_link(driver, portal, "tara")
    driver.get(f"{portal.base}/staff/assignments/demo")
    panel = wait.until(ec.presence_of_element_located((By.ID, "manual-panel")))
    assert "0 / 2" in panel.text
    screenshot(driver, shots, "m01-staff-assignment-written-answers")
    driver.get(f"{portal.base}/staff/assignments/demo/manual")
    screenshot(driver, shots, "m02-manual-overview")
    driver.get(f"{portal.base}/staff/assignments/demo/manual/{PART}")
    screenshot(driver, shots, "m03-answers-to-grade")
    driver.find_element(By.ID, "start").click()

    # Answer 1 (alice): items 1 and 2 with their keys, a comment, then save and go on with "j".
    wait.until(ec.presence_of_element_located((By.ID, "grading-form")))
    assert driver.find_element(By.ID, "who").text.startswith("alice")
    assert driver.find_elements(By.CSS_SELECTOR, "#answer math")  # the maths is MathML, rendered by Chromium
    keys(driver, "1", "2")
    assert driver.find_element(By.ID, "score").text == "2"
    keys(driver, "c")
    driver.switch_to.active_element.send_keys("Clear, and with an example.")
    keys(driver, Keys.ESCAPE)
    screenshot(driver, shots, "m04-grading-page-keyboard")
    keys(driver, "j")

    # Answer 2 (bob): items 1 and 3 (a deduction), comment, Ctrl+Enter to save and go on.
    wait.until(ec.text_to_be_present_in_element((By.ID, "who"), "bob"))
    keys(driver, "1", "3", "c")
    driver.switch_to.active_element.send_keys("Integers and floats both commute here.")
    driver.switch_to.active_element.send_keys(Keys.CONTROL, Keys.ENTER)
    flash = wait.until(ec.presence_of_element_located((By.CSS_SELECTOR, "p.flash")))
    assert "Every answer to this part is graded" in flash.text
    assert "2 of 2" in driver.find_element(By.ID, "progress").text
    screenshot(driver, shots, "m05-all-graded")

    # A shared rubric item changes: both answers that have it are re-scored.
    driver.get(f"{portal.base}/staff/assignments/demo/manual/{PART}/rubric")
    first = driver.find_element(By.CSS_SELECTOR, "#rubric-items form.edit-item input[name=points]")
    first.clear()
    first.send_keys("0.5")
    driver.find_element(By.CSS_SELECTOR, "#rubric-items form.edit-item button[value=save]").click()
    flash = wait.until(ec.presence_of_element_located((By.CSS_SELECTOR, "p.flash")))
    assert "2 graded answer(s) that have it were re-scored" in flash.text
    assert "+1 → +0.5" in driver.find_element(By.ID, "rubric-history").text
    screenshot(driver, shots, "m06-rubric-and-history")
    driver.get(f"{portal.base}/staff/assignments/demo/manual/{PART}")
    table = driver.find_element(By.ID, "answers").text
    assert "1.5 / 2" in table and "0 / 2" in table  # alice 0.5 + 1; bob 0.5 - 1, never below 0

    driver.get(f"{portal.base}/staff/assignments/demo")
    driver.find_element(By.ID, "release").click()
    wait.until(ec.alert_is_present())
    driver.switch_to.alert.accept()
    wait.until(ec.presence_of_element_located((By.CSS_SELECTOR, "p.flash")))
    sign_out(driver, portal)

    # Alice sees the items that applied, their points and the comment; she asks about the written part.
    sign_in_by_link(driver, portal, "alice")
    driver.get(f"{portal.base}/assignments/demo")
    assert "5.5 / 6" in wait.until(ec.presence_of_element_located((By.ID, "grade"))).text
    driver.find_element(By.LINK_TEXT, "Feedback").click()
    wait.until(ec.presence_of_element_located((By.CSS_SELECTOR, 'nav[aria-label="portal"]')))
    page = driver.page_source
    assert "Says that a + b = b + a for numbers" in page and "Gives an example" in page
    assert "Clear, and with an example." in page and "Score: 5.5 / 6" in page
    screenshot(driver, shots, "m07-student-feedback-with-rubric")
    driver.get(f"{portal.base}/assignments/demo")
    driver.find_element(By.CSS_SELECTOR, f"#target option[value={PART}]").click()
    driver.find_element(By.ID, "message").send_keys("My example is the sum in the display formula.")
    screenshot(driver, shots, "m08-student-regrade-form")
    driver.find_element(By.CSS_SELECTOR, "#regrade-form button").click()
    assert "sent" in wait.until(ec.presence_of_element_located((By.CSS_SELECTOR, "p.flash"))).text
    screenshot(driver, shots, "m09-student-request-open")
    sign_out(driver, portal)

    # The TA accepts it with a new score.
    sign_in_by_link(driver, portal, "tara")
    driver.get(f"{portal.base}/staff/regrades")
    assert "My example is the sum" in driver.find_element(By.ID, "requests").text
    screenshot(driver, shots, "m10-staff-regrade-requests")
    driver.find_element(By.CSS_SELECTOR, "#requests a").click()
    wait.until(ec.presence_of_element_located((By.ID, "answer-form")))
    screenshot(driver, shots, "m11-staff-regrade-answer")
    driver.find_element(By.ID, "reply").send_keys("Right: full marks.")
    score = driver.find_element(By.ID, "score")
    score.clear()
    score.send_keys("2")
    driver.find_element(By.ID, "accept").click()
    assert "accepted" in wait.until(ec.presence_of_element_located((By.CSS_SELECTOR, "p.flash"))).text
    sign_out(driver, portal)

    sign_in_by_link(driver, portal, "alice")
    driver.get(f"{portal.base}/assignments/demo")
    regrades = driver.find_element(By.ID, "regrades").text
    assert "Right: full marks." in regrades and "accepted" in regrades
    assert "6 / 6" in driver.find_element(By.ID, "grade").text
    screenshot(driver, shots, "m12-student-request-accepted")

    # The export holds the new score, as an override whose reason is the request.
    from grader.course.config import Course
    from grader.outputs.exports import export_all
    from grader.records.gradebook import Gradebook

    assignment = Course(portal.course).load("demo")
    with Gradebook(portal.db) as book:
        summary = export_all(book, assignment, shots / "export")
        [override] = book.overrides("demo", "alice")
    rows = {r["student"]: r for r in csv.DictReader(io.StringIO(summary.grades_csv.read_text()))}
    assert (rows["alice"][PART], rows["alice"]["final_score"]) == ("2", "6")
    assert rows["bob"][PART] == "0" and override.reason.startswith("regrade request #1: My example")
    with capsys.disabled():
        print(f"\n[manual grading] screenshots: {shots}")
