"""The class report's inline SVG charts: shapes where the data says, escaped labels, the same bytes every time."""

from __future__ import annotations

import re
import subprocess
import sys

from grader.core import svgcharts


def _rects(svg: str) -> list[dict[str, float]]:
    return [{k: float(v) for k, v in re.findall(r'(\w+)="([-\d.]+)"', attrs)}
            for attrs in re.findall(r"<rect ([^>]*)>", svg)]


def test_histogram_bars_are_proportional_and_empty_bins_draw_nothing() -> None:
    svg = svgcharts.histogram([2, 0, 1, 4], [-0.5, 0.5, 1.5, 2.5, 3.5], label="scores", xlabel="score",
                              ylabel="submissions", integral=True)
    bars = _rects(svg)
    assert len(bars) == 3  # the empty bin has no bar
    heights = [b["height"] for b in bars]
    assert abs(heights[0] / heights[2] - 0.5) < 0.01 and abs(heights[1] / heights[2] - 0.25) < 0.01
    widths = {round(b["width"], 1) for b in bars}
    assert len(widths) == 1  # equal bins, equal widths
    # One labelled tick per whole score, and the count axis in whole numbers.
    labels = re.findall(r">([-\d.]+)</text>", svg)
    assert {"0", "1", "2", "3"} <= set(labels)
    assert "0.5" not in labels


def test_horizontal_bars_clip_to_the_axis_and_escape_names() -> None:
    names = ['<script>alert("x")</script>', "ok", "a" * 80]
    svg = svgcharts.horizontal_bars(names, [150.0, 50.0, -3.0], label="pass & rate", xlabel="pass rate (%)")
    assert "<script>" not in svg and "&lt;script&gt;" in svg and 'aria-label="pass &amp; rate"' in svg
    full, half, none = _rects(svg)
    assert none["width"] == 0 and abs(half["width"] * 2 - full["width"]) < 0.02
    assert "a" * 80 in svg  # the whole name in the bar's tooltip, a shortened one as its label
    assert ">" + "a" * 43 + "…</text>" in svg


def test_same_data_same_bytes() -> None:
    def draw() -> str:
        return svgcharts.histogram([1, 3], [0.0, 50.0, 100.0], label="s", xlabel="score", ylabel="n")

    assert draw() == draw()
    assert svgcharts.histogram([0], [0.0, 1.0], label="s", xlabel="x", ylabel="y").count("<rect") == 0


def test_a_batch_and_its_report_import_no_plotting_or_ml_library() -> None:
    """Starting ``rlgrade grade`` must not pay for matplotlib, torch or gymnasium (they load where used)."""
    code = ("import sys, grader.cli, grader.runners.batch, grader.outputs.report, grader.outputs.feedback; "
            "print(sorted(m for m in ('matplotlib', 'torch', 'gymnasium') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def _points(svg: str) -> list[list[tuple[float, float]]]:
    return [[tuple(map(float, p.split(","))) for p in pts.split()]
            for pts in re.findall(r'<polyline points="([^"]*)"', svg)]


def test_line_chart_draws_every_value_threshold_and_marker_inside_the_plot() -> None:
    import xml.etree.ElementTree as ET

    values = [0.0, 10.0, float("nan"), 30.0, 20.0]
    svg = svgcharts.line_chart([svgcharts.Series("return", range(1, 6), values)], title='Q & <"CEM">',
                               xlabel="episode", ylabel="return", hlines=[25.0, 40.0], vline=4)
    ET.fromstring(svg)  # a well-formed document, for an <img src="data:image/svg+xml;...">
    assert 'aria-label="Q &amp; &lt;&quot;CEM&quot;&gt;"' in svg and "<CEM>" not in svg
    (line,) = _points(svg)
    assert len(line) == 4  # the NaN is a gap, not a point
    xs, ys = [x for x, _ in line], [y for _, y in line]
    assert xs == sorted(xs) and ys[0] > ys[1] > ys[3] > ys[2]  # SVG's y grows downwards: 0 < 10 < 20 < 30
    dashed = re.findall(r'<line x1="60" x2="624" y1="([-\d.]+)"[^>]*stroke-dasharray="6 4"', svg)
    assert len(dashed) == 2 and float(dashed[1]) < min(ys)  # 40 drawn above the highest value, inside the plot
    assert float(dashed[1]) >= 52 and ">thresholds</text>" in svg and 'stroke-dasharray="2 3"' in svg


def test_a_long_curve_is_thinned_but_keeps_its_extremes() -> None:
    values = [float(i % 97) for i in range(20_000)]
    values[12_345] = 500.0
    svg = svgcharts.line_chart([svgcharts.Series("r", range(20_000), values)], title="t", xlabel="x", ylabel="y")
    (line,) = _points(svg)
    assert len(line) <= 4 * 600 and len(svg) < 100_000
    top = min(y for _, y in line)
    assert sum(1 for _, y in line if y == top) == 1  # the one spike survives the thinning
    assert svg == svgcharts.line_chart([svgcharts.Series("r", range(20_000), values)], title="t", xlabel="x",
                                       ylabel="y")
    empty = svgcharts.line_chart([svgcharts.Series("r", [], [])], title="t", xlabel="x", ylabel="y")
    assert "<polyline" not in empty and empty.startswith("<svg")
