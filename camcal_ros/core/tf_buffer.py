"""A TF tree of our own: every edge from ``/tf`` and ``/tf_static``, looked up at image stamps.

``tf2_ros`` is not on PyPI, and the node and ``camcal calibrate`` must read an
arm's pose from the same tree (``robot_state_publisher``: ``base_link ->
shoulder_link -> ... -> tool0``) so live and offline stay identical. This
module is that tree, with no ROS import: transforms go in as plain values
(:meth:`TfBuffer.add`, :meth:`TfBuffer.add_matrix`), or as any
``tf2_msgs/TFMessage``-like object or dict (:meth:`TfBuffer.add_tf_message`).

Glossary
--------
edge
    ``parent -> child`` with ``T_parent_child`` (maps child-frame points into the
    parent frame, the ``TransformStamped`` convention). As in tf2 a frame has at
    most one parent, so an edge is named by its child.
dynamic edge
    From ``/tf``: a time-indexed history, bounded per child frame by
    ``history_s`` and ``max_samples_per_edge``.
static edge
    From ``/tf_static`` (TRANSIENT_LOCAL): the latest value per child, valid at
    every stamp.
``stamp_ns``
    Integer nanoseconds on the clock of the ``/tf`` headers (the image clock).

Lookup
------
``T_world_tracked`` for ``lookup(world, tracked, stamp_ns, tolerance_s)``: walk
parents from both frames up to their nearest common ancestor ``c`` and compose
``T_world_tracked = inv(T_c_world) @ T_c_tracked`` with ``T_c_x`` the product of
the edges from ``c`` down to ``x``. Each dynamic edge is interpolated at the
stamp -- translation linearly, rotation by slerp (constant linear and angular
velocity between samples) -- only when two of its samples bracket the stamp,
each within ``tolerance_s`` of it, on **every** dynamic edge of the chain: a
10 ms error on a wrist moving at 0.5 m/s is 5 mm, so never extrapolate and
never take a single stale sample.

Faults
------
Every result carries a :class:`TfStatus` (a stable key to count by) and a
rendered sentence for ``~/status`` and the offline summary; nothing parses the
sentence back. Insertion faults (:class:`TfInsert`): a frame given a second
parent, a cycle, a static/dynamic clash, a non-finite or unnormalised
transform, a repeated stamp, time going backwards on an edge (a bag played in a
loop: that edge's history is cleared and the new sample kept). Lookup faults
(:class:`TfLookup`): frames not connected, a frame with two parents on the
chain, an edge that stopped, an edge too sparse for the tolerance, a gap, an
image older than the history; and :attr:`TfStatus.WAITING` (not a fault: a
sample still to come may bracket the stamp, ask again).

Thread safety
-------------
Every public method holds one internal lock for its whole duration, so a
subscription callback may insert while a worker thread looks up. A lookup's
result shares no state with the buffer. A lookup takes O(depth * log n) and
holds the lock for well under a millisecond (``bench/tf_buffer_cost.py``).
"""

from __future__ import annotations

import bisect
import math
import operator
import threading
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from .errors import CalibrationError, InvalidInputError
from .pose_validation import QUATERNION_NORM_TOLERANCE
from .transforms import matrix_to_quaternion, quaternion_to_matrix

__all__ = ["MAX_TRANSLATION_M", "TfBuffer", "TfEdgeInfo", "TfInsert", "TfLookup", "TfLookupError", "TfStatus"]

#: Largest translation accepted on an edge (a million km: Earth-centred frames fit, a 1e308 glitch does
#: not, so a chain of edges can never overflow to inf).
MAX_TRANSLATION_M = 1e9


class TfStatus(str, Enum):
    """Outcome of an insertion or a lookup; the value is a stable key for counters."""

    OK = "ok"
    # insertion
    INVALID_TRANSFORM = "invalid_transform"
    REPEATED_STAMP = "repeated_stamp"
    TIME_WENT_BACKWARDS = "time_went_backwards"
    TWO_PARENTS = "two_parents"
    CYCLE = "cycle"
    STATIC_DYNAMIC_CONFLICT = "static_dynamic_conflict"
    # lookup
    NO_PATH = "no_path"
    WAITING = "waiting"
    EDGE_STOPPED = "edge_stopped"
    EDGE_TOO_SPARSE = "edge_too_sparse"
    EDGE_GAP = "edge_gap"
    OLDER_THAN_HISTORY = "older_than_history"


@dataclass(frozen=True)
class TfInsert:
    """What happened to one transform given to the buffer.

    Attributes
    ----------
    status : TfStatus
        :attr:`TfStatus.OK`, or why the sample was refused or what it caused.
    accepted : bool
        The sample is stored (True for OK and for TIME_WENT_BACKWARDS, whose
        sample starts the edge's new history).
    message : str
        The sentence to show ("" when OK).
    parent, child : str
    """

    status: TfStatus
    accepted: bool
    message: str = ""
    parent: str = ""
    child: str = ""


class TfLookupError(CalibrationError):
    """A lookup that gave no transform; ``status`` is its :class:`TfStatus`."""

    def __init__(self, status: TfStatus, message: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class TfLookup:
    """Result of :meth:`TfBuffer.lookup`.

    Attributes
    ----------
    T_world_tracked : ndarray, shape (4, 4), or None
        Maps ``tracked_frame`` points into ``world_frame``; None unless OK.
    status : TfStatus
    message : str
        The rendered sentence ("" when OK).
    edge : tuple of (str, str), or None
        ``(parent, child)`` of the edge that failed, when one did.
    """

    T_world_tracked: np.ndarray | None
    status: TfStatus
    message: str = ""
    edge: tuple[str, str] | None = None

    @property
    def ok(self) -> bool:
        return self.status is TfStatus.OK

    def transform(self) -> np.ndarray:
        """``T_world_tracked``, or raise :class:`TfLookupError` with the status and message."""
        if self.T_world_tracked is None:
            raise TfLookupError(self.status, self.message)
        return self.T_world_tracked


@dataclass(frozen=True)
class TfEdgeInfo:
    """One edge as :meth:`TfBuffer.edges` reports it (for ``~/status``).

    ``rate_hz`` is the mean sample rate over the kept history (0 for static
    edges and edges with fewer than two samples); stamps are nanoseconds.
    """

    parent: str
    child: str
    static: bool
    samples: int
    rate_hz: float
    oldest_stamp_ns: int | None
    newest_stamp_ns: int | None


# (tx, ty, tz, qx, qy, qz, qw): metres, unit quaternion in geometry_msgs order
_Value = tuple[float, float, float, float, float, float, float]


class _Edge:
    """Storage of one ``parent -> child`` edge: sorted stamps and their values."""

    __slots__ = ("parent", "child", "static", "stamps", "values")

    def __init__(self, parent: str, child: str, static: bool) -> None:
        self.parent = parent
        self.child = child
        self.static = static
        self.stamps: list[int] = []
        self.values: list[_Value] = []

    def name(self) -> str:
        return f"{self.parent} → {self.child}"

    def mean_interval_ns(self) -> float:
        n = len(self.stamps)
        return (self.stamps[-1] - self.stamps[0]) / (n - 1) if n > 1 else math.inf


def _slerp_rows(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Row-wise :func:`~camcal_ros.core.transforms.slerp`: (E, 4), (E, 4), (E,) -> (E, 4).

    The same formula, evaluated for every edge of a chain at once: ``slerp``
    validates and normalises its single pair on each call (~0.1 ms), which
    for six edges at 30 Hz would be most of a lookup; the buffer's
    quaternions are unit already (checked on insertion). A test keeps the two
    equal to rounding.
    """
    flip = np.einsum("ei,ei->e", q0, q1) < 0.0  # q and -q are one rotation: take the shorter arc
    q1 = np.where(flip[:, None], -q1, q1)
    omega = 2.0 * np.arctan2(np.linalg.norm(q0 - q1, axis=1), np.linalg.norm(q0 + q1, axis=1))
    sinc_omega = np.sinc(omega / np.pi)  # sin(x)/x, smooth at 0
    w0 = (1.0 - s) * np.sinc((1.0 - s) * omega / np.pi) / sinc_omega
    w1 = s * np.sinc(s * omega / np.pi) / sinc_omega
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _edge_matrices(samples: list[tuple[_Value, _Value, float]]) -> np.ndarray:
    """(E, 4, 4) transforms from ``(v0, v1, s)``: lerp of the translation, slerp of the rotation."""
    v0 = np.array([a for a, _, _ in samples])  # (E, 7)
    v1 = np.array([b for _, b, _ in samples])
    s = np.array([f for _, _, f in samples])  # (E,)
    T = np.zeros((len(samples), 4, 4))
    T[:, :3, :3] = quaternion_to_matrix(_slerp_rows(v0[:, 3:], v1[:, 3:], s))
    T[:, :3, 3] = (1.0 - s)[:, None] * v0[:, :3] + s[:, None] * v1[:, :3]
    T[:, 3, 3] = 1.0
    return T


def _inverse(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    Rt = T[:3, :3].T
    out[:3, :3] = Rt
    out[:3, 3] = -Rt @ T[:3, 3]  # T_b_a = [R^T, -R^T t] (seed eq. 1.21)
    return out


def _get(message: Any, name: str) -> Any:
    """``message.name`` for message objects, ``message[name]`` for dict messages."""
    return message[name] if isinstance(message, dict) else getattr(message, name)


def _frame(name: Any) -> str:
    # tf2 in ROS 2 refuses a leading '/', ROS 1 bags carry it: both mean the same frame.
    return str(name).lstrip("/")


def _seconds(ns: float) -> str:
    return f"{ns * 1e-9:.3g} s"


class TfBuffer:
    """Every edge of a TF tree, with lookups interpolated at image stamps.

    Parameters
    ----------
    history_s : float
        Dynamic samples older than an edge's newest by more than this are
        dropped (tf2's default cache is 10 s).
    max_samples_per_edge : int
        Most samples kept per dynamic edge (10 s of a 1 kHz edge).
    stopped_after_s : float
        A dynamic edge whose newest sample is this much older than the stamp
        looked up has *stopped* (:attr:`TfStatus.EDGE_STOPPED`); closer, the
        lookup returns :attr:`TfStatus.WAITING` because the next sample may
        still bracket the stamp (``/tf`` can arrive after the image).

    Notes
    -----
    Thread-safe: see the module docstring.
    """

    def __init__(
        self,
        history_s: float = 10.0,
        max_samples_per_edge: int = 10_000,
        stopped_after_s: float = 1.0,
    ) -> None:
        if not history_s > 0:
            raise ValueError(f"history_s must be positive, got {history_s!r}")
        if int(max_samples_per_edge) < 2:
            raise ValueError("max_samples_per_edge must be at least 2 (interpolation needs two samples)")
        if not stopped_after_s > 0:
            raise ValueError(f"stopped_after_s must be positive, got {stopped_after_s!r}")
        self.history_ns = int(history_s * 1e9)
        self.max_samples = int(max_samples_per_edge)
        self.stopped_after_ns = int(stopped_after_s * 1e9)
        # Trim in chunks: deleting the front of a list is a memmove, so do it once per eighth.
        self._slack_samples = max(1, self.max_samples // 8)
        self._slack_ns = self.history_ns // 8
        self._lock = threading.Lock()
        self._edges: dict[str, _Edge] = {}  # by child frame
        self._children: dict[str, set[str]] = {}  # parent -> children, for describing the tree
        self._conflicts: dict[str, set[str]] = {}  # child -> parents refused because it had one
        self._latest_ns: int | None = None  # newest dynamic stamp on any edge

    # ------------------------------------------------------------------ insertion

    def add(
        self,
        parent: str,
        child: str,
        stamp_ns: int,
        translation,
        rotation_xyzw,
        *,
        static: bool = False,
    ) -> TfInsert:
        """Insert one transform ``T_parent_child``.

        Parameters
        ----------
        parent, child : str
            Frame ids (``header.frame_id``, ``child_frame_id``); a leading ``/``
            is ignored.
        stamp_ns : int
            Header stamp, nanoseconds (ignored for static edges except in
            :meth:`edges`).
        translation : sequence of 3 float
            Origin of ``child`` in ``parent``, metres.
        rotation_xyzw : sequence of 4 float
            Orientation quaternion ``(x, y, z, w)``; its norm must be within
            :data:`~camcal_ros.core.pose_validation.QUATERNION_NORM_TOLERANCE` of 1.
        static : bool
            From ``/tf_static``: replaces the edge's value instead of adding to
            its history.

        Returns
        -------
        TfInsert
        """
        parent, child = _frame(parent), _frame(child)
        try:
            value = (*map(float, translation), *map(float, rotation_xyzw))
            stamp_ns = int(stamp_ns)
        except (TypeError, ValueError, OverflowError):
            return self._refused(TfStatus.INVALID_TRANSFORM, parent, child, "values are not numbers")
        if len(value) != 7:
            return self._refused(TfStatus.INVALID_TRANSFORM, parent, child, "needs 3 translation and 4 rotation values")
        checked = self._checked(parent, child, value, stamp_ns)
        if isinstance(checked, TfInsert):
            return checked
        with self._lock:
            result = self._insert(parent, child, stamp_ns, checked, bool(static))
        return result or TfInsert(TfStatus.OK, True, "", parent, child)

    def _checked(self, parent: str, child: str, value: _Value, stamp_ns: int = 0) -> _Value | TfInsert:
        """``value`` with its quaternion normalised, or the refusal."""
        if not -(2**63) <= stamp_ns < 2**63:
            return self._refused(
                TfStatus.INVALID_TRANSFORM, parent, child, f"has a stamp of {stamp_ns} ns, outside int64 ROS time"
            )
        if not all(map(math.isfinite, value)):
            return self._refused(TfStatus.INVALID_TRANSFORM, parent, child, f"has non-finite values {list(value)}")
        tx, ty, tz, qx, qy, qz, qw = value
        if max(abs(tx), abs(ty), abs(tz)) > MAX_TRANSLATION_M:
            return self._refused(
                TfStatus.INVALID_TRANSFORM,
                parent,
                child,
                f"has a translation of {max(abs(tx), abs(ty), abs(tz)):.3g} m, beyond any robot "
                f"(limit {MAX_TRANSLATION_M:g} m): a corrupt message or wrong units",
            )
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if not abs(norm - 1.0) <= QUATERNION_NORM_TOLERANCE:
            return self._refused(
                TfStatus.INVALID_TRANSFORM,
                parent,
                child,
                f"has a rotation quaternion (x, y, z, w) of norm {norm:.6g}, not 1; its publisher sends "
                "unnormalised rotations",
            )
        return (tx, ty, tz, qx / norm, qy / norm, qz / norm, qw / norm)

    def add_matrix(self, parent: str, child: str, stamp_ns: int, T_parent_child, *, static: bool = False) -> TfInsert:
        """Insert ``T_parent_child`` given as a (4, 4) rigid transform (see :meth:`add`)."""
        parent, child = _frame(parent), _frame(child)
        T = np.asarray(T_parent_child, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            return self._refused(
                TfStatus.INVALID_TRANSFORM, parent, child, f"must be a finite (4, 4) transform, got shape {T.shape}"
            )
        try:
            q = matrix_to_quaternion(T[:3, :3])
        except CalibrationError as exc:
            return self._refused(TfStatus.INVALID_TRANSFORM, parent, child, str(exc))
        return self.add(parent, child, stamp_ns, T[:3, 3], q, static=static)

    def add_tf_message(self, message: Any, *, static: bool) -> list[TfInsert]:
        """Insert every transform of a ``tf2_msgs/TFMessage``-like object or dict.

        Parameters
        ----------
        message
            Anything with ``transforms``, each a ``geometry_msgs/TransformStamped``
            with the ROS field names: rclpy messages, the objects ``mcap_ros2``
            decodes, or dicts (``bag.messages.tf_message``).
        static : bool
            True for ``/tf_static``.

        Returns
        -------
        list of TfInsert
            Only the transforms that were not plainly accepted (empty normally),
            so the caller counts problems without sifting 3000 OKs a second.
            The message's transforms are inserted under one lock acquisition.
        """
        problems: list[TfInsert] = []
        parsed = []
        for item in _get(message, "transforms"):
            get = operator.getitem if isinstance(item, dict) else getattr
            try:
                header = get(item, "header")
                stamp = get(header, "stamp")
                transform = get(item, "transform")
                t = get(transform, "translation")
                r = get(transform, "rotation")
                parent, child = _frame(get(header, "frame_id")), _frame(get(item, "child_frame_id"))
                stamp_ns = int(get(stamp, "sec")) * 1_000_000_000 + int(get(stamp, "nanosec"))
                value = (
                    float(get(t, "x")),
                    float(get(t, "y")),
                    float(get(t, "z")),
                    float(get(r, "x")),
                    float(get(r, "y")),
                    float(get(r, "z")),
                    float(get(r, "w")),
                )
            except (AttributeError, KeyError, TypeError, ValueError, OverflowError) as exc:
                problems.append(
                    TfInsert(
                        TfStatus.INVALID_TRANSFORM,
                        False,
                        f"a transform in a TFMessage is malformed ({type(exc).__name__}: {exc}); it was skipped",
                    )
                )
                continue
            checked = self._checked(parent, child, value, stamp_ns)
            if isinstance(checked, TfInsert):
                problems.append(checked)
            else:
                parsed.append((parent, child, stamp_ns, checked))
        with self._lock:
            for parent, child, stamp_ns, value in parsed:
                result = self._insert(parent, child, stamp_ns, value, bool(static))
                if result is not None:
                    problems.append(result)
        return problems

    def _refused(self, status: TfStatus, parent: str, child: str, why: str) -> TfInsert:
        return TfInsert(status, False, f"tf transform {parent} → {child} {why}; it was skipped", parent, child)

    def _insert(self, parent: str, child: str, stamp_ns: int, value: _Value, static: bool) -> TfInsert | None:
        """Store one checked sample (lock held); None when plainly accepted, else what happened."""
        if not parent or not child or parent == child:
            return self._refused(TfStatus.INVALID_TRANSFORM, parent, child, "needs two different, non-empty frame ids")
        edge = self._edges.get(child)
        if edge is None:
            created = self._new_edge(parent, child, static)
            if isinstance(created, TfInsert):
                return created
            edge = created
        elif edge.parent != parent:
            self._conflicts.setdefault(child, set()).add(parent)
            return TfInsert(
                TfStatus.TWO_PARENTS,
                False,
                f"frame {child} has two parents: {edge.parent} (kept, from {self._topic(edge.static)}) and "
                f"{parent} (from {self._topic(static)}); a tf frame has one parent: stop one publisher, "
                "or publish to a different child frame",
                parent,
                child,
            )
        elif edge.static != static:
            return TfInsert(
                TfStatus.STATIC_DYNAMIC_CONFLICT,
                False,
                f"tf edge {edge.name()} comes on both /tf and /tf_static; kept the {self._topic(edge.static)} "
                f"one and skipped the {self._topic(static)} one: publish each edge on one topic",
                parent,
                child,
            )
        if static:
            edge.stamps[:] = [stamp_ns]
            edge.values[:] = [value]
            return None
        return self._append(edge, stamp_ns, value)

    @staticmethod
    def _topic(static: bool) -> str:
        return "/tf_static" if static else "/tf"

    def _new_edge(self, parent: str, child: str, static: bool) -> _Edge | TfInsert:
        # A new edge must not close a cycle: child may not be an ancestor of parent.
        frame: str | None = parent
        while frame is not None:
            if frame == child:
                return TfInsert(
                    TfStatus.CYCLE,
                    False,
                    f"tf transform {parent} → {child} would close a cycle ({child} is already an ancestor of "
                    f"{parent}); it was skipped",
                    parent,
                    child,
                )
            up = self._edges.get(frame)
            frame = up.parent if up is not None else None
        edge = _Edge(parent, child, static)
        self._edges[child] = edge
        self._children.setdefault(parent, set()).add(child)
        return edge

    def _append(self, edge: _Edge, stamp_ns: int, value: _Value) -> TfInsert | None:
        stamps = edge.stamps
        result = None
        if stamps and stamp_ns <= stamps[-1]:
            if stamp_ns == stamps[-1]:
                if value == edge.values[-1]:
                    return None  # the same message twice (two subscriptions, a re-sent latch)
                return TfInsert(
                    TfStatus.REPEATED_STAMP,
                    False,
                    f"tf edge {edge.name()} got a different transform with the stamp of its newest one; "
                    "kept the first (two publishers of one edge?)",
                    edge.parent,
                    edge.child,
                )
            result = TfInsert(
                TfStatus.TIME_WENT_BACKWARDS,
                True,
                f"time went backwards by {_seconds(stamps[-1] - stamp_ns)} on tf edge {edge.name()} (bag replayed "
                "in a loop or simulated clock reset?): that edge's history was cleared",
                edge.parent,
                edge.child,
            )
            stamps.clear()
            edge.values.clear()
            self._latest_ns = max(
                (e.stamps[-1] for e in self._edges.values() if not e.static and e.stamps), default=None
            )
        stamps.append(stamp_ns)
        edge.values.append(value)
        if self._latest_ns is None or stamp_ns > self._latest_ns:
            self._latest_ns = stamp_ns
        if (
            len(stamps) > self.max_samples + self._slack_samples
            or stamps[0] < stamp_ns - self.history_ns - self._slack_ns
        ):
            old = bisect.bisect_left(stamps, stamp_ns - self.history_ns)
            drop = min(max(old, len(stamps) - self.max_samples), len(stamps) - 2)
            if drop > 0:
                del stamps[:drop]
                del edge.values[:drop]
        return result

    # ------------------------------------------------------------------ queries

    @property
    def latest_stamp_ns(self) -> int | None:
        """Newest dynamic (``/tf``) stamp on any edge, nanoseconds; None before the first."""
        with self._lock:
            return self._latest_ns

    def clear(self) -> None:
        """Forget every edge and conflict."""
        with self._lock:
            self._edges.clear()
            self._children.clear()
            self._conflicts.clear()
            self._latest_ns = None

    def edges(self) -> list[TfEdgeInfo]:
        """Every edge, sorted by child frame."""
        with self._lock:
            out = []
            for child in sorted(self._edges):
                e = self._edges[child]
                interval = e.mean_interval_ns()
                out.append(
                    TfEdgeInfo(
                        e.parent,
                        e.child,
                        e.static,
                        len(e.stamps),
                        0.0 if e.static or not math.isfinite(interval) or interval <= 0 else 1e9 / interval,
                        e.stamps[0] if e.stamps else None,
                        e.stamps[-1] if e.stamps else None,
                    )
                )
            return out

    def chain(self, world_frame: str, tracked_frame: str) -> list[tuple[str, str]] | None:
        """The edges ``(parent, child)`` a lookup between the frames composes, or None if not connected."""
        with self._lock:
            found = self._path(_frame(world_frame), _frame(tracked_frame))
            return None if found is None else [(e.parent, e.child) for e in found[0] + found[1]]

    def _known(self, frame: str) -> bool:
        return frame in self._edges or frame in self._children

    def _ancestors(self, frame: str) -> list[str]:
        """``[frame, parent, grandparent, ..., root]``."""
        out = [frame]
        edge = self._edges.get(frame)
        while edge is not None:
            out.append(edge.parent)
            edge = self._edges.get(edge.parent)
        return out

    def _path(self, world: str, tracked: str) -> tuple[list[_Edge], list[_Edge]] | None:
        """Edges from the common ancestor down to ``world`` and down to ``tracked`` (each top-down)."""
        up_world = self._ancestors(world)
        index = {f: i for i, f in enumerate(up_world)}
        up_tracked = self._ancestors(tracked)
        for j, frame in enumerate(up_tracked):
            if frame in index:
                down_world = [self._edges[f] for f in reversed(up_world[: index[frame]])]
                down_tracked = [self._edges[f] for f in reversed(up_tracked[:j])]
                return down_world, down_tracked
        return None

    def _describe_tree(self, frame: str) -> str:
        """The tree holding ``frame`` as its root-to-leaf paths, long chains shortened with '…'."""
        root = self._ancestors(frame)[-1]
        paths: list[list[str]] = []
        stack = [[root]]
        while stack and len(paths) < 4:
            path = stack.pop()
            children = sorted(self._children.get(path[-1], ()), reverse=True)
            if not children:
                paths.append(path)
            stack.extend(path + [c] for c in children)
        shown = [" → ".join(p if len(p) <= 4 else [p[0], p[1], "…", p[-1]]) for p in paths[:3]]
        more = sum(1 for f in self._edges if self._ancestors(f)[-1] == root) + 1
        extra = f" ({more} frames in all)" if len(paths) > 3 else ""
        return "; ".join(shown) + extra

    def _no_path(self, world: str, tracked: str) -> TfLookup:
        head = f"no path from {world} to {tracked}: "
        unseen = [f for f in (world, tracked) if not self._known(f)]
        if len(unseen) == 2:
            known = sorted({self._ancestors(f)[-1] for f in self._edges})
            have = "; ".join(self._describe_tree(r) for r in known[:3]) if known else "no frames at all"
            why = f"tf has {have}; neither {world} nor {tracked} ever seen"
        elif unseen:
            other = tracked if unseen[0] == world else world
            why = f"tf has {self._describe_tree(other)}; {unseen[0]} never seen"
        else:
            why = (
                f"they are in separate trees, {self._describe_tree(world)} and {self._describe_tree(tracked)}; "
                "no transform joins them (is the static one between the trees published on /tf_static?)"
            )
        return TfLookup(None, TfStatus.NO_PATH, head + why)

    def lookup(
        self,
        world_frame: str,
        tracked_frame: str,
        stamp_ns: int,
        tolerance_s: float,
        *,
        final: bool = False,
    ) -> TfLookup:
        """``T_world_tracked`` at ``stamp_ns``, interpolating every dynamic edge of the chain.

        Parameters
        ----------
        world_frame, tracked_frame : str
            The lookup gives the pose of ``tracked_frame`` in ``world_frame``.
        stamp_ns : int
            Image stamp, nanoseconds.
        tolerance_s : float
            On every dynamic edge, the samples before and after the stamp must
            each be within this many seconds of it (``pose_sync_tolerance_s``).
        final : bool
            No more ``/tf`` will arrive (end of a recording): a stamp past an
            edge's newest sample is :attr:`TfStatus.EDGE_STOPPED`, not
            :attr:`TfStatus.WAITING`.

        Returns
        -------
        TfLookup
            OK with ``T_world_tracked`` (4, 4), or the first failing edge's
            status (chain order: from the common ancestor down to the world
            frame, then down to the tracked frame) and its message.

        Raises
        ------
        InvalidInputError
            ``tolerance_s`` is negative or not finite (a configuration error,
            not a tf fault).
        """
        world, tracked = _frame(world_frame), _frame(tracked_frame)
        stamp_ns = int(stamp_ns)
        tolerance_ns = float(tolerance_s) * 1e9
        if not (math.isfinite(tolerance_ns) and tolerance_ns >= 0):
            # a NaN would pass every bracket test: refuse it as the configuration error it is
            raise InvalidInputError(
                f"tolerance_s must be a finite number >= 0 (pose_sync_tolerance_s), got {tolerance_s!r}"
            )
        with self._lock:
            if world == tracked:
                return TfLookup(np.eye(4), TfStatus.OK)
            found = self._path(world, tracked)
            if found is None:
                return self._no_path(world, tracked)
            down_world, down_tracked = found
            for edge in down_world + down_tracked:
                if edge.child in self._conflicts:
                    others = ", ".join(sorted(self._conflicts[edge.child]))
                    return TfLookup(
                        None,
                        TfStatus.TWO_PARENTS,
                        f"frame {edge.child} on the chain from {world} to {tracked} has two parents: {edge.parent} "
                        f"and {others}; a tf frame has one parent: stop one publisher",
                        (edge.parent, edge.child),
                    )
            samples: list[tuple[_Value, _Value, float]] = []
            for edge in down_world + down_tracked:
                sample = self._sample_at(edge, stamp_ns, tolerance_ns, final)
                if isinstance(sample, TfLookup):
                    return sample
                samples.append(sample)
        T = _edge_matrices(samples)  # (E, 4, 4): T_parent_child of each edge at the stamp
        T_c_world = np.eye(4)
        for k in range(len(down_world)):
            T_c_world = T_c_world @ T[k]
        T_c_tracked = np.eye(4)
        for k in range(len(down_world), len(samples)):
            T_c_tracked = T_c_tracked @ T[k]
        return TfLookup(_inverse(T_c_world) @ T_c_tracked, TfStatus.OK)

    def _sample_at(
        self, edge: _Edge, stamp_ns: int, tolerance_ns: float, final: bool
    ) -> tuple[_Value, _Value, float] | TfLookup:
        """The samples ``(v0, v1, s)`` to interpolate one edge from at the stamp, or the failure."""
        stamps, name, key = edge.stamps, edge.name(), (edge.parent, edge.child)
        if edge.static:
            return (edge.values[-1], edge.values[-1], 0.0)
        if not stamps:
            return TfLookup(
                None,
                TfStatus.WAITING,
                f"tf edge {name} has no samples since its history was cleared (time went backwards); waiting",
                key,
            )
        if stamp_ns > stamps[-1]:
            behind = stamp_ns - stamps[-1]
            if final or behind > self.stopped_after_ns:
                latest = self._latest_ns if self._latest_ns is not None else stamps[-1]
                others = (
                    f"the newest /tf sample on any edge is {_seconds(max(0, stamp_ns - latest))} older than the image"
                    if latest > stamps[-1]
                    else "no edge has newer samples"
                )
                return TfLookup(
                    None,
                    TfStatus.EDGE_STOPPED,
                    f"tf edge {name} stopped: its newest sample is {_seconds(behind)} older than the image "
                    f"({others}); is its publisher (robot_state_publisher, the arm driver) still running?",
                    key,
                )
            return TfLookup(
                None,
                TfStatus.WAITING,
                f"tf edge {name}: newest sample {_seconds(behind)} older than the image; waiting for the next",
                key,
            )
        if stamp_ns < stamps[0]:
            return TfLookup(
                None,
                TfStatus.OLDER_THAN_HISTORY,
                f"the image is {_seconds(stamps[0] - stamp_ns)} older than the oldest kept sample of tf edge {name} "
                f"(history {_seconds(self.history_ns)}): the image arrived too late to be matched",
                key,
            )
        i = bisect.bisect_left(stamps, stamp_ns)
        if stamps[i] == stamp_ns:
            return (edge.values[i], edge.values[i], 0.0)
        t0, t1 = stamps[i - 1], stamps[i]
        if stamp_ns - t0 > tolerance_ns or t1 - stamp_ns > tolerance_ns:
            interval = edge.mean_interval_ns()
            tolerance = _seconds(tolerance_ns)
            if interval > tolerance_ns:
                # Systematic: at this rate most image stamps are farther than the tolerance from a sample.
                return TfLookup(
                    None,
                    TfStatus.EDGE_TOO_SPARSE,
                    f"tf edge {name} is published at {1e9 / interval:.3g} Hz (every {_seconds(interval)}), too "
                    f"sparse to bracket image stamps within pose_sync_tolerance_s = {tolerance}: publish it at "
                    f"{1e9 / tolerance_ns:.3g} Hz or more, or raise pose_sync_tolerance_s to {_seconds(interval)}",
                    key,
                )
            return TfLookup(
                None,
                TfStatus.EDGE_GAP,
                f"tf edge {name} has a gap around the image: samples {_seconds(stamp_ns - t0)} before and "
                f"{_seconds(t1 - stamp_ns)} after it, tolerance {tolerance} (messages lost?)",
                key,
            )
        return (edge.values[i - 1], edge.values[i], (stamp_ns - t0) / (t1 - t0))
