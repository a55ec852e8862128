"""Learning curves with the thresholds drawn in, for the feedback page.

:func:`add_curve` draws SVG (:func:`grader.core.svgcharts.line_chart`): a few milliseconds a curve, the same
bytes on every machine. :func:`learning_curve_png` stays for authors who want a raster image from
matplotlib (0.8 s for a grader's first figure).
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np

from grader.core.svgcharts import Series, line_chart

__all__ = ["add_curve", "learning_curve_png", "learning_curve_svg"]


def learning_curve_png(values: Sequence[float], *, title: str, xlabel: str = "iteration", ylabel: str = "return",
                       threshold: float | Sequence[float] | None = None, smooth: int = 0,
                       marker: int | None = None) -> bytes:
    """A small PNG of a learning curve with its threshold line(s)."""
    import matplotlib  # noqa: PLC0415 - only the PNG fallback needs matplotlib (0.8 s to import)

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt  # noqa: PLC0415 - as above

    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=90)
    x = np.arange(1, len(values) + 1)
    ax.plot(x, values, lw=1, alpha=0.6 if smooth else 1.0, label=ylabel)
    if smooth and len(values) >= smooth:
        kernel = np.ones(smooth) / smooth
        ax.plot(x[smooth - 1:], np.convolve(values, kernel, mode="valid"), lw=2, label=f"mean of last {smooth}")
    bars = _bars(threshold)
    for t in bars:
        ax.axhline(t, color="tab:red", ls="--", lw=1)
    if bars:
        ax.plot([], [], color="tab:red", ls="--", label="threshold" + ("s" if len(bars) > 1 else ""))
    if marker is not None:
        ax.axvline(marker, color="tab:green", ls=":", lw=1, label="snapshot graded")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def _bars(threshold: float | Sequence[float] | None) -> list[float]:
    if threshold is None:
        return []
    return [float(t) for t in threshold] if isinstance(threshold, Sequence) else [float(threshold)]


def learning_curve_svg(values: Sequence[float], *, title: str, xlabel: str = "iteration", ylabel: str = "return",
                       threshold: float | Sequence[float] | None = None, smooth: int = 0,
                       marker: int | None = None) -> bytes:
    """The curve of :func:`learning_curve_png` as an SVG document (UTF-8)."""

    y = [float(v) for v in values]
    x = list(range(1, len(y) + 1))
    series = [Series(ylabel, x, y, width=1.0, opacity=0.6 if smooth else 1.0)]
    if smooth and len(y) >= smooth:
        mean = np.convolve(np.asarray(y, dtype=float), np.ones(smooth) / smooth, mode="valid")
        series.append(Series(f"mean of last {smooth}", x[smooth - 1:], mean.tolist(), color="#bc4c00", width=2.0))
    return line_chart(series, title=title, xlabel=xlabel, ylabel=ylabel, hlines=_bars(threshold),
                      vline=marker, vline_label="snapshot graded").encode()


def add_curve(ctx: Any, name: str, values: Sequence[float], *, title: str, xlabel: str, ylabel: str,
              thresholds: Sequence[float] | float | None, caption: str, smooth: int = 0,
              marker: int | None = None) -> None:
    """Attach a learning curve (SVG) to the check's feedback."""
    svg = learning_curve_svg(list(values), title=title, xlabel=xlabel, ylabel=ylabel, threshold=thresholds,
                             smooth=smooth, marker=marker)
    ctx.artifact(name, svg, caption, mime="image/svg+xml")
