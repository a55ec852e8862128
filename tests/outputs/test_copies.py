"""Copying through per-student parameters (``grader.outputs.copies``) and the class report's section on it.

The unit tests use the small ``vary`` course of ``test_parameters``; the last test is the issue's end-to-end
case on ``a1_math``: two students, two sets of parameters, each full marks on their own notebook; a third
student handing in the first one's notebook loses the points that depend on the numbers and is flagged, in
the result and in the class report; regrading changes nothing.
"""

from __future__ import annotations

import json
from pathlib import Path

import nbformat
import pytest
from vary_course import build_vary_course

from grader.core.results import SubmissionResult
from grader.course.config import Course
from grader.course.parameters import ParameterSource
from grader.outputs.copies import ClassParameters, class_parameters

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def vary(tmp_path_factory: pytest.TempPathFactory):
    return build_vary_course(tmp_path_factory.mktemp("copies") / "course").load("vary")


def record(assignment, student: str, *, data_of: str | None = None, answer: float | None = None) -> dict:
    """A result's ``parameters`` record: data cells rendered for ``data_of`` (default: own), ``ANSWER``."""
    from grader.course.per_student import rendered_fingerprint

    source = ParameterSource(assignment)
    template = nbformat.read(assignment.template_notebook, as_version=4)
    held = source.draw(data_of or student)
    return {"data_cells": "own" if data_of in (None, student) else "edited",
            "data_fingerprint": rendered_fingerprint(template, held),
            "answers": {"ANSWER": 3 * held["x"] if answer is None else answer}}


def test_own_numbers_match_nobody(vary) -> None:
    known = class_parameters(vary, ["alice", "bob", "carol"])
    assert known.matches("alice", record(vary, "alice")) == []
    assert known.matches("alice", None) == []
    # A wrong answer that is nobody's either.
    assert known.matches("alice", record(vary, "alice", answer=-1.0)) == []


def test_data_cells_and_answers_of_another_student_are_found(vary) -> None:
    known = class_parameters(vary, ["alice", "bob", "carol"])
    (match,) = known.matches("bob", record(vary, "bob", data_of="alice"))
    assert (match.student, match.other, match.evidence) == ("bob", "alice", ("data cells", "ANSWER"))
    alice_answer = 3 * ParameterSource(vary).draw("alice")["x"]
    (match,) = known.matches("carol", record(vary, "carol", answer=alice_answer + 1e-9))
    assert (match.other, match.evidence) == ("alice", ("ANSWER",))
    # A classmate met only now (not in the list given) is known from then on.
    dave = 3 * ParameterSource(vary).draw("dave")["x"]
    known.add("dave")
    assert [m.other for m in known.matches("carol", record(vary, "carol", answer=dave))] == ["dave"]


def test_an_answer_many_students_share_is_not_evidence(vary) -> None:
    source = ParameterSource(vary)
    students = [f"s{i}" for i in range(40)]
    value = 3 * source.draw("s0")["x"]
    holders = [s for s in students if 3 * source.draw(s)["x"] == value]
    known = ClassParameters(source, nbformat.read(vary.template_notebook, as_version=4), students, max_holders=0)
    assert known.matches("t", {"answers": {"ANSWER": value}}) == []
    assert holders == ["s0"]


class _FewValues:
    """A stand-in parameter source whose answer ``steps`` takes only 10 values (like a number of steps)."""

    def draw(self, student: str):
        from grader.course.parameters import Parameters

        n = int(student[1:])
        return Parameters({"n": n}, student=student)

    def expected_answers(self, parameters) -> dict:
        return {"steps": parameters["n"] % 10, "value": 0.5 + parameters["n"]}


def test_a_common_value_alone_is_not_evidence_but_two_answers_are() -> None:
    known = ClassParameters(_FewValues(), None, [f"s{i}" for i in range(40)], max_holders=10)
    assert not known.distinctive("steps") and known.distinctive("value")
    # s3's "steps" answer is wrong for s3 and right for s4, s14, ...: a rounding slip, not a copy.
    assert known.matches("s3", {"answers": {"steps": 4, "value": 3.5}}) == []
    # With a second answer of s4's as well, it points at s4.
    (match,) = known.matches("s3", {"answers": {"steps": 4, "value": 4.5}})
    assert (match.other, match.evidence) == ("s4", ("steps", "value"))


def test_annotate_notes_the_result_without_naming_the_other_student(vary) -> None:
    known = class_parameters(vary, ["alice", "bob"])
    result = SubmissionResult("vary", "1", "bob", "bob.ipynb", "0" * 64, "graded",
                              parameters=record(vary, "bob", data_of="alice"))
    out = known.annotate(result)
    assert out.parameters["matches"] == [{"student": "alice", "evidence": ["data cells", "ANSWER"]}]
    assert len(out.notes) == 2 and all("alice" not in n for n in out.notes)
    assert "`ANSWER` is right for another student's parameters" in out.notes[0]
    assert "held another student's parameters" in out.notes[1]
    assert result.notes == [] and "matches" not in result.parameters  # the input is not changed
    plain = SubmissionResult("vary", "1", "bob", "bob.ipynb", "0" * 64, "graded")
    assert known.annotate(plain) is plain


def test_the_class_report_lists_who_holds_whose_numbers(vary, tmp_path: Path) -> None:
    from grader.outputs.copies import ParameterMatch
    from grader.outputs.report import render_class_report, write_class_report
    from grader.records.gradebook import Gradebook

    page = render_class_report(vary, [], parameter_matches=[ParameterMatch("<b>", "alice", ("data cells",))])
    assert "Holds the parameters of" in page and "&lt;b&gt;" in page and "<b>" not in page.split("<body>")[1]
    assert "Per-student parameters" not in render_class_report(vary, [])
    assert "No submission holds another student" in render_class_report(vary, [], parameter_matches=[])
    with Gradebook(tmp_path / "g.db") as book:
        for student, rec in (("alice", record(vary, "alice")), ("bob", record(vary, "bob", data_of="alice"))):
            book.record(SubmissionResult("vary", "1", student, f"{student}.ipynb", student * 8, "graded",
                                         parameters=rec))
        page = write_class_report(book, vary, tmp_path).read_text()
    assert "<td>bob</td><td>alice</td><td>data cells, ANSWER</td>" in page


@pytest.mark.slow
def test_two_students_two_variants_copying_flagged_regrades_identical(tmp_path: Path) -> None:
    """The issue's test, on a1_math, through the batch grader with the real sandbox."""
    from grader.course.notebook import file_sha256
    from grader.intake.submissions import Submission
    from grader.release.student_notebooks import student_notebook
    from grader.runners.batch import BatchGrader

    a1 = Course(REPO).load("a1_math")
    solution = nbformat.read(a1.solution_notebook, as_version=4)
    folder = tmp_path / "subs"
    folder.mkdir()
    for student in ("alice", "bob"):
        released = student_notebook(a1, student)
        assert released.metadata["rlgrade"]["student"] == student
        # The student's work: the solution's answers in their own released notebook (data cells untouched).
        for mine, answer in zip(released.cells, solution.cells, strict=True):
            if "### BEGIN SOLUTION" in answer.source:
                mine.source = "\n".join(x for x in answer.source.splitlines() if "### " not in x)
        nbformat.write(released, str(folder / f"{student}.ipynb"))
    alice_numbers, bob_numbers = (ParameterSource(a1).draw(s) for s in ("alice", "bob"))
    assert alice_numbers.as_dict() != bob_numbers.as_dict()
    subs = [Submission(folder / "alice.ipynb", "alice"), Submission(folder / "bob.ipynb", "bob"),
            Submission(folder / "alice.ipynb", "carol")]  # carol hands in alice's notebook
    subs = [Submission(s.path, s.student, sha256=file_sha256(s.path)) for s in subs]
    out = tmp_path / "graded"
    BatchGrader(a1, out, workers=1).run(subs)
    results = {s: json.loads((out / "results" / f"{s}.json").read_text()) for s in ("alice", "bob", "carol")}
    automatic = sum(c.points for c in a1.checks)  # 96: the written answer 4b waits for a TA
    assert results["alice"]["score"] == results["bob"]["score"] == automatic
    assert results["alice"]["notes"] == results["bob"]["notes"] == []
    carol = results["carol"]
    lost = {t["name"] for t in carol["tests"] if t["score"] < t["max_score"] and t["visibility"] != "manual"}
    assert lost == {"q1_value_correct", "q3_steps_correct", "q5_value_correct"}  # the answers from the numbers
    assert carol["score"] == automatic - 7
    assert carol["parameters"]["data_cells"] == "another student's"
    assert carol["parameters"]["matches"] == [
        {"student": "alice", "evidence": ["data cells", "G0_value", "V_pi", "steps_to_99_percent"]}]
    assert any("released to another student" in n for n in carol["notes"])
    assert any(n.startswith("Copy check:") for n in carol["notes"])
    report = (out / "report.html").read_text()
    assert "<td>carol</td><td>alice</td><td>data cells, G0_value, V_pi, steps_to_99_percent</td>" in report
    # Regrading (everything again, from scratch) gives identical results.
    again = tmp_path / "again"
    BatchGrader(a1, again, workers=1).run(subs)
    for student, first in results.items():
        second = json.loads((again / "results" / f"{student}.json").read_text())
        assert SubmissionResult.from_json(second).comparable() == SubmissionResult.from_json(first).comparable()
