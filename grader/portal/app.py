"""The portal's Flask application factory: security headers, errors, filters; sign-in is :mod:`grader.portal.auth`.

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
from pathlib import Path
from typing import Any

from flask import Flask, Response, g, render_template, request
from werkzeug.exceptions import HTTPException

from grader.core.errors import GraderError
from grader.portal import auth
from grader.portal.context import Portal, PortalSettings, portal
from grader.portal.views import manual as manual_views
from grader.portal.views import regrades as regrade_views
from grader.portal.views import staff as staff_views
from grader.portal.views import student as student_views
from grader.records.gradebook import Gradebook
from grader.records.portal_store import PortalStore, now_utc, parse_iso
from grader.records.scoring import format_duration

__all__ = ["PortalSettings", "create_app"]

_CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; object-src 'none'; "
        "base-uri 'none'; form-action 'self'; frame-ancestors 'none'")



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
    app.session_interface = auth.SessionInterface()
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
        from werkzeug.middleware.proxy_fix import ProxyFix  # noqa: PLC0415 - only behind a proxy

        app.wsgi_app = ProxyFix(app.wsgi_app, x_for=1, x_proto=1, x_host=1, x_prefix=1)  # type: ignore[method-assign]

    auth.install(app)
    app.after_request(_security_headers)
    app.register_error_handler(HTTPException, _http_error)
    app.register_error_handler(GraderError, _grader_error)
    app.jinja_env.filters.update(when=_when, ago=_ago, num=_num, pct=_pct)
    app.context_processor(lambda: {"user": g.get("user"), "course_title": settings.title})

    app.register_blueprint(student_views.bp)
    app.register_blueprint(staff_views.bp)
    manual_views.install(app)  # grading written answers with rubrics
    regrade_views.install(app)  # regrade requests
    app.add_url_rule("/healthz", "healthz", _healthz)
    return app


def _healthz() -> Any:
    counts = portal().store.counts()
    return {"ok": True, "queued": counts["queued"], "running": counts["running"]}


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
    if auth.wants_json(request):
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
