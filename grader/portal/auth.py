"""Who is signed in: sessions, sign-in and sign-out, CSRF, and the route decorators (as in Flask's tutorial).

- sessions are Flask's signed cookies (HttpOnly, SameSite=Lax, Secure when the request came over https,
  directly or through a trusted proxy), holding the user id and the user's *session epoch*, which every
  request compares with the database: signing out, a new token (``rlgrade roster reset``) and staff's
  "sign out everywhere" (:func:`end_sessions`) bump it, so every session of that user ends server-side,
  on every browser, and a copy of the cookie saved before is refused;
- every POST must carry the session's CSRF token (a form field or an ``X-CSRF-Token`` header), compared in
  constant time;
- :func:`signed_in` and :func:`staff_only` guard every route.
"""

from __future__ import annotations

import contextlib
import hmac
import secrets
from collections.abc import Callable
from functools import wraps
from typing import Any, TypeVar

from flask import Flask, Request, abort, g, redirect, render_template, request, session, url_for
from flask.sessions import SecureCookieSessionInterface

from grader.portal.context import portal
from grader.records.portal_store import RateLimited, User

_F = TypeVar("_F", bound=Callable[..., Any])

POLLED_ENDPOINTS = frozenset({"student.submission_status"})
"""Endpoints the pages' script asks every few hundred milliseconds: kept as cheap as possible."""
UPLOAD_ENDPOINTS = frozenset({"student.submit"})
"""Endpoints that receive a notebook: a large body from a student whose uploads for the hour are spent, or
whose checks used their CPU allowance, is refused before it is even parsed (the CSRF check would parse it)."""
EARLY_REFUSAL_BYTES = 1 << 20
"""Bodies smaller than this are cheap to parse: they go through the usual checks and messages."""


class SessionInterface(SecureCookieSessionInterface):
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


def install(app: Flask) -> None:
    """Load the user and check CSRF before every request; the sign-in routes; ``csrf_token()`` in templates."""
    app.before_request(_load_user)
    app.before_request(_refuse_spent_uploads)
    app.before_request(_check_csrf)
    app.jinja_env.globals.update(csrf_token=_csrf_token)
    app.add_url_rule("/signin", "signin", _signin, methods=["GET", "POST"])
    app.add_url_rule("/signout", "signout", _signout, methods=["POST"])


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


def _refuse_spent_uploads() -> None:
    if request.method != "POST" or request.endpoint not in UPLOAD_ENDPOINTS or \
            (request.content_length or 0) < EARLY_REFUSAL_BYTES:
        return
    user: User | None = g.get("user")
    if user is None or user.is_staff:
        return
    p = portal()
    limit = p.settings.max_per_hour
    left, freed = p.store.uploads_left(user.id, limit)
    if limit is not None and left == 0 and freed is not None:
        abort(429, description=RateLimited(limit, freed).message)
    throttled = p.checker.throttled(user.id)
    if throttled is not None:  # the student's checks used their CPU allowance: refused (and counted) unparsed
        with contextlib.suppress(RateLimited):
            attempt = p.store.begin_upload(str((request.view_args or {}).get("name", "")), user.id, max_per_hour=limit)
            p.store.refuse_upload(attempt, throttled)
        abort(429, description=throttled)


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
    # Clearing the cookie alone would leave a copy of it (a shared computer, a stolen cookie) valid for the
    # rest of its 14 days: the epoch goes up, and every session of this user ends.
    user: User | None = g.get("user")
    if user is not None:
        end_sessions(user.id)
    session.clear()
    return redirect(url_for("signin"), 303)


def end_sessions(user_id: str) -> None:
    """End every session of a user, server-side (sign-out, and staff's "sign out everywhere").

    Raises:
        UsageError: no such user.
    """
    portal().store.end_sessions(user_id)


def signed_in(view: _F) -> _F:
    """Route decorator: the user must be signed in (HTML pages redirect to sign-in, JSON answers 401)."""
    @wraps(view)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if g.get("user") is None:
            if wants_json(request):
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


def wants_json(req: Request) -> bool:
    """The client asked for JSON (an ``.json`` path or an ``Accept`` header), not a page."""
    return req.path.endswith(".json") or req.accept_mimetypes.best == "application/json"
