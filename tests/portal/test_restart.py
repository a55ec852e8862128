"""Killing ``rlgrade serve`` with SIGKILL mid-queue, then starting it again, loses and duplicates nothing."""

from __future__ import annotations

import os
import queue
import signal
import sqlite3
import subprocess
import threading
import time
from pathlib import Path

import pytest
from conftest import make_notebook

from portal.conftest import COURSE_TITLE, add_people, portal_command, run_portal_command, subprocess_env
from portal.httpclient import Browser, submission_id

pytestmark = pytest.mark.slow
MARKER = "300.5151"  # a `sleep` started by each notebook: it must die with the sandbox, whatever kills the server


class Server:
    """``python -m grader.portal serve`` in a subprocess, on a free port."""

    def __init__(self, course: Path, db: Path) -> None:
        self.proc = subprocess.Popen(
            portal_command("serve", "--course", str(course), "--db", str(db), "--port", "0", "--max-per-hour", "0",
                           "--max-upload-mb", "1"),
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=subprocess_env())
        self.lines: queue.Queue[str] = queue.Queue()
        self.output: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()
        self.base = self.wait_for("on http://").split(" on ")[1].split("/ ")[0].rstrip("/")

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.output.append(line)
            self.lines.put(line)

    def stop(self, sig: int) -> int:
        self.proc.send_signal(sig)
        code = self.proc.wait(60)
        self.reader.join(10)
        assert self.proc.stdout is not None
        self.proc.stdout.close()
        return code

    def wait_for(self, text: str, timeout: float = 60.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            if text in line:
                return line
        raise AssertionError(f"the server never printed {text!r}; it printed:\n{''.join(self.output)}")

    def children(self) -> list[int]:
        try:
            return [int(p) for p in Path(f"/proc/{self.proc.pid}/task/{self.proc.pid}/children").read_text().split()]
        except OSError:
            return []


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _states(db: Path) -> dict[str, int]:
    with sqlite3.connect(db, timeout=5) as conn:
        return dict(conn.execute("SELECT state, COUNT(*) FROM portal_submissions GROUP BY state").fetchall())


def _wait(predicate, timeout: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_sigkill_mid_queue_then_restart_grades_each_submission_once(portal_course: Path, tmp_path: Path) -> None:
    db = tmp_path / "portal.db"
    students = ["s0", "s1", "s2"]
    tokens = add_people(db, students, [])
    server = Server(portal_course, db)
    ids = []
    try:
        for i in range(6):
            who = students[i % 3]
            browser = Browser(server.base)
            browser.sign_in(tokens[who])
            path = tmp_path / f"{who}-{i}.ipynb"
            make_notebook([f"import subprocess, time\nsubprocess.Popen(['sleep', '{MARKER}'])\ntime.sleep(1.0)  # {i}",
                           "def add(a, b):\n    return a + b", f"ANSWER = {42 if i % 2 == 0 else i}"], path)
            ids.append(submission_id(browser.upload("/assignments/demo/submit", path.name, path.read_bytes())))
        # The server sizes its workers for the machine (two here): wait until one is graded, one is running
        # and one is still queued, so that the kill lands mid-queue whatever the worker count.
        _wait(lambda: all(_states(db).get(state, 0) >= 1 for state in ("graded", "running", "queued")), 60,
              "one submission graded, one running and one queued")
        children = server.children()
        assert children, "the server has no grading worker"
    finally:
        server.stop(signal.SIGKILL)
    killed_at = _states(db)
    assert killed_at.get("graded", 0) < 6 and killed_at.get("queued", 0) + killed_at.get("running", 0) >= 1
    # The workers, their sandboxes and whatever the notebooks started die with the server.
    _wait(lambda: not any(_alive(pid) for pid in children), 10, "the grading workers to die with the server")
    time.sleep(0.5)
    ps = subprocess.run(["ps", "-eo", "args"], check=False, capture_output=True, text=True).stdout
    assert MARKER not in ps

    server = Server(portal_course, db)
    try:
        if killed_at.get("running", 0):
            assert "back in the queue" in "".join(server.output)
        # A second server on the same gradebook is refused while this one runs.
        second = run_portal_command("serve", "--course", str(portal_course), "--db", str(db), "--port", "0")
        assert second.returncode == 2 and "another `rlgrade serve`" in second.stderr
        # The header shows the course's title from course.toml, and the workers were sized for the machine.
        assert f'class="brand" href="/">{COURSE_TITLE}</a>' in Browser(server.base).get("/signin").text
        assert "chosen for this machine" in "".join(server.output)
        _wait(lambda: _states(db).get("graded", 0) == 6, 120, "every submission to be graded after the restart")
        # The production server (waitress) refuses a too large upload with the portal's own explanation.
        browser = Browser(server.base)
        browser.sign_in(tokens["s0"])
        big = browser.upload("/assignments/demo/submit", "big.ipynb", b"{" + b" " * (3 * 2**19) + b"}")
        assert big.status == 413 and "larger than the 1 MB" in big.text
    finally:
        code = server.stop(signal.SIGTERM)
    assert code == 0 and "stopped" in "".join(server.output)

    with sqlite3.connect(db) as conn:
        gradings = dict(conn.execute("SELECT submission_id, COUNT(*) FROM portal_gradings GROUP BY submission_id"))
        book = conn.execute("SELECT student, COUNT(*), SUM(score) FROM submissions WHERE assignment = 'demo' "
                            "GROUP BY student ORDER BY student").fetchall()
        left = conn.execute("SELECT COUNT(*) FROM portal_submissions WHERE state != 'graded'").fetchone()[0]
    assert gradings == {sid: 1 for sid in ids}  # each one graded (and recorded) exactly once
    assert left == 0
    # Six different files, two per student: six gradebook rows, none twice.
    assert [(s, n) for s, n, _ in book] == [("s0", 2), ("s1", 2), ("s2", 2)]
    assert os.path.exists(db)
