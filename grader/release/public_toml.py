"""The ``assignment.toml`` students receive: no comments, no names of private files.

An instructor's ``assignment.toml`` explains itself in comments ("hidden ones in
reference_solutions/a1_math/hidden_checks.py", how thresholds were calibrated)
and may name the private files in ``[files]``. Neither belongs in the bundle.
The public version keeps every value ``rlgrade check`` needs, including the
hidden checks' names, points and descriptions (students see those in their
feedback anyway), and drops every comment and the private ``[files]`` keys.

The result is verified: it must parse to exactly the original table minus the
dropped keys, so a comment that only looked like one (a ``#`` in a string) can
never change a value.
"""

from __future__ import annotations

import copy
import tomllib
from typing import Any

from grader.core.errors import ConfigError

__all__ = ["PRIVATE_FILE_KEYS", "public_toml", "strip_comments"]

PRIVATE_FILE_KEYS = ("hidden_checks", "reference", "solution", "rubrics")
"""Keys of ``[files]`` that name files of the private folder."""
PRIVATE_PARAMETERS_LINE = "private = true\n"
"""What replaces ``[parameters] module = "..."``: the per-student parameters are drawn by a private module
(the bundle reads each student's from their notebook; see ``grader.course.parameters``)."""


def strip_comments(text: str) -> str:
    """``text`` (TOML) without its comments; strings, including multi-line ones, are kept as they are."""
    out: list[str] = []
    i, n = 0, len(text)
    line_has_content = False
    while i < n:
        ch = text[i]
        if text.startswith(('"""', "'''"), i):
            quote = text[i:i + 3]
            end = i + 3
            while True:
                end = text.find(quote, end)
                if end < 0:
                    raise ConfigError("assignment.toml has an unterminated multi-line string")
                if quote == '"""' and _escaped(text, end):
                    end += 1
                    continue
                break
            while text.startswith(quote[0], end + 3):  # a string may end with one or two quote marks
                end += 1
            out.append(text[i:end + 3])
            i = end + 3
            line_has_content = True
        elif ch in "\"'":
            end = i + 1
            while end < n and text[end] != ch and text[end] != "\n":
                end += 2 if (ch == '"' and text[end] == "\\") else 1
            out.append(text[i:end + 1])
            i = end + 1
            line_has_content = True
        elif ch == "#":
            end = text.find("\n", i)
            end = n if end < 0 else end
            while out and out[-1] in (" ", "\t"):
                out.pop()
            i = end
            if not line_has_content:
                # A comment on a line of its own: drop the line with its newline.
                while out and not out[-1].endswith("\n") and out[-1].strip() == "":
                    out.pop()
                i = end + 1 if end < n else end
        else:
            out.append(ch)
            if ch == "\n":
                line_has_content = False
            elif not ch.isspace():
                line_has_content = True
            i += 1
    result = "".join(out)
    while "\n\n\n" in result:
        result = result.replace("\n\n\n", "\n\n")
    return result.lstrip("\n")


def _escaped(text: str, pos: int) -> bool:
    backslashes = 0
    while pos - 1 - backslashes >= 0 and text[pos - 1 - backslashes] == "\\":
        backslashes += 1
    return backslashes % 2 == 1


def _drop_private_keys(text: str) -> str:
    """Remove ``hidden_checks = ...``, ``reference = ...``, ``solution = ...`` lines of the ``[files]`` table."""
    lines, table = [], ""
    for line in text.splitlines(keepends=True):
        stripped = line.strip()
        if stripped.startswith("["):
            table = stripped.strip("[]").strip()
        key = stripped.split("=", 1)[0].strip() if "=" in stripped else ""
        if table == "files" and key in PRIVATE_FILE_KEYS:
            continue
        if table == "parameters" and key == "module":
            lines.append(PRIVATE_PARAMETERS_LINE)
            continue
        lines.append(line)
    return "".join(lines)


def public_toml(text: str) -> str:
    """The public version of an ``assignment.toml`` (see the module docstring).

    Raises:
        ConfigError: if the file does not parse, or (a bug) the public version reads differently.
    """
    try:
        original = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"assignment.toml does not parse: {exc}") from None
    public = _drop_private_keys(strip_comments(text))
    expected: dict[str, Any] = copy.deepcopy(original)
    files = expected.get("files")
    if isinstance(files, dict):
        for key in PRIVATE_FILE_KEYS:
            files.pop(key, None)
        if not files:
            expected.pop("files")
    parameters = expected.get("parameters")
    if isinstance(parameters, dict) and parameters.pop("module", None) is not None:
        parameters["private"] = True
    try:
        got = tomllib.loads(public)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"the public assignment.toml does not parse ({exc}); release it by hand") from None
    if got.get("files") == {}:
        got.pop("files")
    if got != expected:
        raise ConfigError("the public assignment.toml would read differently from the original; check its "
                          "comments and [files] table")
    return "# The public part of the assignment's configuration: what `rlgrade check` needs.\n" + public
