"""A deadline rush on the portal, against ``rlgrade grade`` on the same notebooks in the same run.

N students (``--students``, default 200) sign in and upload an a1_math notebook
within ``--arrival-s`` seconds (default 5), then poll their submission's status
as the page's script does (every 0.5 s, every 3 s after 60 polls, and never
sooner than the ``poll_ms`` the server puts in its answer), or every
``--poll-s`` seconds whatever the server says, until it is graded, and open the
feedback page. The server is a real ``rlgrade serve`` (waitress, the
grading workers it chooses or ``--workers``) in a subprocess on loopback; every
student is a thread with its own keep-alive connection and cookies. Nothing
leaves 127.0.0.1, and every thread ends when its submission is done or at
``--timeout-s``.

Printed:

- the rush: HTTP errors (5xx and failed connections), upload latency p50 / p99
  (the POST of the notebook until its redirect), upload-to-feedback p50 / p99,
  the drain rate (submissions graded per second, first upload to last grading)
  and, with ``--kill``, the time from the restarted server's first answer to
  its first finished grading (the server is SIGKILLed when half the queue is
  graded and started again at once); then whether anything was lost or graded
  twice (one ``portal_gradings`` row per submission);
- ``rlgrade grade`` on byte-identical copies of the same notebooks, as a TA
  would run it (a subprocess, worker start included): its rate, and the ratio
  portal / batch;
- staff pages (dashboard, queue, an assignment's gradebook, the roster, a
  student's history) at ``--staff-sizes`` students (default 200,500,1000):
  median of ``--page-repeats`` requests each on an idle server, after filling a
  gradebook with one real graded result per student (copied, with distinct
  ids and hashes) and one portal upload per student.

With ``--abusive``, the rush runs twice in the same invocation, on fresh gradebooks: once as above, then
with one more, abusive student who, from two threads at once, uploads the red team's costly notebooks
over and over for the whole rush (1,000 code cells, the last 201 with ``"collapsed": "yes"``, and 100,000
empty cells; the server's upload allowance is off by default, as in every run here, so nothing but the
portal's checks stops them; ``--max-per-hour 6`` gives the portal's default). Printed: the other
students' page loads (every GET but the status polls), uploads and upload-to-feedback, median and p95,
in both runs, and their ratios; and what the abusive uploads got.

Run: ``.venv/bin/python bench/bench_portal_rush.py [--students 500] [--kill] [--workers N] [--abusive]``
(the code measured is the ``grader`` package this script imports; the server
subprocess is given the same one).
"""

from __future__ import annotations

import argparse
import contextlib
import http.client
import json
import os
import re
import secrets
import shutil
import signal
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from http.cookies import SimpleCookie
from pathlib import Path
from urllib.parse import urlsplit

import grader
from grader.course.config import find_course

PACKAGE_ROOT = Path(grader.__file__).resolve().parent.parent
CSRF_RE = re.compile(r'name="csrf_token" value="([^"]+)"')
ASSIGNMENT = "a1_math"


# --------------------------------------------------------------------- the course, the notebooks, the server


def make_course(where: Path) -> Path:
    """A copy of the bundled course (every assignment), so that nothing in the repository is touched."""
    source = find_course(None).root
    for part in ("assignments", "reference_solutions"):
        shutil.copytree(source / part, where / part, ignore=shutil.ignore_patterns("__pycache__"))
    return where


def make_notebooks(course: Path, n: int, where: Path) -> dict[str, bytes]:
    """student id -> notebook bytes: the bundled examples in turn, each made unique (so nothing is deduplicated)."""
    examples = sorted((course / "reference_solutions" / ASSIGNMENT / "examples").glob("*.ipynb"))
    where.mkdir(parents=True)
    books = {}
    for i in range(n):
        nb = json.loads(examples[i % len(examples)].read_text())
        nb.setdefault("metadata", {})["bench_copy"] = i
        data = json.dumps(nb).encode()
        sid = f"s{i:04d}"
        (where / f"{sid}.ipynb").write_bytes(data)
        books[sid] = data
    return books


def server_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(PACKAGE_ROOT)}


@dataclass
class Server:
    proc: subprocess.Popen
    base: str
    log: Path
    answered_at: float
    """``time.monotonic()`` when it first answered ``/healthz``."""


def start_server(course: Path, db: Path, log: Path, workers: int | None, max_per_hour: int = 0) -> Server:
    cmd = [sys.executable, "-m", "grader.portal", "serve", "--course", str(course), "--db", str(db), "--port", "0",
           "--max-per-hour", str(max_per_hour)]
    if workers:
        cmd += ["--workers", str(workers)]
    err = log.open("ab")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, env=server_env(), text=True)
    err.close()
    assert proc.stdout is not None
    base = ""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the server stopped; see {log}")
        match = re.search(r"on (http://[^ /]+)/", line)
        if match:
            base = match.group(1)
            break
    threading.Thread(target=proc.stdout.read, daemon=True).start()  # keep draining its stdout
    while time.monotonic() < deadline:
        try:
            if Client(base).get("/healthz")[0] == 200:
                return Server(proc, base, log, time.monotonic())
        except OSError:
            time.sleep(0.02)
    raise RuntimeError("the server never answered")


def stop_server(server: Server, sig: int = signal.SIGTERM) -> None:
    with contextlib.suppress(ProcessLookupError):
        server.proc.send_signal(sig)
    try:
        server.proc.wait(60)
    except subprocess.TimeoutExpired:
        server.proc.kill()
        server.proc.wait()


# --------------------------------------------------------------------- one visitor


class Client:
    """A browser: one keep-alive connection, its cookies, the CSRF token of the last page."""

    def __init__(self, base: str, timeout: float = 60.0) -> None:
        host, port = base.removeprefix("http://").rsplit(":", 1)
        self.host, self.port, self.timeout = host, int(port), timeout
        self.conn: http.client.HTTPConnection | None = None
        self.cookies: dict[str, str] = {}
        self.csrf = ""

    def request(self, method: str, path: str, body: bytes | None = None,
                headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
        hdrs = dict(headers or {})
        if self.cookies:
            hdrs["Cookie"] = "; ".join(f"{k}={v}" for k, v in self.cookies.items())
        for attempt in range(2):
            if self.conn is None:
                self.conn = http.client.HTTPConnection(self.host, self.port, timeout=self.timeout)
            try:
                self.conn.request(method, path, body=body, headers=hdrs)
                resp = self.conn.getresponse()
                data = resp.read()
                break
            except (http.client.RemoteDisconnected, BrokenPipeError, ConnectionResetError):
                # The server closed an idle keep-alive connection: a browser reconnects once, silently.
                self.conn.close()
                self.conn = None
                if attempt:
                    raise
        for key, value in resp.getheaders():
            if key.lower() == "set-cookie":
                cookie = SimpleCookie()
                cookie.load(value)
                for name, morsel in cookie.items():
                    self.cookies[name] = morsel.value
        if resp.getheader("Connection", "").lower() == "close":
            self.conn.close()
            self.conn = None
        match = CSRF_RE.search(data.decode("utf-8", "replace")) if b"csrf_token" in data else None
        if match:
            self.csrf = match.group(1)
        return resp.status, {k.lower(): v for k, v in resp.getheaders()}, data

    def get(self, path: str) -> tuple[int, dict[str, str], bytes]:
        return self.request("GET", path)

    def post_form(self, path: str, fields: dict[str, str]) -> tuple[int, dict[str, str], bytes]:
        from urllib.parse import urlencode

        return self.request("POST", path, urlencode({"csrf_token": self.csrf, **fields}).encode(),
                            {"Content-Type": "application/x-www-form-urlencoded"})

    def upload(self, path: str, filename: str, content: bytes) -> tuple[int, dict[str, str], bytes]:
        boundary = "----rlgrade" + secrets.token_hex(8)
        head = (f'--{boundary}\r\nContent-Disposition: form-data; name="csrf_token"\r\n\r\n{self.csrf}\r\n'
                f'--{boundary}\r\nContent-Disposition: form-data; name="notebook"; filename="{filename}"\r\n'
                "Content-Type: application/octet-stream\r\n\r\n")
        body = head.encode() + content + f"\r\n--{boundary}--\r\n".encode()
        return self.request("POST", path, body, {"Content-Type": f"multipart/form-data; boundary={boundary}"})

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()


# --------------------------------------------------------------------- the rush


@dataclass
class Stats:
    lock: threading.Lock = field(default_factory=threading.Lock)
    upload_s: list[float] = field(default_factory=list)
    feedback_s: list[float] = field(default_factory=list)
    page_s: list[float] = field(default_factory=list)
    """Every page the students load (GET), status polls excepted."""
    abusive: dict[str, int] = field(default_factory=dict)
    """What the abusive student's uploads got: HTTP status (or error) to how many."""
    abusive_s: list[float] = field(default_factory=list)
    requests: int = 0
    polls: int = 0
    errors: list[str] = field(default_factory=list)
    down_errors: int = 0
    """Connections refused while the server was deliberately down (``--kill``)."""
    unfinished: list[str] = field(default_factory=list)
    first_upload: float = 0.0

    def add(self, attr: str, value: float) -> None:
        with self.lock:
            getattr(self, attr).append(value)


class Rush:
    def __init__(self, args: argparse.Namespace, tokens: dict[str, str], books: dict[str, bytes]) -> None:
        self.args = args
        self.tokens = tokens
        self.books = books
        self.stats = Stats()
        self.base = ""
        self.down = threading.Event()
        self.finished = threading.Event()

    def abuser(self, token: str, books: list[tuple[str, bytes]], start_at: float) -> None:
        """The abusive student: upload the costly notebooks in turn, one after the other, until the rush ends
        (``--abusive-pause-s`` between an answer and the next upload)."""
        time.sleep(max(start_at - time.monotonic(), 0))
        client = Client(self.base, timeout=600)
        try:
            client.get("/signin")
            client.post_form("/signin", {"token": token})
            client.get(f"/assignments/{ASSIGNMENT}")
            k = 0
            while not self.finished.is_set():
                name, data = books[k % len(books)]
                k += 1
                t0 = time.monotonic()
                try:
                    status, _, _ = client.upload(f"/assignments/{ASSIGNMENT}/submit", name, data)
                    what = str(status)
                except OSError as exc:
                    what = type(exc).__name__
                    client.close()
                    client.conn = None
                with self.stats.lock:
                    self.stats.abusive[what] = self.stats.abusive.get(what, 0) + 1
                    self.stats.abusive_s.append(time.monotonic() - t0)
                client.get(f"/assignments/{ASSIGNMENT}")  # a fresh CSRF token, as a browser's reload
                self.finished.wait(self.args.abusive_pause_s)
        finally:
            client.close()

    def student(self, sid: str, start_at: float) -> None:
        time.sleep(max(start_at - time.monotonic(), 0))
        deadline = time.monotonic() + self.args.timeout_s
        client = Client(self.base)
        try:
            self._call(client, "GET", "/signin")
            self._call(client, "POST", "/signin", form={"token": self.tokens[sid]}, expect=303)
            self._call(client, "GET", "/")
            self._call(client, "GET", f"/assignments/{ASSIGNMENT}")
            t0 = time.monotonic()
            with self.stats.lock:
                self.stats.first_upload = self.stats.first_upload or t0
            status, headers = self._call(client, "UPLOAD", f"/assignments/{ASSIGNMENT}/submit",
                                         data=self.books[sid], expect=303)
            self.stats.add("upload_s", time.monotonic() - t0)
            if status != 303:
                return
            page = urlsplit(headers["location"]).path
            self._call(client, "GET", page)
            polls, hint = 0, 0.0
            while time.monotonic() < deadline:
                polls += 1
                time.sleep(self._delay(polls, hint))
                self._target(client)
                try:
                    status, _, body = client.get(page + "/status.json")
                except OSError as exc:
                    self._error(f"status: {type(exc).__name__}", client)
                    continue
                with self.stats.lock:
                    self.stats.requests += 1
                    self.stats.polls += 1
                if status >= 500:
                    self._error(f"status.json: {status}", client)
                    continue
                state = json.loads(body) if status == 200 else {}
                if state.get("done"):
                    self.stats.add("feedback_s", time.monotonic() - t0)
                    self._call(client, "GET", page)
                    return
                hint = float(state.get("poll_ms", 0)) / 1000
            with self.stats.lock:
                self.stats.unfinished.append(sid)
        finally:
            client.close()

    def _delay(self, polls: int, hint: float) -> float:
        """Seconds before the next status request: a fixed interval, or what the page's script waits."""
        if self.args.poll_s:
            return self.args.poll_s
        # grader/portal/static/portal.js: 0.5 s for the first 60 polls, then 3 s, never sooner than the
        # server's poll_ms (servers that send none: the plain schedule).
        return max(0.5 if polls < 60 else 3.0, hint)

    def _target(self, client: Client) -> None:
        """Point the client at the current server (a restarted one listens on another port)."""
        host, port = self.base.removeprefix("http://").rsplit(":", 1)
        if (client.host, client.port) != (host, int(port)):
            client.close()
            client.conn, client.host, client.port = None, host, int(port)

    def _error(self, what: str, client: Client) -> None:
        client.close()
        client.conn = None
        with self.stats.lock:
            if self.down.is_set():
                self.stats.down_errors += 1
            else:
                self.stats.errors.append(what)

    def _call(self, client: Client, method: str, path: str, *, form: dict[str, str] | None = None,
              data: bytes | None = None, expect: int = 200) -> tuple[int, dict[str, str]]:
        """One request, retried while the server is deliberately down (a browser's user presses reload)."""
        while True:
            self._target(client)
            try:
                if method == "GET":
                    t0 = time.monotonic()
                    status, headers, _ = client.get(path)
                    self.stats.add("page_s", time.monotonic() - t0)
                elif method == "UPLOAD":
                    status, headers, _ = client.upload(path, "a1_math.ipynb", data or b"")
                else:
                    status, headers, _ = client.post_form(path, form or {})
            except OSError as exc:
                self._error(f"{method} {path}: {type(exc).__name__}", client)
                time.sleep(0.5)
                continue
            with self.stats.lock:
                self.stats.requests += 1
            if status != expect:
                self._error(f"{method} {path}: HTTP {status}", client)
            return status, headers


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of one process so far (Linux ``/proc``; NaN elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def graded_count(db: Path) -> int:
    with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30)) as conn:
        return int(conn.execute("SELECT COUNT(*) FROM portal_submissions WHERE state IN ('graded', 'failed')"
                                ).fetchone()[0])


def gradings_after(db: Path, moment: str) -> int:
    with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30)) as conn:
        return int(conn.execute("SELECT COUNT(*) FROM portal_gradings WHERE finished_at > ?", (moment,)).fetchone()[0])


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    ordered = sorted(values)
    return ordered[min(int(q * len(ordered)), len(ordered) - 1)]


def abusive_notebooks() -> list[tuple[str, bytes]]:
    """The red team's two costly notebooks (issue 23, B5), built with nbformat."""
    from nbformat.v4 import new_code_cell, new_notebook

    collapsed = new_notebook()
    collapsed.cells = [new_code_cell(f"x{i} = {i}") for i in range(1000)]
    for cell in collapsed.cells[-201:]:
        cell.metadata["collapsed"] = "yes"
    trivial = new_notebook()
    trivial.cells = [new_code_cell("") for _ in range(100_000)]
    return [("collapsed.ipynb", json.dumps(collapsed).encode()), ("many-cells.ipynb", json.dumps(trivial).encode())]


def run_rush(args: argparse.Namespace, course: Path, tmp: Path, books: dict[str, bytes], *,
             abusive: list[tuple[str, bytes]] | None = None, label: str = "rush") -> dict[str, object]:
    from grader.records.portal_store import PortalStore, iso, now_utc

    db = tmp / f"{label}.db"
    with PortalStore(db) as store:
        issued = store.import_students([(sid, sid.upper(), f"{sid}@example.edu") for sid in books])
        staff = store.add_user("ta", "Tara TA", "ta@example.edu", "staff")
        mallory = store.add_user("mallory", "Mallory", "mallory@example.edu", "student") if abusive else ""
    tokens = {sid: tok for sid, tok in issued.items() if tok}
    log = tmp / f"{label}-server.log"
    server = start_server(course, db, log, args.workers, args.max_per_hour)
    # A deadline rush meets a server that has been up for a while: its workers are warm.
    ta = Client(server.base)
    ta.get("/signin")
    ta.post_form("/signin", {"token": staff})
    _wait_idle(ta)
    ta.close()
    rush = Rush(args, tokens, books)
    rush.base = server.base
    start = time.monotonic() + 0.5
    threads = [threading.Thread(target=rush.student, args=(sid, start + args.arrival_s * i / len(books)), daemon=True)
               for i, sid in enumerate(books)]
    if abusive:
        # Two at once, as the red team sent them; a little ahead of the rush, so that it meets them.
        threads += [threading.Thread(target=rush.abuser, args=(mallory, abusive[k:] + abusive[:k], start - 0.3),
                                     daemon=True) for k in range(2)]
    for t in threads:
        t.start()
    students = threads[:len(books)]
    restart_to_first = float("nan")
    last_graded_at = time.monotonic()
    seen = 0
    killed = False
    n = len(books)
    deadline = time.monotonic() + args.timeout_s + 60
    try:
        while any(t.is_alive() for t in students) and time.monotonic() < deadline:
            done = graded_count(db)
            if done > seen:
                seen, last_graded_at = done, time.monotonic()
            if args.kill and not killed and done >= n // 2:
                killed = True
                rush.down.set()
                stop_server(server, signal.SIGKILL)
                restarted_at = iso(now_utc())
                server = start_server(course, db, log, args.workers, args.max_per_hour)
                rush.base = server.base
                rush.down.clear()
                while gradings_after(db, restarted_at) == 0 and time.monotonic() < deadline:
                    time.sleep(0.05)
                restart_to_first = time.monotonic() - server.answered_at
            time.sleep(0.1)
        for t in students:
            t.join(max(deadline - time.monotonic(), 0.1))
        rush.finished.set()
        for t in threads[len(books):]:
            t.join(120)
        done = graded_count(db)
        if done > seen:
            seen, last_graded_at = done, time.monotonic()
    finally:
        web_cpu = process_cpu_s(server.proc.pid)
        stop_server(server)
    with contextlib.closing(sqlite3.connect(db)) as conn:
        subs = conn.execute("SELECT COUNT(*), SUM(state = 'graded'), SUM(state = 'failed') FROM portal_submissions "
                            "WHERE student != 'mallory'").fetchone()
        mallory_queued = conn.execute("SELECT COUNT(*) FROM portal_submissions WHERE student = 'mallory'").fetchone()[0]
        twice = conn.execute("SELECT COUNT(*) FROM (SELECT submission_id FROM portal_gradings GROUP BY submission_id "
                             "HAVING COUNT(*) > 1)").fetchone()[0]
        book_rows = conn.execute("SELECT COUNT(*) FROM submissions WHERE assignment = ?", (ASSIGNMENT,)).fetchone()[0]
        students_graded = conn.execute("SELECT COUNT(DISTINCT student) FROM portal_submissions WHERE state = 'graded' "
                                       "AND student != 'mallory'").fetchone()[0]
        book_rows -= conn.execute("SELECT COUNT(*) FROM submissions WHERE assignment = ? AND student = 'mallory'",
                                  (ASSIGNMENT,)).fetchone()[0]
    queue_depth = log.read_text(errors="replace").count("Task queue depth")
    st = rush.stats
    drain = seen / max(last_graded_at - st.first_upload, 1e-9)
    polling = f"polling every {args.poll_s:g} s" if args.poll_s else "polling as the page's script does"
    print(f"Rush ({label}): {n} students{' and one abusive student' if abusive else ''}, arrivals over "
          f"{args.arrival_s:g} s, {polling}, "
          f"workers: {args.workers or 'the server default'}{', SIGKILL halfway' if args.kill else ''}")
    print(f"  requests {st.requests} (status polls {st.polls}), HTTP errors {len(st.errors)}"
          + (f" ({', '.join(sorted(set(st.errors))[:5])})" if st.errors else "")
          + (f", refused while killed {st.down_errors}" if args.kill else "")
          + f", waitress 'Task queue depth' warnings {queue_depth}")
    print(f"  upload p50 {1000 * pct(st.upload_s, 0.5):.0f} ms, p99 {1000 * pct(st.upload_s, 0.99):.0f} ms;"
          f" upload to feedback p50 {pct(st.feedback_s, 0.5):.1f} s, p99 {pct(st.feedback_s, 0.99):.1f} s")
    print(f"  page loads (GET, status polls excepted) p50 {1000 * pct(st.page_s, 0.5):.0f} ms, "
          f"p95 {1000 * pct(st.page_s, 0.95):.0f} ms ({len(st.page_s)} pages)")
    print(f"  drain rate {drain:.2f} submissions/s ({seen} graded in {last_graded_at - st.first_upload:.1f} s)")
    print(f"  CPU of the web server's process (request threads and waitress, not the workers or checkers) from its "
          f"start to the end of the rush: {web_cpu:.1f} s")
    if abusive:
        answered = ", ".join(f"HTTP {k}: {v}" if k.isdigit() else f"{k}: {v}" for k, v in sorted(st.abusive.items()))
        print(f"  the abusive student: {sum(st.abusive.values())} costly uploads ({answered}), each answered in "
              f"p50 {pct(st.abusive_s, 0.5):.2f} s, max {max(st.abusive_s, default=float('nan')):.2f} s; "
              f"queued for grading: {mallory_queued}")
    if args.kill:
        print(f"  after the restart: first grading finished {restart_to_first:.1f} s after the server answered")
    # An upload cut off by the kill is sent again by its student (the reply was lost): a second, identical
    # submission, not a duplicate grading.
    ok = students_graded == n and book_rows == n and not twice and subs[1] + subs[2] == subs[0]
    print(f"  uploads {subs[0]} ({subs[0] - n} sent again after the kill), graded {subs[1]}, failed {subs[2]}; "
          f"students with a grade {students_graded} of {n}, gradebook rows {book_rows}, submissions graded twice "
          f"{twice}, unfinished students {len(st.unfinished)}: "
          + ("nothing lost or graded twice" if ok else "SOMETHING WAS LOST OR GRADED TWICE"))
    return {"drain": drain, "ok": float(ok), "page_s": st.page_s, "upload_s": st.upload_s,
            "feedback_s": st.feedback_s}


def _pooled(outcomes: list[dict[str, object]]) -> dict[str, object]:
    """The latencies of several rushes together."""
    pooled: dict[str, object] = {}
    for key in ("page_s", "upload_s", "feedback_s"):
        values: list[float] = []
        for outcome in outcomes:
            part = outcome[key]
            assert isinstance(part, list)
            values += part
        pooled[key] = values
    return pooled


def compare(calm: dict[str, object], abused: dict[str, object], *, rounds: int = 1) -> None:
    """The other students' latency with the abusive student over without, median and p95."""
    print(f"The other students, with the abusive student / without ({rounds} rush(es) each, alternated, in the same "
          "invocation, fresh gradebooks):")
    for key, what, unit in (("page_s", "page loads", 1000), ("upload_s", "uploads", 1000),
                            ("feedback_s", "upload to feedback", 1)):
        a, b = abused[key], calm[key]
        assert isinstance(a, list) and isinstance(b, list)
        scale = "ms" if unit == 1000 else "s"
        print(f"  {what:<19} p50 {unit * pct(b, 0.5):8.1f} -> {unit * pct(a, 0.5):8.1f} {scale} "
              f"(ratio {pct(a, 0.5) / pct(b, 0.5):.2f}),  p95 {unit * pct(b, 0.95):8.1f} -> "
              f"{unit * pct(a, 0.95):8.1f} {scale} (ratio {pct(a, 0.95) / pct(b, 0.95):.2f})")


def run_batch(course: Path, subs_dir: Path, out: Path, n: int) -> float:
    cmd = [sys.executable, "-m", "grader", "--course", str(course), "grade", ASSIGNMENT, str(subs_dir),
           "--out", str(out)]
    started = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=server_env(), timeout=3600, check=False)
    wall = time.monotonic() - started
    if proc.returncode != 0:
        raise RuntimeError(f"rlgrade grade failed:\n{proc.stderr[-3000:]}")
    rate = n / wall
    print(f"rlgrade grade on the same {n} notebooks: {wall:.1f} s, {rate:.2f} submissions/s (worker start included)")
    return rate


# --------------------------------------------------------------------- staff pages


def fill_gradebook(db: Path, course: Path, size: int, template_db: Path) -> str:
    """``size`` students, each with one portal upload (graded) and one real result copied from the rush."""
    from grader.records.gradebook import Gradebook
    from grader.records.portal_store import PortalStore

    with Gradebook(template_db) as src:
        row = src.current(ASSIGNMENT)[0]
        result = src.result(ASSIGNMENT, row.student)
    assert result is not None
    notebook = next(iter((course / "reference_solutions" / ASSIGNMENT / "examples").glob("full_marks.ipynb")))
    data = notebook.read_bytes()
    with PortalStore(db) as store, Gradebook(db) as book:
        store.import_students([(f"s{i:04d}", f"Student {i}", f"s{i:04d}@example.edu") for i in range(size)])
        store.add_user("ta", "Tara TA", "ta@example.edu", "staff")
        for i in range(size):
            sid = f"s{i:04d}"
            sub_id = store.enqueue(ASSIGNMENT, sid, "a1_math.ipynb", data, max_per_hour=None)
            job = store.claim("bench")
            assert job is not None and job.submission.id == sub_id
            data_json = result.to_json()
            data_json["student"] = sid
            data_json["submission"] = {**data_json["submission"], "sha256": f"{i:064x}"}
            copy = result.__class__.from_json(data_json)
            gid = book.record(copy, submitted_at=job.submission.submitted_at)
            store.finish(sub_id, "bench", state="graded", score=copy.score, max_score=copy.max_score,
                         visible_score=0, visible_max=0, gradebook_id=gid)
        token = store.reset_token("ta")
    return token


def time_staff_pages(args: argparse.Namespace, course: Path, tmp: Path, template_db: Path) -> None:
    pages = {"dashboard": "/staff/", "queue": "/staff/queue", "gradebook": f"/staff/assignments/{ASSIGNMENT}",
             "roster": "/staff/roster", "student": "/staff/students/s0001"}
    print(f"Staff pages (median of {args.page_repeats} requests after a first one, on an idle server, ms):")
    print("  students " + "".join(f"{name:>11}" for name in pages) + "   gradebook page size")
    for size in args.staff_sizes:
        db = tmp / f"staff-{size}.db"
        token = fill_gradebook(db, course, size, template_db)
        server = start_server(course, db, tmp / f"staff-{size}.log", args.workers)
        try:
            client = Client(server.base)
            client.get("/signin")
            client.post_form("/signin", {"token": token})
            _wait_idle(client)
            times, sizes = [], {}
            for name, path in pages.items():
                client.get(path)  # the first view of a page after a start imports what it needs: not timed
                samples = []
                for _ in range(args.page_repeats):
                    t0 = time.perf_counter()
                    status, _, body = client.get(path)
                    samples.append(time.perf_counter() - t0)
                    if status != 200:
                        raise RuntimeError(f"{path}: HTTP {status}")
                sizes[name] = len(body)
                times.append(statistics.median(samples))
            print(f"  {size:>8} " + "".join(f"{1000 * t:>11.0f}" for t in times)
                  + f"   {sizes['gradebook'] / 1024:.0f} KiB")
        finally:
            stop_server(server)


def _wait_idle(client: Client) -> None:
    """Wait until every grading worker is warm (their start would be timed with the pages otherwise)."""
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        _, _, body = client.get("/staff/")
        text = body.decode("utf-8", "replace")
        if "Grading workers" in text and "starting" not in text.split("Grading workers", 1)[1][:2000]:
            time.sleep(1.0)
            return
        time.sleep(0.5)


# --------------------------------------------------------------------- main


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--students", type=int, default=200)
    parser.add_argument("--arrival-s", type=float, default=5.0)
    parser.add_argument("--poll-s", type=float, default=0.0,
                        help="poll every this many seconds, whatever the server says (default: as the page's "
                             "script does: 0.5 s, 3 s after 60 polls, never sooner than the server's poll_ms)")
    parser.add_argument("--timeout-s", type=float, default=900.0, help="give up on a student after this long")
    parser.add_argument("--workers", type=int, default=None, help="grading workers of the server (default: its own)")
    parser.add_argument("--kill", action="store_true", help="SIGKILL the server when half is graded, restart it")
    parser.add_argument("--rounds", type=int, default=1,
                        help="with --abusive: rushes with and without the abusive student, alternated (default 1)")
    parser.add_argument("--abusive-pause-s", type=float, default=0.0,
                        help="the abusive student's pause between an answer and their next upload (default 0)")
    parser.add_argument("--max-per-hour", type=int, default=0,
                        help="the server's upload allowance per student (default 0: none, so that nothing but the "
                             "portal's checks stops the abusive student of --abusive; each other student uploads once)")
    parser.add_argument("--abusive", action="store_true",
                        help="run the rush again with one abusive student (the red team's costly notebooks, "
                             "uploaded over and over from two threads) and compare the others' latency")
    parser.add_argument("--staff-sizes", default="200,500,1000")
    parser.add_argument("--page-repeats", type=int, default=5)
    parser.add_argument("--skip-rush", action="store_true", help="only the staff pages (from one small rush)")
    parser.add_argument("--skip-batch", action="store_true")
    parser.add_argument("--keep", action="store_true", help="keep the temporary folder")
    args = parser.parse_args()
    args.staff_sizes = [int(s) for s in args.staff_sizes.split(",") if s.strip()]
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # stop the servers on the way out (finally blocks)
    tmp = Path(tempfile.mkdtemp(prefix="rlgrade-rush-"))
    print(f"grader package: {PACKAGE_ROOT}; load average {os.getloadavg()[0]:.1f}; {os.cpu_count()} cores")
    try:
        course = make_course(tmp / "course")
        n = 8 if args.skip_rush else args.students
        books = make_notebooks(course, n, tmp / "subs")
        outcome = run_rush(args, course, tmp, books)
        if args.abusive and not args.skip_rush:
            # Alternated, so that a change in the machine's load (other jobs) weighs on both sides alike.
            calm, abused = [outcome], []
            for k in range(args.rounds):
                abused.append(run_rush(args, course, tmp, books, abusive=abusive_notebooks(), label=f"abusive-{k}"))
                if k + 1 < args.rounds:
                    calm.append(run_rush(args, course, tmp, books, label=f"rush-{k + 1}"))
            compare(_pooled(calm), _pooled(abused), rounds=args.rounds)
            outcome["ok"] = float(all(bool(o["ok"]) for o in calm + abused))
        if not args.skip_batch and not args.skip_rush:
            rate = run_batch(course, tmp / "subs", tmp / "batch", n)
            print(f"  portal drain rate / rlgrade grade rate: {outcome['drain'] / rate:.2f}")
        if args.staff_sizes:
            time_staff_pages(args, course, tmp, tmp / "rush.db")
        print(f"load average at the end {os.getloadavg()[0]:.1f}")
        return 0 if outcome["ok"] else 1
    finally:
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
