"""The small subset of YAML that Gradescope's ``submission_metadata.yml`` uses, parsed without a YAML library.

Block mappings and sequences, plain, single- and double-quoted scalars, ``:symbol:`` keys, comments; nothing
that could run code or expand (no tags, anchors or aliases).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["parse_yaml_subset"]


def parse_yaml_subset(text: str) -> Any:
    """Parse the YAML that Gradescope writes, without a YAML library.

    Supported: block mappings and sequences by indentation, ``- key: value``
    items, plain, single- and double-quoted scalars (also spanning lines),
    ``|`` and ``>`` block scalars, comments, ``---``. Tags (``!ruby/object``)
    and anchors are dropped and aliases read as ``None``; every scalar stays a
    string (``[]`` and ``{}`` become empty containers). Nothing is ever
    evaluated or constructed, so a hostile file can at worst be misread.

    Raises:
        ValueError: the text is not YAML of this shape.

    >>> parse_yaml_subset("submission_1:\\n  :submitters:\\n  - :name: Ana\\n    :sid: '42'\\n")
    {'submission_1': {':submitters': [{':name': 'Ana', ':sid': '42'}]}}
    """
    lines = []
    for number, raw in enumerate(text.replace("\r\n", "\n").replace("\r", "\n").split("\n"), start=1):
        if raw.strip() in ("---", "...") or raw.startswith("%"):
            continue
        stripped = raw.lstrip(" \t")
        if not stripped or stripped.startswith("#"):
            continue
        if "\t" in raw[: len(raw) - len(stripped)]:
            raise ValueError(f"line {number}: tabs cannot indent YAML")
        lines.append(_Line(len(raw) - len(stripped), stripped.rstrip(), number))
    if not lines:
        return None
    parser = _YamlParser(lines)
    value = parser.block(lines[0].indent)
    if parser.i < len(lines):
        raise ValueError(f"line {lines[parser.i].number}: unexpected indentation")
    return value


@dataclass(frozen=True)
class _Line:
    indent: int
    text: str
    number: int


class _YamlParser:
    def __init__(self, lines: list[_Line]) -> None:
        self.lines = lines
        self.i = 0

    def peek(self) -> _Line | None:
        return self.lines[self.i] if self.i < len(self.lines) else None

    def block(self, indent: int) -> Any:
        line = self.peek()
        if line is None:
            return None
        if _is_item(line.text):
            return self.sequence(line.indent)
        if _split_key(line.text) is not None:
            return self.mapping(line.indent)
        self.i += 1
        return self.continued(_scalar_start(line.text), line.indent - 1, line)

    def mapping(self, indent: int) -> dict[str, Any]:
        out: dict[str, Any] = {}
        while (line := self.peek()) is not None and line.indent == indent and not _is_item(line.text):
            split = _split_key(line.text)
            if split is None:
                raise ValueError(f"line {line.number}: expected 'key: value'")
            key, rest = split
            self.i += 1
            out[key] = self.value(rest, indent, line)
        return out

    def sequence(self, indent: int) -> list[Any]:
        out: list[Any] = []
        while (line := self.peek()) is not None and line.indent == indent and _is_item(line.text):
            rest = line.text[1:].lstrip(" ")
            self.i += 1
            if not rest:
                nxt = self.peek()
                out.append(self.block(nxt.indent) if nxt is not None and nxt.indent > indent else None)
            elif _is_item(rest) or (_split_key(_strip_props(rest)) is not None and not rest.startswith(("'", '"'))):
                # "- key: value" (or "- - item"): a block whose lines up with what follows the dash.
                inner = indent + (len(line.text) - len(rest))
                self.lines[self.i - 1] = _Line(inner, rest, line.number)
                self.i -= 1
                out.append(self.sequence(inner) if _is_item(rest) else self.mapping(inner))
            else:
                out.append(self.value_inline(rest, indent, line))
        return out

    def value(self, rest: str, indent: int, line: _Line) -> Any:
        rest = _strip_props(rest)
        nxt = self.peek()
        if not rest:
            if nxt is not None and nxt.indent > indent:
                return self.block(nxt.indent)
            if nxt is not None and nxt.indent == indent and _is_item(nxt.text):
                return self.sequence(indent)  # "key:\n- item" at the key's own indentation
            return None
        return self.value_inline(rest, indent, line)

    def value_inline(self, rest: str, indent: int, line: _Line) -> Any:
        rest = _strip_props(rest)
        if rest[:1] in ("|", ">"):
            return self.block_scalar(rest[0], indent)
        return self.continued(_scalar_start(rest), indent, line)

    def continued(self, start: tuple[str, str | None], indent: int, line: _Line) -> Any:
        """A scalar that may go on over the following, deeper indented lines."""
        text, open_quote = start
        if open_quote is None and text[:1] in ("'", '"'):
            while (nxt := self.peek()) is not None and nxt.indent > indent:
                self.i += 1  # nothing may follow a closed quoted scalar: skip what does
            return _unquote(text[: _closing_index(text, text[0]) + 1])
        parts = [text]
        while (nxt := self.peek()) is not None and nxt.indent > indent:
            self.i += 1
            if open_quote is None and text.startswith(("[", "{")):
                continue  # the rest of a flow collection: not needed, skipped
            parts.append(nxt.text)
            if open_quote is not None and _closes(nxt.text, open_quote):
                break
        if open_quote is not None:
            joined = " ".join(parts)
            end = _closing_index(joined, open_quote)
            if end < 0:
                raise ValueError(f"line {line.number}: unterminated quoted string")
            return _unquote(joined[: end + 1])
        value = " ".join(p.strip() for p in parts)
        if value in ("[]", "{}"):
            return [] if value == "[]" else {}
        if value.startswith("*"):
            return None
        return _strip_comment(value)

    def block_scalar(self, style: str, indent: int) -> str:
        parts = []
        while (nxt := self.peek()) is not None and nxt.indent > indent:
            self.i += 1
            parts.append(nxt.text)
        return ("\n" if style == "|" else " ").join(parts)


def _is_item(text: str) -> bool:
    return text == "-" or text.startswith("- ")


def _split_key(text: str) -> tuple[str, str] | None:
    if text.startswith(("'", '"')):
        end = _closing_index(text, text[0])
        if end < 0 or not text[end + 1:].startswith(":") or text[end + 2:end + 3] not in ("", " "):
            return None
        return _unquote(text[: end + 1]), text[end + 2:].strip()
    # Skip a leading ':' (Ruby symbol keys such as ":sid: 42").
    for index in range(1, len(text)):
        if text[index] == ":" and (index + 1 == len(text) or text[index + 1] == " "):
            key = text[:index].strip()
            if key.startswith(("[", "{", "- ")):
                return None
            return key, text[index + 1:].strip()
    return None


def _strip_props(text: str) -> str:
    """Drop leading tags (``!ruby/hash:Foo``) and anchors (``&id1``)."""
    text = text.strip()
    while text[:1] in ("!", "&"):
        _, _, text = text.partition(" ")
        text = text.strip()
    return text


def _scalar_start(text: str) -> tuple[str, str | None]:
    text = _strip_props(text)
    if text[:1] in ("'", '"') and _closing_index(text, text[0]) < 0:
        return text, text[0]
    return text, None


def _closes(text: str, quote: str) -> bool:
    return _closing_index(quote + " " + text, quote) >= 0


def _closing_index(text: str, quote: str) -> int:
    i = 1
    while i < len(text):
        ch = text[i]
        if quote == '"' and ch == "\\":
            i += 2
            continue
        if ch == quote:
            if quote == "'" and text[i + 1:i + 2] == "'":
                i += 2
                continue
            return i
        i += 1
    return -1


def _unquote(text: str) -> str:
    if text[0] == "'":
        return text[1:-1].replace("''", "'")
    body = text[1:-1]
    escapes = {"n": "\n", "t": "\t", "r": "\r", '"': '"', "\\": "\\", "/": "/", "0": "\0", " ": " ", "e": "\x1b"}
    out = []
    i = 0
    while i < len(body):
        ch = body[i]
        if ch == "\\" and i + 1 < len(body):
            nxt = body[i + 1]
            if nxt in ("x", "u", "U"):
                width = {"x": 2, "u": 4, "U": 8}[nxt]
                digits = body[i + 2:i + 2 + width]
                try:
                    out.append(chr(int(digits, 16)))
                    i += 2 + width
                    continue
                except ValueError:
                    pass
            out.append(escapes.get(nxt, nxt))
            i += 2
            continue
        out.append(ch)
        i += 1
    return "".join(out)


def _strip_comment(value: str) -> str:
    index = value.find(" #")
    return value[:index].rstrip() if index >= 0 else value
