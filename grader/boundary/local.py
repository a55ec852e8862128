"""An in-process stand-in for the sandbox: the student's names in a plain namespace.

Used where there is nothing to protect: a student's own ``check()`` inside
their notebook, calibration scripts that run the reference over many seeds,
and tests. Values still make the round trip through :mod:`grader.core.wire`, so a
check sees exactly the plain data it would see across the real boundary.
"""

from __future__ import annotations

import ast
import contextlib
import io
import random
import sys
import traceback
from pathlib import Path
from typing import Any

from grader.boundary.proxy import CodeRun, RemoteObject, StudentProxy
from grader.core import targets, wire
from grader.core.outcomes import MissingName, StudentCodeError, UnanswerableCall
from grader.course.notebook import SKIP_TAG, code_cells, read_notebook


def _roundtrip(value: Any) -> Any:
    return wire.decode_frame_bytes(wire.encode_frame({"v": value}))["v"]


class LocalStudent(StudentProxy):
    """The :class:`StudentProxy` interface over a dict of names (a module's or a notebook's)."""

    def __init__(self, namespace: dict[str, Any]) -> None:
        self.namespace = namespace
        self.handles: dict[str, Any] = {}
        self.harness_ns: dict[str, Any] = {}
        self._n = 0

    def _resolve(self, target: str) -> Any:
        try:
            return targets.resolve(target, self.namespace, self.handles, self.harness_ns)
        except targets.MissingTarget as exc:
            raise MissingName(str(exc)) from None

    def _unref(self, value: Any) -> Any:
        return targets.unref(value, self._resolve)

    def _invoke(self, target: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
        func = self._resolve(target)
        args = self._unref(_roundtrip(list(args)))
        kwargs = self._unref(_roundtrip(kwargs))
        try:
            return func(*args, **kwargs)
        except Exception as exc:
            lines = traceback.format_exception_only(type(exc), exc)
            raise StudentCodeError(f"`{target.lstrip('@')}(...)`", type(exc).__name__, str(exc),
                                   [x.rstrip() for x in lines]) from None

    def has(self, name: str) -> bool:
        try:
            self._resolve(name)
        except MissingName:
            return False
        return True

    def get(self, name: str) -> Any:
        return _roundtrip(self._resolve(name))

    def call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        value = self._invoke(name, args, kwargs)
        try:
            return _roundtrip(value)
        except wire.WireError as exc:  # as the sandbox's worker answers a value it cannot send
            raise UnanswerableCall(f"`{name.lstrip('@')}(...)`", f"{wire.NOT_PLAIN_DATA}: {exc}") from None

    def new(self, name: str, *args: Any, **kwargs: Any) -> RemoteObject:
        self._n += 1
        handle = f"h{self._n}"
        obj = self._invoke(name, args, kwargs)
        self.handles[handle] = obj
        return RemoteObject(self, handle, type(obj).__qualname__)

    def harness(self, code: str) -> None:
        exec(compile(code, "<grader harness>", "exec"), self.harness_ns)  # noqa: S102 - grader's own code

    def release(self, handle: str) -> None:
        self.handles.pop(handle, None)

    def run_code(self, source: str, label: str = "test") -> CodeRun:
        buf = io.StringIO()
        outputs: list[dict[str, Any]] = []
        try:
            with contextlib.redirect_stdout(buf):
                tree = ast.parse(source)
                last = tree.body[-1] if tree.body else None
                if isinstance(last, ast.Expr):
                    tree.body.pop()
                else:
                    last = None
                exec(compile(tree, f"<cell {label}>", "exec"), self.namespace)  # noqa: S102 - trusted code only
                if last is not None:
                    value = eval(compile(ast.Expression(last.value), f"<cell {label}>", "eval"),  # noqa: S307
                                 self.namespace)
                    if value is not None:
                        outputs.append({"output_type": "execute_result", "execution_count": None,
                                        "data": {"text/plain": repr(value)}, "metadata": {}})
        except Exception as exc:
            return CodeRun({"ename": type(exc).__name__, "evalue": str(exc),
                            "traceback": traceback.format_exception_only(type(exc), exc)},
                           [{"output_type": "stream", "name": "stdout", "text": buf.getvalue()}])
        return CodeRun(None, [{"output_type": "stream", "name": "stdout", "text": buf.getvalue()}, *outputs])

    def seed(self, seed: int) -> None:
        random.seed(seed)
        np = sys.modules.get("numpy")
        if np is not None:
            np.random.seed(seed % (2**32))
        torch = sys.modules.get("torch")
        if torch is not None:
            torch.manual_seed(seed)


def namespace_of_notebook(path: Any, *, skip_tags: tuple[str, ...] = (SKIP_TAG,)) -> dict[str, Any]:
    """Execute a notebook's code cells (outside any sandbox) and return its namespace.

    Only for trusted notebooks: the reference solution, in calibration scripts and tests.
    """

    nb, _ = read_notebook(Path(path))
    ns: dict[str, Any] = {"__name__": "__notebook__"}
    for cell in code_cells(nb):
        if cell.skip or any(t in cell.tags for t in skip_tags):
            continue
        source = "\n".join(line for line in cell.source.splitlines() if not line.lstrip().startswith(("%", "!")))
        exec(compile(source, f"<cell {cell.label}>", "exec"), ns)  # noqa: S102 - trusted notebook only
    return ns
