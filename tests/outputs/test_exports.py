"""Tests for grader/outputs/exports.py: grades.csv, Gradescope results.json and Canvas CSV
from a temporary gradebook."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest
from conftest import reconfigured

from grader.core.errors import ConfigError, UsageError
from grader.core.results import CheckResult, SubmissionResult
from grader.outputs.exports import (
    CANVAS_COLUMNS,
    GRADESCOPE_VISIBILITIES,
    export_all,
    export_canvas_csv,
    export_gradescope,
    final_score,
    write_grades_csv,
)
from grader.records.gradebook import Gradebook

SECRET_OUTPUT = "expected 0.8731, got 0.5"


def result(student: str, scores: tuple[float, float, float], *, sha: str | None = None, status: str = "graded",
           notes: list[str] | None = None, error: str | None = None) -> SubmissionResult:
    """A demo-assignment result: add_small (1, visible), add_random (2, hidden), answer (1, visible)."""
    specs = [("add_small", "q1", 1.0, "visible"), ("add_random", "q1", 2.0, "hidden"), ("answer", "q2", 1.0, "visible")]
    tests = []
    for (name, question, points, visibility), score in zip(specs, scores, strict=True):
        check_status = "passed" if score == points else "failed"
        if status == "failed":
            check_status = "skipped"
        output = SECRET_OUTPUT if visibility == "hidden" else f"{name}: {score:g} of {points:g}"
        tests.append(CheckResult(name, question, score, points, check_status, output, visibility,
                                 description=f"checks {name}"))
    return SubmissionResult("demo", "1", student, f"{student}.ipynb", sha or f"{student}-sha", status, tests,
                            error=error, notes=notes or [], duration_s=12.6, graded_at="2025-03-08T10:00:00+00:00")


@pytest.fixture
def book(tmp_path: Path):
    with Gradebook(tmp_path / "grades.db") as gb:
        gb.record(result("ana", (1.0, 2.0, 1.0)), submitted_at="2025-03-07T20:00:00+00:00", late_days=0.0,
                  penalty=0.0)
        # Ben's first attempt was better, but his second (late) one counts.
        gb.record(result("ben", (1.0, 2.0, 1.0), sha="ben-1"), submitted_at="2025-03-07T21:00:00+00:00")
        gb.record(result("ben", (1.0, 1.0, 0.0), sha="ben-2",
                         notes=["Submitted 1 day late: \u221210% (\u22120.4 points)."]),
                  submitted_at="2025-03-08T23:00:00+00:00", late_days=1.0, penalty=0.4)
        gb.record(result("cat", (0.0, 0.0, 0.0), status="failed", error="`cat.ipynb` is not a notebook: it is a PDF"))
        gb.record(result("dan", (0.0, 0.5, 0.0)), late_days=3.0, penalty=4.0)
        gb.add_override("demo", "ben", "answer", 1.0, "regrade: answer accepted", "ta")
        yield gb


def test_final_score():
    assert final_score({"score": 3.0, "penalty": 0.4}) == 2.6
    assert final_score({"score": 3.0, "penalty": None}) == 3.0
    assert final_score({"score": 1.0, "penalty": 4.0}) == 0.0


def test_grades_csv_applies_overrides_and_penalties(book, demo, tmp_path):
    path = write_grades_csv(book, demo, tmp_path / "out" / "grades.csv")
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    assert list(rows[0]) == ["student", "score", "max_score", "status", "add_small", "add_random", "answer",
                             "submitted_at", "sha256", "late_days", "penalty", "final_score"]
    got = {r["student"]: (r["score"], r["penalty"], r["final_score"], r["answer"]) for r in rows}
    assert got == {"ana": ("4", "0", "4", "1"), "ben": ("3", "0.4", "2.6", "1"), "cat": ("0", "", "0", "0"),
                   "dan": ("0.5", "4", "0", "0")}


def test_gradescope_results(book, demo, tmp_path):
    files = export_gradescope(book, demo, tmp_path / "gs")
    assert [p.parent.name for p in files] == ["ana", "ben", "cat", "dan"]
    ben = json.loads((tmp_path / "gs" / "ben" / "results.json").read_text())
    assert ben["score"] == 2.6
    assert ben["execution_time"] == 13
    assert "Submitted 1 day late" in ben["output"]
    assert [t["name"] for t in ben["tests"]] == ["add_small", "add_random", "answer"]
    by_name = {t["name"]: t for t in ben["tests"]}
    assert by_name["answer"]["score"] == 1.0 and by_name["answer"]["status"] == "passed"
    assert "Score set by an instructor: 1 (the check gave 0)" in by_name["answer"]["output"]
    assert by_name["add_random"] == {
        "name": "add_random", "score": 1.0, "max_score": 2.0, "status": "failed", "output": "",
        "output_format": "text", "tags": ["q1"], "visibility": "after_published"}
    assert by_name["add_small"]["visibility"] == "visible"
    assert by_name["add_small"]["output"] == "checks add_small\nadd_small: 1 of 1"
    for data in (json.loads(p.read_text()) for p in files):
        assert SECRET_OUTPUT not in json.dumps(data)
        assert {t["status"] for t in data["tests"]} <= {"passed", "failed"}
        assert {t["visibility"] for t in data["tests"]} <= set(GRADESCOPE_VISIBILITIES)
    assert ben["extra_data"]["overridden_checks"] == ["answer"]
    assert ben["extra_data"]["raw_score"] == 3.0 and ben["extra_data"]["penalty"] == 0.4
    cat = json.loads((tmp_path / "gs" / "cat" / "results.json").read_text())
    assert cat["score"] == 0.0 and "could not be graded: `cat.ipynb` is not a notebook" in cat["output"]
    dan = json.loads((tmp_path / "gs" / "dan" / "results.json").read_text())
    assert dan["score"] == 0.0 and "Late penalty: \u22124 points." in dan["output"]


def test_gradescope_hidden_visibility_setting(book, demo, tmp_path):
    configured = reconfigured(demo, gradescope={"hidden_visibility": "hidden"})
    export_gradescope(book, configured, tmp_path / "gs")
    ana = json.loads((tmp_path / "gs" / "ana" / "results.json").read_text())
    assert [t["visibility"] for t in ana["tests"]] == ["visible", "hidden", "visible"]
    export_gradescope(book, demo, tmp_path / "gs2", hidden_visibility="after_due_date")
    ana = json.loads((tmp_path / "gs2" / "ana" / "results.json").read_text())
    assert ana["tests"][1]["visibility"] == "after_due_date"
    with pytest.raises(ConfigError, match="not a Gradescope visibility"):
        export_gradescope(book, demo, tmp_path / "gs3", hidden_visibility="secret")
    with pytest.raises(ConfigError, match="unknown key"):  # refused when the assignment loads
        export_gradescope(book, reconfigured(demo, gradescope={"visibility": "hidden"}), tmp_path / "gs4")


def canvas_rows(path: Path) -> list[list[str]]:
    return list(csv.reader(io.StringIO(path.read_text())))


def test_canvas_csv_without_roster(book, demo, tmp_path):
    configured = reconfigured(demo, canvas={"assignment_id": 4711})
    export = export_canvas_csv(book, configured, tmp_path / "canvas.csv")
    rows = canvas_rows(export.path)
    assert rows[0] == [*CANVAS_COLUMNS, "Demo assignment (4711)"]
    assert rows[1] == ["Points Possible", "", "", "", "", "4"]
    assert rows[2:] == [["ana", "ana", "", "", "", "4"], ["ben", "ben", "", "", "", "2.6"],
                        ["cat", "cat", "", "", "", ""], ["dan", "dan", "", "", "", "0"]]
    assert export.needs_review == ["cat"] and export.unmatched == [] and not export.missing_id
    login = export_canvas_csv(book, configured, tmp_path / "login.csv", id_column="SIS Login ID")
    assert canvas_rows(login.path)[2] == ["ana", "", "", "ana", "", "4"]
    with pytest.raises(UsageError, match="id_column"):
        export_canvas_csv(book, configured, tmp_path / "x.csv", id_column="Email")


def test_canvas_csv_without_assignment_id_and_with_scaling(book, demo, tmp_path):
    scaled = reconfigured(demo, canvas={"points_possible": 10})
    export = export_canvas_csv(book, scaled, tmp_path / "canvas.csv")
    rows = canvas_rows(export.path)
    assert export.missing_id and rows[0][-1] == "Demo assignment"
    assert rows[1][-1] == "10"
    assert {r[0]: r[-1] for r in rows[2:]} == {"ana": "10", "ben": "6.5", "cat": "", "dan": "0"}
    explicit = export_canvas_csv(book, scaled, tmp_path / "c2.csv", canvas_assignment_id="99")
    assert explicit.column == "Demo assignment (99)"
    for bad in ({"points_possible": 0}, {"points_possible": "ten"}, {"id": 3}):
        with pytest.raises(ConfigError):
            export_canvas_csv(book, reconfigured(demo, canvas=bad), tmp_path / "b.csv")


def test_canvas_csv_with_roster(book, demo, tmp_path):
    roster = tmp_path / "roster.csv"
    roster.write_text(
        "\ufeffStudent,ID,SIS User ID,SIS Login ID,Section,Demo assignment (4711),Current Score\n"
        "    Points Possible,,,,,4,\n"
        "\"Smith, Ana\",111,S-1,ana,Lab A,,\n"
        "\"=HYPERLINK(\"\"http://evil\"\"),Ben\",222,S-2,ben@uni.edu,Lab B,,\n"
        "\"Doe, Dan\",dan,S-4,dd,Lab A,,\n"
        "\"Roe, Eve\",555,S-5,eve,Lab B,,\n"
        "Student without ids,,,,,,\n"
    )
    book.record(result("ben_uni.edu", (1.0, 2.0, 1.0)))
    export = export_canvas_csv(book, demo, tmp_path / "canvas.csv", roster=roster)
    rows = canvas_rows(export.path)
    body = {r[1]: r for r in rows[2:]}
    assert body["111"] == ["Smith, Ana", "111", "S-1", "ana", "Lab A", "4"]
    assert body["222"][0].startswith("'=HYPERLINK")  # a spreadsheet must not run it
    assert body["222"][-1] == "4"  # matched through the e-mail login, sanitised like intake's ids
    assert body["dan"][-1] == "0"
    assert export.written == ["ana", "ben_uni.edu", "dan"]
    assert export.unmatched == ["ben", "cat"]
    assert "555" not in body  # no grade, no row: Canvas leaves the grade alone


def test_roster_must_be_a_canvas_export(book, demo, tmp_path):
    roster = tmp_path / "roster.csv"
    roster.write_text("name,email\nAna,ana@uni.edu\n")
    with pytest.raises(UsageError, match="not a Canvas gradebook export"):
        export_canvas_csv(book, demo, tmp_path / "c.csv", roster=roster)
    with pytest.raises(UsageError, match="cannot read the roster"):
        export_canvas_csv(book, demo, tmp_path / "c.csv", roster=tmp_path / "missing.csv")


def test_export_all(book, demo, tmp_path):
    summary = export_all(book, demo, tmp_path / "export")
    assert summary.grades_csv == tmp_path / "export" / "grades.csv" and summary.grades_csv.is_file()
    assert summary.canvas.path == tmp_path / "export" / "canvas.csv" and summary.canvas.path.is_file()
    assert sorted(p.parent.name for p in summary.gradescope_files) == ["ana", "ben", "cat", "dan"]
    assert summary.gradescope_dir == tmp_path / "export" / "gradescope"


def test_empty_gradebook_exports_headers_only(tmp_path, demo):
    with Gradebook(tmp_path / "empty.db") as gb:
        summary = export_all(gb, demo, tmp_path / "export")
    assert summary.gradescope_files == []
    assert len(canvas_rows(summary.canvas.path)) == 2
    assert summary.grades_csv.read_text().startswith("student,score,")
