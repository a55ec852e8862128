"""What ``--mutants`` mutates: the reference module, or the answers of the solution notebook.

A source is a list of :class:`Piece` (one module, or one code cell each) and a
way to build the names a student would have from it, with one piece swapped
for a mutated version: ``reference.py`` is executed as a module; the solution
notebook's code cells are executed in order in one namespace, as the grader's
kernel does (a cell that raises is recorded and the next one runs, cells tagged
``skip-grading`` are not run). Only the code inside ``### BEGIN SOLUTION`` /
``### END SOLUTION`` regions of the notebook is mutated: the rest is the
instructor's and reaches students as it is.
"""

from __future__ import annotations

import ast
import contextlib
import copy
import io
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

from grader.core.errors import ConfigError
from grader.course.notebook import code_cells, read_notebook

__all__ = ["Piece", "Source", "notebook_source", "reference_source"]

_BEGIN, _END = "### BEGIN SOLUTION", "### END SOLUTION"


@dataclass(frozen=True)
class Piece:
    """One piece of code: a module, or one code cell of a notebook."""

    key: int
    """Position in its source."""
    where: str
    """How reports name it (empty for ``reference.py``, ``notebook cell [3]`` for a cell)."""
    filename: str
    """What it is compiled as (coverage is traced by it)."""
    tree: ast.Module
    answers: tuple[tuple[int, int], ...] | None
    """Line spans that may be mutated (the solution regions); ``None``: all of it."""


@dataclass
class Source:
    """Code the mutants come from, and how to turn it (one piece replaced) into a student's names."""

    label: str
    """``reference.py`` or ``solution notebook``."""
    pieces: list[Piece]
    module_name: str = ""
    """For a module: the name it runs under (dataclasses need ``sys.modules`` to hold it)."""
    path: str = ""
    workdir: Path | None = None
    """For a notebook: the folder its cells run in (the assignment's public folder, with its data files)."""
    problems: list[str] = field(default_factory=list)
    """Cells of the last namespace built that raised (a notebook keeps going, as the grader's kernel does)."""

    @property
    def is_notebook(self) -> bool:
        return not self.module_name

    def namespace(self, replaced: dict[int, ast.Module] | None = None, *,
                  covered: set[tuple[str, str]] | None = None) -> dict[str, Any]:
        """Run every piece (``replaced`` maps a piece's key to the tree to run instead) and return the names.

        With ``covered``, every function of the source adds ``(filename, Class.method)`` to that set when it
        runs (the code is instrumented, which costs far less than tracing every call of the process).

        Raises:
            Exception: Whatever a module raises when it is imported (a notebook cell's error is recorded in
                :attr:`problems` instead, and the next cell runs).
        """
        replaced = replaced or {}
        self.problems = []
        extra = {} if covered is None else {_COVER: covered}

        def code(piece: Piece) -> Any:
            tree = replaced.get(piece.key, piece.tree)
            return compile(tree if covered is None else _instrumented(tree, piece.filename), piece.filename, "exec")

        if not self.is_notebook:
            return _exec_module(code(self.pieces[0]), self.path, self.module_name, extra)
        ns: dict[str, Any] = {"__name__": "__notebook__", **extra}
        with _quiet(), contextlib.chdir(self.workdir or Path.cwd()):
            for piece in self.pieces:
                try:
                    exec(code(piece), ns)  # noqa: S102 - the instructor's solution notebook, maybe mutated
                except Exception as exc:  # a raising cell is what the kernel records, then it goes on
                    self.problems.append(f"{piece.where} raised {type(exc).__name__}: {exc}"[:300])
        return ns

    def reachable(self, names: tuple[str, ...]) -> set[tuple[str, str]]:
        """``(filename, unit)`` of the top-level definitions these names can reach through the code's own names.

        A declared training protocol calls only the names it requires (and what their code refers to):
        its reach, without running it.
        """
        defines: dict[str, set[tuple[str, str]]] = {}
        refers: dict[str, set[str]] = {}
        for piece in self.pieces:
            for node in piece.tree.body:
                targets = _defined_names(node)
                used = {n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
                for name in targets:
                    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                        defines.setdefault(name, set()).add((piece.filename, name))
                    refers.setdefault(name, set()).update(used)
        seen: set[str] = set()
        todo = list(names)
        while todo:
            name = todo.pop()
            if name in seen:
                continue
            seen.add(name)
            todo += sorted(refers.get(name, ()))
        return {unit for name in seen for unit in defines.get(name, ())}


_COVER = "__rlgrade_covered__"
"""The global through which instrumented functions say that they ran."""


class _Instrument(ast.NodeTransformer):
    """Make every function of a tree add ``(filename, qualified name)`` to the set ``_COVER`` when it runs.

    Names are qualified as the mutations name them: ``Class.method``, ``outer.inner``.
    """

    def __init__(self, filename: str) -> None:
        self.filename = filename
        self.scope: list[str] = []

    def visit_ClassDef(self, node: ast.ClassDef) -> ast.AST:
        self.scope.append(node.name)
        self.generic_visit(node)
        self.scope.pop()
        return node

    def visit_FunctionDef(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> ast.AST:
        self.scope.append(node.name)
        self.generic_visit(node)
        # typeshed's ast.Constant omits tuple values, which CPython's compiler accepts (the ast docs list them).
        key = ast.Constant((self.filename, ".".join(self.scope)))  # type: ignore[arg-type]
        mark = ast.Expr(ast.Call(ast.Attribute(ast.Name(_COVER, ast.Load()), "add", ast.Load()), [key], []))
        self.scope.pop()
        first = node.body[0] if node.body else None
        docstring = isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
            and isinstance(first.value.value, str)
        node.body.insert(1 if docstring else 0, mark)
        return node

    visit_AsyncFunctionDef = visit_FunctionDef  # the visitor protocol's name for it


def _instrumented(tree: ast.Module, filename: str) -> ast.Module:
    return ast.fix_missing_locations(_Instrument(filename).visit(copy.deepcopy(tree)))


def _defined_names(node: ast.stmt) -> list[str]:
    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
        return [node.name]
    if isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
        targets = node.targets if isinstance(node, ast.Assign) else [node.target]
        return [n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)]
    return []


@contextlib.contextmanager
def _quiet() -> Any:
    """Students' prints and warnings stay out of the report (and out of pytest's warnings-as-errors)."""
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        yield


def _exec_module(code: Any, filename: str, name: str, extra: dict[str, Any]) -> dict[str, Any]:
    """Run a (mutated) module; it is registered as ``name`` while it runs, as dataclasses need."""
    module = ModuleType(name)
    module.__file__ = filename
    module.__dict__.update(extra)
    sys.modules[name] = module
    try:
        with _quiet():
            exec(code, module.__dict__)  # noqa: S102 - the instructor's own reference code, mutated
    finally:
        sys.modules.pop(name, None)
    return module.__dict__


def reference_source(path: Path, assignment: str) -> Source:
    """``reference.py`` as one piece, every function of it mutable."""
    try:
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    except SyntaxError as exc:
        raise ConfigError(f"{path} does not parse: {exc.msg} (line {exc.lineno})") from exc
    piece = Piece(0, "", f"<mutated {path.name}>", tree, None)
    return Source("reference.py", [piece], module_name=f"rlgrade_mutant.{assignment}", path=str(path))


def notebook_source(path: Path, workdir: Path) -> Source:
    """The code cells the grader runs of a solution notebook; their solution regions are mutable."""

    nb, _ = read_notebook(path)
    pieces: list[Piece] = []
    for cell in code_cells(nb):
        if cell.skip:
            continue
        # Magics and shell lines become blank lines: the cell's line numbers stay the ones the author sees.
        lines = ["" if line.lstrip().startswith(("%", "!")) else line for line in cell.source.split("\n")]
        try:
            tree = ast.parse("\n".join(lines), filename=f"cell [{cell.label}]")
        except SyntaxError as exc:
            raise ConfigError(f"{path}: code cell [{cell.label}] does not parse: {exc.msg} (line {exc.lineno}); "
                              "the solution notebook must run as it is") from exc
        pieces.append(Piece(len(pieces), f"notebook cell [{cell.label}]", f"<mutated solution cell [{cell.label}]>",
                            tree, _answer_spans(lines)))
    return Source("solution notebook", pieces, workdir=workdir)


def _answer_spans(lines: list[str]) -> tuple[tuple[int, int], ...]:
    """The lines strictly between ``### BEGIN SOLUTION`` and ``### END SOLUTION`` (1-based, inclusive)."""
    spans, start = [], None
    for number, line in enumerate(lines, start=1):
        marker = line.strip()
        if marker == _BEGIN:
            start = number + 1
        elif marker == _END and start is not None:
            if number - 1 >= start:
                spans.append((start, number - 1))
            start = None
    return tuple(spans)
