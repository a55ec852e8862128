"""Grading written answers in the portal, question by question, with shared rubrics.

A TA opens one manual part of an assignment and goes through every student's
answer to it: the answer rendered (markdown with maths, or code with its
outputs), the rubric items to tick (keys 1 to 9 and 0), a point adjustment, a
comment, previous / next, the progress, and an option to hide students' names.
Opening an answer (a GET) claims nothing; "next" (a POST) claims the answer it
hands out, so two TAs are never handed the same one, a TA's first edit of an
answer claims it (the page's script posts to ``claim``; without the script, the
*Claim* button or the save), "next" skips answers another TA holds, and a save
names the version it was based on, so two TAs never overwrite each other
(:mod:`grader.records.manual_store`). A GET must not claim: a link prefetcher, a
TA reading through the answers or a page left open in a tab would otherwise keep
answers from the others for :data:`~grader.records.manual_store.CLAIM_TTL_S`.
Editing a rubric item re-scores every answer that has it; the rubric page shows
the history.

Every route is :func:`~grader.portal.app.staff_only`. Answers are addressed by
the gradebook id of the student's current submission, so that a URL does not
name the student when names are hidden.

Also here: :func:`live_feedback`, the feedback page of a submission of an
assignment with manual parts (or overrides), rendered when it is viewed, with
the TAs' gradings once grades are released.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from flask import Blueprint, Flask, abort, flash, g, redirect, render_template, request, session, url_for
from markupsafe import Markup

from grader.core.errors import GraderError, NotebookError, UsageError
from grader.course.config import Assignment, ManualPart
from grader.course.notebook import read_notebook
from grader.manual.answers import marked_cells
from grader.manual.render import render_answer, render_cell
from grader.outputs.feedback import render_feedback
from grader.portal.auth import staff_only
from grader.portal.context import portal
from grader.portal.pages import read_executed
from grader.records.manual_store import CLAIM_TTL_S, AnswerRow, GradingConflict, ManualBook

bp = Blueprint("manual", __name__, url_prefix="/staff/assignments/<name>/manual")

_HIDE_KEY = "manual_hide_names"


def install(app: Flask) -> None:
    """Register the grading pages and the template helpers the shared templates call."""
    app.register_blueprint(bp)
    app.jinja_env.globals.update(manual_panel=_panel, open_regrades=_open_regrades)


def _book() -> ManualBook:
    return ManualBook(portal().book)


def _assignment(name: str) -> Assignment:
    assignment = portal().assignments.get(name)
    if assignment is None or not assignment.manual:
        abort(404)
    _book().ensure(assignment)
    return assignment


def _part(assignment: Assignment, part: str) -> ManualPart:
    try:
        return assignment.manual_part(part)
    except UsageError:
        abort(404)


def _hide() -> bool:
    return bool(session.get(_HIDE_KEY))


def _order(rows: list[AnswerRow], part: str) -> list[AnswerRow]:
    """By student id; with names hidden, by a hash, so that the order tells nothing about who is who."""
    if not _hide():
        return sorted(rows, key=lambda r: r.student)
    return sorted(rows, key=lambda r: hashlib.sha256(f"{part}\0{r.student}".encode()).hexdigest())


def _label(row: AnswerRow, position: int) -> str:
    if _hide():
        return f"Answer {position}"
    person = portal().store.user(row.student)
    return f"{row.student} ({person.name})" if person is not None and person.name != row.student else row.student


def _progress(rows: list[AnswerRow]) -> dict[str, int]:
    me = g.user.id
    return {"total": len(rows), "graded": sum(r.status == "graded" for r in rows),
            "changed": sum(r.status == "changed" for r in rows),
            "held": sum(r.claimed_by not in (None, me) and r.status != "graded" for r in rows)}


def _panel(assignment: Assignment) -> dict[str, Any] | None:
    """For the staff gradebook page: each manual part's progress (``None`` without manual parts)."""
    if not assignment.manual:
        return None
    book = _book()
    book.ensure(assignment)
    parts = []
    for part in assignment.manual:
        rows = book.answers(assignment.name, part.name)
        graded = sum(r.status == "graded" for r in rows)
        parts.append({"part": part, "progress": {"total": len(rows), "graded": graded}})
    requests = book.requests(assignment=assignment.name, state="open")
    return {"parts": parts, "open_regrades": len(requests)}


def _open_regrades() -> int:
    return len(_book().requests(state="open"))


# --------------------------------------------------------------------- the pages


@bp.get("")
@staff_only
def overview(name: str) -> Any:
    assignment = _assignment(name)
    return render_template("manual/overview.html", assignment=assignment, panel=_panel(assignment))


@bp.post("/hide-names")
@staff_only
def hide_names(name: str) -> Any:
    session[_HIDE_KEY] = request.form.get("hide") == "1"
    back = request.form.get("next", "")
    if back.startswith("/staff/") and "//" not in back and "\\" not in back:
        return redirect(back, 303)
    return redirect(url_for("manual.overview", name=name), 303)


@bp.get("/<part>")
@staff_only
def answers(name: str, part: str) -> Any:
    assignment = _assignment(name)
    spec = _part(assignment, part)
    rows = _order(_book().answers(name, part), part)
    listed = [{"row": r, "label": _label(r, k)} for k, r in enumerate(rows, start=1)]
    return render_template("manual/answers.html", assignment=assignment, part=spec, rows=listed,
                           progress=_progress(rows), hide=_hide(), me=g.user.id)


@bp.get("/<part>/next")
@staff_only
def next_answer_page(name: str, part: str) -> Any:
    """A GET claims nothing: an old link or bookmark to "next" lands on the list, whose button posts."""
    _part(_assignment(name), part)
    return redirect(url_for("manual.answers", name=name, part=part), 303)


@bp.post("/<part>/next")
@staff_only
def next_answer(name: str, part: str) -> Any:
    """Claim the next answer to grade for the signed-in TA and go to it."""
    assignment = _assignment(name)
    _part(assignment, part)
    return _claim_next(name, part, request.form.get("after", type=int) or request.args.get("after", type=int))


def _claim_next(name: str, part: str, after_sid: int | None) -> Any:
    book = _book()
    rows = _order(book.answers(name, part), part)
    by_id = {r.submission_id: r for r in rows}
    after = by_id.get(after_sid or -1)
    student = book.next_answer(name, part, g.user.id, [r.student for r in rows], after=after.student if after else None)
    if student is None:
        flash("Every answer to this part is graded (or being graded by another TA).")
        return redirect(url_for("manual.answers", name=name, part=part), 303)
    sid = next(r.submission_id for r in rows if r.student == student)
    return redirect(url_for("manual.grade", name=name, part=part, sid=sid), 303)


def _grade_page(assignment: Assignment, spec: ManualPart, sid: int, *, status: int = 200, error: str | None = None,
                form: Mapping[str, Any] | None = None) -> Any:
    book = _book()
    rows = _order(book.answers(assignment.name, spec.name), spec.name)
    position = next((k for k, r in enumerate(rows) if r.submission_id == sid), None)
    if position is None:
        abort(404)
    row = rows[position]
    # Shown, never taken: a GET claims nothing (the first edit does, see claim()).
    holder = row.claimed_by if row.claimed_by not in (None, g.user.id) and row.status != "graded" else None
    rubric = book.rubric(assignment.name, spec.name)
    grading = row.grading
    applied = set(form["items"]) if form is not None else set(grading.item_ids if grading else ())
    answer = book.answer(assignment.name, spec.name, row.student)
    return render_template(
        "manual/grade.html", assignment=assignment, part=spec, row=row, label=_label(row, position + 1),
        position=position + 1, progress=_progress(rows), rubric=rubric, applied=applied, grading=grading,
        comment=form["comment"] if form is not None else (grading.comment if grading else ""),
        adjustment=form["adjustment"] if form is not None else (grading.adjustment if grading else 0.0),
        version=grading.version if grading else 0, holder=holder, mine=row.claimed_by == g.user.id, hide=_hide(),
        error=error,
        answer_html=Markup(render_answer(answer)),  # noqa: S704 - render_answer escapes and sanitises everything
        reference_html=_reference(assignment, spec.name),
        prev_sid=rows[position - 1].submission_id if position > 0 else None,
        next_sid=rows[position + 1].submission_id if position + 1 < len(rows) else None,
        log=book.grading_log(assignment.name, spec.name, row.student)[-5:],
        base=0.0 if spec.scoring == "positive" else spec.points,
    ), status


@bp.get("/<part>/answers/<int:sid>")
@staff_only
def grade(name: str, part: str, sid: int) -> Any:
    assignment = _assignment(name)
    return _grade_page(assignment, _part(assignment, part), sid)


@bp.post("/<part>/answers/<int:sid>/claim")
@staff_only
def claim(name: str, part: str, sid: int) -> Any:
    """Claim an answer for the signed-in TA (the grading page's script posts here on the first edit).

    Answers ``{"claimed": true}``, or ``{"claimed": false, "held_by": "tom"}`` when another TA holds it.
    """
    _part(_assignment(name), part)
    book = _book()
    row = next((r for r in book.answers(name, part) if r.submission_id == sid), None)
    if row is None:
        abort(404)
    holder = book.claim(name, part, row.student, g.user.id)
    return {"claimed": holder is None, "held_by": holder}


@bp.post("/<part>/answers/<int:sid>")
@staff_only
def save(name: str, part: str, sid: int) -> Any:
    assignment = _assignment(name)
    spec = _part(assignment, part)
    book = _book()
    row = next((r for r in book.answers(name, part) if r.submission_id == sid), None)
    if row is None:
        abort(404)
    try:
        items = sorted({int(i) for i in request.form.getlist("item")})
        adjustment = float(request.form.get("adjustment") or 0)
        version = int(request.form.get("version") or 0)
    except ValueError:
        abort(400, description="The grading form was damaged: reload the page and grade again.")
    comment = request.form.get("comment", "")
    action = request.form.get("action", "save")
    if action == "claim":  # the Claim button (pages without the script): claim, save nothing
        holder = book.claim(name, part, row.student, g.user.id)
        flash(f"{holder} holds this answer: your save is refused if they save first." if holder else
              "You hold this answer: other TAs' \u201cnext\u201d passes it by until you save (or for "
              f"{CLAIM_TTL_S / 60:g} minutes).")
        return redirect(url_for("manual.grade", name=name, part=part, sid=sid), 303)
    form = {"items": items, "adjustment": adjustment, "comment": comment}
    old = row.grading
    unchanged = old is not None and row.status == "graded" and (list(old.item_ids), old.adjustment, old.comment) == (
        items, adjustment, comment.replace("\r\n", "\n").strip())
    untouched = old is None and not items and not adjustment and not comment.strip()
    if action == "save" or not (unchanged or untouched):
        try:
            book.save(name, part, row.student, answer_sha256=request.form.get("answer_sha256", ""), item_ids=items,
                      adjustment=adjustment, comment=comment, grader=g.user.id, expected_version=version)
        except GradingConflict as exc:
            return _grade_page(assignment, spec, sid, status=409, error=exc.message)
        except UsageError as exc:
            return _grade_page(assignment, spec, sid, status=400, error=exc.message, form=form)
    else:
        book.release_claim(name, part, row.student, g.user.id)
    if action == "next":
        # Claimed here, in this POST: the page it leads to (a GET) claims nothing.
        return _claim_next(name, part, sid)
    if action in ("prev", "forward"):
        target = request.form.get("target", type=int)
        if target:
            return redirect(url_for("manual.grade", name=name, part=part, sid=target), 303)
    flash("Grading saved.")
    return redirect(url_for("manual.grade", name=name, part=part, sid=sid), 303)


# --------------------------------------------------------------------- rubric


@bp.get("/<part>/rubric")
@staff_only
def rubric(name: str, part: str) -> Any:
    assignment = _assignment(name)
    spec = _part(assignment, part)
    book = _book()
    items = book.rubric(name, part, deleted=True)
    return render_template("manual/rubric.html", assignment=assignment, part=spec, items=items,
                           usage=book.item_usage(name, part), history=list(reversed(book.history(name, part))),
                           descriptions={i.id: i.description for i in items})


def _back(name: str, part: str) -> Any:
    back = request.form.get("next", "")
    if back.startswith("/staff/") and "//" not in back and "\\" not in back:
        return redirect(back, 303)
    return redirect(url_for("manual.rubric", name=name, part=part), 303)


@bp.post("/<part>/rubric")
@staff_only
def add_item(name: str, part: str) -> Any:
    _part(_assignment(name), part)
    try:
        # The store parses the form's text into points (its ``_item_fields``), but annotates the argument ``float``.
        points = request.form.get("points", "")
        item = _book().add_item(name, part, request.form.get("description", ""), points,  # type: ignore[arg-type]
                                g.user.id)
    except UsageError as exc:
        flash(f"The item was not added: {exc.message}")
    else:
        flash(f"Rubric item added: {item.description} ({item.points:+g}).")
    return _back(name, part)


@bp.post("/<part>/rubric/<int:item_id>")
@staff_only
def change_item(name: str, part: str, item_id: int) -> Any:
    _part(_assignment(name), part)
    book = _book()
    item = book.item(item_id)
    if item is None or item.assignment != name or item.part != part:
        abort(404)
    try:
        if request.form.get("action") == "delete":
            affected = book.delete_item(item_id, author=g.user.id)
            flash(f"Item deleted; {affected} graded answer(s) that had it were re-scored.")
        else:
            affected = book.change_item(item_id, author=g.user.id, description=request.form.get("description"),
                                        points=request.form.get("points"))  # type: ignore[arg-type]
            flash(f"Item saved; {affected} graded answer(s) that have it were re-scored.")
    except UsageError as exc:
        flash(f"The item was not changed: {exc.message}")
    return _back(name, part)


# --------------------------------------------------------------------- the reference answer, live feedback


_REFERENCE_CACHE: dict[tuple[str, float], dict[str, str]] = {}


def _reference(assignment: Assignment, part: str) -> Markup | None:
    """The solution notebook's answer cell, rendered (staff only: the solution is private)."""
    path = assignment.solution_notebook
    if path is None:
        return None
    try:
        key = (str(path), path.stat().st_mtime)
    except OSError:
        return None
    if key not in _REFERENCE_CACHE:
        try:
            nb, _ = read_notebook(path)
        except NotebookError:
            return None
        _REFERENCE_CACHE.clear()
        _REFERENCE_CACHE[key] = {name: "".join(render_cell(_without_markers(nb.cells[i])) for i in indices)
                                 for name, indices in marked_cells(nb).items()}
    html = _REFERENCE_CACHE[key].get(part)
    return Markup(html) if html else None  # noqa: S704 - rendered by grader.manual.render, which escapes


_MARKERS = ("<!-- BEGIN SOLUTION -->", "<!-- END SOLUTION -->", "### BEGIN SOLUTION", "### END SOLUTION")


def _without_markers(cell: Mapping[str, Any]) -> dict[str, Any]:
    source = "".join(cell.get("source", "")) if isinstance(cell.get("source"), list) else str(cell.get("source", ""))
    return {**cell, "source": "\n".join(line for line in source.split("\n") if line.strip() not in _MARKERS)}


def live_feedback(sub: Any, assignment: Assignment, *, staff: bool, released: bool,
                  folder: Path) -> str | None:
    """The feedback page of a portal submission, rendered now with the gradings and overrides in force.

    ``None`` when the pre-rendered page says it all: the assignment has no manual parts and no override
    applies to this submission, or it is the public (unreleased) view. Gradings and overrides are shown only
    on the submission that counts (the student's latest), and to students only once grades are released.
    """

    if not (staff or released):
        return None
    p = portal()
    grade = next((r for r in p.book.effective_scores(assignment.name) if r["student"] == sub.student), None)
    counts = grade is not None and grade["sha256"] == sub.sha256
    if not assignment.manual and not (counts and grade and grade["overridden"]):
        return None
    result = p.book.result(sub.assignment, sub.student, sub.sha256)
    if result is None:
        return None
    result.executed_notebook = read_executed(folder)
    manual: dict[str, Any] = {}
    scores: dict[str, float] = {}
    if counts and grade is not None:
        try:
            manual = ManualBook(p.book).feedback(assignment.name, sub.student)
        except GraderError:
            manual = {}
        by_name = {t.name: t for t in result.tests}
        scores = {n: s for n, s in grade["checks"].items()
                  if n in by_name and ((by_name[n].manual and n not in manual and not grade["manual"][n]["pending"])
                                       or (not by_name[n].manual and abs(s - by_name[n].score) > 1e-9))}
    return render_feedback(result, title=assignment.title, questions=[(q.id, q.title) for q in assignment.questions],
                           show_hidden_details=staff, manual=manual, scores=scores)
