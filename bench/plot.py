"""Minimal line and bar plots drawn with OpenCV into PNG files.

matplotlib is not a dependency of camcal_ros, and a benchmark should not add
one for a handful of figures; these plots have axes, ticks, labels, a legend
and optional horizontal reference lines (goals, the bound), which is all the
report needs.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

WIDTH, HEIGHT = 900, 560
LEFT, RIGHT, TOP, BOTTOM = 90, 30, 50, 70
FONT = cv2.FONT_HERSHEY_SIMPLEX
#: Colour-blind-friendly palette (Okabe–Ito), BGR.
COLORS = [(178, 114, 0), (0, 94, 213), (115, 158, 0), (167, 121, 204), (66, 228, 240), (233, 180, 86), (0, 0, 0)]
#: Reference lines (goals, bounds): greys and a dark red, dashed.
HLINE_COLORS = [(60, 60, 60), (40, 40, 160), (150, 150, 150)]


def _text(img, s, org, scale=0.5, color=(0, 0, 0), thickness=1, anchor="left"):
    (w, h), _ = cv2.getTextSize(s, FONT, scale, thickness)
    x, y = org
    if anchor == "center":
        x -= w // 2
    elif anchor == "right":
        x -= w
    cv2.putText(img, s, (int(x), int(y)), FONT, scale, color, thickness, cv2.LINE_AA)
    return w, h


def _nice_ticks(lo: float, hi: float, n: int = 6) -> list[float]:
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo]
    step = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(step))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= step), default=10 * mag)
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step + 1e-9) + 1)]


def _log_ticks(lo: float, hi: float) -> list[float]:
    ticks = []
    for e in range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1):
        for m in (1, 2, 5):
            v = m * 10.0**e
            if lo * 0.999 <= v <= hi * 1.001:
                ticks.append(v)
    return ticks or [lo, hi]


def _tick_label(v: float) -> str:
    if v == 0:
        return "0"
    if abs(v) >= 1e4 or abs(v) < 1e-3:
        return f"{v:.0e}"
    return f"{v:g}"


class _Axes:
    def __init__(self, xlim, ylim, logx, logy):
        self.logx, self.logy = logx, logy
        self.x0, self.x1 = (math.log10(v) for v in xlim) if logx else xlim
        self.y0, self.y1 = (math.log10(v) for v in ylim) if logy else ylim

    def px(self, x, y):
        xv = math.log10(x) if self.logx else x
        yv = math.log10(y) if self.logy else y
        u = LEFT + (xv - self.x0) / (self.x1 - self.x0 or 1.0) * (WIDTH - LEFT - RIGHT)
        v = HEIGHT - BOTTOM - (yv - self.y0) / (self.y1 - self.y0 or 1.0) * (HEIGHT - TOP - BOTTOM)
        return int(round(u)), int(round(v))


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


def _frame(img, ax, xticks, yticks, title, xlabel, ylabel):
    cv2.rectangle(img, (LEFT, TOP), (WIDTH - RIGHT, HEIGHT - BOTTOM), (0, 0, 0), 1)
    for t in xticks:
        u, _ = ax.px(t, 10 ** ax.y0 if ax.logy else ax.y0)
        cv2.line(img, (u, TOP), (u, HEIGHT - BOTTOM), (225, 225, 225), 1)
        cv2.line(img, (u, HEIGHT - BOTTOM), (u, HEIGHT - BOTTOM + 5), (0, 0, 0), 1)
        _text(img, _tick_label(t), (u, HEIGHT - BOTTOM + 22), 0.45, anchor="center")
    for t in yticks:
        _, v = ax.px(10 ** ax.x0 if ax.logx else ax.x0, t)
        cv2.line(img, (LEFT, v), (WIDTH - RIGHT, v), (225, 225, 225), 1)
        cv2.line(img, (LEFT - 5, v), (LEFT, v), (0, 0, 0), 1)
        _text(img, _tick_label(t), (LEFT - 8, v + 5), 0.45, anchor="right")
    cv2.rectangle(img, (LEFT, TOP), (WIDTH - RIGHT, HEIGHT - BOTTOM), (0, 0, 0), 1)
    _text(img, title, (WIDTH // 2, 30), 0.65, thickness=2, anchor="center")
    _text(img, xlabel, ((LEFT + WIDTH - RIGHT) // 2, HEIGHT - 20), 0.55, anchor="center")
    # y label: draw horizontally into a strip, rotate, paste at the left edge
    (w, h), _ = cv2.getTextSize(ylabel, FONT, 0.55, 1)
    strip = np.full((h + 10, w + 10, 3), 255, np.uint8)
    _text(strip, ylabel, (5, h + 3), 0.55)
    strip = cv2.rotate(strip, cv2.ROTATE_90_COUNTERCLOCKWISE)
    y0 = max(0, (TOP + HEIGHT - BOTTOM) // 2 - strip.shape[0] // 2)
    y1 = min(HEIGHT, y0 + strip.shape[0])
    img[y0:y1, 5:5 + strip.shape[1]] = strip[: y1 - y0]


def _legend(img, entries, loc="left"):
    width = max((cv2.getTextSize(label, FONT, 0.48, 1)[0][0] for label, _, _ in entries), default=0) + 48
    x, y = (LEFT + 12, TOP + 20) if loc == "left" else (WIDTH - RIGHT - 12 - width, TOP + 20)
    if entries:  # a white box keeps the legend readable over the data
        box = img[y - 16:y - 16 + 22 * len(entries) + 4, x - 6:x + width + 4]
        box[:] = (255 * 0.85 + box * 0.15).astype(np.uint8)
    for label, color, dashed in entries:
        if dashed:
            for s in range(0, 28, 8):
                cv2.line(img, (x + s, y - 5), (x + s + 4, y - 5), color, 2, cv2.LINE_AA)
        else:
            cv2.line(img, (x, y - 5), (x + 28, y - 5), color, 2, cv2.LINE_AA)
            cv2.circle(img, (x + 14, y - 5), 4, color, -1, cv2.LINE_AA)
        _text(img, label, (x + 36, y), 0.48)
        y += 22


def _dashed_polyline(img, pts, color):
    for a, b in zip(pts, pts[1:]):
        length = max(1.0, math.hypot(b[0] - a[0], b[1] - a[1]))
        n = int(length // 10) + 1
        for k in range(n):
            t0, t1 = k / n, min(1.0, (k + 0.55) / n)
            p0 = (int(a[0] + (b[0] - a[0]) * t0), int(a[1] + (b[1] - a[1]) * t0))
            p1 = (int(a[0] + (b[0] - a[0]) * t1), int(a[1] + (b[1] - a[1]) * t1))
            cv2.line(img, p0, p1, color, 2, cv2.LINE_AA)


def line_plot(path: Path, series, title: str, xlabel: str, ylabel: str, logx=False, logy=False,
              hlines=(), ylim=None, legend="left") -> Path:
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
    img = np.full((HEIGHT, WIDTH, 3), 255, np.uint8)
    series = [tuple(s) + ({},) if len(s) == 3 else tuple(s) for s in series]
    xs_all = [x for _, xs, _, _ in series for x in xs]
    ys_all = [y for _, _, ys, _ in series for y in ys] + [y for _, y in hlines]
    xlim = _limits(xs_all, logx, pad=0.04)
    ylim = ylim or _limits(ys_all, logy, pad=0.08)
    ax = _Axes(xlim, ylim, logx, logy)
    xticks = _log_ticks(*xlim) if logx else _nice_ticks(*xlim)
    yticks = _log_ticks(*ylim) if logy else _nice_ticks(*ylim)
    _frame(img, ax, xticks, yticks, title, xlabel, ylabel)
    legend = []
    for i, (label, y) in enumerate(hlines):
        color = HLINE_COLORS[i % len(HLINE_COLORS)]
        _, v = ax.px(10 ** ax.x0 if logx else ax.x0, y)
        for u in range(LEFT, WIDTH - RIGHT, 12):
            cv2.line(img, (u, v), (min(u + 6, WIDTH - RIGHT), v), color, 1, cv2.LINE_AA)
        legend.append((label, color, True))
    for i, (label, xs, ys, style) in enumerate(series):
        color = COLORS[style.get("color", i) % len(COLORS)]
        dashed = bool(style.get("dashed"))
        pts = [ax.px(x, y) for x, y in zip(xs, ys)
               if y is not None and math.isfinite(y) and (y > 0 or not logy) and (x > 0 or not logx)]
        if dashed:
            _dashed_polyline(img, pts, color)
        else:
            for a, b in zip(pts, pts[1:]):
                cv2.line(img, a, b, color, 2, cv2.LINE_AA)
        for p in pts:
            if dashed:
                cv2.circle(img, p, 4, color, 1, cv2.LINE_AA)
            else:
                cv2.circle(img, p, 4, color, -1, cv2.LINE_AA)
        legend.append((label, color, dashed))
    _legend(img, legend, legend)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return path


def bar_plot(path: Path, groups: list[str], series, title: str, ylabel: str, hlines=(), logy=False) -> Path:
    """Grouped bar chart: ``series`` is a list of (label, values per group)."""
    img = np.full((HEIGHT, WIDTH, 3), 255, np.uint8)
    values = [v for _, vals in series for v in vals] + [y for _, y in hlines]
    lo, hi = _limits(values + ([] if logy else [0.0]), logy, pad=0.08)
    if not logy:
        lo = min(lo, 0.0)
    ax = _Axes((0.0, float(len(groups))), (lo, hi), False, logy)
    yticks = _log_ticks(lo, hi) if logy else _nice_ticks(lo, hi)
    _frame(img, ax, [], yticks, title, "", ylabel)
    n = max(1, len(series))
    width = 0.8 / n
    base = lo if logy else 0.0
    legend = []
    for i, (label, vals) in enumerate(series):
        color = COLORS[i % len(COLORS)]
        for g, v in enumerate(vals):
            if v is None or not math.isfinite(v) or (logy and v <= 0):
                continue
            x0 = g + 0.1 + i * width
            p0 = ax.px(x0, base)
            p1 = ax.px(x0 + width * 0.92, v)
            cv2.rectangle(img, (p0[0], p1[1]), (p1[0], p0[1]), color, -1)
        legend.append((label, color, False))
    for g, name in enumerate(groups):
        u, _ = ax.px(g + 0.5, base)
        _text(img, name, (u, HEIGHT - BOTTOM + 22), 0.5, anchor="center")
    for i, (label, y) in enumerate(hlines):
        color = HLINE_COLORS[i % len(HLINE_COLORS)]
        _, v = ax.px(0.0, y)
        for u in range(LEFT, WIDTH - RIGHT, 12):
            cv2.line(img, (u, v), (min(u + 6, WIDTH - RIGHT), v), color, 1, cv2.LINE_AA)
        legend.append((label, color, True))
    _legend(img, legend)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return path
