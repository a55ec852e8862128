"""What every request handler of the portal shares: its settings, the store, the gradebook, the grading service."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from grader.core.errors import GraderError
from grader.course.config import Assignment, Course
from grader.portal.deadlines import Schedule, schedule
from grader.portal.upload_check import NotebookChecker
from grader.records.gradebook import Gradebook
from grader.records.portal_store import PortalStore

DEFAULT_BASE_URL = "http://127.0.0.1:8000"
"""Where sign-in links point when the course gives no ``--url``."""

# The feedback documents carry this policy in a <meta> tag already; the header repeats it.
FEEDBACK_CSP = ("default-src 'none'; img-src data:; style-src 'unsafe-inline'; base-uri 'none'; "
                "form-action 'none'; frame-ancestors 'none'")


@dataclass(frozen=True)
class PortalSettings:
    """How one portal runs."""

    course_root: Path
    db_path: Path
    """The gradebook file; the portal's tables live in it too."""
    files_dir: Path
    """Feedback pages and class reports (``feedback/<submission id>/``, ``reports/<assignment>/``)."""
    title: str = "rlgrade"
    """The course's name, shown in every page's header."""
    max_per_hour: int | None = 6
    """Uploads per student per hour (over all assignments); ``None``: no limit."""
    max_upload_mb: float = 20.0
    """Largest notebook accepted, in MiB."""
    behind_proxy: bool = False
    """Trust one reverse proxy's ``X-Forwarded-For/-Proto/-Host`` (and so mark cookies Secure over https)."""

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 1024 * 1024)


class _Assignments:
    """The course's assignments, loaded once and again whenever an ``assignment.toml`` changes."""

    def __init__(self, course: Course) -> None:
        self.course = course
        self._lock = threading.Lock()
        self._cache: dict[str, tuple[float, Assignment | None, str | None]] = {}

    def names(self) -> list[str]:
        return self.course.assignment_names()

    def get(self, name: str) -> Assignment | None:
        """The assignment, or ``None`` if there is none of that name or its config is broken."""
        return self.load(name)[0]

    def load(self, name: str) -> tuple[Assignment | None, str | None]:
        """``(assignment, None)``, or ``(None, why)`` when it cannot be loaded."""
        if name not in self.names():
            return None, f"no assignment {name!r}"
        toml = self.course.assignments_dir / name / "assignment.toml"
        try:
            mtime = toml.stat().st_mtime
        except OSError as exc:
            return None, str(exc)
        with self._lock:
            cached = self._cache.get(name)
            if cached is not None and cached[0] == mtime:
                return cached[1], cached[2]
        try:
            loaded: tuple[Assignment | None, str | None] = (self.course.load(name), None)
        except GraderError as exc:
            loaded = (None, exc.message)
        with self._lock:
            self._cache[name] = (mtime, *loaded)
        return loaded

    def all(self) -> list[Assignment]:
        return [a for name in self.names() if (a := self.get(name)) is not None]


class Portal:
    """What every request handler needs: settings, the store, the gradebook, the grading service."""

    def __init__(self, settings: PortalSettings, store: PortalStore, book: Gradebook, service: Any = None) -> None:
        self.settings = settings
        self.store = store
        self.book = book
        self.service = service
        self.assignments = _Assignments(Course(settings.course_root))
        self.checker = NotebookChecker()
        """Checks uploads off the request threads (its processes start with the first upload)."""

    def schedule(self, assignment: Assignment) -> Schedule:
        return schedule(assignment)

    def notify(self) -> None:
        if self.service is not None:
            self.service.notify()

    def close(self) -> None:
        """Stop the upload checkers (the store, gradebook and grading service belong to the caller)."""
        self.checker.close()


def portal() -> Portal:
    """The portal of the current request's app."""
    from flask import current_app  # noqa: PLC0415 - the optional [portal] extra

    return current_app.extensions["rlgrade_portal"]
