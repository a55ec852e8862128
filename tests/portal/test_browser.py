"""End to end in a real browser: headless Chromium (Debian's chromium + chromium-driver) driven by selenium.

A student signs in with their link, uploads the bundled ``full_marks.ipynb`` of
``a1_math``, watches it being graded and sees the public checks; a TA releases
the grades; the student sees the full score. Every page is saved as a PNG in
``$RLGRADE_ARTIFACTS`` (default: this test's tmp_path/screenshots), and the
folder is printed.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import make_notebook

from portal.conftest import A1_FULL_MARKS, RunningPortal, add_people, start_portal

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not (os.path.exists(CHROMIUM) and os.path.exists(CHROMEDRIVER)),
                       reason="headless Chromium is not installed: apt-get install -y chromium chromium-driver"),
]
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed: pip install -e '.[test]'")
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support import expected_conditions as ec  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402


@pytest.fixture(scope="module")
def portal(portal_course: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningPortal]:
    tmp = tmp_path_factory.mktemp("portal-browser")
    db = tmp / "portal.db"
    tokens = add_people(db, ["alice"], ["tara"])
    with start_portal(portal_course, db, tmp / "files") as running:
        running.tokens = tokens
        yield running


@pytest.fixture
def driver(monkeypatch: pytest.MonkeyPatch) -> Iterator[object]:
    # Never let selenium-manager look for (or download) a driver: the driver's path is given explicitly.
    monkeypatch.setenv("SE_OFFLINE", "true")
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="rlgrade-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--disable-dev-shm-usage", f"--user-data-dir={profile}", "--window-size=1280,900",
                "--hide-scrollbars", "--force-device-scale-factor=1"):
        options.add_argument(arg)
    browser = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=options)
    browser.set_page_load_timeout(60)
    try:
        yield browser
    finally:
        browser.quit()
        shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def shots(tmp_path: Path) -> Path:
    folder = Path(os.environ.get("RLGRADE_ARTIFACTS") or tmp_path / "screenshots")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def screenshot(driver: object, folder: Path, name: str) -> Path:
    """A full-page PNG: the window is stretched to the page's height first."""
    height = driver.execute_script("return Math.max(document.body.scrollHeight, document.documentElement.scrollHeight)")
    driver.set_window_size(1280, max(600, min(int(height) + 40, 6000)))
    path = folder / f"{name}.png"
    driver.save_screenshot(str(path))
    driver.set_window_size(1280, 900)
    return path


def sign_in_by_link(driver: object, portal: RunningPortal, who: str) -> None:
    from grader.portal.roster import sign_in_link

    driver.get(sign_in_link(portal.base, portal.tokens[who]))
    WebDriverWait(driver, 20).until(ec.presence_of_element_located((By.CSS_SELECTOR, "header.top form.who")))


def sign_out(driver: object, portal: RunningPortal) -> None:
    driver.get(f"{portal.base}/")
    driver.find_element(By.CSS_SELECTOR, "header.top form.who button").click()
    WebDriverWait(driver, 20).until(ec.presence_of_element_located((By.ID, "signin-form")))


def test_student_uploads_sees_public_checks_then_released_score(portal: RunningPortal, driver: object,
                                                                shots: Path, capsys: pytest.CaptureFixture[str]
                                                                ) -> None:
    wait = WebDriverWait(driver, 60)
    driver.get(f"{portal.base}/signin")
    screenshot(driver, shots, "01-signin")
    sign_in_by_link(driver, portal, "alice")
    assert "My assignments" in driver.page_source
    screenshot(driver, shots, "02-student-home")

    driver.find_element(By.PARTIAL_LINK_TEXT, "Assignment 1").click()
    wait.until(ec.presence_of_element_located((By.ID, "notebook")))
    screenshot(driver, shots, "03-assignment-before-upload")
    driver.find_element(By.ID, "notebook").send_keys(str(A1_FULL_MARKS.resolve()))
    started = time.monotonic()
    driver.find_element(By.CSS_SELECTOR, "form.upload button").click()
    # The status page polls; the feedback replaces it as soon as grading ends.
    wait.until(ec.presence_of_element_located((By.CSS_SELECTOR, 'nav[aria-label="portal"]')))
    elapsed = time.monotonic() - started
    page = driver.page_source
    assert "public checks" in page and "q1_value_is_number" in page
    assert "q1_value_correct" not in page
    assert "Score: 30 / 30" in page
    screenshot(driver, shots, "04-feedback-public-checks")

    driver.find_element(By.PARTIAL_LINK_TEXT, "All my attempts").click()
    wait.until(ec.presence_of_element_located((By.CSS_SELECTOR, "table.list")))
    assert "30 / 30" in driver.page_source
    screenshot(driver, shots, "05-assignment-attempts")
    # A file that is not a notebook: refused with a message that says what to do.
    not_a_notebook = shots / "homework.ipynb"
    not_a_notebook.write_bytes(b"%PDF-1.4 an export of the notebook")
    driver.find_element(By.ID, "notebook").send_keys(str(not_a_notebook.resolve()))
    driver.find_element(By.CSS_SELECTOR, "form.upload button").click()
    error = wait.until(ec.presence_of_element_located((By.ID, "upload-error")))
    assert "PDF" in error.text
    not_a_notebook.unlink()
    screenshot(driver, shots, "05b-upload-refused")
    # A slow notebook: the status page shows the queue, then the feedback appears without a reload by hand.
    slow = shots / "slow-demo.ipynb"
    make_notebook(["import time\ntime.sleep(2.5)", "def add(a, b):\n    return a + b", "ANSWER = 42"], slow)
    driver.get(f"{portal.base}/assignments/demo")
    driver.find_element(By.ID, "notebook").send_keys(str(slow.resolve()))
    driver.find_element(By.CSS_SELECTOR, "form.upload button").click()
    status = wait.until(ec.presence_of_element_located((By.ID, "status")))
    assert status.text.startswith(("Waiting in the queue", "Being graded"))
    wait.until(ec.text_to_be_present_in_element((By.ID, "status"), "Being graded"))
    screenshot(driver, shots, "05c-status-being-graded")
    wait.until(ec.presence_of_element_located((By.CSS_SELECTOR, 'nav[aria-label="portal"]')))
    assert "Submitted 2 days" in driver.page_source  # the late note, by the server's clock
    slow.unlink()
    sign_out(driver, portal)

    # The TA looks at the queue and the gradebook, then releases the grades.
    sign_in_by_link(driver, portal, "tara")
    screenshot(driver, shots, "06-staff-dashboard")
    driver.get(f"{portal.base}/staff/queue")
    screenshot(driver, shots, "07-staff-queue")
    driver.get(f"{portal.base}/staff/assignments/a1_math")
    assert "alice" in driver.page_source
    screenshot(driver, shots, "08-staff-gradebook")
    driver.find_element(By.ID, "release").click()
    wait.until(ec.alert_is_present())
    driver.switch_to.alert.accept()
    wait.until(ec.presence_of_element_located((By.CSS_SELECTOR, "p.flash")))
    assert "released" in driver.find_element(By.CSS_SELECTOR, "p.flash").text
    screenshot(driver, shots, "09-staff-released")
    report_button = driver.find_elements(By.XPATH, "//button[contains(., 'class report')]")
    if report_button:  # grader/outputs/report.py is there: the class report is one click away
        report_button[0].click()
        wait.until(ec.url_contains("/report"))
        assert "class report" in driver.title.lower()
        screenshot(driver, shots, "09b-class-report")
        driver.get(f"{portal.base}/staff/assignments/a1_math")
    sign_out(driver, portal)

    # The student now sees the score with the hidden checks.
    sign_in_by_link(driver, portal, "alice")
    driver.get(f"{portal.base}/assignments/a1_math")
    grade = wait.until(ec.presence_of_element_located((By.ID, "grade")))
    assert "96 / 100" in grade.text and "4 points of written answers still wait for a TA" in grade.text
    screenshot(driver, shots, "10-assignment-grade-released")
    driver.find_element(By.LINK_TEXT, "Feedback").click()
    wait.until(ec.presence_of_element_located((By.CSS_SELECTOR, 'nav[aria-label="portal"]')))
    page = driver.page_source
    assert "Score: 96 / 96" in page and "q1_value_correct" in page and "q4_maze" in page
    assert "waiting for a TA" in page and "q4_justification" in page
    screenshot(driver, shots, "11-feedback-released")
    with capsys.disabled():
        print(f"\n[portal] a1_math upload -> visible public feedback in Chromium: {elapsed:.2f} s"
              f"\n[portal] screenshots: {shots}")
