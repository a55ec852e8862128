"""The submission portal: students upload notebooks and get their public feedback in seconds.

One command, ``rlgrade serve``, runs a small web application (Flask, server-rendered
templates) on the same SQLite file as the gradebook, and grading worker processes that
take submissions from a queue kept in that file. TAs watch the queue, see the
gradebook, regrade and release grades. See ``docs/portal.md``.

Modules, one job each:

- :mod:`~grader.records.portal_store`: the portal's tables (people, tokens, queue, releases);
- :mod:`~grader.portal.queue_worker`: grading worker processes and their supervisor;
- :mod:`~grader.portal.deadlines`: the ``[late]`` table, by server time;
- :mod:`~grader.portal.pages`: the feedback pages of a submission (public, student, staff);
- :mod:`~grader.portal.app` (the factory), :mod:`~grader.portal.auth` (sessions, sign-in, CSRF, the route
  decorators), :mod:`~grader.portal.context` (what every handler shares) and :mod:`grader.portal.views`
  (one module per audience): the web application;
- :mod:`~grader.portal.roster`: sign-in links for students and staff;
- :mod:`~grader.portal.server` and :mod:`~grader.portal.cli`: the commands.

Importing this package loads nothing heavy: Flask is imported by the functions that need it.

May import: every stage below it; it is the top stage.
"""

from __future__ import annotations

from typing import Any

from grader.portal.context import DEFAULT_BASE_URL

__all__ = ["DEFAULT_BASE_URL", "PortalStore", "create_app", "roster_add_staff", "roster_import", "roster_list",
           "roster_reset", "serve"]


def __getattr__(name: str) -> Any:
    if name == "serve":
        from grader.portal.server import serve
        return serve
    if name == "create_app":
        from grader.core.extras import require
        require("flask", "the submission portal")
        from grader.portal.app import create_app
        return create_app
    if name == "PortalStore":
        from grader.records.portal_store import PortalStore
        return PortalStore
    if name in ("roster_import", "roster_add_staff", "roster_reset", "roster_list"):
        from grader.portal import roster
        return getattr(roster, name)
    raise AttributeError(name)
