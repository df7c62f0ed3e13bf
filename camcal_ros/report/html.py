"""A self-contained HTML report: inline SVG pictures and tables, no scripts, no external files."""

from __future__ import annotations

from html import escape

from .plots import Arrow, Circle, Figure, Line, Rect, Text, all_figures
from .tables import parameter_table, summary_lines

_STYLE = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; color: #222; margin: 24px; max-width: 1240px; }
h1 { font-size: 22px; margin-bottom: 4px; }
p.summary { margin: 2px 0; }
table.parameters { border-collapse: collapse; margin: 16px 0; font-variant-numeric: tabular-nums; }
table.parameters th, table.parameters td { padding: 3px 12px; border-bottom: 1px solid #ddd; text-align: right; }
table.parameters th:first-child, table.parameters td:first-child { text-align: left; }
div.figures { display: flex; flex-wrap: wrap; gap: 16px; }
figure { margin: 0; border: 1px solid #e4e4e4; padding: 6px; }
figcaption { font-size: 13px; color: #555; max-width: 560px; }
svg text { font-family: Helvetica, Arial, sans-serif; }
footer { margin-top: 20px; font-size: 12px; color: #777; }
"""


def _num(value: float) -> str:
    text = f"{float(value):.2f}"
    return text.rstrip("0").rstrip(".") if "." in text else text


def figure_to_svg(fig: Figure, element_id: str = "") -> str:
    """One ``<svg>`` element; each primitive's ``role`` is its ``class``."""
    marker = f"arrowhead-{element_id or 'fig'}"
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="plot" id="{escape(element_id)}" width="{fig.width}" '
        f'height="{fig.height}" viewBox="0 0 {fig.width} {fig.height}" role="img" aria-label="{escape(fig.title)}">',
        f'<defs><marker id="{marker}" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="5" markerHeight="5" '
        'orient="auto-start-reverse"><path d="M 0 0 L 10 5 L 0 10 z" fill="#222222"/></marker></defs>',
        f'<rect class="background" x="0" y="0" width="{fig.width}" height="{fig.height}" fill="#ffffff"/>',
    ]
    for item in fig.items:
        role = escape(item.role)
        if isinstance(item, Line):
            dash = ' stroke-dasharray="6 4"' if item.dashed else ""
            out.append(
                f'<line class="{role}" x1="{_num(item.x1)}" y1="{_num(item.y1)}" x2="{_num(item.x2)}" '
                f'y2="{_num(item.y2)}" stroke="{item.color}" stroke-width="{_num(item.width)}"{dash}/>'
            )
        elif isinstance(item, Arrow):
            out.append(
                f'<line class="{role}" x1="{_num(item.x1)}" y1="{_num(item.y1)}" x2="{_num(item.x2)}" '
                f'y2="{_num(item.y2)}" stroke="{item.color}" stroke-width="{_num(item.width)}" '
                f'marker-end="url(#{marker})"/>'
            )
        elif isinstance(item, Circle):
            paint = (
                f'fill="{item.color}" fill-opacity="{_num(item.opacity)}"'
                if item.fill
                else f'fill="none" stroke="{item.color}" stroke-width="{_num(item.width)}"'
            )
            out.append(f'<circle class="{role}" cx="{_num(item.x)}" cy="{_num(item.y)}" r="{_num(item.r)}" {paint}/>')
        elif isinstance(item, Rect):
            fill = f'fill="{item.fill}"' if item.fill else 'fill="none"'
            stroke = f' stroke="{item.stroke}" stroke-width="{_num(item.width)}"' if item.stroke else ""
            out.append(
                f'<rect class="{role}" x="{_num(item.x)}" y="{_num(item.y)}" width="{_num(max(item.w, 0))}" '
                f'height="{_num(max(item.h, 0))}" {fill}{stroke}/>'
            )
        elif isinstance(item, Text):
            weight = ' font-weight="bold"' if item.bold else ""
            out.append(
                f'<text class="{role}" x="{_num(item.x)}" y="{_num(item.y)}" font-size="{_num(item.size)}" '
                f'fill="{item.color}" text-anchor="{item.anchor}"{weight}>{escape(item.text)}</text>'
            )
    out.append("</svg>")
    return "\n".join(out)


_FIGURE_IDS = ("residuals", "per-view-rms", "coverage", "distortion", "projection-uncertainty")


def render_html(data) -> str:
    """The whole report page (one self-contained file).

    Parameters
    ----------
    data : ReportData
    """
    header, rows = parameter_table(data)
    table = ['<table class="parameters">', "<tr>" + "".join(f"<th>{escape(h)}</th>" for h in header) + "</tr>"]
    for row in rows:
        table.append("<tr>" + "".join(f"<td>{escape(c)}</td>" for c in row) + "</tr>")
    table.append("</table>")
    figures = []
    for element_id, fig in zip(_FIGURE_IDS, all_figures(data)):
        figures.append(
            f"<figure>{figure_to_svg(fig, element_id)}<figcaption>{escape(fig.caption)}</figcaption></figure>"
        )
    summary = "\n".join(f'<p class="summary">{escape(line)}</p>' for line in summary_lines(data))
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>camcal calibration report: {escape(data.source)}</title>\n<style>{_STYLE}</style>\n</head>\n<body>\n"
        "<h1>Camera calibration report</h1>\n"
        f'{summary}\n{"".join(table)}\n<div class="figures">\n' + "\n".join(figures) + "\n</div>\n"
        f"<footer>camcal report from {escape(data.source)}</footer>\n</body>\n</html>\n"
    )
