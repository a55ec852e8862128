"""The portal's commands, ready for ``grader.cli``: ``rlgrade serve`` and ``rlgrade roster ...``.

Argument parsing only; each command calls one function of :mod:`grader.portal`.
``grader.cli.build_parser`` adds them with ``add_parsers(sub)``; until then
``python -m grader.portal serve ...`` runs the same commands.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_parsers", "cmd_roster", "cmd_serve"]

_URL_HELP = "the portal's public address, for the sign-in links (default http://127.0.0.1:8000)"


def cmd_serve(args: argparse.Namespace) -> int:
    from grader.portal.server import serve  # noqa: PLC0415 - Flask and the server load only for `rlgrade serve`

    return serve(getattr(args, "course", None), Path(args.db), host=args.host, port=args.port, files_dir=args.files,
                 max_per_hour=args.max_per_hour, max_upload_mb=args.max_upload_mb, workers=args.workers,
                 behind_proxy=args.behind_proxy, require_isolation=not args.allow_weak_sandbox, title=args.title)


def cmd_roster(args: argparse.Namespace) -> int:
    from grader.portal import roster  # noqa: PLC0415 - as above: every other command starts without them

    db = Path(args.db)
    if args.roster_command == "import":
        return roster.roster_import(db, Path(args.csv), base_url=args.url, out=Path(args.out) if args.out else None)
    if args.roster_command == "add-staff":
        return roster.roster_add_staff(db, args.name, email=args.email, user_id=args.id, base_url=args.url)
    if args.roster_command == "reset":
        return roster.roster_reset(db, args.id, base_url=args.url)
    if args.roster_command == "sign-out":
        return roster.roster_sign_out(db, args.id)
    return roster.roster_list(db)


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``serve`` and ``roster`` to the ``rlgrade`` command's subparsers."""
    from grader.portal.context import DEFAULT_BASE_URL  # noqa: PLC0415 - the student's bundle has no portal

    p = sub.add_parser("serve", help="run the submission portal: web pages for students and TAs, and grading workers")
    # SUPPRESS: `rlgrade --course DIR serve` and `rlgrade serve --course DIR` both work. The main
    # parser's subcommands already carry --course; a standalone parser (python -m grader.portal) does not.
    if not any("--course" in a.option_strings for a in p._actions):
        p.add_argument("--course", default=argparse.SUPPRESS, help="course directory")
    p.add_argument("--db", default="portal.db", help="gradebook file, created if missing (default portal.db)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 picks a free one)")
    p.add_argument("--files", help="folder for feedback pages and reports (default: DB-files/ beside the database)")
    p.add_argument("--max-per-hour", type=int, default=6, metavar="N",
                   help="uploads per student per hour (default 6; 0: no limit)")
    p.add_argument("--max-upload-mb", type=float, default=20.0, metavar="MB", help="largest notebook (default 20)")
    p.add_argument("--workers", type=int, default=None,
                   help="grading worker processes (default: one per core, fewer if memory is short)")
    p.add_argument("--behind-proxy", action="store_true",
                   help="trust X-Forwarded-For/-Proto/-Host from one reverse proxy (nginx with TLS)")
    p.add_argument("--title", help="course name shown on every page (default: [course] title of course.toml, "
                                   "else the course folder's name)")
    p.add_argument("--allow-weak-sandbox", action="store_true",
                   help="grade even where namespaces are unavailable (only for trusted notebooks)")
    p.set_defaults(func=cmd_serve)

    r = sub.add_parser("roster", help="who can sign in to the portal: import students, add staff, reset links, "
                                      "sign people out")
    actions = r.add_subparsers(dest="roster_command", metavar="ACTION")
    actions.required = True
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--db", default="portal.db", help="gradebook file of the portal (default portal.db)")
    # Accepted after every command, as everywhere (`rlgrade roster import roster.csv --course DIR`); roster
    # commands only touch the database.
    common.add_argument("--course", default=argparse.SUPPRESS, help="course directory")
    with_url = argparse.ArgumentParser(add_help=False)
    with_url.add_argument("--url", default=DEFAULT_BASE_URL, help=_URL_HELP)

    a = actions.add_parser("import", parents=[common, with_url],
                           help="add the students of a CSV (student id, name, e-mail); print their sign-in links")
    a.add_argument("csv", help="roster file")
    a.add_argument("--out", help="write the new links to this CSV file (mode 0600) instead of printing them")
    a = actions.add_parser("add-staff", parents=[common, with_url], help="add a TA or instructor; print their link")
    a.add_argument("name")
    a.add_argument("--email", default="")
    a.add_argument("--id", help="their id (default: made from the name)")
    a = actions.add_parser("reset", parents=[common, with_url], help="issue a new sign-in link (the old one stops)")
    a.add_argument("id")
    a = actions.add_parser("sign-out", parents=[common],
                           help="sign someone out everywhere: end all their sessions (their link keeps working)")
    a.add_argument("id")
    actions.add_parser("list", parents=[common], help="everyone who can sign in")
    r.set_defaults(func=cmd_roster)
