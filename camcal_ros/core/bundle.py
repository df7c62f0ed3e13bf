"""Sparse Levenberg-Marquardt bundle adjustment for camera calibration.

The unknowns split into a small *shared* block (intrinsics, distortion, board
warp, hand-eye transforms) and, in planar calibration, one 6-dof pose block per
view. A view's residuals depend on the shared block and on its own pose only, so
``J^T J`` is an arrow matrix::

    [ U    W_1  W_2  ... ]        U   (P, P)    shared x shared
    [ W_1' V_1           ]        W_i (P, 6)    shared x pose i
    [ W_2'      V_2      ]        V_i (6, 6)    pose i x pose i
    [ ...            ... ]

and the damped normal equations (seed eq. 1.98) are solved by eliminating the
pose blocks (Schur complement, Triggs et al. 2000, section 6.1)::

    S = U - sum_i W_i V_i^-1 W_i^T,   S d_shared = -g_shared + sum_i W_i V_i^-1 g_i,
    d_i = V_i^-1 (-g_i - W_i^T d_shared)

Everything is batched over views as ``(V, ...)`` arrays, evaluated in chunks
of :data:`VIEW_CHUNK` views so the jacobian blocks stay in cache: no Python loop
over single views in an iteration, which costs O(V) numpy work.

Parameterisation
----------------
Poses are ``R, t`` with left-multiplied rotation updates ``R <- exp([w]x) R``
(``w`` in radians about the destination frame's axes) and additive ``t``; the
jacobian of a rotated point ``q = R p`` is then ``dq/dw = -[q]x``. Camera
parameters are the full vector ``[fx, fy, cx, cy, skew, D...]`` mapped linearly
from the free ones by :class:`CameraParameterization` (fixed entries, tied
aspect ratio).

Views with different numbers of points are padded to ``(V, N_max)`` with a mask;
padded rows carry zero weight.

Noisy tracked poses
-------------------
A :class:`ChainBundle` with ``pose_weight`` set gives every view a 6-dof
correction ``delta_i = (w_i, tau_i)`` of its tracked pose with a Gaussian prior:
the true ``T_world_tracked_i`` is ``[exp([w_i]x) R_i, t_i + tau_i]``, i.e. the
tracked frame rotated about its *own origin* by ``w_i`` (radians, world axes) and
its origin shifted by ``tau_i`` (metres, world frame). The solver then minimises
``1/2 sum rho(s) + 1/2 sum_i delta_i^T Lambda delta_i`` with
``Lambda = diag(lambda_rot I3, lambda_trans I3)`` in pixel^2 per rad^2 and per
m^2 (``lambda = sigma_px^2 / sigma_pose^2``, the MAP problem in the units of the
pixel residuals). Each ``delta_i`` touches its own view's residuals only, so it
is a view block exactly like a planar pose, eliminated by the same Schur
complement; the prior adds ``Lambda`` to ``V_i`` and ``Lambda delta_i`` to
``g_i``. ``delta`` is a plain vector (additive updates); its rotation enters
through the exact left jacobian of SO(3), so the prior stays quadratic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from . import robust
from .errors import ConfigurationError
from .intrinsics import DISTORTION_COEFFICIENTS, INTRINSIC_NAMES, Distortion, Intrinsics
from .projection import project_points
from .transforms import rodrigues_to_matrix

# --------------------------------------------------------------------------- camera parameters


@dataclass(frozen=True)
class CameraParameterization:
    """Linear map from the free camera parameters to the full camera vector.

    ``full = base + select @ (free - free_base)`` where ``full`` is
    ``[fx, fy, cx, cy, skew, coefficients...]``.

    Attributes
    ----------
    model : str
        Distortion model.
    free_names : tuple of str
        Names of the free parameters (``"fx"`` stands for both focal lengths
        when the aspect ratio is tied).
    select : (5 + K, P) array
        ``d full / d free``.
    aspect_ratio : float or None
        ``fy / fx`` when tied, else None.
    """

    model: str
    free_names: tuple[str, ...]
    select: np.ndarray
    aspect_ratio: float | None = None

    @property
    def full_names(self) -> tuple[str, ...]:
        return INTRINSIC_NAMES + DISTORTION_COEFFICIENTS[self.model]

    @property
    def n_free(self) -> int:
        return len(self.free_names)

    @property
    def free_index(self) -> list[int]:
        """Index of each free parameter in the full vector."""
        return [self.full_names.index(n) for n in self.free_names]

    @classmethod
    def build(cls, model: str, fixed: frozenset[str], aspect_ratio: float | None = None):
        """Parameterisation with the names in ``fixed`` held constant.

        ``aspect_ratio`` ties ``fy = aspect_ratio * fx`` (one free focal length).
        """
        names = INTRINSIC_NAMES + DISTORTION_COEFFICIENTS[model]
        unknown = sorted(set(fixed) - set(names))
        if unknown:
            raise ConfigurationError(f"cannot fix {unknown}: not parameters of the {model!r} model")
        columns = []
        free = []
        for i, name in enumerate(names):
            if name in fixed:
                continue
            if aspect_ratio is not None and name == "fy":
                continue  # folded into fx's column
            col = np.zeros(len(names))
            col[i] = 1.0
            if aspect_ratio is not None and name == "fx":
                col[1] = aspect_ratio
            columns.append(col)
            free.append(name)
        select = np.array(columns).T if columns else np.zeros((len(names), 0))
        select.setflags(write=False)
        return cls(model, tuple(free), select, aspect_ratio)

    def split(self, full: np.ndarray) -> tuple[Intrinsics, Distortion]:
        return Intrinsics(*full[:5]), Distortion(self.model, tuple(full[5:]))


# --------------------------------------------------------------------------- problems


def _cross(q: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``q x a`` over the last axis with broadcasting (faster than np.cross here)."""
    return np.stack(
        [
            q[..., 1] * a[..., 2] - q[..., 2] * a[..., 1],
            q[..., 2] * a[..., 0] - q[..., 0] * a[..., 2],
            q[..., 0] * a[..., 1] - q[..., 1] * a[..., 0],
        ],
        axis=-1,
    )


def warp_basis(object_points: np.ndarray, mask: np.ndarray, extent=None) -> np.ndarray:
    """mrcal's board-flex basis ``(1 - x^2, 1 - y^2)`` per point.

    mrcal (``get_ref_calibration_object``, dkogan/mrcal) models a bent board by
    ``z += k_x (1 - x^2) + k_y (1 - y^2)`` with ``x, y`` the board coordinates
    normalised to ``[-1, 1]`` over the corner grid; here the extent is that of
    all observed target points (the full grid when the board is seen whole).

    Parameters
    ----------
    object_points : (V, N, 3) array
        Target-frame points (metres).
    mask : (V, N) bool array
    extent : ((x_min, x_max), (y_min, y_max)), optional

    Returns
    -------
    (V, N, 2) array
    """
    if extent is None:
        xy = object_points[mask][:, :2]
        extent = ((xy[:, 0].min(), xy[:, 0].max()), (xy[:, 1].min(), xy[:, 1].max()))
    out = np.empty(object_points.shape[:2] + (2,))
    for k in range(2):
        lo, hi = extent[k]
        half = 0.5 * (hi - lo)
        x_norm = (object_points[..., k] - 0.5 * (lo + hi)) / (half if half > 0 else 1.0)
        out[..., k] = 1.0 - x_norm * x_norm
    return out


@dataclass(frozen=True)
class PlanarState:
    """Unknowns of a calibration with one unknown target pose per view.

    camera : (5 + K,) full camera vector; warp : (2,) metres;
    R_camera_target : (V, 3, 3); t_camera_target : (V, 3) metres.
    """

    camera: np.ndarray
    warp: np.ndarray
    R_camera_target: np.ndarray
    t_camera_target: np.ndarray


@dataclass(frozen=True)
class ChainState:
    """Unknowns of a calibration through known per-view transforms ``X_i``.

    ``p_camera = A X_i B p_target``: eye-to-hand ``A = T_camera_world``,
    ``X_i = T_world_tracked_i``, ``B = T_tracked_target``; eye-in-hand
    ``A = T_camera_tracked``, ``X_i = T_tracked_world_i``, ``B = T_world_target``.
    ``delta`` (V, 6): corrections of the tracked poses ``T_world_tracked_i``
    when the bundle models pose noise (see the module notes), else None.
    """

    camera: np.ndarray
    warp: np.ndarray
    R_A: np.ndarray
    t_A: np.ndarray
    R_B: np.ndarray
    t_B: np.ndarray
    #: (V, 6) tracked-pose corrections ``(w rad, tau m)`` (module notes); None: poses exact
    delta: np.ndarray | None = None


def _camera_columns(param: CameraParameterization, jac) -> list[np.ndarray]:
    """Blocks of ``d(u, v)/d(free camera parameters)``: the free intrinsic and the
    free distortion columns, each (n, 2, k), for one concatenation with the rest."""
    n_intr = len(INTRINSIC_NAMES)
    index = param.free_index
    intr = [i for i in index if i < n_intr]
    coeffs = [i - n_intr for i in index if i >= n_intr]
    blocks = []
    if intr:
        blocks.append(jac.d_intrinsics[:, :, intr])
    if coeffs:
        blocks.append(jac.d_distortion[:, :, coeffs])
    return blocks


def _assemble(param: CameraParameterization, jac, blocks: list[np.ndarray]) -> np.ndarray:
    """Concatenate the jacobian blocks (n, 2, T) and fold a tied aspect ratio into fx."""
    J = np.concatenate(blocks, axis=2)
    if param.aspect_ratio is not None and "fx" in param.free_names:
        J[:, :, param.free_names.index("fx")] += param.aspect_ratio * jac.d_intrinsics[:, :, 1]
    return J


def _warped(object_points: np.ndarray, warp_basis: np.ndarray | None, warp: np.ndarray, views) -> np.ndarray:
    """Target-frame points (V, N, 3) of ``views`` with the board warp ``warp`` (2,) applied."""
    P = object_points[views]
    if warp_basis is None or not np.any(warp):
        return P
    P = P.copy()
    P[..., 2] += warp_basis[views] @ warp
    return P


@dataclass(frozen=True)
class PlanarBundle:
    """Residuals and jacobians of the planar problem (unknown pose per view).

    Attributes
    ----------
    object_points : (V, N, 3) array
        Target-frame points (padded).
    observed : (V, N, 2) array
        Pixels.
    mask : (V, N) bool array
        Real (not padded, not rejected) points.
    camera : CameraParameterization
    warp_basis : (V, N, 2) array or None
        Set to estimate the board warp.
    """

    object_points: np.ndarray
    observed: np.ndarray
    mask: np.ndarray
    camera: CameraParameterization
    warp_basis: np.ndarray | None = None
    has_view_blocks = True
    n_view = 6

    @property
    def n_shared(self) -> int:
        return self.camera.n_free + (2 if self.warp_basis is not None else 0)

    @property
    def shared_names(self) -> tuple[str, ...]:
        return self.camera.free_names + (("warp_x", "warp_y") if self.warp_basis is not None else ())

    def with_mask(self, mask: np.ndarray) -> PlanarBundle:
        return replace(self, mask=mask)

    def target_points(self, state, views=slice(None)) -> np.ndarray:
        """Target-frame points of ``views`` with the board warp applied."""
        return _warped(self.object_points, self.warp_basis, state.warp, views)

    def evaluate(self, state: PlanarState, jacobians: bool = True, views=slice(None)):
        """Residuals ``(V, N, 2)`` and, if asked, the jacobian ``(V, N, 2, P + 6)``:
        shared columns first, then the view's pose (rotation, translation).
        ``views`` (a slice) restricts both to those views."""
        observed = self.observed[views]
        V, N = observed.shape[:2]
        intr, dist = self.camera.split(state.camera)
        R = state.R_camera_target[views]
        q = np.matmul(self.target_points(state, views), R.transpose(0, 2, 1))  # R p, (V, N, 3)
        p_camera = (q + state.t_camera_target[views, None, :]).reshape(-1, 3)
        if not jacobians:
            uv = project_points(p_camera, intr, dist)
            return uv.reshape(V, N, 2) - observed, None
        uv, jac = project_points(p_camera, intr, dist, return_jacobians=True)
        r = uv.reshape(V, N, 2) - observed
        d_points = jac.d_points
        blocks = _camera_columns(self.camera, jac)
        if self.warp_basis is not None:
            # d p_camera / d warp_k = R e_z * basis_k
            a = np.matmul(d_points.reshape(V, 2 * N, 3), R[:, :, 2:3]).reshape(V * N, 2, 1)
            blocks.append(a * self.warp_basis[views].reshape(-1, 1, 2))
        # row d^T times -[q]x is (q x d)^T
        blocks.append(_cross(q.reshape(-1, 1, 3), d_points))
        blocks.append(d_points)
        return r, _assemble(self.camera, jac, blocks).reshape(V, N, 2, -1)

    def retract(self, state: PlanarState, d_shared: np.ndarray, d_views: np.ndarray) -> PlanarState:
        nc = self.camera.n_free
        camera = state.camera + self.camera.select @ d_shared[:nc]
        warp = state.warp + d_shared[nc : nc + 2] if self.warp_basis is not None else state.warp
        dR = rodrigues_to_matrix(d_views[:, :3])
        return PlanarState(
            camera,
            warp,
            np.matmul(dR, state.R_camera_target),
            state.t_camera_target + d_views[:, 3:],
        )


def so3_left_jacobian(w: np.ndarray) -> np.ndarray:
    """Left jacobian of SO(3), ``exp([w + dw]x) = exp([J_l(w) dw]x) exp([w]x) + O(dw^2)``.

    ``J_l = I + (1 - cos t)/t^2 [w]x + (t - sin t)/t^3 [w]x^2`` with ``t = |w|``
    (Barfoot, "State Estimation for Robotics", eq. 7.77a); series below 1e-3 rad.

    Parameters
    ----------
    w : (V, 3) array
        Rotation vectors, radians.

    Returns
    -------
    (V, 3, 3) array
    """
    w = np.asarray(w, dtype=float).reshape(-1, 3)
    t2 = np.einsum("vk,vk->v", w, w)
    t = np.sqrt(t2)
    small = t < 1e-3
    safe = np.where(small, 1.0, t)
    a = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(safe)) / np.where(small, 1.0, t2))
    b = np.where(small, 1.0 / 6.0 - t2 / 120.0, (safe - np.sin(safe)) / (safe * np.where(small, 1.0, t2)))
    W = np.zeros((len(w), 3, 3))
    W[:, 0, 1], W[:, 0, 2], W[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    W[:, 1, 0], W[:, 2, 0], W[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return np.eye(3) + a[:, None, None] * W + b[:, None, None] * np.matmul(W, W)


@dataclass(frozen=True)
class ChainBundle:
    """Residuals and jacobians of ``p_camera = A X_i B p_target`` (known ``X_i``).

    Attributes
    ----------
    object_points, observed, mask, camera, warp_basis
        As :class:`PlanarBundle`.
    R_X : (V, 3, 3) array, t_X : (V, 3) array
        The known per-view transforms, as measured.
    estimate_B : bool
        Whether ``B`` is free (hand-eye offset) or held.
    names_A, names_B : tuple of str
        Names of the 6 perturbation parameters of ``A`` and ``B``.
    pose_weight : (2,) array or None
        ``(lambda_rot, lambda_trans)``, pixel^2 per rad^2 and per m^2: prior
        weight of the per-view corrections of the tracked poses (module notes).
        None: the poses are exact and there are no view blocks.
    X_is_inverse : bool
        ``X_i = inv(T_world_tracked_i)`` (eye-in-hand): the correction still
        perturbs ``T_world_tracked_i`` (the tracker's measurement).
    """

    object_points: np.ndarray
    observed: np.ndarray
    mask: np.ndarray
    camera: CameraParameterization
    R_X: np.ndarray
    t_X: np.ndarray
    estimate_B: bool = False
    warp_basis: np.ndarray | None = None
    names_A: tuple[str, ...] = ("A.rx", "A.ry", "A.rz", "A.tx", "A.ty", "A.tz")
    names_B: tuple[str, ...] = ("B.rx", "B.ry", "B.rz", "B.tx", "B.ty", "B.tz")
    pose_weight: np.ndarray | None = None
    X_is_inverse: bool = False

    @property
    def has_view_blocks(self) -> bool:
        return self.pose_weight is not None

    @property
    def n_view(self) -> int:
        return 6 if self.pose_weight is not None else 0

    @property
    def n_shared(self) -> int:
        return self.camera.n_free + (2 if self.warp_basis is not None else 0) + 6 + (6 if self.estimate_B else 0)

    @property
    def shared_names(self) -> tuple[str, ...]:
        names = self.camera.free_names
        if self.warp_basis is not None:
            names += ("warp_x", "warp_y")
        names += self.names_A
        if self.estimate_B:
            names += self.names_B
        return names

    def with_mask(self, mask: np.ndarray) -> ChainBundle:
        return replace(self, mask=mask)

    def target_points(self, state, views=slice(None)) -> np.ndarray:
        """Target-frame points of ``views`` with the board warp applied."""
        return _warped(self.object_points, self.warp_basis, state.warp, views)

    def corrected_X(self, delta: np.ndarray | None, views=slice(None)):
        """``R_X, t_X`` of ``views`` with the pose corrections ``delta`` (V, 6) applied."""
        R_X, t_X = self.R_X[views], self.t_X[views]
        if delta is None:
            return R_X, t_X
        R_d = rodrigues_to_matrix(delta[:, :3])
        if not self.X_is_inverse:
            # T_world_tracked <- [exp([w]x) R, t + tau]
            return np.matmul(R_d, R_X), t_X + delta[:, 3:]
        # X = inv(T_world_tracked): R_X = R^T, t_X = -R^T t
        t_Y = -np.einsum("vji,vj->vi", R_X, t_X)
        R_c = np.matmul(R_X, R_d.transpose(0, 2, 1))
        return R_c, -np.einsum("vij,vj->vi", R_c, t_Y + delta[:, 3:])

    def evaluate(self, state: ChainState, jacobians: bool = True, views=slice(None)):
        """Residuals ``(V, N, 2)`` and, if asked, the jacobian ``(V, N, 2, P [+ 6])``
        (of ``views``, a slice, if given); with pose noise modelled the last 6
        columns are the view's correction ``delta_i``."""
        observed = self.observed[views]
        V, N = observed.shape[:2]
        with_delta = self.pose_weight is not None
        delta = (state.delta[views] if state.delta is not None else np.zeros((V, 6))) if with_delta else None
        R_X, t_X = self.corrected_X(delta, views)
        intr, dist = self.camera.split(state.camera)
        q_B = self.target_points(state, views) @ state.R_B.T  # R_B p, (V, N, 3)
        p_tracked = q_B + state.t_B
        p_world = np.matmul(p_tracked, R_X.transpose(0, 2, 1)) + t_X[:, None, :]
        q_A = (p_world @ state.R_A.T).reshape(-1, 3)
        p_camera = q_A + state.t_A
        if not jacobians:
            uv = project_points(p_camera, intr, dist)
            return uv.reshape(V, N, 2) - observed, None
        uv, jac = project_points(p_camera, intr, dist, return_jacobians=True)
        r = uv.reshape(V, N, 2) - observed
        d_points = jac.d_points  # (V N, 2, 3)
        blocks = _camera_columns(self.camera, jac)
        if self.estimate_B or self.warp_basis is not None:
            # d uv / d p_tracked = d_points R_A R_X_i
            M = np.matmul(state.R_A[None], R_X)  # (V, 3, 3)
            a = np.matmul(d_points.reshape(V, N * 2, 3), M).reshape(V * N, 2, 3)
        if self.warp_basis is not None:
            b = a @ state.R_B[:, 2]  # (V N, 2)
            blocks.append(b[:, :, None] * self.warp_basis[views].reshape(-1, 1, 2))
        blocks.append(_cross(q_A[:, None, :], d_points))
        blocks.append(d_points)
        if self.estimate_B:
            blocks.append(_cross(q_B.reshape(-1, 1, 3), a))
            blocks.append(a)
        if with_delta:
            blocks.extend(self._delta_columns(d_points, state.R_A, R_X, t_X, p_world, delta, V, N))
        return r, _assemble(self.camera, jac, blocks).reshape(V, N, 2, -1)

    def _delta_columns(self, d_points, R_A, R_X, t_X, p_mid, delta, V, N):
        """``d uv / d w_i`` and ``d uv / d tau_i`` (each (V N, 2, 3)); ``R_X, t_X``
        corrected, ``p_mid = X_i B p`` (V, N, 3)."""
        a_mid = np.matmul(d_points.reshape(V, 2 * N, 3), R_A)  # d uv / d p_mid, (V, 2N, 3)
        if not self.X_is_inverse:
            # p_world = exp([w]x) R_i q + t_i + tau with v = exp([w]x) R_i q:
            # d/dw = -[v]x J_l(w), and the row d^T (-[v]x) is (v x d)^T
            v = (p_mid - t_X[:, None, :]).reshape(V, N, 1, 3)
            d_w = np.matmul(_cross(v, a_mid.reshape(V, N, 2, 3)).reshape(V, 2 * N, 3), so3_left_jacobian(delta[:, :3]))
            d_tau = a_mid
        else:
            # p_tracked = R_i^T exp(-[w]x) (q - t_i - tau) with s = exp(-[w]x)(q - t_i - tau) = R_i p_tracked:
            # d/dw = R_i^T [s]x J_l(-w), and the row b^T [s]x is -(s x b)^T
            R_meas_T = np.matmul(R_X, rodrigues_to_matrix(delta[:, :3]))  # R_i^T = (corrected R_X) exp([w]x)
            b = np.matmul(a_mid, R_meas_T)  # (V, 2N, 3)
            s = np.matmul(p_mid, R_meas_T)  # s = R_i p_tracked, rows (V, N, 3)
            d_w = -np.matmul(
                _cross(s.reshape(V, N, 1, 3), b.reshape(V, N, 2, 3)).reshape(V, 2 * N, 3),
                so3_left_jacobian(-delta[:, :3]),
            )
            d_tau = -np.matmul(a_mid, R_X)
        return [d_w.reshape(V * N, 2, 3), d_tau.reshape(V * N, 2, 3)]

    def retract(self, state: ChainState, d_shared: np.ndarray, d_views=None) -> ChainState:
        nc = self.camera.n_free
        camera = state.camera + self.camera.select @ d_shared[:nc]
        k = nc
        warp = state.warp
        if self.warp_basis is not None:
            warp = warp + d_shared[k : k + 2]
            k += 2
        R_A = rodrigues_to_matrix(d_shared[k : k + 3]) @ state.R_A
        t_A = state.t_A + d_shared[k + 3 : k + 6]
        k += 6
        R_B, t_B = state.R_B, state.t_B
        if self.estimate_B:
            R_B = rodrigues_to_matrix(d_shared[k : k + 3]) @ R_B
            t_B = t_B + d_shared[k + 3 : k + 6]
        delta = state.delta
        if self.pose_weight is not None and d_views is not None:
            delta = (delta if delta is not None else 0.0) + d_views
        return ChainState(camera, warp, R_A, t_A, R_B, t_B, delta)


# --------------------------------------------------------------------------- normal equations


@dataclass(frozen=True)
class NormalEquations:
    """Blocks of ``J^T W J`` and ``J^T W r`` at one linearisation point.

    U (P, P), g_shared (P,); per view W (V, P, 6), Vb (V, 6, 6), g_views (V, 6)
    (None without view blocks).
    """

    U: np.ndarray
    g_shared: np.ndarray
    W: np.ndarray | None = None
    Vb: np.ndarray | None = None
    g_views: np.ndarray | None = None

    @property
    def has_views(self) -> bool:
        return self.W is not None and self.Vb is not None and self.g_views is not None

    def view_blocks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(W, Vb, g_views)``.

        Raises
        ------
        ValueError
            If these normal equations have no view blocks (exact known poses).
        """
        if self.W is None or self.Vb is None or self.g_views is None:
            raise ValueError("these normal equations have no per-view blocks")
        return self.W, self.Vb, self.g_views


def normal_equations(r, J, weights, n_shared: int) -> NormalEquations:
    """Form the blocks from residuals (V, N, 2), the jacobian (V, N, 2, P [+ 6])
    and point weights (V, N) (zero for padded or rejected points).

    One batched (V, T, 2N) x (V, 2N, T) product gives every view's block of
    ``J^T W J``; the shared block is their sum. Per-view products stay small,
    so BLAS does not spread them over threads (which is slower here).
    """
    V, N = weights.shape
    T = J.shape[3]
    Jr = J.reshape(V, 2 * N, T)
    w_rows = np.repeat(weights, 2, axis=1)  # (V, 2N): u and v rows of a point share its weight
    JwT = (Jr * w_rows[..., None]).transpose(0, 2, 1)  # (V, T, 2N)
    H = np.matmul(JwT, Jr)  # (V, T, T)
    g = np.matmul(JwT, r.reshape(V, 2 * N, 1))[..., 0]  # (V, T)
    P = n_shared
    if T == P:
        return NormalEquations(H.sum(axis=0), g.sum(axis=0))
    return NormalEquations(H[:, :P, :P].sum(axis=0), g[:, :P].sum(axis=0), H[:, :P, P:], H[:, P:, P:], g[:, P:])


def _schur(U, W, V_inv):
    """``S = U - sum_i W_i V_i^-1 W_i^T`` and ``Y_i = W_i V_i^-1``."""
    Y = np.matmul(W, V_inv)  # (V, P, 6)
    return U - np.matmul(Y, W.transpose(0, 2, 1)).sum(axis=0), Y


def _solve_damped(ne: NormalEquations, mu: float, D_shared, D_views):
    """Solve ``(J^T W J + mu D) d = -g`` by the Schur complement on the pose blocks."""
    # seed eq. 1.98 (Levenberg-Marquardt), with Marquardt's D = diag(J^T W J)
    U = ne.U + np.diag(mu * D_shared)
    if not ne.has_views:
        return np.linalg.solve(U, -ne.g_shared), None
    W, Vb, g_views = ne.view_blocks()
    Vd = Vb.copy()
    idx = np.arange(6)
    Vd[:, idx, idx] += mu * D_views
    V_inv = np.linalg.inv(Vd)  # (V, 6, 6), batched
    S, Y = _schur(U, W, V_inv)
    rhs = -ne.g_shared + np.matmul(Y, g_views[..., None]).sum(axis=0)[:, 0]
    d_shared = np.linalg.solve(S, rhs) if len(rhs) else np.zeros(0)
    WT_d = np.matmul(d_shared, W)  # (V, 6)
    d_views = -np.matmul(V_inv, (g_views + WT_d)[..., None])[..., 0]
    return d_shared, d_views


def marginal_information(ne: NormalEquations):
    """Schur complement ``S = U - sum W V^-1 W^T`` (information of the shared block
    with the poses marginalised) and the batched ``V^-1`` (or None)."""
    if not ne.has_views:
        return ne.U, None
    W, Vb, _ = ne.view_blocks()
    try:
        V_inv = np.linalg.inv(Vb)
    except np.linalg.LinAlgError:  # a view whose pose its points do not fix
        V_inv = np.linalg.pinv(Vb)
    S, _ = _schur(ne.U, W, V_inv)
    return S, V_inv


# --------------------------------------------------------------------------- solver


@dataclass(frozen=True)
class BundleSolution:
    """Outcome of :func:`solve`.

    state : the solution; cost : ``1/2 sum rho(s)`` there (plus the pose prior's
    ``1/2 sum delta^T Lambda delta`` if the problem has one); residuals (V, N, 2);
    weights (V, N) the final IRLS point weights (0 for masked points);
    normal_equations at the solution (undamped, prior included); iterations; status
    (``"cost"``, ``"gradient"``, ``"step"``, ``"max_iterations"``, ``"diverged"``).
    """

    state: Any
    cost: float
    residuals: np.ndarray
    weights: np.ndarray
    normal_equations: NormalEquations
    iterations: int
    status: str


def _cost_and_weights(r, mask, loss, scale):
    s = np.einsum("vnk,vnk->vn", r, r)
    if not np.isfinite(s.sum()):
        # also a masked point behind the camera: keep every row finite
        return math.inf, None
    s = s * mask
    value, weight = robust.rho(s, loss, scale)
    return 0.5 * float(value.sum()), weight * mask


#: Views evaluated together. Chunks keep each jacobian block (~0.8 MB for 9x6
#: boards) in cache: at 1000 views one whole-problem jacobian (12 MB) made an
#: iteration memory-bound and ~2x slower per point than at 100 views.
VIEW_CHUNK = 64


def pose_prior_diagonal(problem) -> np.ndarray | None:
    """``diag(Lambda)`` (6,) of a problem's pose-correction prior (pixel^2 per
    rad^2, per m^2), or None without one."""
    weight = getattr(problem, "pose_weight", None)
    if weight is None:
        return None
    return np.repeat(np.asarray(weight, dtype=float), 3)


def pose_prior_cost(problem, state) -> float:
    """``1/2 sum_i delta_i^T Lambda delta_i`` (pixel^2), 0 without a prior."""
    lam = pose_prior_diagonal(problem)
    if lam is None or state.delta is None:
        return 0.0
    return 0.5 * float(np.sum(lam * state.delta * state.delta))


def _with_prior(problem, state, cost, ne):
    """Cost and normal equations with the pose prior added to the view blocks."""
    lam = pose_prior_diagonal(problem)
    if lam is None or ne is None or not math.isfinite(cost):
        return cost, ne
    delta = state.delta if state.delta is not None else np.zeros(ne.g_views.shape)
    Vb = ne.Vb.copy()
    idx = np.arange(6)
    Vb[:, idx, idx] += lam
    return cost + pose_prior_cost(problem, state), replace(ne, Vb=Vb, g_views=ne.g_views + lam * delta)


def _linearize(problem, state, loss, loss_scale, chunk: int = VIEW_CHUNK):
    """Cost, residuals (V, N, 2), IRLS weights (V, N) and normal equations at
    ``state``, evaluated ``chunk`` views at a time (cost inf if not finite).
    A pose prior (:class:`ChainBundle` ``pose_weight``) is in the cost and the
    normal equations, not in the residuals."""
    V = problem.mask.shape[0]
    P = problem.n_shared
    if V <= chunk:
        r, J = problem.evaluate(state, True)
        cost, w = _cost_and_weights(r, problem.mask, loss, loss_scale)
        ne = normal_equations(r, J, w, P) if math.isfinite(cost) else None
        cost, ne = _with_prior(problem, state, cost, ne)
        return cost, r, w, ne
    cost = 0.0
    rs, ws, nes = [], [], []
    for start in range(0, V, chunk):
        views = slice(start, min(V, start + chunk))
        r, J = problem.evaluate(state, True, views)
        c, w = _cost_and_weights(r, problem.mask[views], loss, loss_scale)
        if not math.isfinite(c):
            return math.inf, None, None, None
        cost += c
        rs.append(r)
        ws.append(w)
        nes.append(normal_equations(r, J, w, P))
    ne = NormalEquations(
        np.sum([n.U for n in nes], axis=0),
        np.sum([n.g_shared for n in nes], axis=0),
        *(
            (
                np.concatenate([n.W for n in nes]),
                np.concatenate([n.Vb for n in nes]),
                np.concatenate([n.g_views for n in nes]),
            )
            if nes[0].W is not None
            else ()
        ),
    )
    cost, ne = _with_prior(problem, state, cost, ne)
    return cost, np.concatenate(rs), np.concatenate(ws), ne


def _gauss_newton_decrement(ne: NormalEquations, D_shared, D_views) -> float:
    """Cost decrease the undamped quadratic model predicts, ``-g^T d / 2``."""
    Ds = np.where(D_shared > 0, D_shared, 1.0)
    Dv = np.where(D_views > 0, D_views, 1.0) if D_views is not None else None
    try:
        d_shared, d_views = _solve_damped(ne, 1e-12, Ds, Dv)  # damping only against singularity
    except np.linalg.LinAlgError:
        return math.inf
    decrement = -0.5 * float(d_shared @ ne.g_shared)
    if d_views is not None:
        decrement -= 0.5 * float(np.sum(d_views * ne.g_views))
    return decrement if math.isfinite(decrement) else math.inf


def solve(
    problem,
    state,
    *,
    loss: str | None = None,
    loss_scale: float = 1.0,
    max_iterations: int = 100,
    ftol: float = 1e-10,
    gtol: float = 1e-10,
    initial_damping: float = 1e-4,
) -> BundleSolution:
    """Levenberg-Marquardt over a :class:`PlanarBundle` or :class:`ChainBundle`.

    Marquardt's scaling ``D = diag(J^T W J)`` (running maximum, as MINPACK) and
    Nielsen's damping schedule (Madsen, Nielsen & Tingleff 2004, alg. 3.16), as
    the seed's dense :func:`camcal_ros.core.optimize.levenberg_marquardt`;
    robust losses by iteratively reweighted least squares.

    Stops when an accepted step lowers the cost by at most ``ftol * cost`` and
    the Gauss-Newton model predicts no more than that either (``"cost"``); when
    ``max_i |g_i| / sqrt(D_i * 2 cost) <= gtol`` (``"gradient"``: every column is
    orthogonal to the residual); when no step lowers the cost even with huge
    damping (``"step"``: the minimum to rounding); or after ``max_iterations``
    accepted steps (``"max_iterations"``, not converged).
    """
    mask = problem.mask
    P = problem.n_shared
    cost, r, w, ne = _linearize(problem, state, loss, loss_scale)
    if not math.isfinite(cost):
        ne = NormalEquations(np.zeros((P, P)), np.zeros(P))
        return BundleSolution(state, cost, r, np.zeros(mask.shape), ne, 0, "diverged")
    D_shared = np.maximum(np.diag(ne.U), 0.0)
    D_views = np.maximum(np.diagonal(ne.Vb, axis1=1, axis2=2), 0.0) if ne.Vb is not None else None
    mu = initial_damping
    nu = 2.0
    status = "max_iterations"
    iterations = 0
    while iterations < max_iterations:
        Ds = np.where(D_shared > 0, D_shared, 1.0)
        Dv = np.where(D_views > 0, D_views, 1.0) if D_views is not None else None
        gnorm = np.abs(ne.g_shared) / np.sqrt(Ds * 2.0 * max(cost, 1e-300))
        gmax = float(gnorm.max()) if gnorm.size else 0.0
        if Dv is not None:
            gmax = max(gmax, float((np.abs(ne.g_views) / np.sqrt(Dv * 2.0 * max(cost, 1e-300))).max()))
        if gmax <= gtol:
            status = "gradient"
            break
        try:
            d_shared, d_views = _solve_damped(ne, mu, Ds, Dv)
        except np.linalg.LinAlgError:
            d_shared = None
        if d_shared is not None and np.all(np.isfinite(d_shared)) and (d_views is None or np.all(np.isfinite(d_views))):
            new_state = problem.retract(state, d_shared, d_views)
            cost_new, r_new, w_new, ne_new = _linearize(problem, new_state, loss, loss_scale)
            predicted = 0.5 * (d_shared @ (mu * Ds * d_shared - ne.g_shared))
            if d_views is not None and Dv is not None:
                predicted += 0.5 * float(np.sum(d_views * (mu * Dv * d_views - ne.view_blocks()[2])))
        else:
            cost_new = math.inf
        if cost_new < cost:
            gain = (cost - cost_new) / predicted if predicted > 0 else 1.0
            flat = (cost - cost_new) <= ftol * cost
            state, r, cost, w, ne = new_state, r_new, cost_new, w_new, ne_new
            D_shared = np.maximum(D_shared, np.diag(ne.U))
            if D_views is not None:
                D_views = np.maximum(D_views, np.diagonal(ne.Vb, axis1=1, axis2=2))
            iterations += 1
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
            nu = 2.0
            if flat and _gauss_newton_decrement(ne, D_shared, D_views) <= ftol * cost:
                # a small step is not enough (heavily damped steps crawl along
                # valleys): stop only when the undamped model has nothing left
                status = "cost"
                break
        else:
            mu *= nu
            nu *= 2.0
            if mu > 1e12:
                # no damped step lowers the cost: we sit on the minimum to rounding
                status = "step"
                break
    return BundleSolution(state, cost, r, w, ne, iterations, status)
