"""The staff's pages: the queue, the gradebook of an assignment, a student's history, regrades, releases.

Every route here is :func:`~grader.portal.app.staff_only`: students get 403.
"""

from __future__ import annotations

import importlib.util
import io
import tempfile
from pathlib import Path
from typing import Any

from flask import Blueprint, Response, abort, flash, g, redirect, render_template, request, send_file, session, url_for

from grader.core.errors import GraderError, NotebookError
from grader.course.config import Assignment
from grader.course.notebook import read_notebook, read_notebook_bytes
from grader.outputs.exports import write_grades_csv
from grader.outputs.feedback import render_feedback
from grader.outputs.similarity import solution_code
from grader.portal.auth import end_sessions, staff_only
from grader.portal.context import FEEDBACK_CSP, portal
from grader.portal.pages import read_page, with_bar
from grader.portal.queue_worker import feedback_folder
from grader.portal.views.manual import live_feedback
from grader.portal.views.student import STATE_LABELS, status_of

bp = Blueprint("staff", __name__, url_prefix="/staff")


def _assignment_or_404(name: str) -> Assignment:
    assignment = portal().assignments.get(name)
    if assignment is None:
        abort(404)
    return assignment


@bp.get("/")
@staff_only
def dashboard() -> Any:
    p = portal()
    rows = []
    for name in p.assignments.names():
        assignment, problem = p.assignments.load(name)
        graded = p.book.count_students(name) if assignment else 0
        rows.append({"name": name, "assignment": assignment, "problem": problem, "graded": graded,
                     "schedule": p.schedule(assignment) if assignment else None,
                     "release": p.store.released(name)})
    service = p.service.status if p.service is not None else None
    return render_template("staff/dashboard.html", rows=rows, counts=p.store.counts(), service=service,
                           students=p.store.count_users("student"))


QUEUE_SHOWN = 100
"""Rows of the queue page's waiting list (the oldest; the count of the others is shown)."""
PAGE_SIZE = 100
"""Students per page of an assignment's gradebook and of the roster."""


@bp.get("/queue")
@staff_only
def queue() -> Any:
    store = portal().store
    counts = store.counts()
    return render_template(
        "staff/queue.html", counts=counts, labels=STATE_LABELS, shown=QUEUE_SHOWN,
        waiting=store.submissions(states=("queued",), newest_first=False, limit=QUEUE_SHOWN),
        running=store.submissions(states=("running",), newest_first=False),
        finished=store.submissions(states=("graded",), limit=50),
        failed=store.submissions(states=("failed",), limit=QUEUE_SHOWN))


@bp.get("/queue.json")
@staff_only
def queue_json() -> Any:
    return portal().store.counts()


@bp.get("/assignments/<name>")
@staff_only
def assignment(name: str) -> Any:
    """An assignment's gradebook, a page of students at a time (``?page=``, ``?q=`` to search).

    The work per request is a handful of queries whatever the size of the class: the ids to list,
    then the grades, people and latest uploads of one page only, and the pass rates as counts.
    """
    p = portal()
    assignment = _assignment_or_404(name)
    search = request.args.get("q", "").strip()[:100]
    ids = sorted(set(p.store.user_ids("student", search=search or None)) |
                 {s for s in p.book.students(name) if not search or search.casefold() in s.casefold()})
    pages = _pages(len(ids))
    page_ids = ids[(pages["page"] - 1) * PAGE_SIZE: pages["page"] * PAGE_SIZE]
    grades = {row["student"]: row for row in p.book.effective_scores(name, students=page_ids)}
    people = p.store.users_by_id(page_ids)
    latest = p.store.latest_per_student(name, students=page_ids)
    table = []
    for sid in page_ids:
        grade = grades.get(sid)
        final = None
        if grade is not None:
            final = round(max(float(grade["score"]) - float(grade.get("penalty") or 0.0), 0.0), 6)
        table.append({"id": sid, "user": people.get(sid), "grade": grade, "final": final, "latest": latest.get(sid)})
    counts = p.book.check_score_counts(name)
    rates = []
    for check in assignment.checks:
        scored = counts.get(check.name, {})
        n = sum(scored.values())
        passed = sum(k for score, k in scored.items() if score >= check.points - 1e-9)
        rates.append({"check": check, "n": n, "passed": passed, "rate": passed / n if n else None})
    report = _report_path(name)
    return render_template("staff/assignment.html", assignment=assignment, table=table, rates=rates,
                           schedule=p.schedule(assignment), release=p.store.released(name), labels=STATE_LABELS,
                           report_available=_report_available(), report_exists=report.is_file(),
                           pages=pages, search=search)


def _pages(total: int) -> dict[str, int]:
    """The page asked for (``?page=``, clamped) and what the page links need."""
    last = max((total + PAGE_SIZE - 1) // PAGE_SIZE, 1)
    try:
        page = int(request.args.get("page", "1"))
    except ValueError:
        page = 1
    page = min(max(page, 1), last)
    return {"page": page, "last": last, "total": total, "first_row": min((page - 1) * PAGE_SIZE + 1, total),
            "last_row": min(page * PAGE_SIZE, total)}


@bp.post("/assignments/<name>/release")
@staff_only
def release(name: str) -> Any:
    _assignment_or_404(name)
    portal().store.release(name, g.user.id)
    flash(f"Grades of {name} released: students now see every check's outcome and their score.")
    return redirect(url_for("staff.assignment", name=name), 303)


@bp.post("/assignments/<name>/unrelease")
@staff_only
def unrelease(name: str) -> Any:
    _assignment_or_404(name)
    portal().store.unrelease(name)
    flash(f"Release of {name} withdrawn: students see the public checks only again.")
    return redirect(url_for("staff.assignment", name=name), 303)


@bp.post("/assignments/<name>/regrade")
@staff_only
def regrade_all(name: str) -> Any:
    p = portal()
    _assignment_or_404(name)
    queued = sum(p.store.regrade(sub.id, g.user.id) for sub in p.store.latest_per_student(name).values())
    p.notify()
    flash(f"{queued} submission(s) of {name} queued for regrading (each student's latest upload).")
    return redirect(url_for("staff.queue"), 303)


@bp.get("/assignments/<name>/grades.csv")
@staff_only
def grades_csv(name: str) -> Any:
    p = portal()
    assignment = _assignment_or_404(name)
    with tempfile.TemporaryDirectory(prefix="rlgrade-csv-") as tmp:
        path = write_grades_csv(p.book, assignment, Path(tmp) / "grades.csv")
        data = path.read_bytes()
    return send_file(io.BytesIO(data), mimetype="text/csv", as_attachment=True, download_name=f"{name}-grades.csv")


# --------------------------------------------------------------------- class report (grader.outputs.report)


def _report_module() -> Any:
    try:
        from grader.outputs import report  # noqa: PLC0415 - optional: a course may ship without it
    except ImportError:
        return None
    return report if hasattr(report, "write_class_report") else None


def _report_available() -> bool:
    # find_spec, not import: the report pulls in matplotlib, which a page that only shows a button does not need.

    return importlib.util.find_spec("grader.outputs.report") is not None


def _report_path(name: str) -> Path:
    return Path(portal().settings.files_dir) / "reports" / name / "report.html"


@bp.post("/assignments/<name>/report")
@staff_only
def make_report(name: str) -> Any:
    p = portal()
    assignment = _assignment_or_404(name)
    report = _report_module()
    if report is None:
        abort(404, description="The class report is not available in this version of rlgrade.")
    try:
        report.write_class_report(p.book, assignment, _report_path(name).parent, _solution_code(assignment))
    except (GraderError, OSError) as exc:
        flash(f"The class report could not be written: {exc}")
        return redirect(url_for("staff.assignment", name=name), 303)
    return redirect(url_for("staff.view_report", name=name), 303)


@bp.get("/assignments/<name>/report")
@staff_only
def view_report(name: str) -> Any:
    _assignment_or_404(name)
    path = _report_path(name)
    if not path.is_file():
        abort(404)
    links = [(url_for("staff.dashboard"), "\u2190 Staff"),
             (url_for("staff.assignment", name=name), f"Gradebook of {name}")]
    response = Response(with_bar(path.read_text(encoding="utf-8"), links, "Class report"), mimetype="text/html")
    response.headers["Content-Security-Policy"] = FEEDBACK_CSP
    return response


def _solution_code(assignment: Assignment) -> dict[str, str]:
    """Student id to the code they wrote in their current attempt (for the report's similarity section)."""

    p = portal()
    template = None
    if assignment.template_notebook.is_file():
        try:
            template, _ = read_notebook(assignment.template_notebook)
        except NotebookError:
            template = None
    counted = {(row.student, row.sha256) for row in p.book.current(assignment.name)}
    code = {}
    for student, sha, data in p.store.uploads_of(assignment.name):  # one query, one notebook in memory at a time
        if (student, sha) not in counted or student in code:
            continue
        try:
            nb, _ = read_notebook_bytes(data)
        except NotebookError:
            continue
        code[student] = solution_code(nb, template)
    return code


# --------------------------------------------------------------------- students and submissions


@bp.get("/roster")
@staff_only
def roster() -> Any:
    store = portal().store
    search = request.args.get("q", "").strip()[:100] or None
    pages = _pages(store.count_users(search=search))
    people = store.users(search=search, limit=PAGE_SIZE, offset=(pages["page"] - 1) * PAGE_SIZE)
    return render_template("staff/roster.html", people=people, pages=pages, search=search or "")


@bp.post("/people/<uid>/sign-out")
@staff_only
def sign_out_everywhere(uid: str) -> Any:
    """End every session of someone, on every browser (their sign-in link keeps working)."""
    if portal().store.user(uid) is None:
        abort(404)
    end_sessions(uid)
    flash(f"{uid} is signed out everywhere: every browser signed in as them must sign in again with their link "
          "(`rlgrade roster reset` if the link itself may be in the wrong hands).")
    if uid == g.user.id:
        session.clear()
        return redirect(url_for("signin"), 303)
    back = request.form.get("next", "")
    if back.startswith("/staff/") and "//" not in back and "\\" not in back:
        return redirect(back, 303)
    return redirect(url_for("staff.roster"), 303)


@bp.get("/students/<sid>")
@staff_only
def student(sid: str) -> Any:
    p = portal()
    person = p.store.user(sid)
    only = request.args.get("assignment") or None
    subs = p.store.submissions(student=sid, assignment=only)
    grades = {}
    for name in ([only] if only else p.assignments.names()):
        rows = p.book.effective_scores(name, students=[sid])
        if rows:
            grades[name] = rows[0]
    if person is None and not subs and not grades:
        abort(404)
    refused = p.store.refused_uploads(sid, limit=20)
    return render_template("staff/student.html", sid=sid, person=person, subs=subs, grades=grades, only=only,
                           labels=STATE_LABELS, refused=refused)


@bp.get("/submissions/<int:sid>")
@staff_only
def submission(sid: int) -> Any:
    p = portal()
    sub = p.store.submission(sid)
    if sub is None:
        abort(404)
    assignment = p.assignments.get(sub.assignment)
    title = assignment.title if assignment else sub.assignment
    if sub.state != "graded" or assignment is None:
        return render_template("submission.html", sub=sub, title=title, status=status_of(sub))
    folder = feedback_folder(p.settings.files_dir, sub.id)
    page = live_feedback(sub, assignment, staff=True, released=True, folder=folder) or read_page(folder, "staff")
    if page is None:
        result = p.book.result(sub.assignment, sub.student, sub.sha256)
        if result is None:
            abort(404)
        page = render_feedback(result, title=title, questions=[(q.id, q.title) for q in assignment.questions],
                               show_hidden_details=True)
    links = [(url_for("staff.dashboard"), "Staff"), (url_for("staff.assignment", name=sub.assignment), title),
             (url_for("staff.student", sid=sub.student, assignment=sub.assignment), f"History of {sub.student}"),
             (url_for("student.submission", sid=sub.id), "What the student sees")]
    response = Response(with_bar(page, links, f"Submission {sub.id} · staff copy: hidden details included"),
                        mimetype="text/html")
    response.headers["Content-Security-Policy"] = FEEDBACK_CSP
    return response


@bp.post("/submissions/<int:sid>/regrade")
@staff_only
def regrade(sid: int) -> Any:
    p = portal()
    sub = p.store.submission(sid)
    if sub is None:
        abort(404)
    if p.store.regrade(sid, g.user.id):
        p.notify()
        flash(f"Submission {sid} of {sub.student} is queued for regrading.")
    else:
        flash(f"Submission {sid} is already waiting or being graded.")
    back = request.form.get("next", "")
    if back.startswith("/staff/") and "//" not in back and "\\" not in back:
        return redirect(back, 303)
    return redirect(url_for("staff.queue"), 303)
