"""Rigid transforms: rotation parameterisations, 4x4 poses, interpolation.

Glossary
--------
``T_a_b``
    4x4 homogeneous rigid transform mapping points in frame ``b`` into frame
    ``a``: ``P_a = R_a_b P_b + t_a_b`` (seed eqs. 1.23, 1.26, with
    ``R_a_b = ^a_b R`` and ``t_a_b = ^a O_b``), so ``T_a_c = T_a_b @ T_b_c``.
``rvec``
    Rodrigues (axis-angle) vector ``theta * axis``, radians, as ``cv2.Rodrigues``.
``q``
    Unit quaternion ``(x, y, z, w)``, the order ``geometry_msgs/Quaternion``
    carries. ``q`` and ``-q`` are the same rotation; functions returning one
    pick ``w >= 0``.

Rotation matrices form a group that does not commute (seed 1.2.2); the inverse
of a rotation is its transpose (seed eq. 1.21), which is what
:func:`invert_transform` uses.

Functions taking a single item (``(3,)``, ``(4,)``, ``(3, 3)``, ``(4, 4)``)
also take a batch with one leading axis (``(V, 3)``, ...) where noted.
"""

from __future__ import annotations

import numpy as np

from .errors import InvalidInputError

__all__ = [
    "rodrigues_to_matrix",
    "rodrigues_to_matrix_with_jacobian",
    "rotate_points_with_jacobian",
    "matrix_to_rodrigues",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "make_transform",
    "invert_transform",
    "compose",
    "transform_points",
    "slerp",
    "interpolate_transform",
]

#: Largest deviation of ``R^T R`` from identity accepted as a rotation matrix.
ROTATION_TOLERANCE = 1e-6


# ---------------------------------------------------------------------------
# input checks


def _as_array(value, shape: tuple, name: str, batch: bool = True) -> tuple[np.ndarray, bool]:
    """``value`` as float array of ``shape`` or ``(V, *shape)``; returns (array with a
    leading batch axis, whether the input was batched)."""
    array = np.asarray(value, dtype=float)
    if array.shape == shape:
        batched = False
        array = array[np.newaxis]
    elif batch and array.ndim == len(shape) + 1 and array.shape[1:] == shape:
        batched = True
    else:
        allowed = f"{shape}" + (f" or (V, {', '.join(map(str, shape))})" if batch else "")
        raise InvalidInputError(f"{name} must have shape {allowed}, got {array.shape}")
    if not np.isfinite(array).all():
        raise InvalidInputError(f"{name} contains NaN or infinite values")
    return array, batched


def _check_rotation(R: np.ndarray, name: str) -> None:
    """Raise unless every ``R[i]`` of a (V, 3, 3) stack is a proper rotation."""
    RtR = np.matmul(np.swapaxes(R, -1, -2), R)
    deviation = np.abs(RtR - np.eye(3)).max() if R.size else 0.0
    if deviation > ROTATION_TOLERANCE or (R.size and np.linalg.det(R).min() <= 0):
        raise InvalidInputError(
            f"{name} is not a rotation matrix (|R^T R - I| = {deviation:.2g}, "
            f"det > 0 required); orthonormalise it first, e.g. U @ Vt of its SVD"
        )


def _check_transform(T: np.ndarray, name: str) -> None:
    bottom = T[:, 3, :]
    if np.abs(bottom - np.array([0.0, 0.0, 0.0, 1.0])).max() > 1e-12:
        raise InvalidInputError(f"{name} must have bottom row [0, 0, 0, 1], got {bottom[0].tolist()}")
    _check_rotation(T[:, :3, :3], f"the rotation block of {name}")


def _skew(v: np.ndarray) -> np.ndarray:
    """(V, 3) -> (V, 3, 3) cross-product matrices ``[v]x``."""
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1] = -v[..., 2]
    S[..., 0, 2] = v[..., 1]
    S[..., 1, 0] = v[..., 2]
    S[..., 1, 2] = -v[..., 0]
    S[..., 2, 0] = -v[..., 1]
    S[..., 2, 1] = v[..., 0]
    return S


# ---------------------------------------------------------------------------
# Rodrigues vectors


def _rodrigues_coefficients(theta: np.ndarray):
    """``a = sin(t)/t`` and ``b = (1 - cos(t))/t^2``, exact at ``t = 0``."""
    a = np.sinc(theta / np.pi)  # numpy's sinc is sin(pi x)/(pi x), smooth at 0
    half = np.sinc(theta / (2.0 * np.pi))
    b = 0.5 * half * half  # (1 - cos t)/t^2 = 2 sin^2(t/2)/t^2, no cancellation
    return a, b


def _rodrigues_derivative_coefficients(theta: np.ndarray, a: np.ndarray, b: np.ndarray):
    """``c = (da/dt)/t = (cos t - a)/t^2`` and ``d = (db/dt)/t = (a - 2b)/t^2``.

    Both differences cancel for small ``t``: below 0.1 rad use their Taylor
    series, whose first omitted terms are < 2e-17 there.
    """
    t2 = theta * theta
    small = theta < 0.1
    c = np.empty_like(theta)
    d = np.empty_like(theta)
    ts = t2[small]
    c[small] = -1.0 / 3.0 + ts * (1.0 / 30.0 + ts * (-1.0 / 840.0 + ts / 45360.0))
    d[small] = -1.0 / 12.0 + ts * (1.0 / 180.0 + ts * (-1.0 / 6720.0 + ts / 453600.0))
    big = ~small
    tb = t2[big]
    c[big] = (np.cos(theta[big]) - a[big]) / tb
    d[big] = (a[big] - 2.0 * b[big]) / tb
    return c, d


def _rodrigues(r: np.ndarray, with_jacobian: bool):
    # R = cos(t) I + a [r]x + b r r^T   (Rodrigues' formula with r = t * axis)
    theta = np.sqrt(np.einsum("vi,vi->v", r, r))
    a, b = _rodrigues_coefficients(theta)
    cos_t = np.cos(theta)
    R = b[:, None, None] * (r[:, :, None] * r[:, None, :])
    R += a[:, None, None] * _skew(r)
    R[:, [0, 1, 2], [0, 1, 2]] += cos_t[:, None]
    if not with_jacobian:
        return R, None
    # dR/dr_k = -a r_k I + c r_k [r]x + a [e_k]x + d r_k r r^T + b (e_k r^T + r e_k^T),
    # using d(cos t)/dr_k = -a r_k, da/dr_k = c r_k, db/dr_k = d r_k.
    c, d = _rodrigues_derivative_coefficients(theta, a, b)
    rrT = r[:, :, None] * r[:, None, :]
    base = c[:, None, None] * _skew(r) + d[:, None, None] * rrT  # (V, 3, 3)
    base[:, [0, 1, 2], [0, 1, 2]] -= a[:, None]
    dR = base[:, :, :, None] * r[:, None, None, :]  # (V, 3, 3, 3): [..., i, j, k]
    eye = np.eye(3)
    # a [e_k]x: [e_k]x[i, j] = -epsilon_{ijk}
    for k in range(3):
        e_k = eye[k]
        dR[:, :, :, k] += a[:, None, None] * _skew(e_k[None])[0]
        outer = e_k[None, :, None] * r[:, None, :] + r[:, :, None] * e_k[None, None, :]
        dR[:, :, :, k] += b[:, None, None] * outer
    return R, dR


def rodrigues_to_matrix(rvec) -> np.ndarray:
    """Rotation matrix of a Rodrigues vector (as ``cv2.Rodrigues``).

    Parameters
    ----------
    rvec : array_like, shape (3,) or (V, 3)
        ``theta * axis``, radians.

    Returns
    -------
    R : ndarray, shape (3, 3) or (V, 3, 3)

    Notes
    -----
    Exact to rounding for every angle, including ``rvec = 0`` (the
    ``sin(t)/t`` and ``(1 - cos t)/t^2`` factors are evaluated without
    cancellation).
    """
    r, batched = _as_array(rvec, (3,), "rvec")
    R, _ = _rodrigues(r, False)
    return R if batched else R[0]


def rodrigues_to_matrix_with_jacobian(rvec) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrix of a Rodrigues vector and its derivative.

    Parameters
    ----------
    rvec : array_like, shape (3,) or (V, 3)

    Returns
    -------
    R : ndarray, shape (3, 3) or (V, 3, 3)
    dR_drvec : ndarray, shape (3, 3, 3) or (V, 3, 3, 3)
        ``dR_drvec[..., i, j, k] = d R[i, j] / d rvec[k]``. Smooth through
        ``rvec = 0`` (where it is ``d R / d r_k = [e_k]x``).

    Notes
    -----
    ``d(R p)/d rvec`` for points ``p`` (N, 3) is
    ``np.einsum("ijk,nj->nik", dR_drvec, p)``; :func:`rotate_points_with_jacobian`
    computes it with one matrix product.
    """
    r, batched = _as_array(rvec, (3,), "rvec")
    R, dR = _rodrigues(r, True)
    return (R, dR) if batched else (R[0], dR[0])


def rotate_points_with_jacobian(rvec, points) -> tuple[np.ndarray, np.ndarray]:
    """Rotate points by a Rodrigues vector, with the derivative w.r.t. the vector.

    The pose jacobian a bundle adjuster needs: with
    ``P_camera = R(rvec) P_target + t``, ``d P_camera / d t = I`` and
    ``d P_camera / d rvec`` is returned here.

    Parameters
    ----------
    rvec : array_like, shape (3,) or (V, 3)
    points : array_like, shape (N, 3) or (V, N, 3)
        One point set per rotation when batched.

    Returns
    -------
    rotated : ndarray, shape (N, 3) or (V, N, 3)
        ``R(rvec) p``.
    d_rvec : ndarray, shape (N, 3, 3) or (V, N, 3, 3)
        ``d_rvec[..., n, i, k] = d rotated[n, i] / d rvec[k]``.
    """
    r, batched = _as_array(rvec, (3,), "rvec")
    p = np.asarray(points, dtype=float)
    expected_ndim = 3 if batched else 2
    if p.ndim != expected_ndim or p.shape[-1] != 3 or (batched and p.shape[0] != r.shape[0]):
        want = f"({r.shape[0]}, N, 3)" if batched else "(N, 3)"
        raise InvalidInputError(f"points must have shape {want} for this rvec, got {p.shape}")
    if not np.isfinite(p).all():
        raise InvalidInputError("points contains NaN or infinite values")
    if not batched:
        p = p[np.newaxis]
    R, dR = _rodrigues(r, True)
    rotated = np.matmul(p, np.swapaxes(R, -1, -2))
    # d_rvec[v, n, i, k] = sum_j dR[v, i, j, k] p[v, n, j]: one (N,3) @ (3, 9) product
    M = np.swapaxes(dR, 1, 2).reshape(r.shape[0], 3, 9)  # [v, j, (i, k)]
    d_rvec = np.matmul(p, M).reshape(p.shape[0], p.shape[1], 3, 3)
    return (rotated, d_rvec) if batched else (rotated[0], d_rvec[0])


def matrix_to_rodrigues(R) -> np.ndarray:
    """Rodrigues vector of a rotation matrix (as ``cv2.Rodrigues``).

    Parameters
    ----------
    R : array_like, shape (3, 3) or (V, 3, 3)
        Proper rotation(s); ``|R^T R - I| <= 1e-6`` is required.

    Returns
    -------
    rvec : ndarray, shape (3,) or (V, 3)
        Angle in ``[0, pi]``. At exactly ``pi``, ``rvec`` and ``-rvec`` are the
        same rotation and either may be returned.

    Notes
    -----
    Goes through the quaternion (Shepperd's method), then
    ``theta = 2 atan2(|v|, w)``: accurate near 0 (no ``arccos`` of ~1) and
    near ``pi`` (no division by ``sin(theta) ~ 0``), unlike the trace formula.
    """
    Rs, batched = _as_array(R, (3, 3), "R")
    _check_rotation(Rs, "R")
    q = _matrix_to_quaternion(Rs)
    v = q[:, :3]
    w = q[:, 3]
    n = np.sqrt(np.einsum("vi,vi->v", v, v))
    factor = np.full_like(n, 2.0)  # theta / |v| -> 2 / w = 2 as |v| -> 0
    nonzero = n > 0.0
    np.divide(2.0 * np.arctan2(n, w), n, out=factor, where=nonzero)
    rvec = v * factor[:, None]
    return rvec if batched else rvec[0]


# ---------------------------------------------------------------------------
# quaternions (x, y, z, w)


def _normalised_quaternions(q, name: str) -> tuple[np.ndarray, bool]:
    qs, batched = _as_array(q, (4,), name)
    norm = np.sqrt(np.einsum("vi,vi->v", qs, qs))
    if (norm < 1e-12).any():
        raise InvalidInputError(
            f"{name} has (near) zero norm; a rotation quaternion (x, y, z, w) needs |q| > 0, "
            f"e.g. (0, 0, 0, 1) for no rotation"
        )
    return qs / norm[:, None], batched


def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a quaternion ``(x, y, z, w)`` (geometry_msgs order).

    Parameters
    ----------
    q : array_like, shape (4,) or (V, 4)
        Normalised here; a zero (norm < 1e-12) or non-finite ``q`` raises
        :class:`InvalidInputError`.

    Returns
    -------
    R : ndarray, shape (3, 3) or (V, 3, 3)
    """
    qs, batched = _normalised_quaternions(q, "q")
    x, y, z, w = qs.T
    R = np.empty((qs.shape[0], 3, 3))
    R[:, 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[:, 0, 1] = 2.0 * (x * y - z * w)
    R[:, 0, 2] = 2.0 * (x * z + y * w)
    R[:, 1, 0] = 2.0 * (x * y + z * w)
    R[:, 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[:, 1, 2] = 2.0 * (y * z - x * w)
    R[:, 2, 0] = 2.0 * (x * z - y * w)
    R[:, 2, 1] = 2.0 * (y * z + x * w)
    R[:, 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return R if batched else R[0]


def _matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(V, 3, 3) rotations -> (V, 4) unit quaternions (x, y, z, w), w >= 0.

    Shepperd's method: solve from whichever of ``w, x, y, z`` is largest, so
    the square root and the division are always well conditioned.
    """
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    trace = m00 + m11 + m22
    d21 = R[:, 2, 1] - R[:, 1, 2]
    d02 = R[:, 0, 2] - R[:, 2, 0]
    d10 = R[:, 1, 0] - R[:, 0, 1]
    s01 = R[:, 0, 1] + R[:, 1, 0]
    s02 = R[:, 0, 2] + R[:, 2, 0]
    s12 = R[:, 1, 2] + R[:, 2, 1]
    # per pivot component (index into x, y, z, w): 4 p^2 and the numerators of
    # the other three components, each divided by 4 p.
    cases = (
        (3, 1.0 + trace, {0: d21, 1: d02, 2: d10}),
        (0, 1.0 + m00 - m11 - m22, {1: s01, 2: s02, 3: d21}),
        (1, 1.0 - m00 + m11 - m22, {0: s01, 2: s12, 3: d02}),
        (2, 1.0 - m00 - m11 + m22, {0: s02, 1: s12, 3: d10}),
    )
    choice = np.argmax(np.stack([trace, m00, m11, m22], axis=1), axis=1)
    q = np.empty((R.shape[0], 4))
    for case, (pivot, four_p_squared, numerators) in enumerate(cases):
        sel = choice == case
        if not sel.any():
            continue
        four_p = 2.0 * np.sqrt(np.maximum(four_p_squared[sel], 0.0))  # 4 * |pivot|
        q[sel, pivot] = 0.25 * four_p
        for index, numerator in numerators.items():
            q[sel, index] = numerator[sel] / four_p
    q /= np.sqrt(np.einsum("vi,vi->v", q, q))[:, None]
    q[q[:, 3] < 0.0] *= -1.0
    return q


def matrix_to_quaternion(R) -> np.ndarray:
    """Quaternion ``(x, y, z, w)`` of a rotation matrix, with ``w >= 0``.

    Parameters
    ----------
    R : array_like, shape (3, 3) or (V, 3, 3)
        Proper rotation(s); ``|R^T R - I| <= 1e-6`` is required.

    Returns
    -------
    q : ndarray, shape (4,) or (V, 4)
        Unit quaternion in geometry_msgs order.
    """
    Rs, batched = _as_array(R, (3, 3), "R")
    _check_rotation(Rs, "R")
    q = _matrix_to_quaternion(Rs)
    return q if batched else q[0]


# ---------------------------------------------------------------------------
# 4x4 transforms (seed eqs. 1.23-1.27)


def make_transform(R, t) -> np.ndarray:
    """Homogeneous transform ``[[R, t], [0, 1]]`` (seed eq. 1.26).

    Parameters
    ----------
    R : array_like, shape (3, 3) or (V, 3, 3)
        Rotation ``R_a_b`` (checked to be orthonormal within 1e-6).
    t : array_like, shape (3,) or (V, 3)
        Translation ``t_a_b``: the origin of ``b`` in ``a``, metres.

    Returns
    -------
    T_a_b : ndarray, shape (4, 4) or (V, 4, 4)
    """
    Rs, batched_R = _as_array(R, (3, 3), "R")
    ts, batched_t = _as_array(t, (3,), "t")
    if batched_R != batched_t or Rs.shape[0] != ts.shape[0]:
        raise InvalidInputError(
            f"R and t must both be single or both batched with the same length, got R {np.shape(R)} and t {np.shape(t)}"
        )
    _check_rotation(Rs, "R")
    T = np.zeros((Rs.shape[0], 4, 4))
    T[:, :3, :3] = Rs
    T[:, :3, 3] = ts
    T[:, 3, 3] = 1.0
    return T if batched_R else T[0]


def invert_transform(T) -> np.ndarray:
    """``T_b_a`` from ``T_a_b``: ``[[R^T, -R^T t], [0, 1]]``.

    Uses ``R^-1 = R^T`` (seed eq. 1.21), exact and cheaper than a 4x4 inverse.

    Parameters
    ----------
    T : array_like, shape (4, 4) or (V, 4, 4)
        Rigid transform(s).

    Returns
    -------
    ndarray, shape (4, 4) or (V, 4, 4)
    """
    Ts, batched = _as_array(T, (4, 4), "T")
    _check_transform(Ts, "T")
    Rt = np.swapaxes(Ts[:, :3, :3], 1, 2)
    out = np.zeros_like(Ts)
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -np.matmul(Rt, Ts[:, :3, 3:4])[:, :, 0]
    out[:, 3, 3] = 1.0
    return out if batched else out[0]


def compose(*transforms) -> np.ndarray:
    """Chain transforms: ``compose(T_a_b, T_b_c, ...) = T_a_b @ T_b_c @ ...``.

    Parameters
    ----------
    *transforms : array_like, each shape (4, 4) or (V, 4, 4)
        At least one. Batched ones must share ``V``; single ones broadcast.

    Returns
    -------
    ndarray, shape (4, 4) or (V, 4, 4)
    """
    if not transforms:
        raise InvalidInputError("compose needs at least one transform")
    result = None
    for i, T in enumerate(transforms):
        Ts, batched = _as_array(T, (4, 4), f"transforms[{i}]")
        _check_transform(Ts, f"transforms[{i}]")
        Ts = Ts if batched else Ts[0]
        if result is None:
            result = Ts
            continue
        try:
            result = np.matmul(result, Ts)  # chained rigid maps are one product (seed eq. 1.26)
        except ValueError as exc:
            raise InvalidInputError(
                f"transforms[{i}] has batch shape {Ts.shape} incompatible with {result.shape}"
            ) from exc
    assert result is not None  # the loop ran at least once
    return result


def transform_points(T, points) -> np.ndarray:
    """Map points from frame ``b`` into frame ``a`` with ``T_a_b``: ``R p + t``.

    Parameters
    ----------
    T : array_like, shape (4, 4)
        ``T_a_b``.
    points : array_like, shape (N, 3) or (3,)
        Points in frame ``b``, metres.

    Returns
    -------
    ndarray, shape like ``points``
        The points in frame ``a``.
    """
    Ts, _ = _as_array(T, (4, 4), "T", batch=False)
    _check_transform(Ts, "T")
    p = np.asarray(points, dtype=float)
    if p.shape == (3,):
        single = True
        p = p[np.newaxis]
    elif p.ndim == 2 and p.shape[1] == 3:
        single = False
    else:
        raise InvalidInputError(f"points must have shape (N, 3) or (3,), got {p.shape}")
    if not np.isfinite(p).all():
        raise InvalidInputError("points contains NaN or infinite values")
    out = p @ Ts[0, :3, :3].T + Ts[0, :3, 3]  # seed eq. 1.23: P_a = R_a_b P_b + t_a_b
    return out[0] if single else out


# ---------------------------------------------------------------------------
# interpolation


def _as_fraction(s, name: str = "s") -> tuple[np.ndarray, bool]:
    fraction = np.asarray(s, dtype=float)
    if fraction.ndim > 1:
        raise InvalidInputError(f"{name} must be a scalar or a 1-D array, got shape {fraction.shape}")
    if not np.isfinite(fraction).all():
        raise InvalidInputError(f"{name} must be finite, got {s!r}")
    return np.atleast_1d(fraction), fraction.ndim == 1


def slerp(q0, q1, s) -> np.ndarray:
    """Spherical linear interpolation between two rotations.

    Parameters
    ----------
    q0, q1 : array_like, shape (4,)
        Quaternions ``(x, y, z, w)`` (normalised here).
    s : float or array_like, shape (M,)
        Fraction: 0 gives ``q0``, 1 gives ``q1`` (as a rotation; the sign may be
        flipped to take the shorter arc). Values outside [0, 1] extrapolate.

    Returns
    -------
    q : ndarray, shape (4,) or (M, 4)
        Unit quaternion(s), in the hemisphere of ``q0``.

    Notes
    -----
    The angle between the quaternions is ``omega = 2 atan2(|q0 - q1|, |q0 + q1|)``
    (well conditioned at every angle, unlike ``arccos(q0 . q1)`` near 0), and the
    weights ``sin((1 - s) omega) / sin(omega)``, ``sin(s omega) / sin(omega)`` are
    evaluated as ratios of ``sinc`` so they tend smoothly to ``1 - s, s``.
    """
    a, _ = _normalised_quaternions(q0, "q0")
    b, _ = _normalised_quaternions(q1, "q1")
    a, b = a[0], b[0]
    if a @ b < 0.0:  # q and -q are the same rotation: take the shorter arc
        b = -b
    fractions, array_input = _as_fraction(s)
    omega = 2.0 * np.arctan2(np.linalg.norm(a - b), np.linalg.norm(a + b))
    sinc = lambda angle: np.sinc(angle / np.pi)  # noqa: E731  sin(angle)/angle
    w0 = (1.0 - fractions) * sinc((1.0 - fractions) * omega) / sinc(omega)
    w1 = fractions * sinc(fractions * omega) / sinc(omega)
    q = w0[:, None] * a + w1[:, None] * b
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q if array_input else q[0]


def interpolate_transform(T0, T1, s) -> np.ndarray:
    """Interpolate between two rigid transforms of the same frames.

    Linear in translation, :func:`slerp` in rotation: for ``T0 = T_a_b(t0)``
    and ``T1 = T_a_b(t1)``, ``s = (t - t0) / (t1 - t0)`` gives ``T_a_b(t)``
    under constant linear and angular velocity.

    Parameters
    ----------
    T0, T1 : array_like, shape (4, 4)
    s : float or array_like, shape (M,)
        0 gives ``T0``, 1 gives ``T1``; outside [0, 1] extrapolates.

    Returns
    -------
    ndarray, shape (4, 4) or (M, 4, 4)
    """
    A, _ = _as_array(T0, (4, 4), "T0", batch=False)
    B, _ = _as_array(T1, (4, 4), "T1", batch=False)
    _check_transform(A, "T0")
    _check_transform(B, "T1")
    fractions, array_input = _as_fraction(s)
    q = slerp(_matrix_to_quaternion(A), _matrix_to_quaternion(B), fractions)
    t = (1.0 - fractions)[:, None] * A[0, :3, 3] + fractions[:, None] * B[0, :3, 3]
    out = np.zeros((fractions.shape[0], 4, 4))
    out[:, :3, :3] = quaternion_to_matrix(q)
    out[:, :3, 3] = t
    out[:, 3, 3] = 1.0
    return out if array_input else out[0]
