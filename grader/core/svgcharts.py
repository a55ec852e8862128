"""Small charts as SVG, for pages that must not run or fetch anything.

The class report (:mod:`grader.outputs.report`) draws a score histogram and a pass rate per check. They used to
be matplotlib PNGs; importing matplotlib and rasterising two figures cost about 0.8 s of every
``rlgrade grade`` on 2 cores (a third of a 20-submission batch), so they are written here as SVG
text instead: no dependency, a few milliseconds, sharp at any zoom, and the same bytes for the same
data on every machine. The learning curves of RL checks (:func:`line_chart`) are drawn here for the same
reason: as matplotlib PNGs they cost 0.8 s for a grader's first curve and 0.12 s for each further one,
about 6 per a2 submission. Every label goes through :func:`html.escape` (check names come from the
assignment, but a chart must never be the one place that trusts its input). The markup holds only
shapes and text: no scripts, links, external references or ``foreignObject``.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["Series", "histogram", "horizontal_bars", "line_chart"]

_FONT = 'font-family="system-ui, -apple-system, Segoe UI, sans-serif" font-size="12"'
_AXIS = "#57606a"


def _fmt(x: float) -> str:
    """A coordinate or a tick label: at most two decimals, no trailing zeros, never ``-0``."""
    text = f"{x:.2f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def _nice_step(span: float, most: int) -> float:
    """A tick step of 1, 2 or 5 times a power of ten giving at most ``most`` intervals over ``span``."""
    if span <= 0:
        return 1.0
    raw = span / most
    power = 10.0 ** math.floor(math.log10(raw))
    for factor in (1.0, 2.0, 5.0, 10.0):
        if factor * power >= raw:
            return factor * power
    return 10.0 * power


def _ticks(low: float, high: float, most: int, *, integer: bool = False) -> list[float]:
    step = _nice_step(high - low, most)
    if integer:
        step = max(1.0, math.ceil(step))
    first = math.ceil(low / step - 1e-9) * step
    out = []
    k = 0
    while first + k * step <= high + 1e-9:
        out.append(round(first + k * step, 10))
        k += 1
    return out


def _svg(width: int, height: int, label: str, body: list[str]) -> str:
    alt = html.escape(label)
    return (f'<figure><svg xmlns="http://www.w3.org/2000/svg" role="img" aria-label="{alt}" '
            f'viewBox="0 0 {width} {height}" width="{width}" height="{height}" {_FONT}>'
            f"<title>{alt}</title>{''.join(body)}</svg></figure>")


def histogram(counts: Sequence[int], edges: Sequence[float], *, label: str, xlabel: str, ylabel: str,
              color: str = "#1a7f37", integral: bool = False) -> str:
    """Bars of ``counts`` between consecutive ``edges``; ``integral``: one labelled tick per whole score."""
    width, height = 700, 280
    left, right, top, bottom = 56, 16, 12, 46
    plot_w, plot_h = width - left - right, height - top - bottom
    x0, x1 = float(edges[0]), float(edges[-1])
    y_ticks = _ticks(0.0, max(max(counts, default=0), 1), 5, integer=True)
    y_top = y_ticks[-1]

    def sx(x: float) -> float:
        return left + (x - x0) / (x1 - x0) * plot_w if x1 > x0 else left

    def sy(y: float) -> float:
        return top + plot_h - y / y_top * plot_h

    body = []
    for y in y_ticks:
        body.append(f'<line x1="{left}" x2="{left + plot_w}" y1="{_fmt(sy(y))}" y2="{_fmt(sy(y))}" '
                    f'stroke="#d0d7de" stroke-width="{1 if y == 0 else 0.5}"/>'
                    f'<text x="{left - 6}" y="{_fmt(sy(y) + 4)}" text-anchor="end" fill="{_AXIS}">{_fmt(y)}</text>')
    for n, a, b in zip(counts, edges[:-1], edges[1:], strict=True):
        if n:
            body.append(f'<rect x="{_fmt(sx(a))}" y="{_fmt(sy(n))}" width="{_fmt(sx(b) - sx(a))}" '
                        f'height="{_fmt(sy(0) - sy(n))}" fill="{color}" stroke="white"><title>{n} with '
                        f"{html.escape(xlabel)} {_fmt(a)} to {_fmt(b)}</title></rect>")
    if integral:
        x_ticks = _ticks(x0 + 0.5, x1 - 0.5, 10, integer=True)
    else:
        x_ticks = [float(e) for e in edges]
    for x in x_ticks:
        body.append(f'<line x1="{_fmt(sx(x))}" x2="{_fmt(sx(x))}" y1="{top + plot_h}" y2="{top + plot_h + 4}" '
                    f'stroke="{_AXIS}"/><text x="{_fmt(sx(x))}" y="{top + plot_h + 17}" text-anchor="middle" '
                    f'fill="{_AXIS}">{_fmt(x)}</text>')
    body.append(f'<text x="{left + plot_w / 2:.0f}" y="{height - 6}" text-anchor="middle">{html.escape(xlabel)}</text>'
                f'<text transform="translate(14 {top + plot_h / 2:.0f}) rotate(-90)" text-anchor="middle">'
                f"{html.escape(ylabel)}</text>")
    return _svg(width, height, label, body)


def horizontal_bars(names: Sequence[str], percents: Sequence[float], *, label: str, xlabel: str,
                    color: str = "#0969da") -> str:
    """One bar per name, 0 to 100 %, names on the left, in the order given (first at the top)."""
    row = 24
    longest = max((len(n) for n in names), default=4)
    left = min(16 + 7 * longest, 320)
    width = max(700, left + 360)
    top, bottom, right = 8, 46, 24
    plot_w = width - left - right
    height = top + row * len(names) + bottom

    def sx(p: float) -> float:
        return left + max(0.0, min(100.0, p)) / 100.0 * plot_w

    body = []
    for tick in range(0, 101, 20):
        body.append(f'<line x1="{_fmt(sx(tick))}" x2="{_fmt(sx(tick))}" y1="{top}" y2="{top + row * len(names)}" '
                    f'stroke="#d0d7de" stroke-width="0.5"/><text x="{_fmt(sx(tick))}" '
                    f'y="{top + row * len(names) + 17}" text-anchor="middle" fill="{_AXIS}">{tick}</text>')
    for i, (name, p) in enumerate(zip(names, percents, strict=True)):
        y = top + i * row
        shown = name if len(name) <= 44 else name[:43] + "…"
        body.append(f'<text x="{left - 8}" y="{y + row / 2 + 4:.0f}" text-anchor="end">{html.escape(shown)}</text>'
                    f'<rect x="{left}" y="{y + 4}" width="{_fmt(sx(p) - left)}" height="{row - 8}" fill="{color}">'
                    f"<title>{html.escape(name)}: {_fmt(p)}%</title></rect>")
    body.append(f'<line x1="{left}" x2="{left}" y1="{top}" y2="{top + row * len(names)}" stroke="{_AXIS}"/>'
                f'<text x="{left + plot_w / 2:.0f}" y="{height - 6}" text-anchor="middle">{html.escape(xlabel)}</text>')
    return _svg(width, height, label, body)


@dataclass(frozen=True)
class Series:
    """One line of a :func:`line_chart`: ``y[i]`` drawn at ``x[i]``."""

    label: str
    x: Sequence[float]
    y: Sequence[float]
    color: str = "#0969da"
    width: float = 1.5
    opacity: float = 1.0


_PLOT_POINTS = 1200
"""More points than this are thinned to each pixel column's first, lowest, highest and last value."""


def _thin(points: list[tuple[float, float]], columns: int) -> list[tuple[float, float]]:
    """At most four points per column, in order, keeping every column's range: the line looks the same."""
    if len(points) <= _PLOT_POINTS:
        return points
    x0, x1 = points[0][0], points[-1][0]
    buckets: dict[int, list[tuple[float, float]]] = {}
    for p in points:
        buckets.setdefault(int((p[0] - x0) / (x1 - x0 or 1.0) * (columns - 1)), []).append(p)
    out: list[tuple[float, float]] = []
    for group in buckets.values():
        keep = {0, len(group) - 1, min(range(len(group)), key=lambda i: group[i][1]),
                max(range(len(group)), key=lambda i: group[i][1])}
        out.extend(group[i] for i in sorted(keep))
    return out


def line_chart(series: Sequence[Series], *, title: str, xlabel: str, ylabel: str,
               hlines: Sequence[float] = (), hline_label: str = "threshold", vline: float | None = None,
               vline_label: str = "") -> str:
    """A standalone SVG document: lines over a grid, dashed red ``hlines``, a dotted green ``vline``.

    Non-finite values are left out of the lines (a gap, not a crash). The document is meant for an
    ``<img src="data:image/svg+xml;base64,...">``, where a browser runs nothing and fetches nothing.
    """
    width, height = 640, 340
    left, right, top, bottom = 60, 16, 52, 44
    plot_w, plot_h = width - left - right, height - top - bottom
    lines = [[(float(a), float(b)) for a, b in zip(s.x, s.y, strict=True) if math.isfinite(a) and math.isfinite(b)]
             for s in series]
    xs = [p[0] for line in lines for p in line] + ([float(vline)] if vline is not None else [])
    ys = [p[1] for line in lines for p in line] + [float(h) for h in hlines if math.isfinite(h)]
    x0, x1 = (min(xs), max(xs)) if xs else (0.0, 1.0)
    y0, y1 = (min(ys), max(ys)) if ys else (0.0, 1.0)
    if x1 <= x0:
        x0, x1 = x0 - 0.5, x1 + 0.5
    pad = (y1 - y0) * 0.05 or max(abs(y0) * 0.1, 1.0)
    y_ticks = _ticks(y0 - pad, y1 + pad, 6)
    y0, y1 = min(y0 - pad, y_ticks[0]), max(y1 + pad, y_ticks[-1])

    def sx(x: float) -> float:
        return left + (x - x0) / (x1 - x0) * plot_w

    def sy(y: float) -> float:
        return top + plot_h - (y - y0) / (y1 - y0) * plot_h

    body = [f'<rect x="0" y="0" width="{width}" height="{height}" fill="white"/>',
            f'<text x="{width / 2:.0f}" y="18" text-anchor="middle" font-size="13">{html.escape(title)}</text>']
    for y in y_ticks:
        body.append(f'<line x1="{left}" x2="{left + plot_w}" y1="{_fmt(sy(y))}" y2="{_fmt(sy(y))}" '
                    f'stroke="#d0d7de" stroke-width="0.5"/>'
                    f'<text x="{left - 6}" y="{_fmt(sy(y) + 4)}" text-anchor="end" fill="{_AXIS}">{_fmt(y)}</text>')
    for x in _ticks(x0, x1, 8, integer=x1 - x0 >= 8):
        body.append(f'<line x1="{_fmt(sx(x))}" x2="{_fmt(sx(x))}" y1="{top + plot_h}" y2="{top + plot_h + 4}" '
                    f'stroke="{_AXIS}"/><text x="{_fmt(sx(x))}" y="{top + plot_h + 17}" text-anchor="middle" '
                    f'fill="{_AXIS}">{_fmt(x)}</text>')
    body.append(f'<rect x="{left}" y="{top}" width="{plot_w}" height="{plot_h}" fill="none" stroke="{_AXIS}" '
                'stroke-width="0.75"/>')
    legend: list[tuple[str, str, str]] = []  # (label, colour, dash pattern)
    for s, line in zip(series, lines, strict=True):
        if line:
            path = " ".join(f"{_fmt(sx(x))},{_fmt(sy(y))}" for x, y in _thin(line, plot_w))
            body.append(f'<polyline points="{path}" fill="none" stroke="{s.color}" stroke-width="{_fmt(s.width)}" '
                        f'stroke-opacity="{_fmt(s.opacity)}" stroke-linejoin="round"/>')
            legend.append((s.label, s.color, ""))
    finite_hlines = [float(h) for h in hlines if math.isfinite(h)]
    for h in finite_hlines:
        tip = f"<title>{html.escape(hline_label)} {_fmt(h)}</title>"
        body.append(f'<line x1="{left}" x2="{left + plot_w}" y1="{_fmt(sy(h))}" y2="{_fmt(sy(h))}" stroke="#cf222e" '
                    f'stroke-dasharray="6 4" stroke-width="1">{tip}</line>')
    if finite_hlines:
        legend.append((hline_label + ("s" if len(finite_hlines) > 1 else ""), "#cf222e", "6 4"))
    if vline is not None:
        body.append(f'<line x1="{_fmt(sx(vline))}" x2="{_fmt(sx(vline))}" y1="{top}" y2="{top + plot_h}" '
                    f'stroke="#1a7f37" stroke-dasharray="2 3" stroke-width="1.25"/>')
        legend.append((vline_label, "#1a7f37", "2 3"))
    x = left
    for label, color, dash in legend:
        dashed = f' stroke-dasharray="{dash}"' if dash else ""
        body.append(f'<line x1="{x}" x2="{x + 22}" y1="36" y2="36" stroke="{color}" stroke-width="2"{dashed}/>'
                    f'<text x="{x + 27}" y="40" font-size="11">{html.escape(label)}</text>')
        x += 27 + 7 * len(label) + 18
    body.append(f'<text x="{left + plot_w / 2:.0f}" y="{height - 6}" text-anchor="middle">{html.escape(xlabel)}</text>'
                f'<text transform="translate(14 {top + plot_h / 2:.0f}) rotate(-90)" text-anchor="middle">'
                f"{html.escape(ylabel)}</text>")
    alt = html.escape(title)
    return (f'<svg xmlns="http://www.w3.org/2000/svg" role="img" aria-label="{alt}" viewBox="0 0 {width} {height}" '
            f'width="{width}" height="{height}" {_FONT}><title>{alt}</title>{"".join(body)}</svg>')
