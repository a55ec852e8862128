"""``rlgrade validate --mutants``: do the checks notice a wrong answer?

The reference implementation (``reference_solutions/NAME/reference.py``) is
mutated one small change at a time, the way a student's bug would change it:
a comparison flipped (``>=`` to ``>``), a constant changed (``n`` to ``n+1``,
``0.5`` to ``0.6``, ``1`` to ``0``), ``max`` and ``min`` (or ``argmax`` and
``argmin``) swapped, ``sum`` turned into ``mean``, a term of a ``+`` or ``-``
dropped, an arithmetic or boolean operator swapped. Each mutant plays the
student: the assignment's checks run against it in this process
(:class:`grader.local.LocalStudent` over the mutated module's names; hidden
checks still compare with the *original* reference).

A mutant is ``killed`` when some check gives it less than full marks,
``survived`` when every check it reaches passes (a bug the checks would let
through, or an equivalent change), ``timeout`` when it runs too long (a
grader would time out too, so it counts as caught), ``error`` when the mutated
module does not even import, and ``no-coverage`` when no check runs the
function it is in. Only the checks that run the mutated function (seen by
tracing the unmutated reference) grade a mutant; checks that fail on the
unmutated reference (they read notebook variables the reference module does
not define) and checks slower than ``max_check_seconds`` (training runs) are
left out and reported.
"""

from __future__ import annotations

import ast
import copy
import inspect
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from types import FrameType, ModuleType
from typing import Any

from grader.checks.context import CheckContext
from grader.config import Assignment, CheckSpec
from grader.errors import ConfigError, UsageError
from grader.grading import LoadedChecks, load_checks, run_check
from grader.local import LocalStudent
from grader.results import CheckResult
from grader.seeding import SeedPlan

__all__ = ["MutantResult", "Mutation", "MutationReport", "QuestionScore", "generate_mutations", "mutation_report"]

MUTANT_STATUSES = ("killed", "survived", "timeout", "error", "no-coverage")
DETECTED = ("killed", "timeout")
_STUDENT = "mutant"
"""Student id used to derive the checks' seeds: every mutant sees the same inputs."""
_MIN_MUTANT_TIMEOUT_S = 2.0
_TIMEOUT_FACTOR = 10.0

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
    """One change to the reference code."""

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

    def describe(self) -> str:
        """``value_iteration, line 112: `a < b` -> `a <= b```."""
        return f"{self.function}, line {self.line}: `{self.before}` -> `{self.after}`"


@dataclass(frozen=True)
class _Site:
    mutation: Mutation
    target: ast.AST
    parent: ast.AST
    make: Callable[[Any], ast.AST]
    """Builds the replacement from a copy of ``target``."""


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
        self.sites: list[tuple[str, str, ast.AST, ast.AST, str, Callable[[Any], ast.AST], ast.AST]] = []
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

    def _add(self, node: ast.AST, operator: str, make: Callable[[Any], ast.AST],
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


def _sites(tree: ast.Module) -> list[_Site]:
    collector = _Collector()
    collector.visit(tree)
    raw = []
    for function, unit, target, parent, operator, make, shown in collector.sites:
        replacement = make(target)
        if shown is target:
            after_node = replacement
        else:
            memo: dict[int, Any] = {}
            shown_copy = copy.deepcopy(shown, memo)
            _replace_child(memo[id(parent)] if parent is not shown else shown_copy, memo[id(target)], replacement)
            after_node = shown_copy
        before, after = _snippet(shown), _snippet(after_node)
        if before == after:
            continue
        raw.append((function, unit, target, parent, operator, make, before, after))
    # Round-robin over functions so that a capped run still samples every function.
    by_function: dict[str, list[Any]] = {}
    for item in raw:
        by_function.setdefault(item[0], []).append(item)
    ordered = []
    rank = 0
    while any(rank < len(v) for v in by_function.values()):
        ordered += [v[rank] for v in by_function.values() if rank < len(v)]
        rank += 1
    sites = []
    for index, (function, unit, target, parent, operator, make, before, after) in enumerate(ordered):
        mutation = Mutation(index, function, unit, getattr(target, "lineno", 0), getattr(target, "col_offset", 0),
                            operator, before, after)
        sites.append(_Site(mutation, target, parent, make))
    return sites


def generate_mutations(source: str) -> list[Mutation]:
    """Every mutation of ``source``, in the order :func:`mutation_report` tries them.

    >>> [m.describe() for m in generate_mutations("def f(x):\\n    return x >= 1\\n")]
    ['f, line 2: `x >= 1` -> `x > 1`', 'f, line 2: `x >= 1` -> `x >= 0`']
    """
    return [s.mutation for s in _sites(ast.parse(source))]


def _mutated(tree: ast.Module, site: _Site) -> ast.Module:
    memo: dict[int, Any] = {}
    copied = copy.deepcopy(tree, memo)
    target, parent = memo[id(site.target)], memo[id(site.parent)]
    _replace_child(parent, target, site.make(target))
    return ast.fix_missing_locations(copied)


# --------------------------------------------------------------------- running checks against a module


class _Timeout(BaseException):
    """Raised in the running code when a mutant's time is up (BaseException: student-code wrappers catch Exception)."""


@contextmanager
def _alarm(seconds: float | None) -> Iterator[None]:
    """Interrupt the code in the block after ``seconds`` (main thread on POSIX only; otherwise no limit)."""
    usable = (seconds is not None and hasattr(signal, "setitimer")
              and threading.current_thread() is threading.main_thread())
    if not usable:
        yield
        return

    def ring(signum: int, frame: FrameType | None) -> None:
        raise _Timeout

    started = time.monotonic()
    previous = signal.signal(signal.SIGALRM, ring)
    old_delay, old_interval = signal.setitimer(signal.ITIMER_REAL, max(float(seconds or 0), 0.001))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        if old_delay > 0:  # someone else's alarm (pytest-timeout's, say): give it back what is left
            signal.setitimer(signal.ITIMER_REAL, max(old_delay - (time.monotonic() - started), 0.001), old_interval)


@dataclass
class _Baseline:
    result: CheckResult
    duration_s: float
    units: frozenset[str]


def _exec_module(code: Any, filename: str, name: str) -> dict[str, Any]:
    """Run a (mutated) module; it is registered as ``name`` while it runs, as dataclasses need."""
    module = ModuleType(name)
    module.__file__ = filename
    sys.modules[name] = module
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            exec(code, module.__dict__)  # noqa: S102 - the instructor's own reference code, mutated
    finally:
        sys.modules.pop(name, None)
    return module.__dict__


@dataclass
class _Session:
    """What grading the mutants of one reference needs."""

    assignment: Assignment
    checks: LoadedChecks
    plan: SeedPlan
    tree: ast.Module
    path: str
    filename: str = "<mutated reference.py>"
    """Name the mutated code is compiled under (coverage is traced by it)."""
    baselines: dict[str, _Baseline] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    """Check name -> its function's source (to attribute uncovered mutants to questions)."""
    variant: Any = None
    """Per-student parameters the checks see: the common template's (``grader.parameters.default_parameters``)."""

    def __post_init__(self) -> None:
        if self.variant is None:
            from grader.parameters import default_parameters  # noqa: PLC0415

            self.variant = default_parameters(self.assignment)

    def module(self, tree: ast.Module) -> dict[str, Any]:
        return _exec_module(compile(tree, self.filename, "exec"), self.path, f"rlgrade_mutant.{self.assignment.name}")

    def run(self, spec: CheckSpec, namespace: dict[str, Any]) -> CheckResult:
        """One check with the namespace as the student, hidden checks comparing with the original reference."""
        budget = spec.timeout_s or self.assignment.limits.check_timeout_s
        ctx = CheckContext(spec=spec, student=LocalStudent(namespace), seed=self.plan.check(spec.name),
                           assignment=self.assignment.name, deadline=time.monotonic() + budget,
                           reference_module=self.checks.reference if spec.hidden else None,
                           data_dir=self.assignment.public_dir, variant=self.variant)
        with warnings.catch_warnings():
            # In the sandbox a student's warnings are printed; here they must not turn into errors (-W error).
            warnings.simplefilter("ignore")
            return run_check(spec, self.checks.functions[spec.name], ctx)

    def grade(self, site: _Site, remaining_s: float, mutant_timeout_s: float | None) -> MutantResult:
        """Run the checks that reach the mutated function against the mutant."""
        mutation = site.mutation
        question_of = {c.name: c.question for c in self.assignment.checks}
        reaching = [name for name, b in self.baselines.items() if mutation.unit in b.units]
        if not reaching:
            named = tuple(dict.fromkeys(question_of[n] for n, src in self.sources.items()
                                        if mutation.unit in src and n in question_of))
            return MutantResult(mutation, "no-coverage", named, detail="no check runs this function")
        questions = tuple(dict.fromkeys(question_of[n] for n in reaching))
        started = time.monotonic()
        limit = mutant_timeout_s if mutant_timeout_s is not None else max(
            _MIN_MUTANT_TIMEOUT_S, _TIMEOUT_FACTOR * sum(self.baselines[n].duration_s for n in reaching))
        limit = min(limit, max(remaining_s, 0.001))
        specs = {c.name: c for c in self.assignment.checks}
        killed: list[str] = []
        ran: list[str] = []
        try:
            with _alarm(limit):
                try:
                    namespace = self.module(_mutated(self.tree, site))
                except Exception as exc:  # a mutant that does not import is reported, not raised
                    return MutantResult(mutation, "error", questions, duration_s=time.monotonic() - started,
                                        detail=f"the mutated module does not import: {type(exc).__name__}: {exc}")
                for name in reaching:
                    ran.append(name)
                    if not _full(self.run(specs[name], namespace)):
                        killed.append(name)
        except _Timeout:
            return MutantResult(mutation, "killed" if killed else "timeout", questions, tuple(killed), tuple(ran),
                                time.monotonic() - started, detail=f"stopped after {limit:.1f} s")
        return MutantResult(mutation, "killed" if killed else "survived", questions, tuple(killed), tuple(ran),
                            time.monotonic() - started)


def _full(result: CheckResult) -> bool:
    return result.status == "passed" and result.score >= result.max_score


# --------------------------------------------------------------------- the report


@dataclass(frozen=True)
class MutantResult:
    """What happened to one mutant."""

    mutation: Mutation
    status: str
    """One of ``killed``, ``survived``, ``timeout``, ``error``, ``no-coverage``."""
    questions: tuple[str, ...]
    """Questions whose checks run the mutated function (for ``no-coverage``: whose checks name it)."""
    killed_by: tuple[str, ...] = ()
    """Checks that gave the mutant less than full marks."""
    checks_run: tuple[str, ...] = ()
    duration_s: float = 0.0
    detail: str = ""

    def describe(self) -> str:
        return f"{self.mutation.describe()} [{self.status}]" + (f" {self.detail}" if self.detail else "")


@dataclass(frozen=True)
class QuestionScore:
    """Mutation score of one question: the share of the mutants reaching it that its checks catch."""

    question: str
    title: str
    mutants: int
    detected: int
    survived: int

    @property
    def score(self) -> float | None:
        return self.detected / self.mutants if self.mutants else None


@dataclass
class MutationReport:
    """Result of :func:`mutation_report`."""

    assignment: str
    results: list[MutantResult] = field(default_factory=list)
    generated: int = 0
    """Mutations found in the reference (more than were run when a cap or the budget stopped it)."""
    baseline_failures: dict[str, str] = field(default_factory=dict)
    """Checks that fail on the unmutated reference (left out), with why."""
    skipped_checks: dict[str, str] = field(default_factory=dict)
    """Checks left out for being slower than ``max_check_seconds``."""
    stopped: str = ""
    """Why not every mutant ran (``max_mutants``, the time budget), or empty."""
    duration_s: float = 0.0
    questions: dict[str, str] = field(default_factory=dict)
    """Question id -> title, in assignment order."""
    check_questions: dict[str, str] = field(default_factory=dict)
    """Check name -> its question."""

    @property
    def survivors(self) -> list[MutantResult]:
        """Mutants that checks ran against and all passed: bugs the checks would let through (or harmless changes)."""
        return [r for r in self.results if r.status == "survived"]

    @property
    def uncovered(self) -> dict[str, int]:
        """Functions no check runs (helpers of the checks, or a missing check), with their mutant counts."""
        counts: dict[str, int] = {}
        for r in self.results:
            if r.status == "no-coverage":
                counts[r.mutation.unit] = counts.get(r.mutation.unit, 0) + 1
        return counts

    @property
    def graded(self) -> list[MutantResult]:
        """Mutants some check ran against (killed, survived or timed out)."""
        return [r for r in self.results if r.status in ("killed", "survived", "timeout")]

    @property
    def score(self) -> float | None:
        """The share of graded mutants the checks caught (killed or timed out)."""
        graded = self.graded
        return sum(r.status in DETECTED for r in graded) / len(graded) if graded else None

    def counts(self) -> dict[str, int]:
        return {s: sum(r.status == s for r in self.results) for s in MUTANT_STATUSES}

    def per_question(self) -> list[QuestionScore]:
        """Per question: of the graded mutants its checks run against, how many its own checks catch."""
        scores = []
        for qid, title in self.questions.items():
            mine = [r for r in self.graded if qid in r.questions]
            detected = sum(r.status == "timeout" or any(self.check_questions.get(c) == qid for c in r.killed_by)
                           for r in mine)
            scores.append(QuestionScore(qid, title, len(mine), detected, len(mine) - detected))
        return scores

    def describe(self) -> list[str]:
        """The report as lines of text, for the command line."""
        counts = self.counts()
        score = self.score
        lines = [f"Mutation testing of {self.assignment}: {len(self.results)} of {self.generated} mutants in "
                 f"{self.duration_s:.0f} s" + (f" (stopped: {self.stopped})" if self.stopped else ""),
                 "  " + ", ".join(f"{n} {s}" for s, n in counts.items() if n),
                 f"  mutation score: {score:.0%} of {len(self.graded)} graded mutants caught"
                 if score is not None else "  mutation score: n/a (no mutant reached a check)"]
        for q in self.per_question():
            shown = f"{q.score:.0%}" if q.score is not None else "n/a"
            lines.append(f"  {q.question}: {shown} ({q.detected} of {q.mutants} caught by its checks)")
        if self.uncovered:
            lines.append("  not run by any check (helpers of the checks, or a check is missing): "
                         + ", ".join(f"{name} ({n} mutants)" for name, n in self.uncovered.items()))
        for name, why in {**self.baseline_failures, **self.skipped_checks}.items():
            lines.append(f"  check {name} left out: {why}")
        errors = [r for r in self.results if r.status == "error"]
        lines += [f"  mutant did not import: {r.describe()}" for r in errors]
        if self.survivors:
            lines.append("Surviving mutants (a check that fails them would catch a real bug, unless the change "
                         "is harmless):")
            lines += [f"  {r.describe()}" for r in self.survivors]
        return lines


def mutation_report(assignment: Assignment, *, max_mutants: int | None = None, time_budget_s: float = 300.0,
                    max_check_seconds: float | None = 30.0, mutant_timeout_s: float | None = None,
                    functions: Sequence[str] | None = None) -> MutationReport:
    """Mutate the reference implementation and grade each mutant with the assignment's checks.

    Args:
        assignment: The assignment; it needs ``reference_solutions/NAME/reference.py``.
        max_mutants: Stop after grading this many mutants (``None``: all of them); mutants in
            functions no check runs cost nothing and do not count.
        time_budget_s: Stop starting mutants after this many seconds in all.
        max_check_seconds: Leave out checks that take longer on the unmutated
            reference (training runs); ``None`` keeps them all.
        mutant_timeout_s: Seconds one mutant may take over its checks (default:
            ten times what they took on the reference, at least 2 s).
        functions: Mutate only these functions (top-level names).

    Returns:
        The report: every mutant's status, scores per question, survivors.

    Raises:
        UsageError: If the assignment has no reference implementation.
        ConfigError: If the reference does not parse or a checks module does not load.
    """
    started = time.monotonic()
    reference = assignment.reference_file
    if reference is None:
        raise UsageError(f"{assignment.name} has no reference.py in {assignment.private_dir}; mutation testing "
                         "mutates the reference implementation, so write one first")
    source = reference.read_text(encoding="utf-8")
    try:
        tree = ast.parse(source, filename=str(reference))
    except SyntaxError as exc:
        raise ConfigError(f"{reference} does not parse: {exc.msg} (line {exc.lineno})") from exc
    checks = load_checks(assignment, hidden=True)
    session = _Session(assignment, checks, SeedPlan(assignment.seed, assignment.name, _STUDENT), tree,
                       str(reference), filename=f"<mutated {reference.name}>")
    report = MutationReport(assignment.name, questions={q.id: q.title for q in assignment.questions},
                            check_questions={c.name: c.question for c in assignment.checks})

    units = _unit_spans(tree)
    baseline_ns = session.module(tree)
    for spec in assignment.checks:
        covered: set[str] = set()
        t0 = time.monotonic()
        try:
            with _alarm(max_check_seconds), _tracing(session.filename, units, covered):
                result = session.run(spec, baseline_ns)
        except _Timeout:
            report.skipped_checks[spec.name] = f"takes more than {max_check_seconds:g} s on the reference"
            continue
        elapsed = time.monotonic() - t0
        if not _full(result):
            why = result.output.splitlines()[0] if result.output else result.status
            report.baseline_failures[spec.name] = f"fails on the unmutated reference ({why[:160]})"
            continue
        session.baselines[spec.name] = _Baseline(result, elapsed, frozenset(covered))

    sites = _sites(tree)
    if functions is not None:
        wanted = set(functions)
        sites = [s for s in sites if s.mutation.unit in wanted or s.mutation.function in wanted]
    report.generated = len(sites)
    session.sources = {name: _check_source(func) for name, func in checks.functions.items()}
    for site in sites:
        graded = len(report.graded) + sum(r.status == "error" for r in report.results)
        if max_mutants is not None and graded >= max_mutants:
            report.stopped = f"max_mutants={max_mutants}"
            break
        remaining = time_budget_s - (time.monotonic() - started)
        if remaining <= 0:
            report.stopped = f"time budget of {time_budget_s:g} s used up"
            break
        report.results.append(session.grade(site, remaining, mutant_timeout_s))
    report.duration_s = time.monotonic() - started
    return report


def _unit_spans(tree: ast.Module) -> list[tuple[int, int, str]]:
    spans = []
    for node in tree.body:
        name = getattr(node, "name", None)
        if name and isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
            spans.append((first, node.end_lineno or node.lineno, name))
    return spans


@contextmanager
def _tracing(filename: str, units: list[tuple[int, int, str]], covered: set[str]) -> Iterator[None]:
    """Record which top-level definitions of ``filename`` run (calls only: cheap)."""

    def tracer(frame: FrameType, event: str, arg: Any) -> None:
        if event == "call" and frame.f_code.co_filename == filename:
            line = frame.f_code.co_firstlineno
            for first, last, name in units:
                if first <= line <= last:
                    covered.add(name)
                    break

    previous = sys.gettrace()
    sys.settrace(tracer)
    try:
        yield
    finally:
        sys.settrace(previous)


def _check_source(func: Any) -> str:
    try:
        return inspect.getsource(func)
    except (OSError, TypeError):
        return ""
