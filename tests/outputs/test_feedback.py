"""Tests for grader/outputs/feedback.py: pages built from hand-made results."""

from __future__ import annotations

import base64
import struct
import zlib
from html.parser import HTMLParser
from pathlib import Path

import pytest

from grader.core.results import Artifact, CellRun, CheckResult, SubmissionResult
from grader.outputs.feedback import MAX_NOTEBOOK_CHARS, MAX_OUTPUT_CHARS, render_feedback, write_feedback

XSS = '<script>alert("pwned")</script><img src=x onerror=alert(1)>'
SECRET = "EXPECTED_VALUE_0.8731"
QUESTIONS = [("q1", "Bellman backup"), ("q2", "Q-learning")]


def tiny_png() -> bytes:
    """A valid 1x1 RGB PNG, built by hand."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00\xff\x00\x00"))
            + chunk(b"IEND", b""))


PNG_B64 = base64.b64encode(tiny_png()).decode()


def check(name: str, *, question: str = "q1", score: float = 1.0, max_score: float = 1.0, status: str = "passed",
          output: str = "", visibility: str = "visible", **kwargs) -> CheckResult:
    return CheckResult(name=name, question=question, score=score, max_score=max_score, status=status,
                       output=output, visibility=visibility, **kwargs)


def result(tests: list[CheckResult] | None = None, **kwargs) -> SubmissionResult:
    fields = {"assignment": "a1", "assignment_version": "1", "student": "alice", "submission_path": "alice.ipynb",
              "sha256": "ab12cd34ef56" + "0" * 52, "status": "graded", "tests": tests or [],
              "graded_at": "2025-03-01T12:00:00Z", "duration_s": 12.34}
    fields.update(kwargs)
    return SubmissionResult(**fields)


class _Tags(HTMLParser):
    """Collects every start tag and its attributes, as a browser would parse them."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))


def parsed_tags(page: str) -> list[tuple[str, dict[str, str | None]]]:
    parser = _Tags()
    parser.feed(page)
    parser.close()
    return parser.tags


def assert_inert(page: str) -> None:
    """No script, no event handler, no image that is not inline base64 raster data or an inert SVG."""
    for tag, attrs in parsed_tags(page):
        assert tag not in ("script", "iframe", "object", "embed", "svg", "base", "link", "form"), tag
        assert not [a for a in attrs if a.startswith("on")], (tag, attrs)
        if tag == "img":
            src = attrs["src"] or ""
            if src.startswith("data:image/svg+xml;base64,"):
                svg = base64.b64decode(src.split(",", 1)[1]).decode().lower()
                assert svg.startswith("<svg ") and "<!" not in svg, svg[:200]
                for bad in ("<script", "<foreignobject", "href", " on", "url(", "javascript:", "<style", "<image"):
                    assert bad not in svg, bad
            else:
                assert src.startswith(("data:image/png;base64,", "data:image/jpeg;base64,",
                                       "data:image/gif;base64,")), attrs
    assert "<script" not in page.lower()


def test_full_marks() -> None:
    r = result([check("bellman_shape", output="shape ok"), check("bellman_values", score=2, max_score=2),
                check("q_update", question="q2", score=3, max_score=3)])
    page = render_feedback(r, title="Assignment 1", questions=QUESTIONS)
    assert page.startswith("<!DOCTYPE html>")
    assert "Assignment 1" in page and "alice" in page
    assert "Score: 6 / 6" in page and "100%" in page and "3 of 3 checks passed" in page
    assert 'style="width: 100.0%"' in page
    assert "ab12cd34ef56" in page and "ab12cd34ef560" not in page
    assert "2025-03-01T12:00:00Z" in page and "12.3 s" in page
    assert "q1: Bellman backup" in page and "q2: Q-learning" in page
    assert page.index("Bellman backup") < page.index("Q-learning")
    assert page.count('class="badge passed"') == 3
    assert "<pre>shape ok</pre>" in page
    assert 'role="alert"' not in page
    assert "http://" not in page and "https://" not in page
    assert_inert(page)


def test_partial_hides_hidden_output() -> None:
    r = result([
        check("visible_ok", output="mean return 120.5, threshold 100"),
        check("hidden_values", score=0, max_score=2, status="failed", visibility="hidden",
              output=f"got 0.5, expected {SECRET}", description=f"value close to {SECRET}",
              details={"expected": SECRET}, internal_error=f"Traceback {SECRET}",
              artifacts=[Artifact("curve", "image/png", PNG_B64, f"threshold {SECRET}")]),
        check("hidden_ok", question="q2", score=1.5, max_score=3, status="error", visibility="hidden",
              output=SECRET),
        check("visible_broken", question="q2", score=0, status="timeout", internal_error=f"KeyError {SECRET}"),
    ])
    page = render_feedback(r, title="A1", questions=QUESTIONS)
    assert SECRET not in page
    assert "hidden_values" in page and "hidden_ok" in page
    assert 'class="badge failed">failed' in page and 'class="badge error">error' in page
    assert 'class="badge timeout">timeout' in page
    assert "0 / 2" in page and "1.5 / 3" in page
    assert "mean return 120.5, threshold 100" in page
    assert "Score: 2.5 / 7" in page and "1 of 4 checks passed" in page
    assert "<img" not in page
    assert "Hidden checks show only their status and score." in page

    instructor = render_feedback(r, title="A1", questions=QUESTIONS, show_hidden_details=True)
    assert f"expected {SECRET}" in instructor and f"Traceback {SECRET}" in instructor
    assert f"KeyError {SECRET}" in instructor and "<img" in instructor
    assert "Hidden checks show only" not in instructor


def test_failed_submission_shows_only_the_error() -> None:
    message = "The file is not a notebook: it is not valid JSON (line 1, column 1). Upload the .ipynb file."
    r = result(status="failed", error=message, raw_output="json.decoder.JSONDecodeError",
               notes=["Submitted 2 days late: 20% penalty."])
    page = render_feedback(r, title="A1", questions=QUESTIONS)
    assert 'role="alert"' in page and message in page
    assert "could not be graded" in page and "not graded" in page
    assert "Submitted 2 days late" in page
    assert "<details><summary>Process output outside cells</summary>" in page
    assert 'class="checks"' not in page and 'class="bar"' not in page and "Score: 0" not in page
    assert "Your notebook as executed" not in page

    no_message = render_feedback(result(status="failed"), title="A1")
    assert "The submission could not be graded." in no_message


def test_artifact_png_is_embedded_with_caption() -> None:
    r = result([check("train", output="trained", artifacts=[Artifact("curve", "image/png", PNG_B64, "Returns")]),
                check("bad_art", artifacts=[Artifact("x", "image/png", '"><script>alert(1)</script>', "broken"),
                                            Artifact("svg", "image/svg+xml", PNG_B64, "vector")])])
    page = render_feedback(r, title="A1")
    tags = [attrs for tag, attrs in parsed_tags(page) if tag == "img"]
    assert len(tags) == 1
    assert tags[0]["src"] == f"data:image/png;base64,{PNG_B64}" and tags[0]["alt"] == "Returns"
    assert "<figcaption>Returns</figcaption>" in page
    assert "could not be shown" in page
    assert_inert(page)


def test_a_checks_svg_curve_is_embedded_only_when_it_is_shapes_and_text() -> None:
    from grader.checks.rl.curves import learning_curve_svg

    curve = base64.b64encode(learning_curve_svg([1.0, 2.0, 4.0], title="<b>CEM</b>", threshold=3.0)).decode()
    hostile = {
        "script": '<svg xmlns="http://www.w3.org/2000/svg"><script>alert(1)</script></svg>',
        "handler": '<svg xmlns="http://www.w3.org/2000/svg"><rect width="9" onmouseover="alert(1)"/></svg>',
        "link": '<svg xmlns="http://www.w3.org/2000/svg" xmlns:x="http://www.w3.org/1999/xlink">'
                '<a x:href="https://evil.example"><text>x</text></a></svg>',
        "use": '<svg xmlns="http://www.w3.org/2000/svg"><use href="https://evil.example/x.svg#a"/></svg>',
        "foreign": '<svg xmlns="http://www.w3.org/2000/svg"><foreignObject><p>x</p></foreignObject></svg>',
        "entity": '<!DOCTYPE svg [<!ENTITY a "aaaa">]><svg xmlns="http://www.w3.org/2000/svg"><text>&a;</text></svg>',
        "css": '<svg xmlns="http://www.w3.org/2000/svg"><rect style="fill: url(https://evil.example)"/></svg>',
        "not_svg": '<html xmlns="http://www.w3.org/1999/xhtml"><body/></html>',
        "broken": "<svg",
    }
    arts = [Artifact("curve", "image/svg+xml", curve, "Returns")]
    arts += [Artifact(name, "image/svg+xml", base64.b64encode(text.encode()).decode(), name)
             for name, text in hostile.items()]
    nb = {"nbformat": 4, "nbformat_minor": 5, "metadata": {}, "cells": [
        {"cell_type": "code", "metadata": {}, "execution_count": 1, "source": "plot()", "outputs": [
            {"output_type": "display_data", "metadata": {}, "data": {"image/svg+xml": curve}}]}]}
    page = render_feedback(result([check("train", artifacts=arts)], executed_notebook=nb), title="A2")
    images = [attrs for tag, attrs in parsed_tags(page) if tag == "img"]
    assert [a["src"] for a in images] == [f"data:image/svg+xml;base64,{curve}"]  # not the notebook's SVG output
    assert page.count("could not be shown") == len(hostile)
    assert_inert(page)


def test_hostile_strings_are_escaped_everywhere() -> None:
    nb = {"nbformat": 4, "nbformat_minor": 5, "metadata": {}, "cells": [
        {"cell_type": "markdown", "metadata": {}, "source": XSS},
        {"cell_type": "code", "metadata": {}, "execution_count": 1, "source": f"print('{XSS}')", "outputs": [
            {"output_type": "stream", "name": "stdout", "text": XSS},
            {"output_type": "display_data", "metadata": {}, "data": {"text/html": XSS, "text/plain": XSS}},
            {"output_type": "display_data", "metadata": {}, "data": {"text/html": XSS}},
            {"output_type": "display_data", "metadata": {}, "data": {"image/png": f'x"><script>{XSS}'}},
            {"output_type": "error", "ename": XSS, "evalue": XSS, "traceback": [XSS]},
        ]},
    ]}
    r = result([check(XSS, question=XSS, output=XSS, description=XSS, status="failed", score=0),
                check("h", output=XSS, visibility="hidden")],
               student=XSS, notes=[XSS], raw_output=XSS, seeds={XSS: XSS}, environment={"gym": XSS},
               executed_notebook=nb)
    for page in (render_feedback(r, title=XSS, questions=[(XSS, XSS)], show_hidden_details=True),
                 render_feedback(result(status="failed", error=XSS, student=XSS), title=XSS)):
        assert_inert(page)
        assert "&lt;script&gt;alert(&quot;pwned&quot;)&lt;/script&gt;" in page
        assert "<img src=x" not in page
    assert 'Content-Security-Policy" content="default-src \'none\'' in page


def test_executed_notebook_outputs() -> None:
    ansi_tb = ["\x1b[0;31m---------------------------------------------------------------------------\x1b[0m",
               "Cell [2], line 1\n----> 1 1 / 0", "ZeroDivisionError: division by zero"]
    nb = {"nbformat": 4, "nbformat_minor": 5, "metadata": {}, "cells": [
        {"cell_type": "markdown", "metadata": {}, "source": ["# Heading\n", "Some *text*"]},
        {"cell_type": "code", "metadata": {}, "execution_count": 1, "source": "x = 41\nprint(x + 1)", "outputs": [
            {"output_type": "stream", "name": "stdout", "text": "42\n"},
            {"output_type": "stream", "name": "stderr", "text": "a warning\n"},
            {"output_type": "execute_result", "execution_count": 1, "metadata": {},
             "data": {"text/plain": "'result text'"}},
            {"output_type": "display_data", "metadata": {},
             "data": {"image/png": PNG_B64[:20] + "\n" + PNG_B64[20:], "text/plain": "<Figure size 640x480>"}},
        ]},
        {"cell_type": "code", "metadata": {}, "execution_count": 2, "source": "1 / 0", "outputs": [
            {"output_type": "error", "ename": "ZeroDivisionError", "evalue": "division by zero",
             "traceback": ansi_tb}]},
        {"cell_type": "code", "metadata": {}, "execution_count": None, "source": "print('x' * 10**6)", "outputs": [
            {"output_type": "stream", "name": "stdout", "text": "y" * (MAX_OUTPUT_CHARS * 3)}]},
    ]}
    cells = [CellRun(0, "ok"), CellRun(1, "ok"), CellRun(2, "error", error="ZeroDivisionError"),
             CellRun(3, "timeout")]
    page = render_feedback(result([check("c")], executed_notebook=nb, cells=cells), title="A1")
    assert '<pre class="md"># Heading\nSome *text*</pre>' in page and "<h1>Heading" not in page
    assert "x = 41\nprint(x + 1)" in page
    assert "<pre>42\n</pre>" in page and '<pre class="stderr">a warning\n</pre>' in page
    assert "&#x27;result text&#x27;" in page
    assert f'src="data:image/png;base64,{PNG_B64}"' in page and "Figure size" not in page
    assert "ZeroDivisionError: division by zero" in page and "----&gt; 1 1 / 0" in page
    assert "\x1b" not in page and "[0;31m" not in page
    assert "Cell 3 · In [2] · error" in page and "Cell 4 · In [ ] · timeout" in page
    assert page.count('class="cell failed-cell"') == 2
    assert "y" * MAX_OUTPUT_CHARS in page and "y" * (MAX_OUTPUT_CHARS + 1) not in page
    assert f"showing the first {MAX_OUTPUT_CHARS:,} of {3 * MAX_OUTPUT_CHARS:,} characters" in page
    assert_inert(page)


@pytest.mark.parametrize("nb", [{}, {"cells": "nope"}, {"cells": [None, 3, {"cell_type": "code", "outputs": 7}]},
                                {"cells": [{"cell_type": "code", "source": None, "outputs": [
                                    {"output_type": "error"}, {"output_type": "display_data", "data": None},
                                    {"output_type": "stream", "text": 5}, {"output_type": "weird"}, None]}]}])
def test_malformed_notebook_does_not_crash(nb: dict) -> None:
    assert_inert(render_feedback(result([check("c")], executed_notebook=nb), title="A1"))


def test_grouping_without_question_list_and_unknown_questions() -> None:
    tests = [check("b1", question="qB"), check("a1", question="qA"), check("b2", question="qB")]
    page = render_feedback(result(tests), title="A1")
    assert page.index("<h3>qB") < page.index("<h3>qA")
    page = render_feedback(result(tests), title="A1", questions=[("qA", "First")])
    assert page.index("qA: First") < page.index("<h3>qB")
    assert "No checks were run." in render_feedback(result(), title="A1")


def test_raw_output_seeds_and_environment_sections() -> None:
    plain = render_feedback(result([check("c")]), title="A1")
    assert "<details>" not in plain
    graded = result([check("c")], raw_output="Segmentation fault\n", seeds={"base": 1234, "c": 987654},
                    environment={"python": "3.12.1", "gymnasium": "1.4.0", "libs": {"np": "2"}})
    page = render_feedback(graded, title="A1")
    assert "<summary>Process output outside cells</summary><pre>Segmentation fault\n</pre>" in page
    assert "<summary>Seeds and environment</summary>" in page
    assert "<th>base</th><td>1234</td>" in page and "<th>gymnasium</th><td>1.4.0</td>" in page
    assert "&quot;np&quot;: &quot;2&quot;" in page
    # A check's seed (its first attempt's) is the staff's: only their copy shows it (issue 23).
    assert "987654" not in page
    assert "<th>c</th><td>987654</td>" in render_feedback(graded, title="A1", show_hidden_details=True)


def test_write_feedback(tmp_path: Path) -> None:
    r = result([check("c")])
    path = write_feedback(r, tmp_path, title="A1")
    assert path == tmp_path / "feedback" / "alice.html"
    assert path.read_text(encoding="utf-8") == render_feedback(r, title="A1")
    assert [p.name for p in path.parent.iterdir()] == ["alice.html"]
    path = write_feedback(r, tmp_path, title="A1 again", show_hidden_details=True)
    assert "A1 again" in path.read_text(encoding="utf-8")


@pytest.mark.parametrize("student", ["", ".", "..", "../evil", "a/b", "a\\b", "/etc/passwd", "nul\0byte"])
def test_write_feedback_rejects_path_like_ids(tmp_path: Path, student: str) -> None:
    with pytest.raises(ValueError, match="cannot be used as a file name"):
        write_feedback(result(student=student), tmp_path / "out", title="A1")
    assert not (tmp_path / "out").exists()
    assert not (tmp_path / "evil.html").exists()


def test_a_huge_executed_notebook_is_cut_with_a_visible_note() -> None:
    cells = [{"cell_type": "code", "source": "x = 1", "execution_count": i, "outputs": []} for i in range(100_000)]
    page = render_feedback(result(executed_notebook={"cells": cells}, cells=[CellRun(i, "ok") for i in range(10)]),
                           title="A1")
    assert len(page) < MAX_NOTEBOOK_CHARS + 50_000
    shown = page.count('<div class="cell">')
    assert 1000 < shown < 100_000
    assert (f"<strong>Notebook truncated:</strong> this page shows the notebook up to 1 MB, cells 1 to {shown:,}; "
            f"the other {100_000 - shown:,} of its 100,000 cells are not shown") in page
    assert_inert(page)


def test_an_ordinary_notebook_is_shown_whole() -> None:
    cells = [{"cell_type": "code", "source": "x = 1\n" * 50, "execution_count": i,
              "outputs": [{"output_type": "stream", "name": "stdout", "text": "y" * 1000}]} for i in range(40)]
    page = render_feedback(result(executed_notebook={"cells": cells}), title="A1")
    assert page.count('<div class="cell">') == 40 and "Notebook truncated" not in page
