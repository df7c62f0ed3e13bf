"""Fuzzing the TF buffer: whatever /tf carries, insertion and lookup give typed results, never an exception.

A driver with a bug, a bag from another robot, a message cut in transit: the
buffer sits in the node's subscription callback, so an exception there would
take the node down with the user's session. Every transform either goes in
or comes back as a :class:`~camcal_ros.core.tf_buffer.TfInsert` with a
status and a message; every lookup is a :class:`TfLookup`.

Profiles: ``CAMCAL_FUZZ_PROFILE=ci`` (default) or ``long``; see ``fuzz_settings.py``.
"""

from __future__ import annotations

import math

import numpy as np
from fuzz_settings import fuzz
from hypothesis import given
from hypothesis import strategies as st

from camcal_ros.core.tf_buffer import TfBuffer, TfInsert, TfLookup, TfStatus

FRAMES = ["world", "base_link", "/base_link", "tool0", "a", "", "b", "c"]
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(-(2**70), 2**70),
    st.sampled_from([0.0, 1.0, -1.0, 0.5, 1e308, -0.0]),
    st.text(max_size=3),
    st.none(),
)
good_quaternion = (
    st.tuples(*(st.floats(-1, 1) for _ in range(4)))
    .filter(lambda q: sum(v * v for v in q) > 0.01)
    .map(lambda q: tuple(v / math.sqrt(sum(w * w for w in q)) for v in q))
)


@st.composite
def transforms(draw):
    """A TransformStamped dict: usually well formed, often with a broken field."""
    q = draw(good_quaternion)
    item = {
        "header": {
            "stamp": {"sec": draw(st.integers(-2, 5)), "nanosec": draw(st.integers(0, 999_999_999))},
            "frame_id": draw(st.sampled_from(FRAMES)),
        },
        "child_frame_id": draw(st.sampled_from(FRAMES)),
        "transform": {
            "translation": {"x": draw(st.floats(-2, 2)), "y": 0.0, "z": 0.1},
            "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]},
        },
    }
    damage = draw(st.integers(0, 6))
    if damage == 1:
        item["transform"]["rotation"][draw(st.sampled_from("xyzw"))] = draw(numbers)
    elif damage == 2:
        item["transform"]["translation"][draw(st.sampled_from("xyz"))] = draw(numbers)
    elif damage == 3:
        del item[draw(st.sampled_from(["header", "child_frame_id", "transform"]))]
    elif damage == 4:
        item["header"]["stamp"]["sec"] = draw(numbers)
    return item


@fuzz(300)
@given(
    st.lists(st.tuples(st.lists(transforms(), max_size=4), st.booleans()), max_size=12),
    st.lists(
        st.tuples(st.sampled_from(FRAMES), st.sampled_from(FRAMES), st.integers(-(2**40), 2**40), st.floats(-1, 1)),
        max_size=6,
    ),
)
def test_any_tf_stream_gives_typed_results(messages, lookups):
    buffer = TfBuffer(history_s=1.0, max_samples_per_edge=16)
    for transforms_, static in messages:
        problems = buffer.add_tf_message({"transforms": transforms_}, static=static)
        assert all(isinstance(p, TfInsert) and p.status is not TfStatus.OK and p.message for p in problems)
    for world, tracked, stamp, tolerance in lookups:
        found = buffer.lookup(world, tracked, stamp, abs(tolerance))
        assert isinstance(found, TfLookup)
        if found.ok:
            T = found.T_world_tracked
            assert T.shape == (4, 4) and np.all(np.isfinite(T))
            np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        else:
            assert found.T_world_tracked is None and found.message
    for edge in buffer.edges():
        assert edge.samples <= 16 + 2 or edge.static  # bounded (trimmed in chunks of an eighth)
