"""Errors of a calibration against the ground truth of a synthetic recording.

The CLI acceptance tests judge "within the reported uncertainty" through
:func:`compare_with_truth`; ``camcal report`` draws its ``parameters`` table.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["compare_with_truth", "transform_error"]


def transform_error(result, name: str, T_est, T_true) -> dict:
    """Error of a transform estimate under the solver's left perturbation (see core.result).

    ``T_est = [exp([w]x) R_true, t_true + dt]``: ``w`` (rad) is the rotation
    vector of ``R_est R_true^T`` and ``dt = t_est - t_true`` (metres, in the
    destination frame); each component is also given in units of its sigma,
    and the whole 6-vector as a Mahalanobis distance when the covariance has it.
    """
    import numpy as np

    from ..core.transforms import invert_transform, matrix_to_rodrigues

    T_est = np.asarray(T_est, dtype=float)
    T_true = np.asarray(T_true, dtype=float)
    w = matrix_to_rodrigues(T_est[:3, :3] @ T_true[:3, :3].T)
    dt = T_est[:3, 3] - T_true[:3, 3]
    # where the frame's origin is in its parent: what a person measures with a tape
    position_error = invert_transform(T_est)[:3, 3] - invert_transform(T_true)[:3, 3]
    components = {}
    names = [f"{name}.{k}" for k in ("rx", "ry", "rz", "tx", "ty", "tz")]
    for key, value in zip(names, list(w) + list(dt)):
        std = result.std.get(key)
        components[key] = {
            "error": float(value),
            "std": None if std is None else float(std),
            "error_sigma": None if not std else float(value) / float(std),
        }
    mahalanobis = None
    indices = [result.parameter_names.index(n) for n in names if n in result.parameter_names]
    if len(indices) == 6:
        cov = np.asarray(result.covariance)[np.ix_(indices, indices)]
        delta = np.concatenate([w, dt])
        try:
            mahalanobis = float(math.sqrt(max(float(delta @ np.linalg.solve(cov, delta)), 0.0)))
        except np.linalg.LinAlgError:
            mahalanobis = None
    return {
        "rotation_error_deg": math.degrees(float(np.linalg.norm(w))),
        "translation_error_mm": 1e3 * float(np.linalg.norm(dt)),
        "position_error_mm": 1e3 * float(np.linalg.norm(position_error)),
        "components": components,
        "mahalanobis": mahalanobis,
    }


def compare_with_truth(result, truth: dict) -> dict:
    """Error of every estimated value against a ``camcal.ground_truth`` record.

    Parameters
    ----------
    result : CalibrationResult
    truth : dict
        ``fx fy cx cy skew`` (px), ``distortion_model``, ``D``, ``width``,
        ``height``, ``T_world_camera`` and ``T_tracked_target`` (4x4 nested lists).

    Returns
    -------
    dict
        ``parameters``: list of ``{name, estimate, truth, error, std,
        error_sigma}`` (``std`` None for a parameter held fixed);
        ``extrinsic`` (known-pose mode): ``T_camera_world`` error (see
        :func:`transform_error`; eye-in-hand: ``T_camera_tracked``);
        ``target_offset`` when ``T_tracked_target`` was estimated (eye-in-hand:
        ``T_world_target``); ``notes``: what could not be compared and why.
    """
    import numpy as np

    from ..core.transforms import invert_transform

    rows = []
    notes = []

    def row(name: str, estimate: float, true: float) -> None:
        std = result.std.get(name)
        error = float(estimate) - float(true)
        rows.append(
            {
                "name": name,
                "estimate": float(estimate),
                "truth": float(true),
                "error": error,
                "std": None if std is None else float(std),
                "error_sigma": None if not std else error / float(std),
            }
        )

    for name in ("fx", "fy", "cx", "cy", "skew"):
        if name in truth:
            row(name, getattr(result.intrinsics, name), truth[name])
    true_model = truth.get("distortion_model")
    if true_model == result.distortion.model:
        coefficients = list(truth.get("D") or [])
        coefficients += [0.0] * (len(result.distortion.coefficients) - len(coefficients))
        for name, estimate, true in zip(result.distortion.names, result.distortion.coefficients, coefficients):
            row(name, estimate, true)
    else:
        notes.append(f"distortion not compared: the truth is {true_model}, the calibration {result.distortion.model}")
    size = (truth.get("width"), truth.get("height"))
    if None not in size and tuple(size) != tuple(result.image_size):
        notes.append(f"image size {result.image_size} differs from the truth's {size}")

    out: dict[str, Any] = {"parameters": rows, "notes": notes}
    if result.T_camera_world is not None and "T_world_camera" in truth:
        T_camera_world_true = invert_transform(np.asarray(truth["T_world_camera"], dtype=float))
        out["extrinsic"] = transform_error(result, "T_camera_world", result.T_camera_world, T_camera_world_true)
    elif result.T_camera_tracked is not None and "T_camera_tracked" in truth:
        # eye-in-hand: the extrinsic is the camera on the tracked frame, the offset the target in the world
        T_true = np.asarray(truth["T_camera_tracked"], dtype=float)
        out["extrinsic"] = transform_error(result, "T_camera_tracked", result.T_camera_tracked, T_true)
        if result.T_world_target is not None and "T_world_target" in truth:
            T_true = np.asarray(truth["T_world_target"], dtype=float)
            out["target_offset"] = transform_error(result, "T_world_target", result.T_world_target, T_true)
    elif result.T_camera_world is None and result.T_camera_tracked is None:
        notes.append("extrinsic not compared: planar mode does not estimate where the camera is")
    if (
        result.T_tracked_target is not None
        and "T_tracked_target" in truth
        and any(n.startswith("T_tracked_target.") for n in result.parameter_names)
    ):
        out["target_offset"] = transform_error(
            result, "T_tracked_target", result.T_tracked_target, np.asarray(truth["T_tracked_target"], dtype=float)
        )
    return out
