"""The executor ``camcal_node`` spins: input callbacks inline, everything else in a pool.

Why not rclpy's MultiThreadedExecutor: it hands every ready callback to a pool
thread, and that hand-off (a ``submit``, then the wait set rebuilt when the
callback ends) costs more than the node's input callbacks themselves, which
only check a stamp and enqueue (tens of microseconds). Measured with
``bench/node_throughput.py`` (BENCHMARKS.md; known_pose, reliable, default
transport: 30 Hz 720p images and two poses per frame, 1000 frames): under the
MultiThreadedExecutor the node processed 18.3 fps on 0.94 cores and 246 frames
never reached it; under :class:`NodeExecutor`, 30.0 fps on 0.21 cores, none
lost. The same change dropped the publishers' default QoS-event handlers, so
these figures are for both together.

:class:`NodeExecutor` runs the callbacks of an :class:`InlineCallbackGroup` in
its spinning thread and hands the rest (services, one of which solves for
seconds; the status timer) to a pool, so inputs keep flowing while a
calibration runs. The node is written for any executor: elsewhere an
:class:`InlineCallbackGroup` is a plain mutually exclusive group.
"""

from __future__ import annotations

import concurrent.futures
import threading
import time
from collections.abc import Callable
from typing import Any

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import (
    ConditionReachedException,
    Executor,
    ExternalShutdownException,
    ShutdownException,
    TimeoutException,
)

__all__ = ["InlineCallbackGroup", "NodeExecutor"]


class InlineCallbackGroup(MutuallyExclusiveCallbackGroup):
    """A mutually exclusive group of callbacks that only hand work on (tens of microseconds).

    :class:`NodeExecutor` runs them in its spinning thread; any other executor
    treats the group as a plain :class:`MutuallyExclusiveCallbackGroup`.
    """


class NodeExecutor(Executor):
    """The executor of ``camcal_node``: input callbacks inline, everything else in a pool.

    rclpy's MultiThreadedExecutor hands every callback to a pool thread, and the
    hand-off (a submit, and the wait set rebuilt when the callback ends) costs more
    than the node's input callbacks themselves. Callbacks of an
    :class:`InlineCallbackGroup` (images, poses, camera_info, the QoS check) run
    here in the spinning thread instead; services (``~/calibrate`` solves for
    seconds, ``~/commit`` waits for the driver) and the status timer still run
    in the pool, so inputs keep flowing meanwhile.

    :meth:`shutdown` waits for the pool before rclpy destroys the executor's
    guard condition: rclpy 9.1.2's ``Executor.shutdown`` does not wait, and a
    callback finishing later dies on the destroyed guard ("exception was never
    retrieved: cannot use Destroyable").

    Parameters
    ----------
    num_threads : int
        Pool threads: one per service or timer that may run at the same time as another.
    context : rclpy.Context, optional
    """

    def __init__(self, num_threads: int = 4, *, context: Any = None) -> None:
        super().__init__(context=context)
        self._pool = concurrent.futures.ThreadPoolExecutor(
            max_workers=num_threads, thread_name_prefix="camcal-executor"
        )
        self._pool_lock = threading.Lock()
        self._in_pool: list = []  # (handler Task, concurrent future)
        self._stopping = False

    # Only public Executor methods are overridden (spin_once, spin_once_until_future_complete,
    # spin_until_future_complete): rclpy's own executors override the private _spin_once_impl,
    # and which private helper spin_until_future_complete calls differs between Jazzy (the
    # public spin_once_until_future_complete) and Kilted (_spin_once_until_future_complete).
    # Executor.spin() calls spin_once() on both.

    def _run_one(self, timeout_sec: Any, wait_condition: Callable[[], bool]) -> None:
        """Wait for one ready callback (up to ``timeout_sec``) and run it: inline or in the pool."""
        try:
            handler, entity, _ = self.wait_for_ready_callbacks(timeout_sec, None, wait_condition)
        except (ShutdownException, ExternalShutdownException, TimeoutException, ConditionReachedException):
            return
        if isinstance(getattr(entity, "callback_group", None), InlineCallbackGroup):
            handler()
            handler.result()  # what the callback raised ends the spin, as in rclpy's executors
            return
        with self._pool_lock:
            if self._stopping:
                return
            self._in_pool.append((handler, self._pool.submit(handler)))
            done = [item for item in self._in_pool if item[0].done()]
            self._in_pool = [item for item in self._in_pool if not item[0].done()]
        for finished, _ in done:
            finished.result()

    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Run one ready callback, waiting up to ``timeout_sec`` (None: forever) for one."""
        self._run_one(timeout_sec, lambda: False)

    def spin_once_until_future_complete(self, future: Any, timeout_sec: Any = None) -> None:
        """As :meth:`spin_once`, returning early once ``future`` is done.

        ``timeout_sec``: seconds or None (Kilted's rclpy also passes its own TimeoutObject,
        which Jazzy's does not have; wait_for_ready_callbacks takes both).
        """
        future.add_done_callback(lambda _future: self.wake())
        self._run_one(timeout_sec, future.done)

    def spin_until_future_complete(self, future: Any, timeout_sec: float | None = None) -> None:
        """Spin until ``future`` is done, or ``timeout_sec`` (None or negative: no limit) has passed."""
        deadline = None if timeout_sec is None or timeout_sec < 0 else time.monotonic() + timeout_sec
        while self.context.ok() and not future.done():
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return
            self.spin_once_until_future_complete(future, left)

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Stop taking work, wait for the callbacks in the pool, then shut down (True: all finished)."""
        with self._pool_lock:
            self._stopping = True
            running = [future for _, future in self._in_pool]
        _, not_done = concurrent.futures.wait(running, timeout=timeout_sec)
        done = super().shutdown(timeout_sec)
        self._pool.shutdown(wait=not not_done)
        return done and not not_done
