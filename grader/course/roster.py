"""A course's roster CSV: who the students are (id, name, e-mail), as the portal and per-student releases read it.

A roster has the columns *student id*, *name* and *e-mail*, with a header row (``student_id,name,email``;
``id``, ``student``, ``e-mail``, ``mail`` and an LMS's ``SIS User ID`` are understood too) or without one
(then in that order). Ids are made safe the way the grader makes all student ids
(:func:`grader.course.notebook.sanitize_student_id`), so the portal's ids are the gradebook's.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from grader.core.errors import UsageError
from grader.course.notebook import sanitize_student_id

_ID_HEADERS = {"student id", "student_id", "studentid", "id", "student", "sis user id", "sis_user_id", "login",
               "login id", "username", "user"}
_NAME_HEADERS = {"name", "full name", "full_name", "student name", "display name"}
_EMAIL_HEADERS = {"email", "e-mail", "e_mail", "mail", "email address", "e-mail address"}




def read_roster(path: Path) -> list[tuple[str, str, str]]:
    """Parse a roster CSV into ``(id, name, email)`` triples (see the module docstring).

    Raises:
        UsageError: the file cannot be read, a row has no id, two rows have the same id
            (after sanitising), or an e-mail address has no ``@``; the message names the line.
    """
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read the roster {path}: {exc}") from None
    rows = [r for r in csv.reader(io.StringIO(text)) if any(cell.strip() for cell in r)]
    if not rows:
        raise UsageError(f"the roster {path} is empty; it needs the columns student id, name and e-mail")
    header = [cell.strip().lower() for cell in rows[0]]
    columns = (0, 1, 2)
    start = 0
    if any(h in _ID_HEADERS for h in header):
        def find(names: set[str], what: str) -> int:
            for i, h in enumerate(header):
                if h in names:
                    return i
            raise UsageError(f"the roster {path} has no {what} column (its header is: {', '.join(rows[0])})")

        columns = (find(_ID_HEADERS, "student id"), find(_NAME_HEADERS, "name"), find(_EMAIL_HEADERS, "e-mail"))
        start = 1
    out: list[tuple[str, str, str]] = []
    seen: dict[str, tuple[int, str]] = {}
    for number, row in enumerate(rows[start:], start=start + 1):
        cells = [row[i].strip() if i < len(row) else "" for i in columns]
        raw_id, name, email = cells
        if not raw_id:
            raise UsageError(f"{path}, line {number}: no student id")
        sid = sanitize_student_id(raw_id)
        if sid in seen:
            line, first = seen[sid]
            same = f"the same as line {line}'s" if first == raw_id else \
                f"the same as line {line}'s ({first!r}) once made safe (both become {sid!r})"
            raise UsageError(f"{path}, line {number}: the id {raw_id!r} is {same}; every student needs their own id")
        if email and "@" not in email:
            raise UsageError(f"{path}, line {number}: {email!r} is not an e-mail address")
        seen[sid] = (number, raw_id)
        out.append((sid, name or sid, email))
    if not out:
        raise UsageError(f"the roster {path} has a header but no students")
    return out
