"""A bounded hand-off queue with a latest-frame policy.

Subscription callbacks must return at once, and detection takes milliseconds
per frame (BENCHMARKS.md: 2-3 ms with or without a board at 640x480), up to
a second or two on a frame where a board is seen but only OpenCV's slower
detectors can read it (``camcal_ros.core.detection``). The callback puts each frame here and a worker thread takes them off;
when the worker falls behind, the *oldest* waiting frame is dropped, so the
worker always works on what the camera sees now and memory stays bounded.
"""

from __future__ import annotations

import collections
import threading
from typing import Any


class LatestFrameQueue:
    """FIFO of at most ``maxsize`` items that drops the oldest when full.

    Parameters
    ----------
    maxsize : int
        At least 1; 1 keeps only the newest frame.
    """

    def __init__(self, maxsize: int) -> None:
        if int(maxsize) < 1:
            raise ValueError(f"maxsize must be at least 1, got {maxsize}")
        self._items: collections.deque = collections.deque()
        self._maxsize = int(maxsize)
        self._condition = threading.Condition()
        self._closed = False

    def put(self, item: Any) -> int:
        """Append ``item``; returns how many old items were dropped to make room (0 or 1).

        After :meth:`close` the item is discarded and 0 is returned.
        """
        with self._condition:
            if self._closed:
                return 0
            dropped = 0
            while len(self._items) >= self._maxsize:
                self._items.popleft()
                dropped += 1
            self._items.append(item)
            self._condition.notify()
            return dropped

    def get(self, timeout_s: float | None = None) -> Any | None:
        """Oldest item, blocking up to ``timeout_s``; ``None`` on timeout or once closed and empty."""
        with self._condition:
            if not self._condition.wait_for(lambda: self._items or self._closed, timeout=timeout_s):
                return None
            return self._items.popleft() if self._items else None

    def close(self) -> None:
        """Wake every waiting :meth:`get`; later puts are discarded."""
        with self._condition:
            self._closed = True
            self._condition.notify_all()

    @property
    def closed(self) -> bool:
        with self._condition:
            return self._closed

    def __len__(self) -> int:
        with self._condition:
            return len(self._items)
