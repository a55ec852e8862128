"""Fixtures for the portal tests: a throwaway course, people with tokens, and a real server on loopback.

The server is the real application (:func:`grader.portal.create_app`) served by
werkzeug's ``make_server`` on port 0 in a thread, with the real grading service
(worker processes, sandbox, checks); the restart test runs ``python -m
grader.portal serve`` in a subprocess instead, to kill it with SIGKILL.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO, build_course

pytest.importorskip("flask", reason="the portal needs Flask: pip install -e '.[test]'")

A1_FULL_MARKS = REPO / "reference_solutions" / "a1_math" / "examples" / "full_marks.ipynb"
COURSE_TITLE = "RL 101: Reinforcement learning"


def _iso(delta: dt.timedelta) -> str:
    return (dt.datetime.now(dt.UTC) + delta).replace(microsecond=0).isoformat()


def build_portal_course(root: Path) -> Path:
    """A course with ``a1_math`` (the bundled one, due in a week), ``demo`` (due two days ago, 10% off per
    day late, still open) and ``demo_closed`` (cut off three days ago)."""
    build_course(root)
    (root / "course.toml").write_text(f'[course]\ntitle = "{COURSE_TITLE}"\n')
    for part in ("assignments", "reference_solutions"):
        shutil.copytree(REPO / part / "a1_math", root / part / "a1_math")
        shutil.copytree(root / part / "demo", root / part / "demo_closed")
    with (root / "assignments" / "a1_math" / "assignment.toml").open("a") as f:
        f.write(f'\n[late]\ndeadline = "{_iso(dt.timedelta(days=7))}"\n')
    with (root / "assignments" / "demo" / "assignment.toml").open("a") as f:
        f.write(f'\n[late]\ndeadline = "{_iso(-dt.timedelta(days=2, hours=1))}"\npenalty_per_day = 0.1\n')
    with (root / "assignments" / "demo_closed" / "assignment.toml").open("a") as f:
        f.write(f'\n[late]\ndeadline = "{_iso(-dt.timedelta(days=5))}"\ncutoff = "{_iso(-dt.timedelta(days=3))}"\n')
    return root


@dataclass
class RunningPortal:
    """A portal on loopback and the people who can sign in to it."""

    base: str
    db: Path
    files: Path
    course: Path
    tokens: dict[str, str] = field(default_factory=dict)
    store: Any = None
    service: Any = None


def add_people(db: Path, students: list[str], staff: list[str]) -> dict[str, str]:
    from grader.records.portal_store import PortalStore

    tokens = {}
    with PortalStore(db) as store:
        for sid in students:
            tokens[sid] = store.add_user(sid, sid.title(), f"{sid}@example.edu", "student")
        for sid in staff:
            tokens[sid] = store.add_user(sid, sid.title(), f"{sid}@example.edu", "staff")
    return tokens


def signed_in(portal: RunningPortal, who: str) -> Any:
    """A :class:`portal.httpclient.Browser` signed in with ``who``'s link (``portal.tokens``)."""
    from portal.httpclient import Browser

    browser = Browser(portal.base)
    browser.sign_in(portal.tokens[who])
    return browser


@contextlib.contextmanager
def start_portal(course: Path, db: Path, files: Path, *, max_per_hour: int | None = 6,
                 max_upload_mb: float = 20.0) -> Iterator[RunningPortal]:
    """Serve the real app with werkzeug's make_server on port 0, the grading service beside it."""
    from werkzeug.serving import make_server

    from grader.course.config import Course
    from grader.portal.app import PortalSettings, create_app
    from grader.portal.queue_worker import GradingService, WorkerSettings
    from grader.records.gradebook import Gradebook
    from grader.records.portal_store import PortalStore

    store = PortalStore(db)
    book = Gradebook(db)
    service = GradingService(WorkerSettings(db_path=db, course_root=course, files_dir=files, poll_s=0.5))
    service.start()
    # Wait for the grading worker to be warm (every assignment's sandbox started), so that timings measure
    # grading, not start-up.
    deadline = time.monotonic() + 120
    names = set(Course(course).assignment_names())
    while not (service.status.workers and all(w["ready"] and names <= set(w["warm"])
                                              for w in service.status.workers)):
        if time.monotonic() > deadline:
            raise RuntimeError(f"the grading worker did not start: {service.status.last_error}")
        time.sleep(0.05)
    settings = PortalSettings(course_root=course, db_path=db, files_dir=files, title="RL 101",
                              max_per_hour=max_per_hour, max_upload_mb=max_upload_mb)
    app = create_app(settings, store, book, service)
    server = make_server("127.0.0.1", 0, app, threaded=True)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield RunningPortal(f"http://127.0.0.1:{server.server_port}", db, files, course, store=store, service=service)
    finally:
        server.shutdown()
        thread.join(10)
        app.extensions["rlgrade_portal"].close()  # the upload checker processes
        service.stop()
        book.close()
        store.close()


def subprocess_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def portal_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "grader.portal", *args]


def run_portal_command(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(portal_command(*args), check=False, capture_output=True, text=True, env=subprocess_env(),
                          timeout=120)


@pytest.fixture(scope="module")
def portal_course(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_portal_course(tmp_path_factory.mktemp("portal-course"))
