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
from fractions import Fraction
from typing import Any

import numpy as np

from grader.core.outcomes import CheckFailed
from grader.core.wire import Opaque

MAX_SHOWN = 200


def describe(value: Any) -> str:
    """A short, student-readable rendering of a value."""
    if isinstance(value, np.ndarray):
        text = np.array2string(value, precision=6, threshold=20, separator=", ")
        text = f"array{text} (shape {value.shape})" if value.ndim else text
    elif isinstance(value, Opaque):
        text = f"an object of type {value.type_name}"
    elif isinstance(value, np.generic) and value.dtype.kind in "biuf":
        text = repr(round(float(value), 10)) if value.dtype.kind == "f" else repr(value.item())
    elif isinstance(value, float):
        text = repr(round(value, 10))
    else:
        text = repr(value)
    return text if len(text) <= MAX_SHOWN else text[: MAX_SHOWN - 3] + "..."


def _type_word(value: Any) -> str:
    if isinstance(value, Opaque):
        return value.type_name
    return type(value).__name__


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float, Fraction)) and not isinstance(value, bool)


def _to_float(value: int | float | Fraction, what: str) -> float:
    try:
        return float(value)
    except OverflowError:
        raise CheckFailed(f"{what} is too large to be a floating-point number ({describe(value)}).") from None


def as_number(value: Any, *, what: str) -> float:
    """Accept int, float, Fraction, numpy scalars and 0-d or size-1 arrays; reject the rest."""
    if isinstance(value, np.ndarray):
        if value.size != 1:
            raise CheckFailed(f"{what} should be a single number, got an array of shape {value.shape}.")
        value = value.reshape(()).item()
    if isinstance(value, np.generic):
        value = value.item()
    # After unwrapping: np.array(True) and np.bool_ are booleans too.
    if isinstance(value, bool):
        raise CheckFailed(f"{what} should be a number, got a boolean ({value}).")
    if isinstance(value, (list, tuple)) and len(value) == 1:
        raise CheckFailed(f"{what} should be a single number, not a {type(value).__name__} holding one.")
    if isinstance(value, complex):
        raise CheckFailed(f"{what} should be a real number, got the complex number {value}.")
    if _is_real(value):
        number = _to_float(value, what)
    else:
        raise CheckFailed(f"{what} should be a number, got {describe(value)} (type {_type_word(value)}).")
    if math.isnan(number):
        raise CheckFailed(f"{what} is NaN: look for a division by zero or a log of 0.")
    return number


def as_array(value: Any, *, what: str) -> np.ndarray:
    """Accept numpy arrays, lists and tuples of numbers (also nested); reject the rest.

    Strings are never parsed as numbers (``["1", "2"]`` is rejected), and
    ``None`` or a boolean is not an array.
    """
    if isinstance(value, Opaque):
        raise CheckFailed(f"{what} should be an array of numbers, got {describe(value)}.")
    if isinstance(value, (bool, np.bool_, str, bytes)) or value is None:
        raise CheckFailed(f"{what} should be an array of numbers, got {describe(value)}.")
    if _is_real(value) or isinstance(value, np.generic):
        value = [value]
    if isinstance(value, np.ndarray):
        arr = value
    else:
        try:
            # No dtype=float here: numpy would parse "1.5" into 1.5.
            arr = np.asarray(value)
        except (TypeError, ValueError, OverflowError):
            raise CheckFailed(f"{what} should be an array of numbers, got {describe(value)}.") from None
    if arr.dtype == object:
        # Fractions, ints beyond int64, or something that is not a number at all.
        flat = []
        for item in arr.ravel():
            if not _is_real(item):
                raise CheckFailed(f"{what} should be an array of numbers, got {describe(value)} "
                                  f"(it holds {describe(item)}).")
            flat.append(_to_float(item, what))
        arr = np.array(flat, dtype=float).reshape(arr.shape)
    if arr.dtype.kind in "USO":
        raise CheckFailed(f"{what} should hold numbers, not text: got {describe(value)}.")
    if arr.dtype.kind not in "biuf":
        raise CheckFailed(f"{what} should hold real numbers, got dtype {arr.dtype}.")
    arr = arr.astype(float)
    if np.isnan(arr).any():
        raise CheckFailed(f"{what} contains NaN: look for a division by zero or a log of 0.")
    return arr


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
        equal = type(a) is type(e) and a == e or (_is_real(a) and _is_real(e) and a == e)
    if not equal:
        if reveal:
            raise CheckFailed(f"{what}: expected {describe(expected)}, got {describe(actual)}.")
        raise CheckFailed(f"{what}: {describe(actual)} is not the expected answer.")
