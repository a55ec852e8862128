"""Values from the student side, as the grader reads them: numbers and arrays, described for a message.

What crosses the boundary is plain data (:mod:`grader.core.wire`); these turn it into a float or an array,
or fail with a :class:`~grader.core.outcomes.CheckFailed` that says what arrived. Both sides use them: the
checks (:mod:`grader.checks.numeric` re-exports them for course authors) and the student side's
played-ahead trainings, so a wrong value gives the same message either way.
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


def is_real(value: Any) -> bool:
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
    if is_real(value):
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
    if is_real(value) or isinstance(value, np.generic):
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
            if not is_real(item):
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
