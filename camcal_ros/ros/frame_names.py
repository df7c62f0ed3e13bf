"""The TF frame names the node publishes with, taken from the views it uses.

``CameraInfo.header.frame_id`` (the optical frame), the world frame of
``~/extrinsic`` and ``/tf_static``, and the tracked body's frame: the
parameter when set, else the frames of the views the session accepted (the
image header's frame, the poses' frame), else a default. A stray message
before the real streams (an image in ``usb_cam``, a pose in ``odom``) names
nothing unless it became a view; ``/camcal/reset`` forgets them; a frame that
changes between accepted views is reported.

Written by the pipeline thread, read by the services; one small lock.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from ..core.observations import View

__all__ = ["DEFAULT_OPTICAL_FRAME", "DEFAULT_TRACKED_FRAME", "DEFAULT_WORLD_FRAME", "FrameNames"]

DEFAULT_OPTICAL_FRAME = "camera_optical_frame"
DEFAULT_WORLD_FRAME = "world"
DEFAULT_TRACKED_FRAME = "tracked"


class FrameNames:
    """Frame names from parameters, else from the accepted views.

    Parameters
    ----------
    optical, world, tracked : str
        The parameters ``optical_frame``, ``world_frame``, ``tracked_frame`` ("": from the data).
    warn : callable
        ``warn(text)``: log and keep for ``~/status``.
    """

    def __init__(self, optical: str, world: str, tracked: str, warn: Callable[[str], None]) -> None:
        self._set = {"optical": optical, "world": world, "tracked": tracked}
        self._seen = {"optical": "", "world": "", "tracked": ""}
        self._warn = warn
        self._lock = threading.Lock()

    def _note(self, kind: str, frame: str, what: str) -> None:
        if not frame or self._set[kind]:
            return
        with self._lock:
            previous = self._seen[kind]
            self._seen[kind] = frame
        if previous and previous != frame:
            self._warn(
                f"{what} frame changed from '{previous}' to '{frame}' mid-stream: the calibration is now "
                f"published in '{frame}'; if both streams are real, set the {kind}_frame parameter "
                "(and call reset to drop the views of the other)"
            )

    def note_view(self, view: View | None, image_frame: str) -> None:
        """An accepted view, of an image whose header said ``image_frame``."""
        self._note("optical", image_frame, "image")
        if view is not None:
            self._note("world", view.world_frame or "", "pose")

    def note_tracked(self, child_frame: str) -> None:
        """An accepted pose message's ``child_frame_id`` (TransformStamped; "" for PoseStamped)."""
        self._note("tracked", child_frame, "tracked body")

    def reset(self) -> None:
        with self._lock:
            self._seen = dict.fromkeys(self._seen, "")

    def _get(self, kind: str, default: str) -> str:
        with self._lock:
            return self._set[kind] or self._seen[kind] or default

    @property
    def optical(self) -> str:
        return self._get("optical", DEFAULT_OPTICAL_FRAME)

    @property
    def world(self) -> str:
        return self._get("world", DEFAULT_WORLD_FRAME)

    @property
    def tracked(self) -> str:
        return self._get("tracked", DEFAULT_TRACKED_FRAME)
