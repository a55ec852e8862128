"""grader.core.results.fit_result: a result too large to store is cut to size, and says what was cut."""

from __future__ import annotations

import json

from grader.core.results import (
    MAX_CELL_RECORDS,
    MAX_RESULT_BYTES,
    MAX_TEXT_CHARS,
    CellRun,
    CheckResult,
    SubmissionResult,
    fit_result,
)


def result(**kwargs: object) -> SubmissionResult:
    tests = [CheckResult("q1", "q1", 1.0, 2.0, "failed", "wrong", "visible", details={"returns": [1.0, 2.0]}),
             CheckResult("q2", "q2", 0.0, 3.0, "timeout", "slow", "hidden")]
    fields: dict[str, object] = {"assignment": "a1", "assignment_version": "1", "student": "s",
                                 "submission_path": "s.ipynb", "sha256": "0" * 64, "status": "graded",
                                 "tests": tests, "notes": ["on time"],
                                 "cells": [CellRun(i, "ok", 0.01) for i in range(20)]}
    fields.update(kwargs)
    return SubmissionResult(**fields)  # type: ignore[arg-type]


def size(r: SubmissionResult) -> int:
    return len(json.dumps(r.to_json(), ensure_ascii=False).encode())


def test_a_result_that_fits_is_returned_as_it_is() -> None:
    r = result()
    assert fit_result(r) is r


def test_a_hundred_thousand_cell_records_are_cut_to_the_first_ones() -> None:
    cells = [CellRun(i, "not-run", 0.0, "Not run: the submission used up its total budget of 300 s of CPU time "
                     "(all cells and checks together).") for i in range(100_000)]
    r = result(cells=cells)
    assert size(r) > 10 * MAX_RESULT_BYTES
    cut = fit_result(r)
    assert size(cut) <= MAX_RESULT_BYTES
    assert cut.cells == cells[:MAX_CELL_RECORDS]
    assert (cut.score, cut.max_score, [t.status for t in cut.tests]) == (r.score, r.max_score, ["failed", "timeout"])
    assert cut.notes[:-1] == ["on time"]
    assert cut.notes[-1] == ("This result was too large to keep whole (16.5 MB; the grader keeps 1.0 MB): kept the "
                             "records of the first 2,000 of 100,000 cells.")
    assert len(r.cells) == 100_000 and r.notes == ["on time"]  # the result given is not changed


def test_long_texts_are_clipped_and_then_the_largest_details_left_out() -> None:
    flood = "x" * (MAX_RESULT_BYTES // 2)
    tests = [CheckResult("q1", "q1", 0.0, 2.0, "failed", flood, "visible", details={"big": ["y" * 1000] * 1100}),
             CheckResult("q2", "q2", 1.0, 1.0, "passed", "", "visible", details={"small": 1})]
    r = result(tests=tests, notes=[flood, *(f"note {i}" for i in range(300))])
    cut = fit_result(r)
    assert size(cut) <= MAX_RESULT_BYTES
    assert len(cut.tests[0].output) < MAX_TEXT_CHARS + 100 and cut.tests[0].output.endswith("characters not kept]")
    assert cut.tests[0].details == {"cut": "too large to keep"} and cut.tests[1].details == {"small": 1}
    assert len(cut.notes) == 101 and cut.notes[1] == "note 0"
    assert cut.notes[-1].endswith("kept the first 100 of 301 notes; cut 2 notes, outputs or errors to their first "
                                  "20,000 characters; left out the details of check q1.")
    assert r.tests[0].output == flood and r.tests[0].details["big"]  # untouched
