"""Closed-form initialisation of planar calibration (Zhang 2000).

A planar target (``z = 0`` in its own frame) and its image are related by a
homography ``H = s K [r1 r2 t]``. Because ``r1`` and ``r2`` are orthonormal, each
view gives two linear constraints on the image of the absolute conic
``B = K^-T K^-1`` (Z. Zhang, "A flexible new technique for camera calibration",
IEEE TPAMI 22(11), 2000, eqs. 3-4 and appendix B)::

    h1^T B h2 = 0,        h1^T B h1 - h2^T B h2 = 0

Stacked over the views they form ``L b = 0`` with ``b`` the six distinct entries of
``B``; the solution is the smallest right singular vector (seed eqs. 1.61-1.71), and
``K`` follows in closed form.

Degrees of freedom: each view whose board orientation differs from the others
adds two constraints. Full ``K`` (5 unknowns) needs 3 such views, zero skew
(4 unknowns) needs 2, and a principal point fixed at the image centre with zero
skew (fx, fy) needs 1 tilted view. A board facing the camera squarely
(fronto-parallel) gives no information on the focal length at all.

Glossary: ``object_xy`` are target-frame coordinates (metres, the target's
``z = 0`` plane), ``image_uv`` pixels with ``(0, 0)`` the centre of the top-left
pixel.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .errors import DegenerateGeometryError, InsufficientDataError, InvalidInputError
from .intrinsics import Intrinsics

_log = logging.getLogger(__name__)

#: Relative singular-value margin below which the conic constraints count as
#: exactly rank deficient (noise-free degenerate views). Noisy near-degenerate
#: views pass this test and are caught by the plausibility checks or, in the
#: planar calibration, by :func:`view_foreshortening`.
_RANK_TOLERANCE = 1e-7

#: Relative depth variation across the board below which a view carries no
#: focal-length information. Measured on synthetic 9x6 boards (0.24 x 0.15 m at
#: 0.4-0.8 m, 0.3 px noise, tilt about a random in-plane axis): fronto-parallel
#: views give 0.002-0.004 (noise), 1 degree of tilt ~0.011, 2 degrees ~0.02,
#: 20 degrees ~0.2; the threshold is ~3 degrees for such a board.
MIN_FORESHORTENING = 0.015


# --------------------------------------------------------------------------- homography

#: Views per batch in :func:`estimate_homographies`.
_VIEW_CHUNK = 64


def _normalising_transforms(points: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Hartley normalisation per view: centroid to 0, mean distance sqrt(2).

    points (V, N, 2), mask (V, N) -> T (V, 3, 3) with ``x_n = T x``.
    """
    weight = mask.astype(float)
    count = np.maximum(weight.sum(axis=1), 1.0)  # (V,)
    centroid = (points * weight[..., None]).sum(axis=1) / count[:, None]  # (V, 2)
    dist = np.linalg.norm(points - centroid[:, None, :], axis=2)
    mean_dist = (dist * weight).sum(axis=1) / count
    scale = np.sqrt(2.0) / np.maximum(mean_dist, 1e-12)
    T = np.zeros((points.shape[0], 3, 3))
    T[:, 0, 0] = scale
    T[:, 1, 1] = scale
    T[:, :2, 2] = -scale[:, None] * centroid
    T[:, 2, 2] = 1.0
    return T


def _apply_homography(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """H (V, 3, 3), xy (V, N, 2) -> (V, N, 2)."""
    h = np.einsum("vij,vnj->vni", H[:, :, :2], xy) + H[:, None, :, 2]
    return h[..., :2] / h[..., 2:3]


def estimate_homographies(
    object_xy: np.ndarray,
    image_uv: np.ndarray,
    mask: np.ndarray | None = None,
    refine_iterations: int = 2,
) -> np.ndarray:
    """Homographies of many views at once (batched normalised DLT + Gauss-Newton).

    Parameters
    ----------
    object_xy : (V, N, 2) array
        Target-plane coordinates of each view's points (padded views allowed).
    image_uv : (V, N, 2) array
        Observed pixels.
    mask : (V, N) bool array, optional
        Which entries are real points (others are padding and ignored).
    refine_iterations : int
        Gauss-Newton iterations on the pixel reprojection error (``h33 = 1``);
        0 returns the algebraic DLT solution.

    Returns
    -------
    (V, 3, 3) array
        ``H`` with ``image_uv ~ H [x, y, 1]``, normalised so ``H[2, 2] = 1``.
    """
    object_xy = np.asarray(object_xy, dtype=float)
    image_uv = np.asarray(image_uv, dtype=float)
    if mask is None:
        mask = np.ones(object_xy.shape[:2], dtype=bool)
    V, N = mask.shape
    if V > _VIEW_CHUNK:
        # views are independent: chunks keep the (V, 2N, 9) systems in cache
        return np.concatenate(
            [
                estimate_homographies(
                    object_xy[s : s + _VIEW_CHUNK],
                    image_uv[s : s + _VIEW_CHUNK],
                    mask[s : s + _VIEW_CHUNK],
                    refine_iterations,
                )
                for s in range(0, V, _VIEW_CHUNK)
            ]
        )
    T_obj = _normalising_transforms(object_xy, mask)
    T_img = _normalising_transforms(image_uv, mask)
    xo = np.einsum("vij,vnj->vni", T_obj[:, :2, :2], object_xy) + T_obj[:, None, :2, 2]
    xi = np.einsum("vij,vnj->vni", T_img[:, :2, :2], image_uv) + T_img[:, None, :2, 2]
    w = mask.astype(float)[..., None]
    X = np.concatenate([xo, np.ones((V, N, 1))], axis=2) * w  # (V, N, 3), padding zeroed
    A = np.zeros((V, N, 2, 9))
    # Two DLT rows per correspondence: [X 0 -uX], [0 X -vX]
    A[:, :, 0, 0:3] = X
    A[:, :, 0, 6:9] = -xi[..., 0:1] * X
    A[:, :, 1, 3:6] = X
    A[:, :, 1, 6:9] = -xi[..., 1:2] * X
    A_rows = A.reshape(V, 2 * N, 9)
    # Smallest eigenvector of A^T A (seed eqs. 1.61-1.71); well conditioned after normalisation.
    _, vecs = np.linalg.eigh(np.matmul(A_rows.transpose(0, 2, 1), A_rows))
    Hn = vecs[:, :, 0].reshape(V, 3, 3)
    H = np.linalg.solve(T_img, np.matmul(Hn, T_obj))
    H = H / H[:, 2:3, 2:3]
    for _ in range(refine_iterations):
        H = _refine_homographies(H, object_xy, image_uv, mask)
    return H


def _refine_homographies(H, object_xy, image_uv, mask):
    """One batched Gauss-Newton step on the pixel error with ``h33 = 1``."""
    V, N = mask.shape
    X = np.concatenate([object_xy, np.ones((V, N, 1))], axis=2)  # (V, N, 3)
    hx = np.einsum("vij,vnj->vni", H, X)  # (V, N, 3)
    wz = hx[..., 2]
    wz = np.where(np.abs(wz) < 1e-12, 1e-12, wz)
    uv = hx[..., :2] / wz[..., None]
    r = (uv - image_uv) * mask[..., None]
    J = np.zeros((V, N, 2, 8))
    Xw = X / wz[..., None]
    J[:, :, 0, 0:3] = Xw
    J[:, :, 1, 3:6] = Xw
    J[:, :, 0, 6:8] = -uv[..., 0:1] * Xw[..., :2]
    J[:, :, 1, 6:8] = -uv[..., 1:2] * Xw[..., :2]
    J = (J * mask[..., None, None]).reshape(V, 2 * N, 8)
    r = r.reshape(V, 2 * N)
    JtJ = np.matmul(J.transpose(0, 2, 1), J)
    Jtr = np.einsum("vmi,vm->vi", J, r)
    # tiny ridge keeps singular (e.g. padded-only) systems solvable
    ridge = 1e-12 * np.trace(JtJ, axis1=1, axis2=2)[:, None, None] * np.eye(8)
    delta = np.linalg.solve(JtJ + ridge, -Jtr[..., None])[..., 0]
    H_new = H.reshape(V, 9).copy()
    H_new[:, :8] += delta
    return H_new.reshape(V, 3, 3)


def estimate_homography(object_xy: np.ndarray, image_uv: np.ndarray, refine: bool = True) -> np.ndarray:
    """Homography mapping target-plane points to pixels.

    Normalised DLT (Hartley) followed, if ``refine``, by a few Gauss-Newton steps
    minimising the pixel reprojection error.

    Parameters
    ----------
    object_xy : (N, 2) array
        Points on the target plane (target frame, metres; ``z = 0`` dropped).
        A (N, 3) array with ``z == 0`` is accepted.
    image_uv : (N, 2) array
        Their pixel observations.
    refine : bool
        Polish the algebraic solution on the geometric error.

    Returns
    -------
    (3, 3) array
        ``H`` with ``[u, v, 1] ~ H [x, y, 1]`` and ``H[2, 2] = 1``.

    Raises
    ------
    InvalidInputError
        Wrong shapes or non-finite values.
    InsufficientDataError
        Fewer than 4 points.
    DegenerateGeometryError
        Collinear points.
    """
    object_xy = np.asarray(object_xy, dtype=float)
    image_uv = np.asarray(image_uv, dtype=float)
    if object_xy.ndim != 2 or object_xy.shape[1] not in (2, 3):
        raise InvalidInputError(f"object_xy must have shape (N, 2), got {object_xy.shape}")
    if object_xy.shape[1] == 3:
        if np.any(np.abs(object_xy[:, 2]) > 1e-9 * max(1.0, np.abs(object_xy).max())):
            raise InvalidInputError("object_xy with 3 columns must have z == 0 (a planar target)")
        object_xy = object_xy[:, :2]
    if image_uv.shape != object_xy.shape:
        raise InvalidInputError(f"image_uv must have shape {object_xy.shape} like object_xy, got {image_uv.shape}")
    if not (np.all(np.isfinite(object_xy)) and np.all(np.isfinite(image_uv))):
        raise InvalidInputError("object_xy and image_uv must be finite")
    if len(object_xy) < 4:
        raise InsufficientDataError(
            f"a homography needs at least 4 points, got {len(object_xy)}; detect more of the target"
        )
    centred = object_xy - object_xy.mean(axis=0)
    spread = np.linalg.eigvalsh(centred.T @ centred)  # ascending; squared singular values
    if spread[0] <= 1e-18 * max(spread[1], 1e-300):
        raise DegenerateGeometryError(
            "the target points are collinear, so no homography is defined; use points spanning an area"
        )
    H = estimate_homographies(object_xy[None], image_uv[None], refine_iterations=3 if refine else 0)
    return H[0]


# --------------------------------------------------------------------------- Zhang


@dataclass(frozen=True)
class ZhangSolution:
    """Closed-form intrinsics and how they were obtained.

    Attributes
    ----------
    intrinsics : Intrinsics
    method : str
        ``"full"`` (all of ``K`` estimated), ``"zero_skew"`` or
        ``"fixed_principal_point"`` (principal point at the image centre, zero skew).
    conditioning : dict
        Relative singular values that measure how well the views constrain each
        variant (``"zero_skew"``, ``"fixed_principal_point"``); near 0 means the
        views do not carry that information (e.g. all boards parallel).
    """

    intrinsics: Intrinsics
    method: str
    conditioning: dict


def _v_ij(H: np.ndarray, i: int, j: int) -> np.ndarray:
    """Zhang's v_ij vectors for all views: H (V, 3, 3) -> (V, 6)."""
    hi = H[:, :, i]
    hj = H[:, :, j]
    return np.stack(
        [
            hi[:, 0] * hj[:, 0],
            hi[:, 0] * hj[:, 1] + hi[:, 1] * hj[:, 0],
            hi[:, 1] * hj[:, 1],
            hi[:, 2] * hj[:, 0] + hi[:, 0] * hj[:, 2],
            hi[:, 2] * hj[:, 1] + hi[:, 1] * hj[:, 2],
            hi[:, 2] * hj[:, 2],
        ],
        axis=1,
    )


def _smallest_singular(L: np.ndarray) -> tuple[np.ndarray, float]:
    """Null vector of L and the ratio sigma_{n-2} / sigma_0 (rank margin).

    Through the eigen-decomposition of the small ``L^T L`` (seed eqs. 1.61-1.71):
    L is (2V, n) with n <= 6 and O(1) entries, so squaring its condition number
    costs nothing that matters, and no LAPACK call grows with the view count.
    """
    n = L.shape[1]
    values, vectors = np.linalg.eigh(L.T @ L)  # ascending
    s = np.sqrt(np.maximum(values[::-1], 0.0))  # singular values, descending
    rank_possible = min(L.shape[0], n)
    if rank_possible < n - 1:
        return vectors[:, 0], 0.0
    margin = s[n - 2] / s[0] if s[0] > 0 else 0.0
    return vectors[:, 0], float(margin)


def _intrinsics_from_b(b: np.ndarray) -> tuple[float, float, float, float, float] | None:
    """Zhang appendix B: K entries from b = (B11, B12, B22, B13, B23, B33), or None."""
    if b[0] < 0:
        b = -b
    B11, B12, B22, B13, B23, B33 = b
    den = B11 * B22 - B12 * B12
    if B11 <= 0 or den <= 0:
        return None
    v0 = (B12 * B13 - B11 * B23) / den
    lam = B33 - (B13 * B13 + v0 * (B12 * B13 - B11 * B23)) / B11
    if lam / B11 <= 0:
        return None
    alpha = np.sqrt(lam / B11)
    beta = np.sqrt(lam * B11 / den)
    gamma = -B12 * alpha * alpha * beta / lam
    u0 = gamma * v0 / beta - B13 * alpha * alpha / lam
    return float(alpha), float(beta), float(u0), float(v0), float(gamma)


def zhang_solve(
    homographies: np.ndarray,
    image_size: tuple[int, int],
    *,
    fix_skew: bool = True,
    fix_principal_point: bool = False,
    principal_point: tuple[float, float] | None = None,
) -> ZhangSolution:
    """Zhang's closed form with its fallbacks; see :func:`zhang_initialize`.

    Returns a :class:`ZhangSolution` that also says which variant was used and
    how well conditioned each was (the planar calibration uses this to tell a
    degenerate view set from a noisy one).
    """
    H = np.asarray(homographies, dtype=float)
    if H.ndim == 2:
        H = H[None]
    if H.ndim != 3 or H.shape[1:] != (3, 3):
        raise InvalidInputError(f"homographies must have shape (V, 3, 3), got {H.shape}")
    if not np.all(np.isfinite(H)):
        raise InvalidInputError("homographies must be finite")
    if len(H) == 0:
        raise InsufficientDataError("no homographies given; observe the target at least once")
    w, h = float(image_size[0]), float(image_size[1])
    if not (w > 0 and h > 0):
        raise InvalidInputError(f"image_size must be positive (width, height), got {image_size}")
    if principal_point is None:
        principal_point = ((w - 1.0) / 2.0, (h - 1.0) / 2.0)
    # Condition the conic equations: work in image coordinates centred on the
    # nominal principal point and scaled by the image size, so B's entries are O(1).
    scale = (w + h) / 2.0
    N = np.array([[scale, 0.0, principal_point[0]], [0.0, scale, principal_point[1]], [0.0, 0.0, 1.0]])
    Hn = np.linalg.solve(N, H)
    Hn = Hn / np.linalg.norm(Hn, axis=(1, 2), keepdims=True)
    L = np.concatenate([_v_ij(Hn, 0, 1), _v_ij(Hn, 0, 0) - _v_ij(Hn, 1, 1)], axis=0)  # (2V, 6)

    conditioning: dict[str, float] = {}
    # Variant "fixed_principal_point": B12 = B13 = B23 = 0 -> unknowns (B11, B22, B33).
    b_pp, margin_pp = _smallest_singular(L[:, [0, 2, 5]])
    conditioning["fixed_principal_point"] = margin_pp
    # Variant "zero_skew": B12 = 0 -> (B11, B22, B13, B23, B33).
    b_zs, margin_zs = _smallest_singular(L[:, [0, 2, 3, 4, 5]])
    conditioning["zero_skew"] = margin_zs
    b_full, margin_full = _smallest_singular(L)
    conditioning["full"] = margin_full

    def to_K(values, method):
        alpha, beta, u0, v0, gamma = values
        Kn = np.array([[alpha, gamma, u0], [0.0, beta, v0], [0.0, 0.0, 1.0]])
        K = N @ Kn
        intr = Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], 0.0 if fix_skew else K[0, 1])
        return ZhangSolution(intr, method, conditioning)

    def plausible(values) -> bool:
        if values is None:
            return False
        alpha, beta, u0, v0, gamma = values
        # principal point within the image grown by half its size; aspect within 1:3
        return abs(u0) * scale < w and abs(v0) * scale < h and 1 / 3 < alpha / beta < 3

    if not fix_principal_point:
        if not fix_skew and margin_full > _RANK_TOLERANCE:
            values = _intrinsics_from_b(b_full)
            if plausible(values):
                return to_K(values, "full")
        if margin_zs > _RANK_TOLERANCE:
            b = np.array([b_zs[0], 0.0, b_zs[1], b_zs[2], b_zs[3], b_zs[4]])
            values = _intrinsics_from_b(b)
            if plausible(values):
                return to_K(values, "zero_skew")
        _log.debug("Zhang: full solution ill-conditioned or implausible (%s); fixing the principal point", conditioning)
    values = _intrinsics_from_b(np.array([b_pp[0], 0.0, b_pp[1], 0.0, 0.0, b_pp[2]]))
    if margin_pp <= _RANK_TOLERANCE or values is None:
        raise DegenerateGeometryError(
            "the target views carry no focal-length information: the board is (nearly) "
            "fronto-parallel in every view. Tilt the board by at least 20 degrees about "
            "different axes in several views (or the detections are mismatched)"
        )
    return to_K(values, "fixed_principal_point")


def zhang_initialize(
    homographies,
    image_size: tuple[int, int],
    *,
    fix_skew: bool = True,
    fix_principal_point: bool = False,
    principal_point: tuple[float, float] | None = None,
) -> Intrinsics:
    """Closed-form pinhole intrinsics from target homographies (Zhang 2000).

    Parameters
    ----------
    homographies : sequence of (3, 3) arrays or (V, 3, 3) array
        Target-plane to pixel homographies, one per view (see
        :func:`estimate_homography`). Lens distortion is ignored here.
    image_size : (width, height)
        Image size in pixels.
    fix_skew : bool
        Solve with ``skew = 0`` (the default; real sensors have square axes).
    fix_principal_point : bool
        Put the principal point at ``principal_point`` and solve only fx, fy.
    principal_point : (cx, cy), optional
        Nominal principal point in pixels; default the image centre
        ``((w - 1) / 2, (h - 1) / 2)`` in OpenCV's pixel-centre convention.

    Returns
    -------
    Intrinsics

    Notes
    -----
    Falls back to the fixed principal point at the image centre (and zero
    skew) when the views cannot determine it (one view, or all boards parallel)
    or the full solution is implausible (noise): the same start OpenCV's
    ``calibrateCamera`` always uses. Use :func:`zhang_solve` to learn which
    variant was taken.

    Raises
    ------
    DegenerateGeometryError
        No view carries focal-length information (all fronto-parallel): tilt the board.
    """
    return zhang_solve(
        np.asarray(homographies, dtype=float),
        image_size,
        fix_skew=fix_skew,
        fix_principal_point=fix_principal_point,
        principal_point=principal_point,
    ).intrinsics


def view_foreshortening(H: np.ndarray, object_xy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Relative depth variation across the observed board in each view.

    Independent of the intrinsics: the third row of ``H = s K [r1 r2 t]`` is
    proportional to ``(r31, r32, t_z)``, so ``h3 . [x, y, 1]`` is proportional to
    the depth of board point ``(x, y)``. A fronto-parallel board (or a small,
    distant one: a weak-perspective view) has equal depths and tells nothing
    about the focal length.

    Parameters
    ----------
    H : (V, 3, 3) array
    object_xy : (V, N, 2) array
    mask : (V, N) bool array

    Returns
    -------
    (V,) array
        ``(max depth - min depth) / mean depth`` per view (dimensionless).
    """
    depth = np.einsum("vj,vnj->vn", H[:, 2, :2], object_xy) + H[:, 2, 2][:, None]
    big = np.where(mask, depth, -np.inf).max(axis=1)
    small = np.where(mask, depth, np.inf).min(axis=1)
    mean = (depth * mask).sum(axis=1) / np.maximum(mask.sum(axis=1), 1)
    return np.abs(big - small) / np.maximum(np.abs(mean), 1e-300)


def poses_from_homographies(H: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Target poses from homographies and intrinsics (Zhang 2000, section 3.1).

    Parameters
    ----------
    H : (V, 3, 3) array
        Target-plane to pixel homographies (distortion-free model).
    K : (3, 3) array
        Camera matrix.

    Returns
    -------
    R_camera_target : (V, 3, 3) array
        Rotations (projected onto SO(3)).
    t_camera_target : (V, 3) array
        Translations, in the target's units, with the target in front (z > 0).
    """
    M = np.linalg.solve(K, H)  # (V, 3, 3) = lambda [r1 r2 t]
    lam = 2.0 / (np.linalg.norm(M[:, :, 0], axis=1) + np.linalg.norm(M[:, :, 1], axis=1))
    lam = lam * np.sign(M[:, 2, 2])  # target in front of the camera: t_z > 0
    r1 = M[:, :, 0] * lam[:, None]
    r2 = M[:, :, 1] * lam[:, None]
    t = M[:, :, 2] * lam[:, None]
    R = np.stack([r1, r2, np.cross(r1, r2)], axis=2)
    # Nearest rotation (polar decomposition) since noise breaks orthonormality.
    U, _, Vt = np.linalg.svd(R)
    D = np.ones((len(R), 3))
    D[:, 2] = np.sign(np.linalg.det(np.matmul(U, Vt)))
    R = np.matmul(U * D[:, None, :], Vt)
    return R, t
