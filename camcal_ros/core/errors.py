"""The error family of the calibration library.

Every error a caller is expected to handle derives from :class:`CalibrationError`,
carries a message that says what is wrong *and what to do next*, and is raised
before any state is modified, so nothing collected is lost.
"""

from __future__ import annotations


class CalibrationError(Exception):
    """Base class of every error the calibration library raises on purpose."""


class InvalidInputError(CalibrationError, ValueError):
    """An argument has the wrong shape, type, or non-finite values."""


class InsufficientDataError(CalibrationError):
    """Too few views, points or correspondences for the requested problem."""


class DegenerateGeometryError(CalibrationError):
    """The data cannot determine the unknowns (coplanar points for DLT, parallel
    views, pure translation, ...). The message names the cause."""


class ConvergenceError(CalibrationError):
    """An iterative solver failed to reach a usable solution."""


class DetectionError(CalibrationError):
    """A target description or image cannot be used for detection."""


class ConfigurationError(CalibrationError, ValueError):
    """An invalid parameter or option combination (unknown pattern, model/fix
    mismatch, zero square size, ...)."""


class FileFormatError(CalibrationError):
    """A calibration file (YAML, JSON, recording) is malformed."""
