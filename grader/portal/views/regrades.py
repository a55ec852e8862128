"""Regrade requests in the portal: students ask about one check or written part, TAs answer.

A student may ask once grades are released, about one check or manual part of
the submission that counts, with a message; while that request is open they
cannot ask about the same item again. They see their requests, and the
replies, on the assignment's page. Staff see the open requests, read the
answer or the check's output, and either change the score (an override whose
reason is the request, so every export carries it) or decline with a reply.

Students never address a request by its id: theirs are listed on their own
assignment page, and every ``/staff/`` route answers 403 to them.
"""

from __future__ import annotations

from typing import Any

from flask import Blueprint, Flask, abort, flash, g, redirect, render_template, request, url_for
from markupsafe import Markup

from grader.core.errors import GraderError
from grader.manual.render import render_answer
from grader.portal.auth import signed_in, staff_only
from grader.portal.context import portal
from grader.records.manual_store import ManualBook

bp = Blueprint("regrades", __name__)


def install(app: Flask) -> None:
    """Register the routes and the helper the student's assignment page calls."""
    app.register_blueprint(bp)
    app.jinja_env.globals.update(regrade_panel=_student_panel)


def _student_panel(assignment: Any) -> dict[str, Any] | None:
    """What the signed-in student's assignment page shows: their requests and, after release, the form."""
    p = portal()
    user = g.get("user")
    if user is None or user.is_staff:
        return None
    book = ManualBook(p.book)
    mine = book.requests(assignment=assignment.name, student=user.id)
    released = p.store.released(assignment.name) is not None
    result = p.book.result(assignment.name, user.id) if released else None
    targets = [] if result is None or result.status == "failed" else [
        {"name": t.name, "label": f"{t.name}{' (written answer)' if t.manual else ''}"
                                  f"{': ' + t.description if t.description and not t.hidden else ''}"}
        for t in result.tests]
    return {"requests": mine, "targets": targets, "released": released}


@bp.post("/assignments/<name>/regrade-requests")
@signed_in
def file_request(name: str) -> Any:
    p = portal()
    if g.user.is_staff:
        abort(403, description="Staff accounts do not ask for regrades; change a score from the gradebook.")
    assignment = p.assignments.get(name)
    if assignment is None:
        abort(404)
    if p.store.released(name) is None:
        flash("Regrade requests open when the course staff release the grades of this assignment.")
        return redirect(url_for("student.assignment", name=name) + "#regrades", 303)
    try:
        filed = ManualBook(p.book).request_regrade(name, g.user.id, request.form.get("target", ""),
                                                   request.form.get("message", ""))
    except GraderError as exc:
        flash(f"Your request was not sent: {exc.message}")
    else:
        flash(f"Regrade request #{filed.id} about {filed.target} sent. The course staff will answer here.")
    return redirect(url_for("student.assignment", name=name) + "#regrades", 303)


@bp.get("/staff/regrades")
@staff_only
def staff_list() -> Any:
    book = ManualBook(portal().book)
    only = request.args.get("assignment") or None
    return render_template("regrades/list.html", requests=book.requests(assignment=only), only=only)


@bp.get("/staff/regrades/<int:rid>")
@staff_only
def staff_request(rid: int) -> Any:
    p = portal()
    book = ManualBook(p.book)
    req = book.request(rid)
    if req is None:
        abort(404)
    result = p.book.result(req.assignment, req.student)
    test = next((t for t in result.tests if t.name == req.target), None) if result is not None else None
    grade = next((r for r in p.book.effective_scores(req.assignment) if r["student"] == req.student), None)
    current = grade["checks"].get(req.target) if grade else None
    answer_html = grading = rubric = None
    grade_url = None
    if test is not None and test.manual:
        answer_html = Markup(render_answer(test.details.get("answer")))  # noqa: S704 - escaped by render_answer
        grading = book.feedback(req.assignment, req.student).get(req.target)
        row = book.answer_row(req.assignment, req.target, req.student)
        if row is not None:
            grade_url = url_for("manual.grade", name=req.assignment, part=req.target, sid=row.submission_id)
    person = p.store.user(req.student)
    return render_template("regrades/answer.html", req=req, test=test, current=current, answer_html=answer_html,
                           grading=grading, rubric=rubric, grade_url=grade_url, person=person,
                           history=book.requests(assignment=req.assignment, student=req.student))


@bp.post("/staff/regrades/<int:rid>")
@staff_only
def staff_answer(rid: int) -> Any:
    book = ManualBook(portal().book)
    req = book.request(rid)
    if req is None:
        abort(404)
    reply = request.form.get("reply", "")
    try:
        if request.form.get("action") == "accept":
            try:
                score = float(request.form.get("score", ""))
            except ValueError:
                raise GraderError("Give the new score as a number.") from None
            book.accept(rid, score, reply, g.user.id)
            flash(f"Request #{rid} accepted: {req.target} of {req.student} is now {score:g} (an override whose "
                  "reason is the request).")
        else:
            book.decline(rid, reply, g.user.id)
            flash(f"Request #{rid} declined; the student sees your reply.")
    except GraderError as exc:
        flash(f"Nothing was changed: {exc.message}")
        return redirect(url_for("regrades.staff_request", rid=rid), 303)
    return redirect(url_for("regrades.staff_list"), 303)
