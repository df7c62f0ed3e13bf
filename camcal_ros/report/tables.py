"""The report's text: summary lines and the parameter table, shared by HTML and PNG."""

from __future__ import annotations

import math


def fmt(value: float | None, digits: int = 6) -> str:
    if value is None or not isinstance(value, (int, float)) or not math.isfinite(value):
        return "-"
    return f"{value:.{digits}g}"


def fmt_signed(value: float | None, digits: int = 3) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:+.{digits}g}"


def result_table(result, comparison: dict | None = None) -> str:
    """The CLIs' parameter table of a :class:`CalibrationResult`: value, formal 1σ,
    cross-validated 1σ (and truth, error, error/σ with a ``comparison`` from
    :func:`camcal_ros.report.truth.compare_with_truth`)."""
    from ..commands._console import format_table
    from .schema import format_std

    truth_rows = {r["name"]: r for r in (comparison or {}).get("parameters", [])}
    values = {
        **{n: getattr(result.intrinsics, n) for n in ("fx", "fy", "cx", "cy", "skew")},
        **dict(zip(result.distortion.names, result.distortion.coefficients)),
    }
    header = ["parameter", "value", "std (1σ)", "cross-validated std"]
    if truth_rows:
        header += ["truth", "error", "error/σ"]
    rows = []
    for name, value in values.items():
        std = result.std.get(name)
        line = [name, fmt(value), "fixed" if std is None else format_std(std)]
        line.append("" if std is None else format_std(result.std_cross_validation.get(name)))
        if truth_rows:
            t = truth_rows.get(name)
            line += (
                ["-", "-", "-"]
                if t is None
                else [
                    fmt(t["truth"]),
                    f"{t['error']:+.3g}",
                    "-" if t["error_sigma"] is None else f"{t['error_sigma']:+.2f}",
                ]
            )
        rows.append(line)
    text = format_table(rows, header)
    reason = (result.cross_validation or {}).get("reason")
    if reason:
        text += f"\n(cross-validated std: {reason})"
    return text


def parameter_table(data) -> tuple[list[str], list[list[str]]]:
    """Header and rows: parameter, value, ± std (and truth, error, error/σ when the report has a truth)."""
    rows = data.parameter_rows()
    with_truth = any(r["truth"] is not None for r in rows)
    header = ["parameter", "value", "± std (1σ)", "± cross-validated"] + (
        ["truth", "error", "error / σ"] if with_truth else []
    )
    out = []
    cv = data.raw.get("std_cross_validation") or {}
    undetermined = set(data.raw.get("std_undetermined") or ())
    for r in rows:
        if r["name"] in undetermined:
            line = [r["name"], fmt(r["value"]), "inf", "inf"]
        else:
            line = [r["name"], fmt(r["value"]), "fixed" if r["std"] is None else fmt(r["std"], 3)]
            line.append("" if r["std"] is None else fmt(cv.get(r["name"]), 3))
        if with_truth:
            sigma = r["error_sigma"]
            line += [fmt(r["truth"]), fmt_signed(r["error"]), "-" if sigma is None else f"{sigma:+.2f}"]
        out.append(line)
    return header, out


def summary_lines(data) -> list[str]:
    """A few sentences a person reads first."""
    doc = data.raw
    w, h = data.image_size
    from .schema import summary_line

    lines = [
        f"{doc.get('mode', 'calibration')} calibration of a {w}x{h} camera, {data.distortion.model} model",
        summary_line(doc),
        f"RMS reprojection error {data.rms_px:.4f} px per 2-D point over {data.residuals.shape[0]} corners "
        f"in {len(data.views_used)} views"
        + (
            f"; {len(doc.get('views_rejected') or [])} views rejected by the solver"
            if doc.get("views_rejected")
            else ""
        ),
    ]
    T = doc.get("T_camera_world")
    if T is not None:
        import numpy as np

        from ..core.transforms import invert_transform

        p = invert_transform(np.asarray(T, dtype=float))[:3, 3]
        lines.append(f"camera position in the world frame ({p[0]:+.4f}, {p[1]:+.4f}, {p[2]:+.4f}) m")
    comparison = data.truth_comparison or {}
    ext = comparison.get("extrinsic")
    if ext:
        maha = ext.get("mahalanobis")
        lines.append(
            f"extrinsic vs ground truth: translation {ext['translation_error_mm']:.2f} mm, rotation "
            f"{ext['rotation_error_deg']:.4f} deg" + ("" if maha is None else f" ({maha:.2f}σ, 6 dof)")
        )
    recording = doc.get("source") if (doc.get("source") or {}).get("kind") == "recording" else doc.get("recording")
    if isinstance(recording, dict):
        line = (
            f"recording {recording.get('path', '?')}: {recording.get('images', '?')} images, "
            f"{recording.get('poses', 0)} poses"
        )
        if recording.get("damaged"):
            line += " - DAMAGED, calibrated on the part that survives"
        lines.append(line)
    source = doc.get("source") or {}
    if source.get("kind") == "images":
        lines.append(f"images from {source.get('directory', '?')}")
    for advice in (doc.get("model_diagnostics") or {}).get("advice") or []:
        lines.append(f"model check: {advice}")
    views = doc.get("views")
    if isinstance(views, dict) and isinstance(views.get("frames_rejected"), dict) and views["frames_rejected"]:
        lines.append(
            "frames rejected: "
            + ", ".join(
                f"{reason} {count}" for reason, count in sorted(views["frames_rejected"].items(), key=lambda kv: -kv[1])
            )
        )
    return lines
