"""The student side of the boundary: an IPython shell serving plain-data requests.

This module runs *inside* the sandbox, in the process that executes student
code. Everything it does can be undone or faked by that code, so nothing it
returns is trusted: the grader treats every reply as untrusted plain data and
decides scores in its own process. Its only jobs are to execute cells with
notebook semantics (magics, ``display``, rich outputs), to answer requests to
call a student function or read a variable, and to turn whatever comes back
into plain data (``grader.core.wire``).

Requests (``op``): ``put_files``, ``seed``, ``run_cell``, ``has``, ``get``,
``call``, ``harness``, ``release``, ``shutdown``. Replies carry the request
``id`` and a ``status``: ``ok``, ``raised`` (student code raised) or
``error`` (the request itself was bad).
"""

from __future__ import annotations

import io
import linecache
import os
import random
import re
import sys
import time
import traceback
from typing import Any, ClassVar

from grader.core import targets, wire

CELL_FILE_RE = re.compile(r"^<cell (\S+)>$")
MAX_TRACEBACK_FRAMES = 30

SHELL_REFUSED = (
    "Shell commands (lines starting with '!', %%bash, %sx, ...) are disabled while grading: "
    "the grader runs Python code only. Remove the line, or keep it in a cell marked as not graded."
)
INSTALL_REFUSED = (
    "Installing packages is not possible while grading: the grading environment already has "
    "its packages (see the assignment's requirements file). Remove the install line."
)
REFUSED_LINE_MAGICS = {"sx": SHELL_REFUSED, "system": SHELL_REFUSED, "sc": SHELL_REFUSED,
                       "alias": SHELL_REFUSED, "rehashx": SHELL_REFUSED,
                       "pip": INSTALL_REFUSED, "conda": INSTALL_REFUSED, "mamba": INSTALL_REFUSED,
                       "micromamba": INSTALL_REFUSED, "uv": INSTALL_REFUSED}
REFUSED_CELL_MAGICS = {name: SHELL_REFUSED for name in
                       ("bash", "sh", "script", "perl", "ruby", "python", "python2", "python3",
                        "pypy", "system", "sx", "!")}


class RefusedCommand(RuntimeError):
    """Raised in place of a shell escape or a package install."""


class _BoundedStream(io.TextIOBase):
    """A text stream that records writes into a cell's outputs, up to a byte budget."""

    def __init__(self, name: str, sink: _OutputSink) -> None:
        self.name = name
        self._sink = sink

    def writable(self) -> bool:
        return True

    def write(self, text: Any) -> int:
        if not isinstance(text, str):
            text = str(text)
        self._sink.stream(self.name, text)
        return len(text)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False

    @property
    def encoding(self) -> str:  # type: ignore[override]
        return "utf-8"


class _OutputSink:
    """Collects one cell's outputs in nbformat shape, truncating past ``limit`` bytes."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.reset()

    def reset(self) -> None:
        self.outputs: list[dict[str, Any]] = []
        self.used = 0
        self.dropped = 0

    def _budget(self, n: int) -> int:
        room = max(self.limit - self.used, 0)
        take = min(room, n)
        self.used += take
        self.dropped += n - take
        return take

    def stream(self, name: str, text: str) -> None:
        take = self._budget(len(text.encode("utf-8", "replace")))
        if take <= 0:
            return
        text = text.encode("utf-8", "replace")[:take].decode("utf-8", "ignore")
        if self.outputs and self.outputs[-1].get("output_type") == "stream" and self.outputs[-1]["name"] == name:
            self.outputs[-1]["text"] += text
        else:
            self.outputs.append({"output_type": "stream", "name": name, "text": text})

    def rich(self, output: dict[str, Any]) -> None:
        data = output.get("data", {})
        size = sum(len(v) if isinstance(v, str) else len(repr(v)) for v in data.values())
        if self._budget(size) < size:
            return
        self.outputs.append(output)

    def finish(self) -> list[dict[str, Any]]:
        if self.dropped:
            self.outputs.append({"output_type": "stream", "name": "stderr",
                                 "text": f"\n[output truncated: {self.dropped} more bytes not kept]\n"})
        return self.outputs


def _plain_data(data: dict[str, Any]) -> dict[str, Any]:
    """Keep only string (or JSON) mime bundles; bytes become base64 text as Jupyter does."""
    import base64
    out: dict[str, Any] = {}
    for mime, value in data.items():
        if isinstance(value, bytes):
            out[str(mime)] = base64.b64encode(value).decode()
        elif isinstance(value, (str, dict, list)):
            out[str(mime)] = value
        else:
            out[str(mime)] = str(value)
    return out


def format_student_traceback(exc: BaseException) -> list[str]:
    """Format an exception showing only frames from the student's own code.

    Frames of the grader's worker, of IPython and of libraries are dropped, so
    the student sees where *their* code failed. If no student frame is left
    (the error happened inside a library called with bad arguments), the
    innermost frame is kept.
    """
    frames = traceback.extract_tb(exc.__traceback__)
    home = os.environ.get("HOME", "/home/student").rstrip("/") + "/"
    own = [f for f in frames if CELL_FILE_RE.match(f.filename) or f.filename.startswith(home)]
    if not own and frames:
        own = [frames[-1]]
    own = own[-MAX_TRACEBACK_FRAMES:]
    lines = ["Traceback (most recent call last):"]
    for f in own:
        m = CELL_FILE_RE.match(f.filename)
        where = f"Cell [{m.group(1)}]" if m else f"File {f.filename!r}"
        lines.append(f"  {where}, line {f.lineno}, in {f.name}")
        if f.line:
            lines.append(f"    {f.line.strip()}")
    lines.extend(s.rstrip("\n") for s in traceback.format_exception_only(type(exc), exc))
    return lines


def _message(exc: BaseException) -> str:
    try:
        return str(exc)[:4000]
    except Exception:
        return "<unprintable>"


def _exc_info(exc: BaseException) -> dict[str, Any]:
    return {"ename": type(exc).__name__, "evalue": _message(exc), "traceback": format_student_traceback(exc)}


class Worker:
    """Executes cells and answers requests on one channel. Created once per sandbox."""

    def __init__(self, channel: Any, max_output_bytes: int = 64 * 1024) -> None:
        global _PREPARED
        self.channel = channel
        self.handles: dict[str, Any] = {}
        self.harness_ns: dict[str, Any] = {"__builtins__": __builtins__}
        prepared, _PREPARED = _PREPARED, None
        if prepared is not None:
            self.sink, self.shell = prepared
            self.sink.limit = max_output_bytes
            self.sink.reset()
        else:
            self.sink = _OutputSink(max_output_bytes)
            self.shell = _make_shell(self.sink)
        self.cell_label = "?"
        self.stdout = _BoundedStream("stdout", self.sink)
        self.stderr = _BoundedStream("stderr", self.sink)

    # ----------------------------------------------------------------- transport

    def send(self, message: dict[str, Any]) -> None:
        try:
            data = wire.encode_frame(message)
        except (wire.WireError, TypeError, ValueError, RecursionError) as exc:
            data = wire.encode_frame({"id": message.get("id"), "status": "error",
                                      "error": f"{wire.NOT_PLAIN_DATA}: {exc}"})
        self.channel.write(data)
        self.channel.flush()

    def serve(self) -> None:
        """Answer requests until ``shutdown`` or until the grader closes the channel."""
        while True:
            try:
                request = wire.read_frame(self.channel)
            except (EOFError, OSError):
                return
            except wire.WireError as exc:
                self.send({"id": None, "status": "error", "error": f"bad request: {exc}"})
                continue
            op = request.get("op")
            if op == "shutdown":
                self.send({"id": request.get("id"), "status": "ok"})
                return
            handler = getattr(self, f"op_{op}", None) if isinstance(op, str) else None
            reply: dict[str, Any]
            if handler is None:
                reply = {"status": "error", "error": f"unknown op {op!r}"}
            else:
                try:
                    reply = handler(request)
                except Exception as exc:
                    reply = {"status": "raised", **_exc_info(exc)}
            reply["id"] = request.get("id")
            self.send(reply)

    # ----------------------------------------------------------------- operations

    def op_put_files(self, request: dict[str, Any]) -> dict[str, Any]:
        for name, data in request.get("files", {}).items():
            path = os.path.normpath(os.path.join(os.getcwd(), name))
            if not path.startswith(os.getcwd() + os.sep):
                return {"status": "error", "error": f"bad file name {name!r}"}
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with open(path, "wb") as f:
                f.write(data)
        return {"status": "ok"}

    def op_seed(self, request: dict[str, Any]) -> dict[str, Any]:
        seed_everything(int(request["seed"]))
        return {"status": "ok"}

    def op_run_cell(self, request: dict[str, Any]) -> dict[str, Any]:
        code = request.get("code", "")
        self.cell_label = str(request.get("label", "?"))
        self.sink.reset()
        start = time.perf_counter()
        errors: list[dict[str, Any]] = []
        self.shell._rlgrade_errors = errors
        old = sys.stdout, sys.stderr
        sys.stdout, sys.stderr = self.stdout, self.stderr
        try:
            self.shell.run_cell(code, store_history=True)
        except BaseException as exc:
            errors.append({"output_type": "error", **_exc_info(exc)})
        finally:
            sys.stdout, sys.stderr = old
        outputs = self.sink.finish()
        outputs.extend(errors)
        return {"status": "ok", "outputs": outputs, "error": errors[0] if errors else None,
                "execution_count": self.shell.execution_count - 1,
                "duration_s": time.perf_counter() - start}

    def _resolve(self, target: str) -> Any:
        return targets.resolve(target, self.shell.user_ns, self.handles, self.harness_ns)

    def _unref(self, value: Any) -> Any:
        return targets.unref(value, self._resolve)

    def op_has(self, request: dict[str, Any]) -> dict[str, Any]:
        try:
            obj = self._resolve(request["target"])
        except _Missing:
            return {"status": "ok", "exists": False, "kind": None}
        kind = "class" if isinstance(obj, type) else "callable" if callable(obj) else "value"
        return {"status": "ok", "exists": True, "kind": kind, "type": wire._type_name(obj)}

    def op_get(self, request: dict[str, Any]) -> dict[str, Any]:
        try:
            value = self._resolve(request["target"])
        except _Missing as exc:
            return {"status": "missing", "name": str(exc)}
        return {"status": "ok", "value": value}

    def op_call(self, request: dict[str, Any]) -> dict[str, Any]:
        try:
            func = self._resolve(request["target"])
        except _Missing as exc:
            return {"status": "missing", "name": str(exc)}
        args = self._unref(request.get("args", []))
        kwargs = self._unref(request.get("kwargs", {}))
        self.sink.reset()
        old = sys.stdout, sys.stderr
        sys.stdout, sys.stderr = self.stdout, self.stderr
        try:
            result = func(*args, **kwargs)
        except BaseException as exc:
            return {"status": "raised", **_exc_info(exc), "outputs": self.sink.finish()}
        finally:
            sys.stdout, sys.stderr = old
        reply: dict[str, Any] = {"status": "ok", "outputs": self.sink.finish()}
        store = request.get("store_as")
        if store:
            self.handles[str(store)] = result
            reply["type"] = wire._type_name(result)
        if request.get("want_value", True):
            reply["value"] = result
        return reply

    def op_harness(self, request: dict[str, Any]) -> dict[str, Any]:
        code = compile(request["code"], "<grader harness>", "exec")
        exec(code, self.harness_ns)  # noqa: S102 - grader-authored helper code, no secrets
        return {"status": "ok"}

    def op_release(self, request: dict[str, Any]) -> dict[str, Any]:
        self.handles.pop(str(request.get("name")), None)
        return {"status": "ok"}

    def op_ping(self, request: dict[str, Any]) -> dict[str, Any]:
        return {"status": "ok", "pid": os.getpid()}


_Missing = targets.MissingTarget


def seed_everything(seed: int) -> None:
    """Seed Python's ``random``, numpy's global RNG and torch, now or, if not imported yet, when they are.

    A library the zygote did not preload is imported by a cell later: :class:`_SeedOnImport` seeds it
    with this seed the moment its import ends, so a submission draws the same numbers whether or not
    the assignment preloads the library.
    """
    _SeedOnImport.seed = seed
    random.seed(seed)
    mtrand = sys.modules.get("numpy.random.mtrand")
    if mtrand is not None:
        _seed_numpy(mtrand, seed)
    torch = sys.modules.get("torch")
    if torch is not None and hasattr(torch, "manual_seed"):
        _seed_torch(torch, seed)
    if _SeedOnImport not in sys.meta_path and not (mtrand and torch):
        sys.meta_path.insert(0, _SeedOnImport)


def _seed_numpy(mtrand: Any, seed: int) -> None:
    # np.random.seed is mtrand.seed: the legacy global generator lives in numpy.random.mtrand.
    mtrand.seed(seed % (2**32))


def _seed_torch(torch: Any, seed: int) -> None:
    torch.manual_seed(seed)


class _SeedingLoader:
    """Runs the real loader of a module, then seeds the module with the sandbox's current seed."""

    def __init__(self, real: Any, seeder: Any) -> None:
        self.real = real
        self.seeder = seeder

    def create_module(self, spec: Any) -> Any:
        return self.real.create_module(spec)

    def exec_module(self, module: Any) -> None:
        self.real.exec_module(module)
        if _SeedOnImport.seed is not None:
            try:
                self.seeder(module, _SeedOnImport.seed)
            except Exception:  # noqa: S110 - a module of the student's own by that name: their import, unseeded
                pass

    def __getattr__(self, name: str) -> Any:  # get_resource_reader, is_package, ... of the real loader
        return getattr(self.real, name)


class _SeedOnImport:
    """A meta path finder: when a cell imports numpy (its global generator) or torch, seed it on arrival."""

    seed: int | None = None
    SEEDERS: ClassVar[dict[str, Any]] = {"numpy.random.mtrand": _seed_numpy, "torch": _seed_torch}

    @classmethod
    def find_spec(cls, name: str, path: Any = None, target: Any = None) -> Any:
        seeder = cls.SEEDERS.get(name)
        if seeder is None:
            return None
        import importlib.machinery
        spec = importlib.machinery.PathFinder.find_spec(name, path, target)
        if spec is not None and spec.loader is not None:
            # typeshed types ModuleSpec.loader as the importlib.abc.Loader ABC; the import system needs only
            # create_module/exec_module, which the wrapper has (and it delegates the rest to the real loader).
            spec.loader = _SeedingLoader(spec.loader, seeder)  # type: ignore[assignment]
        return spec


def _refuse(message: str) -> Any:
    def refused(*_args: Any, **_kwargs: Any) -> None:
        raise RefusedCommand(message)
    return refused


def _make_shell(sink: _OutputSink) -> Any:
    """Create the IPython shell with output capture and refusals installed."""
    from IPython.core.compilerop import CachingCompiler
    from IPython.core.displayhook import DisplayHook
    from IPython.core.displaypub import DisplayPublisher
    from IPython.core.interactiveshell import InteractiveShell
    worker_ref: dict[str, Any] = {}

    class CellCompiler(CachingCompiler):
        def get_code_name(self, raw_code: str, transformed_code: str, number: int) -> str:
            return f"<cell {worker_ref.get('label', number)}>"

    class Publisher(DisplayPublisher):
        def publish(self, data: Any, metadata: Any = None, source: Any = None, *,
                    transient: Any = None, update: bool = False, **_kw: Any) -> None:
            sink.rich({"output_type": "display_data", "data": _plain_data(dict(data or {})),
                       "metadata": dict(metadata or {})})

        def clear_output(self, wait: bool = False) -> None:
            pass

    class Hook(DisplayHook):
        def write_output_prompt(self) -> None:
            pass

        def write_format_data(self, format_dict: Any, md_dict: Any = None) -> None:
            # prompt_count: the number of the cell running now (IPython counts the next one from its start).
            sink.rich({"output_type": "execute_result", "execution_count": self.prompt_count,
                       "data": _plain_data(dict(format_dict)), "metadata": dict(md_dict or {})})

        def finish_displayhook(self) -> None:
            pass

    class GraderShell(InteractiveShell):
        def init_displayhook(self) -> None:
            self.displayhook = Hook(shell=self, cache_size=self.cache_size)
            # IPython infers configurables as list[InteractiveShell] from its ``[self]``; it holds any Configurable.
            self.configurables.append(self.displayhook)  # type: ignore[arg-type]
            self.display_trap = __import__("IPython.core.display_trap", fromlist=["DisplayTrap"]).DisplayTrap(
                hook=self.displayhook)

        def init_display_pub(self) -> None:
            self.display_pub = Publisher(shell=self, parent=self)
            self.configurables.append(self.display_pub)  # type: ignore[arg-type]  # as in init_displayhook

        def showtraceback(self, exc_tuple: Any = None, *args: Any, **kwargs: Any) -> None:
            _etype, value, tb = exc_tuple or sys.exc_info()
            if value is None:
                return
            if tb is not None and value.__traceback__ is None:
                value = value.with_traceback(tb)
            getattr(self, "_rlgrade_errors", []).append({"output_type": "error", **_exc_info(value)})

        def showsyntaxerror(self, filename: Any = None, running_compiled_code: bool = False) -> None:
            etype, value, _tb = sys.exc_info()
            if value is not None:
                info = _exc_info(value)
                info["traceback"] = [s.rstrip("\n") for s in traceback.format_exception_only(etype, value)]
                getattr(self, "_rlgrade_errors", []).append({"output_type": "error", **info})

        def showindentationerror(self) -> None:
            self.showsyntaxerror()

        def _format_exception_for_storage(self, exception: BaseException, *args: Any, **kwargs: Any
                                          ) -> dict[str, Any]:
            # IPython formats every exception of a cell a second time, with its verbose traceback, for the
            # history it keeps (disabled here): half a sandbox's CPU time on notebooks whose test cells
            # fail. What is shown is showtraceback's; the history gets the exception's name and message.
            return {"ename": type(exception).__name__, "evalue": _message(exception), "traceback": []}

        def system(self, cmd: str) -> None:
            raise RefusedCommand(SHELL_REFUSED)

        system_piped = system_raw = system

        def getoutput(self, cmd: str, split: bool = True, depth: int = 0) -> None:
            raise RefusedCommand(SHELL_REFUSED)

        def enable_gui(self, gui: Any = None) -> None:
            pass

    from traitlets.config import Config
    config = Config()
    # No history database, and so no history-saving thread: the zygote forks with its main thread only.
    config.HistoryManager.enabled = False
    config.HistoryManager.hist_file = ":memory:"
    shell = GraderShell(config=config, compiler_class=CellCompiler, colors="nocolor", autocall=0,
                        history_length=0, cache_size=1000)
    mm = shell.magics_manager
    for name, message in REFUSED_LINE_MAGICS.items():
        mm.magics["line"][name] = _refuse(message)
    for name, message in REFUSED_CELL_MAGICS.items():
        mm.magics["cell"][name] = _refuse(message)
    shell._rlgrade_label_ref = worker_ref  # type: ignore[attr-defined]
    return shell


_PREPARED: tuple[_OutputSink, Any] | None = None
"""A shell (and its output sink) made by :func:`warm_up` in the zygote, before any student code exists.

Each sandbox forked from the zygote takes its own copy-on-write copy, untouched, so no state passes
from one submission to the next; making it costs 50 to 60 ms of CPU, once per zygote instead of once
per submission."""


def warm_up() -> None:
    """Import IPython's shell machinery and make the shell before forking (cost paid once per zygote)."""
    global _PREPARED  # noqa: PLW0603 - one per zygote, see _PREPARED
    import IPython.core.interactiveshell  # noqa: F401

    sink = _OutputSink(64 * 1024)
    shell = _make_shell(sink)
    # The first cell a shell runs imports its logger and debugger and builds the display formatters' type
    # tables: 12 ms of every submission's first cell, paid here once. Silent and without history, this
    # run leaves no trace a submission could see (user namespace, execution count, history, outputs).
    shell.display_formatter.format(0)
    shell.run_cell("pass", store_history=False, silent=True)
    sink.reset()
    _PREPARED = (sink, shell)


def run_worker(channel_fd: int, max_output_bytes: int) -> None:
    """Entry point in the Linux sandbox (forked by the zygote): serve on the socket at ``channel_fd``."""
    import socket
    sock = socket.socket(fileno=channel_fd)
    serve_channel(sock.makefile("rwb"), max_output_bytes)


# --------------------------------------------------------------------- the portable entry point


class _Duplex:
    """Two binary streams as one read/write channel (the portable sandbox's stdin and stdout)."""

    def __init__(self, reader: Any, writer: Any) -> None:
        self._reader = reader
        self._writer = writer

    def read(self, n: int) -> bytes:
        return self._reader.read(n)

    def write(self, data: bytes) -> int:
        return self._writer.write(data)

    def flush(self) -> None:
        self._writer.flush()


def _portable_limits(limits: dict[str, Any]) -> None:
    """The limits this system can set on its own process (none on Windows, which has no ``resource``)."""
    try:
        import resource  # POSIX only
    except ImportError:
        return
    cpu = int(limits.get("cpu_time_s", 0))
    wanted = [(getattr(resource, "RLIMIT_CORE", None), 0)]
    if cpu > 0:
        wanted.append((getattr(resource, "RLIMIT_CPU", None), cpu))
    if int(limits.get("max_file_bytes", 0)) > 0:
        wanted.append((getattr(resource, "RLIMIT_FSIZE", None), int(limits["max_file_bytes"])))
    for which, value in wanted:
        if which is None:
            continue
        try:
            _soft, hard = resource.getrlimit(which)
            cap = value if hard == resource.RLIM_INFINITY else min(value, hard)
            resource.setrlimit(which, (cap, hard))
        except (OSError, ValueError):
            pass  # a system that refuses one limit still runs the notebook with the others


def run_stdio_worker(config: dict[str, Any]) -> None:
    """Entry point of the portable sandbox (:mod:`grader.sandbox.portable`): serve on stdin and stdout.

    The channel is the original stdin/stdout; file descriptors 0, 1 and 2 are
    then pointed at the null device and at stderr, so that what the notebook
    prints (even with ``os.write(1, ...)``) lands in the raw output, never in
    the grader's channel.
    """
    reader = os.fdopen(os.dup(0), "rb", buffering=0)
    writer = os.fdopen(os.dup(1), "wb", buffering=0)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    os.dup2(2, 1)
    sys.stdin = open(os.devnull)
    sys.stdout = open(1, "w", closefd=False)
    _portable_limits(config.get("limits", {}))
    for name in config.get("preload", []):
        try:
            __import__(name)
        except Exception:  # noqa: S110 - a missing module is the notebook's error to report, when it imports it
            pass
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)
    serve_channel(_Duplex(reader, writer), int(config.get("max_output_bytes", 64 * 1024)))


def serve_channel(channel: Any, max_output_bytes: int) -> None:
    """Greet the grader on ``channel``, then answer its requests until it says ``shutdown``."""
    worker = Worker(channel, max_output_bytes)
    label_ref = worker.shell._rlgrade_label_ref

    original_run_cell = worker.op_run_cell

    def run_cell_with_label(request: dict[str, Any]) -> dict[str, Any]:
        label_ref["label"] = str(request.get("label", "?"))
        return original_run_cell(request)

    worker.op_run_cell = run_cell_with_label  # type: ignore[method-assign]
    linecache.clearcache()
    worker.send({"id": "hello", "status": "ok", "pid": os.getpid()})
    worker.serve()


if __name__ == "__main__":
    import json

    if len(sys.argv) != 3 or sys.argv[1] != "--stdio":
        sys.exit("usage: python -m grader.inside.shell --stdio CONFIG_JSON (started by rlgrade, not by hand)")
    run_stdio_worker(json.loads(sys.argv[2]))
