"""The calibration a drift check scores new views against (:class:`DeployedCalibration`).

Built from a :class:`~camcal_ros.core.result.CalibrationResult` (what the node
publishes) or from a camera YAML and the JSON report ``camcal calibrate
--report`` wrote with it. Frames: ``T_a_b`` maps points of frame ``b`` into
frame ``a``; units pixels, metres, radians.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .errors import FileFormatError, InvalidInputError
from .intrinsics import Distortion, Intrinsics

__all__ = ["MODES", "DeployedCalibration"]

#: ``CalibrationResult.mode`` values: no poses, eye-to-hand, eye-in-hand.
MODES = ("planar", "known_poses", "camera_on_tracked")


def _transform_or_none(value, name: str) -> np.ndarray | None:
    if value is None:
        return None
    T = np.asarray(value, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InvalidInputError(f"{name} must be a finite (4, 4) transform, got shape {T.shape}")
    T = T.copy()
    T.setflags(write=False)
    return T


@dataclass(frozen=True, eq=False)
class DeployedCalibration:
    """What the drift check needs to know about the calibration in use.

    Attributes
    ----------
    intrinsics : Intrinsics
        Pixels.
    distortion : Distortion
    image_size : (int, int)
        ``(width, height)``, pixels.
    mode : str
        ``"planar"``, ``"known_poses"`` (eye-to-hand: static camera, target on
        the tracked frame) or ``"camera_on_tracked"`` (eye-in-hand).
    sigma_px : float
        Pixel noise per coordinate estimated at calibration time.
    degrees_of_freedom : int
        Of that estimate (``2N - P``); 0 if unknown (then ``sigma_px`` counts as exact).
    parameter_names : tuple of str
        Order of ``covariance`` (:attr:`CalibrationResult.parameter_names`).
    covariance : (P, P) array
        Of the deployed parameters; zeros if unknown (the calibration is then
        taken as exact, which makes the check stricter than it should be).
    T_camera_world : (4, 4) array or None
        ``known_poses``: maps world points into the camera optical frame.
    T_tracked_target : (4, 4) array or None
        ``known_poses``: the target on the tracked frame (identity if None).
    T_camera_tracked : (4, 4) array or None
        ``camera_on_tracked``: maps tracked-frame points into the camera frame.
    T_world_target : (4, 4) array or None
        ``camera_on_tracked``: the fixed target in the world (identity if None).
    pose_sigma_m, pose_sigma_rad : float
        Tracker noise per axis the calibration modelled (0: exact poses); the new
        views' poses are assumed as noisy.
    """

    intrinsics: Intrinsics
    distortion: Distortion
    image_size: tuple[int, int]
    mode: str
    sigma_px: float
    degrees_of_freedom: int
    parameter_names: tuple[str, ...]
    covariance: np.ndarray
    T_camera_world: np.ndarray | None = None
    T_tracked_target: np.ndarray | None = None
    T_camera_tracked: np.ndarray | None = None
    T_world_target: np.ndarray | None = None
    pose_sigma_m: float = 0.0
    pose_sigma_rad: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise InvalidInputError(f"mode must be one of {MODES}, got {self.mode!r}")
        if not (math.isfinite(self.sigma_px) and self.sigma_px > 0):
            raise InvalidInputError(
                f"sigma_px must be a positive pixel noise, got {self.sigma_px!r}; take it from the calibration report"
            )
        names = tuple(str(n) for n in self.parameter_names)
        cov = np.asarray(self.covariance, dtype=float)
        if cov.shape != (len(names), len(names)) or not np.all(np.isfinite(cov)):
            raise InvalidInputError(
                f"covariance must be a finite ({len(names)}, {len(names)}) array for parameter_names, got {cov.shape}"
            )
        cov = 0.5 * (cov + cov.T)
        cov.setflags(write=False)
        object.__setattr__(self, "parameter_names", names)
        object.__setattr__(self, "covariance", cov)
        object.__setattr__(self, "image_size", (int(self.image_size[0]), int(self.image_size[1])))
        object.__setattr__(self, "degrees_of_freedom", max(0, int(self.degrees_of_freedom)))
        for name in ("T_camera_world", "T_tracked_target", "T_camera_tracked", "T_world_target"):
            object.__setattr__(self, name, _transform_or_none(getattr(self, name), name))
        if self.mode == "known_poses" and self.T_camera_world is None:
            raise InvalidInputError("known_poses mode needs T_camera_world (the deployed extrinsic)")
        if self.mode == "camera_on_tracked" and self.T_camera_tracked is None:
            raise InvalidInputError("camera_on_tracked mode needs T_camera_tracked (the deployed extrinsic)")
        for name in ("pose_sigma_m", "pose_sigma_rad"):
            value = float(getattr(self, name) or 0.0)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidInputError(f"{name} must be >= 0, got {value!r}")
            object.__setattr__(self, name, value)

    @property
    def extrinsic_name(self) -> str:
        """``"T_camera_world"``, ``"T_camera_tracked"`` or "" (planar)."""
        return {"known_poses": "T_camera_world", "camera_on_tracked": "T_camera_tracked"}.get(self.mode, "")

    @property
    def offset_name(self) -> str:
        """``"T_tracked_target"``, ``"T_world_target"`` or "" (planar)."""
        return {"known_poses": "T_tracked_target", "camera_on_tracked": "T_world_target"}.get(self.mode, "")

    @property
    def extrinsic(self) -> np.ndarray | None:
        return getattr(self, self.extrinsic_name) if self.extrinsic_name else None

    @property
    def offset(self) -> np.ndarray:
        value = getattr(self, self.offset_name) if self.offset_name else None
        return np.eye(4) if value is None else np.asarray(value)

    def intrinsics_only(self) -> DeployedCalibration:
        """The planar view of this calibration: intrinsics and distortion with the
        extrinsic marginalised (the covariance's sub-block)."""
        keep = [i for i, n in enumerate(self.parameter_names) if "." not in n]
        return replace(
            self,
            mode="planar",
            parameter_names=tuple(self.parameter_names[i] for i in keep),
            covariance=self.covariance[np.ix_(keep, keep)],
            T_camera_world=None,
            T_tracked_target=None,
            T_camera_tracked=None,
            T_world_target=None,
            pose_sigma_m=0.0,
            pose_sigma_rad=0.0,
        )

    @classmethod
    def from_result(cls, result: Any) -> DeployedCalibration:
        """From a :class:`~camcal_ros.core.result.CalibrationResult` (what the node publishes)."""
        return cls(
            intrinsics=result.intrinsics,
            distortion=result.distortion,
            image_size=tuple(result.image_size),
            mode=result.mode,
            sigma_px=float(result.sigma_px),
            degrees_of_freedom=int(result.degrees_of_freedom),
            parameter_names=tuple(result.parameter_names),
            covariance=np.asarray(result.covariance),
            T_camera_world=result.T_camera_world,
            T_tracked_target=result.T_tracked_target,
            T_camera_tracked=result.T_camera_tracked,
            T_world_target=result.T_world_target,
            pose_sigma_m=float(result.pose_sigma_m or 0.0),
            pose_sigma_rad=float(result.pose_sigma_rad or 0.0),
        )

    @classmethod
    def from_report(cls, report: Mapping[str, Any], calibration: Any = None) -> DeployedCalibration:
        """From the JSON report of ``camcal calibrate --report`` (a dict).

        Keys read (top level, or under ``"result"`` / ``"calibration"`` if a
        later schema nests them): ``mode``, ``image_size``, ``intrinsics``
        (``fx fy cx cy skew``), ``distortion`` (``model``, ``coefficients``),
        ``sigma_px``, ``degrees_of_freedom``, ``parameter_names``, ``covariance``,
        ``T_camera_world`` / ``T_tracked_target`` / ``T_camera_tracked`` /
        ``T_world_target``, ``pose_sigma_m``, ``pose_sigma_rad``. Missing
        ``degrees_of_freedom``: ``sigma_px`` counts as exact; missing
        ``covariance``: the calibration counts as exact.

        ``calibration`` (a :class:`~camcal_ros.core.camera_yaml.CameraCalibration`,
        the deployed YAML) supplies the intrinsics, distortion and image size;
        the report must agree with it.

        Raises
        ------
        FileFormatError
            A key the check needs is missing or malformed, or the report is not
            the one of ``calibration``.
        """
        doc: Mapping[str, Any] = report
        for key in ("result", "calibration"):
            if "sigma_px" not in doc and isinstance(doc.get(key), Mapping):
                doc = doc[key]

        def need(key: str) -> Any:
            if doc.get(key) is None:
                raise FileFormatError(
                    f"calibration report has no {key!r}; write it with `camcal calibrate BAG --report report.json`"
                )
            return doc[key]

        try:
            mode = str(doc.get("mode", "planar"))
            sigma_px = float(need("sigma_px"))
            dof = int(doc.get("degrees_of_freedom") or 0)
            names = tuple(str(n) for n in doc.get("parameter_names") or ())
            cov = np.asarray(doc.get("covariance") if names else np.zeros((0, 0)), dtype=float)
            if calibration is not None:
                intrinsics, distortion = calibration.intrinsics, calibration.distortion
                size = tuple(calibration.image_size)
            else:
                intr, dist = need("intrinsics"), need("distortion")
                intrinsics = Intrinsics(
                    float(intr["fx"]),
                    float(intr["fy"]),
                    float(intr["cx"]),
                    float(intr["cy"]),
                    float(intr.get("skew", 0)),
                )
                distortion = Distortion(str(dist["model"]), tuple(float(c) for c in dist["coefficients"]))
                size = tuple(int(v) for v in need("image_size"))
            if calibration is not None and doc.get("intrinsics") is not None:
                _check_same_camera(doc, intrinsics, distortion, size)
            return cls(
                intrinsics=intrinsics,
                distortion=distortion,
                image_size=(int(size[0]), int(size[1])),
                mode=mode,
                sigma_px=sigma_px,
                degrees_of_freedom=dof,
                parameter_names=names,
                covariance=cov.reshape(len(names), len(names)) if names else np.zeros((0, 0)),
                T_camera_world=doc.get("T_camera_world"),
                T_tracked_target=doc.get("T_tracked_target"),
                T_camera_tracked=doc.get("T_camera_tracked"),
                T_world_target=doc.get("T_world_target"),
                pose_sigma_m=float(doc.get("pose_sigma_m") or 0.0),
                pose_sigma_rad=float(doc.get("pose_sigma_rad") or 0.0),
            )
        except FileFormatError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(
                f"calibration report is malformed ({type(exc).__name__}: {exc}); "
                "write it again with `camcal calibrate BAG --report report.json`"
            ) from exc


def _check_same_camera(doc: Mapping[str, Any], intrinsics: Intrinsics, distortion: Distortion, size) -> None:
    intr = doc["intrinsics"]
    reported = np.array([float(intr[n]) for n in ("fx", "fy", "cx", "cy")])
    deployed = intrinsics.as_array()[:4]
    # the YAML keeps ~9 significant digits; a different calibration differs far more
    same = np.allclose(reported, deployed, rtol=1e-6, atol=1e-6 * deployed[0])
    if doc.get("image_size") is not None:
        same = same and tuple(int(v) for v in doc["image_size"]) == tuple(size)
    dist = doc.get("distortion") or {}
    if dist.get("model") not in (None, distortion.model):
        same = False
    if not same:
        raise FileFormatError(
            "the calibration report does not belong to the camera YAML (intrinsics "
            f"{np.round(reported, 3).tolist()} vs {np.round(deployed, 3).tolist()}); pass the report written "
            "together with that YAML"
        )
