"""Messages an input subscription never received, counted from publisher sequence numbers.

A frame can vanish before the node's callback ever runs: lost on the wire
(best effort; 720p samples larger than Fast DDS's default shared-memory
segment), or overwritten in a KEEP_LAST history, the publisher's before a
resend or the subscription's before the executor took it. The soak bench found
31 % of a reliable 30 Hz stream gone that way with no counter showing it
(RELIABILITY.md). Each DDS writer numbers its samples, and rclpy (Iron and
later) hands them to the callback in a ``MessageInfo``; a gap in the numbers
one subscription receives from one writer is exactly such a loss.
:class:`MessageLossCounter` counts them; the node reports them in ``~/status``
as ``lost`` beside ``received``.

What it cannot see: samples a publisher sent before the first one this
subscription received from it, or after the last one (they may not have been
meant for it, and a publisher none of whose samples arrived is never seen);
more publishers than ``max_publishers`` at once (the one first seen longest
ago is forgotten, and a gap across that is not counted); and anything at all
where the messages carry no sequence numbers or no publisher (rclpy before
Iron; Jazzy's rclpy 7.1, whose MessageInfo has sequence numbers but no
``publisher_gid``, so two publishers' numbers cannot be told apart; an RMW
without them): ``lost`` is then reported as unknown, not zero. In one run of the node
benchmark (best-effort 720p on the default transport; BENCHMARKS.md, "lost
before node" against "lost, node's count") it counted 151 of the 153 frames
that never reached the node.
"""

from __future__ import annotations

import threading

from rclpy.subscription import Subscription

__all__ = ["MAX_TRACKED_PUBLISHERS", "MESSAGE_INFO_SUPPORTED", "MessageLossCounter"]

#: Publishers per input whose sequence numbers are followed (a restarted driver is a new one).
MAX_TRACKED_PUBLISHERS = 64
#: Whether this rclpy hands subscription callbacks a MessageInfo (Iron and later); Humble does not.
MESSAGE_INFO_SUPPORTED = hasattr(Subscription, "CallbackType")


class MessageLossCounter:
    """Messages an input subscription never received, counted from publisher sequence numbers.

    Each DDS writer numbers its samples 1, 2, 3, ... (``MessageInfo``
    ``publication_sequence_number``, per ``publisher_gid``); receiving ``n`` and
    then ``n + k`` from one publisher means ``k - 1`` of its samples never reached
    this subscription: lost on the wire (best effort), overwritten in the
    publisher's history before a resend (reliable, KEEP_LAST), or in this
    subscription's history before the executor took them. Samples before the
    first one received from a publisher, and after its last, are not counted
    (they may not have been meant for this subscription).

    Thread-safe; :meth:`count` costs about a microsecond.

    Parameters
    ----------
    max_publishers : int
        Publishers followed at once; when a new one comes beyond this, the one
        first seen longest ago is forgotten.

    Attributes
    ----------
    received : int
    lost : int
    supported : bool or None
        False once a message came without a sequence number (rclpy before Iron,
        an RMW without them): ``lost`` is then meaningless.
    """

    def __init__(self, max_publishers: int = MAX_TRACKED_PUBLISHERS) -> None:
        self._lock = threading.Lock()
        self._last: dict = {}  # publisher gid bytes -> newest sequence number received
        self._max_publishers = int(max_publishers)
        self.received = 0
        self.lost = 0
        self.supported: bool | None = None

    def count(self, info: dict | None) -> int:
        """Count one received message; returns how many of its publisher's samples it shows were lost."""
        sequence = info.get("publication_sequence_number") if info else None
        gid = info.get("publisher_gid") if info else None
        key = gid.get("data") if isinstance(gid, dict) else gid
        with self._lock:
            self.received += 1
            if sequence is None or key is None:
                self.supported = False
                return 0
            if self.supported is None:
                self.supported = True
            last = self._last.get(key)
            if last is None and len(self._last) >= self._max_publishers:
                del self._last[next(iter(self._last))]  # the oldest publisher followed
            if last is not None and sequence <= last:
                return 0  # a duplicate (two subscriptions briefly, while re-subscribing)
            self._last[key] = sequence
            gap = sequence - last - 1 if last is not None else 0
            self.lost += gap
            return gap

    def reset(self) -> None:
        """Zero the counts; the publishers' positions are kept (no false gap after a reset)."""
        with self._lock:
            self.received = 0
            self.lost = 0

    def summary(self) -> tuple[int, int | None]:
        """``(received, lost)``; ``lost`` is None when the messages carry no sequence numbers."""
        with self._lock:
            return self.received, (None if self.supported is False else self.lost)
