"""Naming things on the student side: ``name.attr``, ``@handle.attr``, ``harness:name``.

Shared by the sandboxed worker and the in-process :class:`grader.boundary.local.LocalStudent`
so that both resolve a check's request the same way. Only the standard
library and :mod:`grader.core.wire` are used: this runs inside the sandbox too.
"""

from __future__ import annotations

from typing import Any

from grader.core.wire import Ref


class MissingTarget(LookupError):
    """The name (or one attribute on the way) does not exist; ``str()`` is the missing part."""


def resolve(target: str, user_ns: dict[str, Any], handles: dict[str, Any], harness_ns: dict[str, Any]) -> Any:
    """Look up ``name``, ``name.attr``, ``@handle.attr`` (kept objects) or ``harness:name`` (grader helpers)."""
    if not isinstance(target, str) or not target:
        raise MissingTarget("(empty name)")
    if target.startswith("harness:"):
        head, *rest = target[len("harness:"):].split(".")
        space = harness_ns
    elif target.startswith("@"):
        head, *rest = target[1:].split(".")
        space = handles
    else:
        head, *rest = target.split(".")
        space = user_ns
    if head not in space:
        raise MissingTarget(head)
    obj = space[head]
    for attr in rest:
        if not hasattr(obj, attr):
            raise MissingTarget(f"{head}.{attr}")
        obj = getattr(obj, attr)
    return obj


def unref(value: Any, lookup: Any) -> Any:
    """Replace every :class:`~grader.core.wire.Ref` inside plain data by ``lookup(ref.name)``."""
    if isinstance(value, Ref):
        return lookup(value.name)
    if isinstance(value, list):
        return [unref(v, lookup) for v in value]
    if isinstance(value, tuple):
        return tuple(unref(v, lookup) for v in value)
    if isinstance(value, dict):
        return {k: unref(v, lookup) for k, v in value.items()}
    return value
