"""camcal_ros.core: the pure calibration library (numpy, scipy, cv2; never rclpy).

Every public name below is importable as ``from camcal_ros.core import NAME``.
Type checkers and IDEs see them through the ``TYPE_CHECKING`` imports; at run
time submodules load lazily on first use, so importing the package is cheap
(no scipy, no cv2) and a caller that needs only the camera model never pays for
cv2's detector setup.

Glossary (see also :mod:`camcal_ros.core.intrinsics`):
    ``T_a_b``    4x4 rigid transform mapping points in frame ``b`` into frame ``a``,
                 so ``T_a_c = T_a_b @ T_b_c``.
    ``(u, v)``   pixel coordinates, (0, 0) the centre of the top-left pixel.
    RMS          per 2-D point (OpenCV's convention) unless a name says otherwise;
                 mrcal's per-coordinate figure is smaller by sqrt(2).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # what IDEs and type checkers see; at run time the same names load lazily
    from .calibrate import calibrate_known_poses as calibrate_known_poses
    from .calibrate import calibrate_planar as calibrate_planar
    from .camera_yaml import CameraCalibration as CameraCalibration
    from .camera_yaml import read_camera_yaml as read_camera_yaml
    from .camera_yaml import read_camera_yaml_with_warnings as read_camera_yaml_with_warnings
    from .camera_yaml import write_camera_yaml as write_camera_yaml
    from .config import SessionConfig as SessionConfig
    from .config import load_config as load_config
    from .deployed_calibration import DeployedCalibration as DeployedCalibration
    from .detection import Detection as Detection
    from .detection import DetectorPaths as DetectorPaths
    from .detection import detect as detect
    from .detection import draw_detection as draw_detection
    from .dlt import decompose_projection_matrix as decompose_projection_matrix
    from .dlt import estimate_projection_matrix as estimate_projection_matrix
    from .dlt import rq_decomposition as rq_decomposition
    from .drift_check import DriftCheckResult as DriftCheckResult
    from .drift_check import check_drift as check_drift
    from .drift_check import check_views as check_views
    from .errors import CalibrationError as CalibrationError
    from .errors import ConfigurationError as ConfigurationError
    from .errors import ConvergenceError as ConvergenceError
    from .errors import DegenerateGeometryError as DegenerateGeometryError
    from .errors import DetectionError as DetectionError
    from .errors import FileFormatError as FileFormatError
    from .errors import InsufficientDataError as InsufficientDataError
    from .errors import InvalidInputError as InvalidInputError
    from .fileio import (
        atomic_write as atomic_write,
    )
    from .image_encoding import UnsupportedEncodingError as UnsupportedEncodingError
    from .image_encoding import (
        image_from_buffer as image_from_buffer,
    )
    from .intrinsics import DISTORTION_COEFFICIENTS as DISTORTION_COEFFICIENTS
    from .intrinsics import Distortion as Distortion
    from .intrinsics import Intrinsics as Intrinsics
    from .linalg import fit_line_tls as fit_line_tls
    from .linalg import solve_homogeneous_least_squares as solve_homogeneous_least_squares
    from .linalg import solve_linear_least_squares as solve_linear_least_squares
    from .optimize import OptimizeResult as OptimizeResult
    from .optimize import gauss_newton as gauss_newton
    from .optimize import levenberg_marquardt as levenberg_marquardt
    from .optimize import newton_least_squares as newton_least_squares
    from .optimize import newton_system as newton_system
    from .pose_checks import check_poses as check_poses
    from .pose_checks import check_poses_against_views as check_poses_against_views
    from .pose_table import read_pose_table as read_pose_table
    from .pose_validation import (
        pose_to_transform as pose_to_transform,
    )
    from .projection import ProjectionJacobians as ProjectionJacobians
    from .projection import distort_normalized as distort_normalized
    from .projection import project as project
    from .projection import project_affine as project_affine
    from .projection import project_orthographic as project_orthographic
    from .projection import project_points as project_points
    from .projection import project_weak_perspective as project_weak_perspective
    from .projection import undistort_points as undistort_points
    from .radial import (
        calibrate_radial_alignment as calibrate_radial_alignment,
    )
    from .result import (
        CalibrationResult as CalibrationResult,
    )
    from .rig import RigCalibrationResult as RigCalibrationResult
    from .rig import calibrate_rig_known_poses as calibrate_rig_known_poses
    from .rig import calibrate_rig_planar as calibrate_rig_planar
    from .session import (
        CalibrationSession as CalibrationSession,
    )
    from .stereo import stereo_rectify as stereo_rectify
    from .targets import Charuco as Charuco
    from .targets import Chessboard as Chessboard
    from .targets import CircleGrid as CircleGrid
    from .targets import MarkedCircleGrid as MarkedCircleGrid
    from .targets import target_from_config as target_from_config
    from .tf_buffer import TfBuffer as TfBuffer
    from .tf_buffer import TfLookupError as TfLookupError
    from .tf_buffer import TfStatus as TfStatus
    from .transforms import compose as compose
    from .transforms import interpolate_transform as interpolate_transform
    from .transforms import invert_transform as invert_transform
    from .transforms import make_transform as make_transform
    from .transforms import matrix_to_quaternion as matrix_to_quaternion
    from .transforms import matrix_to_rodrigues as matrix_to_rodrigues
    from .transforms import quaternion_to_matrix as quaternion_to_matrix
    from .transforms import rodrigues_to_matrix as rodrigues_to_matrix
    from .transforms import rodrigues_to_matrix_with_jacobian as rodrigues_to_matrix_with_jacobian
    from .transforms import rotate_points_with_jacobian as rotate_points_with_jacobian
    from .transforms import slerp as slerp
    from .transforms import transform_points as transform_points
    from .tsai import TsaiResult as TsaiResult
    from .tsai import tsai_calibrate as tsai_calibrate
    from .zhang import estimate_homography as estimate_homography
    from .zhang import zhang_initialize as zhang_initialize

# Public name -> submodule that defines it: the run-time twin of the block above
# (test_core_api.py keeps the two equal). Importing every submodule eagerly costs
# about 1 s (scipy, cv2); `from camcal_ros.core.errors import ...` must not.
_EXPORTS: dict[str, str] = {
    # errors
    "CalibrationError": "errors",
    "InvalidInputError": "errors",
    "InsufficientDataError": "errors",
    "DegenerateGeometryError": "errors",
    "ConvergenceError": "errors",
    "DetectionError": "errors",
    "ConfigurationError": "errors",
    "FileFormatError": "errors",
    # camera model
    "Intrinsics": "intrinsics",
    "Distortion": "intrinsics",
    "DISTORTION_COEFFICIENTS": "intrinsics",
    "project": "projection",
    "project_points": "projection",
    "distort_normalized": "projection",
    "undistort_points": "projection",
    "project_weak_perspective": "projection",
    "project_orthographic": "projection",
    "project_affine": "projection",
    "ProjectionJacobians": "projection",
    # rigid transforms
    "rodrigues_to_matrix": "transforms",
    "matrix_to_rodrigues": "transforms",
    "quaternion_to_matrix": "transforms",
    "matrix_to_quaternion": "transforms",
    "make_transform": "transforms",
    "invert_transform": "transforms",
    "compose": "transforms",
    "transform_points": "transforms",
    "rodrigues_to_matrix_with_jacobian": "transforms",
    "rotate_points_with_jacobian": "transforms",
    "slerp": "transforms",
    "interpolate_transform": "transforms",
    "pose_to_transform": "pose_validation",
    # the seed's solvers
    "solve_linear_least_squares": "linalg",
    "solve_homogeneous_least_squares": "linalg",
    "fit_line_tls": "linalg",
    "estimate_projection_matrix": "dlt",
    "decompose_projection_matrix": "dlt",
    "rq_decomposition": "dlt",
    "calibrate_radial_alignment": "radial",
    "tsai_calibrate": "tsai",
    "TsaiResult": "tsai",
    "gauss_newton": "optimize",
    "levenberg_marquardt": "optimize",
    "newton_system": "optimize",
    "newton_least_squares": "optimize",
    "OptimizeResult": "optimize",
    # calibration problems
    "CalibrationResult": "result",
    "calibrate_planar": "calibrate",
    "calibrate_known_poses": "calibrate",
    "estimate_homography": "zhang",
    "zhang_initialize": "zhang",
    # targets and detection
    "Chessboard": "targets",
    "Charuco": "targets",
    "CircleGrid": "targets",
    "MarkedCircleGrid": "targets",
    "target_from_config": "targets",
    "detect": "detection",
    "draw_detection": "detection",
    "Detection": "detection",
    "DetectorPaths": "detection",
    # files
    "read_camera_yaml": "camera_yaml",
    "read_camera_yaml_with_warnings": "camera_yaml",
    "write_camera_yaml": "camera_yaml",
    "CameraCalibration": "camera_yaml",
    "atomic_write": "fileio",
    "CalibrationSession": "session",
    "SessionConfig": "config",
    "load_config": "config",
    "image_from_buffer": "image_encoding",
    "UnsupportedEncodingError": "image_encoding",
    # robot poses: TF tree, pose tables, checks before solving
    "TfBuffer": "tf_buffer",
    "TfStatus": "tf_buffer",
    "TfLookupError": "tf_buffer",
    "read_pose_table": "pose_table",
    "check_poses": "pose_checks",
    "check_poses_against_views": "pose_checks",
    # camera rigs
    "calibrate_rig_planar": "rig",
    "calibrate_rig_known_poses": "rig",
    "RigCalibrationResult": "rig",
    "stereo_rectify": "stereo",
    # is the deployed calibration still good?
    "DeployedCalibration": "deployed_calibration",
    "DriftCheckResult": "drift_check",
    "check_drift": "drift_check",
    "check_views": "drift_check",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    try:
        module_name = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'camcal_ros.core' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f".{module_name}", __name__), name)
    globals()[name] = value  # cache: later lookups bypass __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
