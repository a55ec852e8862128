"""Roster import and staff accounts: CSV parsing, links shown once, the commands as the CLI runs them."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest

from grader.core.errors import UsageError
from grader.portal.roster import import_roster, read_roster, sign_in_link
from grader.records.portal_store import PortalStore
from portal.conftest import run_portal_command


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("text", [
    "student_id,name,email\nana,Ana Ávila,ana@example.edu\nben,Ben,ben@example.edu\n",
    "\ufeffName,E-mail,Student ID\nAna Ávila,ana@example.edu,ana\nBen,ben@example.edu,ben\n",
    "ana,Ana Ávila,ana@example.edu\nben,Ben,ben@example.edu\n\n",
])
def test_roster_formats(tmp_path: Path, text: str) -> None:
    rows = read_roster(write(tmp_path / "roster.csv", text))
    assert rows == [("ana", "Ana Ávila", "ana@example.edu"), ("ben", "Ben", "ben@example.edu")]


@pytest.mark.parametrize(("text", "message"), [
    ("student_id,name,email\nana,Ana,ana@x.edu\nana,Ana again,a@x.edu\n", "line 3: the id 'ana' is the same as line 2"),
    ("student_id,name,email\nJo Smith,Jo,jo@x.edu\nJo_Smith,Jo,j@x.edu\n", "once made safe (both become 'Jo_Smith')"),
    ("student_id,name,email\n,Nobody,n@x.edu\n", "line 2: no student id"),
    ("student_id,name,email\nana,Ana,not-an-address\n", "is not an e-mail address"),
    ("student_id,name\nana,Ana\n", "no e-mail column"),
    ("", "is empty"),
])
def test_roster_errors_name_the_line(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(UsageError, match=message.replace("(", r"\(").replace(")", r"\)")):
        read_roster(write(tmp_path / "roster.csv", text))


def test_import_is_idempotent_and_tokens_work(tmp_path: Path) -> None:
    db = tmp_path / "portal.db"
    roster = write(tmp_path / "roster.csv", "id,name,email\nana,Ana,ana@x.edu\n")
    first = import_roster(db, roster, base_url="https://grader.example.edu")
    assert first[0].link == sign_in_link("https://grader.example.edu", first[0].token)
    assert first[0].link.startswith("https://grader.example.edu/signin#token=")
    again = import_roster(db, write(roster, "id,name,email\nana,Ana B,ana@y.edu\nben,Ben,ben@x.edu\n"))
    assert again[0].token is None and again[1].token  # ana keeps her token, ben gets one
    with PortalStore(db) as store:
        assert store.user_by_token(first[0].token).name == "Ana B"
        assert store.user_by_token(again[1].token).id == "ben"


def test_roster_commands(tmp_path: Path) -> None:
    db = tmp_path / "portal.db"
    roster = write(tmp_path / "roster.csv", "student_id,name,email\nana,Ana,ana@x.edu\nben,Ben,ben@x.edu\n")
    printed = run_portal_command("roster", "import", str(roster), "--db", str(db), "--url", "https://g.example.edu")
    assert printed.returncode == 0, printed.stderr
    links = [line.split("\t")[2] for line in printed.stdout.splitlines() if "\t" in line]
    assert len(links) == 2 and all(link.startswith("https://g.example.edu/signin#token=") for link in links)

    out = tmp_path / "links.csv"
    more = write(tmp_path / "more.csv", "student_id,name,email\ncal,Cal,cal@x.edu\n")
    written = run_portal_command("roster", "import", str(more), "--db", str(db), "--out", str(out))
    assert written.returncode == 0 and "token" not in written.stdout
    assert stat.S_IMODE(out.stat().st_mode) == 0o600
    assert out.read_text().splitlines()[1].startswith("cal,Cal,cal@x.edu,student,")

    staff = run_portal_command("roster", "add-staff", "Tara T", "--db", str(db))
    assert staff.returncode == 0 and "staff Tara_T: http://127.0.0.1:8000/signin#token=" in staff.stdout
    token = staff.stdout.split("#token=")[1].split()[0]
    with PortalStore(db) as store:
        assert store.user_by_token(token).is_staff
    dup = run_portal_command("roster", "add-staff", "Tara T", "--db", str(db))
    assert dup.returncode == 2 and "already someone" in dup.stderr
    reset = run_portal_command("roster", "reset", "ana", "--db", str(db))
    assert reset.returncode == 0 and "#token=" in reset.stdout
    listed = run_portal_command("roster", "list", "--db", str(db))
    assert "4 people" in listed.stdout and "#token" not in listed.stdout
    bad = run_portal_command("roster", "reset", "nobody", "--db", str(db))
    assert bad.returncode == 2 and "no one has the id" in bad.stderr
