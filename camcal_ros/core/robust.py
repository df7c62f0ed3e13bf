"""Robust losses for the bundle adjuster, applied per observed 2-D point.

With ``s = du^2 + dv^2`` the squared pixel residual of one point and ``c`` the
scale in pixels, the solver minimises ``1/2 sum rho(s)``:

``None``
    ``rho(s) = s`` (ordinary least squares).
``"huber"``
    ``rho(s) = s`` for ``s <= c^2``, else ``2 c sqrt(s) - c^2``: quadratic near
    zero, linear in the residual beyond ``c``.
``"cauchy"``
    ``rho(s) = c^2 log(1 + s / c^2)``: outliers' influence decays to zero.

Iteratively reweighted least squares uses ``w = rho'(s)`` as the weight of the
point's two rows (Triggs et al., "Bundle adjustment - a modern synthesis",
2000, section 4.3).
"""

from __future__ import annotations

import numpy as np

from .errors import ConfigurationError

ROBUST_LOSSES = (None, "huber", "cauchy")


def check_loss(loss, scale_px) -> None:
    """Raise ConfigurationError for an unknown loss or a bad scale."""
    if loss not in ROBUST_LOSSES:
        raise ConfigurationError(f"robust_loss must be one of {ROBUST_LOSSES}, got {loss!r}")
    if loss is not None and not (np.isfinite(scale_px) and scale_px > 0):
        raise ConfigurationError(f"robust_scale_px must be positive, got {scale_px!r}")


def rho(s: np.ndarray, loss: str | None, scale_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Loss value and derivative ``(rho(s), rho'(s))`` for squared residuals ``s``."""
    if loss is None:
        return s, np.ones_like(s)
    c2 = scale_px * scale_px
    if loss == "huber":
        root = np.sqrt(s)
        inside = s <= c2
        value = np.where(inside, s, 2.0 * scale_px * root - c2)
        weight = np.where(inside, 1.0, scale_px / np.maximum(root, 1e-300))
        return value, weight
    if loss == "cauchy":
        ratio = s / c2
        return c2 * np.log1p(ratio), 1.0 / (1.0 + ratio)
    raise ConfigurationError(f"unknown robust loss {loss!r}")
