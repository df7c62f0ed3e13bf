"""RigSession: frames of several cameras paired into rig views, solved as one rig.

Detections are the exact projections of the synthetic rigs (camcal_ros.sim.rig)
plus seeded Gaussian noise of 0.2 px, fed to the session as a detector would
hand them over; what is checked is what a rig user relies on: frames within
rig_sync_tolerance_s become one view, frames beyond it are refused and
counted (never joined), the stamp spread is reported, and the joint solve
returns the true relative pose within its reported sigma.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from camcal_ros.core.config import SessionConfig
from camcal_ros.core.errors import ConfigurationError, InsufficientDataError
from camcal_ros.core.observations import View
from camcal_ros.core.rig_session import RigSession, camera_name_from_topic, pair_frames
from camcal_ros.core.transforms import matrix_to_rodrigues
from camcal_ros.sim import rig as simrig

MS = 1_000_000  # ns
#: The stillness and near-duplicate rules are for video; these detections are stills.
STILLS = {"min_sharpness": 0.0, "motion_window_s": 0.0, "min_view_difference": 0.0}


def _config(**kw) -> SessionConfig:
    params = {"mode": "planar", "selection": STILLS, "target": simrig.default_target().to_config(), **kw}
    return SessionConfig.from_params(params)


def _view(stamp_ns: int) -> View:
    pts = np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.0, 0.03, 0.0], [0.03, 0.03, 0.0]])
    return View(pts, np.array([[1.0, 1.0], [2.0, 1.0], [1.0, 2.0], [2.0, 2.0]]), np.arange(4), (640, 480), stamp_ns)


def test_pairing_joins_frames_within_the_tolerance_and_refuses_the_rest():
    # camera 1 runs 2 ms late for three instants, then 12 ms late (a free-running pair drifting)
    t0 = [0, 100 * MS, 200 * MS, 300 * MS, 400 * MS]
    t1 = [2 * MS, 102 * MS, 202 * MS, 312 * MS, 412 * MS]
    views = [[_view(t) for t in t0], [_view(t) for t in t1]]
    pairing = pair_frames([t0, t1], views, tolerance_ns=5 * MS)
    joint = [v for v in pairing.views if v[0] is not None and v[1] is not None]
    assert [(v[0].stamp_ns, v[1].stamp_ns) for v in joint] == list(zip(t0[:3], t1[:3]))
    assert pairing.refused == 2
    assert pairing.refused_max_s == pytest.approx(0.012)
    # the refused frames stay views of their own camera, never joined
    alone = [v for v in pairing.views if (v[0] is None) != (v[1] is None)]
    assert len(alone) == 4 and len(pairing.views) == 7
    assert pairing.spread_median_s == pytest.approx(0.002)
    assert pairing.spread_max_s == pytest.approx(0.012)
    assert pairing.n_frame_pairs == 5


def test_a_frame_without_the_target_is_still_that_instant():
    # camera 1 was offered a frame 1 ms after camera 0's view but did not detect the board:
    # camera 0's view is a single-camera view, not refused, and not paired with camera 1's next view
    t0 = [0, 33 * MS]
    frames1 = [1 * MS, 34 * MS]
    views = [[_view(0), _view(33 * MS)], [_view(34 * MS)]]
    pairing = pair_frames([t0, frames1], views, tolerance_ns=5 * MS)
    assert pairing.refused == 0
    assert [(v[0] is not None, v[1] is not None) for v in pairing.views] == [(True, False), (True, True)]


def test_three_cameras_join_into_one_view_per_instant():
    stamps = [[0, 50 * MS], [1 * MS, 51 * MS], [3 * MS, 49 * MS]]
    views = [[_view(t) for t in s] for s in stamps]
    pairing = pair_frames(stamps, views, tolerance_ns=5 * MS)
    assert len(pairing.views) == 2 and all(all(x is not None for x in v) for v in pairing.views)
    assert pairing.summary(["a", "b", "c"])["views_seen_by_all"] == 2


def test_camera_names_default_from_the_topic_namespace():
    assert camera_name_from_topic("/left/image_raw") == "left"
    assert camera_name_from_topic("/rig/cam1/image_raw/compressed") == "cam1"
    assert camera_name_from_topic("/front") == "front"


def test_bad_rigs_are_refused_with_the_reason():
    with pytest.raises(ConfigurationError, match="at least two cameras"):
        RigSession(_config(), ["left"])
    with pytest.raises(ConfigurationError, match="unique"):
        RigSession(_config(), ["left", "left"])
    with pytest.raises(ConfigurationError, match="2 image topics for 3"):
        RigSession(_config(), ["a", "b", "c"], ["/a/image_raw", "/b/image_raw"])
    with pytest.raises(ConfigurationError, match="rig_sync_tolerance_s"):
        _config(rig_sync_tolerance_s=0.0)


def _detection(points_3d, uv, size):
    return SimpleNamespace(object_points=points_3d, image_points=uv, ids=np.arange(len(uv)), image_size=size)


def _feed_stereo(rig: RigSession, n_views: int, seed: int, late_ns, noise_px: float = 0.2):
    rng = np.random.default_rng(seed)
    scene = simrig.stereo_rig()
    views = simrig.planar_observations(scene, n_views, rng, noise_px=noise_px)
    for i in range(n_views):
        stamp = 10**9 + i * 100 * MS
        for k, name in enumerate(scene.names):
            t = stamp + (late_ns(i) if k == 1 else 0)
            rig.note_frame(name, t)
            decision = rig.add_detection(
                name, _detection(views.object_points[k][i], views.image_points[k][i], (640, 480)), t
            )
            assert decision.accepted, decision.detail
    return scene


def test_planar_rig_session_recovers_the_baseline_within_its_sigma():
    rig = RigSession(_config(), ["left", "right"])
    # 18 synchronised instants, then 4 where the right camera is 20 ms late: refused
    scene = _feed_stereo(rig, 22, seed=3, late_ns=lambda i: 0 if i < 18 else 20 * MS)
    status = rig.status()
    assert status["rig"]["refused_views"] == 4
    assert status["rig"]["stamp_spread_max_s"] == pytest.approx(0.020)
    assert status["rig"]["views_per_pair"] == {"left+right": 18}
    assert status["cameras"]["right"]["views_accepted"] == 22
    assert any("refused" in a and "rig_sync_tolerance_s" in a for a in status["advice"])
    solved = rig.solve()
    result = solved.result
    assert result.camera_names == ("left", "right")
    assert len(solved.pairing.views) == 26  # 18 joint + 2 x 4 single-camera
    T, T_true = result.T_cam0_camk[1], scene.T_cam0_camk(1)
    std = result.relative_std[1]
    # 4.5 sigma per component: beyond it is a bug, not noise (p ~ 1e-5)
    assert np.all(np.abs(1e3 * (T[:3, 3] - T_true[:3, 3])) < 4.5 * np.array(std.translation_mm))
    rot = np.degrees(matrix_to_rodrigues(T[:3, :3] @ T_true[:3, :3].T))
    assert np.all(np.abs(rot) < 4.5 * np.array(std.rotation_deg))
    assert rig.check_gates(result) == []  # 0.2 px noise, 22 views: every camera and baseline gate passes
    assert any(a.startswith("views left and right both saw, in right's image") for a in status["advice"])


def test_baseline_gate_names_the_pair():
    rig = RigSession(_config(gates={"max_baseline_std_mm": 1e-6}), ["left", "right"])
    _feed_stereo(rig, 12, seed=5, late_ns=lambda i: 0)
    failed = rig.check_gates(rig.solve().result)
    assert any("baseline left->right" in f and "max_baseline_std_mm" in f for f in failed)


def test_a_camera_without_views_is_named():
    rig = RigSession(_config(), ["left", "right"])
    rng = np.random.default_rng(1)
    views = simrig.planar_observations(simrig.stereo_rig(), 3, rng)
    for i in range(3):
        rig.add_detection("left", _detection(views.object_points[0][i], views.image_points[0][i], (640, 480)), i * MS)
    with pytest.raises(InsufficientDataError, match="'right' has no views"):
        rig.solve()
    status = rig.status()
    assert "waiting for images of right" in status["message"]
    assert status["advice"][0].startswith("no view links right to left")
