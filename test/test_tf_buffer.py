"""The TF buffer: lookups equal direct composition, and every tree fault gives its status and message.

Ground truth: each dynamic edge moves at constant linear velocity and constant
angular velocity about a fixed axis, the motion under which lerp + slerp is
exact, so an interpolated lookup must equal the composed truth to rounding
(tolerance 1e-9: a chain of ~10 products of O(1) matrices).
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from camcal_ros.bag.messages import tf_message, transform_stamped_message
from camcal_ros.core.tf_buffer import TfBuffer, TfLookupError, TfStatus
from camcal_ros.core.transforms import invert_transform, matrix_to_quaternion, rodrigues_to_matrix

ARM = ["base_link", "shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link"]
EXACT = 1e-9


class Motion:
    """``T_parent_child(t)``: rotation about a fixed axis at a constant rate, translation at constant velocity."""

    def __init__(self, rng, moving: bool = True) -> None:
        self.axis = rng.normal(size=3)
        self.axis /= np.linalg.norm(self.axis)
        self.phase = rng.uniform(-np.pi, np.pi)
        self.rate = rng.uniform(-2.0, 2.0) if moving else 0.0  # rad/s
        self.p0 = rng.uniform(-0.5, 0.5, size=3)
        self.v = rng.uniform(-0.3, 0.3, size=3) if moving else np.zeros(3)

    def at(self, t_s: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = rodrigues_to_matrix(self.axis * (self.phase + self.rate * t_s))
        T[:3, 3] = self.p0 + self.v * t_s
        return T


def _add(buffer: TfBuffer, parent: str, child: str, stamp_ns: int, T: np.ndarray, static: bool = False):
    result = buffer.add(parent, child, stamp_ns, T[:3, 3], matrix_to_quaternion(T[:3, :3]), static=static)
    assert result.status is TfStatus.OK, result.message
    return result


def _arm(rng, rate_hz=500.0, duration_s=2.0, world="world"):
    """A static world -> base_link edge and six dynamic joints, sampled at ``rate_hz``."""
    buffer = TfBuffer()
    motions = {child: Motion(rng) for child in ARM[1:]}
    base = Motion(rng, moving=False)
    _add(buffer, world, "base_link", 0, base.at(0.0), static=True)
    stamps = np.arange(0, int(duration_s * 1e9), int(1e9 / rate_hz))
    for stamp in stamps:
        for parent, child in zip(ARM[:-1], ARM[1:]):
            _add(buffer, parent, child, int(stamp), motions[child].at(stamp * 1e-9))
    return buffer, base, motions, stamps


def _arm_truth(base, motions, t_s):
    T = base.at(t_s)
    for child in ARM[1:]:
        T = T @ motions[child].at(t_s)
    return T


def test_six_joint_chain_interpolates_to_the_composed_truth():
    rng = np.random.default_rng(1)
    buffer, base, motions, stamps = _arm(rng)
    for stamp in rng.integers(stamps[0], stamps[-1], size=50):
        found = buffer.lookup("world", "wrist_3_link", int(stamp), tolerance_s=0.005)
        assert found.ok, found.message
        np.testing.assert_allclose(found.T_world_tracked, _arm_truth(base, motions, stamp * 1e-9), atol=EXACT)
    # the reverse lookup is the inverse; a lookup inside the chain composes only its edges
    stamp = int(stamps[100] + 700_000)
    forward = buffer.lookup("world", "wrist_3_link", stamp, 0.005).transform()
    np.testing.assert_allclose(
        buffer.lookup("wrist_3_link", "world", stamp, 0.005).transform(), invert_transform(forward), atol=EXACT
    )
    inner = buffer.lookup("upper_arm_link", "wrist_1_link", stamp, 0.005).transform()
    t = stamp * 1e-9
    expected = motions["forearm_link"].at(t) @ motions["wrist_1_link"].at(t)
    np.testing.assert_allclose(inner, expected, atol=EXACT)
    assert buffer.chain("world", "wrist_3_link") == [("world", "base_link")] + list(zip(ARM[:-1], ARM[1:]))


def test_a_stamp_on_a_sample_returns_that_sample():
    rng = np.random.default_rng(2)
    buffer, base, motions, stamps = _arm(rng, duration_s=0.2)
    stamp = int(stamps[37])
    found = buffer.lookup("world", "wrist_3_link", stamp, tolerance_s=0.0)  # zero tolerance: only exact hits
    np.testing.assert_allclose(found.transform(), _arm_truth(base, motions, stamp * 1e-9), atol=EXACT)


@pytest.mark.parametrize("seed", range(8))
def test_random_trees_give_the_composition_through_the_common_ancestor(seed):
    """Frame k hangs under a random earlier frame (several roots allowed through one static link);
    edges are static or dynamic at their own rate and phase; random pairs are looked up between samples."""
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(4, 14))
    frames = [f"f{k}" for k in range(n)]
    parent = {frames[k]: frames[int(rng.integers(0, k))] for k in range(1, n)}
    static = {child: bool(rng.random() < 0.3) for child in parent}
    motions = {child: Motion(rng, moving=not static[child]) for child in parent}
    buffer = TfBuffer()
    for child in parent:
        if static[child]:
            _add(buffer, parent[child], child, 0, motions[child].at(0.0), static=True)
    # each dynamic edge: its own period in 2..8 ms and phase; insertion interleaved by stamp as on a wire
    events = []
    for child in parent:
        if not static[child]:
            period = int(rng.integers(2, 9)) * 1_000_000
            phase = int(rng.integers(0, period))
            events += [(int(s), child) for s in range(phase, 1_000_000_000, period)]
    for stamp, child in sorted(events):
        _add(buffer, parent[child], child, stamp, motions[child].at(stamp * 1e-9))

    def from_root(frame, t):
        T = np.eye(4)
        while frame in parent:
            T = motions[frame].at(t) @ T
            frame = parent[frame]
        return T

    for _ in range(30):
        a, b = rng.choice(frames, size=2)
        stamp = int(rng.integers(20_000_000, 980_000_000))
        found = buffer.lookup(a, b, stamp, tolerance_s=0.008)
        assert found.ok, found.message
        t = stamp * 1e-9
        np.testing.assert_allclose(
            found.T_world_tracked, invert_transform(from_root(a, t)) @ from_root(b, t), atol=EXACT
        )


def test_missing_frame_names_the_tree_there_is():
    rng = np.random.default_rng(3)
    buffer = TfBuffer()
    for parent, child in zip(ARM[:-1], ARM[1:]):
        _add(buffer, parent, child, 0, Motion(rng).at(0.0))
    found = buffer.lookup("base_link", "tool0", 0, 0.01)
    assert found.status is TfStatus.NO_PATH and found.T_world_tracked is None
    assert found.message == (
        "no path from base_link to tool0: tf has base_link → shoulder_link → … → wrist_3_link; tool0 never seen"
    )
    with pytest.raises(TfLookupError, match="tool0 never seen") as raised:
        found.transform()
    assert raised.value.status is TfStatus.NO_PATH


def test_two_separate_trees_are_named_with_the_missing_link():
    rng = np.random.default_rng(4)
    buffer = TfBuffer()
    _add(buffer, "world", "camera_link", 0, Motion(rng).at(0.0), static=True)
    _add(buffer, "base_link", "tool0", 0, Motion(rng).at(0.0))
    found = buffer.lookup("world", "tool0", 0, 0.01)
    assert found.status is TfStatus.NO_PATH
    assert "separate trees, world → camera_link and base_link → tool0" in found.message
    assert "/tf_static" in found.message


def test_a_second_parent_is_refused_and_fails_lookups_through_that_frame():
    """The node's own world -> optical edge beside a URDF's camera_link -> optical: a frame with two parents."""
    rng = np.random.default_rng(5)
    buffer = TfBuffer()
    _add(buffer, "base_link", "camera_link", 0, Motion(rng).at(0.0), static=True)
    _add(buffer, "camera_link", "camera_optical_frame", 0, Motion(rng).at(0.0), static=True)
    _add(buffer, "base_link", "tool0", 0, Motion(rng).at(0.0), static=True)
    T = Motion(rng).at(0.0)
    result = buffer.add("world", "camera_optical_frame", 0, T[:3, 3], matrix_to_quaternion(T[:3, :3]), static=True)
    assert result.status is TfStatus.TWO_PARENTS and not result.accepted
    assert "frame camera_optical_frame has two parents: camera_link (kept, from /tf_static) and world" in result.message
    found = buffer.lookup("base_link", "camera_optical_frame", 0, 0.01)
    assert found.status is TfStatus.TWO_PARENTS and found.edge == ("camera_link", "camera_optical_frame")
    assert buffer.lookup("base_link", "tool0", 0, 0.01).ok  # the rest of the tree is unaffected


def test_a_cycle_and_a_static_dynamic_clash_are_refused():
    rng = np.random.default_rng(6)
    buffer = TfBuffer()
    _add(buffer, "a", "b", 0, Motion(rng).at(0.0))
    _add(buffer, "b", "c", 0, Motion(rng).at(0.0))
    T = Motion(rng).at(0.0)
    q = matrix_to_quaternion(T[:3, :3])
    cycle = buffer.add("c", "a", 0, T[:3, 3], q)
    assert cycle.status is TfStatus.CYCLE and "cycle" in cycle.message
    clash = buffer.add("a", "b", 10, T[:3, 3], q, static=True)
    assert clash.status is TfStatus.STATIC_DYNAMIC_CONFLICT and "both /tf and /tf_static" in clash.message


@pytest.mark.parametrize(
    "translation, rotation, words",
    [
        ((0, 0, float("nan")), (0, 0, 0, 1), "non-finite"),
        ((0, 0, 0), (0, 0, 0, 2), "norm 2"),
        ((0, 0), (0, 0, 0, 1), "needs 3 translation"),
        (("x", 0, 0), (0, 0, 0, 1), "not numbers"),
        ((1e308, 0, 0), (0, 0, 0, 1), "beyond any robot"),
    ],
)
def test_bad_transforms_are_refused_with_the_edge_named(translation, rotation, words):
    result = TfBuffer().add("base_link", "tool0", 0, translation, rotation)
    assert result.status is TfStatus.INVALID_TRANSFORM and not result.accepted
    assert "base_link → tool0" in result.message and words in result.message


def test_an_edge_too_sparse_for_the_tolerance_is_named_with_the_rate_needed():
    rng = np.random.default_rng(7)
    buffer = TfBuffer()
    fast, slow = Motion(rng), Motion(rng)
    for k in range(200):  # a -> b at 200 Hz, b -> c at 10 Hz
        stamp = k * 5_000_000
        _add(buffer, "a", "b", stamp, fast.at(stamp * 1e-9))
        if k % 20 == 0:
            _add(buffer, "b", "c", stamp, slow.at(stamp * 1e-9))
    found = buffer.lookup("a", "c", 333_000_000, tolerance_s=0.02)
    assert found.status is TfStatus.EDGE_TOO_SPARSE and found.edge == ("b", "c")
    assert "b → c is published at 10 Hz" in found.message and "50 Hz or more" in found.message
    assert buffer.lookup("a", "b", 333_000_000, tolerance_s=0.02).ok  # the fast edge alone interpolates


def test_a_gap_on_one_edge_fails_only_the_stamps_inside_it():
    rng = np.random.default_rng(8)
    buffer = TfBuffer()
    motion = Motion(rng)
    for k in list(range(0, 100)) + list(range(150, 300)):  # 500 Hz with 0.1 s missing
        _add(buffer, "a", "b", k * 2_000_000, motion.at(k * 2e-3))
    gap = buffer.lookup("a", "b", 250_000_000, tolerance_s=0.01)
    assert gap.status is TfStatus.EDGE_GAP and "messages lost?" in gap.message
    for inside in (199_000_000, 295_000_000):  # one side within tolerance is not enough
        assert buffer.lookup("a", "b", inside, tolerance_s=0.01).status is TfStatus.EDGE_GAP
    for outside in (101_000_000, 401_000_000):
        assert buffer.lookup("a", "b", outside, tolerance_s=0.01).ok


def test_an_edge_that_stopped_is_named_and_waiting_is_not_a_failure():
    rng = np.random.default_rng(9)
    buffer = TfBuffer(stopped_after_s=0.5)
    m1, m2 = Motion(rng), Motion(rng)
    for k in range(1500):  # 500 Hz for 3 s; b -> c stops after 1 s
        stamp = k * 2_000_000
        _add(buffer, "a", "b", stamp, m1.at(stamp * 1e-9))
        if stamp <= 1_000_000_000:
            _add(buffer, "b", "c", stamp, m2.at(stamp * 1e-9))
    stopped = buffer.lookup("a", "c", 2_500_000_000, tolerance_s=0.01)
    assert stopped.status is TfStatus.EDGE_STOPPED and stopped.edge == ("b", "c")
    assert "tf edge b → c stopped: its newest sample is 1.5 s older than the image" in stopped.message
    # just past the newest sample: the next one may still bracket it
    waiting = buffer.lookup("a", "c", 1_003_000_000, tolerance_s=0.01)
    assert waiting.status is TfStatus.WAITING
    # ... unless the recording has ended
    assert buffer.lookup("a", "c", 1_003_000_000, tolerance_s=0.01, final=True).status is TfStatus.EDGE_STOPPED


def test_time_going_backwards_clears_that_edge_and_the_next_pass_is_looked_up_afresh():
    """A bag played in a loop: every edge jumps back; each is cleared on its first sample of the new pass."""
    rng = np.random.default_rng(10)
    buffer = TfBuffer()
    motions = {child: Motion(rng) for child in ARM[1:]}
    warnings = []
    for _ in range(2):
        for k in range(500):
            stamp = k * 2_000_000
            for parent, child in zip(ARM[:-1], ARM[1:]):
                T = motions[child].at(stamp * 1e-9)
                result = buffer.add(parent, child, stamp, T[:3, 3], matrix_to_quaternion(T[:3, :3]))
                assert result.accepted
                if result.status is not TfStatus.OK:
                    warnings.append(result)
    assert [w.status for w in warnings] == [TfStatus.TIME_WENT_BACKWARDS] * 6
    assert {w.child for w in warnings} == set(ARM[1:])
    assert "time went backwards by 0.998 s on tf edge base_link → shoulder_link" in warnings[0].message
    assert all(e.oldest_stamp_ns == 0 and e.samples == 500 for e in buffer.edges())  # only the second pass kept
    found = buffer.lookup("base_link", "wrist_3_link", 555_555_555, 0.005).transform()
    expected = np.eye(4)
    for child in ARM[1:]:
        expected = expected @ motions[child].at(0.555555555)
    np.testing.assert_allclose(found, expected, atol=EXACT)


def test_history_is_bounded_per_edge_and_old_stamps_say_so():
    rng = np.random.default_rng(11)
    buffer = TfBuffer(history_s=2.0, max_samples_per_edge=800)
    motion = Motion(rng)
    for k in range(5000):  # 10 s at 500 Hz
        _add(buffer, "a", "b", k * 2_000_000, motion.at(k * 2e-3))
    (edge,) = buffer.edges()
    assert 800 <= edge.samples <= 900  # the count bound, trimmed in chunks of an eighth
    assert edge.rate_hz == pytest.approx(500.0)
    old = buffer.lookup("a", "b", 1_000_000_000, 0.01)
    assert old.status is TfStatus.OLDER_THAN_HISTORY and "too late" in old.message


def test_repeated_stamps_keep_the_first_transform():
    rng = np.random.default_rng(12)
    buffer = TfBuffer()
    T1, T2 = Motion(rng).at(0.0), Motion(rng).at(0.0)
    _add(buffer, "a", "b", 5, T1)
    _add(buffer, "a", "b", 5, T1)  # the same message twice (two subscriptions): fine
    again = buffer.add("a", "b", 5, T2[:3, 3], matrix_to_quaternion(T2[:3, :3]))
    assert again.status is TfStatus.REPEATED_STAMP and not again.accepted
    np.testing.assert_allclose(buffer.lookup("a", "b", 5, 0.0).transform(), T1, atol=EXACT)


def test_tf_messages_as_recordings_decode_them():
    """``add_tf_message`` on the dict messages synth writes; a leading '/' names the same frame."""
    rng = np.random.default_rng(13)
    T_a_b, T_b_c = Motion(rng).at(0.0), Motion(rng).at(0.0)
    buffer = TfBuffer()
    static = tf_message([transform_stamped_message(T_a_b, 0, "/a", "b")])
    assert buffer.add_tf_message(static, static=True) == []
    bad = transform_stamped_message(T_b_c, 7, "b", "c")
    bad["transform"]["rotation"]["w"] = float("nan")
    problems = buffer.add_tf_message(
        tf_message([transform_stamped_message(T_b_c, 7, "b", "c"), bad, {"header": {}}]), static=False
    )
    assert [p.status for p in problems] == [TfStatus.INVALID_TRANSFORM] * 2
    assert "non-finite" in problems[0].message and "malformed" in problems[1].message
    np.testing.assert_allclose(buffer.lookup("a", "c", 7, 0.0).transform(), T_a_b @ T_b_c, atol=1e-9)


def test_ros_tf_messages_are_read_too():
    tf2_msgs = pytest.importorskip("tf2_msgs.msg", reason="tf2_msgs (built by camcal-setup) not installed")
    from geometry_msgs.msg import TransformStamped

    item = TransformStamped()
    item.header.frame_id = "base_link"
    item.header.stamp.sec, item.header.stamp.nanosec = 3, 500
    item.child_frame_id = "tool0"
    item.transform.translation.x = 0.25
    item.transform.rotation.z, item.transform.rotation.w = np.sin(0.3), np.cos(0.3)
    buffer = TfBuffer()
    assert buffer.add_tf_message(tf2_msgs.TFMessage(transforms=[item]), static=True) == []
    T = buffer.lookup("base_link", "tool0", 0, 0.0).transform()  # static: valid at every stamp
    np.testing.assert_allclose(T[:3, 3], [0.25, 0, 0])
    np.testing.assert_allclose(T[:2, :2], [[np.cos(0.6), -np.sin(0.6)], [np.sin(0.6), np.cos(0.6)]], atol=1e-12)


def test_inserting_from_one_thread_while_looking_up_from_another():
    """The node's callback thread fills the buffer while its worker looks up: no error, every
    successful lookup equals the truth."""
    rng = np.random.default_rng(14)
    motions = {child: Motion(rng) for child in ARM[1:]}
    stamps = [k * 2_000_000 for k in range(1500)]
    stream = [[(p, c, stamp, motions[c].at(stamp * 1e-9)) for p, c in zip(ARM[:-1], ARM[1:])] for stamp in stamps]
    buffer = TfBuffer(history_s=0.5)
    stop = threading.Event()
    errors: list[BaseException] = []

    def publish():
        try:
            for message in stream:
                for parent, child, stamp, T in message:
                    _add(buffer, parent, child, stamp, T)
        except BaseException as exc:  # reported to the main thread
            errors.append(exc)
        finally:
            stop.set()

    thread = threading.Thread(target=publish)
    thread.start()
    checked = 0
    while not stop.is_set():
        edges = buffer.edges()
        if len(edges) < 6:
            continue
        stamp = max(0, min(e.newest_stamp_ns for e in edges) - 5_000_000) + 333
        found = buffer.lookup("base_link", "wrist_3_link", stamp, 0.005)
        if found.ok:
            checked += 1
            expected = np.eye(4)
            for child in ARM[1:]:
                expected = expected @ motions[child].at(stamp * 1e-9)
            np.testing.assert_allclose(found.T_world_tracked, expected, atol=EXACT)
    thread.join(timeout=60)
    assert not thread.is_alive() and not errors, errors
    assert checked > 0


def test_the_chain_wide_slerp_is_transforms_slerp():
    """The buffer interpolates all edges of a chain in one batch; it must be ``transforms.slerp`` row by row,
    including opposite hemispheres, tiny and near-pi angles, and the end points."""
    from camcal_ros.core.tf_buffer import _slerp_rows
    from camcal_ros.core.transforms import slerp

    rng = np.random.default_rng(15)
    q0 = rng.normal(size=(40, 4))
    q1 = q0 + rng.normal(scale=rng.choice([1e-9, 1e-3, 0.5, 3.0], size=(40, 1)), size=(40, 4))
    q1[::5] *= -1.0
    q0 /= np.linalg.norm(q0, axis=1, keepdims=True)
    q1 /= np.linalg.norm(q1, axis=1, keepdims=True)
    s = rng.uniform(0, 1, size=40)
    s[:3] = [0.0, 1.0, 0.5]
    batched = _slerp_rows(q0, q1, s)
    for k in range(40):
        np.testing.assert_allclose(batched[k], slerp(q0[k], q1[k], s[k]), atol=1e-14)


@pytest.mark.parametrize("tolerance", [float("nan"), -0.01, float("inf")])
def test_a_bad_tolerance_is_a_configuration_error_not_a_pass(tolerance):
    """NaN would make every bracket test pass: it must be refused, naming the parameter."""
    from camcal_ros.core.errors import InvalidInputError

    buffer = TfBuffer()
    _add(buffer, "a", "b", 0, np.eye(4))
    _add(buffer, "a", "b", 10**9, np.eye(4))
    with pytest.raises(InvalidInputError, match="pose_sync_tolerance_s"):
        buffer.lookup("a", "b", 5 * 10**8, tolerance)
