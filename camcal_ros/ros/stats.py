"""What the node counts and warns about, shared by its threads.

Every thread may count a rejected message or keep a warning here; nothing here
calls out while holding the lock, so it is the last lock in any order.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections import Counter, deque
from typing import Any

__all__ = ["NodeStats"]

#: A rejected-message warning of one reason is logged at most this often.
WARNING_THROTTLE_S = 5.0
#: Most node-level warnings (stored calibration, journal, resume) kept for ``~/status``.
MAX_NODE_WARNINGS = 20


class NodeStats:
    """Rejection counters, dropped frames and kept warnings of one node.

    Parameters
    ----------
    logger : rclpy logger
        Where warnings and internal errors are logged.
    """

    def __init__(self, logger: Any) -> None:
        self._logger = logger
        self._lock = threading.Lock()
        self._rejected: Counter = Counter()
        self._dropped = 0
        self._warnings: deque[str] = deque(maxlen=MAX_NODE_WARNINGS)
        self._last_warning: dict[str, float] = {}
        self._suppressed: Counter = Counter()

    def reject(self, source: str, reason: str, text: str, count: bool = True) -> None:
        """Count a rejected message and log it, at most once per WARNING_THROTTLE_S per reason.

        ``count=False`` only logs: the session counted it already (its ``rejected``).
        """
        key = f"{source}.{reason}"
        now = time.monotonic()
        with self._lock:
            if count:
                self._rejected[key] += 1
            last = self._last_warning.get(key)
            if last is not None and now - last < WARNING_THROTTLE_S:
                self._suppressed[key] += 1
                return
            self._last_warning[key] = now
            suppressed = self._suppressed.pop(key, 0)
        more = f" ({suppressed} similar since the last warning)" if suppressed else ""
        self._logger.warning(f"rejected {source} message ({reason}): {text}{more}")

    def add_dropped(self, count: int) -> None:
        with self._lock:
            self._dropped += int(count)

    def warn(self, text: str) -> None:
        """Log a warning and keep it for ``~/status`` (``warnings``)."""
        with self._lock:
            self._warnings.append(text)
        self._logger.warning(text)

    def internal_error(self, where: str, exc: BaseException) -> str:
        """Count and log a bug met by one message or request; returns the one-line text."""
        with self._lock:
            self._rejected[f"internal.{where}"] += 1
        text = f"internal error in {where}: {type(exc).__name__}: {exc}"
        self._logger.error(
            f"{text}\n{''.join(traceback.format_exception(exc))}", throttle_duration_sec=WARNING_THROTTLE_S
        )
        return text

    def reset_counts(self) -> None:
        """``/camcal/reset``: counters restart (warnings are kept: they are about the node)."""
        with self._lock:
            self._rejected.clear()
            self._dropped = 0

    def snapshot(self) -> dict[str, Any]:
        """``rejected``, ``rejected_total``, ``dropped_frames`` and ``warnings`` for ``~/status``."""
        with self._lock:
            return {
                "rejected": dict(sorted(self._rejected.items())),
                "rejected_total": int(sum(self._rejected.values())),
                "dropped_frames": self._dropped,
                "warnings": list(self._warnings),
            }
