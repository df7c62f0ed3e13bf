"""A calibration session: a stream of images (and poses) in, a calibration out.

Both the live node (``camcal_ros.ros``) and ``camcal calibrate BAG.mcap`` drive
one :class:`CalibrationSession`; neither re-implements any of this::

    session = CalibrationSession(config)
    session.add_pose(T_world_tracked, stamp_ns, frame_id)   # known_pose mode
    decision = session.add_image(image, stamp_ns)           # detect + select + sync
    for late in session.poll():                             # frames that waited for a pose
        ...
    session.status()                                        # JSON-able progress
    result = session.calibrate()                            # CalibrationResult
    failed = session.check_gates(result)                    # [] if good enough

Frame life cycle
----------------
Every image gets exactly one final :class:`FrameDecision`, delivered once:
returned by :meth:`add_image` / :meth:`add_detection` if it is final at once, or
later by :meth:`poll` / :meth:`flush` if it had to wait (``status="pending"``).
In known-pose mode an image waits when no pose newer than it has arrived yet
(motion capture is often delivered later than the image); it is decided when a
pose brackets it, or rejected after ``pending_timeout_s`` of stream time
(image stamps, or ``poll(now_ns)``).

Image sizes
-----------
Views are kept per image size. :meth:`calibrate` uses the *current* size (that
of the latest image) unless told otherwise, and ``status()["warnings"]`` says
when views at another size were left out: after a resolution change, the camera
as it is now is what the user is calibrating.

Threading
---------
One lock guards all state. Detection runs outside it and :meth:`calibrate`
solves on a snapshot, so poses and images keep flowing while either runs.
Feed images in stamp order. The stamp rule lives here only (the node and
``camcal calibrate`` both call it): an image whose stamp is not after the
previous image's, by at most :data:`IMAGE_REORDER_TOLERANCE_S` (a repeat, a
slight reorder), is rejected (:data:`IMAGE_NOT_AFTER_PREVIOUS`); one older by
more (a bag replayed in a loop, a simulator reset) starts the stream afresh:
it is taken, the pose buffer and pending frames are cleared, with a warning in
``status()`` (and ``time_jumps`` counted). The previous stamp is always the
last image offered, so after a loop the stream goes on from there. A pose
stamp older than the previous pose clears the buffer too.

Errors
------
Bad inputs (NaN poses, unusable images, malformed detections) are *rejected*
with a reason and counted, never raised. :meth:`calibrate` raises only the
:class:`~camcal_ros.core.errors.CalibrationError` family.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from . import sync
from .clock_offset import PoseLag, estimate_pose_lag
from .config import SessionConfig
from .coverage import Coverage, CoverageGoals, ViewGeometry, compute_coverage, render_coverage_image, view_geometry
from .errors import CalibrationError, ConfigurationError, InsufficientDataError, InvalidInputError
from .fileio import resolve_inside
from .observations import ObservationSet, View
from .pose_checks import PoseCheckCode, PoseCheckReport, check_poses_against_views
from .result import CalibrationResult
from .selection import STILL_POSE_SPAN_S, ViewSelector
from .sync import PoseBuffer, PoseDecision, rotation_angle_rad
from .tf_buffer import TfBuffer, TfLookup, TfStatus

_log = logging.getLogger(__name__)

#: Image stamps may run back by this much (frames detected concurrently and
#: delivered slightly out of order) before it counts as time going backwards.
IMAGE_REORDER_TOLERANCE_S = 1.0
#: Most frames waiting for a pose; beyond this the oldest is decided at once.
MAX_PENDING_FRAMES = 256
#: Most warnings kept for status().
MAX_WARNINGS = 20
#: Detections and poses kept for estimating the tracker's clock offset (about a minute).
MOTION_HISTORY = 2000
#: Stamps at or beyond this (2**62 ns, year 2116) are not kept for the clock offset (int64 arithmetic).
MAX_MOTION_STAMP_NS = 2**62
#: Image size changes within 10 s of stream time taken as two publishers alternating.
ALTERNATING_SIZE_CHANGES = 4
#: The clock-offset estimate is recomputed at most this often while data keeps coming, seconds.
LAG_REFRESH_S = 2.0
#: A pose lag this large (seconds) is reported, with what to do.
REPORTED_POSE_LAG_S = 0.05
#: File name of the saved observations inside ``output_dir``.
OBSERVATIONS_FILE = "observations.npz"

ACCEPTED = "accepted"
REJECTED = "rejected"
PENDING = "pending"

# Session-level rejection reasons (selection and sync add their own).
BAD_IMAGE = "bad image"
BAD_DETECTION = "bad detection"
NOT_DETECTED = "target not detected"
TIME_BACKWARDS = "time went backwards"
#: A repeated or slightly reordered image (not after the previous one, by at most
#: IMAGE_REORDER_TOLERANCE_S): not a new view of anything.
IMAGE_NOT_AFTER_PREVIOUS = "image stamp not after the previous image's"
NO_POSE_IN_VIEW = "no pose for view"
#: Prefix of the rejection reasons of a TF lookup that failed ("tf no_path", ...): one counter per TfStatus.
TF_REASON_PREFIX = "tf "

ImageSize = tuple[int, int]
Detector = Callable[[np.ndarray, Any], Any]


@dataclass(frozen=True)
class FrameDecision:
    """What happened to one image.

    Attributes
    ----------
    stamp_ns : int
        The image stamp.
    status : str
        ``"accepted"``, ``"rejected"`` or ``"pending"`` (waiting for a pose; its
        final decision comes from :meth:`CalibrationSession.poll`).
    reason : str
        Stable key of a rejection or wait ("" when accepted), for counting.
    detail : str
        Sentence with the numbers, for a log line.
    view : View or None
        The accepted view (or the candidate while pending).
    n_views : int
        Views accepted at this image size after this decision.
    """

    stamp_ns: int
    status: str
    reason: str = ""
    detail: str = ""
    view: View | None = None
    n_views: int = 0

    @property
    def accepted(self) -> bool:
        return self.status == ACCEPTED

    @property
    def pending(self) -> bool:
        return self.status == PENDING


@dataclass(frozen=True)
class SessionSolve:
    """A calibration with the views it was solved from.

    Attributes
    ----------
    result : CalibrationResult
    views : tuple of View
        The views the solver was given, in solver order: ``result.views_used``,
        ``result.views_rejected`` and ``result.residual_view`` index into it.
    left_out : tuple of (View, str)
        Views left out before the final solve, with the reason: poses the pose
        check found disagreeing with the other views, and views a first solve
        rejected (a wrong pose, a mismatched detection).
    pose_check : PoseCheckReport or None
        known_pose mode: the check of the poses against the images run before
        solving (:func:`~camcal_ros.core.pose_checks.check_poses_against_views`);
        None in planar mode or when it could not run.
    warnings : tuple of str
        Sentences about the result a user must read (the board's measured
        square size disagrees with ``target.square_size``, ...); also in
        ``result.model_diagnostics["advice"]`` and the session's ``status()["warnings"]``.
    """

    result: CalibrationResult
    views: tuple[View, ...]
    left_out: tuple[tuple[View, str], ...] = ()
    pose_check: PoseCheckReport | None = None
    warnings: tuple[str, ...] = ()

    @property
    def rejected_views(self) -> list[tuple[View, str]]:
        """``(view, reason)`` for every view left out of the calibration, in both rounds,
        so a user can be told which image it was."""
        out = list(self.left_out)
        for index, reason in self.result.views_rejected:
            if 0 <= int(index) < len(self.views):
                out.append((self.views[int(index)], str(reason)))
        return out


@dataclass(frozen=True)
class TfPoseSource:
    """Tracked poses from a TF tree: ``T_world_tracked`` looked up at each image stamp.

    Attributes
    ----------
    world_frame, tracked_frame : str
        The lookup ``world_frame -> tracked_frame`` (``pose_type: tf``).
    buffer : TfBuffer
        The tree; the session's :meth:`CalibrationSession.add_tf_message` feeds it.
    """

    world_frame: str
    tracked_frame: str
    buffer: TfBuffer = dataclasses.field(default_factory=TfBuffer)

    def __post_init__(self) -> None:
        if not self.world_frame or not self.tracked_frame:
            raise ConfigurationError(
                "pose_type: tf needs world_frame and tracked_frame (the TF lookup world_frame -> tracked_frame)"
            )


def tf_pose_source(pose_type: str, world_frame: str, tracked_frame: str) -> TfPoseSource | None:
    """The session's TF pose source for the parameters (``pose_type: tf``), else None."""
    return TfPoseSource(world_frame, tracked_frame) if pose_type == "tf" else None


def tf_reason(status: TfStatus) -> str:
    """The rejection reason (a counter key) of a failed TF lookup."""
    return TF_REASON_PREFIX + status.value


class PoseCheckError(CalibrationError):
    """The tracked poses do not fit the images (a convention mistake, a missing target offset, ...).

    Attributes
    ----------
    report : PoseCheckReport
    """

    def __init__(self, message: str, report: PoseCheckReport) -> None:
        super().__init__(message)
        self.report = report


#: Findings that stop a known-pose calibration: with them the solver converges somewhere
#: wrong (w-first quaternions gave success at 72-80 px, a missing offset at 174 px) or not at all.
FATAL_POSE_FINDINGS = (PoseCheckCode.CONVENTION, PoseCheckCode.INCONSISTENT, PoseCheckCode.TARGET_OFFSET_MISSING)


def _convention_fix_text(fixes: tuple[str, ...], mount: str, source: str, from_tf: bool) -> str:
    """What to change on a ROS pose source (or its parameters) for the convention fixes found."""
    other = "tracked" if mount == "static" else "static"
    parts = []
    if "millimetres" in fixes:
        parts.append(f"the publisher of {source} must send metres")
    if "w_first" in fixes or "x_first" in fixes:
        parts.append(f"the publisher of {source} must fill orientation x, y, z, w in that order")
    if "invert" in fixes and from_tf:  # the finding says "invert them, or set camera_mount" already
        parts.append(f"the lookup runs the wrong way: swap world_frame and tracked_frame, or set camera_mount: {other}")
    return "; ".join(parts)


def pose_check_outcome(
    check: PoseCheckReport, views, camera_mount: str, source: str, square_size_m: float, from_tf: bool = False
) -> tuple[list[tuple[int, str]], list[str]]:
    """What a session does with a pose check: raise, the views to leave out, the warnings.

    Parameters
    ----------
    check : PoseCheckReport
    views : sequence of View
        The views checked, in the check's order (their stamps name them).
    camera_mount : str
    source : str
        Where the poses come from, for the messages (``/target_pose``, ``/tf (world -> tool0)``).
    square_size_m : float
        The configured ``target.square_size``.
    from_tf : bool
        The poses are TF lookups (inverted poses then mean swapped frames).

    Returns
    -------
    bad : list of (int, str)
        Views whose pose disagrees with the others, with the reason.
    warnings : list of str

    Raises
    ------
    PoseCheckError
        A finding of :data:`FATAL_POSE_FINDINGS`.
    """
    fatal = [f for f in check.findings if f.code in FATAL_POSE_FINDINGS]
    if fatal:
        texts = []
        for fatal_finding in fatal:
            text = fatal_finding.message
            fixes = fatal_finding.fixes
            fix = _convention_fix_text(fixes, camera_mount, source, from_tf) if fixes else ""
            texts.append(f"{text}. On {source}: {fix}" if fix else text)
        raise PoseCheckError(
            f"the tracked poses on {source} do not fit the images, so nothing was solved: " + "; ".join(texts), check
        )
    bad: list[tuple[int, str]] = []
    warnings: list[str] = []
    bad_poses = check.finding(PoseCheckCode.BAD_POSES)
    if bad_poses is not None and check.held_out_rotation_deg is not None and check.held_out_translation_mm is not None:
        rotation, translation = check.held_out_rotation_deg, check.held_out_translation_mm
        median = f"median {np.nanmedian(rotation):.2g}°, {np.nanmedian(translation):.3g} mm"
        for v in bad_poses.views:
            bad.append(
                (
                    v,
                    f"its pose on {source} disagrees with the other views ({rotation[v]:.2g}°, {translation[v]:.3g} mm "
                    f"from the camera and target pose they agree on; {median}): taken while moving, or the pose "
                    "of another image",
                )
            )
        stamps = ", ".join(f"{views[v].stamp_ns * 1e-9:.6f} s" for v, _ in bad)
        warnings.append(
            f"left out {len(bad)} view{'s' if len(bad) > 1 else ''} whose pose disagrees with the others "
            f"(images at {stamps}): check the robot was still when they were taken"
        )
    if check.finding(PoseCheckCode.SQUARE_SIZE_MISMATCH) is not None and check.square_size_m is not None:
        warnings.append(square_size_warning(check.square_size_m, check.square_size_std_m or math.nan, square_size_m))
    for code in (PoseCheckCode.TOO_LITTLE_ROTATION,):
        other = check.finding(code)
        if other is not None:
            warnings.append(other.message)
    return bad, warnings


def square_size_warning(measured_m: float, sigma_m: float, configured_m: float) -> str:
    """``the board measures 3.1 % larger than target.square_size (0.0250 m): measured 0.02578 ± 0.00003 m ...``."""
    relative = measured_m / configured_m - 1.0
    return (
        f"the board measures {100 * abs(relative):.1f} % {'larger' if relative > 0 else 'smaller'} than "
        f"target.square_size ({configured_m:.4f} m): measured {measured_m:.5f} ± {sigma_m:.5f} m from the metric "
        "tracked poses; measure the printed board and set target.square_size (a scaled print is common), or the "
        "intrinsics and transforms absorb the error"
    )


#: An estimated pose noise over this many times the tracker's spec (pose_noise_expected_*) is reported:
#: the estimate from 15-40 views is good to 10-20 %, and specs are rounded up.
POSE_NOISE_SPEC_FACTOR = 2.0


def pose_noise_warnings(result: CalibrationResult, expected_m: float, expected_deg: float) -> list[str]:
    """The warning when ``pose_noise: auto`` estimated far more noise than the tracker's spec ([] if not).

    Parameters
    ----------
    result : CalibrationResult
        A known-pose result (``pose_sigma_m`` metres, ``pose_sigma_rad`` radians, per axis).
    expected_m, expected_deg : float
        ``pose_noise_expected_m`` / ``_deg``; 0 skips that component.
    """
    if getattr(result, "pose_noise", "") != "auto":
        return []
    parts = []
    sigma_m, sigma_rad = result.pose_sigma_m, result.pose_sigma_rad
    if expected_m > 0 and sigma_m is not None and sigma_m > POSE_NOISE_SPEC_FACTOR * expected_m:
        parts.append(f"{1e3 * sigma_m:.3g} mm ({sigma_m / expected_m:.1f} x pose_noise_expected_m {expected_m:g} m)")
    if expected_deg > 0 and sigma_rad is not None and math.degrees(sigma_rad) > POSE_NOISE_SPEC_FACTOR * expected_deg:
        deg = math.degrees(sigma_rad)
        parts.append(f"{deg:.3g}° ({deg / expected_deg:.1f} x pose_noise_expected_deg {expected_deg:g}°)")
    if not parts:
        return []
    return [
        f"the estimated tracked-pose noise, {' and '.join(parts)}, is far above the tracker's spec: the images "
        "disagree with the poses beyond tracker noise, which is how a model error looks while the RMS stays low "
        "(a wrong target.square_size, a lens model too simple, a board that is not flat, an unestimated target "
        "offset, unsynchronised clocks); find it, or set pose_noise_expected_m/_deg to the tracker's real accuracy"
    ]


@dataclass(frozen=True)
class _Pending:
    view: View
    geometry: ViewGeometry
    stillness: str = ""  # SelectionDecision.stillness: an isolated still is confirmed by the poses


def _size_text(size: ImageSize) -> str:
    return f"{size[0]}x{size[1]}"


class CalibrationSession:
    """Collects views from images (and poses) and calibrates from them.

    Parameters
    ----------
    config : SessionConfig
        Validated here (:meth:`SessionConfig.validate`).
    detector : callable, optional
        ``detector(image, target) -> Detection | None``; default
        :func:`camcal_ros.core.detection.detect` with ``config.target.detect_options``.
    observations : ObservationSet, optional
        Views to start from (otherwise, with ``config.resume``, those saved in
        ``output_dir/observations.npz`` if present).
    tf : TfPoseSource, optional
        known_pose mode: take ``T_world_tracked`` from this TF tree at each image
        stamp (fed by :meth:`add_tf_message`) instead of :meth:`add_pose`. An
        image waits while the lookup says WAITING (a later ``/tf`` may bracket
        it), until TF time passes its stamp by ``pose_sync_tolerance_s`` or
        ``pending_timeout_s`` ends; a TF fault rejects it with the buffer's
        sentence as the detail and ``"tf <status>"`` as the reason.

    Raises
    ------
    ConfigurationError
        Invalid configuration, or saved observations of a different target.
    """

    def __init__(
        self,
        config: SessionConfig,
        *,
        detector: Detector | None = None,
        observations: ObservationSet | None = None,
        tf: TfPoseSource | None = None,
    ) -> None:
        from .targets import target_from_config

        if not isinstance(config, SessionConfig):
            raise ConfigurationError(f"CalibrationSession needs a SessionConfig, got {type(config).__name__}")
        self.config = config.validate()
        self.target = target_from_config(config.target.to_dict())
        from .detection import detect

        # the default detector with the configured search resolution (target.search_max_side)
        self._detect: Detector = detector if detector is not None else partial(detect, **config.target.detect_options)
        # Modules that code under the lock imports on first use, imported now: a first
        # import there (scipy.spatial alone takes 0.7 s) stalls every image and pose
        # callback waiting for the lock, and a live subscription drops their messages.
        import scipy.spatial.transform  # noqa: F401

        from . import coverage, selection, zhang  # noqa: F401

        self.known_pose = config.mode == "known_pose"
        if tf is not None and not self.known_pose:
            raise ConfigurationError("poses from TF (pose_type: tf) need mode: known_pose")
        self._tf = tf
        self._goals = CoverageGoals(
            min_grid_fraction=config.gates.min_coverage,
            camera_moves=self.known_pose and config.camera_mount == "tracked",  # a wrist camera: advice for it
        )
        self._lock = threading.Lock()
        self._metadata = {
            "target": config.target.to_dict(),
            "mode": config.mode,
            "camera_name": config.camera_name,
        }
        self._init_state()
        if observations is None and config.resume:
            path = config.output_path / OBSERVATIONS_FILE
            if path.exists():
                observations = ObservationSet.load(path)
        if observations is not None:
            self._restore(observations)

    # ------------------------------------------------------------------ state

    def _init_state(self) -> None:
        cfg = self.config
        self._poses = PoseBuffer(world_frame=cfg.world_frame or (self._tf.world_frame if self._tf else ""))
        self._last_tf_fault = ""
        self._selector = ViewSelector(cfg.selection, use_poses=self.known_pose)
        self._observations = ObservationSet(metadata=self._metadata)
        self._geometries: list[ViewGeometry] = []
        self._pending: deque[_Pending] = deque()
        self._outbox: list[FrameDecision] = []
        self._rejections: Counter = Counter()
        self._warnings: deque[str] = deque(maxlen=MAX_WARNINGS)
        self._frames_seen = 0
        self._frames_detected = 0
        self._frames_dropped = 0
        self._poses_received = 0
        self._poses_rejected = 0
        self._last_pose_rejection = ""
        self._last_image_rejection = ""
        self._last_pose_rejected = False
        self._current_size: ImageSize | None = None
        self._last_image_ns: int | None = None
        self._previous_offered_ns: int | None = None  # the last image offered, whatever became of it
        # (stamp_ns, u, v) of detections and (stamp_ns, x, y, z) of poses, for the clock offset
        self._image_motion: deque[tuple[int, float, float]] = deque(maxlen=MOTION_HISTORY)
        self._pose_motion: deque[tuple[int, float, float, float]] = deque(maxlen=MOTION_HISTORY * 4)
        self._lag_cache: tuple[tuple[int, int], PoseLag | None] = ((0, 0), None)
        self._lag_computed_s = -math.inf
        self._time_jumps = 0
        self._size_changes: deque[int] = deque(maxlen=ALTERNATING_SIZE_CHANGES)
        self._alternation_reported = False
        self._first_image_ns: int | None = None
        self._last_pose_ns: int | None = None
        self._latest_ns: int | None = None

    def _restore(self, observations: ObservationSet) -> None:
        saved_target = observations.metadata.get("target")
        if saved_target is not None and saved_target != self._metadata["target"]:
            raise ConfigurationError(
                f"saved observations were taken with target {saved_target}, but this session uses "
                f"{self._metadata['target']}; move the saved observations ({OBSERVATIONS_FILE}, "
                "journal_*.mcap) out of output_dir or set resume: false"
            )
        saved_camera = observations.metadata.get("camera_name")
        if saved_camera is not None and saved_camera != self._metadata["camera_name"]:
            raise ConfigurationError(
                f"saved observations in {self.config.output_path} are of camera '{saved_camera}', but this "
                f"session calibrates '{self._metadata['camera_name']}'; give each camera its own output_dir "
                "(the default is ~/.ros/camcal/<camera_name>) or set resume: false"
            )
        for view in observations:
            try:
                geometry = view_geometry(view.image_points, view.object_points, view.image_size)
            except CalibrationError:
                continue  # cannot be a usable view; it was accepted by an older, laxer selection
            self._accept(view, geometry)
        if len(self._observations):
            self._current_size = self._observations[-1].image_size
        frames = {v.world_frame for v in self._observations.views if v.world_frame}
        if frames and not self._poses.world_frame:
            # poses of a resumed session must be in the frame of the saved ones
            self._poses.world_frame = sorted(frames)[0]

    def reset(self) -> None:
        """Forget every view, pose, pending frame, counter and warning (the config stays)."""
        with self._lock:
            self._init_state()

    def _warn(self, text: str) -> None:
        self._warnings.append(text)
        _log.warning(text)

    def _advance_time(self, stamp_ns: int) -> None:
        if self._latest_ns is None or stamp_ns > self._latest_ns:
            self._latest_ns = stamp_ns

    def _n_views(self, size: ImageSize | None) -> int:
        if size is None:
            return 0
        return sum(1 for v in self._observations.views if v.image_size == size)

    # ------------------------------------------------------------------ inputs

    def note_dropped(self, count: int = 1) -> None:
        """Count frames the caller dropped before they reached the session (busy, queue full)."""
        with self._lock:
            self._frames_dropped += int(count)
            if count:
                self._selector.note_dropped()

    def add_pose(self, T_world_tracked: np.ndarray, stamp_ns: int, frame_id: str = "") -> PoseDecision:
        """Add one tracked pose; pending images it brackets are decided (see :meth:`poll`).

        Parameters
        ----------
        T_world_tracked : ndarray, shape (4, 4)
            Maps points of the tracked target body into the world frame.
        stamp_ns : int
            Pose stamp, nanoseconds (same clock as the images).
        frame_id : str
            The pose's header frame (the world frame).

        Returns
        -------
        PoseDecision
            Never raises: a bad pose is rejected with the reason.
        """
        with self._lock:
            self._poses_received += 1
            if not self.known_pose:
                return PoseDecision(False, "planar mode: poses are not used", code=sync.POSE_NOT_USED)
            if self.config.pose_time_offset_s and _as_stamp(stamp_ns) is not None:
                stamp_ns = int(stamp_ns) - int(round(self.config.pose_time_offset_s * 1e9))
            decision = self._poses.add(T_world_tracked, stamp_ns, frame_id)
            if decision.code == sync.POSE_WRONG_FRAME and self._may_change_world_frame():
                # the frame came from a pose no view used (a stray message before the real
                # stream): follow the stream instead of refusing it from now on
                self._warn(
                    f"pose frame changed from '{self._poses.world_frame}' to '{frame_id}' before any view used "
                    f"a pose: now taking poses in '{frame_id}' (set world_frame to fix it)"
                )
                self._poses.clear()
                self._poses.world_frame = str(frame_id)
                decision = self._poses.add(T_world_tracked, stamp_ns, frame_id)
            self._last_pose_rejected = not decision.accepted
            if not decision.accepted:
                self._poses_rejected += 1
                self._last_pose_rejection = decision.reason
                return decision
            stamp_ns = int(stamp_ns)
            if decision.warning:
                self._warn(decision.warning)
                self._drop_pending("pose time went backwards; waiting images dropped")
                self._selector.reset_motion()
            self._last_pose_ns = stamp_ns
            if stamp_ns < MAX_MOTION_STAMP_NS:  # int64 arrays in pose_lag()
                x, y, z = (float(c) for c in np.asarray(T_world_tracked, dtype=np.float64)[:3, 3])
                self._pose_motion.append((stamp_ns, x, y, z))
            self._advance_time(stamp_ns)
            self._resolve_pending()
            return decision

    def add_tf_message(self, message: Any, *, static: bool) -> list[Any]:
        """Feed one ``tf2_msgs/TFMessage`` (or dict) into the TF pose source; decide the images it unblocks.

        Parameters
        ----------
        message
            A TFMessage-like object (see :meth:`TfBuffer.add_tf_message`).
        static : bool
            True for ``/tf_static``.

        Returns
        -------
        list of TfInsert
            The transforms the buffer refused or flagged (normally empty); the
            first such sentence is also kept as a warning.

        Raises
        ------
        ConfigurationError
            If the session has no TF pose source.
        """
        if self._tf is None:
            raise ConfigurationError("add_tf_message needs a session built with tf=TfPoseSource(...)")
        problems = self._tf.buffer.add_tf_message(message, static=static)  # its own lock: not ours
        with self._lock:
            self._poses_received += 1
            for problem in problems:
                self._poses_rejected += 1
                self._last_pose_rejection = problem.message
                if problem.status is TfStatus.TIME_WENT_BACKWARDS:
                    self._warn(problem.message)
            latest = self._tf.buffer.latest_stamp_ns
            if latest is not None:
                self._last_pose_ns = latest
                self._last_pose_rejected = False
                self._advance_time(latest)
            self._resolve_pending_tf(latest)
        return problems

    def _tf_lookup(self, stamp: int, final: bool) -> TfLookup:
        assert self._tf is not None
        tf = self._tf
        return tf.buffer.lookup(tf.world_frame, tf.tracked_frame, stamp, self.config.pose_sync_tolerance_s, final=final)

    def _tf_decide(self, view: View, geometry: ViewGeometry, final: bool, stillness: str = "") -> FrameDecision | None:
        """Accept or reject a view by its TF lookup; None while the lookup is WAITING (lock held)."""
        found = self._tf_lookup(view.stamp_ns, final)
        if found.ok:
            return self._try_accept(self._with_pose(view, found.transform()), geometry, stillness)
        if found.status is TfStatus.WAITING and not final:
            return None
        self._last_tf_fault = found.message
        return self._rejected(view.stamp_ns, tf_reason(found.status), found.message, view.image_size)

    def _resolve_pending_tf(self, latest_tf_ns: int | None) -> None:
        """Decide the waiting images the newest TF answers (lock held).

        Past ``stamp + pose_sync_tolerance_s`` of TF time no sample can still
        bracket the stamp within tolerance: the lookup is made final, so an edge
        that stopped is named instead of waiting for ``pending_timeout_s``.
        """
        tolerance_ns = self.config.pose_sync_tolerance_s * 1e9
        still: deque[_Pending] = deque()
        for entry in self._pending:
            final = latest_tf_ns is not None and latest_tf_ns > entry.view.stamp_ns + tolerance_ns
            decision = self._tf_decide(entry.view, entry.geometry, final, entry.stillness)
            if decision is None:
                still.append(entry)
            else:
                self._outbox.append(decision)
        self._pending = still

    def _may_change_world_frame(self) -> bool:
        """The world frame was adopted from the data and no view holds a pose in it yet (lock held)."""
        if self.config.world_frame:
            return False
        return not any(v.T_world_tracked is not None for v in self._observations.views)

    def add_image(self, image: np.ndarray, stamp_ns: int) -> FrameDecision:
        """Detect the target in ``image`` and decide whether it becomes a view.

        The same as :meth:`find_target` then, if it found one, :meth:`add_detection`.

        Parameters
        ----------
        image : ndarray
            ``(H, W)`` grey or ``(H, W, 3)`` BGR (what the detector takes).
        stamp_ns : int
            Image stamp, nanoseconds.

        Returns
        -------
        FrameDecision
            Never raises for bad input: an unusable image is rejected with the reason.
        """
        found = self.find_target(image, stamp_ns)
        return found if isinstance(found, FrameDecision) else self.add_detection(found, stamp_ns)

    def find_target(self, image: np.ndarray, stamp_ns: int) -> Any:
        """The detection step of :meth:`add_image` alone (slow; takes no lock while detecting).

        Returns the target's detection, to pass to :meth:`add_detection` with the
        same stamp, or the frame's rejection (already counted: bad stamp or image,
        target not found). A caller that must make "accepted" and what it does with
        an accepted view one step (the node journals each view before ``~/status``
        may count it) holds its own lock around :meth:`add_detection` only.
        """
        stamp = _as_stamp(stamp_ns)
        if stamp is None:
            return self._reject_now(0, BAD_IMAGE, f"image stamp must be integer nanoseconds >= 0, got {stamp_ns!r}")
        if not isinstance(image, np.ndarray) or image.ndim not in (2, 3) or image.size == 0:
            shape = getattr(image, "shape", None)
            return self._reject_now(stamp, BAD_IMAGE, f"image must be an (H, W) or (H, W, C) array, got shape {shape}")
        out_of_order = self._check_order(stamp)
        if out_of_order is not None:
            return out_of_order
        size = (int(image.shape[1]), int(image.shape[0]))
        try:
            detection = self._detect(image, self.target)  # outside the lock: it may take a while
        except (CalibrationError, ValueError, TypeError, cv2.error) as exc:
            # an image the detector cannot use must not stop the stream
            return self._reject_now(stamp, BAD_IMAGE, f"{type(exc).__name__}: {exc}", size=size)
        if detection is None:
            return self._reject_now(stamp, NOT_DETECTED, "the target was not found in the image", size=size)
        return detection

    def add_detection(self, detection: Any, stamp_ns: int) -> FrameDecision:
        """Decide on an existing detection (e.g. computed once and shared with a preview).

        Parameters
        ----------
        detection
            Object with ``image_points`` (N, 2), ``object_points`` (N, 3),
            ``ids`` (N,), ``image_size`` (w, h) and optionally ``sharpness``
            (:class:`~camcal_ros.core.detection.Detection`).
        stamp_ns : int
            Image stamp, nanoseconds.
        """
        stamp = _as_stamp(stamp_ns)
        if stamp is None:
            return self._reject_now(0, BAD_DETECTION, f"stamp must be integer nanoseconds >= 0, got {stamp_ns!r}")
        try:
            view = View(
                object_points=detection.object_points,
                image_points=detection.image_points,
                ids=detection.ids,
                image_size=tuple(detection.image_size),
                stamp_ns=stamp,
                sharpness=float(getattr(detection, "sharpness", math.nan)),
            )
        except (InvalidInputError, AttributeError, TypeError, ValueError) as exc:
            return self._reject_now(stamp, BAD_DETECTION, f"unusable detection: {exc}")

        with self._lock:
            self._note_frame(stamp, view.image_size)
            self._frames_detected += 1
            if self.known_pose and stamp < MAX_MOTION_STAMP_NS:
                u, v = (float(c) for c in np.mean(view.image_points, axis=0))
                self._image_motion.append((stamp, u, v))
            self._expire_pending()
            quality = self._selector.check_frame(view)
            if not quality.accepted or quality.geometry is None:
                return self._rejected(stamp, quality.reason, quality.detail, view.image_size)
            if not self.known_pose:
                return self._try_accept(view, quality.geometry)
            still = quality.stillness
            if self._tf is not None:
                decided = self._tf_decide(view, quality.geometry, False, still)
                if decided is not None:
                    return decided
                self._pending.append(_Pending(view, quality.geometry, still))
                if len(self._pending) > MAX_PENDING_FRAMES:
                    self._finalise_pending(self._pending.popleft(), timed_out=True)
                return FrameDecision(
                    stamp, PENDING, tf_reason(TfStatus.WAITING), "waiting for /tf", view, self._n_views(view.image_size)
                )
            lookup = self._poses.lookup(stamp, self.config.pose_sync_tolerance_s)
            if lookup.T_world_tracked is not None:
                return self._try_accept(self._with_pose(view, lookup.T_world_tracked), quality.geometry, still)
            if self._poses.may_bracket_later(stamp):
                self._pending.append(_Pending(view, quality.geometry, still))
                if len(self._pending) > MAX_PENDING_FRAMES:
                    self._finalise_pending(self._pending.popleft(), timed_out=True)
                return FrameDecision(stamp, PENDING, lookup.reason, lookup.detail, view, self._n_views(view.image_size))
            return self._rejected(stamp, lookup.reason, lookup.detail, view.image_size)

    def poll(self, now_ns: int | None = None) -> list[FrameDecision]:
        """Final decisions of frames that were pending, since the last call.

        Parameters
        ----------
        now_ns : int, optional
            Current time on the images' clock (the node's ROS clock); frames
            waiting longer than ``pending_timeout_s`` are rejected. Without it,
            time is the newest stamp seen.

        Raises
        ------
        InvalidInputError
            If ``now_ns`` is not a non-negative integer.
        """
        if now_ns is not None and _as_stamp(now_ns) is None:
            raise InvalidInputError(f"now_ns must be integer nanoseconds >= 0, got {now_ns!r}")
        with self._lock:
            if now_ns is not None:
                self._advance_time(int(now_ns))
            self._expire_pending()
            out, self._outbox = self._outbox, []
            return out

    def flush(self) -> list[FrameDecision]:
        """Decide every pending frame now (end of a recording) and return all undelivered decisions."""
        with self._lock:
            while self._pending:
                self._finalise_pending(self._pending.popleft(), timed_out=True)
            out, self._outbox = self._outbox, []
            return out

    def _check_order(self, stamp: int) -> FrameDecision | None:
        """The image stamp rule (see Threading): the rejection of a repeated or reordered image, else None."""
        with self._lock:
            previous = self._previous_offered_ns
            self._previous_offered_ns = stamp  # even a backwards one: after a loop the stream goes on from there
            if previous is None or stamp > previous or previous - stamp > IMAGE_REORDER_TOLERANCE_S * 1e9:
                return None
            self._frames_seen += 1
            return self._rejected(
                stamp,
                IMAGE_NOT_AFTER_PREVIOUS,
                f"image stamp {stamp * 1e-9:.6f} s is not after the previous image's {previous * 1e-9:.6f} s",
                None,
            )

    # ------------------------------------------------------------------ internals (lock held)

    def _reject_now(self, stamp: int, reason: str, detail: str, size: ImageSize | None = None) -> FrameDecision:
        with self._lock:
            if size is not None:
                # a frame without the target (a stray 2x2 image, another publisher) does not
                # make its size the one calibrated: only a detection does
                self._note_frame(stamp, size, sets_size=False)
            else:
                self._frames_seen += 1
            if reason == BAD_IMAGE:
                self._last_image_rejection = detail
            return self._rejected(stamp, reason, detail, size)

    def _rejected(self, stamp: int, reason: str, detail: str, size: ImageSize | None) -> FrameDecision:
        self._rejections[reason] += 1
        return FrameDecision(stamp, REJECTED, reason, detail, None, self._n_views(size or self._current_size))

    def _note_frame(self, stamp: int, size: ImageSize, sets_size: bool = True) -> None:
        self._frames_seen += 1
        self._selector.note_frame(stamp)
        if self._first_image_ns is None:
            self._first_image_ns = stamp
        last = self._last_image_ns
        if last is None or stamp > last:
            self._last_image_ns = stamp
        elif stamp < last - IMAGE_REORDER_TOLERANCE_S * 1e9:
            self._time_jumps += 1
            self._warn(
                f"image time went backwards by {(last - stamp) * 1e-9:.3f} s (bag replayed in a loop or "
                "simulated clock reset?): pose buffer and waiting images cleared"
            )
            self._poses.clear()
            self._drop_pending("image time went backwards; waiting images dropped")
            self._selector.reset_motion()
            self._latest_ns = None
            self._first_image_ns = stamp
            self._last_pose_ns = None
            self._last_image_ns = stamp
        self._advance_time(stamp)
        if not sets_size:
            return
        if self._current_size is not None and size != self._current_size:
            self._size_changes.append(stamp)
            recent = [t for t in self._size_changes if t >= stamp - 10 * 10**9]
            if len(recent) >= ALTERNATING_SIZE_CHANGES:
                if not self._alternation_reported:
                    self._alternation_reported = True
                    self._warn(
                        f"image size alternates between {_size_text(self._current_size)} and {_size_text(size)} "
                        f"({len(recent)} changes in 10 s): two publishers on {self.config.image_topic}? Views "
                        "are kept per size, but the alternation costs views; stop one of them"
                    )
            else:
                kept = self._n_views(self._current_size)
                self._warn(
                    f"image size changed from {_size_text(self._current_size)} to {_size_text(size)}: "
                    f"the {kept} views at {_size_text(self._current_size)} are kept apart; "
                    f"calibrate() now uses {_size_text(size)}"
                )
            self._selector.reset_motion()
        self._current_size = size

    @staticmethod
    def _with_pose(view: View, T_world_tracked: np.ndarray) -> View:
        return dataclasses.replace(view, T_world_tracked=T_world_tracked)

    def _try_accept(self, view: View, geometry: ViewGeometry, stillness: str = "") -> FrameDecision:
        if stillness and view.T_world_tracked is not None:
            still = self._selector.check_pose_stillness(self._pose_motion_before(view.stamp_ns, view.T_world_tracked))
            if not still.accepted:
                return self._rejected(view.stamp_ns, still.reason, still.detail, view.image_size)
        novelty = self._selector.check_novelty(view, geometry)
        if not novelty.accepted:
            return self._rejected(view.stamp_ns, novelty.reason, novelty.detail, view.image_size)
        if self.known_pose and view.T_world_tracked is not None:
            view = dataclasses.replace(view, world_frame=self._poses.world_frame)
        self._accept(view, geometry)
        return FrameDecision(view.stamp_ns, ACCEPTED, "", "", view, self._n_views(view.image_size))

    def _pose_motion_before(self, stamp_ns: int, T_at: np.ndarray) -> tuple[float, float] | None:
        """Translation (m) and rotation (rad) of the tracked frame over the STILL_POSE_SPAN_S before
        ``stamp_ns``; None when no pose reaches that far back within ``pose_sync_tolerance_s`` (lock held)."""
        earlier = stamp_ns - int(STILL_POSE_SPAN_S * 1e9)
        if earlier < 0:
            return None
        if self._tf is not None:
            found = self._tf_lookup(earlier, final=True)
            T_before = found.transform() if found.ok else None
        else:
            T_before = self._poses.lookup(earlier, self.config.pose_sync_tolerance_s).T_world_tracked
        if T_before is None:
            return None
        distance = float(np.linalg.norm(np.asarray(T_at)[:3, 3] - T_before[:3, 3]))
        return distance, rotation_angle_rad(np.asarray(T_at)[:3, :3], T_before[:3, :3])

    def _accept(self, view: View, geometry: ViewGeometry) -> None:
        self._selector.accept(view, geometry)
        self._observations.append(view)
        self._geometries.append(geometry)

    def _resolve_pending(self) -> None:
        """Decide the pending frames that the newest pose now brackets."""
        newest = self._poses.newest_stamp_ns
        still: deque[_Pending] = deque()
        for entry in self._pending:
            if newest is not None and entry.view.stamp_ns <= newest:
                self._finalise_pending(entry, timed_out=False)
            else:
                still.append(entry)
        self._pending = still

    def _finalise_pending(self, entry: _Pending, timed_out: bool) -> None:
        view = entry.view
        if self._tf is not None:
            decision = self._tf_decide(view, entry.geometry, True, entry.stillness)
            assert decision is not None  # a final lookup is never WAITING
            self._outbox.append(decision)
            return
        lookup = self._poses.lookup(view.stamp_ns, self.config.pose_sync_tolerance_s)
        if lookup.T_world_tracked is not None:
            decision = self._try_accept(self._with_pose(view, lookup.T_world_tracked), entry.geometry, entry.stillness)
        else:
            reason, detail = lookup.reason, lookup.detail
            if timed_out and reason == sync.WAITING_FOR_POSE:
                reason = sync.POSE_STALE
                detail = (
                    f"pose stale: no pose after the image within pending_timeout_s {self.config.pending_timeout_s:g} s"
                )
            decision = self._rejected(view.stamp_ns, reason, detail, view.image_size)
        self._outbox.append(decision)

    def _expire_pending(self) -> None:
        if not self._pending or self._latest_ns is None:
            return
        limit = self._latest_ns - self.config.pending_timeout_s * 1e9
        while self._pending and self._pending[0].view.stamp_ns < limit:
            self._finalise_pending(self._pending.popleft(), timed_out=True)

    def _drop_pending(self, detail: str) -> None:
        while self._pending:
            entry = self._pending.popleft()
            self._outbox.append(self._rejected(entry.view.stamp_ns, TIME_BACKWARDS, detail, entry.view.image_size))

    # ------------------------------------------------------------------ outputs

    @property
    def tf_source(self) -> TfPoseSource | None:
        """The TF pose source (``pose_type: tf``), or None."""
        return self._tf

    @property
    def current_image_size(self) -> ImageSize | None:
        """``(width, height)`` of the latest image (None before the first)."""
        with self._lock:
            return self._current_size

    def contains(self, view: View) -> bool:
        """Whether ``view`` (this very object, e.g. ``FrameDecision.view``) is among the
        accepted views; False after a :meth:`reset` that cleared it."""
        with self._lock:
            return any(v is view for v in reversed(self._observations.views))

    def observations(self) -> ObservationSet:
        """A snapshot of every accepted view (all image sizes)."""
        with self._lock:
            return self._observations.snapshot()

    def _coverage_locked(self, size: ImageSize | None) -> Coverage:
        if size is None:
            return compute_coverage((1, 1), [], [], [] if self.known_pose else None, self._goals)
        pairs = [(v, g) for v, g in zip(self._observations.views, self._geometries) if v.image_size == size]
        views = [v for v, _ in pairs]
        poses = [v.T_world_tracked for v in views if v.T_world_tracked is not None] if self.known_pose else None
        return compute_coverage(size, [v.image_points for v in views], [g for _, g in pairs], poses, self._goals)

    def coverage(self, image_size: ImageSize | None = None) -> Coverage:
        """Coverage of the views at ``image_size`` (default: the current size)."""
        with self._lock:
            return self._coverage_locked(image_size or self._current_size)

    def coverage_image(self, downscale: int = 4) -> np.ndarray | None:
        """RGB ``(H, W, 3)`` uint8 coverage picture of the current size (None before the first image)."""
        with self._lock:
            size = self._current_size
            if size is None:
                return None
            pairs = [(v, g) for v, g in zip(self._observations.views, self._geometries) if v.image_size == size]
        return render_coverage_image(size, [v for v, _ in pairs], downscale, self._goals.grid, [g for _, g in pairs])

    def pose_lag(self) -> PoseLag | None:
        """How much later the pose stamps run than the images' (after ``pose_time_offset_s``), from the
        target's motion (:func:`~camcal_ros.core.clock_offset.estimate_pose_lag`); None without evidence."""
        with self._lock:
            key = (len(self._image_motion) and self._image_motion[-1][0], len(self._pose_motion))
            now = time.monotonic()
            # a few ms of numpy: at most every LAG_REFRESH_S while streaming (status runs at up to 10 Hz)
            if key == self._lag_cache[0] or now - self._lag_computed_s < LAG_REFRESH_S:
                return self._lag_cache[1]
            self._lag_computed_s = now
            image_ns = np.array([e[0] for e in self._image_motion], dtype=np.int64)
            image_uv = np.array([e[1:] for e in self._image_motion], dtype=np.float64).reshape(-1, 2)
            pose_ns = np.array([e[0] for e in self._pose_motion], dtype=np.int64)
            pose_xyz = np.array([e[1:] for e in self._pose_motion], dtype=np.float64).reshape(-1, 3)
        with np.errstate(all="ignore"):  # a fuzzed 1e300 m pose must not warn: it only lowers the correlation
            lag = estimate_pose_lag(image_ns, image_uv, pose_ns, pose_xyz)
        with self._lock:
            self._lag_cache = (key, lag)
        return lag

    def pose_lag_advice(self) -> str:
        """``poses lag images by ~0.30 s: ...`` when the estimated lag matters, else ""."""
        lag = self.pose_lag() if self.known_pose else None
        if lag is None or abs(lag.lag_s) < REPORTED_POSE_LAG_S:
            return ""
        offset = self.config.pose_time_offset_s + lag.lag_s
        which = "lag" if lag.lag_s > 0 else "lead"
        return (
            f"poses {which} images by ~{abs(lag.lag_s):.2f} s: check clock sync or set pose_time_offset_s: {offset:.2f}"
        )

    @property
    def pose_source_name(self) -> str:
        """Where the tracked poses come from: ``pose_topic``, or ``/tf (world -> tracked)``."""
        if self._tf is not None:
            return f"/tf ({self._tf.world_frame} -> {self._tf.tracked_frame})"
        return self.config.pose_topic

    def _no_pose_message(self) -> str | None:
        if not self.known_pose or self._latest_ns is None:
            return None
        since = self._last_pose_ns if self._last_pose_ns is not None else self._first_image_ns
        if since is None or self._last_image_ns is None:
            return None
        silent_s = (self._latest_ns - since) * 1e-9
        if silent_s < self.config.no_pose_warning_s:
            return None
        if self._last_pose_rejected:
            # poses arrive but none is usable: say why, not "no poses"
            return (
                f"no usable poses on {self.pose_source_name} for {silent_s:.0f} s: {self._poses_rejected} "
                f"rejected, the last because {self._last_pose_rejection}"
            )
        return f"no poses on {self.pose_source_name} for {silent_s:.0f} s: publish the target pose or set mode: planar"

    def status(self) -> dict[str, Any]:
        """JSON-able progress report.

        Keys: ``mode``, ``image_size``, ``views_accepted`` (current size),
        ``views_by_size``, ``frames_seen``, ``frames_detected``,
        ``frames_dropped``, ``frames_pending``, ``time_jumps`` (image time jumped
        back: bag loop, simulator reset), ``pose_lag_s`` (estimated lateness of the
        pose stamps, s, or None), ``rejected`` (reason -> count),
        ``poses_received``, ``poses_rejected``, ``last_pose_rejection``,
        ``world_frame``, ``coverage`` (axis -> progress in [0, 1]),
        ``grid_fraction``, ``enough_data``, ``advice`` (list of str),
        ``warnings`` (list of str), ``message`` (one line for a person).
        """
        lag = self.pose_lag() if self.known_pose else None
        lag_advice = self.pose_lag_advice()
        with self._lock:
            size = self._current_size
            coverage = self._coverage_locked(size)
            n_views = self._n_views(size)
            min_views = self.config.gates.min_views
            # the gates calibrate() is judged by that can be known before solving
            enough = n_views >= min_views and coverage.grid_fraction >= self.config.gates.min_coverage
            advice = list(coverage.advice)
            no_pose = self._no_pose_message()
            if no_pose:
                advice.insert(0, no_pose)
            if n_views < min_views:
                advice.append(f"collect {min_views - n_views} more views (have {n_views}, gates.min_views {min_views})")
            if lag_advice:
                advice.insert(0, lag_advice)
            if no_pose:
                message = no_pose
            elif self._last_tf_fault and n_views == 0:
                message = f"no view has a tf pose yet: {self._last_tf_fault}"
            elif size is None and self._last_image_rejection:
                message = (
                    f"no usable images on {self.config.image_topic}: {self._rejections[BAD_IMAGE]} rejected, "
                    f"the last: {self._last_image_rejection}"
                )
            elif size is None:
                message = f"waiting for images on {self.config.image_topic}"
            elif enough:
                message = f"enough data: {n_views} views; calibrate now"
            else:
                message = f"collecting: {n_views} views" + (f"; {advice[0]}" if advice else "")
            return {
                "mode": self.config.mode,
                "image_size": list(size) if size else None,
                "views_accepted": n_views,
                "views_by_size": {_size_text(s): n for s, n in self._observations.image_sizes().items()},
                "frames_seen": self._frames_seen,
                "frames_detected": self._frames_detected,
                "frames_dropped": self._frames_dropped,
                "frames_pending": len(self._pending),
                "time_jumps": self._time_jumps,
                "pose_lag_s": lag.lag_s if lag is not None else None,
                "rejected": dict(sorted(self._rejections.items())),
                "poses_received": self._poses_received,
                "poses_rejected": self._poses_rejected,
                "last_pose_rejection": self._last_pose_rejection,
                "last_tf_fault": self._last_tf_fault,
                "world_frame": self._poses.world_frame,
                "coverage": {k: float(v) for k, v in coverage.progress.items()},
                "grid_fraction": coverage.grid_fraction,
                "enough_data": bool(enough),
                "advice": advice,
                "warnings": list(self._warnings),
                "message": message,
            }

    # ------------------------------------------------------------------ calibration

    def _select_size(self, image_size: ImageSize | None) -> tuple[ImageSize, tuple[View, ...], dict]:
        sizes = self._observations.image_sizes()
        if image_size is not None:
            size = (int(image_size[0]), int(image_size[1]))
        elif self._current_size is not None:
            size = self._current_size
        elif len(sizes) == 1:
            size = next(iter(sizes))
        else:
            raise InsufficientDataError("no views yet: show the target to the camera")
        views = self._observations.views_for_size(size)
        if not views:
            others = ", ".join(f"{n} at {_size_text(s)}" for s, n in sizes.items()) or "none"
            # no "pass image_size": the node's Trigger cannot; the camera as it is now is what is calibrated
            raise InsufficientDataError(
                f"no views at image size {_size_text(size)}, the camera's current size (views: {others}); "
                "collect views at this size"
            )
        return size, views, sizes

    def calibrate(self, image_size: ImageSize | None = None, **solver_options: Any):
        """``solve(...).result``: the calibration alone (see :meth:`solve`)."""
        return self.solve(image_size, **solver_options).result

    def solve(
        self, image_size: ImageSize | None = None, *, check_poses: bool = True, **solver_options: Any
    ) -> SessionSolve:
        """Calibrate from the views of one image size; the result with the views it used.

        Parameters
        ----------
        image_size : tuple of int, optional
            ``(width, height)`` to calibrate; default the current image size.
        check_poses : bool
            known_pose mode: check the poses against the images first (see
            :meth:`_check_poses`: a convention mistake raises
            :class:`PoseCheckError`, single bad poses are left out). False
            solves from the poses as they are (``--skip-pose-check``).
        **solver_options
            Passed to the solver (e.g. ``robust_loss``, ``outlier_k_sigma``), over
            the config's (:attr:`SessionConfig.solver_options`).

        Returns
        -------
        SessionSolve
            ``result`` from :func:`~camcal_ros.core.calibrate.calibrate_known_poses`
            (known_pose mode) or :func:`~camcal_ros.core.calibrate.calibrate_planar`.
            If the solver's outlier rejection left views out (a wrong pose, a
            mismatched detection), the result is that of a second solve from
            scratch without them; :attr:`SessionSolve.rejected_views` names them.

        Raises
        ------
        CalibrationError
            Too few views, degenerate geometry, no convergence, ...; the message
            says what to do.
        """
        with self._lock:
            size, views, sizes = self._select_size(image_size)
            left_out = {s: n for s, n in sizes.items() if s != size}
            if left_out:
                self._warn(
                    f"calibrating {_size_text(size)} ({len(views)} views); not used: "
                    + ", ".join(f"{n} views at {_size_text(s)}" for s, n in left_out.items())
                )
        # solve outside the lock on the immutable views
        try:
            return self._solve(views, size, solver_options, check_poses)
        except CalibrationError:
            raise
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise CalibrationError(f"calibration failed: {type(exc).__name__}: {exc}") from exc

    def _solve(self, views: tuple[View, ...], size: ImageSize, options: dict, check_poses: bool) -> SessionSolve:
        cfg = self.config
        # robust_loss, robust_scale_px, outlier_k_sigma from the config; the caller's win
        options = {**cfg.solver_options, **options}
        if self.known_pose:
            views = tuple(v for v in views if v.T_world_tracked is not None)
            if not views:
                raise InsufficientDataError(
                    f"no views with a tracked pose at {_size_text(size)}: publish {self.pose_source_name} or set "
                    "mode: planar" + (f" (last tf fault: {self._last_tf_fault})" if self._last_tf_fault else "")
                )
        check: PoseCheckReport | None = None
        left_out: list[tuple[View, str]] = []
        warnings: list[str] = []
        if self.known_pose and check_poses:
            check, bad, warnings = self._check_poses(views, size)
            if bad:
                left_out = [(views[i], reason) for i, reason in bad]
                dropped = {i for i, _ in bad}
                views = tuple(v for i, v in enumerate(views) if i not in dropped)
        result = self._solve_views(views, size, options)
        if result.views_rejected:
            # A gross outlier (a wrong pose, a mismatched detection) also poisoned the
            # initial estimate the solver started from; solve again without it, from scratch.
            rejected = {int(i): str(reason) for i, reason in result.views_rejected}
            by_solver = [(views[i], reason) for i, reason in sorted(rejected.items()) if 0 <= i < len(views)]
            kept = tuple(v for i, v in enumerate(views) if i not in rejected)
            try:
                result, views = self._solve_views(kept, size, options), kept
                left_out += by_solver
            except CalibrationError:
                pass  # keep the first result; its views_rejected name the views
        if self.known_pose:
            warnings += pose_noise_warnings(result, cfg.pose_noise_expected_m, cfg.pose_noise_expected_deg)
        if warnings:
            diagnostics = dict(result.model_diagnostics or {})
            diagnostics["advice"] = [*diagnostics.get("advice", []), *warnings]
            result = dataclasses.replace(
                result, model_diagnostics=diagnostics, message=f"{result.message} Pose check: {'; '.join(warnings)}."
            )
            with self._lock:
                for warning in warnings:
                    if warning not in self._warnings:  # once, however often the user calibrates
                        self._warn(warning)
        return SessionSolve(result, views, tuple(left_out), check, tuple(warnings))

    def _check_poses(self, views: tuple[View, ...], size: ImageSize):
        """The poses against the images before a known-pose solve (:mod:`~camcal_ros.core.pose_checks`).

        A convention mistake (inverted poses, quaternion order, millimetres,
        the mount), poses that disagree with the images for another reason, or
        a target offset left out raise :class:`PoseCheckError` with the fix
        named: the solver would converge somewhere wrong, or give a generic
        "not converged". Single bad poses are left out of the solve (returned
        with the reason, each named by its image stamp): one such pose pulls
        every estimate towards itself, and the solver's own per-point outlier
        rejection is tuned for pixels, not a 1-2 degree pose error spread over
        a whole view. A square size the metric poses disagree with is a warning.

        Returns
        -------
        check : PoseCheckReport or None
            None when too few views for the check's planar calibration.
        bad : list of (int, str)
            Indices into ``views`` of the poses to leave out, with the reason.
        warnings : list of str
        """
        cfg = self.config
        tracked = cfg.camera_mount == "tracked"
        try:
            check = check_poses_against_views(
                np.array([v.T_world_tracked for v in views]),
                [v.object_points for v in views],
                [v.image_points for v in views],
                size,
                camera_mount=cfg.camera_mount,
                square_size_m=cfg.target.square_size,
                estimate_target_offset=cfg.estimate_target_offset or tracked,
            )
        except CalibrationError as exc:
            # too few or degenerate views for the planar calibration the check needs: the solver says more
            _log.info("pose check skipped: %s", exc)
            return None, [], []
        bad, warnings = pose_check_outcome(
            check, views, cfg.camera_mount, self.pose_source_name, cfg.target.square_size, self._tf is not None
        )
        return check, bad, warnings

    def _solve_views(self, views: tuple[View, ...], size: ImageSize, options: dict):
        from . import calibrate as solvers

        cfg = self.config
        if self.known_pose:
            return solvers.calibrate_known_poses(
                [v.object_points for v in views],
                [v.image_points for v in views],
                [v.T_world_tracked for v in views],
                size,
                model=cfg.model,
                fix=cfg.fix,
                # eye-in-hand: the target's place in the world is never known a priori
                estimate_target_offset=cfg.estimate_target_offset or cfg.camera_mount == "tracked",
                camera_on_tracked=cfg.camera_mount == "tracked",
                trust_poses=cfg.trust_poses,
                **{**cfg.pose_noise_options, **options},
            )
        return solvers.calibrate_planar(
            [v.object_points for v in views],
            [v.image_points for v in views],
            size,
            model=cfg.model,
            fix=cfg.fix,
            **options,
        )

    def check_gates(self, result: CalibrationResult) -> list[str]:
        """Every gate ``result`` fails, as sentences (empty: the calibration is good enough)."""
        gates = self.config.gates
        failed: list[str] = []
        if not result.success:
            failed.append(f"the solver did not converge: {result.message}")
        rms = float(result.rms_px)
        if not math.isfinite(rms) or rms > gates.max_rms_px:
            failed.append(
                f"RMS reprojection error {rms:.3f} px exceeds gates.max_rms_px {gates.max_rms_px:g} px: "
                "check the target dimensions and remove blurred views"
            )
        # the larger of the formal and the cross-validated std (CalibrationResult.std_for_gates)
        std = result.std_for_gates or {}
        for name in ("fx", "fy"):
            value = float(getattr(result.intrinsics, name))
            sigma = std.get(name)
            if sigma is None:
                continue  # held fixed
            relative = float(sigma) / abs(value) if value else math.inf
            if not math.isfinite(relative) or relative > gates.max_rel_std_f:
                failed.append(
                    f"{name} uncertainty {100 * relative:.2f} % exceeds gates.max_rel_std_f "
                    f"{100 * gates.max_rel_std_f:g} %: add tilted views at several distances"
                )
        at_ceiling = (result.variance_components or {}).get("at_ceiling")
        if at_ceiling:
            failed.append(
                f"the estimated tracked-pose noise ({' and '.join(at_ceiling)}) reached its ceiling: the poses "
                "disagree with the images far beyond tracker noise (a wrong pose, wrong frames or "
                "T_tracked_target); keep outlier_k_sigma on, check the tracker, or set trust_poses: false"
            )
        n_used = len(result.views_used) or len(result.per_view_rms_px)
        if n_used < gates.min_views:
            failed.append(f"{n_used} views used, gates.min_views needs {gates.min_views}: collect more views")
        coverage = self.coverage((int(result.image_size[0]), int(result.image_size[1])))
        if coverage.grid_fraction < gates.min_coverage:
            hint = f": {coverage.advice[0]}" if coverage.advice else ""
            failed.append(
                f"corners cover {100 * coverage.grid_fraction:.0f} % of the image grid, gates.min_coverage needs "
                f"{100 * gates.min_coverage:.0f} %{hint}"
            )
        return failed

    # ------------------------------------------------------------------ files

    def save_observations(self, path: str | Path | None = None) -> Path:
        """Save every view (atomically) inside ``output_dir`` (default ``observations.npz``).

        Raises
        ------
        ConfigurationError
            If ``path`` lies outside ``output_dir``.
        """
        target = resolve_inside(self.config.output_path, path if path is not None else OBSERVATIONS_FILE)
        target.parent.mkdir(parents=True, exist_ok=True)
        return self.observations().save(target)


def _as_stamp(stamp_ns: Any) -> int | None:
    if isinstance(stamp_ns, bool):
        return None
    if isinstance(stamp_ns, (int, np.integer)):
        value = int(stamp_ns)
        return value if value >= 0 else None
    return None
