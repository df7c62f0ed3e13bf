"""Camera intrinsics and lens-distortion parameters as frozen values.

Glossary
--------
Pixel coordinates ``(u, v)``: OpenCV's convention, ``(0, 0)`` is the centre of the
top-left pixel, ``u`` right, ``v`` down. Image sizes are ``(width, height)``.
Normalised coordinates ``(x, y) = (X/Z, Y/Z)`` of a point in the camera *optical*
frame (REP 103: z forward, x right, y down).

``K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``; the seed's form (1.40-1.42) is
``K = [[alpha, -alpha cot(theta), u0], [0, beta / sin(theta), v0], [0, 0, 1]]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigurationError, InvalidInputError

#: Distortion models by their ``sensor_msgs/CameraInfo`` names, with the
#: coefficient names in the order CameraInfo's ``D`` carries them.
DISTORTION_COEFFICIENTS: dict[str, tuple[str, ...]] = {
    "none": (),
    "plumb_bob": ("k1", "k2", "p1", "p2", "k3"),
    "rational_polynomial": ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
    "equidistant": ("k1", "k2", "k3", "k4"),
}

#: Names of the intrinsic parameters, in the order the solvers use them.
INTRINSIC_NAMES: tuple[str, ...] = ("fx", "fy", "cx", "cy", "skew")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics with skew, in pixels.

    Attributes
    ----------
    fx, fy : float
        Focal lengths in pixels (``fy`` includes the ``1/sin(theta)`` of skewed axes).
    cx, cy : float
        Principal point in pixels (OpenCV pixel-centre convention).
    skew : float
        ``K[0, 1]``; zero for square pixel axes.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    skew: float = 0.0

    def __post_init__(self) -> None:
        for name in INTRINSIC_NAMES:
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise InvalidInputError(f"Intrinsics.{name} must be finite, got {value!r}")
            object.__setattr__(self, name, value)

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def as_array(self) -> np.ndarray:
        """``(5,)`` array ``[fx, fy, cx, cy, skew]``."""
        return np.array([self.fx, self.fy, self.cx, self.cy, self.skew])

    @classmethod
    def from_K(cls, K: np.ndarray) -> Intrinsics:
        """Build from a 3x3 upper-triangular camera matrix (normalised so K[2,2] = 1)."""
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3):
            raise InvalidInputError(f"K must have shape (3, 3), got {K.shape}")
        if not np.all(np.isfinite(K)) or K[2, 2] == 0:
            raise InvalidInputError("K must be finite with K[2, 2] != 0")
        K = K / K[2, 2]
        return cls(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], skew=K[0, 1])

    @classmethod
    def from_array(cls, values) -> Intrinsics:
        """From ``[fx, fy, cx, cy]`` or ``[fx, fy, cx, cy, skew]``."""
        values = [float(v) for v in values]
        if len(values) not in (4, 5):
            raise InvalidInputError(f"expected 4 or 5 intrinsic values, got {len(values)}")
        return cls(*values)

    # Seed (1.40-1.42): alpha = k f, beta = l f, theta the angle between image axes.
    def to_seed(self) -> tuple[float, float, float, float, float]:
        """Return the seed's ``(alpha, beta, theta, u0, v0)``; theta in radians.

        From ``fx = alpha``, ``skew = -alpha cot(theta)``, ``fy = beta / sin(theta)``.
        """
        alpha = self.fx
        theta = math.atan2(alpha, -self.skew)  # cot(theta) = -skew / alpha
        beta = self.fy * math.sin(theta)
        return alpha, beta, theta, self.cx, self.cy

    @classmethod
    def from_seed(cls, alpha: float, beta: float, theta: float, u0: float, v0: float) -> Intrinsics:
        """Inverse of :meth:`to_seed` (seed eq. 1.42)."""
        return cls(
            fx=alpha,
            fy=beta / math.sin(theta),
            cx=u0,
            cy=v0,
            skew=-alpha * math.cos(theta) / math.sin(theta),
        )


@dataclass(frozen=True)
class Distortion:
    """Lens distortion, named as ``sensor_msgs/CameraInfo`` names it.

    Attributes
    ----------
    model : str
        ``"none"``, ``"plumb_bob"`` (k1 k2 p1 p2 k3), ``"rational_polynomial"``
        (k1 k2 p1 p2 k3 k4 k5 k6) or ``"equidistant"`` (fisheye k1..k4).
    coefficients : tuple of float
        In CameraInfo ``D`` order; length fixed by the model. A shorter
        sequence is zero-padded (``plumb_bob`` with 4 values means k3 = 0).
    """

    model: str = "none"
    coefficients: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        if self.model not in DISTORTION_COEFFICIENTS:
            raise ConfigurationError(
                f"unknown distortion model {self.model!r}; use one of {sorted(DISTORTION_COEFFICIENTS)}"
            )
        n = len(DISTORTION_COEFFICIENTS[self.model])
        coeffs = tuple(float(c) for c in np.asarray(self.coefficients, dtype=float).ravel())
        if len(coeffs) > n:
            # CameraInfo producers sometimes pad D (OpenCV returns 14 for rational);
            # accept trailing zeros only, never silently drop information.
            if any(c != 0.0 for c in coeffs[n:]):
                raise InvalidInputError(f"{self.model} takes {n} coefficients, got {len(coeffs)} with non-zero extras")
            coeffs = coeffs[:n]
        coeffs = coeffs + (0.0,) * (n - len(coeffs))
        if not all(math.isfinite(c) for c in coeffs):
            raise InvalidInputError(f"distortion coefficients must be finite, got {coeffs}")
        object.__setattr__(self, "coefficients", coeffs)

    @property
    def names(self) -> tuple[str, ...]:
        """Coefficient names in order, e.g. ``("k1", "k2", "p1", "p2", "k3")``."""
        return DISTORTION_COEFFICIENTS[self.model]

    def as_array(self) -> np.ndarray:
        """``(K,)`` coefficient array (K depends on the model)."""
        return np.array(self.coefficients, dtype=float)

    def as_dict(self) -> dict[str, float]:
        return dict(zip(self.names, self.coefficients))

    @classmethod
    def zeros(cls, model: str) -> Distortion:
        return cls(model, ())
