"""``rlgrade serve``: the portal's web server and its grading workers, in one command.

:func:`serve` takes a lock beside the gradebook (one server per gradebook
file), puts back in the queue what a previous server left half-graded,
starts the grading workers (:class:`~grader.portal.queue_worker.GradingService`)
and serves the application with waitress, a production WSGI server, until
SIGINT or SIGTERM. See ``docs/portal.md`` for running it behind nginx, as a
systemd service, and for backups.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

from grader.core.errors import UsageError
from grader.course.config import Course, find_course
from grader.records.locks import server_lock

__all__ = ["CONNECTION_LIMIT", "default_files_dir", "serve"]

CONNECTION_LIMIT = 4096
"""Open client connections the web server accepts at once (waitress's default is 100)."""
RECV_BYTES = 256 * 1024
"""Bytes waitress reads from a socket at a time (its default is 8 KiB): a 20 MB notebook is read in 80 turns of
its one I/O loop instead of 2,500, which keeps every other visitor's requests moving while uploads arrive."""


def default_files_dir(db_path: Path) -> Path:
    """Where feedback pages go by default: ``portal.db`` -> ``portal-files/`` beside it."""
    db_path = Path(db_path)
    return db_path.with_name(f"{db_path.stem}-files")


def serve(course: Course | str | os.PathLike[str] | None, db_path: str | os.PathLike[str], *,
          host: str = "127.0.0.1", port: int = 8000, files_dir: str | os.PathLike[str] | None = None,
          max_per_hour: int | None = 6, max_upload_mb: float = 20.0, workers: int | None = None,
          behind_proxy: bool = False,
          require_isolation: bool = True, title: str | None = None, threads: int = 8,
          stream: TextIO | None = None, on_ready: Callable[[str], None] | None = None) -> int:
    """Run the portal until SIGINT or SIGTERM; return the exit status.

    Args:
        course: the course (a :class:`Course`, its folder, or ``None`` to look it up like every command).
        db_path: the gradebook file, created if missing; the portal's tables go in it too.
        host: the address to listen on; keep ``127.0.0.1`` behind a reverse proxy.
        port: the port; ``0`` picks a free one (the address is printed).
        files_dir: where feedback pages and reports are written (default: ``DB-files/`` beside the database).
        max_per_hour: uploads per student per hour; ``None`` or ``0``: no limit.
        max_upload_mb: the largest notebook accepted.
        workers: grading processes (each grades one submission at a time); ``None``: chosen from the
            machine (:func:`~grader.portal.queue_worker.choose_workers`).
        behind_proxy: trust one reverse proxy's ``X-Forwarded-*`` headers (cookies become Secure over https).
        require_isolation: refuse to grade without namespaces (``--allow-weak-sandbox`` turns this off).
        title: the course's name in page headers (default: ``[course] title`` of the course's ``course.toml``,
            else the course folder's name).
        threads: request threads of the web server.
        stream: where the start-up lines go (default stdout).
        on_ready: called with the portal's address once it accepts connections.

    Raises:
        UsageError: another server holds the gradebook, or a bad setting.
        GradebookError: the database cannot be opened.
    """
    from grader.core.extras import require  # noqa: PLC0415 - the modules below need the [portal] extra:

    require("flask", "rlgrade serve")
    require("waitress", "rlgrade serve")
    from waitress import create_server  # noqa: PLC0415 - checked first, for a clear message

    from grader.portal.app import PortalSettings, create_app  # noqa: PLC0415 - as above
    from grader.portal.queue_worker import GradingService, WorkerSettings, choose_workers  # noqa: PLC0415 - as above
    from grader.records.gradebook import Gradebook  # noqa: PLC0415 - as above
    from grader.records.portal_store import PortalStore  # noqa: PLC0415 - as above

    stream = stream or sys.stdout
    course = course if isinstance(course, Course) else find_course(course)
    db = Path(db_path).resolve()
    files = Path(files_dir).resolve() if files_dir else default_files_dir(db)
    if workers is not None and workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")
    if max_upload_mb <= 0:
        raise UsageError(f"--max-upload-mb must be positive, got {max_upload_mb:g}")
    settings = PortalSettings(course_root=course.root, db_path=db, files_dir=files, title=title or course.title,
                              max_per_hour=max_per_hour or None, max_upload_mb=max_upload_mb,
                              behind_proxy=behind_proxy)
    sizing = "as asked"
    if workers is None:
        workers, why = choose_workers(course)
        sizing = f"chosen for this machine: {why}"
    with server_lock(db):
        files.mkdir(parents=True, exist_ok=True)
        store = PortalStore(db)
        book = Gradebook(db)
        requeued, failed = store.requeue_running(reason="the server stopped while grading it")
        service = GradingService(WorkerSettings(db_path=db, course_root=course.root, files_dir=files,
                                                require_isolation=require_isolation, log=True), workers=workers)
        service.start()
        try:
            app = create_app(settings, store, book, service)
            shared = app.extensions["rlgrade_portal"]
            shared.checker.start()  # the upload checkers import the notebook reader while the server starts
            # waitress reads a whole body before the application sees it: bodies a little over the limit reach
            # the application, which explains the limit; absurd ones are cut off by waitress itself.
            body_limit = max(4 * settings.max_upload_bytes, settings.max_upload_bytes + 16 * 2**20)
            # Browsers keep connections open: during a rush every student holds one or more, so the limit is
            # far above waitress's default of 100 (past which new visitors wait for a free slot), poll()
            # replaces select() (which stops at 1024 descriptors), and the process may open that many.
            connections = _raise_open_files_limit(CONNECTION_LIMIT + 256) - 256
            server: Any = create_server(app, host=host, port=port, threads=threads, ident="rlgrade",
                                        max_request_body_size=body_limit, connection_limit=connections,
                                        asyncore_use_poll=True, channel_timeout=60, recv_bytes=RECV_BYTES)
            address = f"http://{_url_host(server.effective_host)}:{server.effective_port}/"
            if requeued or failed:
                print(f"{requeued} submission(s) left half-graded by the previous run are back in the queue"
                      + (f"; {failed} that failed too often are marked failed" if failed else ""), file=stream)
            print(f"rlgrade portal for {course.root} on {address}  (gradebook {db}; feedback {files}; "
                  f"{workers} grading worker(s), {sizing}). Stop with Ctrl-C.", file=stream, flush=True)
            if on_ready is not None:
                on_ready(address)

            def stop(signum: int, frame: FrameType | None) -> None:
                raise KeyboardInterrupt

            previous = signal.signal(signal.SIGTERM, stop)
            try:
                server.run()
            except KeyboardInterrupt:
                pass
            finally:
                signal.signal(signal.SIGTERM, previous)
                server.close()
                shared.close()
        finally:
            service.stop()
            book.close()
            store.close()
    print("rlgrade portal stopped; queued submissions are kept for the next start.", file=stream, flush=True)
    return 0


def _raise_open_files_limit(wanted: int) -> int:
    """Raise this process's soft limit of open files towards ``wanted`` (up to the hard limit); return it."""
    import resource  # noqa: PLC0415 - POSIX only; the server also runs where it is missing

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    target = wanted if hard == resource.RLIM_INFINITY else min(wanted, hard)
    if soft != resource.RLIM_INFINITY and soft < target:
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
    return int(soft) if soft != resource.RLIM_INFINITY else wanted


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host
