"""Tests for grader/outputs/report.py: the class report from hand-made results and a temporary gradebook."""

from __future__ import annotations

import re
from html.parser import HTMLParser
from pathlib import Path

import pytest
from conftest import reconfigured

from grader.core.errors import ConfigError
from grader.core.results import CheckResult, SubmissionResult
from grader.outputs.report import failure_kind, render_class_report, similarity_settings, write_class_report
from grader.outputs.similarity import Fragment, Pair
from grader.records.gradebook import Gradebook

XSS = '<script>alert("pwned")</script><img src=x onerror=alert(1)>'
GENERATED_RE = re.compile(r'<p class="generated">Generated at [^<]*</p>')

COPIED = '''def discounted_returns(rewards, gamma):
    out = [0.0] * len(rewards)
    acc = 0.0
    for t in reversed(range(len(rewards))):
        acc = rewards[t] + gamma * acc
        out[t] = acc
    return out
'''


def check(name: str, status: str, score: float, max_score: float = 1.0, output: str = "",
          question: str = "q1") -> CheckResult:
    return CheckResult(name, question, score, max_score, status, output, "visible")


def result(student: str, statuses: tuple[str, str, str], *, duration: float = 5.0, status: str = "graded",
           error: str | None = None, sha: str | None = None) -> SubmissionResult:
    points = {"add_small": 1.0, "add_random": 2.0, "answer": 1.0}
    tests = []
    for (name, pts), st in zip(points.items(), statuses, strict=True):
        output = "not run: an earlier cell failed" if st == "notrun" else f"{name} says {XSS}"
        real = "error" if st == "notrun" else st
        tests.append(check(name, real, pts if st == "passed" else 0.0, pts, output,
                           question="q2" if name == "answer" else "q1"))
    return SubmissionResult("demo", "1", student, f"{student}.ipynb", sha or f"{student}-sha", status, tests,
                            error=error, duration_s=duration, graded_at="2025-03-08T10:00:00+00:00")


def rows() -> list[SubmissionResult]:
    return [
        result("ana", ("passed", "passed", "passed"), duration=3.0),
        result("ben", ("passed", "failed", "timeout"), duration=40.0),
        result(XSS, ("error", "notrun", "failed"), duration=8.0),
        result("dan", ("skipped", "skipped", "skipped"), status="failed", duration=0.5,
               error=f"`dan.ipynb` is not a notebook {XSS}"),
    ]


def pair() -> Pair:
    frag = Fragment((1, 7), (3, 9), COPIED + XSS, COPIED.replace("acc", "total"), 60)
    return Pair("ana", XSS, 0.91, 12, 0.95, 0.9, (frag,))


class _Tags(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))


def tags(page: str) -> list[tuple[str, dict[str, str | None]]]:
    parser = _Tags()
    parser.feed(page)
    return parser.tags


def test_failure_kinds():
    assert failure_kind(check("c", "passed", 1.0)) == "passed"
    assert failure_kind(check("c", "failed", 0.0)) == "wrong answer"
    assert failure_kind(check("c", "error", 0.0, output="ZeroDivisionError")) == "error"
    assert failure_kind(check("c", "error", 0.0, output="not run: add_small failed")) == "not run"
    assert failure_kind(check("c", "skipped", 0.0)) == "not run"
    assert failure_kind(check("c", "timeout", 0.0, output="not run: the submission used up its time")) == "timeout"


def test_report_escapes_everything_and_runs_nothing(demo):
    page = render_class_report(demo, rows(), [pair()], generated_at="2025-03-09T00:00:00+00:00")
    assert "<script>" not in page and "onerror=alert" not in page.replace("onerror=alert(1)&gt;", "")
    assert "&lt;script&gt;alert(&quot;pwned&quot;)&lt;/script&gt;" in page
    found = tags(page)
    assert not [t for t, _ in found if t in ("script", "iframe", "object", "embed", "link", "base", "form")]
    assert not [a for t, a in found if t == "img"]  # the charts are inline SVG: nothing fetched, nothing decoded
    charts = re.findall(r"<svg\b.*?</svg>", page, flags=re.S)
    assert len(charts) == 2
    for chart in charts:
        inside = tags(chart)
        assert {t for t, _ in inside} <= {"svg", "title", "line", "rect", "text"}, {t for t, _ in inside}
        attributes = {name for _, attrs in inside for name in attrs}
        assert not [a for a in attributes if a.startswith("on") or "href" in a or a in ("src", "style")]
        assert tags(chart)[0][1]["role"] == "img" and tags(chart)[0][1]["aria-label"]
    assert any(t == "meta" and "script-src" not in (a.get("content") or "") and "default-src 'none'" in
               (a.get("content") or "") for t, a in found)


def test_report_sections_and_numbers(demo):
    page = render_class_report(demo, rows(), [pair()], generated_at="2025-03-09T00:00:00+00:00")
    text = re.sub(r"<[^>]+>", " ", page)
    text = re.sub(r"\s+", " ", text)
    # Summary: scores 4, 1, 0, 0 out of 4.
    for label, value in (("Submissions", "4"), ("Graded", "3"), ("Could not be graded", "1"), ("Mean", "1.25"),
                         ("Median", "0.5"), ("Highest", "4"), ("Lowest", "0"), ("Out of", "4")):
        assert f"{label} {value}" in text
    # Checks: add_small passed by ana and ben; failures by kind.
    assert "add_small 1 50% 2 0 1 0 1 0.5" in text  # wrong 0, error 1, timeout 0, not run 1
    assert "add_random 2 25% 1 1 0 0 2 0.5" in text
    assert "answer 1 25% 1 1 0 1 1 0.25" in text
    # Slowest first.
    slow = text[text.index("Slowest submissions"):text.index("Submissions that could not be graded")]
    assert slow.index("ben 40.0 s") < slow.index("8.0 s") < slow.index("ana 3.0 s") < slow.index("dan 0.5 s")
    assert "Submissions that could not be graded (1)" in text and "`dan.ipynb` is not a notebook" in text
    # Similarity: both sides shown, escaped.
    assert "91% similar" in text and "lines 1\u20137" in text and "lines 3\u20139" in text
    assert "acc = rewards[t] + gamma * acc" in text and "total = rewards[t] + gamma * total" in text
    assert page.count('<div class="side">') == 1
    assert "Late submissions" not in text  # no gradebook rows given


def test_report_is_deterministic(demo):
    one = render_class_report(demo, rows(), [pair()], generated_at="2025-03-09T00:00:00+00:00")
    two = render_class_report(demo, list(reversed(rows())), [pair()], generated_at="2025-03-09T00:00:00+00:00")
    assert one == two
    later = render_class_report(demo, rows(), [pair()])
    assert GENERATED_RE.sub("", later) == GENERATED_RE.sub("", one)
    assert len(GENERATED_RE.findall(later)) == 1


def test_empty_report(demo):
    page = render_class_report(demo, [], [])
    assert "No submissions have been graded yet" in page
    assert "<img" not in page and "<svg" not in page


def test_write_class_report_from_a_gradebook(tmp_path: Path, demo):
    # The snippets are short: the [similarity] table makes k-grams short enough to see them.
    demo = reconfigured(demo, similarity={"k": 10, "w": 5})
    with Gradebook(tmp_path / "grades.db") as book:
        book.record(result("ana", ("passed", "passed", "passed")), submitted_at="2025-03-07T20:00:00+00:00",
                    late_days=0.0, penalty=0.0)
        book.record(result("ben", ("passed", "failed", "failed"), sha="ben-1"),
                    submitted_at="2025-03-07T21:00:00+00:00")
        # Ben's later attempt is the current one: it is late and was overridden.
        book.record(result("ben", ("passed", "passed", "failed"), sha="ben-2"),
                    submitted_at="2025-03-09T03:00:00+00:00", late_days=1.125, penalty=0.8)
        book.add_override("demo", "ben", "answer", 1.0, "accepted", "ta")
        code = {"ana": COPIED, "ben": COPIED.replace("acc", "total"), "ghost": COPIED}
        path = write_class_report(book, demo, tmp_path / "out", code, template="",
                                  generated_at="2025-03-10T00:00:00+00:00")
        again = write_class_report(book, demo, tmp_path / "out2", code, template="",
                                   generated_at="2025-03-10T00:00:00+00:00")
    assert path == tmp_path / "out" / "report.html"
    page = path.read_text()
    assert page == again.read_text()
    text = re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", page))
    assert "Submissions 2" in text
    assert "Mean 3.6" in text and "Highest 4" in text  # ben: 4 after the override, minus 0.8
    assert "Late 1" in text and "With overrides 1" in text
    assert "Late submissions (1)" in text and "ben 2025-03-09T03:00:00+00:00 1 day 3 h 0.8 4 3.2" in text
    assert "ana and ben: 100% similar" in text
    assert "ghost" not in text  # code of someone with no current submission is ignored


def test_write_class_report_without_code_skips_similarity(tmp_path: Path, demo):
    with Gradebook(tmp_path / "grades.db") as book:
        book.record(result("ana", ("passed", "passed", "passed")))
        path = write_class_report(book, demo, tmp_path / "out", None)
    assert "the check was not run" in path.read_text()


def test_similarity_settings(demo):
    assert similarity_settings(demo) == {}
    configured = reconfigured(demo, similarity={"k": 15, "w": 10, "threshold": 0.4})
    assert similarity_settings(configured) == {"k": 15, "w": 10, "threshold": 0.4}
    for bad in ({"k": 0}, {"threshold": 2}, {"w": 2.5}, {"window": 3}, {"k": True}):
        with pytest.raises(ConfigError, match=r"\[similarity\]"):
            similarity_settings(reconfigured(demo, similarity=bad))
