"""The students' pages: assignments, uploads, the status of a submission, its feedback, their history.

Every route that takes a submission id checks that it is the signed-in
student's (staff may see any): someone else's id answers 404, like an id that
does not exist, so ids cannot be probed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from flask import Blueprint, Response, abort, g, redirect, render_template, request, url_for

from grader.course.config import Assignment
from grader.course.notebook import sanitize_student_id
from grader.outputs.feedback import render_feedback
from grader.portal.auth import signed_in
from grader.portal.context import FEEDBACK_CSP, portal
from grader.portal.pages import public_result, read_page, with_bar
from grader.portal.queue_worker import feedback_folder
from grader.portal.views.manual import live_feedback
from grader.records.portal_store import PortalSubmission, RateLimited, now_utc
from grader.release.student_notebooks import notebook_name, student_notebook

bp = Blueprint("student", __name__)

STATE_LABELS = {"queued": "Waiting in the queue", "running": "Being graded", "graded": "Graded",
                "failed": "Could not be graded"}


@bp.get("/")
@signed_in
def home() -> Any:
    if g.user.is_staff:
        return redirect(url_for("staff.dashboard"))
    p = portal()
    now = now_utc()
    rows = []
    for assignment in p.assignments.all():
        sched = p.schedule(assignment)
        mine = p.store.submissions(student=g.user.id, assignment=assignment.name, limit=1)
        rows.append({"assignment": assignment, "schedule": sched, "open": sched.is_open(now),
                     "late": sched.is_late(now), "latest": mine[0] if mine else None,
                     "released": p.store.released(assignment.name) is not None})
    left, freed = p.store.uploads_left(g.user.id, p.settings.max_per_hour)
    return render_template("home.html", rows=rows, left=left, freed=freed, labels=STATE_LABELS)


def _assignment_or_404(name: str) -> Assignment:
    assignment = portal().assignments.get(name)
    if assignment is None:
        abort(404)
    return assignment


def _assignment_page(assignment: Assignment, *, error: str | None = None, status: int = 200) -> Any:
    p = portal()
    now = now_utc()
    sched = p.schedule(assignment)
    release = p.store.released(assignment.name)
    history = p.store.submissions(student=g.user.id, assignment=assignment.name)
    grade = final = None
    if release is not None:
        grade = next(iter(p.book.effective_scores(assignment.name, students=[g.user.id])), None)
        if grade is not None:
            final = round(max(float(grade["score"]) - float(grade["penalty"] or 0.0), 0.0), 6)
    left, freed = p.store.uploads_left(g.user.id, p.settings.max_per_hour)
    public_max = sum(c.points for c in assignment.checks if not c.hidden)

    return render_template(
        "assignment.html", assignment=assignment, schedule=sched, open=sched.is_open(now), late=sched.is_late(now),
        release=release, history=history, grade=grade, final=final, left=left, freed=freed, error=error,
        labels=STATE_LABELS, max_per_hour=p.settings.max_per_hour, max_upload_mb=p.settings.max_upload_mb,
        public_max=public_max, notebook_file=notebook_name(assignment, g.user.id),
        per_student=assignment.parameters is not None,
    ), status


@bp.get("/assignments/<name>")
@signed_in
def assignment(name: str) -> Any:
    if g.user.is_staff:
        return redirect(url_for("staff.assignment", name=name))
    return _assignment_page(_assignment_or_404(name))


@bp.get("/assignments/<name>/notebook")
@signed_in
def own_notebook(name: str) -> Any:
    """The signed-in student's own notebook: the template with their per-student parameters (staff: the common one)."""
    import nbformat  # noqa: PLC0415 - only this download needs it


    assignment = _assignment_or_404(name)
    if g.user.is_staff:
        if not assignment.template_notebook.is_file():
            abort(404)
        data, filename = assignment.template_notebook.read_bytes(), assignment.template_notebook.name
    else:
        data = nbformat.writes(student_notebook(assignment, g.user.id)).encode("utf-8")
        filename = notebook_name(assignment, g.user.id)
    return Response(data, mimetype="application/x-ipynb+json",
                    headers={"Content-Disposition": f'attachment; filename="{filename}"'})


@bp.post("/assignments/<name>/submit")
@signed_in
def submit(name: str) -> Any:
    if g.user.is_staff:
        abort(403, description="Staff accounts do not hand in work; use `rlgrade check` to try a notebook.")
    p = portal()
    assignment = _assignment_or_404(name)
    sched = p.schedule(assignment)
    if not sched.is_open(now_utc()):
        return _assignment_page(assignment, status=403, error=(
            f"{assignment.title} closed on {sched.closes:%Y-%m-%d %H:%M %Z}: uploads are no longer accepted. "
            "Write to the course staff if you think this is wrong."))
    upload = request.files.get("notebook")
    if upload is None or not upload.filename:
        return _assignment_page(assignment, status=400, error="Choose your notebook file (.ipynb) before uploading.")
    limit = p.settings.max_upload_bytes
    data = upload.stream.read(limit + 1)
    filename = Path(upload.filename).name[:200] or "notebook.ipynb"
    if len(data) > limit:
        abort(413)
    # The upload takes its place in the allowance before it is checked: a refused notebook counts too, so
    # no one can make the portal check notebooks without limit.
    try:
        attempt = p.store.begin_upload(assignment.name, g.user.id, max_per_hour=p.settings.max_per_hour)
    except RateLimited as exc:
        return _assignment_page(assignment, status=429, error=exc.message)
    # Checked in a checker process with a CPU budget: this thread only waits (see grader.portal.upload_check).
    verdict = p.checker.check(data, filename, owner=g.user.id)
    if not verdict.ok:
        message = verdict.message or "This notebook could not be read."
        p.store.refuse_upload(attempt, message)
        return _assignment_page(assignment, status=400, error=message)
    try:
        sid = p.store.enqueue(assignment.name, g.user.id, filename, data, max_per_hour=p.settings.max_per_hour,
                              attempt=attempt)
    except RateLimited as exc:
        return _assignment_page(assignment, status=429, error=exc.message)
    p.notify()
    return redirect(url_for("student.submission", sid=sid), 303)


def own_submission(sid: int) -> PortalSubmission:
    """The submission, if the signed-in user may see it; 404 otherwise (also for other students' ids)."""
    sub = portal().store.submission(sid)
    if sub is None or (sub.student != g.user.id and not g.user.is_staff):
        abort(404)
    return sub


def status_of(sub: PortalSubmission) -> dict[str, Any]:
    """What the status script needs: the state, a label, and when to ask again (``poll_ms``).

    Far back in a queue, nothing the student waits for changes within the next seconds: the script
    asks less often (up to every 5 s), so a rush of hundreds of waiting students does not take the
    CPU the graders need. Next in line or being graded, it asks every half second.
    """
    p = portal()
    label = STATE_LABELS[sub.state]
    position = p.store.queue_position(sub.id) if sub.state == "queued" else 0
    if sub.state == "queued":
        label += f" ({position} ahead of yours)" if position else " (next in line)"
    poll_ms = int(min(max(position * 100, 500), 5000))
    return {"id": sub.id, "state": sub.state, "done": sub.done, "label": label, "position": position,
            "poll_ms": poll_ms}


@bp.get("/submissions/<int:sid>")
@signed_in
def submission(sid: int) -> Any:
    p = portal()
    sub = own_submission(sid)
    assignment = p.assignments.get(sub.assignment)
    title = assignment.title if assignment else sub.assignment
    if sub.state != "graded" or assignment is None:
        return render_template("submission.html", sub=sub, title=title, status=status_of(sub))
    released = p.store.released(sub.assignment) is not None
    folder = feedback_folder(p.settings.files_dir, sub.id)
    page = live_feedback(sub, assignment, staff=False, released=released, folder=folder) \
        or read_page(folder, "student" if released else "public")
    if page is None:  # the files were lost: rebuild the page from the gradebook (without the executed notebook)
        result = p.book.result(sub.assignment, sub.student, sub.sha256)
        if result is None:
            abort(404)
        questions = [(q.id, q.title) for q in assignment.questions]
        page = render_feedback(result if released else public_result(result),
                               title=title if released else f"{title}: public checks", questions=questions)
    links = [(url_for("student.home"), f"\u2190 {p.settings.title}: my assignments"),
             (url_for("student.assignment", name=sub.assignment), "All my attempts at this assignment")]
    if g.user.is_staff:
        links = [(url_for("staff.submission", sid=sub.id), "Staff view of this submission"),
                 (url_for("staff.student", sid=sub.student, assignment=sub.assignment), f"History of {sub.student}")]
    note = "Grades released: every check is shown." if released else \
        "Public checks only, until the course staff release the grades."
    response = Response(with_bar(page, links, f"Submission {sub.id} · {note}"), mimetype="text/html")
    response.headers["Content-Security-Policy"] = FEEDBACK_CSP
    return response


@bp.get("/submissions/<int:sid>/status.json")
@signed_in
def submission_status(sid: int) -> Any:
    return status_of(own_submission(sid))


@bp.get("/submissions/<int:sid>/notebook")
@signed_in
def submission_notebook(sid: int) -> Any:
    sub = own_submission(sid)
    data = portal().store.notebook(sub.id)
    if data is None:
        abort(404)
    name = f"{sanitize_student_id(Path(sub.filename).stem)}.ipynb"
    return Response(data, mimetype="application/x-ipynb+json",
                    headers={"Content-Disposition": f'attachment; filename="{name}"'})
