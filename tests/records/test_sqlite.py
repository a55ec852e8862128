"""The one SQLite layer (grader/records/sqlite.py): every table of the gradebook file gets the same messages."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from grader.core.errors import GradebookError
from grader.records import portal_store
from grader.records.gradebook import Gradebook
from grader.records.portal_store import PortalStore
from grader.records.sqlite import Schema, SqliteFile


def test_the_portals_tables_get_the_gradebooks_message_for_a_full_disk(tmp_path: Path) -> None:
    with PortalStore(tmp_path / "grades.db") as store:
        store.add_user("ana", "Ana", "ana@example.edu", "student")
        conn = store.db.connection()  # this thread's connection: the one the store uses here
        pages = conn.execute("PRAGMA page_count").fetchone()[0]
        conn.execute(f"PRAGMA max_page_count = {pages}")
        with pytest.raises(GradebookError, match="is full; free some space"):
            store.enqueue("hw1", "ana", "hw1.ipynb", b"x" * 400_000, max_per_hour=None)


def test_newer_portal_tables_are_refused_with_advice(tmp_path: Path) -> None:
    db = tmp_path / "grades.db"
    PortalStore(db).close()
    with sqlite3.connect(db) as conn:
        conn.execute("UPDATE portal_meta SET value = ? WHERE key = 'schema_version'",
                     (str(portal_store.PORTAL_SCHEMA_VERSION + 1),))
    with pytest.raises(GradebookError, match=r"the portal tables in .* newer than this rlgrade understands.*upgrade"):
        PortalStore(db)


def test_a_closed_store_says_so(tmp_path: Path) -> None:
    store = PortalStore(tmp_path / "grades.db")
    store.close()
    with pytest.raises(GradebookError, match="is closed"):
        store.counts()


def test_a_schema_brings_its_tables_to_its_version_once(tmp_path: Path) -> None:
    schema = Schema("the test tables", 2, (("CREATE TABLE t_meta (key TEXT PRIMARY KEY, value TEXT)",
                                            "CREATE TABLE t (x INTEGER)"),
                                           ("ALTER TABLE t ADD COLUMN y INTEGER",)), "t_meta", "version")
    db = SqliteFile(tmp_path / "f.db")
    db.migrate(schema)
    db.migrate(schema)  # a second time is a read only
    assert db.read(schema.stored_version) == 2
    assert [r[1] for r in db.read(lambda c: c.execute("PRAGMA table_info(t)").fetchall())] == ["x", "y"]
    db.close()
    with pytest.raises(RuntimeError, match="one migration step is needed per schema version"):
        Schema("bad", 3, schema.migrations, "t_meta", "version")


def test_the_gradebook_and_its_manual_tables_share_one_file_and_one_layer(tmp_path: Path) -> None:
    with Gradebook(tmp_path / "grades.db") as book:
        tables = {r[0] for r in book.db.read(lambda c: c.execute("SELECT name FROM sqlite_master").fetchall())}
    assert {"submissions", "check_results", "overrides", "manual_answers", "manual_parts"} <= tables
