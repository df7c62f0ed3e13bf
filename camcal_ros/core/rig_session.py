"""A rig session: the streams of N >= 2 cameras (and poses) in, a rig calibration out.

One :class:`~camcal_ros.core.session.CalibrationSession` per camera does what
it does for a single camera (the stamp rule, detection, selection, pose sync,
coverage); this module adds only what a rig needs on top:

* **Pairing** (:func:`pair_frames`): frames of different cameras belong to one
  rig view (one instant) when each is the other's nearest frame in stamp and
  the two stamps differ by at most ``rig_sync_tolerance_s``. Every frame the
  rig is offered counts, detected or not: a right frame without the board is
  still the right camera's frame of that instant (the view is then the left's
  alone). A mutual-nearest pair farther apart than the tolerance is *refused*:
  counted, its spread reported, and each frame stays a view of its own camera
  only (it still constrains that camera's lens, never the relative pose: the
  board may have moved between the two captures).
* **Solve**: planar mode :func:`~camcal_ros.core.rig.calibrate_rig_planar` on
  the paired rig views; known-pose mode
  :func:`~camcal_ros.core.rig.calibrate_rig_known_poses` on every camera's own
  views (each carries its tracked pose; no pairing needed, cameras need not
  see the board together).
* **Gates**: each camera's gates (:meth:`CalibrationSession.check_gates` on its
  part of the joint solve) and ``gates.max_baseline_std_mm``
  (:func:`~camcal_ros.core.rig.rig_gate_failures`).
* **Coverage and advice** per camera (its session's) and per pair of cameras
  (over the rig views both saw, in each camera's image).

Usage (the node and ``camcal calibrate --image-topics`` both)::

    rig = RigSession(config, ["left", "right"], ["/left/image_raw", "/right/image_raw"])
    rig.add_pose(T_world_tracked, stamp_ns, frame_id)       # known_pose mode: every camera's
    decision = rig.add_image("left", image, stamp_ns)       # FrameDecision of the left session
    for camera, late in rig.poll(): ...                     # frames that waited for a pose
    rig.status()                                            # JSON-able, per camera and per pair
    solved = rig.solve()                                    # RigSolve: result + pairing
    failed = rig.check_gates(solved.result)

Stamps are integer nanoseconds on one clock for every camera (what the
drivers put in ``header.stamp``). Not supported for rigs (a clear
:class:`~camcal_ros.core.errors.ConfigurationError`): ``resume`` and poses
from TF (``pose_type: tf``).
"""

from __future__ import annotations

import dataclasses
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import SessionConfig
from .coverage import CoverageGoals, compute_coverage, view_geometry
from .errors import CalibrationError, ConfigurationError, InsufficientDataError
from .observations import View
from .session import CalibrationSession, Detector, FrameDecision, ImageSize

__all__ = ["RigPairing", "RigSolve", "RigSession", "pair_frames", "camera_name_from_topic", "MAX_FRAME_STAMPS"]

#: Frame stamps kept per camera for pairing (an hour at 30 Hz is 108 000).
MAX_FRAME_STAMPS = 200_000
#: Rig views two cameras must share (planar mode) before status calls the data enough.
MIN_SHARED_VIEWS = 3
#: Advice lines shown per camera and per pair.
ADVICE_PER_SOURCE = 2


def camera_name_from_topic(topic: str) -> str:
    """The camera's name from its image topic's namespace: ``/left/image_raw`` -> ``left``,
    ``/rig/cam1/image_raw`` -> ``cam1``; a topic without a namespace gives its own name."""
    parts = [p for p in topic.strip("/").split("/") if p]
    if not parts:
        return ""
    if len(parts) >= 2 and parts[-1] in ("image_raw", "image", "image_rect", "compressed", "image_color", "image_mono"):
        parts = parts[:-1]
        if parts[-1] in ("image_raw", "image") and len(parts) >= 2:  # .../image_raw/compressed
            parts = parts[:-1]
    return parts[-1]


# --------------------------------------------------------------------------- pairing


@dataclass(frozen=True)
class RigPairing:
    """Rig views formed from the cameras' frames (:func:`pair_frames`).

    Attributes
    ----------
    views : tuple of tuple of (View or None)
        One rig view per instant, in stamp order; entry ``k`` is camera k's
        accepted view then, or None (it did not see the board, or its frame was
        refused).
    spread_median_s, spread_max_s : float or None
        ``|stamp_a - stamp_b|`` of every mutual-nearest pair of frames of two
        cameras (all frames offered, detected or not), seconds; None without any.
    n_frame_pairs : int
        Those pairs.
    refused : int
        Pairs involving an accepted view whose stamps differ by more than the
        tolerance: split into single-camera views.
    refused_max_s : float or None
        The largest stamp difference among them, seconds.
    """

    views: tuple[tuple[View | None, ...], ...]
    spread_median_s: float | None
    spread_max_s: float | None
    n_frame_pairs: int
    refused: int
    refused_max_s: float | None

    def shared(self, a: int, b: int) -> list[tuple[View, View]]:
        """``(view of a, view of b)`` of the rig views both cameras saw."""
        out = []
        for v in self.views:
            va, vb = v[a], v[b]
            if va is not None and vb is not None:
                out.append((va, vb))
        return out

    def summary(self, names: Sequence[str]) -> dict[str, Any]:
        """JSON-able: rig views, views per pair, spread, refused."""
        K = len(names)
        return {
            "rig_views": len(self.views),
            "views_seen_by_all": sum(1 for v in self.views if all(x is not None for x in v)),
            "views_per_pair": {
                f"{names[a]}+{names[b]}": len(self.shared(a, b)) for a in range(K) for b in range(a + 1, K)
            },
            "stamp_spread_median_s": self.spread_median_s,
            "stamp_spread_max_s": self.spread_max_s,
            "frame_pairs": self.n_frame_pairs,
            "refused_views": self.refused,
            "refused_spread_max_s": self.refused_max_s,
        }


def _sorted_unique(stamps: np.ndarray) -> np.ndarray:
    """Sorted distinct stamps; a stable sort, fast on the nearly sorted stream of a camera."""
    out = np.sort(stamps, kind="stable")
    return out[np.concatenate(([True], out[1:] != out[:-1]))] if len(out) else out


def _nearest(sorted_stamps: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Index into ``sorted_stamps`` of the stamp nearest each query (ties: the earlier)."""
    right = np.clip(np.searchsorted(sorted_stamps, queries), 0, len(sorted_stamps) - 1)
    left = np.clip(right - 1, 0, len(sorted_stamps) - 1)
    take_left = np.abs(queries - sorted_stamps[left]) <= np.abs(sorted_stamps[right] - queries)
    return np.where(take_left, left, right)


def pair_frames(
    frame_stamps: Sequence[Sequence[int] | np.ndarray], views: Sequence[Sequence[View]], tolerance_ns: int
) -> RigPairing:
    """Group the cameras' accepted views into rig views (module notes).

    Parameters
    ----------
    frame_stamps : one sequence (or int64 array) of int per camera
        Stamps (ns) of every frame each camera was offered, detected or not;
        the stamps of ``views`` are added to them.
    views : one sequence of View per camera
        The camera's accepted views.
    tolerance_ns : int
        Largest stamp difference of two frames of one instant, nanoseconds.

    Returns
    -------
    RigPairing
    """
    K = len(views)
    if len(frame_stamps) != K:
        raise ValueError(f"frame_stamps has {len(frame_stamps)} cameras, views {K}")
    by_stamp = [{int(v.stamp_ns): v for v in vs} for vs in views]
    S = [
        _sorted_unique(np.concatenate([np.asarray(f, dtype=np.int64).reshape(-1), np.fromiter(a, np.int64, len(a))]))
        for f, a in zip(frame_stamps, by_stamp)
    ]
    parent: dict[tuple[int, int], tuple[int, int]] = {}

    def find(x: tuple[int, int]) -> tuple[int, int]:
        parent.setdefault(x, x)
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    spreads: list[np.ndarray] = []
    refused: list[int] = []
    for a in range(K):
        for b in range(a + 1, K):
            if not len(S[a]) or not len(S[b]):
                continue
            ia = _nearest(S[b], S[a])
            mutual = _nearest(S[a], S[b][ia]) == np.arange(len(S[a]))
            sa, sb = S[a][mutual], S[b][ia[mutual]]
            dt = np.abs(sa - sb)
            spreads.append(dt)
            involved = np.isin(sa, np.fromiter(by_stamp[a], np.int64)) | np.isin(sb, np.fromiter(by_stamp[b], np.int64))
            for s_a, s_b, d in zip(sa[involved].tolist(), sb[involved].tolist(), dt[involved].tolist()):
                if d <= tolerance_ns:
                    parent[find((a, s_a))] = find((b, s_b))
                else:
                    refused.append(d)
    groups: dict[tuple[int, int], list[View | None]] = {}
    extra: list[list[View | None]] = []
    for k in range(K):
        for stamp, view in sorted(by_stamp[k].items()):
            group = groups.setdefault(find((k, stamp)), [None] * K)
            if group[k] is None:
                group[k] = view
            else:  # a chain of pairs put two frames of camera k in one instant: keep them apart
                alone: list[View | None] = [None] * K
                alone[k] = view
                extra.append(alone)
    rig_views = sorted(
        (tuple(g) for g in [*groups.values(), *extra]),
        key=lambda g: min(v.stamp_ns for v in g if v is not None),
    )
    all_dt = np.concatenate(spreads) if spreads else np.zeros(0, dtype=np.int64)
    return RigPairing(
        views=tuple(rig_views),
        spread_median_s=float(np.median(all_dt)) * 1e-9 if len(all_dt) else None,
        spread_max_s=float(all_dt.max()) * 1e-9 if len(all_dt) else None,
        n_frame_pairs=int(len(all_dt)),
        refused=len(refused),
        refused_max_s=max(refused) * 1e-9 if refused else None,
    )


# --------------------------------------------------------------------------- session


@dataclass(frozen=True)
class RigSolve:
    """A rig calibration with what it was solved from.

    Attributes
    ----------
    result : RigCalibrationResult
    pairing : RigPairing
        The rig views at solve time (planar mode: the solver's input, in order).
    image_sizes : tuple of (width, height)
        Per camera, the size calibrated.
    object_points, image_points : tuple (per camera) of lists of arrays or None
        The solver's input: planar ``[camera][rig view]`` (None where the
        camera did not see that view); known-pose ``[camera][its own view]``.
    views : tuple (per camera) of tuple of View
        Known-pose mode: each camera's views in solver order; planar: its views
        in rig-view order (the non-None entries of ``pairing.views``).
    """

    result: Any
    pairing: RigPairing
    image_sizes: tuple[ImageSize, ...]
    object_points: tuple[list, ...]
    image_points: tuple[list, ...]
    views: tuple[tuple[View, ...], ...]


class RigSession:
    """Collects views of N >= 2 cameras and calibrates them as one rig.

    Parameters
    ----------
    config : SessionConfig
        Shared by the cameras (target, mode, model, selection, gates,
        ``rig_sync_tolerance_s``); each camera's session gets a copy with its
        ``camera_name`` and ``image_topic``.
    camera_names : sequence of str
        Unique, camera 0 first (the rig frame).
    image_topics : sequence of str, optional
        One per camera (for the sessions' messages); default ``/<name>/image_raw``.
    detector : callable, optional
        As :class:`CalibrationSession`'s.

    Raises
    ------
    ConfigurationError
        Fewer than two cameras, repeated or empty names, a topic count that
        differs from the names', ``resume`` (rigs do not resume yet).
    """

    def __init__(
        self,
        config: SessionConfig,
        camera_names: Sequence[str],
        image_topics: Sequence[str] = (),
        *,
        detector: Detector | None = None,
    ) -> None:
        names = [str(n) for n in camera_names]
        if len(names) < 2:
            raise ConfigurationError(f"a rig needs at least two cameras, got {names}")
        if any(not n for n in names) or len(set(names)) != len(names):
            raise ConfigurationError(f"camera names of a rig must be unique and non-empty, got {names}")
        topics = [str(t) for t in image_topics] or [f"/{n}/image_raw" for n in names]
        if len(topics) != len(names):
            raise ConfigurationError(f"{len(topics)} image topics for {len(names)} camera names ({names})")
        if config.resume:
            raise ConfigurationError(
                "resume: true is not supported for camera rigs yet; set resume: false (the views are not saved)"
            )
        self.config = config.validate()
        self.camera_names: tuple[str, ...] = tuple(names)
        self.image_topics: tuple[str, ...] = tuple(topics)
        self.known_pose = config.mode == "known_pose"
        self.sessions: tuple[CalibrationSession, ...] = tuple(
            CalibrationSession(dataclasses.replace(config, camera_name=n, image_topic=t), detector=detector)
            for n, t in zip(names, topics)
        )
        self._tolerance_ns = int(round(config.rig_sync_tolerance_s * 1e9))
        self._goals = CoverageGoals(min_grid_fraction=config.gates.min_coverage)
        self._lock = threading.Lock()  # guards the frame stamps only; the sessions have their own
        self._frames: list[deque[int]] = [deque(maxlen=MAX_FRAME_STAMPS) for _ in names]

    # ------------------------------------------------------------------ inputs

    def index(self, camera: str) -> int:
        """Camera index of ``camera``; ConfigurationError naming the rig's cameras."""
        try:
            return self.camera_names.index(camera)
        except ValueError:
            raise ConfigurationError(
                f"no camera {camera!r} in the rig; cameras are {list(self.camera_names)}"
            ) from None

    def note_frame(self, camera: str, stamp_ns: int) -> None:
        """Record that ``camera`` was offered a frame at ``stamp_ns`` (for pairing; done by the image calls)."""
        k = self.index(camera)
        if isinstance(stamp_ns, (int, np.integer)) and not isinstance(stamp_ns, bool) and stamp_ns >= 0:
            with self._lock:
                self._frames[k].append(int(stamp_ns))

    def add_image(self, camera: str, image: np.ndarray, stamp_ns: int) -> FrameDecision:
        """:meth:`CalibrationSession.add_image` of ``camera``'s session (the frame counted for pairing)."""
        self.note_frame(camera, stamp_ns)
        return self.sessions[self.index(camera)].add_image(image, stamp_ns)

    def find_target(self, camera: str, image: np.ndarray, stamp_ns: int) -> Any:
        """:meth:`CalibrationSession.find_target` of ``camera``'s session (the frame counted for pairing)."""
        self.note_frame(camera, stamp_ns)
        return self.sessions[self.index(camera)].find_target(image, stamp_ns)

    def add_detection(self, camera: str, detection: Any, stamp_ns: int) -> FrameDecision:
        """:meth:`CalibrationSession.add_detection` of ``camera``'s session."""
        return self.sessions[self.index(camera)].add_detection(detection, stamp_ns)

    def add_pose(self, T_world_tracked: np.ndarray, stamp_ns: int, frame_id: str = ""):
        """One tracked pose, for every camera's session; returns camera 0's :class:`PoseDecision`
        (all decide alike: same buffer rules, same pose)."""
        decisions = [s.add_pose(T_world_tracked, stamp_ns, frame_id) for s in self.sessions]
        return decisions[0]

    def poll(self, now_ns: int | None = None) -> list[tuple[str, FrameDecision]]:
        """``(camera, decision)`` of frames that were pending, since the last call."""
        return [(n, d) for n, s in zip(self.camera_names, self.sessions) for d in s.poll(now_ns)]

    def flush(self) -> list[tuple[str, FrameDecision]]:
        """Decide every pending frame now (end of a recording)."""
        return [(n, d) for n, s in zip(self.camera_names, self.sessions) for d in s.flush()]

    def note_dropped(self, camera: str, count: int = 1) -> None:
        self.sessions[self.index(camera)].note_dropped(count)

    def reset(self) -> None:
        """Forget every view, pose, frame stamp and counter of every camera."""
        for s in self.sessions:
            s.reset()
        with self._lock:
            for frames in self._frames:
                frames.clear()

    # ------------------------------------------------------------------ outputs

    def _current_views(self) -> tuple[list[ImageSize | None], list[tuple[View, ...]]]:
        sizes, views = [], []
        for s in self.sessions:
            size = s.current_image_size
            sizes.append(size)
            views.append(s.observations().views_for_size(size) if size is not None else ())
        return sizes, views

    def pairing(self) -> RigPairing:
        """The rig views the cameras' current views form now."""
        _sizes, views = self._current_views()
        return pair_frames(self._frame_arrays(), views, self._tolerance_ns)

    def _frame_arrays(self) -> list[np.ndarray]:
        with self._lock:
            return [np.fromiter(f, np.int64, len(f)) for f in self._frames]

    def _pair_advice(self, pairing: RigPairing, sizes: list[ImageSize | None]) -> tuple[dict, list[str], list[str]]:
        """Per pair: shared views and their coverage; advice that links cameras; coverage advice per pair."""
        names, K = self.camera_names, len(self.camera_names)
        out: dict[str, dict] = {}
        advice: list[str] = []
        for a in range(K):
            for b in range(a + 1, K):
                shared = pairing.shared(a, b)
                key = f"{names[a]}+{names[b]}"
                entry: dict[str, Any] = {"views": len(shared)}
                if not shared:
                    out[key] = entry
                    continue
                for k, side in ((a, 0), (b, 1)):
                    size = sizes[k]
                    if size is None:
                        continue
                    points = [pair[side].image_points for pair in shared]
                    try:
                        geometries = [
                            view_geometry(pair[side].image_points, pair[side].object_points, size) for pair in shared
                        ]
                    except CalibrationError:
                        continue
                    coverage = compute_coverage(size, points, geometries, None, self._goals)
                    entry[f"grid_fraction_{names[k]}"] = coverage.grid_fraction
                    if not self.known_pose:  # known poses tie the cameras through the world, not shared views
                        for text in coverage.advice[:1]:
                            advice.append(f"views {names[a]} and {names[b]} both saw, in {names[k]}'s image: {text}")
                out[key] = entry
        if not self.known_pose:
            # planar: a camera is placed only through views it shares with a camera linked to camera 0
            linked = _linked_to_first(K, [(a, b) for a in range(K) for b in range(a + 1, K) if pairing.shared(a, b)])
            links = [
                f"no view links {names[k]} to {names[0]}: show the board to {names[k]} and to a camera linked "
                f"to {names[0]} at once"
                for k in range(1, K)
                if k not in linked
            ]
        else:
            links = []
        return out, links, advice

    def status(self) -> dict[str, Any]:
        """JSON-able progress: per camera its session's status, the rig's pairing, advice.

        Keys: ``mode``, ``cameras`` (name -> :meth:`CalibrationSession.status`),
        ``rig`` (:meth:`RigPairing.summary` plus ``rig_sync_tolerance_s`` and
        ``pairs``: per pair its shared views and their grid coverage in each
        image), ``enough_data``, ``advice`` (per camera and per pair, prefixed
        with the camera names), ``message``.
        """
        cameras = {n: s.status() for n, s in zip(self.camera_names, self.sessions)}
        sizes, _views = self._current_views()
        pairing = self.pairing()
        pairs, links, pair_advice = self._pair_advice(pairing, sizes)
        advice: list[str] = list(links)
        for name, st in cameras.items():
            advice.extend(f"{name}: {text}" for text in st["advice"][:ADVICE_PER_SOURCE])
        advice.extend(pair_advice)
        if pairing.refused:
            advice.insert(
                0,
                f"{pairing.refused} views refused: the cameras' stamps differ by up to "
                f"{1e3 * (pairing.refused_max_s or 0.0):.1f} ms, more than rig_sync_tolerance_s "
                f"{1e3 * self.config.rig_sync_tolerance_s:g} ms; trigger the cameras together or raise the tolerance",
            )
        enough = all(st["enough_data"] for st in cameras.values())
        if not self.known_pose:
            K = len(self.camera_names)
            linked = all(
                max(len(pairing.shared(min(a, k), max(a, k))) for a in range(K) if a != k) >= MIN_SHARED_VIEWS
                for k in range(K)
            )
            enough = enough and linked
        waiting = [n for n, st in cameras.items() if st["image_size"] is None]
        if waiting:
            message = "waiting for images of " + ", ".join(waiting)
        elif enough:
            message = f"enough data: {len(pairing.views)} rig views; calibrate now"
        else:
            message = f"collecting: {len(pairing.views)} rig views" + (f"; {advice[0]}" if advice else "")
        rig = pairing.summary(self.camera_names)
        rig["rig_sync_tolerance_s"] = self.config.rig_sync_tolerance_s
        rig["pairs"] = pairs
        return {
            "mode": self.config.mode,
            "camera_names": list(self.camera_names),
            "cameras": cameras,
            "rig": rig,
            "enough_data": bool(enough),
            "advice": advice,
            "message": message,
        }

    # ------------------------------------------------------------------ calibration

    def solve(self) -> RigSolve:
        """Calibrate the rig from every camera's views at its current image size.

        Returns
        -------
        RigSolve

        Raises
        ------
        CalibrationError
            A camera without views (the message names it), too few shared
            views, degenerate geometry, ...; the message says what to do.
        """
        cfg = self.config
        sizes, views = self._current_views()
        for name, size, vs in zip(self.camera_names, sizes, views):
            if size is None or not vs:
                raise InsufficientDataError(f"camera {name!r} has no views yet: show it the target")
        image_sizes = tuple(s for s in sizes if s is not None)
        pairing = pair_frames(self._frame_arrays(), views, self._tolerance_ns)
        names = list(self.camera_names)
        options = dict(cfg.solver_options)
        try:
            if self.known_pose:
                posed = [tuple(v for v in vs if v.T_world_tracked is not None) for vs in views]
                for name, vs in zip(names, posed):
                    if not vs:
                        raise InsufficientDataError(
                            f"camera {name!r} has no view with a tracked pose: publish the poses"
                        )
                obj = tuple([v.object_points for v in vs] for vs in posed)
                img = tuple([v.image_points for v in vs] for vs in posed)
                used: tuple[tuple[View, ...], ...] = tuple(posed)
                from .rig import calibrate_rig_known_poses

                tracked = cfg.camera_mount == "tracked"
                result = calibrate_rig_known_poses(
                    list(obj),
                    list(img),
                    [[v.T_world_tracked for v in vs] for vs in posed],
                    list(image_sizes),
                    camera_on_tracked=tracked,
                    estimate_target_offset=cfg.estimate_target_offset or tracked,
                    camera_names=names,
                    model=cfg.model,
                    fix=cfg.fix,
                    **options,
                )
            else:
                from .rig import calibrate_rig_planar

                obj, img, used = _planar_inputs(pairing, len(names))
                result = calibrate_rig_planar(
                    list(obj), list(img), list(image_sizes), camera_names=names, model=cfg.model, fix=cfg.fix, **options
                )
        except CalibrationError:
            raise
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise CalibrationError(f"rig calibration failed: {type(exc).__name__}: {exc}") from exc
        return RigSolve(result, pairing, image_sizes, obj, img, used)

    def check_gates(self, result: Any) -> list[str]:
        """Every gate ``result`` fails, as sentences naming the camera (empty: good enough).

        Each camera's own gates (RMS, sigma of f, coverage, views) on its part of
        the joint solve, then ``gates.max_baseline_std_mm`` (0: off) on every baseline.
        """
        from .rig import rig_gate_failures

        failed: list[str] = []
        for name, session, camera in zip(self.camera_names, self.sessions, result.cameras):
            failed.extend(f"{name}: {text}" for text in session.check_gates(camera))
        limit = self.config.gates.max_baseline_std_mm
        failed.extend(rig_gate_failures(result, limit if limit > 0 else None))
        return failed


def _planar_inputs(
    pairing: RigPairing, K: int
) -> tuple[tuple[list, ...], tuple[list, ...], tuple[tuple[View, ...], ...]]:
    """``calibrate_rig_planar``'s ``object_points[k][i]``, ``image_points[k][i]`` (None where camera k
    did not see rig view i) and each camera's views in rig-view order."""
    obj: list[list] = [[] for _ in range(K)]
    img: list[list] = [[] for _ in range(K)]
    used: list[list[View]] = [[] for _ in range(K)]
    for rig_view in pairing.views:
        for k, view in enumerate(rig_view):
            obj[k].append(view.object_points if view is not None else None)
            img[k].append(view.image_points if view is not None else None)
            if view is not None:
                used[k].append(view)
    return tuple(obj), tuple(img), tuple(tuple(u) for u in used)


def _linked_to_first(K: int, edges: list[tuple[int, int]]) -> set[int]:
    """Cameras connected to camera 0 through ``edges`` (pairs of cameras with a shared view)."""
    linked, grown = {0}, True
    while grown:
        grown = False
        for a, b in edges:
            if (a in linked) != (b in linked):
                linked.update((a, b))
                grown = True
    return linked
