"""The portal's Flask application: settings, sign-in, sessions, CSRF, security headers, errors.

Pages are server-rendered Jinja templates (``templates/``) with one CSS file
and a few lines of vanilla JavaScript (``static/``); there is no build step.
The routes live in :mod:`grader.portal.views.student` and
:mod:`grader.portal.views.staff`.

Security, in one place:

- sessions are Flask's signed cookies (HttpOnly, SameSite=Lax, Secure when the
  request came over https, directly or through a trusted proxy), holding the
  user id and the user's *session epoch*: issuing a new token to someone ends
  every session they had;
- every POST must carry the session's CSRF token (a form field or an
  ``X-CSRF-Token`` header), compared in constant time;
- authorization is checked on every route: students see only their own
  submissions (anyone else's id answers 404, exactly like an id that does not
  exist), staff pages answer 403 to students;
- every page carries a Content-Security-Policy (no inline scripts, no
  framing), ``X-Content-Type-Options: nosniff``, ``Referrer-Policy`` and
  ``Cache-Control: no-store``.
"""

from __future__ import annotations

import datetime as dt
import hmac
import secrets
import threading
from collections.abc import Callable
from dataclasses import dataclass
from functools import wraps
from pathlib import Path
from typing import Any, TypeVar

from flask import Flask, Request, Response, abort, g, redirect, render_template, request, session, url_for
from flask.sessions import SecureCookieSessionInterface
from werkzeug.exceptions import HTTPException

from grader.course.config import Assignment, Course
from grader.core.errors import GraderError
from grader.records.gradebook import Gradebook
from grader.portal.deadlines import Schedule, schedule
from grader.records.portal_store import PortalStore, User, now_utc, parse_iso

__all__ = ["PortalSettings", "create_app", "portal"]

_F = TypeVar("_F", bound=Callable[..., Any])

POLLED_ENDPOINTS = frozenset({"student.submission_status"})
"""Endpoints the pages' script asks every few hundred milliseconds: kept as cheap as possible."""

_CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; object-src 'none'; "
        "base-uri 'none'; form-action 'self'; frame-ancestors 'none'")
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

    def schedule(self, assignment: Assignment) -> Schedule:
        return schedule(assignment)

    def notify(self) -> None:
        if self.service is not None:
            self.service.notify()


def portal() -> Portal:
    """The portal of the current request's app."""
    from flask import current_app  # noqa: PLC0415

    return current_app.extensions["rlgrade_portal"]  # type: ignore[no-any-return]


class _SessionInterface(SecureCookieSessionInterface):
    """Flask's signed-cookie sessions, with the Secure flag whenever the request itself was over https."""

    def get_cookie_secure(self, app: Flask) -> bool:
        return bool(app.config["SESSION_COOKIE_SECURE"]) or bool(request and request.is_secure)

    def get_signing_serializer(self, app: Flask) -> Any:
        # Built once per app, not on every request (Flask derives the signing key each time otherwise): the
        # key never changes while the portal runs.
        cached = app.extensions.get("rlgrade_session_serializer")
        if cached is None:
            cached = app.extensions["rlgrade_session_serializer"] = super().get_signing_serializer(app)
        return cached

    def should_set_cookie(self, app: Flask, session: Any) -> bool:
        # A page polled every half second (a submission's status) does not need to re-sign and resend the
        # cookie each time: the pages around it keep the session fresh.
        if request and request.endpoint in POLLED_ENDPOINTS:
            return bool(session.modified)
        return super().should_set_cookie(app, session)


def create_app(settings: PortalSettings, store: PortalStore, book: Gradebook, service: Any = None) -> Flask:
    """Build the portal's WSGI application.

    Args:
        settings: see :class:`PortalSettings`.
        store: the portal tables (:class:`~grader.records.portal_store.PortalStore`) of ``settings.db_path``.
        book: the gradebook of the same file.
        service: a started :class:`~grader.portal.queue_worker.GradingService` to wake on each upload, or
            ``None`` when the workers run elsewhere (they find new submissions by polling).
    """
    here = Path(__file__).resolve().parent
    app = Flask("grader.portal", template_folder=str(here / "templates"), static_folder=str(here / "static"))
    app.secret_key = store.secret_key()
    app.session_interface = _SessionInterface()
    app.config.update(
        SESSION_COOKIE_NAME="rlgrade_session",
        SESSION_COOKIE_HTTPONLY=True,
        SESSION_COOKIE_SAMESITE="Lax",
        SESSION_COOKIE_SECURE=False,
        PERMANENT_SESSION_LIFETIME=dt.timedelta(days=14),
        # The multipart envelope and the form's other fields come on top of the file itself.
        MAX_CONTENT_LENGTH=settings.max_upload_bytes + 64 * 1024,
        SEND_FILE_MAX_AGE_DEFAULT=300,
    )
    app.extensions["rlgrade_portal"] = Portal(settings, store, book, service)
    if settings.behind_proxy:
        from werkzeug.middleware.proxy_fix import ProxyFix  # noqa: PLC0415

        app.wsgi_app = ProxyFix(app.wsgi_app, x_for=1, x_proto=1, x_host=1, x_prefix=1)  # type: ignore[method-assign]

    app.before_request(_load_user)
    app.before_request(_check_csrf)
    app.after_request(_security_headers)
    app.register_error_handler(HTTPException, _http_error)
    app.register_error_handler(GraderError, _grader_error)
    app.jinja_env.filters.update(when=_when, ago=_ago, num=_num, pct=_pct)
    app.jinja_env.globals.update(csrf_token=_csrf_token)
    app.context_processor(lambda: {"user": g.get("user"), "course_title": settings.title})

    from grader.portal.views import manual as manual_views  # noqa: PLC0415

    from grader.portal.views import regrades as regrade_views

    from grader.portal.views import staff as staff_views

    from grader.portal.views import student as student_views

    app.register_blueprint(student_views.bp)
    app.register_blueprint(staff_views.bp)
    manual_views.install(app)  # grading written answers with rubrics
    regrade_views.install(app)  # regrade requests
    app.add_url_rule("/signin", "signin", _signin, methods=["GET", "POST"])
    app.add_url_rule("/signout", "signout", _signout, methods=["POST"])
    app.add_url_rule("/healthz", "healthz", _healthz)
    return app


# --------------------------------------------------------------------- sessions, sign-in, CSRF


def _load_user() -> None:
    g.user = None
    uid = session.get("uid")
    if uid is None:
        return
    user = portal().store.user(str(uid))
    if user is None or user.session_epoch != session.get("epoch"):
        session.clear()  # a reset token or a removed user ends the session
        return
    g.user = user


def _csrf_token() -> str:
    token = session.get("csrf")
    if not isinstance(token, str):
        token = secrets.token_urlsafe(32)
        session["csrf"] = token
    return token


def _check_csrf() -> None:
    if request.method in ("GET", "HEAD", "OPTIONS"):
        return
    expected = session.get("csrf")
    sent = request.headers.get("X-CSRF-Token") or request.form.get("csrf_token") or ""
    if not isinstance(expected, str) or not hmac.compare_digest(expected.encode(), sent.encode()):
        abort(400, description="This form was not sent from a page of this site, or it has expired: go back, "
                               "reload the page and try again.")


def _signin() -> Any:
    if request.method == "GET":
        if g.user is not None:
            return redirect(url_for("student.home"))
        return render_template("signin.html")
    user = portal().store.user_by_token(request.form.get("token", "").strip())
    if user is None:
        return render_template("signin.html", error="That sign-in token is not valid. Copy the whole link from "
                                                    "your e-mail, or ask the course staff for a new one."), 403
    session.clear()  # a new session id and CSRF token on every sign-in (no session fixation)
    session.permanent = True
    session["uid"] = user.id
    session["epoch"] = user.session_epoch
    _csrf_token()
    portal().store.touch_login(user.id)
    return redirect(url_for("staff.dashboard" if user.is_staff else "student.home"), 303)


def _signout() -> Any:
    session.clear()
    return redirect(url_for("signin"), 303)


def _healthz() -> Any:
    counts = portal().store.counts()
    return {"ok": True, "queued": counts["queued"], "running": counts["running"]}


def signed_in(view: _F) -> _F:
    """Route decorator: the user must be signed in (HTML pages redirect to sign-in, JSON answers 401)."""
    @wraps(view)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if g.get("user") is None:
            if _wants_json(request):
                abort(401, description="Sign in first.")
            return redirect(url_for("signin"))
        return view(*args, **kwargs)
    return wrapper  # type: ignore[return-value]


def staff_only(view: _F) -> _F:
    """Route decorator: the user must be a member of staff (students get 403)."""
    @wraps(view)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        user: User | None = g.get("user")
        if user is None:
            return redirect(url_for("signin"))
        if not user.is_staff:
            abort(403, description="This page is for the course staff.")
        return view(*args, **kwargs)
    return wrapper  # type: ignore[return-value]


def _wants_json(req: Request) -> bool:
    return req.path.endswith(".json") or req.accept_mimetypes.best == "application/json"


# --------------------------------------------------------------------- responses


def _security_headers(response: Response) -> Response:
    response.headers.setdefault("Content-Security-Policy", _CSP)
    response.headers["X-Content-Type-Options"] = "nosniff"
    response.headers["X-Frame-Options"] = "DENY"
    response.headers["Referrer-Policy"] = "same-origin"
    if not request.path.startswith("/static/"):
        response.headers["Cache-Control"] = "no-store"
    return response


_TITLES = {400: "Request refused", 401: "Sign in first", 403: "Not allowed", 404: "Not found",
           405: "Not allowed", 413: "File too large", 429: "Too many uploads"}


def _http_error(exc: HTTPException) -> Any:
    code = exc.code or 500
    message = exc.description or ""
    if code == 413:
        limit = portal().settings.max_upload_mb
        message = (f"The file is larger than the {limit:g} MB this course accepts. A notebook that big almost always "
                   "holds stored outputs: clear them (Kernel > Restart & Clear Output), save, and upload again.")
    elif code == 404:
        message = "There is no such page, or it is not yours to see."
    if _wants_json(request):
        return {"error": message, "status": code}, code
    return render_template("error.html", title=_TITLES.get(code, "Error"), message=message, code=code), code


def _grader_error(exc: GraderError) -> Any:
    return render_template("error.html", title="Something went wrong", message=exc.message, code=500), 500


# --------------------------------------------------------------------- template filters


def _when(value: str | dt.datetime | None) -> str:
    if value is None or value == "":
        return ""
    moment = parse_iso(value) if isinstance(value, str) else value
    return f"{moment.astimezone(dt.UTC):%Y-%m-%d %H:%M} UTC"


def _ago(value: str | dt.datetime | None) -> str:
    """``in 3 days`` / ``2 h ago``."""
    if value is None or value == "":
        return ""
    from grader.records.scoring import format_duration  # noqa: PLC0415

    moment = parse_iso(value) if isinstance(value, str) else value
    seconds = (moment - now_utc()).total_seconds()
    words = format_duration(abs(seconds))
    if words == "less than a minute":
        return "just now" if seconds <= 0 else "in less than a minute"
    return f"in {words}" if seconds > 0 else f"{words} ago"


def _num(value: float | None) -> str:
    return "" if value is None else f"{round(float(value), 2):g}"


def _pct(part: float | None, whole: float | None) -> str:
    if part is None or not whole:
        return ""
    return f"{100 * float(part) / float(whole):.0f}%"
