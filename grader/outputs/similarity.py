"""Code similarity between submissions, the way MOSS finds it: normalised tokens, k-grams, winnowing.

1. **Normalise.** The code students wrote (:func:`solution_code`) is read
   in a normal form (:func:`grader.core.code_form.simplify`): no-op
   statements (a ``0`` or a string after every statement, ``pass``,
   ``if False:`` blocks, unused locals) are gone, ``x += 1`` reads as
   ``x = x + 1``, and each statement is printed back (canonical parentheses
   and layout) and split into Python tokens; every identifier becomes ``V``,
   every literal ``L``, keywords and operators stay, comments and whitespace
   go. Renaming variables, rewording comments or padding the code changes
   nothing. Code that does not parse is tokenized as it is.
2. **Fingerprint.** Each run of ``k`` consecutive tokens (a k-gram) is
   hashed; winnowing keeps the smallest hash of every window of ``w``
   consecutive k-grams (Schleimer, Wilkerson and Aiken, 2003). Any shared
   run of at least ``w + k - 1`` tokens is guaranteed to share a fingerprint.
3. **Ignore what everyone was given.** Fingerprints that occur in the
   template's code are dropped. For pairs, so are those shared by more than
   ``max_shared`` submissions (idioms and the lecture's code, as MOSS's ``-m``).
4. **Compare.** An inverted index maps each fingerprint to the submissions
   holding it, so only pairs that share something are ever looked at;
   similarity is the Jaccard index of two submissions' fingerprint sets.
5. **Groups.** A source copied by many is in no pair (its fingerprints are
   shared too widely), so :func:`compare` also finds *clusters*: connected
   groups of submissions whose similarity, counting every fingerprint but the
   template's and weighting each by its rarity in the batch, is above the
   threshold, with the stretches of the group's source that most hold.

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

import ast
import copy
import functools
import io
import itertools
import keyword
import math
import re
import tokenize
import zlib
from collections import defaultdict, deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import nbformat
import numpy as np

from grader.core.code_form import simplify
from grader.core.errors import NotebookError
from grader.course.notebook import cell_checksum, code_cells, read_notebook

__all__ = [
    "MIN_CLUSTER",
    "Cluster",
    "Fragment",
    "Pair",
    "SharedCode",
    "Similarity",
    "collect_solution_code",
    "compare",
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
MIN_CLUSTER = 3
"""Fewest submissions a cluster has (two similar submissions are a pair)."""
_CELL_MARK = "# cell "
"""How :func:`solution_code` starts each cell: where a submission that does not parse as a whole is cut."""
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


@dataclass(frozen=True)
class SharedCode:
    """A stretch of a cluster's source that many of its members hold."""

    lines: tuple[int, int]
    """First and last line (1-based, inclusive) in the source's code."""
    text: str
    holders: int
    """Members (the source included) holding all of it."""
    tokens: int
    """Its length, in normalised tokens."""


@dataclass(frozen=True)
class Cluster:
    """Submissions that share one source: each is linked to another by similarity above the threshold."""

    members: tuple[str, ...]
    """Every member, the source included, sorted."""
    source: str
    """The member most similar to the others: the original, or the copy closest to it."""
    similarity: tuple[tuple[str, float], ...]
    """Each other member and its (rarity-weighted Jaccard) similarity to the source, most similar first."""
    shared: tuple[SharedCode, ...] = field(default=())
    """The stretches of the source's code that at least half the members hold, longest first."""


@dataclass(frozen=True)
class Similarity:
    """What :func:`compare` finds."""

    pairs: list[Pair]
    """As :func:`find_similar` gives them."""
    clusters: list[Cluster]
    """Largest first."""


@dataclass
class _Doc:
    code: str
    tokens: list[Token]
    prints: dict[int, list[int]]
    """Fingerprint hash to the token positions of its k-grams (winnowed, template ones removed)."""


def normalise(code: str) -> list[Token]:
    """The code as MOSS-style tokens: identifiers ``V``, literals ``L``, comments and layout dropped.

    Code that parses is read in the normal form of :func:`grader.core.code_form.simplify`: no-op
    statements (``0``, ``pass``, docstrings, ``if False:`` blocks, unused locals) are gone and ``x += 1``
    reads as ``x = x + 1``; each statement is printed back by :func:`ast.unparse` (so parentheses and
    quotes are canonical) and tokenized, and every token keeps the lines of the statement it came from.
    When the whole does not parse, each ``# cell N`` part of :func:`solution_code` is tried on its own;
    a part that does not parse (a magic inside a line, a student's syntax error) is tokenized as it is,
    from the bad line on restarted on the next line, dropping statements that are one name or literal.

    >>> [t.text for t in normalise("total = total + 1  # add one")]
    ['V', '=', 'V', '+', 'L']
    >>> [t.text for t in normalise("total += 1\\n0\\n'padding'")]
    ['V', '=', 'V', '+', 'L']
    """
    lines = [("\n" if _MAGIC_RE.match(line) else line) for line in code.splitlines(keepends=True)]
    whole = _normal_tokens(lines, 0, len(lines))
    if whole is not None:
        return whole
    bounds = sorted({0, len(lines), *(i for i, line in enumerate(lines) if line.startswith(_CELL_MARK))})
    out: list[Token] = []
    for first, stop in itertools.pairwise(bounds):
        part = _normal_tokens(lines, first, stop)
        out += part if part is not None else _raw_tokens(lines[first:stop], first)
    return out


def _normal_tokens(lines: list[str], first: int, stop: int) -> list[Token] | None:
    """Tokens of the normal form of ``lines[first:stop]``, or ``None`` when they do not parse."""
    try:
        tree = ast.parse("".join(lines[first:stop]))
        out: list[Token] = []
        _emit(simplify(tree).body, lines, first, out)
    except (SyntaxError, ValueError, RecursionError, MemoryError):  # ValueError: NUL bytes
        return None
    return out


def _emit(stmts: list[ast.stmt], lines: list[str], offset: int, out: list[Token]) -> None:
    """Append the tokens of ``stmts`` (lines shifted by ``offset``); a compound statement is printed as a shell
    whose bodies are ``pass`` placeholders, each replaced by its body's own tokens (``pass`` if it is empty)."""
    for stmt in stmts:
        start = min([stmt.lineno, *(d.lineno for d in getattr(stmt, "decorator_list", []))]) + offset
        end = (stmt.end_lineno or stmt.lineno) + offset
        if not isinstance(getattr(stmt, "body", None), list):
            out += [Token(text, start, end) for text in _simple(stmt, lines, offset)]
            continue
        shell, bodies = _shell(stmt)
        line, following = start, 0
        for text in _surface(ast.unparse(shell)):
            if text == "pass":  # a placeholder: no `pass` is left in a simplified tree's non-empty bodies
                body = bodies[following] if following < len(bodies) else []
                following += 1
                if body:
                    _emit(body, lines, offset, out)
                    line = min(end, (body[-1].end_lineno or body[-1].lineno) + offset + 1)
                else:
                    out.append(Token("pass", line, line))
                continue
            upcoming = bodies[following] if following < len(bodies) else []
            last = max(line, upcoming[0].lineno + offset - 1) if upcoming else line
            out.append(Token(text, line, min(last, end)))


def _simple(stmt: ast.stmt, lines: list[str], offset: int) -> tuple[str, ...]:
    """The tokens of a simple statement: those of its printed form, looked up by its source text when it
    holds one line. A simple statement's normal form depends on its text alone (whether it is dropped as
    padding is decided before), and printing is most of the cost of normalising."""
    if stmt.lineno == stmt.end_lineno and stmt.end_col_offset is not None:
        line = lines[offset + stmt.lineno - 1]
        if line.isascii():  # column offsets count UTF-8 bytes
            return _printed(line[stmt.col_offset:stmt.end_col_offset], stmt)
    return _surface(ast.unparse(stmt))


_PRINTED: dict[str, tuple[str, ...]] = {}
_PRINTED_MAX = 1 << 16


def _printed(text: str, stmt: ast.stmt) -> tuple[str, ...]:
    found = _PRINTED.get(text)
    if found is None:
        if len(_PRINTED) >= _PRINTED_MAX:
            _PRINTED.clear()  # bounded: a batch's repeated lines are found again soon enough
        found = _PRINTED[text] = _surface(ast.unparse(stmt))
    return found


def _shell(stmt: ast.stmt) -> tuple[ast.stmt, list[list[ast.stmt]]]:
    """A shallow copy of a compound statement with every body ``[pass]``, and the bodies in printing order."""
    bodies: list[list[ast.stmt]] = []

    def emptied(node: ast.AST) -> ast.AST:
        shell = copy.copy(node)
        for name, value in ast.iter_fields(node):
            if name in ("body", "orelse", "finalbody") and isinstance(value, list) and (value or name == "body"):
                bodies.append(value)
                setattr(shell, name, [ast.Pass()])
            elif name in ("handlers", "cases") and isinstance(value, list):
                setattr(shell, name, [emptied(part) for part in value])
        return shell

    shell = emptied(stmt)
    return shell if isinstance(shell, ast.stmt) else stmt, bodies


@functools.lru_cache(maxsize=1 << 16)
def _surface(text: str) -> tuple[str, ...]:
    """The normalised tokens of printed code (which always tokenizes); cached, lines repeat."""
    out: list[str] = []
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        normal = _normal(tok, out[-1] if out else None)
        if normal is not None:
            out.append(normal)
    return tuple(out)


def _normal(tok: tokenize.TokenInfo, previous: str | None) -> str | None:
    """The normalised text of one token, or ``None`` for one that does not count."""
    if tok.type in _SKIP:
        return None
    if tok.type == tokenize.NAME:
        return tok.string if keyword.iskeyword(tok.string) else "V"
    if tok.type in _LITERALS:
        if previous == "L" and tok.type != tokenize.STRING:
            return None  # one f-string is one literal
        return "L"
    if tok.type == tokenize.ERRORTOKEN and tok.string.isspace():
        return None
    return tok.string


def _raw_tokens(lines: list[str], offset: int) -> list[Token]:
    """The token stream of code that does not parse, lines shifted by ``offset``."""
    out: list[Token] = []
    start = 0
    while start < len(lines):
        failed_at = _tokenize_from(lines, start, offset, out)
        if failed_at is None:
            break
        start = max(failed_at, start + 1)
    return out


def _tokenize_from(lines: list[str], start: int, offset: int, out: list[Token]) -> int | None:
    """Append the tokens of ``lines[start:]``; on a tokenize error return the 0-based line to resume after.

    A simple statement that is one name, one literal or ``pass`` is dropped: padding, as in the normal form.
    """
    readline = io.StringIO("".join(lines[start:])).readline
    last_line = start
    statement = len(out)
    try:
        for tok in tokenize.generate_tokens(readline):
            if tok.type == tokenize.NEWLINE or (tok.type == tokenize.OP and tok.string == ";"):
                if len(out) - statement == 1 and out[-1].text in ("V", "L", "pass"):
                    del out[-1]
                statement = len(out)
                continue
            normal = _normal(tok, out[-1].text if len(out) > statement else None)
            if normal is None:
                continue
            line, end_line = tok.start[0] + start + offset, tok.end[0] + start + offset
            last_line = tok.end[0] + start
            out.append(Token(normal, line, end_line))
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
    span = min(w, len(hashes))
    # The rightmost minimum of every window of `span` k-grams, found with a queue of candidates in one pass:
    # the queue holds positions whose hashes strictly increase, so its head is the window's minimum, and an
    # equal hash arriving later evicts the earlier one (the rightmost wins, so that a window sliding over equal
    # hashes keeps the same choice).
    queue: deque[int] = deque()
    last = -1
    for i, h in enumerate(hashes):
        while queue and hashes[queue[-1]] >= h:
            queue.pop()
        queue.append(i)
        if queue[0] <= i - span:
            queue.popleft()
        if i >= span - 1 and queue[0] != last:
            last = queue[0]
            chosen.setdefault(hashes[last], []).append(last)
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

    Code shared by more than ``max_shared`` submissions does not count for pairs; a group that large
    copying one source is found by :func:`compare` as a :class:`Cluster`.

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
    return _Analysis(submissions, template_code, k=k, w=w, max_shared=max_shared).pairs(
        threshold, min_shared, max_fragments)


def compare(submissions: Mapping[str, str], template_code: str, *, k: int = 25, w: int = 20,
            threshold: float = 0.5, max_shared: int | None = None, min_shared: int = 3,
            max_fragments: int = 10, min_cluster: int = MIN_CLUSTER) -> Similarity:
    """The pairs of :func:`find_similar` and the clusters: groups of submissions that share one source.

    Pairs leave out code shared by more than ``max_shared`` submissions (idioms, the lecture's code),
    so a source copied by many would be in no pair. Clusters count every fingerprint but the template's,
    each weighted by how rare it is in the batch (``1 + ln((1 + n) / (1 + holders))``, as an inverse
    document frequency), so that code everybody writes weighs little and an honest class, sharing
    idioms, forms no cluster. Two submissions are linked when this weighted Jaccard similarity is at
    least ``threshold`` and they share at least ``min_shared`` fingerprints; a cluster is a connected
    group of at least ``min_cluster`` linked submissions. The cost stays that of the pairs plus one
    product of a submissions x widely-shared-fingerprints matrix with itself, done in row blocks.

    Args:
        min_cluster: fewest members a cluster needs (two are a pair).
        (the others): as for :func:`find_similar`.

    Raises:
        ValueError: ``k`` or ``w`` below 1, ``threshold`` outside 0..1, ``min_cluster`` below 3.
    """
    if min_cluster < 3:
        raise ValueError("a cluster needs at least 3 members (two similar submissions are a pair)")
    analysis = _Analysis(submissions, template_code, k=k, w=w, max_shared=max_shared)
    pairs = analysis.pairs(threshold, min_shared, max_fragments)
    return Similarity(pairs, analysis.clusters(threshold, min_shared, min_cluster, max_fragments))


class _Analysis:
    """The fingerprints of a batch and their inverted index, computed once for pairs and clusters."""

    def __init__(self, submissions: Mapping[str, str], template_code: str, *, k: int, w: int,
                 max_shared: int | None) -> None:
        if k < 1 or w < 1:
            raise ValueError("k and w must be at least 1")
        self.k, self.w = k, w
        common = set(_kgram_hashes(normalise(template_code), k)) if template_code else set()
        self.docs: dict[str, _Doc] = {}
        for student in sorted(submissions):
            code = submissions[student]
            tokens = normalise(code)
            prints = {h: pos for h, pos in fingerprints(tokens, k, w).items() if h not in common}
            self.docs[student] = _Doc(code, tokens, prints)
        self.limit = max_shared if max_shared is not None else max(10, math.ceil(0.1 * len(self.docs)))
        self.index: dict[int, list[str]] = defaultdict(list)
        for student, doc in self.docs.items():
            for h in doc.prints:
                self.index[h].append(student)

    def pairs(self, threshold: float, min_shared: int, max_fragments: int) -> list[Pair]:
        """The pairs above ``threshold`` over fingerprints held by at most ``limit`` submissions."""
        if not 0.0 <= threshold <= 1.0:
            raise ValueError("threshold must be between 0 and 1")
        limit, index, docs = self.limit, self.index, self.docs
        counts: dict[tuple[str, str], int] = defaultdict(int)
        for holders in index.values():
            if len(holders) < 2 or len(holders) > limit:
                continue
            for i, a in enumerate(holders):
                for b in holders[i + 1:]:
                    counts[(a, b)] += 1
        sizes = {s: sum(1 for h in d.prints if len(index[h]) <= limit) for s, d in docs.items()}
        pairs = []
        for (a, b), shared in counts.items():
            if shared < min_shared:
                continue
            union = sizes[a] + sizes[b] - shared
            similarity = shared / union if union else 0.0
            if similarity + 1e-12 < threshold:
                continue
            fragments = _fragments(docs[a], docs[b], self.k, self.w, limit, index, max_fragments)
            pairs.append(Pair(a, b, round(similarity, 4), shared, round(shared / sizes[a], 4) if sizes[a] else 0.0,
                              round(shared / sizes[b], 4) if sizes[b] else 0.0, tuple(fragments)))
        pairs.sort(key=lambda p: (-p.similarity, -p.shared, p.a, p.b))
        return pairs

    def clusters(self, threshold: float, min_shared: int, min_cluster: int, max_fragments: int) -> list[Cluster]:
        """Connected groups of at least ``min_cluster`` submissions linked by weighted similarity."""
        names = list(self.docs)
        n = len(names)
        if n < min_cluster:
            return []
        at = {s: i for i, s in enumerate(names)}
        weight = {h: 1.0 + math.log((1 + n) / (1 + len(holders))) for h, holders in self.index.items()}
        sizes = np.array([math.fsum(weight[h] for h in self.docs[s].prints) for s in names])
        # Fingerprints held by few are counted pair by pair (as for pairs); those held by many, which would
        # make that quadratic, through a dense matrix product (their number is at most the postings / `wide`).
        wide = max(self.limit, 10, math.ceil(0.1 * n))
        sparse: dict[tuple[int, int], list[float]] = {}
        dense: list[int] = []
        for h, holders in self.index.items():
            if len(holders) > wide:
                dense.append(h)
                continue
            if len(holders) < 2:
                continue
            ids, wt = [at[s] for s in holders], weight[h]
            for i, a in enumerate(ids):
                for b in ids[i + 1:]:
                    entry = sparse.get((a, b))
                    if entry is None:
                        sparse[(a, b)] = [wt, 1.0]
                    else:
                        entry[0] += wt
                        entry[1] += 1.0
        dense.sort()
        held = np.zeros((n, len(dense)))
        for col, h in enumerate(dense):
            held[[at[s] for s in self.index[h]], col] = 1.0
        weighted = held * np.array([weight[h] for h in dense])
        keys = sorted(sparse)
        rows = np.array([a for a, _ in keys], dtype=np.int64)
        cols = np.array([b for _, b in keys], dtype=np.int64)
        extra = np.array([sparse[key] for key in keys]).reshape(-1, 2)
        links: dict[tuple[int, int], float] = {}
        block = 256
        for r0 in range(0, n, block):
            r1 = min(n, r0 + block)
            shared_w = weighted[r0:r1] @ held.T
            shared_n = held[r0:r1] @ held.T
            lo, hi = np.searchsorted(rows, r0), np.searchsorted(rows, r1)
            np.add.at(shared_w, (rows[lo:hi] - r0, cols[lo:hi]), extra[lo:hi, 0])
            np.add.at(shared_n, (rows[lo:hi] - r0, cols[lo:hi]), extra[lo:hi, 1])
            union = sizes[r0:r1, None] + sizes[None, :] - shared_w
            with np.errstate(divide="ignore", invalid="ignore"):
                similar = np.where(union > 0, shared_w / union, 0.0)
            above = (similar + 1e-12 >= threshold) & (shared_n >= min_shared)
            above &= np.arange(n)[None, :] > np.arange(r0, r1)[:, None]
            for a, b in zip(*np.nonzero(above), strict=True):
                links[(int(a) + r0, int(b))] = float(similar[a, b])
        return self._groups(names, links, weight, min_cluster, max_fragments)

    def _groups(self, names: list[str], links: Mapping[tuple[int, int], float], weight: Mapping[int, float],
                min_cluster: int, max_fragments: int) -> list[Cluster]:
        parent = list(range(len(names)))

        def root(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for a, b in links:
            ra, rb = root(a), root(b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
        groups: dict[int, list[int]] = defaultdict(list)
        for i in range(len(names)):
            groups[root(i)].append(i)
        score = [0.0] * len(names)
        for (a, b), value in links.items():
            score[a] += value
            score[b] += value
        out = []
        for members in groups.values():
            if len(members) < min_cluster:
                continue
            # The source: the member closest to all the others (the original, or the copy nearest to it).
            source = min(members, key=lambda i: (-round(score[i], 9), names[i]))
            near = []
            for i in members:
                if i == source:
                    continue
                linked = links.get((min(i, source), max(i, source)))
                value = linked if linked is not None else self._similar(names[i], names[source], weight)
                near.append((names[i], round(value, 4)))
            near.sort(key=lambda item: (-item[1], item[0]))
            member_names = tuple(sorted(names[i] for i in members))
            out.append(Cluster(member_names, names[source], tuple(near),
                               tuple(self._shared(names[source], set(member_names), max_fragments))))
        out.sort(key=lambda c: (-len(c.members), c.source))
        return out

    def _similar(self, a: str, b: str, weight: Mapping[int, float]) -> float:
        """Weighted Jaccard similarity of two submissions (for members linked through others)."""
        pa, pb = self.docs[a].prints.keys(), self.docs[b].prints.keys()
        shared = math.fsum(weight[h] for h in pa & pb)
        union = math.fsum(weight[h] for h in pa | pb)
        return shared / union if union else 0.0

    def _shared(self, source: str, members: set[str], max_fragments: int) -> list[SharedCode]:
        """The stretches of the source's code held by at least half the cluster (longest first)."""
        doc = self.docs[source]
        need = max(2, math.ceil(len(members) / 2))
        spans: list[tuple[int, int, int]] = []
        for h, positions in doc.prints.items():
            holders = sum(1 for s in self.index[h] if s in members)
            if holders >= need:
                spans += [(p, p + self.k, holders) for p in positions[:_MAX_POSITIONS]]
        runs: list[list[int]] = []
        for start, stop, holders in sorted(spans):
            if runs and start <= runs[-1][1] + self.w:
                runs[-1][1] = max(runs[-1][1], stop)
                runs[-1][2] = min(runs[-1][2], holders)
            else:
                runs.append([start, stop, holders])
        out = []
        for start, stop, holders in sorted(runs, key=lambda r: (-(r[1] - r[0]), r[0]))[:max_fragments]:
            lines = (doc.tokens[start].line, doc.tokens[min(stop, len(doc.tokens)) - 1].end_line)
            out.append(SharedCode(lines, _lines(doc.code, lines), holders, stop - start))
        return out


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
