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
from typing import Any

from ..core.rig_session import RigSession
from ..core.session import FrameDecision
from .pipeline import PoseInput, QueueThread
from .stats import NodeStats

__all__ = ["RigPipeline"]


class RigPipeline(QueueThread):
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
        super().__init__(int(queue_size) * len(rig.camera_names), poll_period_s, stats, "rig_pipeline")
        self.rig = rig
        self.lock = threading.Lock()
        self._on_decisions = on_decisions
        self._counts_lock = threading.Lock()
        self._received: Counter = Counter()
        self._dropped: Counter = Counter()
        self._frame_ids: dict[str, str] = {}  # camera -> header frame of its latest image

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

    def counts(self) -> dict[str, Any]:
        """``received`` (camera -> images enqueued) and ``dropped`` (frames the queue dropped)."""
        with self._counts_lock:
            return {"received": dict(self._received), "dropped": int(sum(self._dropped.values()))}

    def frame_id(self, camera: str) -> str:
        """The header frame of ``camera``'s latest image ("" before one)."""
        with self._counts_lock:
            return self._frame_ids.get(camera, "")

    # -- the thread -------------------------------------------------------------------------

    def _handle(self, kind: str, value: Any) -> None:
        if kind == "poll":
            self._decide([])
        elif kind == "pose":
            self._on_pose(value)
        else:
            self._on_frame(*value)

    def _on_pose(self, pose: PoseInput) -> None:
        with self.lock:
            decision = self.rig.add_pose(pose.T_world_tracked, pose.stamp_ns, pose.frame_id)
            self._decide_locked([])
        if not decision.accepted:
            self._stats.reject("pose", decision.code, decision.reason)

    def _on_frame(self, camera: str, msg: Any, stamp_ns: int) -> None:
        with self._counts_lock:
            self._frame_ids[camera] = str(msg.header.frame_id)
        found = self._detect(msg, lambda gray: self.rig.find_target(camera, gray, stamp_ns))
        if found is None:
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
