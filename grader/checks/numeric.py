"""Numeric and exact comparison primitives.

They take values that came across the boundary (plain data) and raise
:class:`~grader.core.outcomes.CheckFailed` with a message for the student.
With ``reveal=False`` (hidden checks) the message never contains the
expected value. Pass/fail is decided with explicit comparisons, never
``assert``.

>>> expect_close(0.1 + 0.2, 0.3, what="x")
>>> expect_close([1, 2], np.array([1.0, 2.0]), what="v")
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from grader.core.outcomes import CheckFailed
from grader.core.values import as_array, as_number, describe, is_real
from grader.core.wire import Opaque

__all__ = ["as_array", "as_number", "describe", "expect_close", "expect_equal", "expect_shape"]
"""The conversions come from :mod:`grader.core.values` (both sides use them); course authors find them here."""


def expect_shape(actual: Any, shape: tuple[int, ...], *, what: str) -> np.ndarray:
    """Check that ``actual`` is a numeric array of ``shape`` and return it as floats."""
    arr = as_array(actual, what=what)
    if arr.shape != tuple(shape):
        raise CheckFailed(f"{what} should have shape {tuple(shape)}, got shape {arr.shape}.")
    return arr


def expect_close(actual: Any, expected: Any, *, what: str, rtol: float = 1e-6, atol: float = 1e-9,
                 reveal: bool = True) -> None:
    """Numbers or arrays equal within ``|a - e| <= atol + rtol * |e|``."""
    exp = np.asarray(expected, dtype=float)
    if exp.ndim == 0:
        got, want = as_number(actual, what=what), float(exp)
        if math.isfinite(got) and math.isfinite(want):
            ok = got == want or abs(got - want) <= atol + rtol * abs(want)
        else:
            ok = got == want  # infinities match only themselves: -inf is not close to inf
        if not ok:
            if reveal:
                raise CheckFailed(f"{what}: expected {describe(float(exp))}, got {describe(got)}.")
            raise CheckFailed(f"{what}: your value {describe(got)} is not the expected one.")
        return
    got_arr = expect_shape(actual, exp.shape, what=what)
    close = np.isclose(got_arr, exp, rtol=rtol, atol=atol) | (got_arr == exp)
    if not close.all():
        bad = np.argwhere(~close)
        first = tuple(int(i) for i in bad[0])
        where = f"{len(bad)} of {exp.size} entries differ; the first at index {first}"
        if reveal:
            raise CheckFailed(f"{what}: {where}: expected {describe(exp[first])}, got {describe(got_arr[first])}."
                              f"\n  expected: {describe(exp)}\n  got:      {describe(got_arr)}")
        raise CheckFailed(f"{what}: {where} (your value there: {describe(got_arr[first])}).")


def _plain(value: Any) -> Any:
    """Normalise containers so that a tuple answer equals a list answer, arrays compare by value."""
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (set, frozenset)):
        return {_freeze(v) for v in value}
    if isinstance(value, dict):
        return {_freeze(k): _plain(v) for k, v in value.items()}
    return value


def _freeze(value: Any) -> Any:
    """A hashable form of a plain value, so that it can sit in a set or be a dict key."""
    value = _plain(value)
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    if isinstance(value, set):
        return frozenset(value)
    if isinstance(value, dict):
        return frozenset((k, _freeze(v)) for k, v in value.items())
    return value


def expect_equal(actual: Any, expected: Any, *, what: str, reveal: bool = True) -> None:
    """Exact equality of plain values (multiple choice, discrete policies, sets of options)."""
    if isinstance(actual, Opaque):
        raise CheckFailed(f"{what} should be {type(expected).__name__}-like, got {describe(actual)}.")
    a, e = _plain(actual), _plain(expected)
    if isinstance(e, set) and isinstance(a, list):
        a = {_freeze(v) for v in a}
    if isinstance(a, bool) != isinstance(e, bool) and not isinstance(e, (set, list, dict)):
        equal = False
    else:
        # Python compares int, float and Fraction exactly (no rounding through float:
        # 2**53 + 1 != 2**53, and a huge int never overflows).
        equal = (type(a) is type(e) and a == e) or (is_real(a) and is_real(e) and a == e)
    if not equal:
        if reveal:
            raise CheckFailed(f"{what}: expected {describe(expected)}, got {describe(actual)}.")
        raise CheckFailed(f"{what}: {describe(actual)} is not the expected answer.")
