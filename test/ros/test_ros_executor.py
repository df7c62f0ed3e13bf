"""The node's executor (NodeExecutor): input callbacks inline, the rest in a pool, a clean shutdown.

``camcal_node`` spins a :class:`~camcal_ros.ros.executor.NodeExecutor`: callbacks
of an :class:`~camcal_ros.ros.executor.InlineCallbackGroup` (images, poses) run in
the spinning thread, everything else (a calibration that solves for seconds)
in a pool, so inputs keep flowing meanwhile; and its shutdown waits for the
pool, where rclpy's MultiThreadedExecutor destroys what callbacks still in
flight need and they die with "exception was never retrieved".
"""

from __future__ import annotations

import gc
import threading
import time

import ros_harness

ros_harness.require_ros()

import rclpy  # noqa: E402
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup  # noqa: E402

from camcal_ros.ros.executor import InlineCallbackGroup, NodeExecutor  # noqa: E402


class _Spinner:
    """Spins ``executor`` in a thread under a stop flag (as the harness does)."""

    def __init__(self, executor) -> None:
        self.executor = executor
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=ros_harness.DEFAULT_TIMEOUT_S)
        assert not self.thread.is_alive()


def _context():
    context = rclpy.Context()
    rclpy.init(context=context)
    return context


def test_inline_callbacks_run_in_the_spinning_thread_while_a_slow_one_runs_in_the_pool():
    context = _context()
    executor = NodeExecutor(num_threads=2, context=context)
    node = rclpy.create_node("executor_threads", context=context)
    slow_started, slow_release = threading.Event(), threading.Event()
    threads = {"inline": set(), "slow": set()}
    inline_while_slow = []

    def inline():
        threads["inline"].add(threading.current_thread())
        if slow_started.is_set() and not slow_release.is_set():
            inline_while_slow.append(1)

    def slow():  # a calibration solving
        threads["slow"].add(threading.current_thread())
        slow_started.set()
        slow_release.wait(ros_harness.DEFAULT_TIMEOUT_S)

    node.create_timer(0.005, inline, callback_group=InlineCallbackGroup())
    slow_timer = node.create_timer(0.01, slow, callback_group=MutuallyExclusiveCallbackGroup())
    executor.add_node(node)
    spinner = _Spinner(executor)
    try:
        assert slow_started.wait(ros_harness.DEFAULT_TIMEOUT_S)
        ros_harness.wait_for(lambda: len(inline_while_slow) >= 5, what="inline callbacks during the slow one")
        slow_timer.cancel()
        slow_release.set()
    finally:
        slow_release.set()
        spinner.stop()
        assert executor.shutdown(timeout_sec=ros_harness.DEFAULT_TIMEOUT_S)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert threads["inline"] == {spinner.thread}
    assert spinner.thread not in threads["slow"] and len(threads["slow"]) >= 1


def test_shutdown_waits_for_the_callback_in_the_pool():
    context = _context()
    executor = NodeExecutor(num_threads=2, context=context)
    node = rclpy.create_node("executor_shutdown", context=context)
    started, finished = threading.Event(), threading.Event()

    def slow():
        started.set()
        time.sleep(0.3)
        finished.set()

    node.create_timer(0.01, slow)
    executor.add_node(node)
    spinner = _Spinner(executor)
    try:
        assert started.wait(ros_harness.DEFAULT_TIMEOUT_S)
        spinner.stop()
        assert executor.shutdown(timeout_sec=ros_harness.DEFAULT_TIMEOUT_S)
        assert finished.is_set()  # and then the guard condition it signals is destroyed (next test)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_stopping_with_callbacks_queued_leaves_no_unretrieved_exception(capsys):
    # rclpy's MultiThreadedExecutor, stopped like this, printed "The following exception was
    # never retrieved: cannot use Destroyable because destruction was requested" about three
    # times per round: queued callbacks met its destroyed guard condition.
    for _ in range(10):
        context = _context()
        executor = NodeExecutor(num_threads=2, context=context)
        node = rclpy.create_node("executor_queued", context=context)
        busy = ReentrantCallbackGroup()
        for _ in range(4):
            node.create_timer(0.0, lambda: time.sleep(0.002), callback_group=busy)
        executor.add_node(node)
        spinner = _Spinner(executor)
        time.sleep(0.05)
        spinner.stop()
        assert executor.shutdown(timeout_sec=ros_harness.DEFAULT_TIMEOUT_S)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        del executor, node
        gc.collect()
    assert "never retrieved" not in capsys.readouterr().err


def test_it_overrides_no_private_rclpy_executor_method():
    """Only public Executor methods are replaced: a private one (``_spin_once_impl``) may be renamed
    or bypassed by the next rclpy, and which one ``spin_until_future_complete`` calls already
    differs between Jazzy and Kilted."""
    from rclpy.executors import Executor

    overridden = {name for name in vars(NodeExecutor) if name in vars(Executor) or hasattr(Executor, name)}
    assert overridden, "NodeExecutor overrides nothing?"
    private = sorted(
        name for name in overridden if name.startswith("_") and not name.startswith("__") and name != "_abc_impl"
    )
    assert private == []


def test_spin_until_future_complete_runs_inline_and_pool_callbacks_and_honours_the_timeout():
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = NodeExecutor(num_threads=2, context=context)
    node = rclpy.create_node("spin_until", context=context)
    try:
        executor.add_node(node)
        ran = []
        done = rclpy.task.Future()

        def pool_callback():
            ran.append("pool")
            done.set_result(True)

        node.create_timer(0.01, lambda: ran.append("inline"), callback_group=InlineCallbackGroup())
        pool_timer = node.create_timer(0.05, pool_callback, callback_group=MutuallyExclusiveCallbackGroup())
        executor.spin_until_future_complete(done, timeout_sec=ros_harness.DEFAULT_TIMEOUT_S)
        assert done.done() and "pool" in ran and "inline" in ran
        pool_timer.cancel()

        never = rclpy.task.Future()
        executor.spin_until_future_complete(never, timeout_sec=0.2)  # returns: the timeout is honoured
        assert not never.done()
    finally:
        assert executor.shutdown(timeout_sec=ros_harness.DEFAULT_TIMEOUT_S)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
