"""Manual parts graded by TAs: the assignment format, answers, shared rubrics, gradings, exports, CSV, regrades.

Fast tests on results built in process (``pending_result`` of real answers) and a real gradebook file; one
test grades a real notebook in the sandbox to check what a result holds for a written answer.
"""

from __future__ import annotations

import csv
import io
import json
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from manual_course import MODEL_ANSWER, build_manual_course, student_notebook

from grader.core.errors import ConfigError, UsageError
from grader.core.results import CheckResult, SubmissionResult
from grader.course.config import Course
from grader.manual.answers import answer_cell_ids, extract_answer, pending_result
from grader.manual.offline import export_csv, import_csv
from grader.manual.render import math_to_mathml, render_answer, render_markdown
from grader.outputs.exports import export_canvas_csv, gradescope_results, write_grades_csv
from grader.outputs.report import write_class_report
from grader.records.gradebook import Gradebook
from grader.records.manual_store import GradingConflict, ManualBook

PART = "q3_explain"


@pytest.fixture(scope="module")
def course(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_manual_course(tmp_path_factory.mktemp("manual-course") / "course")


@pytest.fixture(scope="module")
def demo(course: Path):
    return Course(course).load("demo")


def result_for(demo, course: Path, student: str, answer: str | None, *, sha: str | None = None,
               right: bool = True) -> SubmissionResult:
    """A graded result of ``demo`` with the checks' scores set by hand and the manual part from a real notebook."""
    nb = json.loads(student_notebook(course, answer, right=right))
    template = json.loads(demo.template_notebook.read_text())
    part = demo.manual_part(PART)
    score = 1.0 if right else 0.0
    tests = [CheckResult("add_small", "q1", score, 1.0, "passed" if right else "failed", "", "visible"),
             CheckResult("add_random", "q1", 2 * score, 2.0, "passed" if right else "failed", "", "hidden"),
             CheckResult("answer", "q2", 1.0, 1.0, "passed", "", "visible"),
             pending_result(part, extract_answer(nb, part, answer_cell_ids(template)))]
    return SubmissionResult("demo", "1", student, f"{student}.ipynb", sha or f"{student}-sha", "graded", tests,
                            graded_at="2025-03-08T10:00:00+00:00")


@pytest.fixture
def book(tmp_path: Path, demo, course: Path):
    with Gradebook(tmp_path / "grades.db") as gb:
        gb.record(result_for(demo, course, "ana", MODEL_ANSWER))
        gb.record(result_for(demo, course, "ben", "They are the same, I think.", right=False))
        gb.record(result_for(demo, course, "cat", None))  # left as in the template
        yield gb


def items(manual: ManualBook) -> list[int]:
    return [i.id for i in manual.rubric("demo", PART)]


# --------------------------------------------------------------------- the assignment format


def test_manual_parts_load_and_count_in_the_points(demo) -> None:
    part = demo.manual_part(PART)
    assert (part.question, part.points, part.scoring) == ("q3", 2.0, "positive")
    assert [(i.description, i.points) for i in part.rubric] == [
        ("Says that a + b = b + a for numbers", 1.0), ("Gives an example", 1.0), ("Claims it fails for floats", -1.0)]
    assert demo.max_score == 6.0 and demo.manual_points == 2.0
    assert demo.graded_names() == ["add_small", "add_random", "answer", PART]
    with pytest.raises(UsageError, match="is a manual part"):
        demo.check(PART)


@pytest.mark.parametrize(("text", "message"), [
    ('name = "add_small"', "already the name of a check"),
    ('name = "x"\nquestion = "q9"', "not declared in [[questions]]"),
    ('name = "x"\npoints = 0', "points must be > 0"),
    ('name = "x"\nscoring = "down"', 'scoring must be "positive"'),
    ('name = "x"\ncolour = 1', "unknown key(s) 'colour'"),
])
def test_bad_manual_parts_are_config_errors(tmp_path: Path, text: str, message: str) -> None:
    build_manual_course(tmp_path / "c")
    toml = tmp_path / "c" / "assignments" / "demo" / "assignment.toml"
    base = {"name": '"x"', "question": '"q3"', "points": "2"}
    for line in text.split("\n"):
        base[line.split(" = ")[0]] = line.split(" = ")[1]
    toml.write_text(toml.read_text() + "\n[[manual]]\n" + "\n".join(f"{k} = {v}" for k, v in base.items()) + "\n")
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        Course(tmp_path / "c").load("demo")


def test_a_private_rubric_adds_items_students_never_see(tmp_path: Path) -> None:
    build_manual_course(tmp_path / "c")
    (tmp_path / "c" / "reference_solutions" / "demo" / "rubrics.toml").write_text(
        '[[q3_explain]]\ndescription = "Names the answer of a hidden check"\npoints = 1\n')
    part = Course(tmp_path / "c").load("demo").manual_part(PART)
    assert [i.description for i in part.rubric][-1] == "Names the answer of a hidden check"
    (tmp_path / "c" / "reference_solutions" / "demo" / "rubrics.toml").write_text(
        '[[q9_typo]]\ndescription = "x"\npoints = 1\n')
    with pytest.raises(ConfigError, match=r"q9_typo, which assignment.toml does not declare"):
        Course(tmp_path / "c").load("demo")


def test_the_course_keeps_rubrics_that_name_answers_private() -> None:
    from grader.course.config import find_course

    for name in ("a1_math", "a3_policy_gradient"):
        assignment = find_course().load(name)
        assert assignment.manual and all(p.rubric for p in assignment.manual)
        public = (assignment.public_dir / "assignment.toml").read_text()
        assert "[[manual.rubric]]" not in public
        assert all(i.description not in public for p in assignment.manual for i in p.rubric)


def test_rubric_items_are_validated(tmp_path: Path) -> None:
    build_manual_course(tmp_path / "c")
    toml = tmp_path / "c" / "assignments" / "demo" / "assignment.toml"
    toml.write_text(toml.read_text() + '\n[[manual.rubric]]\ndescription = "huge"\npoints = 5\n')
    with pytest.raises(ConfigError, match="worth more than the part"):
        Course(tmp_path / "c").load("demo")


# --------------------------------------------------------------------- answers


def test_answer_found_by_metadata_or_by_cell_id_and_blank_detected(demo, course: Path) -> None:
    template = json.loads(demo.template_notebook.read_text())
    ids = answer_cell_ids(template)
    part = demo.manual_part(PART)
    assert ids[PART][0] == "q3-answer" and "YOUR ANSWER HERE" in ids[PART][1]
    nb = json.loads(student_notebook(course, "My answer"))
    found = extract_answer(nb, part, ids)
    assert found.found and not found.blank and found.cells[0]["source"] == "My answer"
    # The student's editor dropped the metadata: the cell id still finds it.
    for cell in nb["cells"]:
        cell.get("metadata", {}).pop("rlgrade", None)
    assert extract_answer(nb, part, ids).cells[0]["source"] == "My answer"
    assert extract_answer(json.loads(student_notebook(course, None)), part, ids).blank
    nb["cells"] = [c for c in nb["cells"] if c.get("id") != "q3-answer"]
    missing = extract_answer(nb, part, ids)
    assert not missing.found and "No answer cell" in missing.notes[0]
    assert "No answer found" in pending_result(part, missing).output


def test_answer_hash_covers_what_was_written_not_outputs(demo) -> None:
    part = demo.manual_part(PART)
    cell = {"cell_type": "code", "source": "print(1)", "metadata": {"rlgrade": {"manual": PART}},
            "outputs": [{"output_type": "stream", "name": "stdout", "text": "1\n"}]}
    a = extract_answer({"cells": [cell]}, part)
    b = extract_answer({"cells": [{**cell, "outputs": []}]}, part)
    c = extract_answer({"cells": [{**cell, "source": "print(2)"}]}, part)
    assert a.sha256 == b.sha256 != c.sha256
    assert a.cells[0]["outputs"] == [{"output_type": "stream", "name": "stdout", "text": "1\n"}]
    huge = extract_answer({"cells": [{**cell, "source": "x" * 200_000}]}, part)
    assert len(huge.cells[0]["source"]) < 60_000 and "more characters not kept" in huge.cells[0]["source"]


def test_rendering_is_safe_for_hostile_answers() -> None:
    page = render_markdown("<script>alert(1)</script> <img src=x onerror=alert(1)> [a](javascript:alert(1)) "
                           "![t](http://evil.example/track.png) $\\text{<b onclick=x>y</b>}$ **ok**")
    assert "<script" not in page and "<img" not in page and "<b " not in page and "onclick" not in page
    assert "&lt;img src=x onerror=alert(1)&gt;" in page  # shown as the text it is
    assert 'href="javascript' not in page and "evil.example" not in page
    assert "<strong>ok</strong>" in page and "[image not shown: t]" in page
    assert math_to_mathml(r"\frac{1}{1-\gamma}").startswith('<math xmlns="http://www.w3.org/1998/Math/MathML"')
    assert "math-source" in math_to_mathml(r"\frac{1}{")  # LaTeX it cannot parse is shown as code
    png = "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNk+M9QDwADhgGAWjR9awAAAABJRU5ErkJggg=="
    cell = {"cell_type": "markdown", "source": "![photo](attachment:p.png)",
            "attachments": {"p.png": {"image/png": png}}}
    assert 'src="data:image/png;base64,' in render_answer({"found": True, "cells": [cell]})
    fake = {"cell_type": "code", "source": "x", "outputs": [{"output_type": "display_data",
                                                              "data": {"image/png": "PHN2Zz4="}}]}
    assert "not valid PNG" in render_answer({"found": True, "cells": [fake]})


# --------------------------------------------------------------------- rubrics, gradings, scores


def test_pending_until_graded_and_an_item_change_rescores_every_answer(book: Gradebook, demo) -> None:
    manual = ManualBook(book)
    manual.ensure(demo)
    grades = {g["student"]: g for g in book.effective_scores("demo")}
    assert grades["ana"]["pending"] == 2.0 and grades["ana"]["score"] == 4.0
    assert grades["ana"]["manual"][PART] == {"score": None, "pending": True, "grader": None, "graded_at": None}
    says, example, wrong = items(manual)
    rows = {r.student: r for r in manual.answers("demo", PART)}
    assert rows["cat"].blank and not rows["ana"].blank
    manual.save("demo", PART, "ana", answer_sha256=rows["ana"].answer_sha256, item_ids=[says, example],
                adjustment=0, comment="Clear.", grader="tara", expected_version=0)
    manual.save("demo", PART, "ben", answer_sha256=rows["ben"].answer_sha256, item_ids=[says, wrong],
                adjustment=0.5, comment="", grader="tom", expected_version=0)
    grades = {g["student"]: g for g in book.effective_scores("demo")}
    assert (grades["ana"]["checks"][PART], grades["ana"]["pending"], grades["ana"]["score"]) == (2.0, 0.0, 6.0)
    assert grades["ana"]["manual"][PART]["grader"] == "tara"
    assert grades["ben"]["checks"][PART] == 0.5  # 1 - 1 + 0.5
    assert manual.change_item(says, author="tara", points=0.5) == 2
    grades = {g["student"]: g for g in book.effective_scores("demo")}
    assert (grades["ana"]["checks"][PART], grades["ben"]["checks"][PART]) == (1.5, 0.0)  # ben: 0.5 - 1 + 0.5 = 0
    assert manual.delete_item(example, author="tom") == 1
    assert {g["student"]: g["checks"][PART] for g in book.effective_scores("demo")}["ana"] == 0.5
    history = manual.history("demo", PART)
    assert [(h.action, h.author, h.affected) for h in history][-2:] == [("changed", "tara", 2), ("deleted", "tom", 1)]
    assert (history[-2].old_points, history[-2].new_points) == (1.0, 0.5)
    assert manual.item_usage("demo", PART) == {says: 2, wrong: 1}


def test_negative_scoring_starts_from_full_points(book: Gradebook, demo) -> None:
    manual = ManualBook(book)
    manual.ensure(demo)
    book.write_transaction(lambda c: c.execute("UPDATE manual_parts SET scoring = 'negative'"))
    row = manual.answer_row("demo", PART, "ana")
    manual.save("demo", PART, "ana", answer_sha256=row.answer_sha256, item_ids=[items(manual)[2]], adjustment=0,
                comment="", grader="tara", expected_version=0)
    assert manual.answer_row("demo", PART, "ana").score == 1.0  # 2 - 1


def test_claims_keep_two_tas_apart_and_versions_refuse_a_stale_save(book: Gradebook, demo) -> None:
    clock = [datetime(2025, 3, 9, 9, 0, tzinfo=UTC)]
    manual = ManualBook(book, clock=lambda: clock[0])
    manual.ensure(demo)
    first = manual.next_answer("demo", PART, "tara")
    second = manual.next_answer("demo", PART, "tom")
    third = manual.next_answer("demo", PART, "tim")
    assert len({first, second, third}) == 3 and manual.next_answer("demo", PART, "una") is None
    assert manual.claim("demo", PART, first, "tom") == "tara"
    assert manual.next_answer("demo", PART, "tara") == first  # one's own claim is no obstacle
    clock[0] += timedelta(minutes=11)  # claims expire
    assert manual.claim("demo", PART, first, "tom") is None
    row = manual.answer_row("demo", PART, first)
    saved = manual.save("demo", PART, first, answer_sha256=row.answer_sha256, item_ids=[], adjustment=1,
                        comment="tom's", grader="tom", expected_version=0)
    assert saved.version == 1
    with pytest.raises(GradingConflict, match="tom saved a grading") as caught:
        manual.save("demo", PART, first, answer_sha256=row.answer_sha256, item_ids=[items(manual)[0]], adjustment=0,
                    comment="tara's", grader="tara", expected_version=0)
    assert caught.value.current.comment == "tom's"
    assert manual.grading("demo", PART, first).comment == "tom's"
    assert manual.save("demo", PART, first, answer_sha256=row.answer_sha256, item_ids=[], adjustment=2,
                       comment="both", grader="tara", expected_version=1).version == 2
    assert [e["grader"] for e in manual.grading_log("demo", PART, first)] == ["tom", "tara"]


def test_a_changed_answer_waits_for_a_ta_again_an_unchanged_one_keeps_its_grade(book: Gradebook, demo,
                                                                                  course: Path) -> None:
    manual = ManualBook(book)
    manual.ensure(demo)
    for who in ("ana", "ben"):
        row = manual.answer_row("demo", PART, who)
        manual.save("demo", PART, who, answer_sha256=row.answer_sha256, item_ids=items(manual)[:2], adjustment=0,
                    comment="", grader="tara", expected_version=0)
    # Ana fixes nothing in her written answer but resubmits (new file); Ben rewrites his answer.
    book.record(result_for(demo, course, "ana", MODEL_ANSWER, sha="ana-2"), submitted_at="2030-01-01T00:00:00+00:00")
    book.record(result_for(demo, course, "ben", "Addition commutes.", sha="ben-2"),
                submitted_at="2030-01-01T00:00:00+00:00")
    grades = {g["student"]: g for g in book.effective_scores("demo")}
    assert (grades["ana"]["checks"][PART], grades["ana"]["pending"]) == (2.0, 0.0)
    assert (grades["ben"]["checks"][PART], grades["ben"]["pending"]) == (0.0, 2.0)
    assert manual.answer_row("demo", PART, "ben").status == "changed"
    with pytest.raises(GradingConflict, match="not the one you graded"):
        old = manual.grading("demo", PART, "ben")
        manual.save("demo", PART, "ben", answer_sha256=old.answer_sha256, item_ids=[], adjustment=0, comment="",
                    grader="tom", expected_version=1)


# --------------------------------------------------------------------- downstream


def test_exports_show_manual_scores_and_what_is_pending(book: Gradebook, demo, tmp_path: Path) -> None:
    manual = ManualBook(book)
    manual.ensure(demo)
    row = manual.answer_row("demo", PART, "ana")
    manual.save("demo", PART, "ana", answer_sha256=row.answer_sha256, item_ids=items(manual)[:1], adjustment=0,
                comment="Say more.", grader="tara", expected_version=0)
    rows = {r["student"]: r for r in csv.DictReader(io.StringIO(write_grades_csv(book, demo, tmp_path / "g.csv")
                                                                 .read_text()))}
    assert (rows["ana"][PART], rows["ana"]["pending_points"], rows["ana"]["final_score"]) == ("1", "0", "5")
    assert (rows["ben"][PART], rows["ben"]["pending_points"]) == ("", "2")
    grade = next(g for g in book.effective_scores("demo") if g["student"] == "ana")
    data = gradescope_results(book.result("demo", "ana"), grade, manual=manual.feedback("demo", "ana"))
    test = next(t for t in data["tests"] if t["name"] == PART)
    assert test["score"] == 1.0 and "+1  Says that a + b = b + a" in test["output"]
    assert "Comment: Say more." in test["output"] and data["score"] == 5.0
    ben = next(g for g in book.effective_scores("demo") if g["student"] == "ben")
    assert "waiting for a TA" in next(t for t in gradescope_results(book.result("demo", "ben"), ben)["tests"]
                                      if t["name"] == PART)["output"]
    canvas = export_canvas_csv(book, demo, tmp_path / "canvas.csv")
    assert canvas.manual_pending == ["ben", "cat"]
    cells = {r[0]: r[5] for r in csv.reader(io.StringIO((tmp_path / "canvas.csv").read_text()))}
    assert (cells["ana"], cells["ben"]) == ("5", "")
    page = write_class_report(book, demo, tmp_path).read_text()
    assert "Written answers, graded by TAs" in page and "1 of 3 graded" in page
    assert "Says that a + b = b + a for numbers" in page and "100%" in page


def test_offline_csv_round_trip_never_overwrites(book: Gradebook, demo, tmp_path: Path) -> None:
    manual = ManualBook(book)
    path = tmp_path / "manual.csv"
    assert export_csv(manual, demo, path) == 3
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    columns = list(rows[0])
    item_columns = [c for c in columns if c.startswith("[")]
    assert len(item_columns) == 3 and item_columns[0].endswith("Says that a + b = b + a for numbers (+1)")
    assert next(r for r in rows if r["student"] == "ana")["answer"] == MODEL_ANSWER
    for r in rows:
        r[item_columns[0]] = "x"
        if r["student"] == "ben":
            r["comment"] = "=HYPERLINK(1)"
    # Meanwhile a TA grades ana in the portal.
    row = manual.answer_row("demo", PART, "ana")
    manual.save("demo", PART, "ana", answer_sha256=row.answer_sha256, item_ids=[], adjustment=0, comment="portal",
                grader="tom", expected_version=0)
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    path.write_text(out.getvalue())
    report = import_csv(manual, demo, path, grader="tara")
    assert report.saved == 2 and len(report.skipped) == 1
    assert "tom saved a grading after the export" in report.skipped[0]
    assert manual.grading("demo", PART, "ana").comment == "portal"
    assert manual.grading("demo", PART, "ben").comment == "=HYPERLINK(1)"
    assert import_csv(manual, demo, path, grader="tara").unchanged == 2  # ben and cat again: nothing to save
    assert import_csv(manual, demo, path, grader="tara", force=True).saved >= 1
    assert manual.grading("demo", PART, "ana").grader == "tara"


def test_regrade_requests_accept_as_override_or_decline_with_a_reply(book: Gradebook, demo) -> None:
    manual = ManualBook(book)
    request = manual.request_regrade("demo", "ben", PART, "I did explain it.")
    assert request.target_kind == "manual" and request.state == "open"
    with pytest.raises(UsageError, match="already asked"):
        manual.request_regrade("demo", "ben", PART, "again")
    with pytest.raises(UsageError, match="no check or written part"):
        manual.request_regrade("demo", "ben", "q9", "?")
    with pytest.raises(UsageError, match="in a few words"):
        manual.request_regrade("demo", "ben", "add_small", "  ")
    accepted = manual.accept(request.id, 1.5, "Fair point.", "tara")
    assert (accepted.state, accepted.old_score, accepted.new_score) == ("accepted", 0.0, 1.5)
    [override] = book.overrides("demo", "ben")
    assert override.reason == f"regrade request #{request.id}: I did explain it." and override.author == "tara"
    ben = next(g for g in book.effective_scores("demo") if g["student"] == "ben")
    assert (ben["checks"][PART], ben["pending"]) == (1.5, 0.0)
    other = manual.request_regrade("demo", "ben", "add_small", "add is right")
    with pytest.raises(UsageError, match="reply"):
        manual.decline(other.id, " ", "tara")
    assert manual.decline(other.id, "It returns a - b.", "tara").reply == "It returns a - b."
    with pytest.raises(UsageError, match="already declined"):
        manual.accept(other.id, 1, "", "tom")
    with pytest.raises(Exception, match="outside"):
        manual.accept(manual.request_regrade("demo", "ana", "answer", "x").id, 7, "", "tara")
    assert manual.requests(state="open")[0].student == "ana"  # a refused override leaves the request open


# --------------------------------------------------------------------- a real grading, the CLI


def test_grading_a_notebook_records_the_written_answer_as_pending(course: Path, demo, tmp_path: Path) -> None:
    from grader.engine.grading import AssignmentGrader
    from grader.sandbox.host import probe_isolation

    if not probe_isolation().full:
        pytest.skip(probe_isolation().reason or "no sandbox isolation here")
    path = tmp_path / "ana.ipynb"
    path.write_bytes(student_notebook(course, "Because $a+b=b+a$."))
    with AssignmentGrader(demo) as grader:
        result = grader.grade_file(path, "ana")
    manual = [t for t in result.tests if t.manual]
    assert [(t.name, t.status, t.score, t.max_score) for t in manual] == [(PART, "pending", 0.0, 2.0)]
    assert manual[0].details["answer"]["cells"][0]["source"] == "Because $a+b=b+a$."
    assert result.score == 4.0 and result.max_score == 6.0 and result.pending_points == 2.0
    assert result.to_json()["pending_points"] == 2.0


def test_cli_manual_status_export_import(book: Gradebook, demo, course: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    from grader.cli import main

    db = str(book.path)
    book.close()
    assert main(["--course", str(course), "manual", "status", "demo", "--db", db]) == 0
    assert "q3_explain" in capsys.readouterr().out
    out = tmp_path / "m.csv"
    assert main(["manual", "export", "demo", "--db", db, "--out", str(out), "--course", str(course)]) == 0
    text = out.read_text().replace(",0,", ",0,", 1)
    rows = list(csv.reader(io.StringIO(text)))
    rows[1][5] = "x"  # the first rubric item of the first answer
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    out.write_text(buffer.getvalue())
    assert main(["manual", "import", "demo", str(out), "--db", db, "--grader", "tara", "--course", str(course),
                 "--out", str(tmp_path)]) == 0
    assert "Imported 1 grading(s)" in capsys.readouterr().out
    assert next(csv.DictReader(io.StringIO((tmp_path / "grades.csv").read_text())))[PART] == "1"
    assert main(["manual", "rubric", "demo", "--db", db, "--course", str(course)]) == 0
    assert "Gives an example" in capsys.readouterr().out
    assert main(["manual", "status", "demo", "--db", str(tmp_path / "none.db"), "--course", str(course)]) != 0
