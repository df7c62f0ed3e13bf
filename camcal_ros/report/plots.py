"""The report's pictures as backend-neutral drawings.

Each ``*_figure`` function turns a :class:`~camcal_ros.report.data.ReportData`
into a :class:`Figure`: a list of primitives (lines, circles, rectangles,
arrows, text) in figure pixels, ``x`` right and ``y`` down. :mod:`.html` writes
a figure as inline SVG, :mod:`.png` draws it with OpenCV, so both outputs show
the same thing from one piece of plotting code (and no matplotlib).

Every primitive carries a ``role`` (``"residual"``, ``"bar"``, ``"corner"``,
``"arrow"``, ...) that becomes the SVG ``class``, so a reader (or a test) can
find the data marks among the axes and labels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

#: Categorical colours for views (Tableau 10), cycled.
PALETTE: tuple[str, ...] = (
    "#4e79a7",
    "#f28e2b",
    "#e15759",
    "#76b7b2",
    "#59a14f",
    "#edc948",
    "#b07aa1",
    "#ff9da7",
    "#9c755f",
    "#bab0ac",
)
AXIS_COLOR = "#333333"
GRID_COLOR = "#dddddd"
TEXT_COLOR = "#222222"
MUTED_COLOR = "#777777"
REFERENCE_COLOR = "#d62728"

FONT_PX = 13.0  # tick labels and captions
TITLE_PX = 16.0


# ----------------------------------------------------------------------------- primitives


@dataclass(frozen=True)
class Line:
    x1: float
    y1: float
    x2: float
    y2: float
    color: str = AXIS_COLOR
    width: float = 1.0
    role: str = "axis"
    dashed: bool = False


@dataclass(frozen=True)
class Circle:
    x: float
    y: float
    r: float
    color: str
    fill: bool = True
    width: float = 1.0
    role: str = "mark"
    opacity: float = 1.0


@dataclass(frozen=True)
class Rect:
    x: float
    y: float
    w: float
    h: float
    fill: str | None = None
    stroke: str | None = None
    width: float = 1.0
    role: str = "frame"


@dataclass(frozen=True)
class Arrow:
    x1: float
    y1: float
    x2: float
    y2: float
    color: str
    width: float = 1.2
    role: str = "arrow"


@dataclass(frozen=True)
class Text:
    x: float
    y: float  # baseline
    text: str
    size: float = FONT_PX
    color: str = TEXT_COLOR
    anchor: str = "start"  # start | middle | end
    role: str = "label"
    bold: bool = False


Primitive = Line | Circle | Rect | Arrow | Text


@dataclass
class Figure:
    """A drawing of ``width`` x ``height`` figure pixels.

    Attributes
    ----------
    title : str
    caption : str
        One or two sentences saying how to read the picture.
    items : list
        Primitives, drawn in order.
    """

    width: int
    height: int
    title: str
    caption: str = ""
    items: list = field(default_factory=list)

    def add(self, *items: Primitive) -> None:
        self.items.extend(items)

    def count(self, role: str) -> int:
        """Number of primitives of one role (e.g. ``"residual"``)."""
        return sum(1 for item in self.items if item.role == role)


# ----------------------------------------------------------------------------- axes


def nice_ticks(low: float, high: float, target: int = 5) -> list[float]:
    """Round tick values (1, 2, 5 x 10^k steps) covering ``[low, high]``."""
    if not (math.isfinite(low) and math.isfinite(high)) or high <= low:
        return [low]
    raw = (high - low) / max(target, 1)
    magnitude = 10.0 ** math.floor(math.log10(raw))
    step = next(m * magnitude for m in (1, 2, 5, 10) if m * magnitude >= raw)
    first = math.ceil(low / step - 1e-9) * step
    ticks = []
    value = first
    while value <= high + 1e-9 * step:
        ticks.append(0.0 if abs(value) < 1e-12 * step else value)
        value += step
    return ticks


def _tick_text(value: float, step: float) -> str:
    if step >= 1:
        return f"{value:.0f}"
    decimals = min(6, max(0, -int(math.floor(math.log10(step)))))
    return f"{value:.{decimals}f}"


@dataclass(frozen=True)
class Axes:
    """Maps data coordinates into a rectangle of a figure.

    ``(left, top, width, height)`` is the plotting area in figure pixels;
    ``y_down`` puts larger ``y`` lower (image coordinates).
    """

    left: float
    top: float
    width: float
    height: float
    xlim: tuple[float, float]
    ylim: tuple[float, float]
    y_down: bool = False

    def x(self, value) -> np.ndarray:
        x0, x1 = self.xlim
        return self.left + (np.asarray(value, dtype=float) - x0) / (x1 - x0) * self.width

    def y(self, value) -> np.ndarray:
        y0, y1 = self.ylim
        frac = (np.asarray(value, dtype=float) - y0) / (y1 - y0)
        return self.top + (frac if self.y_down else 1.0 - frac) * self.height

    def frame(
        self,
        fig: Figure,
        xlabel: str,
        ylabel: str,
        grid: bool = True,
        xticks: Sequence[float] | None = None,
        yticks: Sequence[float] | None = None,
        xtick_labels: Sequence[str] | None = None,
        ytick_labels: Sequence[str] | None = None,
    ) -> None:
        """Frame, grid lines, tick labels and axis labels (``*tick_labels``: one text
        per tick instead of the value, e.g. for a log axis drawn in log10 units)."""
        xt = list(xticks) if xticks is not None else nice_ticks(*self.xlim)
        yt = list(yticks) if yticks is not None else nice_ticks(*self.ylim)
        x_step = (xt[1] - xt[0]) if len(xt) > 1 else 1.0
        y_step = (yt[1] - yt[0]) if len(yt) > 1 else 1.0
        x_text = list(xtick_labels) if xtick_labels is not None else [_tick_text(v, x_step) for v in xt]
        y_text = list(ytick_labels) if ytick_labels is not None else [_tick_text(v, y_step) for v in yt]
        bottom, right = self.top + self.height, self.left + self.width
        for value, label in zip(xt, x_text):
            px = float(self.x(value))
            if grid:
                fig.add(Line(px, self.top, px, bottom, GRID_COLOR, 1.0, "grid"))
            fig.add(
                Line(px, bottom, px, bottom + 4, AXIS_COLOR, 1.0, "tick"),
                Text(px, bottom + 17, label, anchor="middle", role="tick-label"),
            )
        for value, label in zip(yt, y_text):
            py = float(self.y(value))
            if grid:
                fig.add(Line(self.left, py, right, py, GRID_COLOR, 1.0, "grid"))
            fig.add(
                Line(self.left - 4, py, self.left, py, AXIS_COLOR, 1.0, "tick"),
                Text(self.left - 7, py + 4, label, anchor="end", role="tick-label"),
            )
        fig.add(Rect(self.left, self.top, self.width, self.height, None, AXIS_COLOR, 1.0, "frame"))
        fig.add(Text(self.left + self.width / 2, bottom + 36, xlabel, anchor="middle", role="axis-label"))
        # Unrotated y label above the axis: readable, and the same in SVG and OpenCV.
        fig.add(Text(self.left, self.top - 8, ylabel, anchor="start", role="axis-label"))


def _fit_rect(width: float, height: float, aspect: float) -> tuple[float, float]:
    """Largest (w, h) with ``w / h == aspect`` inside ``width x height``."""
    if width / height > aspect:
        return height * aspect, height
    return width, width / aspect


def view_color(position: int) -> str:
    return PALETTE[position % len(PALETTE)]


def _title(fig: Figure) -> None:
    fig.add(Text(12, 22, fig.title, size=TITLE_PX, bold=True, role="title"))


MARGIN = {"left": 70, "right": 24, "top": 56, "bottom": 56}


def _plot_area(fig: Figure) -> tuple[float, float, float, float]:
    return (
        MARGIN["left"],
        MARGIN["top"],
        fig.width - MARGIN["left"] - MARGIN["right"],
        fig.height - MARGIN["top"] - MARGIN["bottom"],
    )


def _no_data(fig: Figure, message: str) -> Figure:
    fig.add(
        Rect(8, 34, fig.width - 16, fig.height - 42, "#f6f6f6", GRID_COLOR, 1.0, "frame"),
        Text(fig.width / 2, fig.height / 2, message, color=MUTED_COLOR, anchor="middle", role="note"),
    )
    return fig


# ----------------------------------------------------------------------------- the pictures


def residual_scatter_figure(data, width: int = 560, height: int = 520) -> Figure:
    """Reprojection residuals ``(du, dv)`` of every corner, coloured by view, with the RMS circle.

    A round, centred cloud is what a good calibration looks like; a shifted or
    elongated one, or one view's colour far out, points to a bad view or a model
    that does not fit the lens.
    """
    fig = Figure(
        width,
        height,
        "Reprojection residuals",
        f"projected - observed, one dot per corner, coloured by view; circle: RMS {data.rms_px:.3f} px",
    )
    _title(fig)
    residuals = data.residuals
    if residuals.size == 0:
        return _no_data(fig, "no residuals in this report")
    finite = residuals[np.all(np.isfinite(residuals), axis=1)]
    extent = float(np.max(np.abs(finite))) if finite.size else 1.0
    extent = max(extent * 1.1, 2.2 * data.rms_px, 1e-3)
    left, top, w, h = _plot_area(fig)
    side = min(w, h)
    ax = Axes(left + (w - side) / 2, top, side, side, (-extent, extent), (-extent, extent))
    ax.frame(fig, "du (px)", "dv (px)")
    cx, cy = float(ax.x(0.0)), float(ax.y(0.0))
    fig.add(
        Line(ax.left, cy, ax.left + ax.width, cy, MUTED_COLOR, 1.0, "zero"),
        Line(cx, ax.top, cx, ax.top + ax.height, MUTED_COLOR, 1.0, "zero"),
    )
    xs, ys = ax.x(residuals[:, 0]), ax.y(residuals[:, 1])
    positions = data.view_positions()
    for x, y, position in zip(xs, ys, positions):
        if math.isfinite(x) and math.isfinite(y):
            fig.add(Circle(float(x), float(y), 2.2, view_color(position), True, 1.0, "residual", 0.75))
    radius = float(ax.x(data.rms_px) - ax.x(0.0))
    fig.add(Circle(cx, cy, radius, REFERENCE_COLOR, False, 1.5, "rms-circle"))
    return fig


def per_view_rms_figure(data, width: int = 560, height: int = 520) -> Figure:
    """One bar per used view: its RMS reprojection error, with the overall RMS as a line.

    A bar far above the line is a view worth looking at (blur, a wrong pose, a
    partially misdetected board). When the report names its views (image
    files), the bars are horizontal, labelled by name, in natural order
    (``Image2`` before ``Image10``); otherwise by solver input index.
    """
    fig = Figure(
        width, height, "RMS error per view", f"per-view RMS (per 2-D point); line: overall RMS {data.rms_px:.3f} px"
    )
    _title(fig)
    rms = data.per_view_rms_px
    if rms.size == 0:
        return _no_data(fig, "no per-view RMS in this report")
    top_value = float(np.nanmax(rms)) if np.any(np.isfinite(rms)) else 1.0
    top_value = max(top_value, data.rms_px) * 1.15 or 1.0
    names = data.view_names()
    labels = [names.get(v, "") for v in data.views_used]
    if any(labels):
        return _per_view_rms_named(fig, data, rms, labels, top_value)
    left, top, w, h = _plot_area(fig)
    n = rms.size
    ax = Axes(left, top, w, h, (-0.5, n - 0.5), (0.0, top_value))
    label_every = max(1, int(math.ceil(n / 15)))
    ax.frame(fig, "view (input index)", "RMS (px)", xticks=[])
    slot = w / n
    bar_w = max(1.0, 0.75 * slot)
    base = float(ax.y(0.0))
    for i, value in enumerate(rms):
        x_mid = float(ax.x(i))
        if math.isfinite(value):
            y = float(ax.y(value))
            fig.add(Rect(x_mid - bar_w / 2, y, bar_w, base - y, view_color(i), None, 1.0, "bar"))
        if i % label_every == 0:
            fig.add(Text(x_mid, base + 17, str(data.views_used[i]), anchor="middle", role="tick-label"))
    y_rms = float(ax.y(data.rms_px))
    fig.add(Line(ax.left, y_rms, ax.left + ax.width, y_rms, REFERENCE_COLOR, 1.5, "rms-line", dashed=True))
    return fig


def _natural_key(name: str) -> tuple:
    import re

    return tuple((0, int(p), "") if p.isdigit() else (1, 0, p.lower()) for p in re.split(r"(\d+)", name))


#: Width of a label character, figure pixels (11 px Helvetica / OpenCV's simplex font).
_CHAR_PX = 7.0


def _per_view_rms_named(fig: Figure, data, rms: np.ndarray, labels: list[str], top_value: float) -> Figure:
    """Horizontal bars, one row per view, its name at the left, in natural name order."""
    order = sorted(range(len(labels)), key=lambda i: _natural_key(labels[i]))
    longest = max(len(label) for label in labels)
    label_w = min(fig.width * 0.5, _CHAR_PX * longest + 12)
    left, top, w, h = _plot_area(fig)
    left, w = label_w + 8, fig.width - label_w - 8 - MARGIN["right"]
    n = len(order)
    ax = Axes(left, top, w, h, (0.0, top_value), (-0.5, n - 0.5), y_down=True)
    ax.frame(fig, "RMS (px)", "view", yticks=[])
    slot = h / n
    bar_h = max(1.0, 0.75 * slot)
    label_every = max(1, int(math.ceil(n / max(1.0, h / 13.0))))
    base = float(ax.x(0.0))
    for row, i in enumerate(order):
        y_mid = float(ax.y(row))
        if math.isfinite(rms[i]):
            fig.add(Rect(base, y_mid - bar_h / 2, float(ax.x(rms[i])) - base, bar_h, view_color(i), None, 1.0, "bar"))
        if row % label_every == 0:
            fig.add(Text(left - 6, y_mid + 4, labels[i], anchor="end", role="tick-label"))
    x_rms = float(ax.x(data.rms_px))
    fig.add(Line(x_rms, ax.top, x_rms, ax.top + ax.height, REFERENCE_COLOR, 1.5, "rms-line", dashed=True))
    return fig


def projection_uncertainty_figure(data, width: int = 560, height: int = 520) -> Figure:
    """mrcal's picture: the reprojection uncertainty over the image, one cell of the grid each.

    Where it is large the calibration is extrapolated: hold the board there.
    """
    grid = data.raw.get("projection_uncertainty") or {}
    std = grid.get("std_px")
    fig = Figure(
        width,
        height,
        "Projection uncertainty",
        grid.get("what", "worst-direction 1-sigma reprojection uncertainty (px)"),
    )
    _title(fig)
    if not std:
        return _no_data(fig, "no projection uncertainty in this report")
    values = np.array(_none_to_nan(std), dtype=float)
    width_px, height_px = data.image_size
    left, top, w, h = _plot_area(fig)
    pw, ph = _fit_rect(w, h, width_px / height_px)
    ax = Axes(left + (w - pw) / 2, top, pw, ph, (-0.5, width_px - 0.5), (-0.5, height_px - 0.5), y_down=True)
    rows, cols = values.shape
    finite = values[np.isfinite(values)]
    low, high = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    # logarithmic colours: the corners can be 100x the centre
    span = math.log(max(high, 1e-12) / max(low, 1e-12)) or 1.0
    cell_w, cell_h = pw / cols, ph / rows
    for r in range(rows):
        for c in range(cols):
            value = values[r, c]
            color = _ramp(math.log(max(value, 1e-12) / max(low, 1e-12)) / span) if math.isfinite(value) else "#dddddd"
            fig.add(Rect(ax.left + c * cell_w, ax.top + r * cell_h, cell_w, cell_h, color, None, 1.0, "uncertainty"))
            if math.isfinite(value) and (r % 2 == 0 and c % 2 == 0):
                fig.add(
                    Text(
                        ax.left + (c + 0.5) * cell_w,
                        ax.top + (r + 0.5) * cell_h + 4,
                        f"{value:.2g}",
                        size=9,
                        anchor="middle",
                        role="uncertainty-label",
                    )
                )
    ax.frame(
        fig,
        f"u (px); {low:.3g}-{high:.3g} px (log colours) at {grid.get('distance_m', float('nan')):.3g} m",
        "v (px)",
        grid=False,
    )
    return fig


def _none_to_nan(value):
    if value is None:
        return float("nan")
    if isinstance(value, list):
        return [_none_to_nan(v) for v in value]
    return value


def coverage_figure(data, width: int = 560, height: int = 520, grid: tuple[int, int] = (6, 4)) -> Figure:
    """Where the used corners fell in the image, over the coverage grid the gates count.

    Corners only in the middle leave the distortion at the borders to
    extrapolation; empty cells say where to hold the board next time.
    """
    from ..core.coverage import grid_hits

    width_px, height_px = data.image_size
    fig = Figure(
        width,
        height,
        "Coverage",
        f"corners of the used views in the {width_px}x{height_px} image, coloured by view; "
        f"shading: corners per cell of a {grid[0]}x{grid[1]} grid",
    )
    _title(fig)
    points = data.observed_points()
    if points is None:
        return _no_data(fig, "no image points in this report (write it with camcal calibrate --report)")
    left, top, w, h = _plot_area(fig)
    pw, ph = _fit_rect(w, h, width_px / height_px)
    ax = Axes(left + (w - pw) / 2, top, pw, ph, (-0.5, width_px - 0.5), (-0.5, height_px - 0.5), y_down=True)
    hits = grid_hits([points], data.image_size, grid)
    peak = max(int(hits.max()), 1)
    cols, rows = grid
    cell_w, cell_h = pw / cols, ph / rows
    for r in range(rows):
        for c in range(cols):
            shade = hits[r, c] / peak
            fig.add(
                Rect(
                    ax.left + c * cell_w,
                    ax.top + r * cell_h,
                    cell_w,
                    cell_h,
                    _blend("#ffffff", "#9ecae1", shade) if hits[r, c] else "#fbe3e3",
                    GRID_COLOR,
                    1.0,
                    "cell" if hits[r, c] else "empty-cell",
                )
            )
    ax.frame(fig, "u (px)", "v (px)", grid=False)
    positions = data.view_positions()
    xs, ys = ax.x(points[:, 0]), ax.y(points[:, 1])
    for x, y, position in zip(xs, ys, positions):
        fig.add(Circle(float(x), float(y), 1.8, view_color(position), True, 1.0, "corner", 0.85))
    return fig


def distortion_field(data, nx: int = 16, ny: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Where the lens moves image points, on a grid over the image.

    Returns
    -------
    uv_distorted : (M, 2)
        Grid pixels of the real (distorted) image.
    displacement : (M, 2)
        ``uv_distorted - uv_pinhole``: from where an ideal pinhole camera with
        the same K would image each ray, to where the lens images it, pixels.
        Rows where the model has no inverse are dropped.
    """
    from ..core.projection import undistort_points

    width_px, height_px = data.image_size
    u = (np.arange(nx) + 0.5) * width_px / nx - 0.5
    v = (np.arange(ny) + 0.5) * height_px / ny - 0.5
    uu, vv = np.meshgrid(u, v)
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    if data.distortion.model == "none" or not np.any(data.distortion.as_array()):
        return uv, np.zeros_like(uv)
    xy = undistort_points(uv, data.intrinsics, data.distortion)
    K = data.intrinsics.K
    pinhole = np.stack([K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2], K[1, 1] * xy[:, 1] + K[1, 2]], axis=1)
    displacement = uv - pinhole
    keep = np.all(np.isfinite(displacement), axis=1)
    return uv[keep], displacement[keep]


def distortion_figure(data, width: int = 560, height: int = 520, nx: int = 16, ny: int = 12) -> Figure:
    """The estimated lens distortion: arrows from the pinhole image point to the real one, shaded by size."""
    uv, disp = distortion_field(data, nx, ny)
    magnitude = np.hypot(disp[:, 0], disp[:, 1]) if disp.size else np.zeros(0)
    peak = float(magnitude.max()) if magnitude.size else 0.0
    width_px, height_px = data.image_size
    cell = min(width_px / nx, height_px / ny)
    scale = 0.9 * cell / peak if peak > 0 else 1.0
    fig = Figure(
        width,
        height,
        f"Distortion field ({data.distortion.model})",
        f"arrows: pinhole position -> distorted position, drawn x{scale:.3g}; "
        f"shading: displacement, 0 to {peak:.1f} px",
    )
    _title(fig)
    left, top, w, h = _plot_area(fig)
    pw, ph = _fit_rect(w - 64, h, width_px / height_px)  # room for the colour bar
    ax = Axes(left + (w - 64 - pw) / 2, top, pw, ph, (-0.5, width_px - 0.5), (-0.5, height_px - 0.5), y_down=True)
    cw, ch = pw / nx, ph / ny
    for (u, v), m in zip(uv, magnitude):
        fig.add(
            Rect(
                float(ax.x(u)) - cw / 2,
                float(ax.y(v)) - ch / 2,
                cw,
                ch,
                _ramp(m / peak if peak > 0 else 0.0),
                None,
                1.0,
                "magnitude",
            )
        )
    ax.frame(fig, "u (px)", "v (px)", grid=False)
    for (u, v), (du, dv) in zip(uv, disp):
        # arrow drawn in image pixels, scaled for visibility
        x0, y0 = float(ax.x(u - scale * du)), float(ax.y(v - scale * dv))
        fig.add(Arrow(x0, y0, float(ax.x(u)), float(ax.y(v)), "#222222", 1.1, "arrow"))
    fig.add(
        Circle(
            float(ax.x(data.intrinsics.cx)),
            float(ax.y(data.intrinsics.cy)),
            4.0,
            REFERENCE_COLOR,
            False,
            2.0,
            "principal-point",
        )
    )
    # colour bar
    bar_left = ax.left + ax.width + 14
    steps = 24
    for i in range(steps):
        frac = 1.0 - (i + 0.5) / steps
        fig.add(Rect(bar_left, ax.top + i * ph / steps, 12, ph / steps + 0.5, _ramp(frac), None, 1.0, "colorbar"))
    fig.add(
        Rect(bar_left, ax.top, 12, ph, None, AXIS_COLOR, 1.0, "frame"),
        Text(bar_left + 16, ax.top + 10, f"{peak:.1f} px", size=11, role="tick-label"),
        Text(bar_left + 16, ax.top + ph, "0", size=11, role="tick-label"),
    )
    if peak == 0:
        fig.add(
            Text(ax.left + pw / 2, ax.top + ph / 2, "no distortion", color=MUTED_COLOR, anchor="middle", role="note")
        )
    return fig


def all_figures(data, width: int = 560, height: int = 520) -> list[Figure]:
    """The pictures of a report, in page order, each ``width`` x ``height`` pixels."""
    return [
        residual_scatter_figure(data, width, height),
        per_view_rms_figure(data, width, height),
        coverage_figure(data, width, height),
        distortion_figure(data, width, height),
        projection_uncertainty_figure(data, width, height),
    ]


# ----------------------------------------------------------------------------- colours


def hex_to_rgb(color: str) -> tuple[int, int, int]:
    color = color.lstrip("#")
    return int(color[0:2], 16), int(color[2:4], 16), int(color[4:6], 16)


def _rgb_to_hex(rgb) -> str:
    return "#" + "".join(f"{int(round(max(0, min(255, c)))):02x}" for c in rgb)


def _blend(a: str, b: str, t: float) -> str:
    t = float(min(1.0, max(0.0, t)))
    ra, rb = hex_to_rgb(a), hex_to_rgb(b)
    return _rgb_to_hex([x + (y - x) * t for x, y in zip(ra, rb)])


_RAMP = ("#ffffcc", "#ffeda0", "#fed976", "#feb24c", "#fd8d3c", "#fc4e2a", "#e31a1c")


def _ramp(t: float) -> str:
    """Sequential yellow-to-red colour of ``t`` in [0, 1] (ColorBrewer YlOrRd)."""
    t = float(min(1.0, max(0.0, t))) * (len(_RAMP) - 1)
    i = min(int(t), len(_RAMP) - 2)
    return _blend(_RAMP[i], _RAMP[i + 1], t - i)
