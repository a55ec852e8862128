"""Python source in a normal form that edits which change nothing cannot change.

Copy detection compares code, and code can be padded without changing what
it does: a ``0`` or a docstring after every statement, ``pass``, ``if False:``
blocks, an unused local, ``x += 1`` spelt ``x = x + 1``, extra parentheses,
comments, layout. Data cells (a student's per-student numbers) can be padded
alike, and their literals respelt (``4.25`` as ``4.250``, keyword arguments
reordered). This module holds what both comparisons share, on :mod:`ast`
trees, so that it lives below every stage that compares code
(:mod:`grader.course.per_student`, :mod:`grader.outputs.similarity`,
:mod:`grader.release.code_likeness`):

* :func:`is_literal`, :func:`has_docstring`: data, not computation;
* :func:`simplify`: a module with no-op statements removed and equivalent
  spellings made one (the statements kept keep their line numbers);
* :func:`data_form`: a canonical text of a cell's values, equal for two cells
  that define the same names with the same values however they are written.

>>> import ast
>>> ast.unparse(simplify(ast.parse("x = 1\\n0\\n'note'\\nx += 2\\npass\\nif 0:\\n    y = 3\\n")))
'x = 1\\nx = x + 2'
>>> data_form("X = 4.25  # yours") == data_form("X = (4.250)\\n0")
True
"""

from __future__ import annotations

import ast
import copy
import math
from collections.abc import Iterable

__all__ = ["PURE_BUILTINS", "data_form", "has_docstring", "is_literal", "is_noop", "is_pure", "simplify"]

PURE_BUILTINS = frozenset({
    "abs", "all", "any", "ascii", "bin", "bool", "callable", "chr", "complex", "dict", "divmod", "float", "format",
    "frozenset", "hash", "hex", "id", "int", "isinstance", "issubclass", "len", "list", "max", "min", "oct", "ord",
    "pow", "range", "repr", "round", "set", "slice", "sorted", "str", "sum", "tuple", "type",
})
"""Builtins whose call, as a statement of its own with pure arguments, does nothing but compute a value
that is thrown away (``id(0)``, ``len([])``). A student may shadow one; for comparing code that is noise."""

_DEFINITIONS = (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)
_IMPURE = (ast.Await, ast.Yield, ast.YieldFrom, ast.NamedExpr)
_DYNAMIC = frozenset({"locals", "vars", "eval", "exec", "globals"})
"""Calls that read local names by their spelling: a function using one keeps every assignment."""


def is_literal(node: ast.AST) -> bool:
    """A constant, a negated constant, or a container of them: data, not computation.

    >>> is_literal(ast.parse("[-1.0, (2, 'a'), {3: None}]", mode="eval").body)
    True
    >>> is_literal(ast.parse("[x, 1]", mode="eval").body)
    False
    """
    if isinstance(node, ast.Constant):
        return True
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        return is_literal(node.operand)
    if isinstance(node, (ast.List, ast.Tuple, ast.Set)):
        return all(is_literal(e) for e in node.elts)
    if isinstance(node, ast.Dict):
        return all(k is not None and is_literal(k) for k in node.keys) and all(is_literal(v) for v in node.values)
    return False


def has_docstring(node: ast.AST) -> bool:
    """True when the body of ``node`` (a module, class or function) starts with a string constant."""
    body = getattr(node, "body", None)
    return bool(isinstance(body, list) and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str))


def is_pure(node: ast.AST) -> bool:
    """True when evaluating the expression ``node`` has no effect but its value (as far as code can tell).

    Names, constants, operators, subscripts, containers and calls of :data:`PURE_BUILTINS` on pure
    arguments are pure; any other call, ``await``, ``yield`` and ``:=`` are not. (Operator overloading
    could hide an effect; in code compared for copying it does not.)
    """
    for sub in ast.walk(node):
        if isinstance(sub, _IMPURE):
            return False
        if isinstance(sub, ast.Call) and not (isinstance(sub.func, ast.Name) and sub.func.id in PURE_BUILTINS):
            return False
    return True


def is_noop(stmt: ast.stmt) -> bool:
    """``pass``, or an expression statement whose value is pure and thrown away (``0``, a docstring, ``x``)."""
    return isinstance(stmt, ast.Pass) or (isinstance(stmt, ast.Expr) and is_pure(stmt.value))


def _falsy_constant(test: ast.expr) -> bool | None:
    """``True``/``False`` when ``test`` is a constant (``if 0:``, ``while False:``), else ``None``."""
    if isinstance(test, ast.Constant):
        return not bool(test.value)
    return None


class _Simplify(ast.NodeTransformer):
    """Drop no-op statements and dead branches, spell augmented assignments out, drop dead local stores."""

    def __init__(self) -> None:
        self._live: list[set[str] | None] = []
        """Per enclosing function: the names it reads (``None``: reads them dynamically, keep every store)."""

    def _statements(self, stmts: Iterable[ast.stmt]) -> list[ast.stmt]:
        out: list[ast.stmt] = []
        for stmt in stmts:
            if is_noop(stmt):
                continue
            if isinstance(stmt, ast.If) and (falsy := _falsy_constant(stmt.test)) is not None:
                out += self._statements(stmt.orelse if falsy else stmt.body)
                continue
            if isinstance(stmt, ast.While) and _falsy_constant(stmt.test):
                out += self._statements(stmt.orelse)
                continue
            if self._dead_store(stmt):
                continue
            new = self.visit(stmt)
            if isinstance(new, ast.stmt):
                out.append(new)
        return out

    def _dead_store(self, stmt: ast.stmt) -> bool:
        """A pure value stored in a local name that its function never reads (outside a function: never dead,
        a notebook's globals are what the grader reads)."""
        live = self._live[-1] if self._live else None
        if live is None or not isinstance(stmt, (ast.Assign, ast.AnnAssign)) or stmt.value is None:
            return False
        targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target]
        return (all(isinstance(t, ast.Name) and t.id not in live for t in targets) and is_pure(stmt.value))

    def generic_visit(self, node: ast.AST) -> ast.AST:
        # Only statements hold statements (a lambda's body is an expression): expressions are left alone.
        for name in ("body", "orelse", "finalbody"):
            stmts = getattr(node, name, None)
            if isinstance(stmts, list) and stmts and isinstance(stmts[0], ast.stmt):
                # A function's or class's docstring documents it (one per definition, not padding): kept.
                kept = stmts[:1] if name == "body" and isinstance(node, _DEFINITIONS) and has_docstring(node) else []
                setattr(node, name, kept + self._statements(stmts[len(kept):]))
        for name in ("handlers", "cases"):
            for part in getattr(node, name, None) or []:
                self.generic_visit(part)
        return node

    def _function(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> ast.AST:
        loaded = set()
        dynamic = False
        for sub in ast.walk(node):
            if isinstance(sub, ast.Name) and not isinstance(sub.ctx, ast.Store):
                loaded.add(sub.id)
            elif isinstance(sub, (ast.Global, ast.Nonlocal)):
                loaded.update(sub.names)
            elif isinstance(sub, ast.Call) and isinstance(sub.func, ast.Name) and sub.func.id in _DYNAMIC:
                dynamic = True
        self._live.append(None if dynamic else loaded)
        try:
            return self.generic_visit(node)
        finally:
            self._live.pop()

    def visit_FunctionDef(self, node: ast.FunctionDef) -> ast.AST:
        return self._function(node)

    def visit_AsyncFunctionDef(self, node: ast.AsyncFunctionDef) -> ast.AST:
        return self._function(node)

    def visit_ClassDef(self, node: ast.ClassDef) -> ast.AST:
        self._live.append(None)  # class attributes are read from outside
        try:
            return self.generic_visit(node)
        finally:
            self._live.pop()

    def visit_AugAssign(self, node: ast.AugAssign) -> ast.AST:
        # `x += 1` and `x = x + 1` are the same line of thought (for numbers, the same operation).
        target = node.target
        if isinstance(target, ast.Name):
            load: ast.expr = ast.Name(id=target.id, ctx=ast.Load())
        else:
            load = copy.deepcopy(target)
            for sub in ast.walk(load):
                if hasattr(sub, "ctx"):
                    sub.ctx = ast.Load()
        return ast.copy_location(ast.Assign(targets=[target], value=ast.BinOp(load, node.op, node.value)), node)


def simplify(tree: ast.Module) -> ast.Module:
    """``tree`` (changed in place and returned) without no-op statements and with equivalent spellings made one.

    Removed: :func:`is_noop` statements (``pass``, bare constants, names and strings, pure builtin calls; a
    function's or class's own docstring stays),
    ``if``/``while`` on a constant (the branch that runs is kept), and, inside functions, stores of a pure
    value into a local name the function never reads. Rewritten: ``x op= v`` as ``x = x op v``. A body left
    empty stays empty (a printer shows it as ``pass``). Statements kept keep their line numbers.
    """
    _Simplify().generic_visit(tree)
    return tree


# --------------------------------------------------------------------- data cells


def _value_text(node: ast.AST) -> str | None:
    """A canonical text of a literal's value, or ``None`` when ``node`` is not a literal.

    Numbers compare by value (``1``, ``1.0`` and ``1e0`` are one number), lists and tuples alike, dict
    entries and set items in sorted order.
    """
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        inner = node.operand
        if isinstance(inner, ast.Constant) and isinstance(inner.value, (int, float, complex)) \
                and not isinstance(inner.value, bool):
            return _number(-inner.value if isinstance(node.op, ast.USub) else inner.value)
        return None
    if isinstance(node, ast.Constant):
        value = node.value
        if isinstance(value, (int, float, complex)) and not isinstance(value, bool):
            return _number(value)
        return repr(value)
    if isinstance(node, (ast.List, ast.Tuple)):
        items = [_value_text(e) for e in node.elts]
        return None if None in items else "[" + ",".join(t for t in items if t is not None) + "]"
    if isinstance(node, ast.Set):
        items = [_value_text(e) for e in node.elts]
        return None if None in items else "{" + ",".join(sorted(t for t in items if t is not None)) + "}"
    if isinstance(node, ast.Dict):
        if any(k is None for k in node.keys):
            return None
        pairs = [(_value_text(k), _value_text(v)) for k, v in zip(node.keys, node.values, strict=True)
                 if k is not None]
        if any(a is None or b is None for a, b in pairs):
            return None
        return "{" + ",".join(sorted(f"{a}:{b}" for a, b in pairs)) + "}"
    return None


def _number(value: complex) -> str:
    if isinstance(value, complex):
        return f"complex({_number(value.real)},{_number(value.imag)})"
    if isinstance(value, int) and abs(value) >= 2**53:
        return str(value)  # beyond a float's precision: compare exactly
    as_float = float(value)
    return repr(as_float) if math.isfinite(as_float) else str(value)


class _Canonical(ast.NodeTransformer):
    """Literals as one constant holding their canonical value text; keyword arguments in name order."""

    def visit(self, node: ast.AST) -> ast.AST:
        if isinstance(node, ast.expr):
            text = _value_text(node)
            if text is not None:
                return ast.Constant(value=text)
        return super().visit(node)

    def visit_Call(self, node: ast.Call) -> ast.AST:
        self.generic_visit(node)
        node.keywords.sort(key=lambda kw: (kw.arg is None, kw.arg or ""))
        return node


def data_form(source: str) -> str | None:
    """A canonical text of what a data cell defines, or ``None`` when ``source`` is not Python.

    Comments, layout, parentheses, no-op statements, how a literal is spelt (``4.25``, ``4.250``,
    ``425e-2``; a list or a tuple; dict order), the order of keyword arguments and, in a cell that only
    assigns literals to names, the order of its assignments do not count: two cells with the same form
    define the same names with the same values.

    >>> mine = "B = {'y': -2., 'x': 1}  # mine\\nA = (1., 2.50)"
    >>> data_form("A = [1, 2.5]\\nB = {'x': 1, 'y': -2}") == data_form(mine)
    True
    >>> data_form("env = make(gamma=0.9, eps=0.1)") == data_form("env = make(eps=.1, gamma=.90)")
    True
    >>> data_form("X = 4.25") == data_form("X = 4.26"), data_form("X = (")
    (False, None)
    """
    try:
        tree = ast.parse(source)
    except (SyntaxError, ValueError):  # ValueError: a NUL byte
        return None
    tree = simplify(tree)
    statements = [_Canonical().visit(stmt) for stmt in tree.body]
    texts = [ast.dump(stmt) for stmt in statements]
    plain = all(isinstance(s, ast.Assign) and all(isinstance(t, ast.Name) for t in s.targets)
                and isinstance(s.value, ast.Constant) for s in statements)
    names = [t.id for s in statements if isinstance(s, ast.Assign) for t in s.targets if isinstance(t, ast.Name)]
    if plain and len(names) == len(set(names)):
        texts.sort()  # independent definitions: their order means nothing
    return "\n".join(texts)
