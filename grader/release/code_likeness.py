"""Find public functions that compute what private ones compute, by the shape of their code.

``rlgrade release`` must not ship the answers. Copied lines are easy to find;
this module finds *equivalent code*: a renamed copy, a copy with its local
variables folded into one expression or split out, one with an extra ``.T``
or other constants. Each function is reduced to a normal form, a sequence of
tokens, and the sequences are compared:

1. **Local variables are folded in.** In straight-line code a name stands for
   the expression last assigned to it (``r_pi = np.sum(policy * R, axis=1)``
   then ``solve(..., r_pi)`` reads as ``solve(..., np.sum(policy * R, axis=1))``),
   so splitting or merging statements changes nothing.
2. **Helpers are inlined.** A call to a function of the same module whose body
   folds into one expression is replaced by that expression with the
   arguments substituted (``_softmax(logits)`` reads as its formula).
3. **Conversions are dropped.** ``np.asarray(x, dtype=float)``, ``float(x)``,
   ``x.astype(int)`` read as ``x``.
4. **Names and constants are normalised.** Parameters, local variables and the
   data attributes of local objects (``model.reward``, ``p_pi.T``) become
   numbered variables in order of first use; every literal is one token. Module
   and builtin names and called methods (``np.linalg.solve``, ``.argmax``,
   ``len``) are kept: they are what the code does. ``while True`` and
   ``for _ in range(n)`` are both a loop.

Then every expression of a public function that is large enough to hold an
answer (:data:`MIN_TOKENS`) is compared with each private function's results
(what it returns), and whole bodies with each other as skeletons (the folded
statements in order, subexpressions below :data:`BODY_DEPTH` collapsed), by
:class:`difflib.SequenceMatcher`. A ratio of at least :data:`THRESHOLD`
(:data:`BODY_THRESHOLD` for skeletons) is a finding.

>>> private = '''
... def evaluate(P, R, pi, g):
...     r = np.sum(pi * R, axis=1)
...     p = np.einsum("sa,sat->st", pi, P)
...     return np.linalg.solve(np.eye(len(r)) - g * p, r)
... '''
>>> public = '''
... def hint(a, b, c, d):
...     return np.linalg.solve(np.eye(len(b)) - d * np.einsum("sa,sat->st", c, a).T, np.sum(c * b, axis=1))
... '''
>>> found = find_alike(units_of(public, "checks.py"), units_of(private, "reference.py"))
>>> [(m.public.name, m.private.name) for m in found]
[('hint', 'evaluate')]
"""

from __future__ import annotations

import ast
import copy
import difflib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from grader.core.code_form import has_docstring, is_literal

__all__ = ["BODY_DEPTH", "BODY_MIN_TOKENS", "BODY_THRESHOLD", "MIN_TOKENS", "THRESHOLD", "CodeUnit", "Likeness",
           "find_alike", "units_of"]

MIN_TOKENS = 16
"""Expressions with fewer normalised tokens are too small to be an answer (``np.sum(x * y)``)."""
THRESHOLD = 0.8
"""Similarity ratio from which a public expression is a private function's result."""
BODY_MIN_TOKENS = 40
"""Whole bodies are compared only when both are at least this long (loops and procedures, not one-liners)."""
BODY_DEPTH = 4
"""Bodies are compared as skeletons: subexpressions deeper than this are one token, so that two value
iterations over different table layouts (``P @ V`` or ``V[next_state]``) still read as one procedure."""
BODY_THRESHOLD = 0.65
"""Similarity ratio from which two skeletons are the same procedure."""

_CONVERSIONS = {"asarray", "array", "asanyarray", "ascontiguousarray", "float", "int", "float64", "float32", "int64",
                "int32", "bool", "list", "tuple", "tolist", "astype", "item", "copy"}
"""Calls that change a value's type or container, not what it is."""
_METHOD_CONVERSIONS = {"astype", "tolist", "item", "copy"}
_MODULES = {"np", "numpy", "math", "torch", "nn", "F", "gym", "gymnasium", "random", "scipy", "itertools",
            "functools", "collections"}
_BUILTINS = {"len", "range", "sum", "max", "min", "abs", "zip", "enumerate", "sorted", "dict", "set", "round", "pow",
             "map", "any", "all", "reversed", "isinstance", "print", "divmod", "next", "iter", "filter"}


@dataclass(frozen=True)
class CodeUnit:
    """One function (or method), reduced to its normal form."""

    name: str
    origin: str
    """Where it comes from: ``reference.py: function policy_evaluation``."""
    line: int
    source: str
    """Its source text, for a report to show side by side."""
    body: tuple[str, ...]
    """Skeleton tokens of the folded statements of the whole body, in order (:data:`BODY_DEPTH`)."""
    size: int
    """Number of tokens of the whole body, in full."""
    results: tuple[tuple[str, ...], ...]
    """Tokens of each expression it returns."""
    expressions: tuple[tuple[str, ...], ...]
    """Tokens of every expression of at least :data:`MIN_TOKENS` (results included)."""


@dataclass(frozen=True)
class Likeness:
    """A public unit that computes what a private unit computes."""

    public: CodeUnit
    private: CodeUnit
    ratio: float
    how: str
    """``result`` (a public expression is what the private function returns) or ``body`` (the same procedure)."""

    def describe(self) -> str:
        """The pair side by side, for the instructor."""
        what = "computes what it returns" if self.how == "result" else "is the same procedure as"
        return (f"{self.public.origin} {what} {self.private.origin} ({self.ratio:.0%} alike once names, constants "
                f"and local variables are normalised):\n" + _side_by_side(self.public.source, self.private.source))


# --------------------------------------------------------------------- normal form


Helpers = dict[str, tuple[list[str], ast.expr]]


class _Fold(ast.NodeTransformer):
    """Substitute folded names, inline helpers and drop conversions in one expression."""

    def __init__(self, env: dict[str, ast.expr], helpers: Helpers, depth: int = 0) -> None:
        self.env = env
        self.helpers = helpers
        self.depth = depth

    def visit_Name(self, node: ast.Name) -> ast.AST:
        if isinstance(node.ctx, ast.Load) and node.id in self.env:
            return copy.deepcopy(self.env[node.id])
        return node

    def visit_Call(self, node: ast.Call) -> ast.AST:
        self.generic_visit(node)
        func = node.func
        if isinstance(func, ast.Attribute) and func.attr in _METHOD_CONVERSIONS:
            return func.value
        name = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else None
        if name in _CONVERSIONS and node.args and not (isinstance(func, ast.Attribute) and not _is_module(func.value)):
            return node.args[0]
        if isinstance(func, ast.Name) and func.id in self.helpers and self.depth < 3 and not node.keywords:
            params, expr = self.helpers[func.id]
            if len(node.args) <= len(params) and not any(isinstance(a, ast.Starred) for a in node.args):
                bound = dict(zip(params, node.args, strict=False))
                return _Fold(bound, self.helpers, self.depth + 1).visit(copy.deepcopy(expr))
        return node


def _is_module(node: ast.expr) -> bool:
    while isinstance(node, ast.Attribute):
        node = node.value
    return isinstance(node, ast.Name) and node.id in _MODULES


def _rebinding(target: ast.Tuple, value: ast.expr) -> bool:
    """A tuple assignment that rebinds names to functions of themselves (a conversion idiom)."""
    names = [e.id for e in target.elts if isinstance(e, ast.Name)]
    return len(names) == len(target.elts) and set(names) <= _loaded_names(value)


def _opaque(value: ast.expr) -> bool:
    """A call to something that is neither a module function, a builtin nor a method of a computed value."""
    if not isinstance(value, ast.Call):
        return False
    func = value.func
    if isinstance(func, ast.Name):
        return func.id not in _BUILTINS and func.id not in _MODULES
    if isinstance(func, ast.Attribute):
        root = func.value
        return isinstance(root, ast.Name) and root.id not in _MODULES and root.id[:1].isupper()
    return False


def _stored_names(stmt: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(stmt) if isinstance(n, ast.Name) and isinstance(n.ctx, (ast.Store, ast.Del))}


def _loaded_names(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}


class _Tokens:
    """Pre-order tokens of folded code; local names are numbered in order of first use."""

    def __init__(self, max_depth: int | None = None) -> None:
        self.names: dict[str, str] = {}
        self.out: list[str] = []
        self.max_depth = max_depth
        """Deeper subexpressions become one token: the *skeleton* of a procedure, for comparing bodies."""
        self._depth = 0

    def var(self, key: str) -> None:
        self.names.setdefault(key, f"v{len(self.names)}")
        self.out.append("v")

    def expr(self, node: ast.AST, *, called: bool = False) -> None:
        if self.max_depth is not None and self._depth >= self.max_depth:
            self.out.append("...")
            return
        self._depth += 1
        try:
            self._expr(node, called)
        finally:
            self._depth -= 1

    def _expr(self, node: ast.AST, called: bool) -> None:
        if is_literal(node):
            self.out.append("lit")
            return
        if isinstance(node, ast.Name):
            if node.id in _MODULES or node.id in _BUILTINS:
                self.out.append(node.id)
            else:
                self.var(node.id)
            return
        if isinstance(node, ast.Constant):
            self.out.append("lit")
            return
        if isinstance(node, ast.Attribute):
            if not called and isinstance(node.value, ast.Name) and not _is_module(node):
                self.var(ast.unparse(node))  # data of a local object: `model.reward`, `env.P`
                return
            self.out.append("." + node.attr)
            self.expr(node.value)
            return
        if isinstance(node, ast.Call):
            self.out.append("Call")
            self.expr(node.func, called=True)
            for arg in node.args:
                self.expr(arg)
            for kw in node.keywords:
                if not is_literal(kw.value):  # `axis=-1, keepdims=True`: options, not the computation
                    self.out.append(f"{kw.arg or '**'}=")
                    self.expr(kw.value)
            return
        if isinstance(node, ast.expr_context):
            return
        if isinstance(node, (ast.operator, ast.unaryop, ast.cmpop, ast.boolop)):
            self.out.append(type(node).__name__)
            return
        self.out.append(type(node).__name__)
        for child in ast.iter_child_nodes(node):
            self.expr(child)


class _Normaliser:
    """Folds one function's statements in order, recording its body tokens, results and expressions."""

    def __init__(self, helpers: Helpers, tokens: _Tokens) -> None:
        self.helpers = helpers
        self.tokens = tokens
        self.results: list[ast.expr] = []
        self.exprs: list[ast.expr] = []

    def fold(self, node: ast.expr, env: dict[str, ast.expr]) -> ast.expr:
        folded = _Fold(env, self.helpers).visit(copy.deepcopy(node))
        self.exprs.append(folded)
        return folded

    def body(self, stmts: list[ast.stmt], env: dict[str, ast.expr], *, in_loop: bool = False) -> None:
        for stmt in stmts:
            self.statement(stmt, env, in_loop)

    def statement(self, stmt: ast.stmt, env: dict[str, ast.expr], in_loop: bool) -> None:
        out = self.tokens.out
        if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and isinstance(stmt.targets[0], ast.Tuple) \
                and _rebinding(stmt.targets[0], stmt.value):
            return  # `P, R = (np.asarray(x) for x in (P, R))`: the same values, converted
        if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and isinstance(stmt.targets[0], ast.Name):
            value = self.fold(stmt.value, env)
            if _opaque(value):
                # An object built by code we cannot see (`model = TabularModel.of(...)`): a name, not a formula.
                env.pop(stmt.targets[0].id, None)
                if in_loop:
                    out.append("Assign")
                    self.tokens.var(stmt.targets[0].id)
                return
            env[stmt.targets[0].id] = value
            if in_loop:
                # In a loop an assignment carries state to the next iteration: it is part of the procedure.
                out.append("Assign")
                self.tokens.var(stmt.targets[0].id)
                self.tokens.expr(value)
            return  # in straight-line code a folded assignment shows where its value is used
        if isinstance(stmt, ast.Return):
            if stmt.value is not None:
                value = self.fold(stmt.value, env)
                self.results.append(value)
                out.append("Return")
                self.tokens.expr(value)
            return
        if isinstance(stmt, (ast.For, ast.While)):
            assigned = _stored_names(stmt)
            inner = {k: v for k, v in env.items() if k not in assigned}
            out.append("Loop")
            if isinstance(stmt, ast.While) and not (isinstance(stmt.test, ast.Constant) and stmt.test.value):
                self.tokens.expr(self.fold(stmt.test, inner))
            if isinstance(stmt, ast.For) and (_stored_names(stmt.target) & _loaded_names(stmt)):
                self.tokens.expr(self.fold(stmt.iter, inner))
            self.body(stmt.body, inner, in_loop=True)
            out.append("EndLoop")
            for name in assigned:
                # After the loop a name holds what the loop last assigned to it (in terms of loop-carried names).
                if name in inner:
                    env[name] = inner[name]
                else:
                    env.pop(name, None)
            return
        if isinstance(stmt, ast.If):
            out.append("If")
            self.tokens.expr(self.fold(stmt.test, env))
            assigned = _stored_names(stmt)
            self.body(stmt.body, dict(env), in_loop=in_loop)
            if stmt.orelse:
                out.append("Else")
                self.body(stmt.orelse, dict(env), in_loop=in_loop)
            out.append("EndIf")
            for name in assigned:
                env.pop(name, None)
            return
        if isinstance(stmt, (ast.With, ast.Try)):
            for part in ("body", "orelse", "finalbody"):
                self.body(getattr(stmt, part, []) or [], env, in_loop=in_loop)
            for handler in getattr(stmt, "handlers", []) or []:
                self.body(handler.body, dict(env), in_loop=in_loop)
            return
        if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Import, ast.ImportFrom,
                             ast.Pass, ast.Global, ast.Nonlocal)):
            return
        # Any other statement (augmented assignment, item assignment, a call, raise): its folded parts, in order.
        out.append(type(stmt).__name__)
        for child in ast.iter_child_nodes(stmt):
            if isinstance(child, ast.expr):
                self.tokens.expr(self.fold(child, env) if not isinstance(child, ast.Name) else child)
        for name in _stored_names(stmt):
            env.pop(name, None)


def _functions(tree: ast.Module) -> Iterator[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node.name, node
        elif isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    yield f"{node.name}.{item.name}", item


def _statements(func: ast.FunctionDef | ast.AsyncFunctionDef) -> list[ast.stmt]:
    return func.body[1:] if has_docstring(func) else func.body


def _normalise(func: ast.FunctionDef | ast.AsyncFunctionDef, helpers: Helpers,
               max_depth: int | None = None) -> _Normaliser:
    tokens = _Tokens(max_depth)
    params = [a.arg for a in [*func.args.posonlyargs, *func.args.args]]
    if params and params[0] in ("self", "cls"):
        params = params[1:]
    for name in params:
        tokens.names.setdefault(name, f"v{len(tokens.names)}")
    norm = _Normaliser(helpers, tokens)
    norm.body(_statements(func), {})
    return norm


def _helpers(funcs: list[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]) -> Helpers:
    """Module functions without loops that fold into one returned expression of their parameters."""
    helpers: Helpers = {}
    for _ in range(3):  # helpers that call helpers
        for name, func in funcs:
            if "." in name or any(isinstance(n, (ast.For, ast.While)) for n in ast.walk(func)):
                continue
            norm = _normalise(func, helpers)
            if len(norm.results) == 1:
                helpers[name] = ([a.arg for a in func.args.args], norm.results[0])
    return helpers


def units_of(source: str, label: str, *, skip: Iterable[str] = ()) -> list[CodeUnit]:
    """The functions and methods of a module's source (or a notebook's code), each in normal form.

    Args:
        source: Python source; a source that does not parse gives no units.
        label: how to name where the units come from (``checks.py``).
        skip: names of functions to leave out.
    """
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return []
    lines = source.splitlines()
    funcs = list(_functions(tree))
    helpers = _helpers(funcs)
    skip = set(skip)
    units = []
    for name, func in funcs:
        if name in skip or name.split(".")[-1] in skip:
            continue
        norm = _normalise(func, helpers)
        skeleton = _normalise(func, helpers, BODY_DEPTH)

        def toks(expr: ast.AST) -> tuple[str, ...]:
            t = _Tokens()
            t.expr(expr)
            return tuple(t.out)

        candidates = [toks(n) for e in norm.exprs for n in ast.walk(e) if isinstance(n, ast.expr)]
        end = func.end_lineno or func.lineno
        units.append(CodeUnit(
            name=name, origin=f"{label}: {'method' if '.' in name else 'function'} {name}", line=func.lineno,
            source="\n".join(lines[func.lineno - 1:end]), body=tuple(skeleton.tokens.out), size=len(norm.tokens.out),
            results=tuple(dict.fromkeys(toks(r) for r in norm.results)),
            expressions=tuple(dict.fromkeys(t for t in candidates if len(t) >= MIN_TOKENS))))
    return units


# --------------------------------------------------------------------- comparing


def _ratio(a: tuple[str, ...], b: tuple[str, ...], floor: float) -> float:
    if not a or not b or 2 * min(len(a), len(b)) / (len(a) + len(b)) < floor:
        return 0.0  # the ratio can never reach the floor: skip the quadratic comparison
    matcher = difflib.SequenceMatcher(None, a, b, autojunk=False)
    if matcher.real_quick_ratio() < floor or matcher.quick_ratio() < floor:
        return 0.0
    return matcher.ratio()


def find_alike(public: Iterable[CodeUnit], private: Iterable[CodeUnit], *, threshold: float = THRESHOLD,
               body_threshold: float = BODY_THRESHOLD, per_unit: int = 3) -> list[Likeness]:
    """Public units that compute what private units compute.

    Args:
        public: the units that would be published.
        private: the answers (reference and solution functions).
        threshold: the ratio from which a public expression is a private result.
        body_threshold: the ratio from which two whole bodies are the same procedure.
        per_unit: at most this many answers per public unit, the closest first (a hint that
            computes a softmax inside an estimator matches both).
    """
    private = list(private)
    found = []
    for pub in public:
        matches: dict[str, Likeness] = {}
        for priv in private:
            best: Likeness | None = None
            for result in priv.results:
                if len(result) < MIN_TOKENS:
                    continue
                for expr in pub.expressions:
                    ratio = _ratio(expr, result, threshold)
                    if ratio >= threshold and (best is None or ratio > best.ratio):
                        best = Likeness(pub, priv, ratio, "result")
            if pub.size >= BODY_MIN_TOKENS and priv.size >= BODY_MIN_TOKENS:
                ratio = _ratio(pub.body, priv.body, body_threshold)
                if ratio >= body_threshold and (best is None or ratio > best.ratio):
                    best = Likeness(pub, priv, ratio, "body")
            if best is not None:
                matches[priv.origin] = best
        found += sorted(matches.values(), key=lambda m: (-m.ratio, m.private.origin))[:per_unit]
    return found


def _side_by_side(left: str, right: str, width: int = 64, limit: int = 16) -> str:
    a, b = left.splitlines()[:limit], right.splitlines()[:limit]
    return "\n".join(f"    {(a[i] if i < len(a) else '')[:width]:<{width}} | {(b[i] if i < len(b) else '')[:width]}"
                     for i in range(max(len(a), len(b))))
