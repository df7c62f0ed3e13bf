"""The report as one PNG page, drawn with OpenCV: title, summary, four pictures, parameter table.

OpenCV's Hershey fonts are ASCII only, so ``σ`` is written ``sigma`` and ``±``
``+/-``.
"""

from __future__ import annotations

import math

import numpy as np

from .plots import Arrow, Circle, Figure, Line, Rect, Text, all_figures, hex_to_rgb
from .tables import parameter_table, summary_lines

_FONT = 0  # cv2.FONT_HERSHEY_SIMPLEX
_ASCII = {"σ": "sigma", "±": "+/-", "→": "->", "µ": "u", "×": "x", "–": "-", "—": "-", "°": " deg"}

#: Page layout, pixels.
PAD = 16
HEADER_TITLE_PX = 34
LINE_PX = 22
FIGURE_HEIGHT = 520
CAPTION_PX = 13
CAPTION_LINES = 2


def ascii_text(text: str) -> str:
    for a, b in _ASCII.items():
        text = text.replace(a, b)
    return text.encode("ascii", "replace").decode("ascii")


def _bgr(color: str) -> tuple[int, int, int]:
    r, g, b = hex_to_rgb(color)
    return (b, g, r)


def _scale(size_px: float) -> float:
    # Hershey simplex caps are ~22 px tall at scale 1; caps are ~0.7 em
    return 0.7 * size_px / 22.0


def _pt(x: float, y: float, dx: int = 0, dy: int = 0) -> tuple[int, int]:
    return int(round(x)) + dx, int(round(y)) + dy


def draw_text(
    canvas: np.ndarray,
    x: float,
    y: float,
    text: str,
    size: float,
    color: str = "#222222",
    anchor: str = "start",
    bold: bool = False,
) -> None:
    import cv2

    text = ascii_text(text)
    scale = _scale(size)
    thickness = 2 if bold else 1
    (w, _h), _ = cv2.getTextSize(text, _FONT, scale, thickness)
    if anchor == "middle":
        x -= w / 2
    elif anchor == "end":
        x -= w
    cv2.putText(canvas, text, _pt(x, y), _FONT, scale, _bgr(color), thickness, cv2.LINE_AA)


def draw_figure(fig: Figure) -> np.ndarray:
    """``(height, width, 3)`` uint8 BGR picture of ``fig``."""
    import cv2

    canvas = np.full((fig.height, fig.width, 3), 255, dtype=np.uint8)
    for item in fig.items:
        if isinstance(item, Rect):
            p0, p1 = _pt(item.x, item.y), _pt(item.x + item.w, item.y + item.h)
            if item.fill:
                cv2.rectangle(canvas, p0, p1, _bgr(item.fill), -1)
            if item.stroke:
                cv2.rectangle(canvas, p0, p1, _bgr(item.stroke), max(1, int(round(item.width))), cv2.LINE_AA)
        elif isinstance(item, Line):
            color, width = _bgr(item.color), max(1, int(round(item.width)))
            if item.dashed:
                length = math.hypot(item.x2 - item.x1, item.y2 - item.y1)
                n = max(1, int(length // 10))
                for i in range(n):
                    a, b = i / n, min(1.0, (i + 0.6) / n)
                    cv2.line(
                        canvas,
                        _pt(item.x1 + a * (item.x2 - item.x1), item.y1 + a * (item.y2 - item.y1)),
                        _pt(item.x1 + b * (item.x2 - item.x1), item.y1 + b * (item.y2 - item.y1)),
                        color,
                        width,
                        cv2.LINE_AA,
                    )
            else:
                cv2.line(canvas, _pt(item.x1, item.y1), _pt(item.x2, item.y2), color, width, cv2.LINE_AA)
        elif isinstance(item, Arrow):
            length = math.hypot(item.x2 - item.x1, item.y2 - item.y1)
            if length >= 1.0:
                cv2.arrowedLine(
                    canvas,
                    _pt(item.x1, item.y1),
                    _pt(item.x2, item.y2),
                    _bgr(item.color),
                    max(1, int(round(item.width))),
                    cv2.LINE_AA,
                    0,
                    min(0.5, 5.0 / length),
                )
        elif isinstance(item, Circle):
            radius = max(1, int(round(item.r)))
            if item.fill:
                cv2.circle(canvas, _pt(item.x, item.y), radius, _bgr(item.color), -1, cv2.LINE_AA)
            else:
                cv2.circle(
                    canvas, _pt(item.x, item.y), radius, _bgr(item.color), max(1, int(round(item.width))), cv2.LINE_AA
                )
        elif isinstance(item, Text):
            draw_text(canvas, item.x, item.y, item.text, item.size, item.color, item.anchor, item.bold)
    return canvas


def wrap(text: str, width_px: int, size_px: float) -> list[str]:
    """Greedy word wrap of ``text`` into lines at most ``width_px`` wide."""
    import cv2

    scale = _scale(size_px)
    lines: list[str] = []
    current = ""
    for word in ascii_text(text).split():
        candidate = f"{current} {word}".strip()
        if current and cv2.getTextSize(candidate, _FONT, scale, 1)[0][0] > width_px - 8:
            lines.append(current)
            current = word
        else:
            current = candidate
    if current:
        lines.append(current)
    return lines


def _table_height(n_rows: int) -> int:
    return (n_rows + 2) * LINE_PX + PAD


def render_png(data, width: int = 1200) -> np.ndarray:
    """The report page as a ``(height, width, 3)`` uint8 BGR image (write with ``cv2.imencode``).

    Parameters
    ----------
    data : ReportData
    width : int
        Page width in pixels (at least 640); the height follows from the content.
    """
    import cv2

    width = int(width)
    if width < 640:
        raise ValueError(f"width must be at least 640 px, got {width}")
    fig_w = (width - 3 * PAD) // 2
    figures_ = all_figures(data, fig_w, FIGURE_HEIGHT)
    figures = [draw_figure(f) for f in figures_]
    lines = summary_lines(data)
    header, rows = parameter_table(data)
    header_h = PAD + HEADER_TITLE_PX + LINE_PX * len(lines) + PAD
    cell_h = FIGURE_HEIGHT + CAPTION_LINES * (CAPTION_PX + 5) + 8
    grid_rows = (len(figures) + 1) // 2
    grid_h = grid_rows * cell_h + (grid_rows - 1) * (PAD // 2) + PAD
    height = header_h + grid_h + PAD + _table_height(len(rows)) + PAD
    page = np.full((height, width, 3), 255, dtype=np.uint8)

    draw_text(page, PAD, PAD + 24, "Camera calibration report", 26, bold=True)
    y = PAD + HEADER_TITLE_PX
    for line in lines:
        y += LINE_PX
        draw_text(page, PAD, y - 6, line, 15)
    top = header_h
    for i, (fig, image) in enumerate(zip(figures_, figures)):
        r, c = divmod(i, 2)
        x0, y0 = PAD + c * (fig_w + PAD), top + r * (cell_h + PAD // 2)
        page[y0 : y0 + image.shape[0], x0 : x0 + image.shape[1]] = image
        cv2.rectangle(page, (x0, y0), (x0 + image.shape[1] - 1, y0 + image.shape[0] - 1), _bgr("#dddddd"), 1)
        for k, line in enumerate(wrap(fig.caption, fig_w, CAPTION_PX)[:CAPTION_LINES]):
            draw_text(page, x0 + 4, y0 + image.shape[0] + (k + 1) * (CAPTION_PX + 5), line, CAPTION_PX, "#555555")

    # parameter table: fixed-width columns from the longest cell
    y = top + grid_h + PAD + LINE_PX
    scale = _scale(15)
    widths = [
        max(cv2.getTextSize(ascii_text(str(cell)), _FONT, scale, 1)[0][0] for cell in column) + 28
        for column in zip(header, *rows)
    ]
    x = PAD
    for cell, w in zip(header, widths):
        draw_text(page, x, y, cell, 15, bold=True)
        x += w
    cv2.line(page, (PAD, y + 7), (PAD + sum(widths), y + 7), _bgr("#999999"), 1)
    for row in rows:
        y += LINE_PX
        x = PAD
        for cell, w in zip(row, widths):
            draw_text(page, x, y, cell, 15)
            x += w
    return page


def encode_png(image: np.ndarray) -> bytes:
    import cv2

    ok, buffer = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("OpenCV could not encode the PNG")
    return buffer.tobytes()
