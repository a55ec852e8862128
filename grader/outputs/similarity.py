"""Code similarity between submissions, the way MOSS finds it: normalised tokens, k-grams, winnowing.

1. **Normalise.** The code students wrote (:func:`solution_code`) is split
   into Python tokens; every identifier becomes ``V``, every literal ``L``,
   keywords and operators stay, comments and whitespace go. Renaming
   variables or rewording comments changes nothing.
2. **Fingerprint.** Each run of ``k`` consecutive tokens (a k-gram) is
   hashed; winnowing keeps the smallest hash of every window of ``w``
   consecutive k-grams (Schleimer, Wilkerson and Aiken, 2003). Any shared
   run of at least ``w + k - 1`` tokens is guaranteed to share a fingerprint.
3. **Ignore what everyone was given.** Fingerprints that occur in the
   template's code are dropped, and so are those shared by more than
   ``max_shared`` submissions (idioms and the lecture's code, as MOSS's ``-m``).
4. **Compare.** An inverted index maps each fingerprint to the submissions
   holding it, so only pairs that share something are ever looked at;
   similarity is the Jaccard index of two submissions' fingerprint sets.

Each :class:`Pair` above the threshold comes with its shared fragments (line
ranges and text on both sides), for a report to show side by side. Results
are deterministic: hashes do not depend on ``PYTHONHASHSEED``.

>>> a = "def f(xs):\\n    total = 0\\n    for x in xs:\\n        total += x * x\\n    return total\\n"
>>> b = "def g(v):\\n    s = 0  # sum\\n    for y in v:\\n        s += y * y\\n    return s\\n"
>>> pairs = find_similar({"ana": a, "ben": b}, "", k=5, w=4)
>>> [(p.a, p.b, p.similarity) for p in pairs]
[('ana', 'ben', 1.0)]
"""

from __future__ import annotations

import io
import keyword
import math
import re
import tokenize
import zlib
from collections import defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import nbformat

from grader.core.errors import NotebookError
from grader.course.notebook import cell_checksum, code_cells, read_notebook

__all__ = [
    "Fragment",
    "Pair",
    "collect_solution_code",
    "find_similar",
    "fingerprints",
    "normalise",
    "solution_code",
]

_MOD = (1 << 61) - 1
_BASE = 1_000_003
_MAGIC_RE = re.compile(r"^\s*[%!]")  # IPython magics and shell escapes are not Python
_SKIP = frozenset({tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT,
                   tokenize.ENCODING, tokenize.ENDMARKER})
_LITERALS = frozenset(t for t in (tokenize.NUMBER, tokenize.STRING, getattr(tokenize, "FSTRING_START", None),
                                  getattr(tokenize, "FSTRING_MIDDLE", None), getattr(tokenize, "FSTRING_END", None))
                      if t is not None)
_MAX_POSITIONS = 4
"""Positions of one fingerprint used per submission when building fragments (repeated code)."""


@dataclass(frozen=True)
class Token:
    """One normalised token and where it came from (1-based lines of the code given)."""

    text: str
    line: int
    end_line: int


@dataclass(frozen=True)
class Fragment:
    """A stretch of code two submissions share."""

    a_lines: tuple[int, int]
    """First and last line (1-based, inclusive) in the first submission's code."""
    b_lines: tuple[int, int]
    a_text: str
    b_text: str
    tokens: int
    """Length of the shared stretch, in normalised tokens (as measured on the first submission)."""


@dataclass(frozen=True)
class Pair:
    """Two submissions whose code is similar; ``a < b``."""

    a: str
    b: str
    similarity: float
    """Jaccard index of the two fingerprint sets, 0 to 1."""
    shared: int
    """Fingerprints the two share."""
    a_coverage: float
    """Share of ``a``'s fingerprints found in ``b`` (1.0: all of ``a`` is in ``b``)."""
    b_coverage: float
    fragments: tuple[Fragment, ...] = field(default=())
    """The shared stretches, longest first."""


@dataclass
class _Doc:
    code: str
    tokens: list[Token]
    prints: dict[int, list[int]]
    """Fingerprint hash to the token positions of its k-grams (winnowed, template ones removed)."""


def normalise(code: str) -> list[Token]:
    """The code as MOSS-style tokens: identifiers ``V``, literals ``L``, comments and layout dropped.

    Code that does not tokenize (a student's syntax error, a magic) is skipped
    from the bad line on, and tokenizing starts again on the next line.

    >>> [t.text for t in normalise("total = total + 1  # add one")]
    ['V', '=', 'V', '+', 'L']
    """
    lines = [("\n" if _MAGIC_RE.match(line) else line) for line in code.splitlines(keepends=True)]
    out: list[Token] = []
    start = 0
    while start < len(lines):
        failed_at = _tokenize_from(lines, start, out)
        if failed_at is None:
            break
        start = max(failed_at, start + 1)
    return out


def _tokenize_from(lines: list[str], start: int, out: list[Token]) -> int | None:
    """Append the tokens of ``lines[start:]``; on a tokenize error return the 0-based line to resume after."""
    readline = io.StringIO("".join(lines[start:])).readline
    last_line = start
    try:
        for tok in tokenize.generate_tokens(readline):
            if tok.type in _SKIP:
                continue
            line, end_line = tok.start[0] + start, tok.end[0] + start
            last_line = end_line
            if tok.type == tokenize.NAME:
                text = tok.string if keyword.iskeyword(tok.string) else "V"
            elif tok.type in _LITERALS:
                if out and out[-1].text == "L" and tok.type != tokenize.STRING:
                    continue  # one f-string is one literal
                text = "L"
            elif tok.type == tokenize.ERRORTOKEN and tok.string.isspace():
                continue
            else:
                text = tok.string
            out.append(Token(text, line, end_line))
    except (tokenize.TokenError, SyntaxError) as exc:
        where = _error_line(exc)
        return start + where if where is not None else last_line
    return None


def _error_line(exc: Exception) -> int | None:
    if isinstance(exc, SyntaxError) and exc.lineno:
        return exc.lineno
    if isinstance(exc, tokenize.TokenError) and len(exc.args) > 1 and isinstance(exc.args[1], tuple):
        return int(exc.args[1][0])
    return None


def fingerprints(tokens: list[Token], k: int, w: int) -> dict[int, list[int]]:
    """Winnowed fingerprints of a token list: hash to the positions of the k-grams it was chosen at.

    Fewer than ``k`` tokens give no fingerprint at all.
    """
    hashes = _kgram_hashes(tokens, k)
    chosen: dict[int, list[int]] = {}
    if not hashes:
        return chosen
    if len(hashes) <= w:
        windows: Iterable[range] = [range(len(hashes))]
    else:
        windows = (range(i, i + w) for i in range(len(hashes) - w + 1))
    last = -1
    for window in windows:
        # The rightmost minimum, so that a window sliding over equal hashes keeps the same choice.
        best = min(window, key=lambda i: (hashes[i], -i))
        if best != last:
            chosen.setdefault(hashes[best], []).append(best)
            last = best
    return chosen


def _kgram_hashes(tokens: list[Token], k: int) -> list[int]:
    if len(tokens) < k:
        return []
    ids = [zlib.crc32(t.text.encode("utf-8")) + 1 for t in tokens]
    top = pow(_BASE, k - 1, _MOD)
    h = 0
    for value in ids[:k]:
        h = (h * _BASE + value) % _MOD
    out = [h]
    for i in range(k, len(ids)):
        h = ((h - ids[i - k] * top) * _BASE + ids[i]) % _MOD
        out.append(h)
    return out


def find_similar(submissions: Mapping[str, str], template_code: str, *, k: int = 25, w: int = 20,
                 threshold: float = 0.5, max_shared: int | None = None, min_shared: int = 3,
                 max_fragments: int = 10) -> list[Pair]:
    """Pairs of submissions whose code is at least ``threshold`` similar, most similar first.

    Args:
        submissions: student id to the code they wrote (:func:`solution_code`).
        template_code: the code every student was given; what it contains is ignored.
        k: tokens per k-gram (noise threshold: shorter matches are never seen).
        w: winnowing window (any match of ``w + k - 1`` tokens or more is found).
        threshold: smallest Jaccard similarity reported.
        max_shared: a fingerprint held by more submissions than this is
            ignored as common code; default ``max(10, 10% of the submissions)``.
        min_shared: fewest shared fingerprints a pair needs, whatever its
            similarity: two nearly empty submissions are not "100% similar".
        max_fragments: shared fragments kept per pair.

    Raises:
        ValueError: ``k`` or ``w`` below 1, or ``threshold`` outside 0..1.
    """
    if k < 1 or w < 1:
        raise ValueError("k and w must be at least 1")
    if not 0.0 <= threshold <= 1.0:
        raise ValueError("threshold must be between 0 and 1")
    common = set(_kgram_hashes(normalise(template_code), k)) if template_code else set()
    docs: dict[str, _Doc] = {}
    for student in sorted(submissions):
        code = submissions[student]
        tokens = normalise(code)
        prints = {h: pos for h, pos in fingerprints(tokens, k, w).items() if h not in common}
        docs[student] = _Doc(code, tokens, prints)
    limit = max_shared if max_shared is not None else max(10, math.ceil(0.1 * len(docs)))

    index: dict[int, list[str]] = defaultdict(list)
    for student, doc in docs.items():
        for h in doc.prints:
            index[h].append(student)
    counts: dict[tuple[str, str], int] = defaultdict(int)
    for holders in index.values():
        if len(holders) < 2 or len(holders) > limit:
            continue
        for i, a in enumerate(holders):
            for b in holders[i + 1:]:
                counts[(a, b)] += 1

    def usable(doc: _Doc) -> set[int]:
        return {h for h in doc.prints if len(index[h]) <= limit}

    sizes = {s: len(usable(d)) for s, d in docs.items()}
    pairs = []
    for (a, b), shared in counts.items():
        if shared < min_shared:
            continue
        union = sizes[a] + sizes[b] - shared
        similarity = shared / union if union else 0.0
        if similarity + 1e-12 < threshold:
            continue
        fragments = _fragments(docs[a], docs[b], k, w, limit, index, max_fragments)
        pairs.append(Pair(a, b, round(similarity, 4), shared, round(shared / sizes[a], 4) if sizes[a] else 0.0,
                          round(shared / sizes[b], 4) if sizes[b] else 0.0, tuple(fragments)))
    pairs.sort(key=lambda p: (-p.similarity, -p.shared, p.a, p.b))
    return pairs


def _fragments(a: _Doc, b: _Doc, k: int, w: int, limit: int, index: Mapping[int, list[str]],
               max_fragments: int) -> list[Fragment]:
    matches = sorted({(pa, pb)
                      for h, positions in a.prints.items() if h in b.prints and len(index[h]) <= limit
                      for pa in positions[:_MAX_POSITIONS] for pb in b.prints[h][:_MAX_POSITIONS]})
    # Chain matches that continue one another on both sides into stretches [a0, a1) x [b0, b1).
    runs: list[list[int]] = []
    for pa, pb in matches:
        for run in reversed(runs[-8:]):
            a0, a1, b0, b1 = run
            if a0 <= pa <= a1 + w and b0 <= pb <= b1 + w and abs((pa - a0) - (pb - b0)) <= w:
                run[1], run[3] = max(a1, pa + k), max(b1, pb + k)
                break
        else:
            runs.append([pa, pa + k, pb, pb + k])
    out = []
    seen = set()
    for a0, a1, b0, b1 in sorted(runs, key=lambda r: (-(r[1] - r[0]), r[0], r[2])):
        a_lines = (a.tokens[a0].line, a.tokens[min(a1, len(a.tokens)) - 1].end_line)
        b_lines = (b.tokens[b0].line, b.tokens[min(b1, len(b.tokens)) - 1].end_line)
        if (a_lines, b_lines) in seen:
            continue
        seen.add((a_lines, b_lines))
        out.append(Fragment(a_lines, b_lines, _lines(a.code, a_lines), _lines(b.code, b_lines), a1 - a0))
        if len(out) >= max_fragments:
            break
    return out


def _lines(code: str, span: tuple[int, int]) -> str:
    lines = code.splitlines()
    return "\n".join(lines[span[0] - 1: span[1]])


# --------------------------------------------------------------------- what the student wrote


def solution_code(nb: Any, template_nb: Any | None) -> str:
    """The code of the cells the student wrote: code cells that are not one of the template's.

    Cells are compared as :func:`grader.course.notebook.cell_checksum` does
    (trailing whitespace and line endings do not count). Each kept cell is
    preceded by a ``# cell N`` comment line, which tokenizing ignores but a
    side-by-side view can show.

    Args:
        nb: the submission (a notebook node or its dict).
        template_nb: the notebook students were given, or ``None``.
    """
    given = {cell_checksum({"cell_type": "code", "source": c.source}) for c in code_cells(_node(template_nb))
             } if template_nb is not None else set()
    parts = []
    for cell in code_cells(_node(nb)):
        if not cell.source.strip() or cell_checksum({"cell_type": "code", "source": cell.source}) in given:
            continue
        parts.append(f"# cell {cell.label}\n{cell.source.rstrip()}\n")
    return "\n".join(parts)


def collect_solution_code(notebooks: Mapping[str, Path], template: Path | None) -> dict[str, str]:
    """Student id to :func:`solution_code` for notebook files; unreadable notebooks are left out.

    Args:
        notebooks: student id to the notebook file that counts.
        template: the assignment's template notebook, if there is one.
    """
    template_nb = None
    if template is not None and Path(template).is_file():
        try:
            template_nb, _ = read_notebook(Path(template))
        except NotebookError:
            template_nb = None
    out = {}
    for student in sorted(notebooks):
        try:
            nb, _ = read_notebook(Path(notebooks[student]))
        except NotebookError:
            continue
        out[student] = solution_code(nb, template_nb)
    return out


def template_code(template: Path | None) -> str:
    """Every code cell of the template notebook, joined (empty when there is none or it is unreadable)."""
    if template is None or not Path(template).is_file():
        return ""
    try:
        nb, _ = read_notebook(Path(template))
    except NotebookError:
        return ""
    return "\n".join(c.source for c in code_cells(nb))


def _node(nb: Any) -> nbformat.NotebookNode:
    if isinstance(nb, nbformat.NotebookNode):
        return nb
    return nbformat.from_dict(nb)
