"""The rig's frame pipeline: one thread owns what goes into the :class:`RigSession`.

As :mod:`.pipeline` for one camera: subscription callbacks (the spinning
thread) only enqueue (an image as its message with its camera's name, a pose
as a matrix) into one :class:`~.pipeline.InputQueue`; this thread takes them
off in order (every waiting pose before the next frame), converts and detects
(no lock held), feeds the rig session, and counts. Frames of all cameras share
the queue (``queue_size`` per camera), so a slow detection drops the oldest
frame of whichever camera and counts it for that camera.

:attr:`RigPipeline.lock` is held while the session decides a frame and by a
reset, so a view accepted just before a reset is never counted after it.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable
from typing import Any, cast

from sensor_msgs.msg import CompressedImage

from ..core.errors import CalibrationError
from ..core.rig_session import RigSession
from ..core.session import FrameDecision
from . import conversions as conv
from .pipeline import InputQueue, PoseInput, _too_large
from .stats import NodeStats

__all__ = ["RigPipeline"]


class RigPipeline:
    """The rig's pipeline thread: conversion, detection, the rig session's inputs.

    Parameters
    ----------
    rig : RigSession
    stats : NodeStats
    on_decisions : callable or None
        ``on_decisions([(camera, FrameDecision), ...])`` on this thread after every batch of final decisions.
    queue_size : int
        Frames waiting for detection per camera (the queue holds ``queue_size x cameras``).
    poll_period_s : float
        How often, when idle, frames waiting for a pose are decided (timeouts).
    """

    def __init__(
        self,
        rig: RigSession,
        stats: NodeStats,
        on_decisions: Callable[[list], None] | None,
        queue_size: int,
        poll_period_s: float,
    ) -> None:
        self.rig = rig
        self.lock = threading.Lock()
        self._stats = stats
        self._on_decisions = on_decisions
        self._queue = InputQueue(int(queue_size) * len(rig.camera_names))
        self._poll_period_s = float(poll_period_s)
        self._counts_lock = threading.Lock()
        self._received: Counter = Counter()
        self._dropped: Counter = Counter()
        self._frame_ids: dict[str, str] = {}  # camera -> header frame of its latest image
        self._thread = threading.Thread(target=self._run, name="camcal-rig-pipeline", daemon=True)

    def start(self) -> None:
        self._thread.start()

    # -- the spinning thread: enqueue only -------------------------------------------------

    def put_frame(self, camera: str, msg: Any, stamp_ns: int) -> None:
        with self._counts_lock:
            self._received[camera] += 1
        if self._queue.put_frame((camera, msg, stamp_ns)):
            # the oldest frame of the queue went; whose is not known here: count it for the rig
            self._stats.add_dropped(1)
            with self._counts_lock:
                self._dropped["any"] += 1

    def put_pose(self, pose: PoseInput) -> None:
        if self._queue.put_pose(pose):
            self._stats.reject("pose", "queue_full", "the pipeline thread fell behind; the oldest pose was dropped")

    # -- read from any thread ----------------------------------------------------------------

    def frames_waiting(self) -> int:
        return self._queue.frames_waiting()

    def counts(self) -> dict[str, Any]:
        """``received`` (camera -> images enqueued) and ``dropped`` (frames the queue dropped)."""
        with self._counts_lock:
            return {"received": dict(self._received), "dropped": int(sum(self._dropped.values()))}

    def frame_id(self, camera: str) -> str:
        """The header frame of ``camera``'s latest image ("" before one)."""
        with self._counts_lock:
            return self._frame_ids.get(camera, "")

    # -- the thread -------------------------------------------------------------------------

    def _run(self) -> None:
        while True:
            item = self._queue.get(timeout_s=self._poll_period_s)
            kind, value = item if item is not None else ("poll", None)
            value = cast(Any, value)
            if kind == "closed":
                return
            try:
                if kind == "poll":
                    self._decide([])
                elif kind == "pose":
                    self._on_pose(value)
                else:
                    self._on_frame(*value)
            except Exception as exc:  # a bug met by one message costs that message
                self._stats.internal_error(f"rig_pipeline_{kind}", exc)

    def _on_pose(self, pose: PoseInput) -> None:
        with self.lock:
            decision = self.rig.add_pose(pose.T_world_tracked, pose.stamp_ns, pose.frame_id)
            self._decide_locked([])
        if not decision.accepted:
            self._stats.reject("pose", decision.code, decision.reason)

    def _on_frame(self, camera: str, msg: Any, stamp_ns: int) -> None:
        too_large = _too_large(msg)
        if too_large:
            self._stats.reject("image", "too_large", too_large)
            return
        with self._counts_lock:
            self._frame_ids[camera] = str(msg.header.frame_id)
        try:
            if isinstance(msg, CompressedImage):
                gray = conv.compressed_image_to_gray(msg, eight_bit=False)
            else:
                gray = conv.image_to_gray(msg, eight_bit=False)
            found = self.rig.find_target(camera, gray, stamp_ns)  # detection: no lock held
        except conv.RejectedMessage as exc:
            self._stats.reject("image", exc.reason, str(exc))
            return
        except CalibrationError as exc:
            self._stats.reject("image", "invalid", str(exc))
            return
        with self.lock:
            first = found if isinstance(found, FrameDecision) else self.rig.add_detection(camera, found, stamp_ns)
            self._decide_locked([(camera, first)])

    def _decide(self, decisions: list) -> None:
        with self.lock:
            self._decide_locked(decisions)

    def _decide_locked(self, decisions: list) -> None:
        final = [(c, d) for c, d in decisions + self.rig.poll() if not d.pending]
        if final and self._on_decisions is not None:
            self._on_decisions(final)

    # -- other threads ----------------------------------------------------------------------

    def reset(self) -> None:
        """Forget every view and frame stamp of every camera (under the lock)."""
        with self.lock:
            self.rig.reset()
        with self._counts_lock:
            self._received.clear()
            self._dropped.clear()

    def stop(self, timeout_s: float = 30.0) -> None:
        """Stop the thread (it finishes the frame in hand); frames still queued are discarded."""
        self._queue.close()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=timeout_s)
