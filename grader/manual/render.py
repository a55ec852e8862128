"""A student's answer as HTML for the TA's grading page: markdown with maths, code with its outputs.

Everything rendered comes from a hostile student, so this module is strict:

- markdown is parsed by markdown-it (CommonMark, tables) with raw HTML *off*: a
  ``<script>`` or ``<img onerror>`` in the text comes out as text; links to
  ``javascript:``, ``vbscript:``, ``file:`` and ``data:`` (other than images) are
  not made;
- images are shown only from the cell's own attachments or ``data:`` URIs whose
  bytes really are PNG or JPEG; a remote image (which would tell a student's
  server that a TA is reading) becomes its alt text;
- maths between ``$...$`` and ``$$...$$`` (and ``text/latex`` outputs) is turned
  into MathML by latex2mathml, then re-built from an allowlist of MathML
  elements and attributes, since latex2mathml copies ``\\text{...}`` through
  verbatim; maths it cannot parse is shown as code.

The portal's Content-Security-Policy forbids inline scripts as a second line of
defence. Without the ``portal`` extra's ``mdit-py-plugins`` and ``latex2mathml``,
maths stays as LaTeX source text.
"""

from __future__ import annotations

import base64
import binascii
import html
import re
from collections.abc import Mapping, Sequence
from html.parser import HTMLParser
from typing import Any

from markdown_it import MarkdownIt

__all__ = ["math_to_mathml", "render_answer", "render_cell", "render_markdown"]

_CONTROL_RE = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]|[\x00-\x08\x0b-\x1f\x7f]")
_SIGNATURES = {"image/png": b"\x89PNG\r\n\x1a\n", "image/jpeg": b"\xff\xd8\xff"}
_MATHML_TAGS = frozenset(
    "math mrow mi mn mo ms mtext mspace msub msup msubsup munder mover munderover mfrac msqrt mroot mstyle "
    "mpadded mphantom menclose mtable mtr mtd mlabeledtr semantics annotation mmultiscripts mprescripts none "
    "merror".split())
_MATHML_ATTRS = frozenset(
    "display mathvariant stretchy fence separator lspace rspace columnalign rowalign columnspacing rowspacing "
    "columnlines rowlines frame accent accentunder movablelimits form largeop symmetric minsize maxsize width "
    "height depth linethickness scriptlevel displaystyle notation align open close separators".split())
_ATTR_VALUE_RE = re.compile(r"^[A-Za-z0-9 .,:%#+\-]{0,64}$")


def _esc(text: Any) -> str:
    return html.escape(_CONTROL_RE.sub("", str(text)), quote=True)


class _MathMLCleaner(HTMLParser):
    """Re-emit MathML keeping only allowlisted elements and attributes; all text escaped."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.out: list[str] = []
        self.stack: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag not in _MATHML_TAGS:
            return
        kept = "".join(f' {k}="{_esc(v)}"' for k, v in attrs
                       if k in _MATHML_ATTRS and v is not None and _ATTR_VALUE_RE.match(v))
        if tag == "math":
            kept = ' xmlns="http://www.w3.org/1998/Math/MathML"' + kept
        self.out.append(f"<{tag}{kept}>")
        self.stack.append(tag)

    def handle_endtag(self, tag: str) -> None:
        if tag in _MATHML_TAGS and tag in self.stack:
            while self.stack:
                top = self.stack.pop()
                self.out.append(f"</{top}>")
                if top == tag:
                    break

    def handle_data(self, data: str) -> None:
        self.out.append(_esc(data))

    def result(self) -> str:
        return "".join(self.out) + "".join(f"</{t}>" for t in reversed(self.stack))


def math_to_mathml(latex: str, *, display: bool = False) -> str:
    """LaTeX maths as sanitised MathML, or ``<code>`` with the source when it cannot be converted.

    >>> "<script>" in math_to_mathml(r"\\text{<script>x</script>}")
    False
    """
    source = latex.strip()
    fence = "$$" if display else "$"
    fallback = f'<code class="math-source">{_esc(fence + source + fence)}</code>'
    if not source or len(source) > 5000:
        return fallback
    try:
        from latex2mathml.converter import convert  # noqa: PLC0415 - the optional [portal] extra
    except ImportError:
        return fallback
    try:
        raw = convert(source, display="block" if display else "inline")
    except Exception:
        return fallback
    cleaner = _MathMLCleaner()
    cleaner.feed(raw)
    cleaner.close()
    return cleaner.result()


def _markdown() -> MarkdownIt:
    md = MarkdownIt("commonmark", {"html": False, "linkify": False, "typographer": False}).enable(
        ["table", "strikethrough"])
    try:
        from mdit_py_plugins.dollarmath import dollarmath_plugin  # noqa: PLC0415 - the optional [portal] extra
    except ImportError:
        return md
    dollarmath_plugin(md, allow_labels=False, allow_space=True, allow_digits=False, double_inline=True,
                      renderer=lambda text, config: math_to_mathml(text, display=bool(config.get("display_mode"))))
    return md


_MD: MarkdownIt | None = None


def _image_data(mime: str, data: str) -> str | None:
    try:
        raw = base64.b64decode("".join(str(data).split()), validate=True)
    except (binascii.Error, ValueError):
        return None
    if not raw.startswith(_SIGNATURES.get(mime, b"\0\0\0\0")):
        return None
    return f"data:{mime};base64,{base64.b64encode(raw).decode('ascii')}"


def _attachment_src(src: str, attachments: Mapping[str, Mapping[str, str]]) -> str | None:
    if src.startswith("attachment:"):
        bundle = attachments.get(src[len("attachment:"):]) or {}
        for mime in ("image/png", "image/jpeg"):
            if mime in bundle:
                return _image_data(mime, bundle[mime])
        return None
    match = re.match(r"^data:(image/(?:png|jpeg));base64,(.*)$", src, re.S)
    return _image_data(match.group(1), match.group(2)) if match else None


def render_markdown(text: str, attachments: Mapping[str, Mapping[str, str]] | None = None) -> str:
    """A markdown cell's source as safe HTML (see the module docstring).

    >>> render_markdown("**Markov**: <b>x</b> and $\\\\gamma$").count("<b>")
    0
    """
    global _MD  # noqa: PLW0603 - one parser, built on first use (its plugins are optional)
    if _MD is None:
        _MD = _markdown()
    env: dict[str, Any] = {}
    tokens = _MD.parse(_CONTROL_RE.sub("", text), env)
    for token in tokens:
        for child in token.children or []:
            if child.type == "image":
                src = _attachment_src(str(child.attrGet("src") or ""), attachments or {})
                if src is None:
                    child.type = "text"
                    alt = "".join(c.content for c in child.children or []) or "image"
                    child.content = f"[image not shown: {alt}]"
                    child.children = []
                else:
                    child.attrSet("src", src)
            elif child.type == "link_open":
                child.attrSet("rel", "noopener noreferrer nofollow")
    return str(_MD.renderer.render(tokens, _MD.options, env))


def _pre(text: str, css: str = "") -> str:
    cls = f' class="{css}"' if css else ""
    return f"<pre{cls}>{_esc(text)}</pre>"


def _output(out: Mapping[str, Any]) -> str:
    kind = out.get("output_type")
    if kind == "stream":
        return _pre(str(out.get("text", "")), "stderr" if out.get("name") == "stderr" else "stdout")
    if kind == "error":
        lines = [f"{out.get('ename', 'Error')}: {out.get('evalue', '')}", *map(str, out.get("traceback") or [])]
        return _pre("\n".join(lines), "tb")
    data = out.get("data")
    if not isinstance(data, Mapping):
        return ""
    for mime in ("image/png", "image/jpeg"):
        if mime in data:
            src = _image_data(mime, str(data[mime]))
            return f'<img class="output" src="{src}" alt="output image">' if src else \
                '<p class="muted">[an image output that is not valid PNG/JPEG data]</p>'
    if "text/latex" in data:
        latex = str(data["text/latex"]).strip()
        display = latex.startswith("$$")
        return f'<div class="math-output">{math_to_mathml(latex.strip("$"), display=display)}</div>'
    if "text/plain" in data:
        return _pre(str(data["text/plain"]), "result")
    return ""


def render_cell(cell: Mapping[str, Any]) -> str:
    """One answer cell: rendered markdown, or the code and its outputs."""
    kind = cell.get("cell_type")
    source = str(cell.get("source", ""))
    if kind == "markdown":
        body = render_markdown(source, cell.get("attachments") or {}) if source.strip() else \
            '<p class="muted">(empty)</p>'
        return f'<div class="answer-cell markdown">{body}</div>'
    outputs: Sequence[Mapping[str, Any]] = [o for o in cell.get("outputs") or [] if isinstance(o, Mapping)]
    parts = [_pre(source, "code")] + [_output(o) for o in outputs]
    return f'<div class="answer-cell {"code" if kind == "code" else "raw"}">{"".join(parts)}</div>'


def render_answer(answer: Mapping[str, Any] | None) -> str:
    """The whole answer (``{"found", "cells", "notes", ...}`` from the result) as an HTML fragment."""
    if not answer or not answer.get("found"):
        notes = (answer or {}).get("notes") or ["No answer cell was found in this submission."]
        return f'<p class="alert">{_esc(" ".join(map(str, notes)))}</p>'
    parts = [f'<p class="muted small">{_esc(n)}</p>' for n in answer.get("notes") or []]
    if answer.get("blank"):
        parts.append('<p class="alert">This answer looks blank: the cell is empty or still holds the template\'s '
                     "text.</p>")
    parts += [render_cell(c) for c in answer.get("cells") or [] if isinstance(c, Mapping)]
    return "".join(parts)
