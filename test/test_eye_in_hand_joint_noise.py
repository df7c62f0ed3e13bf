"""Eye-in-hand under joint noise: does the reported sigma of ``T_camera_tracked`` cover its scatter?

Issue 13 suspected the wrist camera's sigma too small when the arm's error is
joint-angle noise (``camcal synth --joint-noise-deg``: one error per joint and
key pose, so the flange error is correlated between position and orientation)
while ``pose_noise: auto`` models isotropic, independent per-axis noise.

Measured (320x240, 16 key poses, seeds 1-8, ``camcal calibrate --pose-type tf
--camera-mount tracked``; seed 6 keeps 9 views and fails the view gate):

* 0.01 deg per joint (synth's default): RMS of error/sigma over the six
  components of ``T_camera_tracked`` 0.95, mean squared 6-dof Mahalanobis
  distance 5.96 (6 expected): sigma is right.
* 0.05 deg per joint (5x): RMS error/sigma 1.07 (per component 0.91-1.26), mean
  squared Mahalanobis 8.7 (one seed at 5.2): each component's sigma covers its
  scatter, the 6-dof region is somewhat small -- the correlations joint noise
  makes and the isotropic model misses. The intrinsics' errors do not grow
  with joint noise (seed 3's k1 and k2 at 2.6 and -2.4 sigma are the same at
  0.01 and 0.05 deg: the renderer's detector bias, test_cli_calibrate_bag).

This test keeps the per-component result at 5x the default joint noise on the
first four seeds: RMS of the 24 error/sigma at most 1.5 (for N(0, 1) values
the RMS of 24 has a standard deviation of about 0.14, so 1.5 is 3.5 of them
above 1), and each |error| / sigma at most 3.5.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_cli_calibrate_bag import run_cli

SEEDS = (1, 2, 3, 4)
JOINT_NOISE_DEG = 0.05
TF = ["--pose-type", "tf", "--world-frame", "world", "--tracked-frame", "tool0", "--camera-mount", "tracked"]


@pytest.fixture(scope="module")
def z_scores(tmp_path_factory) -> np.ndarray:
    directory = tmp_path_factory.mktemp("eye_in_hand_joint_noise")
    rows = []
    for seed in SEEDS:
        recording, report = directory / f"arm_{seed}.mcap", directory / f"report_{seed}.json"
        code, _, err = run_cli(
            "synth", "--output", recording, "--pose-type", "tf", "--camera-mount", "tracked", "--views", "16",
            "--seed", seed, "--resolution", "320x240", "--joint-noise-deg", JOINT_NOISE_DEG,
        )  # fmt: skip
        assert code == 0, err
        code, _, err = run_cli("calibrate", recording, *TF, "-o", directory / f"c_{seed}.yaml", "--report", report)
        assert code == 0, err
        components = json.loads(report.read_text())["truth_comparison"]["extrinsic"]["components"]
        assert {name.split(".")[0] for name in components} == {"T_camera_tracked"}
        rows.append([c["error"] / c["std"] for c in components.values()])
    return np.array(rows)  # (seeds, 6)


def test_the_wrist_camera_sigma_covers_its_scatter_under_joint_noise(z_scores):
    assert z_scores.shape == (len(SEEDS), 6)
    assert float(np.sqrt(np.mean(z_scores**2))) <= 1.5, z_scores.round(2)
    assert float(np.max(np.abs(z_scores))) <= 3.5, z_scores.round(2)
