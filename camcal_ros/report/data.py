"""What a calibration report JSON holds, checked and as arrays.

The JSON is :func:`camcal_ros.report.schema.build_report`'s (versioned:
``report_version``; :func:`~camcal_ros.report.schema.check_version` refuses a
version this package does not know). Reports without a version (written
before it existed: the plain :meth:`CalibrationResult.to_dict`) are read as
version 0. What the pictures use besides the result:

``image_points``
    (N, 2) observed pixel of every residual row; without it (and without
    ``views.observations``) there is no coverage map.
``views.observations``
    Per solver input view: ``image_points``, ``stamp_ns``, ...
``truth_comparison``
    Errors against the ground truth of a synthetic recording.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import FileFormatError
from ..core.intrinsics import Distortion, Intrinsics

#: Keys every report has (those of CalibrationResult.to_dict that the pictures need).
REQUIRED_KEYS: tuple[str, ...] = (
    "image_size",
    "intrinsics",
    "distortion",
    "rms_px",
    "per_view_rms_px",
    "views_used",
    "residuals",
    "residual_view",
    "residual_point",
)


def _nan_for_none(value: Any) -> Any:
    # to_dict writes non-finite floats as null
    if value is None:
        return float("nan")
    if isinstance(value, list):
        return [_nan_for_none(v) for v in value]
    return value


def _array(value: Any, shape_tail: tuple[int, ...], name: str, source: str) -> np.ndarray:
    try:
        array = np.array(_nan_for_none(value), dtype=float)
    except (TypeError, ValueError):
        raise FileFormatError(f"{source}: '{name}' is not an array of numbers") from None
    if array.size == 0:
        return array.reshape((0,) + shape_tail)
    if array.ndim != 1 + len(shape_tail) or array.shape[1:] != shape_tail:
        expected = ", ".join(["N"] + [str(s) for s in shape_tail])
        raise FileFormatError(f"{source}: '{name}' has shape {array.shape}, expected ({expected})")
    return array


@dataclass(frozen=True, eq=False)
class ReportData:
    """The parts of a report the pictures and tables use.

    Attributes
    ----------
    image_size : (int, int)
        ``(width, height)``, pixels.
    intrinsics : Intrinsics
    distortion : Distortion
    rms_px : float
    per_view_rms_px : (V,) array
        In ``views_used`` order.
    views_used : tuple of int
        Solver input index of each used view.
    residuals : (N, 2) array
        ``projected - observed``, pixels.
    residual_view : (N,) int array
        Solver input view of each residual row.
    residual_point : (N,) int array
        Point within its view.
    image_points : (N, 2) array or None
        Observed pixel of each residual row (None when the report lacks it).
    raw : dict
        The whole JSON document (tables read the rest from it).
    source : str
    """

    image_size: tuple[int, int]
    intrinsics: Intrinsics
    distortion: Distortion
    rms_px: float
    per_view_rms_px: np.ndarray
    views_used: tuple[int, ...]
    residuals: np.ndarray
    residual_view: np.ndarray
    residual_point: np.ndarray
    image_points: np.ndarray | None
    raw: dict
    source: str = "<report>"

    @classmethod
    def from_dict(cls, doc: Any, source: str = "<report>") -> ReportData:
        """Check and convert a report document.

        Raises
        ------
        FileFormatError
            Naming the missing or malformed keys.
        """
        if not isinstance(doc, dict):
            raise FileFormatError(f"{source}: a calibration report is a JSON object, got {type(doc).__name__}")
        from .schema import check_version

        check_version(doc, source)
        missing = [key for key in REQUIRED_KEYS if key not in doc]
        if missing:
            raise FileFormatError(
                f"{source}: not a camcal calibration report (missing {', '.join(missing)}); write one with "
                "camcal calibrate BAG --report report.json"
            )
        try:
            width, height = (int(v) for v in doc["image_size"])
            k = doc["intrinsics"]
            intrinsics = Intrinsics(
                fx=float(k["fx"]),
                fy=float(k["fy"]),
                cx=float(k["cx"]),
                cy=float(k["cy"]),
                skew=float(k.get("skew") or 0.0),
            )
            d = doc["distortion"]
            distortion = Distortion(str(d["model"]), tuple(float(c) for c in d.get("coefficients") or ()))
            rms_px = float(doc["rms_px"]) if doc["rms_px"] is not None else float("nan")
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(
                f"{source}: malformed camera model in the report ({type(exc).__name__}: {exc})"
            ) from None
        except Exception as exc:  # the core's InvalidInputError for impossible values
            raise FileFormatError(f"{source}: invalid camera model in the report: {exc}") from None
        residuals = _array(doc["residuals"], (2,), "residuals", source)
        residual_view = np.asarray(doc["residual_view"], dtype=int).reshape(-1)
        residual_point = np.asarray(doc["residual_point"], dtype=int).reshape(-1)
        per_view = _array(doc["per_view_rms_px"], (), "per_view_rms_px", source).reshape(-1)
        views_used = tuple(int(v) for v in doc["views_used"])
        n = residuals.shape[0]
        if residual_view.shape != (n,) or residual_point.shape != (n,):
            raise FileFormatError(f"{source}: residual_view/residual_point must have {n} entries like residuals")
        if per_view.shape != (len(views_used),):
            raise FileFormatError(
                f"{source}: per_view_rms_px has {per_view.size} entries but views_used {len(views_used)}"
            )
        image_points = _image_points(doc, residual_view, residual_point, n, source)
        return cls(
            (width, height),
            intrinsics,
            distortion,
            rms_px,
            per_view,
            views_used,
            residuals,
            residual_view,
            residual_point,
            image_points,
            doc,
            source,
        )

    # -- derived

    def view_positions(self) -> np.ndarray:
        """Position of each residual row's view in ``views_used`` (its colour index)."""
        lookup = {v: i for i, v in enumerate(self.views_used)}
        return np.array([lookup.get(int(v), 0) for v in self.residual_view], dtype=int)

    def view_names(self) -> dict[int, str]:
        """Solver input index -> name (an image file) of the views that have one."""
        views = self.raw.get("views")
        observations = views.get("observations") if isinstance(views, dict) else None
        if not isinstance(observations, list):
            return {}
        return {
            int(o.get("index", i)): str(o["name"])
            for i, o in enumerate(observations)
            if isinstance(o, dict) and o.get("name")
        }

    def observed_points(self) -> np.ndarray | None:
        """(N, 2) observed pixels of the residual rows, or None if the report has none."""
        return self.image_points

    @property
    def std(self) -> dict:
        return dict(self.raw.get("std") or {})

    @property
    def truth_comparison(self) -> dict | None:
        value = self.raw.get("truth_comparison")
        return value if isinstance(value, dict) else None

    def parameter_rows(self) -> list[dict]:
        """``{name, value, std, truth, error, error_sigma}`` per intrinsic and distortion coefficient."""
        truth = {r["name"]: r for r in (self.truth_comparison or {}).get("parameters", [])}
        values = {
            **{n: getattr(self.intrinsics, n) for n in ("fx", "fy", "cx", "cy", "skew")},
            **dict(zip(self.distortion.names, self.distortion.coefficients)),
        }
        std = self.std
        rows = []
        for name, value in values.items():
            t = truth.get(name, {})
            rows.append(
                {
                    "name": name,
                    "value": float(value),
                    "std": std.get(name),
                    "truth": t.get("truth"),
                    "error": t.get("error"),
                    "error_sigma": t.get("error_sigma"),
                }
            )
        return rows


def _image_points(doc: dict, residual_view, residual_point, n: int, source: str) -> np.ndarray | None:
    if doc.get("image_points") is not None:
        points = _array(doc["image_points"], (2,), "image_points", source)
        if points.shape[0] != n:
            raise FileFormatError(f"{source}: image_points has {points.shape[0]} rows, residuals {n}")
        return points
    views = doc.get("views")
    observations = views.get("observations") if isinstance(views, dict) else None
    if not isinstance(observations, list):
        return None
    try:
        per_view = {
            int(o.get("index", i)): np.asarray(o["image_points"], dtype=float) for i, o in enumerate(observations)
        }
        return np.array([per_view[int(v)][int(p)] for v, p in zip(residual_view, residual_point)], dtype=float).reshape(
            -1, 2
        )
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise FileFormatError(f"{source}: views.observations do not match the residuals ({exc})") from None


def load_report(path: str | Path) -> ReportData:
    """Read and check a report JSON file.

    Raises
    ------
    FileFormatError
        If the file is not JSON or not a calibration report.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise FileFormatError(f"cannot read report {path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise FileFormatError(f"{path} is not JSON ({exc})") from None
    return ReportData.from_dict(doc, source=str(path))
