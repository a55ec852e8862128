"""Check primitives (numeric, exact, function equivalence) against an in-process student.

Values given to the primitives are what the wire delivers (see ``test_wire``);
the fake student below sends everything through :mod:`grader.core.wire` too, so the
checks see exactly the plain data they would see across the sandbox boundary.
"""

from __future__ import annotations

import math
import time
from fractions import Fraction
from typing import Any

import numpy as np
import pytest

from grader.checks import (
    CheckContext,
    CheckFailed,
    CheckTimeout,
    MissingName,
    RemoteObject,
    StudentCodeError,
    StudentProxy,
    as_array,
    as_number,
    describe,
    expect_close,
    expect_equal,
    expect_equivalent,
    expect_shape,
)
from grader.core import wire
from grader.core.wire import Opaque
from grader.course.config import CheckSpec


def _wire(value: Any) -> Any:
    return wire.decode_frame_bytes(wire.encode_frame({"v": value}))["v"]


class FakeStudent(StudentProxy):
    """The student's names in a dict; arguments and results cross the wire format; calls are logged."""

    def __init__(self, **names: Any) -> None:
        self.names = names
        self.calls: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = []
        self.seeds: list[int] = []

    def has(self, name: str) -> bool:
        return name in self.names

    def get(self, name: str) -> Any:
        if name not in self.names:
            raise MissingName(name)
        return _wire(self.names[name])

    def call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        if name not in self.names:
            raise MissingName(name)
        args, kwargs = _wire(args), _wire(kwargs)
        self.calls.append((name, args, kwargs))
        try:
            return _wire(self.names[name](*args, **kwargs))
        except Exception as exc:
            raise StudentCodeError(f"`{name}(...)`", type(exc).__name__, str(exc), [f"Cell [1], in {name}"]) from None

    def new(self, name: str, *args: Any, **kwargs: Any) -> RemoteObject:
        raise NotImplementedError

    def harness(self, code: str) -> None:
        raise NotImplementedError

    def release(self, handle: str) -> None:
        pass

    def seed(self, seed: int) -> None:
        self.seeds.append(seed)


def make_ctx(student: StudentProxy, *, hidden: bool = False, seed: int = 1234, budget: float = 30.0) -> CheckContext:
    spec = CheckSpec(name="c", question="q1", points=1.0, visibility="hidden" if hidden else "visible", function="f")
    return CheckContext(spec=spec, student=student, seed=seed, assignment="demo", deadline=time.monotonic() + budget)


def failure(func: Any, *args: Any, **kwargs: Any) -> str:
    with pytest.raises(CheckFailed) as info:
        func(*args, **kwargs)
    assert isinstance(info.value.message, str) and info.value.message
    assert info.value.fraction == 0.0
    return info.value.message


# --------------------------------------------------------------------- as_number


@pytest.mark.parametrize("value,expected", [
    (3, 3.0), (-2, -2.0), (2.5, 2.5), (Fraction(1, 4), 0.25), (np.float32(0.5), 0.5), (np.float64(1.5), 1.5),
    (np.float16(2.0), 2.0), (np.int64(7), 7.0), (np.uint8(255), 255.0), (np.int8(-3), -3.0),
    (np.array(2.0), 2.0), (np.array([4]), 4.0), (np.array([[5.5]]), 5.5), (math.inf, math.inf),
    (-math.inf, -math.inf), (10**300, 1e300),
], ids=lambda v: type(v).__name__)
def test_as_number_accepts_real_numbers(value: Any, expected: float) -> None:
    got = as_number(_wire(value), what="x")
    assert type(got) is float
    assert got == expected


@pytest.mark.parametrize("value,words", [
    (math.nan, "NaN"), (np.float32("nan"), "NaN"), (np.array(math.nan), "NaN"), (np.array([math.nan]), "NaN"),
    (True, "boolean"), (False, "boolean"), (np.bool_(True), "boolean"), (np.array(True), "boolean"),
    (np.array([False]), "boolean"),
    ("3", "should be a number"), (b"3", "should be a number"), (None, "got None"),
    (Opaque("mymod.Agent", "<Agent>"), "mymod.Agent"), ([1.0], "list holding one"), ((1.0,), "tuple holding one"),
    ([1, 2], "should be a number"), (np.array([1.0, 2.0]), "shape (2,)"), (np.zeros((0,)), "shape (0,)"),
    (complex(1, 2), "complex"), (np.complex128(1 + 0j), "complex"), ({"x": 1}, "should be a number"),
    (10**400, "too large"), (Fraction(10**400, 3), "too large"),
], ids=lambda v: type(v).__name__ if not isinstance(v, str) else None)
def test_as_number_rejects(value: Any, words: str) -> None:
    message = failure(as_number, value, what="G0_value")
    assert message.startswith("G0_value")
    assert words in message


# --------------------------------------------------------------------- as_array / expect_shape


@pytest.mark.parametrize("value,expected", [
    ([1, 2, 3], [1.0, 2.0, 3.0]),
    ((1.5, 2.5), [1.5, 2.5]),
    ([[1, 2], [3, 4]], [[1.0, 2.0], [3.0, 4.0]]),
    (np.arange(3, dtype=np.int32), [0.0, 1.0, 2.0]),
    (np.array([True, False]), [1.0, 0.0]),
    ([Fraction(1, 2), 1], [0.5, 1.0]),
    ([2**70, 1], [2.0**70, 1.0]),
    (5.0, [5.0]),
    (np.float32(1.5), [1.5]),
    ([], []),
    ([np.float32(1.0), np.int64(2)], [1.0, 2.0]),
    ([math.inf, -math.inf], [math.inf, -math.inf]),
])
def test_as_array_accepts_numbers(value: Any, expected: Any) -> None:
    got = as_array(_wire(value), what="v")
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, np.asarray(expected, dtype=float))


@pytest.mark.parametrize("value,words", [
    (["1", "2"], "not text"),
    ("12", "should be an array of numbers"),
    (b"12", "should be an array of numbers"),
    (None, "got None"),
    (True, "got True"),
    ([1.0, None], "holds None"),
    ([1.0, Opaque("Agent", "<a>")], "holds an object of type Agent"),
    (Opaque("torch.nn.Linear", "Linear()"), "torch.nn.Linear"),
    ([[1, 2], [3]], "should be an array of numbers"),
    ({"a": 1}, "should be an array of numbers"),
    ([1 + 2j], "real numbers"),
    (np.array([1 + 0j]), "real numbers"),
    ([1.0, math.nan], "NaN"),
    ([10**400], "too large"),
])
def test_as_array_rejects(value: Any, words: str) -> None:
    message = failure(as_array, value, what="returns")
    assert message.startswith("returns")
    assert words in message


def test_expect_shape_returns_floats_of_that_shape() -> None:
    got = expect_shape(_wire([[1, 2, 3], [4, 5, 6]]), (2, 3), what="Q")
    assert got.shape == (2, 3) and got.dtype == np.float64


@pytest.mark.parametrize("value,shape", [([1, 2, 3], (2,)), ([[1, 2]], (2,)), ([1, 2], (1, 2)), (5.0, ()),
                                         (np.zeros((3, 4)), (4, 3))])
def test_expect_shape_rejects_wrong_shapes(value: Any, shape: tuple[int, ...]) -> None:
    message = failure(expect_shape, value, shape, what="Q")
    assert f"should have shape {shape}" in message
    assert f"got shape {np.asarray(value).shape if np.ndim(value) else (1,)}" in message


# --------------------------------------------------------------------- expect_close


@pytest.mark.parametrize("actual,expected", [
    (0.1 + 0.2, 0.3), (3, 3.0), (Fraction(1, 3), 1 / 3), (np.float32(0.1), 0.1), (1.0 + 1e-7, 1.0),
    (0.0, 1e-10), (math.inf, math.inf), (-math.inf, -math.inf), (np.array(2.0), 2.0),
    ([1, 2], np.array([1.0, 2.0])), ((0.5, 0.25), [0.5, 0.25]), ([math.inf, 1.0], [math.inf, 1.0]),
    (np.zeros((2, 2)), [[0, 0], [0, 0]]),
])
def test_expect_close_accepts(actual: Any, expected: Any) -> None:
    expect_close(_wire(actual), expected, what="x")


@pytest.mark.parametrize("actual,expected", [
    (0.31, 0.3), (-math.inf, math.inf), (math.inf, -math.inf), (math.inf, 1e308), (1e308, math.inf),
    (1.0 + 1e-4, 1.0), ([1.0, 2.1], [1.0, 2.0]), ([-math.inf], [math.inf]), ([1.0, 2.0], [2.0, 1.0]),
])
def test_expect_close_rejects_wrong_values(actual: Any, expected: Any) -> None:
    message = failure(expect_close, _wire(actual), expected, what="x")
    assert message.startswith("x")


@pytest.mark.parametrize("actual", [math.nan, True, "0.3", None, Opaque("Agent", "<a>"), [0.3], np.array([0.3, 0.3])])
def test_expect_close_rejects_non_numbers_for_a_number(actual: Any) -> None:
    failure(expect_close, actual, 0.3, what="x")


@pytest.mark.parametrize("actual", [[1.0, math.nan], ["1", "2"], None, [1.0], [[1.0, 2.0]], True, Opaque("X", "x")])
def test_expect_close_rejects_non_arrays_for_an_array(actual: Any) -> None:
    failure(expect_close, actual, [1.0, 2.0], what="x")


def test_expect_close_tolerances() -> None:
    expect_close(1.05, 1.0, what="x", rtol=0.1)
    failure(expect_close, 1.05, 1.0, what="x", rtol=0.01)
    expect_close(0.001, 0.0, what="x", atol=0.01)
    failure(expect_close, 0.001, 0.0, what="x")


def test_expect_close_on_arrays_reports_where() -> None:
    message = failure(expect_close, [1.0, 2.0, 3.0, 9.0], [1.0, 2.5, 3.0, 4.0], what="returns_to_go")
    assert "2 of 4 entries differ" in message
    assert "index (1,)" in message
    assert "expected 2.5" in message and "got 2.0" in message


SECRET_SCALAR = 12345.678901
SECRET_ARRAY = [101.5, 202.25, 303.125]


def test_visible_messages_show_the_expected_value() -> None:
    assert describe(SECRET_SCALAR) in failure(expect_close, 1.0, SECRET_SCALAR, what="x")
    message = failure(expect_close, [0.0, 0.0, 0.0], SECRET_ARRAY, what="x")
    assert "101.5" in message and "303.125" in message


@pytest.mark.parametrize("actual", [1.0, -math.inf, 12345.0])
def test_hidden_scalar_messages_never_show_the_expected_value(actual: float) -> None:
    message = failure(expect_close, actual, SECRET_SCALAR, what="x", reveal=False)
    assert "12345.67" not in message
    assert describe(actual) in message  # the student's own value helps them


def test_hidden_array_messages_never_show_the_expected_values() -> None:
    message = failure(expect_close, [101.5, 0.0, 7.0], SECRET_ARRAY, what="x", reveal=False)
    assert "202.25" not in message and "303.125" not in message
    assert "2 of 3 entries differ" in message
    assert "0.0" in message


def test_hidden_mode_through_the_context() -> None:
    hidden, visible = make_ctx(FakeStudent(), hidden=True), make_ctx(FakeStudent())
    assert hidden.visible is False and visible.visible is True
    with pytest.raises(CheckFailed) as info:
        hidden.expect_close(1.0, SECRET_SCALAR, what="x")
    assert "12345.67" not in info.value.message
    with pytest.raises(CheckFailed) as info:
        visible.expect_close(1.0, SECRET_SCALAR, what="x")
    assert "12345.67" in info.value.message
    with pytest.raises(CheckFailed) as info:
        hidden.expect_equal("b", "secret-answer-xyz", what="choice")
    assert "secret-answer-xyz" not in info.value.message


def test_the_reference_is_only_for_hidden_checks() -> None:
    ctx = make_ctx(FakeStudent())
    with pytest.raises(RuntimeError, match="only hidden checks"):
        _ = ctx.reference


# --------------------------------------------------------------------- expect_equal


@pytest.mark.parametrize("actual,expected", [
    (42, 42), (42.0, 42), (42, 42.0), ("b", "b"), (None, None), (True, True),
    ({1, 2, 3}, {3, 2, 1}), ([3, 1, 2], {1, 2, 3}), ((1, 2), [1, 2]), ([1, 2], (1, 2)),
    (np.array([1, 2]), [1, 2]), (np.int64(3), 3), (np.str_("a"), "a"), (np.bool_(True), True),
    ({"a": 1, "b": [1, 2]}, {"b": (1, 2), "a": 1}), ({(0, 1): "right"}, {(0, 1): "right"}),
    ({frozenset({1}), frozenset({2})}, {frozenset({2}), frozenset({1})}),
    (Fraction(1, 2), Fraction(1, 2)), (0.5, Fraction(1, 2)), (2**80, 2**80),
    ([[1, 2], [3]], [(1, 2), (3,)]), ({"s": {1, 2}}, {"s": {2, 1}}),
], ids=lambda v: repr(v)[:24])
def test_expect_equal_accepts(actual: Any, expected: Any) -> None:
    # frozensets cannot cross the wire inside a set (they arrive as sets), so only wire plain values
    value = actual if isinstance(actual, set) and any(isinstance(v, frozenset) for v in actual) else _wire(actual)
    expect_equal(value, expected, what="answer")


@pytest.mark.parametrize("actual,expected", [
    (41, 42), (42.000001, 42), ("B", "b"), ("42", 42), (None, 0), (0, None), (True, 1), (1, True), (False, 0),
    (0, False), ([1, 2], [2, 1]), ([1, 2], [1, 2, 3]), ({1, 2}, {1, 2, 3}), ([1, 2, 4], {1, 2}),
    ({"a": 1}, {"a": 1, "b": 2}), ({"a": 1, "b": 2}, {"a": 1}), ({"a": 1}, {"a": 2}), ({"a": 1}, [("a", 1)]),
    ({1, 2}, [1, 2]), (2**53, 2**53 + 1), (10**400, 1.0), (Fraction(1, 3), 1 / 3), (math.nan, math.nan),
    ([{"a": 1}], {("a", 1)}), (Opaque("Agent", "<a>"), 42), ([Opaque("Agent", "<a>")], [42]),
], ids=lambda v: repr(v)[:24])
def test_expect_equal_rejects(actual: Any, expected: Any) -> None:
    message = failure(expect_equal, _wire(actual), expected, what="answer")
    assert message.startswith("answer")


def test_expect_equal_messages() -> None:
    assert "expected 42, got 41" in failure(expect_equal, 41, 42, what="ANSWER")
    message = failure(expect_equal, 41, "secret-answer-xyz", what="ANSWER", reveal=False)
    assert "secret-answer-xyz" not in message and "41" in message
    message = failure(expect_equal, {"a"}, {"secret-answer-xyz"}, what="ANSWER", reveal=False)
    assert "secret-answer-xyz" not in message
    assert "an object of type Agent" in failure(expect_equal, Opaque("Agent", "<a>"), 42, what="x")


# --------------------------------------------------------------------- expect_equivalent


def ref_add(a: float, b: float) -> float:
    return a + b


def gen_pair(rng: np.random.Generator) -> tuple[float, float]:
    return float(rng.normal()), float(rng.normal())


def test_equivalent_functions_pass_on_seeded_inputs() -> None:
    student = FakeStudent(add=lambda a, b: b + a)
    ctx = make_ctx(student, seed=7)
    expect_equivalent(ctx, "add", ref_add, gen_pair, n=6)
    assert len(student.calls) == 6
    expected = np.random.default_rng(7)
    assert [c[1] for c in student.calls] == [gen_pair(expected) for _ in range(6)]


def test_inputs_depend_only_on_the_seed() -> None:
    runs = []
    for seed in (7, 7, 8):
        student = FakeStudent(add=ref_add)
        expect_equivalent(make_ctx(student, seed=seed), "add", ref_add, gen_pair, n=3)
        runs.append([c[1] for c in student.calls])
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


def test_the_first_wrong_output_fails_with_a_count() -> None:
    student = FakeStudent(add=lambda a, b: a + b if a < 2 else 0.0)
    ctx = make_ctx(student)
    message = failure(expect_equivalent, ctx, "add", ref_add, [(0.0, 1.0), (1.0, 1.0), (2.0, 5.0), (3.0, 1.0)])
    assert "add(2.0, 5.0)" in message
    assert "expected 7.0, got 0.0" in message
    assert "(2 of 4 inputs matched before this one)" in message
    assert len(student.calls) == 3  # stops at the first difference


def test_hidden_equivalence_shows_the_input_not_the_expected_output() -> None:
    student = FakeStudent(add=lambda a, b: a - b)
    ctx = make_ctx(student, hidden=True)
    message = failure(expect_equivalent, ctx, "add", ref_add, [(1000.25, 2000.5)])
    assert "3000.75" not in message  # the reference output
    assert "add on test input 1 of 1" in message
    assert "input: 1000.25, 2000.5" in message
    assert "-1000.25" in message  # the student's output


def test_case_forms() -> None:
    seen: list[Any] = []

    def f(*args: Any, **kwargs: Any) -> int:
        seen.append((args, kwargs))
        return 1

    ctx = make_ctx(FakeStudent(f=f))
    expect_equivalent(ctx, "f", lambda *a, **k: 1, [5, [1, 2], (1, 2), ((3,), {"gamma": 0.5}), ({"k": 1},)])
    assert seen == [((5,), {}), (([1, 2],), {}), ((1, 2), {}), ((3,), {"gamma": 0.5}), (({"k": 1},), {})]


def test_generated_cases_may_be_single_values() -> None:
    student = FakeStudent(sq=lambda x: x * x)
    expect_equivalent(make_ctx(student), "sq", lambda x: x * x, lambda rng: float(rng.uniform()), n=4)
    assert all(len(c[1]) == 1 for c in student.calls) and len(student.calls) == 4


def test_exact_comparison() -> None:
    ctx = make_ctx(FakeStudent(f=lambda x: x + 1e-9))
    expect_equivalent(ctx, "f", lambda x: x, [(1.0,)])
    failure(expect_equivalent, ctx, "f", lambda x: x, [(1.0,)], exact=True)
    ctx = make_ctx(FakeStudent(choose=lambda s: [1, 2]))
    expect_equivalent(ctx, "choose", lambda s: (1, 2), [(0,)], exact=True)


def test_tolerance_is_passed_on() -> None:
    ctx = make_ctx(FakeStudent(f=lambda x: x * 1.01))
    failure(expect_equivalent, ctx, "f", lambda x: x, [(1.0,)])
    expect_equivalent(ctx, "f", lambda x: x, [(1.0,)], rtol=0.05)


def test_custom_comparison() -> None:
    got: list[Any] = []

    def compare(actual: Any, expected: Any, what: str) -> None:
        got.append((actual, expected, what))
        if actual != expected:
            raise CheckFailed(f"{what}: not the same")

    ctx = make_ctx(FakeStudent(f=lambda x: x))
    expect_equivalent(ctx, "f", lambda x: x, [(1,), (2,)], compare=compare)
    assert got == [(1, 1, "f(1)"), (2, 2, "f(2)")]
    ctx = make_ctx(FakeStudent(f=lambda x: -x))
    assert "f(3): not the same" in failure(expect_equivalent, ctx, "f", lambda x: x, [(3,)], compare=compare)


def test_the_reference_works_on_its_own_copy_of_each_input() -> None:
    def greedy_reference(values: list[float]) -> int:
        best = int(np.argmax(values))
        values.clear()  # a careless reference must not change what the student receives
        return best

    student = FakeStudent(greedy=lambda values: int(np.argmax(values)))
    expect_equivalent(make_ctx(student), "greedy", greedy_reference, [([1.0, 3.0, 2.0],)], exact=True)
    assert student.calls[0][1] == ([1.0, 3.0, 2.0],)


def test_student_exceptions_fail_the_check() -> None:
    def broken(a: float, b: float) -> float:
        raise ValueError("boom")

    with pytest.raises(StudentCodeError) as info:
        expect_equivalent(make_ctx(FakeStudent(add=broken)), "add", ref_add, [(1.0, 2.0)])
    assert "raised ValueError: boom" in info.value.message
    assert isinstance(info.value, CheckFailed)


def test_missing_student_function() -> None:
    with pytest.raises(MissingName) as info:
        expect_equivalent(make_ctx(FakeStudent()), "add", ref_add, [(1.0, 2.0)])
    assert "`add` is not defined" in info.value.message


def test_rigged_return_values_do_not_pass() -> None:
    class AlwaysEqual(float):
        def __eq__(self, other: object) -> bool:
            return True

        __hash__ = float.__hash__

        def __sub__(self, other: object) -> float:
            return 0.0

    ctx = make_ctx(FakeStudent(add=lambda a, b: AlwaysEqual(0.0)))
    failure(expect_equivalent, ctx, "add", ref_add, [(1.0, 2.0)])


def test_opaque_return_values_fail() -> None:
    ctx = make_ctx(FakeStudent(add=lambda a, b: object()))
    assert "should be a number" in failure(expect_equivalent, ctx, "add", ref_add, [(1.0, 2.0)])


def test_time_budget_is_checked_before_each_case() -> None:
    student = FakeStudent(add=ref_add)
    ctx = make_ctx(student, budget=-1.0)
    with pytest.raises(CheckTimeout):
        expect_equivalent(ctx, "add", ref_add, [(1.0, 2.0)])
    assert student.calls == []


@pytest.mark.parametrize("cases,n", [([], 20), (gen_pair, 0)], ids=["empty list", "n=0"])
def test_no_cases_is_an_error_in_the_check(cases: Any, n: int) -> None:
    # Comparing nothing would give full marks to any submission.
    with pytest.raises(ValueError, match="no cases"):
        expect_equivalent(make_ctx(FakeStudent(add=lambda a, b: 0)), "add", ref_add, cases, n=n)


def test_context_method_uses_the_checks_visibility() -> None:
    ctx = make_ctx(FakeStudent(add=lambda a, b: a - b), hidden=True)
    with pytest.raises(CheckFailed) as info:
        ctx.expect_equivalent("add", ref_add, [(1000.25, 2000.5)])
    assert "3000.75" not in info.value.message


# --------------------------------------------------------------------- describe


def test_describe_is_short_and_readable() -> None:
    assert describe(0.1 + 0.2) == "0.3"
    assert describe(np.float64(0.1 + 0.2)) == "0.3"
    assert describe(np.int64(3)) == "3"
    assert describe(Opaque("mod.Agent", "<a>")) == "an object of type mod.Agent"
    assert "shape (2, 2)" in describe(np.zeros((2, 2)))
    assert len(describe(list(range(10_000)))) <= 200
    assert len(describe(np.arange(10_000.0))) <= 200
