"""camcal_ros.core: the pure calibration library (numpy, scipy, cv2; never rclpy).

Every public name below is importable as ``from camcal_ros.core import NAME``.
Submodules load lazily on first use, so importing the package is cheap and a
caller that needs only the camera model never pays for cv2's detector setup.

Glossary (see also :mod:`camcal_ros.core.intrinsics`):
    ``T_a_b``    4x4 rigid transform mapping points in frame ``b`` into frame ``a``,
                 so ``T_a_c = T_a_b @ T_b_c``.
    ``(u, v)``   pixel coordinates, (0, 0) the centre of the top-left pixel.
    RMS          per 2-D point (OpenCV's convention) unless a name says otherwise;
                 mrcal's per-coordinate figure is smaller by sqrt(2).
"""

from __future__ import annotations

import importlib

# public name -> submodule that defines it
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
    "target_from_config": "targets",
    "detect": "detection",
    "draw_detection": "detection",
    "Detection": "detection",
    # files
    "read_camera_yaml": "camera_yaml",
    "write_camera_yaml": "camera_yaml",
    "CameraCalibration": "camera_yaml",
    "atomic_write": "fileio",
    "CalibrationSession": "session",
    "SessionConfig": "config",
    "load_config": "config",
    "image_from_buffer": "image_encoding",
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
