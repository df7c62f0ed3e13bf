"""The frame pipeline: one thread owns what goes into the session, and the journal.

Subscription callbacks (the spinning thread) only convert and enqueue: a pose
as a matrix, an image as its message. The pipeline thread takes them off one
:class:`InputQueue` in order (every pose waiting before the next frame: a pose
is microseconds, a frame's detection milliseconds to seconds), feeds the
session, journals each view the session accepts, and hands the decisions to
the output thread (``on_decisions``). So the spinning thread does no file I/O
and never waits for a detection or a disk.

:attr:`FramePipeline.lock` is held from the moment the session may accept a
view until the view is journaled, and by whoever reads the session for
``~/status`` or resets it: a view a user saw counted is in the journal (it
survives a crash), and a view accepted just before a reset never reaches the
journal after the reset's marker. It is the only node-level lock around the
session; the session's own lock is taken inside it, never the reverse.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import CompressedImage

from ..core.errors import CalibrationError
from ..core.session import BAD_IMAGE, CalibrationSession, FrameDecision
from . import conversions as conv
from .frame_names import FrameNames
from .journal_keeper import JournalKeeper
from .stats import NodeStats

__all__ = ["FramePipeline", "InputQueue", "PoseInput", "TfInput"]

#: Largest image message taken, bytes of data (a 12 MP 16-bit frame is 24 MB): a bigger one
#: (a 256 MB PNG took the node to 0.9 GB) is refused before it is decoded.
MAX_IMAGE_BYTES = 64 * 2**20
#: Largest decoded image taken, pixels (width x height, e.g. 8192 x 8192).
MAX_IMAGE_PIXELS = 8192 * 8192

#: Poses waiting for the pipeline thread at most (a tracker at 1 kHz for 10 s while a
#: frame is detected); beyond this the oldest is dropped and counted.
MAX_QUEUED_POSES = 10000


@dataclass(frozen=True)
class PoseInput:
    """One pose message, converted on the spinning thread."""

    T_world_tracked: np.ndarray  # (4, 4), tracked body -> world
    stamp_ns: int
    frame_id: str
    child_frame_id: str

    @classmethod
    def from_message(cls, msg: Any) -> PoseInput:
        """A ``geometry_msgs`` PoseStamped or TransformStamped (its ``child_frame_id`` kept);
        raises :class:`~.conversions.RejectedMessage` for a malformed pose."""
        transform = isinstance(msg, TransformStamped)
        T_world_tracked = conv.transform_to_matrix(msg) if transform else conv.pose_to_matrix(msg)
        child = msg.child_frame_id if transform else ""
        return cls(T_world_tracked, conv.stamp_to_ns(msg.header.stamp), msg.header.frame_id, child)


@dataclass(frozen=True)
class TfInput:
    """One ``tf2_msgs/TFMessage`` as received (``pose_type: tf``); the pipeline thread feeds the session's tree."""

    message: Any
    static: bool  # from /tf_static


class InputQueue:
    """Poses (FIFO, all kept) and frames (at most ``frame_capacity``, the oldest dropped) for one consumer.

    :meth:`get` returns every waiting pose before the next frame.
    """

    def __init__(self, frame_capacity: int, pose_capacity: int = MAX_QUEUED_POSES) -> None:
        if int(frame_capacity) < 1:
            raise ValueError(f"frame_capacity must be at least 1, got {frame_capacity}")
        self._frames: deque = deque()
        self._poses: deque = deque()
        self._frame_capacity = int(frame_capacity)
        self._pose_capacity = int(pose_capacity)
        self._condition = threading.Condition()
        self._closed = False

    def _put(self, items: deque, capacity: int, item: Any) -> int:
        with self._condition:
            if self._closed:
                return 0
            dropped = 0
            while len(items) >= capacity:
                items.popleft()
                dropped += 1
            items.append(item)
            self._condition.notify()
            return dropped

    def put_frame(self, item: Any) -> int:
        """Queue a frame; returns how many old frames were dropped to make room (0 or 1)."""
        return self._put(self._frames, self._frame_capacity, item)

    def put_pose(self, item: PoseInput | TfInput) -> int:
        """Queue a pose; returns how many old poses were dropped (0 unless the consumer is stuck)."""
        return self._put(self._poses, self._pose_capacity, item)

    def get(self, timeout_s: float | None = None) -> tuple[str, Any] | None:
        """``("pose", PoseInput)`` or ``("frame", item)``; None on timeout; ``("closed", None)`` once closed."""
        with self._condition:
            ready = self._condition.wait_for(lambda: self._poses or self._frames or self._closed, timeout=timeout_s)
            if self._closed:
                return ("closed", None)
            if not ready:
                return None
            if self._poses:
                return ("pose", self._poses.popleft())
            return ("frame", self._frames.popleft())

    def close(self) -> None:
        """Wake the consumer; what is still queued is discarded, later puts too."""
        with self._condition:
            self._closed = True
            self._frames.clear()
            self._poses.clear()
            self._condition.notify_all()

    def frames_waiting(self) -> int:
        with self._condition:
            return len(self._frames)


class QueueThread:
    """One thread that owns everything taken off an :class:`InputQueue`.

    The spinning thread only puts into the queue; this thread takes items off in
    order and hands each to :meth:`_handle` (``kind`` ``"pose"`` or ``"frame"``;
    ``"poll"`` when idle for ``poll_period_s``, so frames waiting for a pose are
    decided on time). A bug met by one item costs that item, counted in
    ``stats`` as ``<label>_<kind>``, never the thread.
    """

    def __init__(self, queue_size: int, poll_period_s: float, stats: NodeStats, label: str) -> None:
        self._queue = InputQueue(queue_size)
        self._poll_period_s = float(poll_period_s)
        self._stats = stats
        self._label = label
        self._thread = threading.Thread(target=self._run, name=f"camcal-{label.replace('_', '-')}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def frames_waiting(self) -> int:
        return self._queue.frames_waiting()

    def stop(self, timeout_s: float = 30.0) -> None:
        """Stop the thread (it finishes the item in hand); items still queued are discarded."""
        self._queue.close()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=timeout_s)

    def _run(self) -> None:
        while True:
            item = self._queue.get(timeout_s=self._poll_period_s)
            kind, value = item if item is not None else ("poll", None)
            if kind == "closed":
                return
            try:
                self._handle(kind, value)
            except Exception as exc:  # a bug met by one message costs that message
                self._stats.internal_error(f"{self._label}_{kind}", exc)

    def _handle(self, kind: str, value: Any) -> None:
        raise NotImplementedError

    def _detect(self, msg: Any, find: Callable[[Any], Any]) -> Any | None:
        """``find(gray)`` on the image of ``msg`` (no lock held); None, counted, when the message is
        too large, cannot be converted, or the detector refuses it."""
        too_large = _too_large(msg)
        if too_large:
            self._stats.reject("image", "too_large", too_large)
            return None
        try:
            if isinstance(msg, CompressedImage):
                gray = conv.compressed_image_to_gray(msg, eight_bit=False)
            else:
                gray = conv.image_to_gray(msg, eight_bit=False)
            return find(gray)
        except conv.RejectedMessage as exc:
            self._stats.reject("image", exc.reason, str(exc))
        except CalibrationError as exc:
            self._stats.reject("image", "invalid", str(exc))
        return None


class FramePipeline(QueueThread):
    """The pipeline thread: session inputs, detection, journal; decisions to ``on_decisions``.

    Parameters
    ----------
    session : CalibrationSession
    journal : JournalKeeper
    stats : NodeStats
        Counters and throttled warnings shared with the node.
    on_decisions : callable
        ``on_decisions(decisions)``, called on this thread with every batch of
        final decisions after their views are journaled (the output thread's inbox).
    queue_size : int
        Frames waiting for detection at most (the oldest is dropped, and counted).
    poll_period_s : float
        How often, when idle, frames that timed out waiting for a pose are decided.
    frame_names : FrameNames
        Told the frames of every accepted view and pose.
    """

    def __init__(
        self,
        session: CalibrationSession,
        journal: JournalKeeper,
        stats: NodeStats,
        on_decisions: Callable[[list], None],
        queue_size: int,
        poll_period_s: float,
        frame_names: FrameNames,
    ) -> None:
        super().__init__(queue_size, poll_period_s, stats, "pipeline")
        self.session = session
        self.journal = journal
        self.lock = threading.Lock()
        self._on_decisions = on_decisions
        self._frame_names = frame_names
        self._frame_ids: dict[int, str] = {}  # stamp -> frame_id of images the session may still decide

    # -- called on the spinning thread: enqueue only -----------------------------------

    def put_frame(self, msg: Any, stamp_ns: int) -> None:
        dropped = self._queue.put_frame((msg, stamp_ns))
        if dropped:
            self._stats.add_dropped(dropped)
            self.session.note_dropped(dropped)

    def put_tf(self, message: Any, static: bool) -> None:
        """A TFMessage from ``/tf`` or ``/tf_static``: queued with the poses, in order."""
        self.put_pose(TfInput(message, static))

    def put_pose(self, pose: PoseInput | TfInput) -> None:
        if self._queue.put_pose(pose):
            self._stats.reject("pose", "queue_full", "the pipeline thread fell behind; the oldest pose was dropped")

    # -- the thread ---------------------------------------------------------------------

    def _handle(self, kind: str, value: Any) -> None:
        if kind == "poll":
            self._decide([])  # idle: frames that timed out waiting for a pose
        elif kind == "pose" and isinstance(value, TfInput):
            self._on_tf(value)
        elif kind == "pose":
            self._on_pose(value)
        else:
            msg, stamp_ns = value
            self._on_frame(msg, stamp_ns)

    def _on_pose(self, pose: PoseInput) -> None:
        with self.lock:
            decision = self.session.add_pose(pose.T_world_tracked, pose.stamp_ns, pose.frame_id)
            self._decide_locked([])
        if decision.warning:  # accepted after clearing the buffer (time went backwards)
            self._stats.reject("pose", "time_backwards", decision.warning)
        if decision.accepted:
            self._frame_names.note_tracked(pose.child_frame_id)
        else:
            self._stats.reject("pose", decision.code, decision.reason)

    def _on_tf(self, tf: TfInput) -> None:
        with self.lock:
            problems = self.session.add_tf_message(tf.message, static=tf.static)
            self._decide_locked([])
        for problem in problems:  # normally none: refused transforms, an edge's time going back
            self._stats.reject("pose", f"tf_{problem.status.value}", problem.message)

    def _on_frame(self, msg: Any, stamp_ns: int) -> None:
        found = self._detect(msg, lambda gray: self.session.find_target(gray, stamp_ns))
        if found is None:
            return
        frame_id = str(msg.header.frame_id)
        with self.lock:
            if isinstance(found, FrameDecision):
                first = found
            else:
                first = self.session.add_detection(found, stamp_ns)
                if first.pending:
                    self._frame_ids[stamp_ns] = frame_id
            if first.accepted:
                self._frame_ids[stamp_ns] = frame_id
            self._decide_locked([first])
        if first.reason == BAD_IMAGE:  # a negative stamp, an image the detector cannot use: say so in the log
            self._stats.reject("image", "bad_image", first.detail, count=False)

    def _decide(self, decisions: list) -> None:
        with self.lock:
            self._decide_locked(decisions)

    def _decide_locked(self, decisions: list) -> None:
        """Add the frames decided since (poll), journal the accepted views, hand all on."""
        decisions = [d for d in decisions + self.session.poll() if not d.pending]
        for decision in decisions:
            frame_id = self._frame_ids.pop(decision.stamp_ns, "")
            if decision.accepted:
                self.journal.append(decision.view)
                self._frame_names.note_view(decision.view, frame_id)
        if len(self._frame_ids) > 4096:  # decided without reaching here (reset): forget the oldest
            for stamp in sorted(self._frame_ids)[:2048]:
                del self._frame_ids[stamp]
        if decisions:
            self._on_decisions(decisions)

    # -- other threads --------------------------------------------------------------------

    def reset(self) -> str:
        """Forget every view (session and journal marker) under the lock; returns a warning or ""."""
        with self.lock:
            self.session.reset()
            self._frame_ids.clear()
            self._frame_names.reset()
            return self.journal.append_reset()


def _too_large(msg: Any) -> str:
    """Why ``msg`` is too large to decode ("" if it is not); reads only the header fields and the length."""
    n_bytes = len(msg.data)
    if n_bytes > MAX_IMAGE_BYTES:
        return f"image message of {n_bytes / 2**20:.0f} MiB, more than {MAX_IMAGE_BYTES / 2**20:.0f} MiB"
    if isinstance(msg, CompressedImage):
        data = bytes(msg.data[:24])
        if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:  # PNG IHDR: width, height big-endian
            width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        else:
            return ""  # JPEG and others: bounded by the byte limit
    else:
        width, height = int(msg.width), int(msg.height)
    if width * height > MAX_IMAGE_PIXELS:
        return f"image of {width}x{height} pixels, more than {MAX_IMAGE_PIXELS} (8192 x 8192)"
    return ""
