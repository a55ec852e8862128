"""Who can sign in: students from a roster CSV, staff by name, each with a sign-in link shown once.

A roster is a CSV file with the columns *student id*, *name* and *e-mail*,
with a header row (``student_id,name,email``; ``id``, ``student``,
``e-mail``, ``mail`` and an LMS's ``SIS User ID`` are understood too) or
without one (then in that order). Ids are made safe the way the grader makes
all student ids (:func:`grader.course.notebook.sanitize_student_id`), so the
portal's ids are the gradebook's.

Importing is idempotent: a student already in the database keeps their
token (their name and e-mail are updated); only new students get one. A lost
link is replaced with :func:`reset_token`, which also ends the old link's sessions;
:func:`sign_out_everywhere` ends someone's sessions and keeps their link.

>>> sign_in_link("https://grader.example.edu/", "abc")
'https://grader.example.edu/signin#token=abc'
"""

from __future__ import annotations

import csv
import io
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from grader.core.errors import UsageError
from grader.course.notebook import sanitize_student_id
from grader.course.roster import read_roster
from grader.portal.context import DEFAULT_BASE_URL
from grader.records.portal_store import PortalStore

__all__ = ["DEFAULT_BASE_URL", "Issued", "add_staff", "import_roster", "read_roster", "reset_token",
           "roster_add_staff", "roster_import", "roster_list", "roster_reset", "roster_sign_out", "sign_in_link",
           "sign_out_everywhere"]

@dataclass(frozen=True)
class Issued:
    """One person after an import or a reset, with their new sign-in link if one was issued."""

    id: str
    name: str
    email: str
    role: str
    token: str | None
    """The token itself: shown now, never again (only its hash is stored). ``None``: they keep their old one."""
    link: str | None


def sign_in_link(base_url: str, token: str) -> str:
    """The link to send someone. The token is in the fragment (after ``#``), which browsers never send to servers."""
    return f"{base_url.rstrip('/')}/signin#token={token}"


def import_roster(db_path: Path, csv_path: Path, *, base_url: str = DEFAULT_BASE_URL) -> list[Issued]:
    """Create (or update) the roster's students in one transaction; new students get a link."""
    rows = read_roster(csv_path)
    with PortalStore(db_path) as store:
        tokens = store.import_students(rows)
    return [Issued(sid, name, email, "student", tokens[sid], sign_in_link(base_url, t) if (t := tokens[sid]) else None)
            for sid, name, email in rows]


def add_staff(db_path: Path, name: str, *, email: str = "", user_id: str | None = None,
              base_url: str = DEFAULT_BASE_URL) -> Issued:
    """Create a member of staff (TA or instructor) and return their sign-in link.

    Raises:
        UsageError: the id (by default made from the name) is taken.
    """
    if not name.strip():
        raise UsageError("a member of staff needs a name")
    uid = sanitize_student_id(user_id or name)
    with PortalStore(db_path) as store:
        token = store.add_user(uid, name.strip(), email.strip(), "staff")
    return Issued(uid, name.strip(), email.strip(), "staff", token, sign_in_link(base_url, token))


def reset_token(db_path: Path, user_id: str, *, base_url: str = DEFAULT_BASE_URL) -> Issued:
    """Give someone a new sign-in link; the old link and its sessions stop working."""
    with PortalStore(db_path) as store:
        token = store.reset_token(user_id)
        user = store.user(user_id)
    if user is None:
        raise UsageError(f"no one has the id {user_id!r}")
    return Issued(user.id, user.name, user.email, user.role, token, sign_in_link(base_url, token))


def sign_out_everywhere(db_path: Path, user_id: str) -> None:
    """End every session of someone, on every browser; their sign-in link keeps working.

    Raises:
        UsageError: no such person.
    """
    with PortalStore(db_path) as store:
        store.end_sessions(user_id)


def write_links(issued: list[Issued], out: Path) -> int:
    """Write the new links as CSV (``id,name,email,role,token,link``), readable by the owner only; return how many."""
    new = [i for i in issued if i.token]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["id", "name", "email", "role", "token", "link"])
    for i in new:
        writer.writerow([i.id, i.name, i.email, i.role, i.token, i.link])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    # Created 0600 from the start: the file holds live credentials.
    fd = os.open(out, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(buffer.getvalue())
    os.chmod(out, 0o600)
    return len(new)


# --------------------------------------------------------------------- what the CLI commands print


def roster_import(db_path: Path, csv_path: Path, *, base_url: str = DEFAULT_BASE_URL, out: Path | None = None,
                  stream: TextIO | None = None) -> int:
    """``rlgrade roster import``: import, then print (or write to ``out``) one link per new student; exit status."""
    stream = stream or sys.stdout
    issued = import_roster(db_path, csv_path, base_url=base_url)
    kept = [i for i in issued if not i.token]
    if out is not None and len(kept) == len(issued):
        print(f"No new students, so {out} was not written.", file=stream)
    elif out is not None:
        n = write_links(issued, out)
        print(f"{n} new student(s): their sign-in links are in {out} (readable by you only). "
              "They are shown once: keep that file safe, send each student their own link, then delete it.",
              file=stream)
    else:
        for i in issued:
            if i.token:
                print(f"{i.id}\t{i.email}\t{i.link}", file=stream)
        new = len(issued) - len(kept)
        print(f"{new} new student(s) above, with their sign-in links (shown once: send each student their own).",
              file=stream)
    if kept:
        print(f"{len(kept)} student(s) were already in the portal and keep their links "
              "(`rlgrade roster reset ID` issues a new one).", file=stream)
    return 0


def roster_add_staff(db_path: Path, name: str, *, email: str = "", user_id: str | None = None,
                     base_url: str = DEFAULT_BASE_URL, stream: TextIO | None = None) -> int:
    """``rlgrade roster add-staff``: create a TA or instructor and print their sign-in link; exit status."""
    stream = stream or sys.stdout
    issued = add_staff(db_path, name, email=email, user_id=user_id, base_url=base_url)
    print(f"staff {issued.id}: {issued.link}", file=stream)
    print("This link is shown once; it signs in with staff rights: keep it private.", file=stream)
    return 0


def roster_reset(db_path: Path, user_id: str, *, base_url: str = DEFAULT_BASE_URL, stream: TextIO | None = None) -> int:
    """``rlgrade roster reset``: a new link for someone (the old one stops working); exit status."""
    stream = stream or sys.stdout
    issued = reset_token(db_path, user_id, base_url=base_url)
    print(f"{issued.role} {issued.id}: {issued.link}", file=stream)
    print("The previous link no longer works; sessions signed in with it have ended.", file=stream)
    return 0


def roster_sign_out(db_path: Path, user_id: str, *, stream: TextIO | None = None) -> int:
    """``rlgrade roster sign-out``: end every session of someone (their link keeps working); exit status."""
    stream = stream or sys.stdout
    sign_out_everywhere(db_path, user_id)
    print(f"{user_id} is signed out everywhere: every browser signed in as them must sign in again. Their link "
          "still works; if it may be in the wrong hands, issue a new one with `rlgrade roster reset`.", file=stream)
    return 0


def roster_list(db_path: Path, *, stream: TextIO | None = None) -> int:
    """``rlgrade roster list``: everyone who can sign in (never their tokens); exit status."""
    stream = stream or sys.stdout
    with PortalStore(db_path) as store:
        people = store.users()
    for u in people:
        seen = f"last signed in {u.last_login_at}" if u.last_login_at else "never signed in"
        print(f"{u.id}\t{u.role}\t{u.name}\t{u.email}\t{seen}", file=stream)
    print(f"{len(people)} people", file=stream)
    return 0
