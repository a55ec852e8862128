"""Per-student feedback pages: one self-contained HTML file per submission.

Presentation only: everything shown comes from a :class:`~grader.core.results.SubmissionResult`; nothing
here decides a score. A page needs no network and no JavaScript: CSS is inline and images are
``data:`` URIs, so it can be mailed, uploaded to an LMS or printed as it is.

Every string in a result may come from a hostile student (their id, outputs, tracebacks, notebook
cells), so all of it goes through :func:`html.escape`; markdown is shown as text, never rendered, and
``text/html`` outputs are never embedded. Images are embedded only when their base64 decodes and the
bytes start with the signature of a raster format. The one exception is a check's SVG artifact (the
grader draws its learning curves as SVG): shown as an ``<img>`` (where a browser runs and fetches
nothing) and only if it parses as an SVG of shapes and text alone; a notebook's SVG output is never
embedded. As a second line of defence the page carries a Content-Security-Policy that forbids scripts
altogether.

Hidden checks show their name, status and score only. Their output, description, details and
artifacts are left out unless ``show_hidden_details=True`` (instructors' copies). Artifacts are left
out too because the check's author decides what a plot shows: a learning curve with the pass
threshold drawn on it would give away the expected value. ``internal_error`` (a traceback from the
check's own code) is shown to instructors only.

Manual parts (written answers graded by TAs) appear as ``pending`` until their grading is passed in
``manual`` (the portal does so once grades are released): then the rubric items that applied, with their
points, and the TA's comment. Pending points are left out of the score and named beside it.
"""

from __future__ import annotations

import base64
import binascii
import html
import json
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from grader.core.results import CHECK_STATUSES, CheckResult, SubmissionResult, write_bytes_atomic

__all__ = ["MAX_NOTEBOOK_CHARS", "MAX_OUTPUT_CHARS", "render_feedback", "write_feedback"]

MAX_OUTPUT_CHARS = 20_000
"""Longest text shown for one output (check output, cell output, cell source, raw output)."""
MAX_NOTEBOOK_CHARS = 1_000_000
"""Most characters of a page given to the notebook as executed; the cells past it are left out, with a note
saying how many (the course's examples take 20-60 KB; a notebook of 100,000 cells took 9 MB)."""
_MAX_IMAGE_BYTES = 2_000_000
_IMAGE_SIGNATURES = {
    "image/png": (b"\x89PNG\r\n\x1a\n",),
    "image/jpeg": (b"\xff\xd8\xff",),
    "image/gif": (b"GIF87a", b"GIF89a"),
}
_SVG = "image/svg+xml"
_SVG_NS = "{http://www.w3.org/2000/svg}"
_SVG_ELEMENTS = frozenset({"svg", "title", "desc", "g", "line", "polyline", "polygon", "rect", "circle",
                           "ellipse", "path", "text", "tspan"})
# ANSI colour codes (IPython tracebacks) and other control characters other than tab and newline.
_CONTROL_RE = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]|[\x00-\x08\x0b-\x1f\x7f]")

_CSS = """
:root { --ok: #1a7f37; --bad: #cf222e; --err: #9a6700; --time: #8250df; --skip: #6e7781; --line: #d0d7de; }
* { box-sizing: border-box; }
body { font: 15px/1.5 system-ui, -apple-system, "Segoe UI", sans-serif; color: #1f2328; max-width: 60rem;
       margin: 2rem auto; padding: 0 1rem; }
h1 { font-size: 1.6rem; margin: 0 0 .25rem; } h2 { font-size: 1.25rem; margin-top: 2rem; }
h3 { font-size: 1.05rem; margin: 1.5rem 0 .5rem; }
.meta { color: #57606a; margin: 0 0 1rem; } .meta span { margin-right: 1.25rem; white-space: nowrap; }
.score { font-size: 1.3rem; font-weight: 600; }
.bar { height: .6rem; background: #eaeef2; border-radius: .3rem; overflow: hidden; margin: .3rem 0 1rem;
       max-width: 24rem; }
.bar span { display: block; height: 100%; background: var(--ok); }
.box { border: 2px solid var(--bad); background: #ffebe9; border-radius: .4rem; padding: .75rem 1rem; }
.notes { border-left: 4px solid var(--err); background: #fff8c5; padding: .5rem 1rem; }
table { border-collapse: collapse; width: 100%; }
th, td { text-align: left; padding: .35rem .5rem; border-bottom: 1px solid var(--line); vertical-align: top; }
td.num, th.num { text-align: right; white-space: nowrap; }
tr:has(+ tr.more) td { border-bottom: none; } tr.more td { padding-top: 0; }
.desc, .muted { color: #57606a; font-size: .9em; }
.badge { display: inline-block; padding: 0 .5rem; border-radius: 1rem; color: #fff; font-size: .85em;
         font-weight: 600; }
.passed { background: var(--ok); } .failed { background: var(--bad); } .error { background: var(--err); }
.timeout { background: var(--time); } .skipped, .other { background: var(--skip); }
.pending { background: #8250df; } .graded { background: var(--ok); }
ul.rubric { list-style: none; padding: 0; margin: .3rem 0; } ul.rubric li { padding: .1rem 0; }
ul.rubric .pts { display: inline-block; min-width: 3.2rem; font-weight: 600; }
.comment { border-left: 3px solid #8250df; background: #fbefff; padding: .4rem .75rem; white-space: pre-wrap; }
.tag { border: 1px solid var(--skip); color: var(--skip); border-radius: .3rem; padding: 0 .3rem; font-size: .8em; }
pre { background: #f6f8fa; border: 1px solid var(--line); border-radius: .3rem; padding: .5rem .75rem;
      white-space: pre-wrap; overflow-wrap: anywhere; font: 13px/1.4 ui-monospace, Menlo, Consolas, monospace;
      margin: .4rem 0; }
pre.stderr, pre.tb { background: #fff5f5; border-color: #ffcecb; }
pre.md { background: #fff; }
figure { margin: .5rem 0; } figcaption { color: #57606a; font-size: .9em; }
img { max-width: 100%; height: auto; }
.cell { border-left: 3px solid var(--line); padding-left: .75rem; margin: 1rem 0; }
.cell.failed-cell { border-left-color: var(--bad); }
details { margin: 1rem 0; } summary { cursor: pointer; font-weight: 600; }
@media print {
  body { margin: 0; max-width: none; font-size: 11pt; }
  * { -webkit-print-color-adjust: exact; print-color-adjust: exact; }
  .cell, tr, figure, pre { break-inside: avoid; }
}
"""
# Nothing on the page needs scripts, fonts or remote images: forbid them, so that an escaping
# mistake could still not run code in a student's browser.
_CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; base-uri 'none'; form-action 'none'"


def render_feedback(result: SubmissionResult, *, title: str, questions: list[tuple[str, str]] | None = None,
                    show_hidden_details: bool = False, manual: Mapping[str, Mapping[str, Any]] | None = None,
                    scores: Mapping[str, float] | None = None) -> str:
    """Render one submission's feedback page as a self-contained HTML document.

    Args:
        result: what grading the submission produced.
        title: the assignment's title, shown at the top.
        questions: ``(id, title)`` pairs in the order the checks are grouped in; checks of a question not
            listed come last. ``None`` groups by question id in the order the checks appear.
        show_hidden_details: also show hidden checks' output, artifacts and the checks' internal errors
            (for instructors; never for pages that students see).
        manual: manual part name to its grading (``score``, ``items`` as ``{"description", "points"}``,
            ``adjustment``, ``comment``), for the parts whose grading may be shown; the others are pending.
        scores: check name to the score that counts (after overrides), where it differs from the check's.

    Returns:
        The HTML document.

    >>> from grader.core.results import SubmissionResult
    >>> page = render_feedback(SubmissionResult("a1", "1", "<b>", "s.ipynb", "0" * 64, "graded"), title="A1")
    >>> "&lt;b&gt;" in page and "<b>" not in page
    True
    """
    failed = result.status == "failed"
    manual = manual or {}
    scores = scores or {}
    parts = [_header(result, title, failed, manual, scores)]
    if failed:
        message = result.error or "The submission could not be graded."
        parts.append(f'<div class="box" role="alert"><strong>Your submission could not be graded.</strong>'
                     f"{_pre(message)}</div>")
    if result.notes:
        items = "".join(f"<li>{_esc(n)}</li>" for n in result.notes)
        parts.append(f'<div class="notes"><strong>Notes</strong><ul>{items}</ul></div>')
    if not failed:
        parts.append(_checks(result.tests, questions, show_hidden_details, manual, scores))
    if isinstance(result.executed_notebook, Mapping):
        parts.append(_notebook(result.executed_notebook, {c.index: c.status for c in result.cells}))
    if result.raw_output.strip():
        parts.append(_details("Process output outside cells", _pre(result.raw_output)))
    # The checks' seeds are the staff's (a regrade reproduces them): a student's page keeps the notebook's.
    seeds = result.seeds if show_hidden_details else {k: v for k, v in result.seeds.items() if k in STUDENT_SEEDS}
    if seeds or result.environment:
        body = ("<h3>Seeds</h3>" + _table(seeds)) if seeds else ""
        body += ("<h3>Environment</h3>" + _table(result.environment)) if result.environment else ""
        parts.append(_details("Seeds and environment", body))
    return ('<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">\n'
            '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f"<title>{_esc(title)} — {_esc(result.student)}</title>\n<style>{_CSS}</style>\n</head>\n"
            "<body>\n" + "\n".join(parts) + "\n</body>\n</html>\n")


def write_feedback(result: SubmissionResult, out_dir: Path, **kwargs: Any) -> Path:
    """Write ``out_dir/feedback/<student>.html`` atomically and return its path.

    Args:
        result: what grading the submission produced.
        out_dir: the batch's output directory.
        **kwargs: passed to :func:`render_feedback` (``title`` is required).

    Raises:
        ValueError: if the student id could name another file (it should have been sanitised upstream).
    """
    student = result.student
    if student in ("", ".", "..") or any(c in student for c in "/\\\0") or Path(student).name != student:
        raise ValueError(f"student id {student!r} cannot be used as a file name; sanitise it before grading")
    path = Path(out_dir) / "feedback" / f"{student}.html"
    write_bytes_atomic(path, render_feedback(result, **kwargs).encode("utf-8"))
    return path


def _shown_score(check: CheckResult, manual: Mapping[str, Mapping[str, Any]],
                 scores: Mapping[str, float]) -> float | None:
    """The score shown for an entry; ``None`` for a manual part still waiting for a TA."""
    if check.manual:
        if check.name in scores:
            return float(scores[check.name])
        graded = manual.get(check.name)
        return None if graded is None else float(graded.get("score", 0.0))
    return float(scores.get(check.name, check.score))


def _header(result: SubmissionResult, title: str, failed: bool, manual: Mapping[str, Mapping[str, Any]],
            scores: Mapping[str, float]) -> str:
    if failed:
        score = '<p class="score">Score: not graded</p>'
    else:
        shown = [(t, _shown_score(t, manual, scores)) for t in result.tests]
        total = sum(s for _, s in shown if s is not None)
        best = sum(t.max_score for t, s in shown if s is not None)
        waiting = sum(t.max_score for t, s in shown if s is None)
        checks = [t for t in result.tests if not t.manual]
        pct = min(max(100 * total / best, 0.0), 100.0) if best > 0 else 0.0
        passed = sum(t.status == "passed" for t in checks)
        pending = (f'<p class="muted" id="pending-points">{_num(waiting)} more point{"s" if waiting != 1 else ""} '
                   "from written answers, graded by the course staff: not counted yet.</p>") if waiting else ""
        score = (f'<p class="score">Score: {_num(total)} / {_num(best)} '
                 f'<span class="muted">({pct:.0f}%, {passed} of {len(checks)} checks passed)</span></p>'
                 f'<div class="bar" role="img" aria-label="{pct:.0f} percent"><span style="width: {pct:.1f}%">'
                 f"</span></div>{pending}")
    meta = [("Student", result.student), ("Status", result.status), ("Graded", result.graded_at),
            ("Submission", result.sha256[:12]), ("Took", f"{result.duration_s:.1f} s")]
    spans = "".join(f"<span>{k}: <strong>{_esc(v)}</strong></span>" for k, v in meta if v)
    return f'<header><h1>{_esc(title)}</h1><p class="meta">{spans}</p>{score}</header>'


def _checks(tests: list[CheckResult], questions: list[tuple[str, str]] | None, show_hidden: bool,
            manual: Mapping[str, Mapping[str, Any]], scores: Mapping[str, float]) -> str:
    if not tests:
        return "<h2>Checks</h2><p>No checks were run.</p>"
    order = list(questions) if questions is not None else [(q, q) for q in dict.fromkeys(t.question for t in tests)]
    known = {qid for qid, _ in order}
    order += [(q, q) for q in dict.fromkeys(t.question for t in tests if t.question not in known)]
    parts = ["<h2>Checks</h2>"]
    for qid, qtitle in order:
        group = [t for t in tests if t.question == qid]
        if not group:
            continue
        shown = [(t, _shown_score(t, manual, scores)) for t in group]
        got, best = sum(s for _, s in shown if s is not None), sum(t.max_score for t, s in shown if s is not None)
        heading = _esc(qtitle) if qtitle == qid else f"{_esc(qid)}: {_esc(qtitle)}"
        rows = "".join(_manual_rows(t, manual.get(t.name), scores.get(t.name)) if t.manual
                       else _check_rows(t, show_hidden, scores.get(t.name)) for t in group)
        parts.append(f'<h3>{heading} <span class="muted">({_num(got)} / {_num(best)})</span></h3>'
                     '<table class="checks"><thead><tr><th>Check</th><th>Status</th><th class="num">Score</th>'
                     f"</tr></thead><tbody>{rows}</tbody></table>")
    if not show_hidden and any(t.hidden for t in tests):
        parts.append('<p class="muted">Hidden checks show only their status and score.</p>')
    return "".join(parts)


def _manual_rows(check: CheckResult, graded: Mapping[str, Any] | None, override: float | None) -> str:
    """A manual part: pending, or the rubric items that applied, the adjustment and the TA's comment."""
    name = _esc(check.name) + ' <span class="tag">written answer</span>'
    if check.description:
        name += f'<div class="desc">{_esc(check.description)}</div>'
    if graded is None and override is None:
        status = "skipped" if check.status == "skipped" else "pending"
        label = "not graded" if status == "skipped" else "waiting for a TA"
        row = (f'<tr><td>{name}</td><td><span class="badge {status}">{label}</span></td>'
               f'<td class="num">– / {_num(check.max_score)}</td></tr>')
        return row + (f'<tr class="more"><td colspan="3">{_pre(check.output)}</td></tr>' if check.output else "")
    score = override if override is not None else float((graded or {}).get("score", 0.0))
    row = (f'<tr><td>{name}</td><td><span class="badge graded">graded</span></td>'
           f'<td class="num">{_num(score)} / {_num(check.max_score)}</td></tr>')
    more = []
    if graded is not None:
        items = [i for i in graded.get("items") or [] if isinstance(i, Mapping)]
        lines = "".join(f'<li><span class="pts">{_signed(float(i.get("points", 0)))}</span>'
                        f"{_esc(i.get('description', ''))}</li>" for i in items)
        adjustment = float(graded.get("adjustment") or 0.0)
        if adjustment:
            lines += f'<li><span class="pts">{_signed(adjustment)}</span>point adjustment</li>'
        more.append(f'<ul class="rubric">{lines}</ul>' if lines else '<p class="desc">No rubric item applied.</p>')
        if str(graded.get("comment") or "").strip():
            more.append(f'<div class="comment">{_esc(graded["comment"])}</div>')
    if override is not None:
        more.append(f'<p class="desc">Score set by the course staff: {_num(override)}.</p>')
    return row + f'<tr class="more"><td colspan="3">{"".join(more)}</td></tr>'


def _check_rows(check: CheckResult, show_hidden: bool, override: float | None = None) -> str:
    reveal = show_hidden or not check.hidden
    name = _esc(check.name) + (' <span class="tag">hidden</span>' if check.hidden else "")
    if reveal and check.description:
        name += f'<div class="desc">{_esc(check.description)}</div>'
    status = check.status if check.status in CHECK_STATUSES else "other"
    shown = check.score if override is None else override
    row = (f'<tr><td>{name}</td><td><span class="badge {status}">{_esc(check.status)}</span></td>'
           f'<td class="num">{_num(shown)} / {_num(check.max_score)}</td></tr>')
    more = []
    if override is not None and abs(override - check.score) > 1e-9:
        more.append(f'<p class="desc">Score set by the course staff: {_num(override)} (the check gave '
                    f"{_num(check.score)}).</p>")
    if reveal:
        if check.output.strip():
            more.append(_pre(check.output))
        more.extend(_figure(a.mime, a.data_b64, a.caption or a.name, artifact=True) for a in check.artifacts)
    if show_hidden:
        if check.details:
            more.append('<div class="desc">Details (instructors only)</div>' + _pre(_json(check.details)))
        if check.internal_error:
            more.append('<div class="desc">Internal error (instructors only)</div>' + _pre(check.internal_error))
    return row + (f'<tr class="more"><td colspan="3">{"".join(more)}</td></tr>' if more else "")


def _notebook(nb: Mapping[str, Any], statuses: dict[int, str]) -> str:
    # ``statuses`` is keyed by CellRun.index, the cell's 0-based position in the notebook.
    # The notebook comes back from the student's process: trust none of its structure.
    cells = nb.get("cells")
    if not isinstance(cells, list):
        return ""
    parts = [f'<h2>Your notebook as executed</h2><p class="muted">Cells: {len(cells)}.</p>']
    size = 0
    for i, cell in enumerate(cells):
        if size > MAX_NOTEBOOK_CHARS:
            parts.append(f'<div class="notes" role="note"><strong>Notebook truncated:</strong> this page shows the '
                         f"notebook up to {MAX_NOTEBOOK_CHARS / 1e6:g} MB, cells 1 to {i:,}; the other "
                         f"{len(cells) - i:,} of its {len(cells):,} cells are not shown (the results above count "
                         "them all).</div>")
            break
        if not isinstance(cell, Mapping):
            continue
        status = statuses.get(i, "")
        kind = cell.get("cell_type")
        label = f"Cell {i + 1}"
        if kind == "code":
            count = cell.get("execution_count")
            label += f" · In [{count if isinstance(count, int) else ' '}]"
        if status and status != "ok":
            label += f" · {status}"
        body = _pre(_text(cell.get("source")), "md" if kind != "code" else "")
        if kind == "code" and isinstance(cell.get("outputs"), list):
            body += "".join(_output(o) for o in cell["outputs"] if isinstance(o, Mapping))
        css = "cell failed-cell" if status in ("error", "timeout") else "cell"
        parts.append(f'<div class="{css}"><div class="muted">{_esc(label)}</div>{body}</div>')
        size += len(parts[-1])
    return "".join(parts)


def _output(out: Mapping[str, Any]) -> str:
    kind = out.get("output_type")
    if kind == "stream":
        return _pre(_text(out.get("text")), "stderr" if out.get("name") == "stderr" else "")
    if kind == "error":
        head = f"{_text(out.get('ename'))}: {_text(out.get('evalue'))}"
        tb = out.get("traceback")
        lines = [_text(line) for line in tb] if isinstance(tb, list) else []
        return _pre("\n".join([head, *lines]) if lines else head, "tb")
    if kind in ("execute_result", "display_data"):
        data = out.get("data")
        if not isinstance(data, Mapping):
            return ""
        for mime in _IMAGE_SIGNATURES:
            if mime in data:
                return _figure(mime, _text(data[mime]), "")
        if "text/plain" in data:
            return _pre(_text(data["text/plain"]))
        return f'<p class="muted">[output of type {_esc(", ".join(map(str, data)))} not shown]</p>'
    return ""


def _figure(mime: str, data_b64: str, caption: str, *, artifact: bool = False) -> str:
    """An ``<img>`` from base64 data, or a note saying why it is not shown (SVG: checks' artifacts only)."""
    try:
        raw = base64.b64decode("".join(data_b64.split()), validate=True)
    except (binascii.Error, ValueError):
        raw = b""
    if len(raw) > _MAX_IMAGE_BYTES:
        return f'<p class="muted">[image of {len(raw):,} bytes not shown: larger than {_MAX_IMAGE_BYTES:,}]</p>'
    valid = _inert_svg(raw) if mime == _SVG and artifact else raw.startswith(_IMAGE_SIGNATURES.get(mime, ()))
    if not valid:
        return f'<p class="muted">[image {_esc(caption)} could not be shown: not valid {_esc(mime)} data]</p>'
    # Re-encoded, so the attribute holds nothing but the base64 alphabet whatever the input was.
    src = f"data:{mime};base64,{base64.b64encode(raw).decode('ascii')}"
    cap = f"<figcaption>{_esc(caption)}</figcaption>" if caption else ""
    return f'<figure><img src="{src}" alt="{_esc(caption or "output image")}">{cap}</figure>'


def _inert_svg(raw: bytes) -> bool:
    """Whether ``raw`` is an SVG document of shapes and text only: no DTD or entities, scripts, links,
    styles, foreign content, event handlers or references to anything outside it."""

    if b"<!" in raw or b"<?xml-stylesheet" in raw:  # DOCTYPE, ENTITY, CDATA: nothing a drawn chart needs
        return False
    try:
        root = ET.fromstring(raw)  # noqa: S314 - a check's own SVG, size-capped; expat refuses entity expansion bombs
    except ET.ParseError:
        return False
    if root.tag != _SVG_NS + "svg":
        return False
    for element in root.iter():
        if not isinstance(element.tag, str) or not element.tag.startswith(_SVG_NS) or \
                element.tag[len(_SVG_NS):] not in _SVG_ELEMENTS:
            return False
        for name, value in element.attrib.items():
            lowered = value.lower()
            if name.lower().startswith("on") or name.endswith("href") or name in ("style", "class") or \
                    "url(" in lowered or "javascript:" in lowered:
                return False
    return True


def _pre(text: str, css: str = "") -> str:
    note = ""
    if len(text) > MAX_OUTPUT_CHARS:
        note = (f'<p class="muted">[truncated: showing the first {MAX_OUTPUT_CHARS:,} of {len(text):,} '
                "characters]</p>")
        text = text[:MAX_OUTPUT_CHARS]
    cls = f' class="{css}"' if css else ""
    return f"<pre{cls}>{_esc(text)}</pre>{note}"


STUDENT_SEEDS = frozenset({"base", "notebook", "PYTHONHASHSEED"})
"""The seeds a student's own feedback shows: those of the notebook's run, none of a check's attempts."""


def _details(summary: str, body: str) -> str:
    return f"<details><summary>{_esc(summary)}</summary>{body}</details>"


def _table(mapping: Mapping[str, Any]) -> str:
    rows = "".join(f"<tr><th>{_esc(k)}</th><td>{_esc(v if isinstance(v, str) else _json(v))}</td></tr>"
                   for k, v in mapping.items())
    return f"<table>{rows}</table>"


def _text(value: Any) -> str:
    """nbformat text: a string or a list of strings (multiline)."""
    if isinstance(value, str):
        return value
    if isinstance(value, Iterable) and not isinstance(value, (bytes, Mapping)):
        return "".join(v for v in value if isinstance(v, str))
    return "" if value is None else str(value)


def _esc(value: Any) -> str:
    return html.escape(_CONTROL_RE.sub("", str(value)), quote=True)


def _json(value: Any) -> str:
    return json.dumps(value, indent=1, sort_keys=True, default=str, ensure_ascii=False)


def _num(x: float) -> str:
    return f"{round(x, 2):g}"


def _signed(x: float) -> str:
    return ("+" if x > 0 else "−" if x < 0 else "") + _num(abs(x))
