"""Values in ``assignment.toml``, checked the same way in every table: TOML's numbers include integers too
large for a float, which must be a clear refusal, never an ``OverflowError``."""

from __future__ import annotations

import math
from typing import Any


def is_finite_number(value: Any) -> bool:
    """An int or float (not a bool) that a float holds finitely: an int too large for a float is not.

    >>> is_finite_number(3), is_finite_number(float("inf")), is_finite_number(10**400), is_finite_number(True)
    (True, False, False, False)
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # math.isfinite converts an int to a float first
        return False
