"""Views are immutable and validated; observation sets keep sizes apart and survive a save/load."""

from __future__ import annotations

import io
import os

import numpy as np
import pytest

from camcal_ros.core import fileio
from camcal_ros.core.errors import FileFormatError, InvalidInputError
from camcal_ros.core.observations import ObservationSet, View


def _view(rng, n=54, size=(640, 480), stamp=0, pose=True) -> View:
    T = None
    if pose:
        T = np.eye(4)
        T[:3, 3] = rng.normal(size=3)
    return View(
        object_points=np.column_stack([rng.uniform(0, 0.2, size=(n, 2)), np.zeros(n)]),
        image_points=rng.uniform(0, 640, size=(n, 2)) + rng.normal(size=(n, 2)) * 1e-7,
        ids=np.arange(n),
        image_size=size,
        stamp_ns=stamp,
        T_world_tracked=T,
        sharpness=float(rng.uniform(0.3, 1.0)),
        world_frame="world" if pose else "",
    )


def test_view_arrays_are_read_only_copies():
    rng = np.random.default_rng(0)
    points = rng.uniform(0, 640, size=(10, 2))
    view = View(np.zeros((10, 3)), points, np.arange(10), (640, 480), 5)
    points[0, 0] = -1.0  # caller's array changes; the view must not
    assert view.image_points[0, 0] != -1.0
    with pytest.raises(ValueError):
        view.image_points[0, 0] = 3.0
    assert view.image_points.dtype == np.float64 and view.ids.dtype == np.int64


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        (dict(object_points=np.zeros((5, 2))), "object_points"),
        (dict(image_points=np.zeros((4, 2))), "image_points"),
        (dict(ids=np.arange(4)), "ids"),
        (dict(ids=np.linspace(0, 1, 5)), "ids"),
        (dict(image_points=np.full((5, 2), np.nan)), "finite"),
        (dict(image_size=(0, 480)), "image_size"),
        (dict(T_world_tracked=np.full((4, 4), np.inf)), "T_world_tracked"),
    ],
)
def test_view_validation(kwargs, fragment):
    args = dict(object_points=np.zeros((5, 3)), image_points=np.zeros((5, 2)), ids=np.arange(5),
                image_size=(640, 480), stamp_ns=0)
    args.update(kwargs)
    with pytest.raises(InvalidInputError, match=fragment):
        View(**args)


def test_views_are_grouped_by_image_size():
    rng = np.random.default_rng(1)
    obs = ObservationSet()
    for k in range(3):
        obs.append(_view(rng, size=(640, 480), stamp=k))
    for k in range(2):
        obs.append(_view(rng, size=(1280, 720), stamp=10 + k))
    obs.append(_view(rng, size=(640, 480), stamp=20))
    assert obs.image_sizes() == {(640, 480): 4, (1280, 720): 2}
    assert [v.stamp_ns for v in obs.views_for_size((1280, 720))] == [10, 11]
    assert [v.stamp_ns for v in obs.views_for_size([640, 480])] == [0, 1, 2, 20]
    assert obs.views_for_size((320, 240)) == ()


def test_snapshot_is_independent():
    rng = np.random.default_rng(2)
    obs = ObservationSet([_view(rng)], metadata={"mode": "planar"})
    snap = obs.snapshot()
    obs.append(_view(rng))
    obs.metadata["mode"] = "changed"
    assert len(snap) == 1 and snap.metadata == {"mode": "planar"}


def test_save_load_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(3)
    obs = ObservationSet(metadata={"target": {"pattern": "chessboard", "cols": 9}, "mode": "known_pose"})
    for k in range(20):
        obs.append(_view(rng, n=int(rng.integers(6, 60)), stamp=k * 33_333_333 + 2**40, pose=bool(k % 3)))
    obs.append(_view(rng, size=(1280, 720), stamp=2**62))
    path = tmp_path / "observations.npz"
    obs.save(path)
    back = ObservationSet.load(path)
    assert back.metadata == obs.metadata
    assert len(back) == len(obs)
    for a, b in zip(obs, back):
        np.testing.assert_array_equal(a.object_points, b.object_points)
        np.testing.assert_array_equal(a.image_points, b.image_points)  # full float64 precision
        np.testing.assert_array_equal(a.ids, b.ids)
        assert (a.image_size, a.stamp_ns, a.world_frame) == (b.image_size, b.stamp_ns, b.world_frame)
        assert a.sharpness == b.sharpness
        if a.T_world_tracked is None:
            assert b.T_world_tracked is None
        else:
            np.testing.assert_array_equal(a.T_world_tracked, b.T_world_tracked)


def test_empty_set_round_trips(tmp_path):
    path = tmp_path / "empty.npz"
    ObservationSet().save(path)
    assert len(ObservationSet.load(path)) == 0


def test_a_view_costs_about_a_kilobyte():
    # 200 views of a 9x6 board must fit comfortably in memory and on disk
    rng = np.random.default_rng(4)
    obs = ObservationSet([_view(rng, n=54, stamp=k) for k in range(200)])
    assert len(obs.to_npz_bytes()) / 200 < 2500  # bytes per view (54 points x 6 float64 + ids + pose)


def test_failed_save_keeps_previous_file(tmp_path, monkeypatch):
    rng = np.random.default_rng(5)
    path = tmp_path / "observations.npz"
    ObservationSet([_view(rng)]).save(path)

    def fail(fd, payload):
        os.write(fd, payload[:100])
        raise OSError("disk full")

    monkeypatch.setattr(fileio, "_write_all", fail)
    with pytest.raises(OSError):
        ObservationSet([_view(rng), _view(rng)]).save(path)
    assert len(ObservationSet.load(path)) == 1


def test_malformed_files_raise_file_format_error(tmp_path):
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"definitely not a zip file")
    with pytest.raises(FileFormatError, match="garbage.npz"):
        ObservationSet.load(garbage)

    partial = tmp_path / "partial.npz"
    buffer = io.BytesIO()
    np.savez(buffer, counts=np.array([3]))
    partial.write_bytes(buffer.getvalue())
    with pytest.raises(FileFormatError, match="missing arrays"):
        ObservationSet.load(partial)

    rng = np.random.default_rng(6)
    data = dict(np.load(io.BytesIO(ObservationSet([_view(rng)]).to_npz_bytes())))
    data["format_version"] = np.array(99)
    future = tmp_path / "future.npz"
    buffer = io.BytesIO()
    np.savez(buffer, **data)
    future.write_bytes(buffer.getvalue())
    with pytest.raises(FileFormatError, match="version 99"):
        ObservationSet.load(future)

    data["format_version"] = np.array(1)
    data["image_points"] = data["image_points"][:-1]
    short = tmp_path / "short.npz"
    buffer = io.BytesIO()
    np.savez(buffer, **data)
    short.write_bytes(buffer.getvalue())
    with pytest.raises(FileFormatError, match="image_points"):
        ObservationSet.load(short)
