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
   view's (same image size). With ``camera_mount: tracked`` the tracked frame
   carries the camera, so this compares the camera's poses (up to the fixed
   mount: the same rotation angles, translations differing by at most the
   mount's lever arm times the rotation), which is the diversity an
   eye-in-hand calibration needs; tests 5 and 6 never look at the board's
   place in the world.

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
  jump; frames sparser than the window are *isolated stills*, below): it is held as the reference, so a target held still is taken from
  its second frame on;
* the mean displacement of the shared corners is at most ``max_motion_px`` --
  otherwise ``moving``.

ROS camera_calibration's ``is_slow_moving`` refuses a frame without a previous
detection the same way. ``motion_window_s = 0`` switches the test off (every
frame counts as still).

Isolated stills
---------------
A source that delivers frames further apart than ``motion_window_s`` (a
triggered camera, a folder of photographs or a robot's stop-and-shoot images
converted to a recording, a throttled topic) can never show the target's speed
in two images, and the rule above would refuse every frame. So a frame whose
previous *frame* (detected or not, :meth:`ViewSelector.note_frame`; none
dropped by a busy caller in between, :meth:`ViewSelector.note_dropped`) is
older than the window is an *isolated still*: it passes the motion test with
:attr:`SelectionDecision.stillness` :data:`ISOLATED`, and

* in known-pose mode the poses decide where they can: the session compares the
  tracked pose :data:`STILL_POSE_SPAN_S` before the image with the one at the
  image (:meth:`ViewSelector.check_pose_stillness`); more than
  :data:`STILL_POSE_TRANSLATION_M` or :data:`STILL_POSE_ROTATION_DEG` apart is
  ``moving`` -- a slow camera on a moving arm is caught whenever the pose
  stream is denser than the span (a 50 Hz pose topic, ``/tf``);
* with no pose that early (one pose per still), or in planar mode, nothing can
  tell a still from a moving camera's frame: the frame is taken, the blur test
  (``min_sharpness``) is the remaining guard, and in known-pose mode the pose
  check before solving names a pose taken while moving.

The first frame of a stream, and a frame after a time jump, have no previous
frame and stay ``unconfirmed motion``: a video stream's first frame is no
evidence of stills.
"""

from __future__ import annotations

import dataclasses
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

#: :attr:`SelectionDecision.stillness` of a frame further than ``motion_window_s`` from the previous frame.
ISOLATED = "isolated"
#: Isolated stills in known-pose mode: the tracked pose this long before the image is compared with the
#: pose at the image (exposure and the pose-sync error happen within it) ...
STILL_POSE_SPAN_S = 0.1
#: ... and must be within this distance (1 mm in 0.1 s: 10 mm/s, a fifth of a pixel over a 30 ms exposure
#: at 1 m with f = 600 px; mocap jitter is 0.1-0.3 mm) ...
STILL_POSE_TRANSLATION_M = 0.001
#: ... and this angle (0.1 deg in 0.1 s: 1 deg/s, a sixth of a pixel over 30 ms at f = 600 px).
STILL_POSE_ROTATION_DEG = 0.1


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
    stillness : str
        ``""``: confirmed still by the images (or the motion test is off);
        :data:`ISOLATED`: an isolated still, to be confirmed by the poses where
        they can (:meth:`ViewSelector.check_pose_stillness`).
    """

    accepted: bool
    reason: str = ""
    detail: str = ""
    geometry: ViewGeometry | None = None
    stillness: str = ""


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
        self._last_frame_ns: int | None = None  # the previous frame offered, detected or not
        self._frame_gap_ns: int | None = None  # from that frame to the one being checked
        self._dropped_since_last = False  # frames were dropped before reaching us since the last one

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
        """Forget the previous detection and frame (after time went backwards)."""
        self._previous = None
        self._last_frame_ns = None
        self._frame_gap_ns = None

    def note_frame(self, stamp_ns: int) -> None:
        """Every frame offered, detected or not, in stamp order: the frame interval tells stills from video."""
        last = self._last_frame_ns
        self._frame_gap_ns = int(stamp_ns) - last if last is not None and stamp_ns > last else None
        if self._dropped_since_last:
            self._frame_gap_ns = None  # frames existed in between: the gap is the caller's, not the camera's
            self._dropped_since_last = False
        if last is None or stamp_ns > last:
            self._last_frame_ns = int(stamp_ns)

    def note_dropped(self) -> None:
        """The caller dropped frames before they were offered (a busy node): the next gap is no sign of stills."""
        self._dropped_since_last = True

    def check_pose_stillness(self, motion: tuple[float, float] | None) -> SelectionDecision:
        """Known-pose mode, an isolated still: do the poses show the tracked frame moving?

        Parameters
        ----------
        motion : (float, float) or None
            Translation (m) and rotation (rad) between the tracked pose
            :data:`STILL_POSE_SPAN_S` before the image and the pose at it; None
            when the poses do not reach that far back (no evidence: accepted).
        """
        if motion is None:
            return SelectionDecision(True, stillness=ISOLATED)
        distance_m, angle_rad = motion
        if distance_m > STILL_POSE_TRANSLATION_M or math.degrees(angle_rad) > STILL_POSE_ROTATION_DEG:
            return self._reject(
                MOVING,
                f"the tracked frame moved {1e3 * distance_m:.1f} mm and {math.degrees(angle_rad):.2f}° in the "
                f"{STILL_POSE_SPAN_S:g} s before this frame (limits {1e3 * STILL_POSE_TRANSLATION_M:g} mm, "
                f"{STILL_POSE_ROTATION_DEG:g}°): a frame further than motion_window_s from the previous one is taken "
                "as a still only if the poses do not show motion",
            )
        return SelectionDecision(True, stillness=ISOLATED)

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

        stillness = ""
        if cfg.motion_window_s > 0:  # 0: motion test off (every frame a still)
            motion, why = _mean_motion_px(previous, view, cfg.motion_window_s)
            gap_ns = self._frame_gap_ns
            if motion is None and gap_ns is not None and gap_ns > cfg.motion_window_s * 1e9:
                stillness = ISOLATED  # frames sparser than the window: stills (module docstring)
            elif motion is None:
                return self._reject(
                    UNCONFIRMED_MOTION,
                    f"cannot confirm the target is still: {why}; this frame is the reference for the next one",
                )
            elif motion > cfg.max_motion_px:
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
        decision = self._check_parameters(geometry, view.image_size)
        return dataclasses.replace(decision, stillness=stillness) if decision.accepted else decision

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
