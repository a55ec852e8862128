"""The class report: one self-contained HTML page about a whole batch, for instructors.

Presentation only, like :mod:`grader.outputs.feedback`: everything comes from stored
results, gradebook rows and similarity pairs; nothing here decides a score.
The page needs no network and no JavaScript (inline CSS, charts as inline SVG
from :mod:`grader.core.svgcharts`) and carries a Content-Security-Policy that
forbids scripts. Student ids, error messages and
code all come from students, so every string goes through :func:`html.escape`.

Sections: summary (submissions, mean, median, highest and lowest score),
score histogram, pass rate per check (table and chart), failures by kind per
check (wrong answer, error, timeout, not run), the slowest submissions,
submissions that could not be graded, groups of submissions sharing one source
(clusters), similar pairs with their shared code side by side (and, for an assignment with per-student parameters, the
submissions holding another student's numbers or answers,
:mod:`grader.outputs.copies`), late submissions, and the written answers graded by TAs (per
manual part: how many are graded, the mean score, and how often each rubric
item was applied; regrade requests per check and part). The same inputs give the same page, byte
for byte, except the one line ``<p class="generated">Generated at ...</p>``.
"""

from __future__ import annotations

import datetime as dt
import html
import re
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from grader.core import svgcharts
from grader.core.results import CheckResult, SubmissionResult, write_bytes_atomic
from grader.course.config import Assignment
from grader.outputs.copies import class_parameters
from grader.outputs.exports import final_score
from grader.outputs.similarity import Cluster, Pair, compare, template_code
from grader.records.gradebook import Gradebook
from grader.records.manual_store import ManualBook
from grader.records.scoring import format_duration

if TYPE_CHECKING:
    from grader.outputs.copies import ParameterMatch

__all__ = ["FAILURE_KINDS", "failure_kind", "manual_summary", "render_class_report", "similarity_settings",
           "write_class_report"]

FAILURE_KINDS = ("wrong answer", "error", "timeout", "not run")
_MAX_TEXT = 4_000
_MAX_PAIRS = 50
_MAX_FRAGMENTS = 5
_MAX_MEMBERS = 100
_SLOWEST = 10
_CONTROL_RE = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]|[\x00-\x08\x0b-\x1f\x7f]")
_CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; base-uri 'none'; form-action 'none'"
_CSS = """
:root { --ok: #1a7f37; --bad: #cf222e; --err: #9a6700; --time: #8250df; --skip: #6e7781; --line: #d0d7de; }
* { box-sizing: border-box; }
body { font: 15px/1.5 system-ui, -apple-system, "Segoe UI", sans-serif; color: #1f2328; max-width: 72rem;
       margin: 2rem auto; padding: 0 1rem; }
h1 { font-size: 1.6rem; margin: 0 0 .25rem; } h2 { font-size: 1.25rem; margin-top: 2.2rem; }
h3 { font-size: 1.05rem; margin: 1.5rem 0 .5rem; }
.meta, .muted, .generated { color: #57606a; } .generated { font-size: .85em; }
.cards { display: flex; flex-wrap: wrap; gap: .75rem; margin: 1rem 0; }
.card { border: 1px solid var(--line); border-radius: .4rem; padding: .5rem .9rem; min-width: 8rem; }
.card b { display: block; font-size: 1.3rem; }
table { border-collapse: collapse; width: 100%; margin: .5rem 0; }
th, td { text-align: left; padding: .3rem .5rem; border-bottom: 1px solid var(--line); vertical-align: top; }
td.num, th.num { text-align: right; white-space: nowrap; }
td.bad { color: var(--bad); font-weight: 600; }
pre { background: #f6f8fa; border: 1px solid var(--line); border-radius: .3rem; padding: .5rem .75rem;
      white-space: pre-wrap; overflow-wrap: anywhere; font: 12px/1.4 ui-monospace, Menlo, Consolas, monospace;
      margin: .3rem 0; }
.side { display: grid; grid-template-columns: 1fr 1fr; gap: .75rem; }
.pair { border-left: 3px solid var(--err); padding-left: .75rem; margin: 1.25rem 0; }
img, figure svg { max-width: 100%; height: auto; }
@media print { body { margin: 0; max-width: none; } .pair, tr, pre, figure { break-inside: avoid; } }
"""


def failure_kind(check: CheckResult) -> str:
    """``passed``, or how a check failed: ``wrong answer``, ``error`` (a crash), ``timeout`` or ``not run``.

    >>> failure_kind(CheckResult("c", "q1", 0.0, 1.0, "error", "not run: an earlier cell failed", "visible"))
    'not run'
    """
    if check.status == "passed":
        return "passed"
    if check.status == "timeout":
        return "timeout"
    if check.status == "skipped" or check.output.lstrip().lower().startswith("not run"):
        return "not run"
    if check.status == "error":
        return "error"
    return "wrong answer"


def render_class_report(assignment: Assignment, rows: Sequence[SubmissionResult],
                        similar_pairs: Sequence[Pair] = (), *,
                        grades: Mapping[str, Mapping[str, Any]] | None = None,
                        generated_at: str | None = None, manual: Sequence[Mapping[str, Any]] = (),
                        regrades: Mapping[str, Mapping[str, int]] | None = None,
                        parameter_matches: Sequence[ParameterMatch] | None = None,
                        clusters: Sequence[Cluster] = ()) -> str:
    """Render the class report as a self-contained HTML document.

    Args:
        assignment: the assignment (title, checks in order, max score).
        rows: the result of each student's current submission.
        similar_pairs: from :func:`grader.outputs.similarity.find_similar`.
        clusters: groups of submissions sharing one source (:func:`grader.outputs.similarity.compare`),
            shown before the pairs.
        parameter_matches: submissions holding another student's per-student parameters or
            answers (:meth:`grader.outputs.copies.ClassParameters.matches`); ``None`` when the assignment
            has no per-student parameters.
        grades: student id to their :meth:`Gradebook.effective_scores` row;
            when given, scores are final ones (overrides and late penalty
            applied) and the late section is shown.
        generated_at: the time shown on the "generated at" line; default now.
        manual: per manual part, ``{"part", "points", "answers", "graded", "mean", "items"}`` with items
            ``{"description", "points", "applied"}`` (from :func:`manual_summary`).
        regrades: check or part name to the count of regrade requests per state.
    """
    results = sorted(rows, key=lambda r: (r.student.casefold(), r.student))
    grades = grades or {}
    when = generated_at or dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat()
    parts = [
        f"<header><h1>{_esc(assignment.title)}: class report</h1>"
        f'<p class="meta">Assignment <strong>{_esc(assignment.name)}</strong>, version '
        f"{_esc(assignment.version)}, {len(assignment.checks)} checks, {_num(assignment.max_score)} points.</p>"
        f'<p class="generated">Generated at {_esc(when)}</p></header>',
        _summary(assignment, results, grades),
        _checks(assignment, results),
        _slowest(results),
        _failed(results),
        _similarity(similar_pairs, clusters),
        _parameter_matches(parameter_matches, rows),
        _manual(manual, regrades or {}),
    ]
    if grades:
        parts.append(_late(grades))
    return ('<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">\n'
            '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f"<title>{_esc(assignment.title)}: class report</title>\n<style>{_CSS}</style>\n</head>\n"
            "<body>\n" + "\n".join(p for p in parts if p) + "\n</body>\n</html>\n")


def write_class_report(book: Gradebook, assignment: Assignment, out_dir: Path,
                       submissions_code: Mapping[str, str] | None = None, *, template: str | None = None,
                       generated_at: str | None = None, students: Sequence[str] = ()) -> Path:
    """Write ``out_dir/report.html`` for the students' current submissions and return its path.

    Args:
        book: the gradebook.
        assignment: the assignment; an optional ``[similarity]`` table sets
            ``k``, ``w``, ``threshold`` and ``max_shared`` (see :func:`similarity_settings`).
        out_dir: the batch's output folder.
        submissions_code: student id to the code they wrote
            (:func:`grader.outputs.similarity.collect_solution_code`); ``None`` skips
            the similarity check. Students without a current submission are ignored.
        template: the template's code; default the code cells of
            ``assignment.template_notebook``.
        generated_at: see :func:`render_class_report`.
        students: more students of the class (a roster) whose per-student parameters a
            submission may hold, besides those with a submission.
    """
    current = book.effective_scores(assignment.name)
    grades = {g["student"]: g for g in current}
    rows = [r for g in current if (r := book.result(assignment.name, g["student"], g["sha256"])) is not None]
    pairs: list[Pair] = []
    clusters: list[Cluster] = []
    if submissions_code:
        code = {s: c for s, c in submissions_code.items() if s in grades}
        given = template if template is not None else template_code(assignment.template_notebook)
        found = compare(code, given, **similarity_settings(assignment))
        pairs, clusters = found.pairs, found.clusters
    matches = None
    if assignment.parameters is not None:
        known = class_parameters(assignment, sorted({*grades, *students}))
        matches = [m for r in rows for m in known.matches(r.student, r.parameters)] if known is not None else []
    summary, regrades = manual_summary(book, assignment)
    page = render_class_report(assignment, rows, pairs, grades=grades, generated_at=generated_at, manual=summary,
                               regrades=regrades, parameter_matches=matches, clusters=clusters)
    path = Path(out_dir) / "report.html"
    write_bytes_atomic(path, page.encode("utf-8"))
    return path


def manual_summary(book: Gradebook, assignment: Assignment) -> tuple[list[dict[str, Any]], dict[str, dict[str, int]]]:
    """The manual parts' grading progress and rubric use, and the regrade requests per check or part."""

    manual = ManualBook(book)
    regrades: dict[str, dict[str, int]] = {}
    for request in manual.requests(assignment=assignment.name):
        counts = regrades.setdefault(request.target, {})
        counts[request.state] = counts.get(request.state, 0) + 1
    if not assignment.manual:
        return [], regrades
    manual.ensure(assignment)
    out = []
    for part in assignment.manual:
        answers = manual.answers(assignment.name, part.name)
        graded = [a for a in answers if a.status == "graded" and a.score is not None]
        usage = manual.item_usage(assignment.name, part.name)
        items = [{"description": i.description, "points": i.points, "applied": usage.get(i.id, 0)}
                 for i in manual.rubric(assignment.name, part.name)]
        out.append({"part": part.name, "points": part.points, "answers": len(answers), "graded": len(graded),
                    "mean": statistics.fmean(a.score for a in graded if a.score is not None) if graded else None,
                    "items": items})
    return out, regrades


def similarity_settings(assignment: Assignment) -> dict[str, Any]:
    """The ``[similarity]`` table of ``assignment.toml`` (validated when it was loaded) as keyword arguments of
    ``find_similar``: ``k`` and ``w`` (whole numbers >= 1), ``threshold`` (0 to 1), ``max_shared`` (>= 2)."""
    return assignment.similarity.as_kwargs()


# --------------------------------------------------------------------- sections


def _summary(assignment: Assignment, results: list[SubmissionResult], grades: Mapping[str, Mapping[str, Any]]) -> str:
    if not results:
        return "<h2>Summary</h2><p>No submissions have been graded yet.</p>"
    graded = [r for r in results if r.status != "failed"]
    scores = [_score(r, grades) for r in results]
    best = assignment.max_score or max((r.max_score for r in results), default=0.0)
    cards = [("Submissions", str(len(results))), ("Graded", str(len(graded))),
             ("Could not be graded", str(len(results) - len(graded))),
             ("Mean", _num(statistics.fmean(scores))), ("Median", _num(statistics.median(scores))),
             ("Highest", _num(max(scores))), ("Lowest", _num(min(scores))), ("Out of", _num(best))]
    if grades:
        late = sum(1 for g in grades.values() if (g.get("late_days") or 0) > 0)
        overridden = sum(1 for g in grades.values() if g.get("overridden"))
        cards += [("Late", str(late)), ("With overrides", str(overridden))]
    basis = ("Scores are final: instructors' overrides and late penalties applied." if grades
             else "Scores are the checks' raw scores.")
    body = "".join(f'<div class="card">{_esc(k)}<b>{_esc(v)}</b></div>' for k, v in cards)
    chart = _histogram(scores, best)
    return (f'<h2>Summary</h2><div class="cards">{body}</div><p class="muted">{basis}</p>'
            f"<h3>Score distribution</h3>{chart}")


def _checks(assignment: Assignment, results: list[SubmissionResult]) -> str:
    if not results:
        return ""
    names = [c.name for c in assignment.checks]
    names += list(dict.fromkeys(t.name for r in results for t in r.tests if t.name not in names and not t.manual))
    stats = {n: {"n": 0, "passed": 0, "points": 0.0, "max": 0.0, **dict.fromkeys(FAILURE_KINDS, 0)} for n in names}
    for r in results:
        for t in r.tests:
            if t.manual:
                continue  # written answers have their own section
            s = stats[t.name]
            s["n"] += 1
            s[failure_kind(t)] += 1
            s["points"] += t.score
            s["max"] = max(s["max"], t.max_score)
    header = ("<tr><th>Check</th><th class=\"num\">Points</th><th class=\"num\">Pass rate</th>"
              "<th class=\"num\">Passed</th>" + "".join(f'<th class="num">{_esc(k.capitalize())}</th>'
                                                       for k in FAILURE_KINDS)
              + '<th class="num">Mean score</th></tr>')
    body = []
    rates = []
    for name in names:
        s = stats[name]
        rate = s["passed"] / s["n"] if s["n"] else 0.0
        rates.append(rate)
        cells = "".join(f'<td class="num{" bad" if s[k] else ""}">{s[k]}</td>' for k in FAILURE_KINDS)
        mean = s["points"] / s["n"] if s["n"] else 0.0
        body.append(f'<tr><td>{_esc(name)}</td><td class="num">{_num(s["max"])}</td>'
                    f'<td class="num">{100 * rate:.0f}%</td><td class="num">{s["passed"]}</td>{cells}'
                    f'<td class="num">{_num(mean)}</td></tr>')
    chart = _bars(names, rates)
    return ("<h2>Checks</h2><p class=\"muted\">Failures by kind: a wrong answer, an error (the student's code or "
            "process crashed), a timeout, or not run (an earlier failure, or a submission that could not be "
            f"read).</p><table><thead>{header}</thead><tbody>{''.join(body)}</tbody></table>"
            f"<h3>Pass rate per check</h3>{chart}")


def _slowest(results: list[SubmissionResult]) -> str:
    if not results:
        return ""
    slow = sorted(results, key=lambda r: (-r.duration_s, r.student))[:_SLOWEST]
    rows = "".join(f'<tr><td>{_esc(r.student)}</td><td class="num">{r.duration_s:.1f} s</td>'
                   f"<td>{_esc(r.status)}</td><td class=\"num\">"
                   f"{sum(t.status == 'timeout' for t in r.tests)}</td></tr>" for r in slow)
    return ("<h2>Slowest submissions</h2><table><thead><tr><th>Student</th><th class=\"num\">Duration</th>"
            f"<th>Status</th><th class=\"num\">Timeouts</th></tr></thead><tbody>{rows}</tbody></table>")


def _failed(results: list[SubmissionResult]) -> str:
    failed = [r for r in results if r.status == "failed"]
    if not failed:
        return "<h2>Submissions that could not be graded</h2><p>None.</p>"
    rows = "".join(f"<tr><td>{_esc(r.student)}</td><td>{_esc(Path(r.submission_path).name)}</td>"
                   f"<td>{_pre(r.error or 'no reason recorded')}</td></tr>" for r in failed)
    return (f"<h2>Submissions that could not be graded ({len(failed)})</h2><table><thead><tr><th>Student</th>"
            f"<th>File</th><th>Error</th></tr></thead><tbody>{rows}</tbody></table>")


def _similarity(pairs: Sequence[Pair], clusters: Sequence[Cluster] = ()) -> str:
    groups = _clusters(clusters)
    if not pairs:
        return groups + ("<h2>Similar submissions</h2><p>No pair of submissions is above the similarity threshold "
                         "(or the check was not run)" + (", outside the groups above" if clusters else "") + ".</p>")
    count = f"{len(pairs)} pair{'s' if len(pairs) != 1 else ''}"
    parts = [groups, f"<h2>Similar submissions ({count})</h2><p class=\"muted\">Code compared after "
             "renaming every identifier and literal, with the template's own code and code shared by many "
             "students left out. A high score is a reason to look, not proof of copying.</p>"]
    for pair in list(pairs)[:_MAX_PAIRS]:
        parts.append(
            f'<div class="pair"><h3>{_esc(pair.a)} and {_esc(pair.b)}: {100 * pair.similarity:.0f}% similar</h3>'
            f'<p class="muted">{pair.shared} shared fingerprints; {100 * pair.a_coverage:.0f}% of '
            f"{_esc(pair.a)}'s code is in {_esc(pair.b)}'s, {100 * pair.b_coverage:.0f}% of {_esc(pair.b)}'s "
            f"is in {_esc(pair.a)}'s.</p>")
        for frag in pair.fragments[:_MAX_FRAGMENTS]:
            parts.append(
                f'<div class="side"><div><div class="muted">{_esc(pair.a)}, lines {_span(frag.a_lines)}</div>'
                f'{_pre(frag.a_text)}</div><div><div class="muted">{_esc(pair.b)}, lines {_span(frag.b_lines)}'
                f"</div>{_pre(frag.b_text)}</div></div>")
        if len(pair.fragments) > _MAX_FRAGMENTS:
            parts.append(f'<p class="muted">{len(pair.fragments) - _MAX_FRAGMENTS} more shared fragments.</p>')
        parts.append("</div>")
    if len(pairs) > _MAX_PAIRS:
        parts.append(f'<p class="muted">{len(pairs) - _MAX_PAIRS} more pairs not shown.</p>')
    return "".join(parts)


def _clusters(clusters: Sequence[Cluster]) -> str:
    if not clusters:
        return ""
    count = f"{len(clusters)} group{'s' if len(clusters) != 1 else ''}"
    parts = [f"<h2>Groups sharing one source ({count})</h2><p class=\"muted\">Submissions linked to one another "
             "by similar code, counting code shared by many (which the pairs below leave out) but weighting each "
             "stretch by how rare it is in the class, so that what everybody writes counts little. The source is "
             "the member closest to all the others: the original, or the copy nearest to it. A group is a reason "
             "to look, not proof of copying.</p>"]
    for cluster in list(clusters)[:_MAX_PAIRS]:
        near = ", ".join(f"{_esc(s)} ({100 * v:.0f}%)" for s, v in cluster.similarity[:_MAX_MEMBERS])
        more = len(cluster.similarity) - _MAX_MEMBERS
        parts.append(f'<div class="pair"><h3>{len(cluster.members)} submissions around {_esc(cluster.source)}</h3>'
                     f"<p>Similarity to {_esc(cluster.source)}: {near}"
                     + (f" and {more} more" if more > 0 else "") + ".</p>")
        for shared in cluster.shared[:_MAX_FRAGMENTS]:
            parts.append(f'<div class="muted">{_esc(cluster.source)}, lines {_span(shared.lines)}, held by '
                         f"{shared.holders} of {len(cluster.members)}</div>{_pre(shared.text)}")
        parts.append("</div>")
    if len(clusters) > _MAX_PAIRS:
        parts.append(f'<p class="muted">{len(clusters) - _MAX_PAIRS} more groups not shown.</p>')
    return "".join(parts)


def _parameter_matches(matches: Sequence[ParameterMatch] | None, rows: Sequence[SubmissionResult]) -> str:
    if matches is None:
        return ""
    head = "<h3>Per-student parameters: submissions holding another student's numbers</h3>"
    if not matches:
        return (head + "<p>No submission holds another student's parameters (data cells) or their answers "
                "instead of its own.</p>")
    held = {r.student: (r.parameters or {}).get("data_cells", "") for r in rows}
    body = "".join(
        f"<tr><td>{_esc(m.student)}</td><td>{_esc(m.other)}</td><td>{_esc(', '.join(m.evidence))}</td>"
        f"<td>{_esc(held.get(m.student, ''))}</td></tr>" for m in matches)
    return (f"{head}<p class=\"muted\">Every student's numbers are their own, so a submission whose data cells are "
            "exactly those released to another student, or whose stored answers are wrong for its own numbers but "
            "right for another student's, is a reason to look. Answers that many students' numbers share are not "
            "counted.</p><table><thead><tr><th>Submission of</th><th>Holds the parameters of</th><th>Evidence</th>"
            f"<th>Its data cells</th></tr></thead><tbody>{body}</tbody></table>")


def _manual(parts: Sequence[Mapping[str, Any]], regrades: Mapping[str, Mapping[str, int]]) -> str:
    html_parts = []
    if parts:
        html_parts.append("<h2>Written answers, graded by TAs</h2><p class=\"muted\">How often each rubric item was "
                          "applied, among the answers graded so far (an answer changed since its grading counts as "
                          "not graded).</p>")
    for part in parts:
        graded, answers = int(part["graded"]), int(part["answers"])
        mean = "" if part["mean"] is None else f", mean {_num(float(part['mean']))} / {_num(float(part['points']))}"
        rows = "".join(
            f'<tr><td>{_esc(i["description"])}</td><td class="num">{_signed(float(i["points"]))}</td>'
            f'<td class="num">{int(i["applied"])}</td>'
            f'<td class="num">{(100 * int(i["applied"]) / graded) if graded else 0:.0f}%</td></tr>'
            for i in part["items"])
        html_parts.append(
            f'<h3>{_esc(part["part"])} <span class="muted">({graded} of {answers} graded{mean})</span></h3>'
            "<table><thead><tr><th>Rubric item</th><th class=\"num\">Points</th><th class=\"num\">Applied</th>"
            f"<th class=\"num\">Share of graded</th></tr></thead><tbody>"
            f"{rows or '<tr><td colspan=4>No items.</td></tr>'}"
            "</tbody></table>")
    if regrades:
        rows = "".join(f'<tr><td>{_esc(name)}</td><td class="num">{c.get("open", 0)}</td>'
                       f'<td class="num">{c.get("accepted", 0)}</td><td class="num">{c.get("declined", 0)}</td></tr>'
                       for name, c in sorted(regrades.items()))
        html_parts.append("<h2>Regrade requests</h2><table><thead><tr><th>Check or part</th><th class=\"num\">Open"
                          "</th><th class=\"num\">Accepted</th><th class=\"num\">Declined</th></tr></thead>"
                          f"<tbody>{rows}</tbody></table>")
    return "".join(html_parts)


def _signed(x: float) -> str:
    return ("+" if x > 0 else "\u2212" if x < 0 else "") + _num(abs(x))


def _late(grades: Mapping[str, Mapping[str, Any]]) -> str:
    late = sorted(((s, g) for s, g in grades.items() if (g.get("late_days") or 0) > 0),
                  key=lambda item: (-(item[1].get("late_days") or 0), item[0]))
    if not late:
        return "<h2>Late submissions</h2><p>None.</p>"
    rows = "".join(
        f"<tr><td>{_esc(s)}</td><td>{_esc(g.get('submitted_at') or '')}</td>"
        f'<td class="num">{_esc(format_duration(float(g["late_days"]) * 86_400))}</td>'
        f'<td class="num">{_num(float(g.get("penalty") or 0.0))}</td><td class="num">{_num(float(g["score"]))}</td>'
        f'<td class="num">{_num(final_score(g))}</td></tr>' for s, g in late)
    return (f"<h2>Late submissions ({len(late)})</h2><table><thead><tr><th>Student</th><th>Submitted</th>"
            "<th class=\"num\">Late by</th><th class=\"num\">Penalty</th><th class=\"num\">Score</th>"
            f"<th class=\"num\">Final</th></tr></thead><tbody>{rows}</tbody></table>")


# --------------------------------------------------------------------- charts


def _histogram(scores: list[float], best: float) -> str:
    top = best if best > 0 else max(*scores, 1.0)
    # Whole-point assignments get one bar per score; others ten equal bins.
    integral = float(top).is_integer() and top <= 30
    edges = np.arange(-0.5, top + 1.0, 1.0) if integral else np.linspace(0.0, top, 11)
    counts, edges = np.histogram(np.clip(scores, 0.0, top), bins=edges)
    return svgcharts.histogram([int(c) for c in counts], [float(e) for e in edges], label="Histogram of the scores",
                               xlabel="score", ylabel="submissions", integral=integral)


def _bars(names: list[str], rates: list[float]) -> str:
    return svgcharts.horizontal_bars(names, [100 * r for r in rates], label="Pass rate per check",
                                     xlabel="pass rate (%)")


# --------------------------------------------------------------------- helpers


def _score(result: SubmissionResult, grades: Mapping[str, Mapping[str, Any]]) -> float:
    grade = grades.get(result.student)
    return final_score(grade) if grade is not None else max(result.score, 0.0)


def _span(lines: tuple[int, int]) -> str:
    return str(lines[0]) if lines[0] == lines[1] else f"{lines[0]}\u2013{lines[1]}"


def _pre(text: str) -> str:
    note = ""
    if len(text) > _MAX_TEXT:
        note = f'<p class="muted">[truncated: {len(text) - _MAX_TEXT:,} more characters]</p>'
        text = text[:_MAX_TEXT]
    return f"<pre>{_esc(text)}</pre>{note}"


def _esc(value: Any) -> str:
    return html.escape(_CONTROL_RE.sub("", str(value)), quote=True)


def _num(x: float) -> str:
    return f"{round(x, 2):g}"
