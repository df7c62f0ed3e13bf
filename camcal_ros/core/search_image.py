"""The frame shrunk for searching, and per-thread work arrays for detection.

Targets are searched for in a reduced copy of the frame and refined in the
frame itself. :class:`SearchImage` holds both: ``full``, the ``(H, W)`` uint8
grey frame, and ``image``, the ``(h, w)`` uint8 image searched, the frame
shrunk with ``cv2.INTER_AREA`` so that its longer side is at most ``max_side``
pixels (or the frame itself). Pixel coordinates in both are OpenCV's
``(u, v)``, ``(0, 0)`` the centre of the top-left pixel;
:meth:`SearchImage.to_full` maps ``(N, 2)`` search-image points into
full-resolution pixels.

:func:`_scratch` hands out frame-sized work arrays kept per thread (a few MB
per thread at 1920x1080), so that detection does not pay page faults for fresh
ones on every frame.
"""

from __future__ import annotations

import threading

import cv2
import numpy as np


class SearchImage:
    """The grey frame shrunk for searching, with the map back to full resolution.

    Public because the search stages of :mod:`camcal_ros.core.chessboard_search`
    take one, and are tested on their own.

    Parameters
    ----------
    gray : (H, W) uint8
        The full-resolution grey frame (kept as ``full``, not copied).
    max_side : int or None
        Longest side of ``image`` in pixels; None (or a frame no larger)
        searches the frame itself.

    Attributes
    ----------
    full : (H, W) uint8
        The frame.
    image : (h, w) uint8
        The image searched: ``full`` shrunk with ``cv2.INTER_AREA``, or ``full``
        itself. A per-thread work array when shrunk: valid only until the next
        search in the same thread.
    scale_x, scale_y : float
        ``W / w`` and ``H / h`` (1.0 when not shrunk).
    """

    def __init__(self, gray: np.ndarray, max_side: int | None):
        self.full = gray
        h, w = gray.shape
        if max_side is None or max(w, h) <= max_side:
            self.image = gray
            self.scale_x = self.scale_y = 1.0
        else:
            factor = max_side / max(w, h)
            ws, hs = max(1, int(round(w * factor))), max(1, int(round(h * factor)))
            # a per-thread work array: the search image lives only while detect() runs
            self.image = cv2.resize(gray, (ws, hs), dst=_scratch("search", (hs, ws)), interpolation=cv2.INTER_AREA)
            self.scale_x, self.scale_y = w / ws, h / hs

    @property
    def downscaled(self) -> bool:
        return self.scale_x != 1.0 or self.scale_y != 1.0

    def to_full(self, uv_small: np.ndarray) -> np.ndarray:
        # pixel centres: small pixel i covers full pixels [i*s, (i+1)*s), centre (i+0.5)*s - 0.5
        uv = np.empty_like(uv_small, dtype=np.float64)
        uv[:, 0] = (uv_small[:, 0] + 0.5) * self.scale_x - 0.5
        uv[:, 1] = (uv_small[:, 1] + 0.5) * self.scale_y - 0.5
        return uv

    def tag(self) -> str:
        return f"@{1.0 / self.scale_x:.2f}x" if self.downscaled else ""


_THREAD_SCRATCH = threading.local()


def _scratch(name: str, shape: tuple[int, ...], dtype=np.uint8) -> np.ndarray:
    """A contiguous work array kept per thread under ``name`` (contents undefined).

    A fresh frame-sized array per call costs page faults worth a tenth of a
    millisecond at 640x480 (large allocations are mapped anew each time); these
    are reused. Valid until the next call with the same ``name`` in the thread:
    never return one to a caller of :func:`~camcal_ros.core.detection.detect`.
    """
    buffers = getattr(_THREAD_SCRATCH, "buffers", None)
    if buffers is None:
        buffers = _THREAD_SCRATCH.buffers = {}
    size = int(np.prod(shape)) * np.dtype(dtype).itemsize
    buffer = buffers.get(name)
    if buffer is None or buffer.size < size:
        buffer = buffers[name] = np.empty(max(size, 1), np.uint8)
    return buffer[:size].view(dtype).reshape(shape)
