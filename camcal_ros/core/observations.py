"""Accepted calibration views and their storage.

A :class:`View` is everything the solvers need from one accepted frame: the
target points that were seen, where they were seen, and (known-pose mode) the
tracked pose at the image's stamp. Images themselves are not kept; a view of
a 9x6 board is about 2 kB.

An :class:`ObservationSet` is the append-only collection a session builds. It
keeps views of different image sizes apart (a camera that changed resolution
mid-session must not be calibrated from a mix) and saves to a single ``.npz``
written atomically, so a session can resume after a crash.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FileFormatError, InvalidInputError
from .fileio import atomic_write

#: Version of the ``.npz`` layout; bump when it changes incompatibly.
NPZ_FORMAT_VERSION = 1


def _frozen(array: np.ndarray, dtype) -> np.ndarray:
    array = np.array(array, dtype=dtype, copy=True)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class View:
    """One accepted frame.

    Attributes
    ----------
    object_points : ndarray, shape (N, 3)
        Detected target points in the target frame, metres (float64).
    image_points : ndarray, shape (N, 2)
        Their pixel coordinates ``(u, v)`` (float64; a view is small, keep full precision).
    ids : ndarray, shape (N,)
        Indices of the points into the target's ``object_points`` (int64).
    image_size : tuple of int
        ``(width, height)`` of the image, pixels.
    stamp_ns : int
        Image stamp, nanoseconds.
    T_world_tracked : ndarray, shape (4, 4), or None
        Pose of the tracked target body in the world frame at ``stamp_ns``
        (known-pose mode); maps tracked-body points into the world frame.
    sharpness : float
        Detection sharpness (``nan`` if unknown); larger is sharper.
    world_frame : str
        Frame id of ``T_world_tracked`` ("" without a pose).
    """

    object_points: np.ndarray
    image_points: np.ndarray
    ids: np.ndarray
    image_size: tuple[int, int]
    stamp_ns: int
    T_world_tracked: np.ndarray | None = None
    sharpness: float = math.nan
    world_frame: str = ""

    def __post_init__(self) -> None:
        object_points = np.asarray(self.object_points, dtype=np.float64)
        image_points = np.asarray(self.image_points, dtype=np.float64)
        ids = np.asarray(self.ids)
        if object_points.ndim != 2 or object_points.shape[1] != 3:
            raise InvalidInputError(f"View.object_points must have shape (N, 3), got {object_points.shape}")
        n = object_points.shape[0]
        if image_points.shape != (n, 2):
            raise InvalidInputError(f"View.image_points must have shape ({n}, 2), got {image_points.shape}")
        if ids.shape != (n,) or (n and not np.issubdtype(ids.dtype, np.integer)):
            raise InvalidInputError(f"View.ids must be ({n},) integers, got shape {ids.shape} dtype {ids.dtype}")
        if not (np.all(np.isfinite(object_points)) and np.all(np.isfinite(image_points))):
            raise InvalidInputError("View points must be finite")
        try:
            width, height = (int(v) for v in self.image_size)
        except (TypeError, ValueError):
            raise InvalidInputError(f"View.image_size must be (width, height), got {self.image_size!r}") from None
        if width <= 0 or height <= 0:
            raise InvalidInputError(f"View.image_size must be positive, got {(width, height)}")
        object.__setattr__(self, "object_points", _frozen(object_points, np.float64))
        object.__setattr__(self, "image_points", _frozen(image_points, np.float64))
        object.__setattr__(self, "ids", _frozen(ids, np.int64))
        object.__setattr__(self, "image_size", (width, height))
        object.__setattr__(self, "stamp_ns", int(self.stamp_ns))
        object.__setattr__(self, "sharpness", float(self.sharpness))
        object.__setattr__(self, "world_frame", str(self.world_frame))
        if self.T_world_tracked is not None:
            T = np.asarray(self.T_world_tracked, dtype=np.float64)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise InvalidInputError(f"View.T_world_tracked must be a finite (4, 4) transform, got {T.shape}")
            object.__setattr__(self, "T_world_tracked", _frozen(T, np.float64))

    @property
    def n_points(self) -> int:
        return int(self.object_points.shape[0])

    @property
    def has_pose(self) -> bool:
        return self.T_world_tracked is not None


ImageSize = tuple[int, int]


class ObservationSet:
    """Append-only views, grouped by image size.

    Not thread-safe on its own: the session guards it with its lock and hands
    solvers a :meth:`snapshot`. Views are immutable, so a snapshot is a cheap
    shallow copy.

    Parameters
    ----------
    views : sequence of View, optional
    metadata : dict, optional
        JSON-able description stored with the views (target, mode, ...), used to
        refuse resuming with a different target.
    """

    def __init__(self, views: Sequence[View] = (), metadata: dict[str, Any] | None = None) -> None:
        self._views: list[View] = []
        self.metadata: dict[str, Any] = dict(metadata or {})
        for view in views:
            self.append(view)

    def append(self, view: View) -> None:
        if not isinstance(view, View):
            raise InvalidInputError(f"ObservationSet holds View values, got {type(view).__name__}")
        self._views.append(view)

    def __len__(self) -> int:
        return len(self._views)

    def __iter__(self) -> Iterator[View]:
        return iter(tuple(self._views))

    def __getitem__(self, index: int) -> View:
        return self._views[index]

    @property
    def views(self) -> tuple[View, ...]:
        return tuple(self._views)

    def image_sizes(self) -> dict[ImageSize, int]:
        """``{(width, height): number of views}``, in order of first appearance."""
        counts: dict[ImageSize, int] = {}
        for view in self._views:
            counts[view.image_size] = counts.get(view.image_size, 0) + 1
        return counts

    def views_for_size(self, image_size: ImageSize) -> tuple[View, ...]:
        """The views taken at ``(width, height)``."""
        size = (int(image_size[0]), int(image_size[1]))
        return tuple(v for v in self._views if v.image_size == size)

    def snapshot(self) -> ObservationSet:
        """An independent copy (views are shared; they are immutable)."""
        copy = ObservationSet(metadata=json.loads(json.dumps(self.metadata)))
        copy._views = list(self._views)
        return copy

    # ------------------------------------------------------------------ npz

    def to_npz_bytes(self) -> bytes:
        """The ``.npz`` content: ragged point arrays concatenated, with per-view counts."""
        views = self._views
        counts = np.array([v.n_points for v in views], dtype=np.int64)
        poses = np.full((len(views), 4, 4), np.nan)
        for i, v in enumerate(views):
            if v.T_world_tracked is not None:
                poses[i] = v.T_world_tracked
        arrays = {
            "format_version": np.array(NPZ_FORMAT_VERSION, dtype=np.int64),
            "metadata_json": np.array(json.dumps(self.metadata, sort_keys=True)),
            "counts": counts,
            "object_points": _concat([v.object_points for v in views], (0, 3), np.float64),
            "image_points": _concat([v.image_points for v in views], (0, 2), np.float64),
            "ids": _concat([v.ids for v in views], (0,), np.int64),
            "image_size": np.array([v.image_size for v in views], dtype=np.int64).reshape(-1, 2),
            "stamp_ns": np.array([v.stamp_ns for v in views], dtype=np.int64),
            "has_pose": np.array([v.has_pose for v in views], dtype=bool),
            "T_world_tracked": poses,
            "sharpness": np.array([v.sharpness for v in views], dtype=np.float64),
            "world_frame": np.array([v.world_frame for v in views], dtype=str),
        }
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)  # type: ignore[arg-type]  # numpy's stub types **kwds as allow_pickle
        return buffer.getvalue()

    def save(self, path: str | Path) -> Path:
        """Write all views to ``path`` (``.npz``) atomically."""
        return atomic_write(path, self.to_npz_bytes())

    @classmethod
    def from_npz_bytes(cls, data: bytes, source: str = "<npz>") -> ObservationSet:
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                arrays = {name: npz[name] for name in npz.files}
        except (ValueError, OSError, EOFError) as exc:
            raise FileFormatError(f"{source}: not a camcal observations .npz file ({exc})") from None
        required = (
            "format_version",
            "metadata_json",
            "counts",
            "object_points",
            "image_points",
            "ids",
            "image_size",
            "stamp_ns",
            "has_pose",
            "T_world_tracked",
            "sharpness",
            "world_frame",
        )
        missing = [name for name in required if name not in arrays]
        if missing:
            raise FileFormatError(f"{source}: missing arrays {', '.join(missing)}")
        version = int(arrays["format_version"])
        if version != NPZ_FORMAT_VERSION:
            raise FileFormatError(
                f"{source}: observations format version {version}, this camcal reads {NPZ_FORMAT_VERSION}"
            )
        counts = arrays["counts"].astype(np.int64)
        n_views = len(counts)
        total = int(counts.sum()) if n_views else 0
        checks = {
            "object_points": (total, 3),
            "image_points": (total, 2),
            "ids": (total,),
            "image_size": (n_views, 2),
            "stamp_ns": (n_views,),
            "has_pose": (n_views,),
            "T_world_tracked": (n_views, 4, 4),
            "sharpness": (n_views,),
            "world_frame": (n_views,),
        }
        for name, shape in checks.items():
            if arrays[name].shape != shape:
                raise FileFormatError(f"{source}: '{name}' has shape {arrays[name].shape}, expected {shape}")
        if np.any(counts < 0):
            raise FileFormatError(f"{source}: negative point counts")
        try:
            metadata = json.loads(str(arrays["metadata_json"]))
        except ValueError as exc:
            raise FileFormatError(f"{source}: metadata is not JSON ({exc})") from None
        starts = np.concatenate([[0], np.cumsum(counts)])
        out = cls(metadata=metadata)
        for i in range(n_views):
            sl = slice(int(starts[i]), int(starts[i + 1]))
            try:
                out.append(
                    View(
                        object_points=arrays["object_points"][sl],
                        image_points=arrays["image_points"][sl],
                        ids=arrays["ids"][sl],
                        # any length: View checks it is (width, height) and names a damaged file
                        image_size=tuple(int(x) for x in arrays["image_size"][i]),  # type: ignore[arg-type]
                        stamp_ns=int(arrays["stamp_ns"][i]),
                        T_world_tracked=arrays["T_world_tracked"][i] if bool(arrays["has_pose"][i]) else None,
                        sharpness=float(arrays["sharpness"][i]),
                        world_frame=str(arrays["world_frame"][i]),
                    )
                )
            except InvalidInputError as exc:
                raise FileFormatError(f"{source}: view {i} is invalid: {exc}") from None
        return out

    @classmethod
    def load(cls, path: str | Path) -> ObservationSet:
        """Read a file written by :meth:`save`.

        Raises
        ------
        FileFormatError
            If the file is not a (compatible) observations file.
        """
        path = Path(path)
        return cls.from_npz_bytes(path.read_bytes(), source=str(path))


def _concat(parts: list[np.ndarray], empty_shape: tuple[int, ...], dtype) -> np.ndarray:
    if not parts:
        return np.zeros(empty_shape, dtype=dtype)
    return np.concatenate(parts).astype(dtype, copy=False)
