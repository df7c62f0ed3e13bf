"""Line and bar plots of the benchmarks, drawn with the report's plotting code.

One plotting stack for the package: the figures are :mod:`camcal_ros.report.plots`
primitives on its :class:`~camcal_ros.report.plots.Axes`, rasterised by
:func:`camcal_ros.report.png.draw_figure` (OpenCV, no matplotlib) and written as
PNG. The benchmarks need axes, ticks, labels, a legend, log scales and dashed
reference lines (goals, the bound); log axes are drawn in log10 units with
``1, 2, 5 x 10^k`` tick labels.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2

from camcal_ros.report.plots import PALETTE, REFERENCE_COLOR, Axes, Circle, Figure, Line, Rect, Text
from camcal_ros.report.png import draw_figure

WIDTH, HEIGHT = 900, 560
LEFT, RIGHT, TOP, BOTTOM = 90, 30, 60, 70
#: Colours of the series (the report's categorical palette) and of reference lines.
COLORS = PALETTE
HLINE_COLORS = ("#3c3c3c", REFERENCE_COLOR, "#969696")


def _log_ticks(lo: float, hi: float) -> list[float]:
    ticks = []
    for e in range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1):
        for m in (1, 2, 5):
            v = m * 10.0**e
            if lo * 0.999 <= v <= hi * 1.001:
                ticks.append(v)
    return ticks or [lo, hi]


def _nice_ticks(lo: float, hi: float, n: int = 6) -> list[float]:
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo]
    step = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(step))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= step), default=10 * mag)
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step + 1e-9) + 1)]


def _tick_label(v: float) -> str:
    if v == 0:
        return "0"
    if abs(v) >= 1e4 or abs(v) < 1e-3:
        return f"{v:.0e}"
    return f"{v:g}"


def _limits(values, log, pad=0.05):
    values = [v for v in values if v is not None and math.isfinite(v) and (v > 0 or not log)]
    if not values:
        return (1.0, 10.0) if log else (0.0, 1.0)
    lo, hi = min(values), max(values)
    if log:
        if hi <= lo:
            lo, hi = lo / 2, hi * 2
        f = (hi / lo) ** pad
        return lo / f, hi * f
    if hi <= lo:
        lo, hi = lo - 0.5 * (abs(lo) or 1), hi + 0.5 * (abs(hi) or 1)
    span = hi - lo
    return lo - pad * span, hi + pad * span


class _Scale:
    """Data -> axis units (log10 on a log axis) and the axis' ticks with their labels."""

    def __init__(self, lim, log: bool):
        self.log = log
        self.lim = (math.log10(lim[0]), math.log10(lim[1])) if log else tuple(lim)
        ticks = _log_ticks(*lim) if log else _nice_ticks(*lim)
        self.ticks = [self(t) for t in ticks]
        self.labels = [_tick_label(t) for t in ticks]

    def __call__(self, value: float) -> float:
        return math.log10(value) if self.log else value

    def usable(self, value) -> bool:
        return value is not None and math.isfinite(value) and (value > 0 or not self.log)


def _figure(title: str) -> Figure:
    fig = Figure(WIDTH, HEIGHT, title)
    fig.add(Text(WIDTH / 2, 30, title, size=17, bold=True, anchor="middle", role="title"))
    return fig


def _legend(fig: Figure, entries, loc: str = "left") -> None:
    """``entries``: (label, colour, dashed)."""
    if not entries:
        return
    width = max(len(label) for label, _, _ in entries) * 7.0 + 48
    x = LEFT + 12 if loc == "left" else WIDTH - RIGHT - 12 - width
    y = TOP + 20
    fig.add(Rect(x - 6, y - 16, width + 10, 22 * len(entries) + 4, "#ffffff", "#dddddd", 1.0, "legend"))
    for label, color, dashed in entries:
        fig.add(Line(x, y - 5, x + 28, y - 5, color, 2.0, "legend-line", dashed=dashed))
        if not dashed:
            fig.add(Circle(x + 14, y - 5, 4.0, color, True, 1.0, "legend-marker"))
        fig.add(Text(x + 36, y, label, role="legend-label"))
        y += 22


def _write(fig: Figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), draw_figure(fig), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return path


def line_plot(
    path: Path,
    series,
    title: str,
    xlabel: str,
    ylabel: str,
    logx=False,
    logy=False,
    hlines=(),
    ylim=None,
    legend="left",
) -> Path:
    """Write a line plot.

    Parameters
    ----------
    series : list of (label, xs, ys) or (label, xs, ys, style)
        Points with a missing or non-finite y are skipped. ``style`` is a dict with
        optional ``dashed`` (bool) and ``color`` (palette index) so that related
        series (a measurement and its bound) can share a colour.
    legend : "left" or "right"
        Corner of the legend.
    hlines : list of (label, y)
        Dashed horizontal reference lines (goal, bound).
    ylim : optional (lo, hi)
    """
    series = [tuple(s) + ({},) if len(s) == 3 else tuple(s) for s in series]
    xs_all = [x for _, xs, _, _ in series for x in xs]
    ys_all = [y for _, _, ys, _ in series for y in ys] + [y for _, y in hlines]
    sx = _Scale(_limits(xs_all, logx, pad=0.04), logx)
    sy = _Scale(ylim or _limits(ys_all, logy, pad=0.08), logy)
    fig = _figure(title)
    ax = Axes(LEFT, TOP, WIDTH - LEFT - RIGHT, HEIGHT - TOP - BOTTOM, sx.lim, sy.lim)
    ax.frame(fig, xlabel, ylabel, xticks=sx.ticks, yticks=sy.ticks, xtick_labels=sx.labels, ytick_labels=sy.labels)
    entries = []
    for i, (label, y) in enumerate(hlines):
        color = HLINE_COLORS[i % len(HLINE_COLORS)]
        if sy.usable(y):
            py = float(ax.y(sy(y)))
            fig.add(Line(ax.left, py, ax.left + ax.width, py, color, 1.0, "hline", dashed=True))
        entries.append((label, color, True))
    for i, (label, xs, ys, style) in enumerate(series):
        color = COLORS[style.get("color", i) % len(COLORS)]
        dashed = bool(style.get("dashed"))
        points = [(float(ax.x(sx(x))), float(ax.y(sy(y)))) for x, y in zip(xs, ys) if sy.usable(y) and sx.usable(x)]
        for (x0, y0), (x1, y1) in zip(points, points[1:]):
            fig.add(Line(x0, y0, x1, y1, color, 2.0, "series", dashed=dashed))
        for x, y in points:
            fig.add(Circle(x, y, 4.0, color, not dashed, 1.0, "point"))
        entries.append((label, color, dashed))
    _legend(fig, entries, legend)
    return _write(fig, path)


def bar_plot(path: Path, groups: list[str], series, title: str, ylabel: str, hlines=(), logy=False) -> Path:
    """Grouped bar chart: ``series`` is a list of (label, values per group)."""
    values = [v for _, vals in series for v in vals] + [y for _, y in hlines]
    lo, hi = _limits(values + ([] if logy else [0.0]), logy, pad=0.08)
    if not logy:
        lo = min(lo, 0.0)
    sy = _Scale((lo, hi), logy)
    fig = _figure(title)
    ax = Axes(LEFT, TOP, WIDTH - LEFT - RIGHT, HEIGHT - TOP - BOTTOM, (0.0, float(len(groups))), sy.lim)
    ax.frame(fig, "", ylabel, xticks=[], yticks=sy.ticks, ytick_labels=sy.labels)
    n = max(1, len(series))
    width = 0.8 / n
    base = float(ax.y(sy.lim[0] if logy else 0.0))
    entries = []
    for i, (label, vals) in enumerate(series):
        color = COLORS[i % len(COLORS)]
        for g, v in enumerate(vals):
            if not sy.usable(v):
                continue
            x0, x1 = float(ax.x(g + 0.1 + i * width)), float(ax.x(g + 0.1 + (i + 0.92) * width))
            top = float(ax.y(sy(v)))
            fig.add(Rect(x0, min(top, base), x1 - x0, abs(base - top), color, None, 1.0, "bar"))
        entries.append((label, color, False))
    for g, name in enumerate(groups):
        fig.add(Text(float(ax.x(g + 0.5)), ax.top + ax.height + 22, name, anchor="middle", role="group-label"))
    for i, (label, y) in enumerate(hlines):
        color = HLINE_COLORS[i % len(HLINE_COLORS)]
        if sy.usable(y):
            py = float(ax.y(sy(y)))
            fig.add(Line(ax.left, py, ax.left + ax.width, py, color, 1.0, "hline", dashed=True))
        entries.append((label, color, True))
    _legend(fig, entries)
    return _write(fig, path)
