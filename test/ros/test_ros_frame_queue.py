"""The detection hand-off queue keeps the newest frames and never blocks a callback."""

from __future__ import annotations

import threading

import pytest

from camcal_ros.ros.frame_queue import LatestFrameQueue


def test_full_queue_drops_the_oldest_and_says_so():
    queue = LatestFrameQueue(2)
    assert [queue.put(i) for i in range(5)] == [0, 0, 1, 1, 1]
    assert [queue.get(timeout_s=0), queue.get(timeout_s=0)] == [3, 4]
    assert queue.get(timeout_s=0) is None


def test_close_wakes_a_waiting_worker_and_discards_later_frames():
    queue = LatestFrameQueue(1)
    got = []
    worker = threading.Thread(target=lambda: got.append(queue.get()))
    worker.start()
    queue.close()
    worker.join(timeout=5.0)
    assert not worker.is_alive() and got == [None]
    assert queue.put("late") == 0 and len(queue) == 0


def test_size_must_be_positive():
    with pytest.raises(ValueError, match="at least 1"):
        LatestFrameQueue(0)
