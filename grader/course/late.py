"""The ``[late]`` table of ``assignment.toml``: a deadline and what lateness costs, validated at load time.

Applying it to a submission is :func:`grader.records.scoring.apply_late_policy`.
"""

from __future__ import annotations

import datetime as dt
import difflib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from grader.core.errors import ConfigError
from grader.course.toml_values import is_finite_number

__all__ = ["LATE_KEYS", "LatePolicy"]

LATE_KEYS = ("deadline", "grace_minutes", "penalty_per_day", "max_days", "cutoff")
_KEYS = LATE_KEYS


@dataclass(frozen=True)
class LatePolicy:
    """The ``[late]`` table of an assignment, validated (see :mod:`grader.records.scoring`)."""

    deadline: dt.datetime
    """When the assignment is due (timezone-aware)."""
    penalty_per_day: float = 0.0
    """Fraction of the maximum score lost per started day late (0 to 1)."""
    max_days: int | None = None
    """Started days late accepted; beyond them the score is 0. ``None``: no limit."""
    cutoff: dt.datetime | None = None
    """After this moment (plus the grace period) the score is 0. ``None``: no cutoff."""
    grace_minutes: float = 0.0
    """Minutes after the deadline (and the cutoff) that still count as before it."""

    @classmethod
    def from_toml(cls, table: Mapping[str, Any], where: str = "[late]") -> LatePolicy:
        """Validate a ``[late]`` table as parsed by ``tomllib``.

        Args:
            table: the table; times may be TOML datetimes or ISO 8601 strings.
            where: how error messages name the table.

        Raises:
            ConfigError: a missing deadline, an unknown key, a time without a
                UTC offset, a value out of range, or a cutoff before the deadline.
        """
        if not isinstance(table, Mapping):
            raise ConfigError(f"{where} must be a table such as [late] with deadline = 2025-03-07T23:59:00+00:00")
        unknown = sorted(set(table) - set(_KEYS))
        if unknown:
            close = [c for k in unknown for c in difflib.get_close_matches(k, _KEYS, n=1)]
            hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
            raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}{hint}; known keys: {', '.join(_KEYS)}")
        if "deadline" not in table:
            raise ConfigError(f"{where}: missing deadline, e.g. deadline = 2025-03-07T23:59:00+00:00")
        deadline = _config_time(table["deadline"], f"{where} deadline")
        cutoff = _config_time(table["cutoff"], f"{where} cutoff") if "cutoff" in table else None
        if cutoff is not None and cutoff <= deadline:
            raise ConfigError(f"{where}: cutoff {cutoff.isoformat()} must be after the deadline {deadline.isoformat()}")
        penalty = _number(table.get("penalty_per_day", 0.0), f"{where} penalty_per_day")
        if not 0.0 <= penalty <= 1.0:
            raise ConfigError(f"{where}: penalty_per_day is a fraction of the max score per day, between 0 and 1 "
                              f"(0.1 for 10%), got {penalty:g}")
        grace = _number(table.get("grace_minutes", 0.0), f"{where} grace_minutes")
        if grace < 0:
            raise ConfigError(f"{where}: grace_minutes must be >= 0, got {grace:g}")
        max_days = table.get("max_days")
        if max_days is not None and (isinstance(max_days, bool) or not isinstance(max_days, int) or max_days < 0):
            raise ConfigError(f"{where}: max_days must be a whole number of days >= 0, got {max_days!r}")
        return cls(deadline=deadline, penalty_per_day=penalty, max_days=max_days, cutoff=cutoff,
                   grace_minutes=grace)


def _config_time(value: Any, what: str) -> dt.datetime:
    if isinstance(value, dt.datetime):
        moment = value
    elif isinstance(value, str):
        try:
            moment = dt.datetime.fromisoformat(value.strip())
        except ValueError:
            raise ConfigError(f"{what} {value!r} is not an ISO 8601 time such as 2025-03-07T23:59:00+00:00") from None
    else:
        raise ConfigError(f"{what} must be a time such as 2025-03-07T23:59:00+00:00, got {value!r}")
    if moment.tzinfo is None or moment.utcoffset() is None:
        raise ConfigError(f"{what} {moment.isoformat()} has no UTC offset: write it as "
                          f"{moment.isoformat()}+00:00 (or with your own offset, e.g. -05:00)")
    return moment


def _number(value: Any, what: str) -> float:
    if not is_finite_number(value):
        raise ConfigError(f"{what} must be a number, got {value!r}")
    return float(value)
