"""Which detected frames become calibration views.

Mature tools keep only frames that add information: ROS camera_calibration
accepts a board only if its normalised ``(x, y, size, skew)`` differs from
every accepted one by more than 0.2 (L1) and, optionally, if it is not moving;
Kalibr and mrcal drop blurred and moving frames. This module does the same, in
this order (cheapest first, each rejection with a stable *reason* key for
counting and a *detail* sentence with the numbers):

1. ``too few points``  -- fewer detected points than ``min_points``;
2. ``blurred``         -- ``Detection.sharpness`` below ``min_sharpness``;
3. ``unconfirmed motion`` / ``moving`` -- a view is taken only when the target
   is *confirmed still*: see below;
4. ``view limit``      -- ``max_views`` already accepted at this image size;
5. ``duplicate view``  -- L1 distance in ``(x, y, size, skew)`` to an accepted
   view (of the same image size) below ``min_view_difference``;
6. ``duplicate pose``  -- known-pose mode: tracked pose within
   ``min_pose_translation_m`` *and* ``min_pose_rotation_deg`` of an accepted
   view's (same image size).

Confirmed still
---------------
Motion blur, rolling shutter and, in known-pose mode, the pose-sync error all
grow with the target's speed, and one frame cannot show its speed. So a frame
is compared with the previous detection of the target (every detection, taken
or not, becomes the reference for the next one), and it passes only if

* that detection exists, is at most ``motion_window_s`` older, at the same
  image size, and shares points with this one -- otherwise the frame is
  rejected as ``unconfirmed motion`` (the first detection, or the first after
  the target was out of sight for longer than the window, or after a time
  jump): it is held as the reference, so a target held still is taken from
  its second frame on;
* the mean displacement of the shared corners is at most ``max_motion_px`` --
  otherwise ``moving``.

ROS camera_calibration's ``is_slow_moving`` refuses a frame without a previous
detection the same way. ``motion_window_s = 0`` switches the test off (every
frame counts as still), for sources that deliver isolated still images, such
as a triggered camera or a folder of photographs.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from .config import SelectionConfig
from .coverage import ViewGeometry, view_geometry
from .errors import CalibrationError
from .observations import View
from .sync import rotation_angle_rad

TOO_FEW_POINTS = "too few points"
BLURRED = "blurred"
MOVING = "moving"
UNCONFIRMED_MOTION = "unconfirmed motion"
VIEW_LIMIT = "view limit"
DUPLICATE_VIEW = "duplicate view"
DUPLICATE_POSE = "duplicate pose"
BAD_GEOMETRY = "degenerate view"


@dataclass(frozen=True)
class SelectionDecision:
    """Verdict on one candidate view.

    Attributes
    ----------
    accepted : bool
    reason : str
        Stable key of the rejection ("" if accepted), one of this module's constants.
    detail : str
        Sentence with the numbers.
    geometry : ViewGeometry or None
        The candidate's view parameters (when computed).
    """

    accepted: bool
    reason: str = ""
    detail: str = ""
    geometry: ViewGeometry | None = None


class ViewSelector:
    """Stateful view acceptance for one stream of frames.

    Use :meth:`check_frame` once per detected frame, in stamp order (it updates
    the motion reference), then :meth:`check_novelty` right before accepting (in
    known-pose mode, once the pose is known), then :meth:`accept`.

    Parameters
    ----------
    config : SelectionConfig
    use_poses : bool
        Also reject views whose tracked pose duplicates an accepted one.

    Notes
    -----
    Not thread-safe on its own; the session calls it under its lock.
    """

    def __init__(self, config: SelectionConfig, use_poses: bool = False) -> None:
        self.config = config
        self.use_poses = bool(use_poses)
        self.counts: Counter = Counter()
        # per image size: views at another resolution are never duplicates of these
        self._accepted_parameters: dict[tuple[int, int], list[np.ndarray]] = {}
        self._accepted_poses: dict[tuple[int, int], list[np.ndarray]] = {}
        self._previous: tuple[int, tuple[int, int], np.ndarray, np.ndarray] | None = None

    @property
    def n_accepted(self) -> int:
        """Views accepted, all image sizes."""
        return sum(len(p) for p in self._accepted_parameters.values())

    def reset(self) -> None:
        """Forget accepted views, counts and the motion reference."""
        self.counts.clear()
        self._accepted_parameters.clear()
        self._accepted_poses.clear()
        self._previous = None

    def reset_motion(self) -> None:
        """Forget the previous detection (after time went backwards)."""
        self._previous = None

    def _reject(self, reason: str, detail: str, geometry: ViewGeometry | None = None) -> SelectionDecision:
        self.counts[reason] += 1
        return SelectionDecision(False, reason, detail, geometry)

    def check_frame(self, view: View, sharpness: float | None = None) -> SelectionDecision:
        """Tests 1-5 (points, blur, motion, limit, image duplicate); updates the motion reference.

        ``view`` becomes the motion reference whatever the verdict (see the
        module docstring, *Confirmed still*).

        Parameters
        ----------
        view : View
            The candidate (its ``T_world_tracked`` may still be None).
        sharpness : float, optional
            Overrides ``view.sharpness``; ``nan``/None skips the blur test.
        """
        cfg = self.config
        previous, self._previous = self._previous, (view.stamp_ns, view.image_size, view.ids, view.image_points)

        if view.n_points < cfg.min_points:
            return self._reject(TOO_FEW_POINTS, f"{view.n_points} points detected, need {cfg.min_points}")

        value = view.sharpness if sharpness is None else float(sharpness)
        if cfg.min_sharpness > 0 and math.isfinite(value) and value < cfg.min_sharpness:
            return self._reject(BLURRED, f"sharpness {value:.3g} below min_sharpness {cfg.min_sharpness:g}")

        if cfg.motion_window_s > 0:  # 0: motion test off (isolated still images)
            motion, why = _mean_motion_px(previous, view, cfg.motion_window_s)
            if motion is None:
                return self._reject(
                    UNCONFIRMED_MOTION,
                    f"cannot confirm the target is still: {why}; this frame is the reference for the next one",
                )
            if motion > cfg.max_motion_px:
                return self._reject(
                    MOVING,
                    f"target moved {motion:.2f} px since the previous frame (max_motion_px {cfg.max_motion_px:g})",
                )

        n_here = len(self._accepted_parameters.get(view.image_size, ()))
        if n_here >= cfg.max_views:
            return self._reject(VIEW_LIMIT, f"already {n_here} views (max_views {cfg.max_views})")

        try:
            geometry = view_geometry(view.image_points, view.object_points, view.image_size)
        except CalibrationError as exc:
            return self._reject(BAD_GEOMETRY, f"cannot measure the view: {exc}")
        return self._check_parameters(geometry, view.image_size)

    def _check_parameters(self, geometry: ViewGeometry, image_size: tuple[int, int]) -> SelectionDecision:
        accepted = self._accepted_parameters.get(image_size)
        if accepted:
            distances = np.abs(np.stack(accepted) - geometry.parameters).sum(axis=1)
            nearest = float(distances.min())
            if nearest < self.config.min_view_difference:
                return self._reject(
                    DUPLICATE_VIEW,
                    f"too similar to an accepted view (distance {nearest:.3f} < min_view_difference "
                    f"{self.config.min_view_difference:g})",
                    geometry,
                )
        return SelectionDecision(True, "", "", geometry)

    def check_novelty(self, view: View, geometry: ViewGeometry | None = None) -> SelectionDecision:
        """Tests 4-6 against the views accepted so far; changes nothing but the counts.

        Run right before :meth:`accept`: views accepted while this one waited for
        its pose may have made it a duplicate.
        """
        cfg = self.config
        n_here = len(self._accepted_parameters.get(view.image_size, ()))
        if n_here >= cfg.max_views:
            return self._reject(VIEW_LIMIT, f"already {n_here} views (max_views {cfg.max_views})")
        if geometry is None:
            try:
                geometry = view_geometry(view.image_points, view.object_points, view.image_size)
            except CalibrationError as exc:
                return self._reject(BAD_GEOMETRY, f"cannot measure the view: {exc}")
        decision = self._check_parameters(geometry, view.image_size)
        if not decision.accepted:
            return decision
        if self.use_poses and view.T_world_tracked is not None:
            T = view.T_world_tracked
            limit_rad = math.radians(cfg.min_pose_rotation_deg)
            for T_other in self._accepted_poses.get(view.image_size, ()):
                distance_m = float(np.linalg.norm(T[:3, 3] - T_other[:3, 3]))
                if distance_m < cfg.min_pose_translation_m:
                    angle = rotation_angle_rad(T[:3, :3], T_other[:3, :3])
                    if angle < limit_rad:
                        return self._reject(
                            DUPLICATE_POSE,
                            f"tracked pose {1e3 * distance_m:.1f} mm and {math.degrees(angle):.2f} deg from an "
                            f"accepted view's (limits {1e3 * cfg.min_pose_translation_m:g} mm, "
                            f"{cfg.min_pose_rotation_deg:g} deg)",
                            geometry,
                        )
        return decision

    def accept(self, view: View, geometry: ViewGeometry) -> None:
        """Record an accepted view (it becomes a reference for duplicates)."""
        self._accepted_parameters.setdefault(view.image_size, []).append(geometry.parameters)
        if view.T_world_tracked is not None:
            self._accepted_poses.setdefault(view.image_size, []).append(np.asarray(view.T_world_tracked))


def _mean_motion_px(previous, view: View, window_s: float) -> tuple[float | None, str]:
    """``(mean displacement in px of the points both detections share, "")``, or ``(None, why not)``."""
    if previous is None:
        return None, "no earlier detection to compare with"
    stamp_ns, image_size, ids, points = previous
    dt_ns = view.stamp_ns - stamp_ns
    if image_size != view.image_size:
        return None, "the previous detection is at another image size"
    if dt_ns <= 0:
        return None, "the previous detection is not older than this frame"
    if dt_ns > window_s * 1e9:
        return None, (
            f"the previous detection is {dt_ns * 1e-9:.3g} s older (motion_window_s {window_s:g}; "
            "raise it if the camera delivers frames further apart)"
        )
    common, i_prev, i_now = np.intersect1d(ids, view.ids, assume_unique=True, return_indices=True)
    if len(common) == 0:
        return None, "the previous detection shares no points with this one"
    return float(np.linalg.norm(view.image_points[i_now] - points[i_prev], axis=1).mean()), ""
