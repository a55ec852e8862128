"""The mutation operators of ``rlgrade validate --mutants``: small changes a student's bug would make.

A comparison flipped (``>=`` to ``>``), a constant changed (``n`` to ``n+1``,
``0.5`` to ``0.6``, ``1`` to ``0``), ``max`` and ``min`` (or ``argmax`` and
``argmin``) swapped, ``sum`` turned into ``mean``, a term of a ``+`` or ``-``
dropped, an arithmetic or boolean operator swapped. Only code inside function
bodies is mutated (module-level code runs at import, not in a check), and
annotations, docstrings and format specs are left alone.
"""

from __future__ import annotations

import ast
import copy
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any, Generic, TypeVar

__all__ = ["Mutation", "generate_mutations"]

_COMPARE_FLIPS: dict[type[ast.cmpop], type[ast.cmpop]] = {
    ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Eq: ast.NotEq, ast.NotEq: ast.Eq,
    ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In,
}
_ARITH_SWAPS: dict[type[ast.operator], type[ast.operator]] = {
    ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult,
}
_CALL_SWAPS = {
    "max": "min", "min": "max", "argmax": "argmin", "argmin": "argmax", "amax": "amin", "amin": "amax",
    "nanmax": "nanmin", "nanmin": "nanmax", "nanargmax": "nanargmin", "nanargmin": "nanargmax",
    "maximum": "minimum", "minimum": "maximum", "sum": "mean", "mean": "sum", "nansum": "nanmean",
    "nanmean": "nansum",
}
_BUILTIN_SWAPS = {"max": "min", "min": "max"}
"""Swaps for plain names: ``sum`` has no builtin ``mean`` to become."""


# --------------------------------------------------------------------- mutations


@dataclass(frozen=True)
class Mutation:
    """One change to the reference code or to an answer of the solution notebook."""

    index: int
    """Position in the deterministic order mutants are tried in."""
    function: str
    """Qualified name of the function changed, e.g. ``value_iteration`` or ``Agent.act``."""
    unit: str
    """The top-level definition it is in (what coverage is measured by)."""
    line: int
    col: int
    operator: str
    """``compare``, ``constant``, ``call``, ``drop-term``, ``arith``, ``boolean``, ``unary``."""
    before: str
    after: str
    where: str = ""
    """Where the code is, if not in ``reference.py``: ``notebook cell [3]`` (lines are the cell's)."""

    def describe(self) -> str:
        """``value_iteration, line 112: `a < b` -> `a <= b```; ``f (notebook cell [3]), line 4: ...``."""
        where = f" ({self.where})" if self.where else ""
        return f"{self.function}{where}, line {self.line}: `{self.before}` -> `{self.after}`"


_P = TypeVar("_P", bound=Hashable)
"""What names a piece of code: ``None`` for a lone module, ``(session, piece key)`` in a mutation run."""


@dataclass(frozen=True)
class _Site(Generic[_P]):
    mutation: Mutation
    target: ast.AST
    parent: ast.AST
    make: Callable[[Any], ast.AST]
    """Builds the replacement from a copy of ``target``."""
    piece: _P
    """Which piece of code (a module, a notebook cell) ``target`` is in."""


def _replace_child(parent: ast.AST, old: ast.AST, new: ast.AST) -> None:
    for name, value in ast.iter_fields(parent):
        if value is old:
            setattr(parent, name, new)
            return
        if isinstance(value, list):
            for i, item in enumerate(value):
                if item is old:
                    value[i] = new
                    return
    raise ValueError("node is not a child of its parent")  # a bug in the site collector


# Replacement builders: each takes a copy of the node to mutate and returns what replaces it.


def _flip_compare(node: Any, *, i: int, op: type[ast.cmpop]) -> ast.AST:
    new = copy.deepcopy(node)
    new.ops[i] = op()
    return new


def _new_constant(node: Any, *, value: Any) -> ast.AST:
    return ast.Constant(value)


def _rename_call(node: Any, *, field: str, name: str) -> ast.AST:
    new = copy.deepcopy(node)
    setattr(new.func, field, name)
    return new


def _set_op(node: Any, *, op: type[ast.AST]) -> ast.AST:
    new = copy.deepcopy(node)
    new.op = op()
    return new


def _left(node: Any) -> ast.AST:
    return copy.deepcopy(node.left)


def _right(node: Any) -> ast.AST:
    return copy.deepcopy(node.right)


def _minus_right(node: Any) -> ast.AST:
    return ast.UnaryOp(ast.USub(), copy.deepcopy(node.right))


def _operand(node: Any) -> ast.AST:
    return copy.deepcopy(node.operand)


def _constant_changes(value: Any) -> list[Any]:
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, int):
        return [1 if value == 0 else 0 if value == 1 else value + 1]
    if isinstance(value, float):
        return [round(value + 0.1, 12)]
    return []


class _Collector(ast.NodeVisitor):
    """Finds mutation sites inside function bodies, in source order."""

    def __init__(self) -> None:
        # The mutated node (an expression or an augmented assignment), its parent, the operator, the replacement
        # maker and the node a report shows.
        self.sites: list[tuple[str, str, ast.expr | ast.stmt, ast.AST, str, Callable[[Any], ast.AST], ast.AST]] = []
        self.scope: list[str] = []
        """Enclosing classes and functions; ``<locals>`` follows a function's name."""
        self.unit: str | None = None
        self.parents: list[ast.AST] = []

    # Structure: track the enclosing function; skip annotations, docstrings and format specs.

    def visit(self, node: ast.AST) -> None:
        self.parents.append(node)
        try:
            super().visit(node)
        finally:
            self.parents.pop()

    def _parent(self) -> ast.AST:
        return self.parents[-2]

    def visit_ClassDef(self, node: ast.ClassDef) -> None:
        for head in (*node.decorator_list, *node.bases, *node.keywords):
            self.visit(head)
        self._body(node.name, node.body, local=False)

    def visit_FunctionDef(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> None:
        # Decorators and defaults run where the function is defined: in the enclosing scope.
        for decorator in node.decorator_list:
            self.visit(decorator)
        self.parents.append(node.args)  # defaults are children of the `arguments` node
        try:
            for default in (*node.args.defaults, *(d for d in node.args.kw_defaults if d)):
                self.visit(default)
        finally:
            self.parents.pop()
        self._body(node.name, node.body, local=True)

    visit_AsyncFunctionDef = visit_FunctionDef  # the visitor protocol's name for it

    def _body(self, name: str, body: list[ast.stmt], *, local: bool) -> None:
        top = self.unit is None
        if top:
            self.unit = name
        self.scope.append(name)
        if local:
            self.scope.append("<locals>")
        try:
            docstring = bool(body) and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                and isinstance(body[0].value.value, str)
            for stmt in body[1:] if docstring else body:
                self.visit(stmt)
        finally:
            if local:
                self.scope.pop()
            self.scope.pop()
            if top:
                self.unit = None

    def visit_AnnAssign(self, node: ast.AnnAssign) -> None:
        if node.value is not None:  # the annotation is not code that runs
            self.visit(node.value)

    def visit_JoinedStr(self, node: ast.JoinedStr) -> None:
        for value in node.values:
            if isinstance(value, ast.FormattedValue):
                self.visit(value)

    def visit_FormattedValue(self, node: ast.FormattedValue) -> None:
        self.visit(node.value)  # not the format spec: `{x:.3f}` stays a format

    # Sites.

    def _function(self) -> str | None:
        if "<locals>" not in self.scope:
            return None  # module level or a class body: runs at import, not in a check
        parts = [s for s in self.scope if s != "<locals>"]
        return ".".join(parts)

    def _add(self, node: ast.expr | ast.stmt, operator: str, make: Callable[[Any], ast.AST],
             shown: ast.AST | None = None) -> None:
        function = self._function()
        if function is None or self.unit is None:
            return
        self.sites.append((function, self.unit, node, self._parent(), operator, make, shown or node))

    def visit_Compare(self, node: ast.Compare) -> None:
        for i, op in enumerate(node.ops):
            flip = _COMPARE_FLIPS.get(type(op))
            if flip is not None:
                self._add(node, "compare", partial(_flip_compare, i=i, op=flip))
        self.generic_visit(node)

    def visit_Constant(self, node: ast.Constant) -> None:
        parent = self._parent()
        shown = parent if isinstance(parent, (ast.keyword, ast.UnaryOp, ast.BinOp, ast.Compare)) else None
        for value in _constant_changes(node.value):
            self._add(node, "constant", partial(_new_constant, value=value), shown)

    def visit_Call(self, node: ast.Call) -> None:
        func = node.func
        if isinstance(func, ast.Attribute) and func.attr in _CALL_SWAPS:
            self._add(node, "call", partial(_rename_call, field="attr", name=_CALL_SWAPS[func.attr]))
        elif isinstance(func, ast.Name) and func.id in _BUILTIN_SWAPS:
            self._add(node, "call", partial(_rename_call, field="id", name=_BUILTIN_SWAPS[func.id]))
        self.generic_visit(node)

    def visit_BinOp(self, node: ast.BinOp) -> None:
        if isinstance(node.op, (ast.Add, ast.Sub)):
            self._add(node, "drop-term", _left)
            self._add(node, "drop-term", _right if isinstance(node.op, ast.Add) else _minus_right)
        swap = _ARITH_SWAPS.get(type(node.op))
        if swap is not None:
            self._add(node, "arith", partial(_set_op, op=swap))
        self.generic_visit(node)

    def visit_AugAssign(self, node: ast.AugAssign) -> None:
        swap = _ARITH_SWAPS.get(type(node.op))
        if swap is not None:
            self._add(node, "arith", partial(_set_op, op=swap))
        self.generic_visit(node)

    def visit_BoolOp(self, node: ast.BoolOp) -> None:
        other = ast.Or if isinstance(node.op, ast.And) else ast.And
        self._add(node, "boolean", partial(_set_op, op=other))
        self.generic_visit(node)

    def visit_UnaryOp(self, node: ast.UnaryOp) -> None:
        if isinstance(node.op, (ast.Not, ast.USub)):
            self._add(node, "unary", _operand)
        self.generic_visit(node)


def _snippet(node: ast.AST, limit: int = 100) -> str:
    text = " ".join(ast.unparse(node).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass(frozen=True)
class _Raw:
    """A mutation site before it has its place in the order."""

    function: str
    unit: str
    target: ast.AST
    parent: ast.AST
    operator: str
    make: Callable[[Any], ast.AST]
    before: str
    after: str


def _collect(tree: ast.Module, lines: Sequence[tuple[int, int]] | None = None) -> list[_Raw]:
    """The mutation sites of ``tree`` in source order; with ``lines``, only those inside these line spans."""
    collector = _Collector()
    collector.visit(tree)
    raw = []
    for function, unit, target, parent, operator, make, shown in collector.sites:
        if lines is not None and not any(first <= target.lineno and (target.end_lineno or target.lineno) <= last
                                         for first, last in lines):
            continue
        replacement = make(target)
        if shown is target:
            after_node = replacement
        else:
            memo: dict[int, Any] = {}
            shown_copy = copy.deepcopy(shown, memo)
            _replace_child(memo[id(parent)] if parent is not shown else shown_copy, memo[id(target)], replacement)
            after_node = shown_copy
        before, after = _snippet(shown), _snippet(after_node)
        if before != after:
            raw.append(_Raw(function, unit, target, parent, operator, make, before, after))
    return raw


def _order(groups: Sequence[tuple[_P, str, list[_Raw]]]) -> list[_Site[_P]]:
    """Number the sites of several pieces of code ``(piece, where, sites)``, round-robin over their functions.

    A capped run then still samples every function (of every piece) instead of the first few.
    """
    by_function: dict[tuple[str, str], list[tuple[_P, str, _Raw]]] = {}
    for piece, where, raws in groups:
        for raw in raws:
            by_function.setdefault((where, raw.function), []).append((piece, where, raw))
    ordered = []
    rank = 0
    while any(rank < len(v) for v in by_function.values()):
        ordered += [v[rank] for v in by_function.values() if rank < len(v)]
        rank += 1
    sites = []
    for index, (piece, where, r) in enumerate(ordered):
        mutation = Mutation(index, r.function, r.unit, getattr(r.target, "lineno", 0),
                            getattr(r.target, "col_offset", 0), r.operator, r.before, r.after, where)
        sites.append(_Site(mutation, r.target, r.parent, r.make, piece))
    return sites


def _sites(tree: ast.Module) -> list[_Site[None]]:
    return _order([(None, "", _collect(tree))])


def generate_mutations(source: str) -> list[Mutation]:
    """Every mutation of ``source``, in the order :func:`mutation_report` tries them.

    >>> [m.describe() for m in generate_mutations("def f(x):\\n    return x >= 1\\n")]
    ['f, line 2: `x >= 1` -> `x > 1`', 'f, line 2: `x >= 1` -> `x >= 0`']
    """
    return [s.mutation for s in _sites(ast.parse(source))]


def _mutated(tree: ast.Module, site: _Site[Any]) -> ast.Module:
    memo: dict[int, Any] = {}
    copied = copy.deepcopy(tree, memo)
    target, parent = memo[id(site.target)], memo[id(site.parent)]
    _replace_child(parent, target, site.make(target))
    return ast.fix_missing_locations(copied)
