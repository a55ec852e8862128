"""Render a notebook for one student: put their per-student parameters into its parameterised cells.

A *parameterised* cell carries, in its metadata, the text it is rendered
from::

    {"rlgrade": {"locked": true, "parameterised_source": "gamma_q3 = {{gamma_q3}}"}}

and its ``source`` is that text rendered with some parameters (the common
template's default ones). Rendering replaces each ``{{name}}`` by the value
of parameter ``name``: as a Python literal by default (``0.9``,
``[-1.0, 10.0]``, ``'text'``), as plain text with ``{{name!s}}``, and with a
format specification after a colon, ``{{name:.2f}}``, for one number. Code
and markdown cells are rendered alike, so the question's text can quote the
numbers its data cell defines.

The rendered notebook records what it was rendered with in its metadata:
``rlgrade.parameters`` (the values), ``rlgrade.parameters_id`` (their
digest) and, for a student's own notebook, ``rlgrade.student``. The
parameters are public by construction (they are printed in the notebook):
an assignment must never put an answer among them.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import re
from collections.abc import Mapping
from typing import Any

import nbformat

from grader.core.code_form import data_form
from grader.core.errors import ConfigError
from grader.course.notebook import cell_checksum

__all__ = ["SOURCE_KEY", "cell_values", "data_fingerprint", "format_value", "parameterised_cells", "parameters_id",
           "placeholders", "render_parameters", "render_text", "rendered_fingerprint"]

SOURCE_KEY = "parameterised_source"
"""Key of a cell's ``rlgrade`` metadata holding the text the cell is rendered from."""
_PLACEHOLDER_RE = re.compile(r"\{\{\s*([A-Za-z_][A-Za-z0-9_]*)\s*(!s)?\s*(?::([^{}]*?))?\s*\}\}")


def format_value(value: Any) -> str:
    """A parameter's value as Python source: what ``{{name}}`` becomes.

    >>> format_value([-1.0, 10]), format_value(0.1 + 0.2), format_value("a")
    ('[-1.0, 10]', '0.30000000000000004', "'a'")
    """
    if isinstance(value, bool) or value is None:
        return repr(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"a parameter cannot be {value!r}")
        return repr(value)
    if isinstance(value, (int, str)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{format_value(k)}: {format_value(v)}" for k, v in value.items()) + "}"
    raise ValueError(f"a parameter must be plain data, not {type(value).__name__}")


def placeholders(text: str) -> list[str]:
    """The parameter names a text refers to, in order of first use.

    >>> placeholders("x = {{a}}; y = {{ b:.2f }}; z = {{a!s}}")
    ['a', 'b']
    """
    return list(dict.fromkeys(m.group(1) for m in _PLACEHOLDER_RE.finditer(text)))


def render_text(text: str, values: Mapping[str, Any], *, where: str = "text") -> str:
    """Replace every ``{{name}}``, ``{{name!s}}`` and ``{{name:spec}}`` of ``text``.

    Raises:
        ConfigError: a placeholder names no parameter, or its format does not apply.

    >>> render_text("gamma = {{g}}  # {{g:.0%}} of {{who!s}}", {"g": 0.9, "who": "alice"})
    'gamma = 0.9  # 90% of alice'
    """
    def replace(match: re.Match[str]) -> str:
        name, plain, spec = match.group(1), match.group(2), match.group(3)
        if name not in values:
            known = ", ".join(sorted(values)) or "none"
            raise ConfigError(f"{where}: {{{{{name}}}}} names no parameter (the parameters are: {known})")
        value = values[name]
        try:
            if spec is not None:
                return format(value, spec.strip())
            return str(value) if plain else format_value(value)
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"{where}: cannot render {match.group(0)} with {value!r}: {exc}") from None

    return _PLACEHOLDER_RE.sub(replace, text)


def parameters_id(values: Mapping[str, Any]) -> str:
    """A short digest of a set of parameters (12 hex digits), the same on every machine.

    >>> parameters_id({"b": 1, "a": [0.5]}) == parameters_id({"a": [0.5], "b": 1})
    True
    """
    text = json.dumps(dict(values), sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    return hashlib.sha256(text.encode("ascii")).hexdigest()[:12]


def _source_template(cell: Mapping[str, Any]) -> str | None:
    meta = (cell.get("metadata") or {}).get("rlgrade")
    text = meta.get(SOURCE_KEY) if isinstance(meta, Mapping) else None
    return text if isinstance(text, str) else None


def parameterised_cells(nb: Any) -> list[tuple[int, Any, str]]:
    """``(index, cell, text it is rendered from)`` for every parameterised cell of ``nb``."""
    out = []
    for index, cell in enumerate(nb.get("cells", [])):
        text = _source_template(cell)
        if text is not None:
            out.append((index, cell, text))
    return out


def render_parameters(nb: Any, values: Mapping[str, Any], *, student: str | None = None) -> nbformat.NotebookNode:
    """Return ``nb`` with every parameterised cell rendered with ``values`` (a pure function).

    Args:
        nb: a notebook whose parameterised cells carry ``rlgrade.parameterised_source``.
        values: the parameters (plain data).
        student: whose notebook this is: recorded as ``metadata.rlgrade.student``
            (``None`` for the common template).

    Raises:
        ConfigError: a placeholder names no parameter; the message names the cell.
    """
    values = dict(values)
    out = copy.deepcopy(nbformat.from_dict(nb))
    for index, cell, text in parameterised_cells(out):
        where = f"cell {index} ({cell.get('id') or cell.get('cell_type')})"
        cell["source"] = render_text(text, values, where=where)
        if cell.get("cell_type") == "code":
            cell["outputs"] = []
            cell["execution_count"] = None
    meta = out.metadata.setdefault("rlgrade", {})
    meta["parameters"] = copy.deepcopy(values)
    meta["parameters_id"] = parameters_id(values)
    if student is None:
        meta.pop("student", None)
    else:
        meta["student"] = student
    return out


def data_fingerprint(nb: Any, template: Any) -> str:
    """A digest of the values in the data cells of ``nb``: its code cells that are parameterised in ``template``.

    Cells are found by cell id and compared by what they define (:func:`cell_values`), not by their text:
    a comment, layout, parentheses, a no-op statement, another spelling of a literal (``4.25``,
    ``4.250``) or keyword arguments in another order do not change the fingerprint, so a notebook
    carrying another student's numbers is known for it however they were retouched. A cell that is not
    Python counts by its text; a missing cell counts as missing. Two notebooks rendered from
    ``template`` with the same parameters have the same fingerprint.
    """
    by_id = {c.get("id"): c for c in nb.get("cells", []) if isinstance(c.get("id"), str)}
    parts = []
    for _, cell, _ in parameterised_cells(template):
        if cell.get("cell_type") != "code":
            continue
        found = by_id.get(cell.get("id"))
        parts.append(f"{cell.get('id')}={cell_values(_source(found)) if found is not None else 'missing'}")
    return hashlib.sha256("\n".join(parts).encode("utf-8")).hexdigest()[:16]


def rendered_fingerprint(template: Any, values: Mapping[str, Any]) -> str:
    """:func:`data_fingerprint` of ``template`` rendered with ``values``, without copying the notebook."""
    parts = []
    for index, cell, text in parameterised_cells(template):
        if cell.get("cell_type") != "code":
            continue
        source = render_text(text, values, where=f"cell {index}")
        parts.append(f"{cell.get('id')}={cell_values(source)}")
    return hashlib.sha256("\n".join(parts).encode("utf-8")).hexdigest()[:16]


def cell_values(source: str) -> str:
    """A short digest of what a code cell defines (:func:`grader.core.code_form.data_form`), or of its text
    (:func:`grader.course.notebook.cell_checksum`) when it is not Python.

    >>> cell_values("X = 4.25") == cell_values("X = 4.250  # mine\\n") != cell_values("X = 4.26")
    True
    """
    form = data_form(source)
    if form is None:
        return "text:" + cell_checksum({"cell_type": "code", "source": source})
    return hashlib.sha256(form.encode("utf-8")).hexdigest()[:16]


def _source(cell: Mapping[str, Any]) -> str:
    source = cell.get("source", "")
    return "".join(source) if isinstance(source, list) else str(source)
