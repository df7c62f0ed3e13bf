"""Sparse bundle adjustment of a camera rig: N cameras, one shared board pose per view.

Two problems, both solved by :func:`camcal_ros.core.bundle.solve` (the same
Levenberg-Marquardt and Schur complement as the single camera):

Planar rig (:class:`RigPlanarBundle`)
-------------------------------------
Camera ``k`` sees the board of rig view ``i`` at
``p_k = T_camk_cam0 @ T_cam0_target_i @ p_target``. The unknowns are every
camera's free intrinsics and distortion, one ``T_camk_cam0`` per camera
``k >= 1`` (camera 0's optical frame is the rig frame, so there is no gauge
freedom) and one ``T_cam0_target_i`` per view. A view's residuals (the points of
every camera that saw it) depend on the shared block and on that view's pose
only, so ``J^T J`` is the arrow matrix of :mod:`camcal_ros.core.bundle`::

    [ U    W_1  W_2  ... ]   U   (P, P)  P = sum_k P_k + 6 (K - 1)
    [ W_1' V_1           ]   W_i (P, 6)
    [ W_2'      V_2      ]   V_i (6, 6)  pose of view i in camera 0's frame
    [ ...            ... ]

with the pose blocks eliminated by the Schur complement (Triggs et al. 2000,
section 6.1). ``U`` is itself block-sparse (a camera's intrinsics never meet
another camera's), which at N <= 10 cameras is not worth exploiting: ``P``
stays below ~200.

Layout: a view's points are ``(K N_max)`` slots, camera ``k`` in slots
``[k N_max, (k + 1) N_max)``; the slots of a camera that did not see the view
are masked (zero weight, and their residual and jacobian rows are zeroed so a
padded point behind that camera cannot poison the cost).

Known-pose rig (:class:`RigChainBundle`)
----------------------------------------
Every observation ``j`` is one camera ``c_j`` at one time with a tracked pose:
``p = A_{c_j} X_j B p_target`` with eye-to-hand ``A_k = T_camk_world``,
``X_j = T_world_tracked_j``, ``B = T_tracked_target``, or eye-in-hand
``A_k = T_camk_tracked``, ``X_j = T_tracked_world_j``, ``B = T_world_target``
(the ``A X B`` of :class:`camcal_ros.core.bundle.ChainBundle`, one ``A`` per
camera). ``B`` is shared by every camera, and the tracked poses put all the
cameras in one frame: cameras that never see the board at the same time are
still calibrated relative to each other. With exact poses there are no
per-view unknowns, so ``J^T J`` is the dense ``U`` alone. With tracked-pose
noise modelled (``pose_weight``) every observation gets a 6-dof correction
``delta_j`` of its ``T_world_tracked_j`` with a Gaussian prior, and those are
the view blocks of the arrow matrix above (``V_j (6, 6)`` plus the prior
``Lambda``, eliminated by the Schur complement): exactly the single camera's
:class:`~camcal_ros.core.bundle.ChainBundle`, which evaluates each camera's
observations here.

Perturbations (as :mod:`camcal_ros.core.bundle`): ``R <- exp([w]x) R`` (``w``
radians about the destination frame's axes), ``t <- t + dt`` (metres), so
``d(R p)/dw = -[R p]x``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .bundle import CameraParameterization, ChainBundle, ChainState, _assemble, _camera_columns, _cross
from .projection import project_points
from .transforms import rodrigues_to_matrix

__all__ = ["RigPlanarBundle", "RigPlanarState", "RigChainBundle", "RigChainState", "camera_offsets"]


def camera_offsets(cameras: tuple[CameraParameterization, ...]) -> list[int]:
    """Start of each camera's free parameters in the shared vector (cameras come first)."""
    offsets, k = [], 0
    for param in cameras:
        offsets.append(k)
        k += param.n_free
    return offsets


def _camera_block(param: CameraParameterization, jac) -> np.ndarray | None:
    """``d uv / d free camera parameters`` (n, 2, P_k), None for a fixed camera."""
    blocks = _camera_columns(param, jac)
    if not blocks:
        return None
    return _assemble(param, jac, blocks)


def _zero_unobserved(r: np.ndarray, J: np.ndarray | None, mask: np.ndarray):
    """Zero the residual and jacobian rows of masked (padded) points: projected
    through a camera that did not see the view they may be NaN (behind it)."""
    r = np.where(mask[..., None], r, 0.0)
    if J is not None:
        J = np.where(mask[..., None, None], J, 0.0)
    return r, J


# --------------------------------------------------------------------------- planar rig


@dataclass(frozen=True)
class RigPlanarState:
    """Unknowns of a planar rig.

    cameras : tuple of (5 + K_k,) full camera vectors;
    R_cam_cam0 : (K, 3, 3), t_cam_cam0 : (K, 3) metres, ``T_camk_cam0`` (index 0 the identity);
    R_cam0_target : (V, 3, 3), t_cam0_target : (V, 3) metres.
    """

    cameras: tuple[np.ndarray, ...]
    R_cam_cam0: np.ndarray
    t_cam_cam0: np.ndarray
    R_cam0_target: np.ndarray
    t_cam0_target: np.ndarray


@dataclass(frozen=True)
class RigPlanarBundle:
    """Residuals and jacobians of the planar rig (module docstring).

    Attributes
    ----------
    object_points : (V, K N, 3) array
        Target-frame points, camera ``k`` in slots ``[k N, (k + 1) N)`` (metres).
    observed : (V, K N, 2) array
        Pixels.
    mask : (V, K N) bool array
        Real, observed points.
    cameras : tuple of CameraParameterization
        One per camera (a fixed camera has no free parameters).
    camera_names : tuple of str
        Prefixes of the parameter names.
    """

    object_points: np.ndarray
    observed: np.ndarray
    mask: np.ndarray
    cameras: tuple[CameraParameterization, ...]
    camera_names: tuple[str, ...]
    has_view_blocks = True
    n_view = 6
    warp_basis = None

    @property
    def n_cameras(self) -> int:
        return len(self.cameras)

    @property
    def points_per_camera(self) -> int:
        return self.object_points.shape[1] // self.n_cameras

    @property
    def n_shared(self) -> int:
        return sum(c.n_free for c in self.cameras) + 6 * (self.n_cameras - 1)

    def extrinsic_offset(self, k: int) -> int:
        """Start of ``T_camk_cam0``'s 6 parameters (``k >= 1``) in the shared vector."""
        return sum(c.n_free for c in self.cameras) + 6 * (k - 1)

    @property
    def shared_names(self) -> tuple[str, ...]:
        names: tuple[str, ...] = ()
        for name, param in zip(self.camera_names, self.cameras):
            names += tuple(f"{name}.{n}" for n in param.free_names)
        for name in self.camera_names[1:]:
            names += tuple(f"T_{name}_{self.camera_names[0]}.{a}" for a in ("rx", "ry", "rz", "tx", "ty", "tz"))
        return names

    def camera_mask(self, k: int) -> np.ndarray:
        """(V, K N) bool: the slots of camera ``k``."""
        N = self.points_per_camera
        slots = np.zeros(self.mask.shape[1], dtype=bool)
        slots[k * N : (k + 1) * N] = True
        return self.mask & slots

    def with_mask(self, mask: np.ndarray) -> RigPlanarBundle:
        return replace(self, mask=mask)

    def select_views(self, views: np.ndarray) -> RigPlanarBundle:
        """The problem restricted to ``views`` (index array)."""
        return replace(
            self, object_points=self.object_points[views], observed=self.observed[views], mask=self.mask[views]
        )

    def evaluate(self, state: RigPlanarState, jacobians: bool = True, views=slice(None)):
        """Residuals ``(V, K N, 2)`` and, if asked, the jacobian ``(V, K N, 2, P + 6)``:
        shared columns first (cameras, then extrinsics), then the view's pose."""
        observed = self.observed[views]
        V, KN = observed.shape[:2]
        N = self.points_per_camera
        P = self.n_shared
        R_i = state.R_cam0_target[views]
        t_i = state.t_cam0_target[views]
        r = np.zeros((V, KN, 2))
        J = np.zeros((V, KN, 2, P + 6)) if jacobians else None
        offsets = camera_offsets(self.cameras)
        for k, param in enumerate(self.cameras):
            sl = slice(k * N, (k + 1) * N)
            intr, dist = param.split(state.cameras[k])
            R_k, t_k = state.R_cam_cam0[k], state.t_cam_cam0[k]
            s = np.matmul(self.object_points[views, sl], R_i.transpose(0, 2, 1))  # R_i p, (V, N, 3)
            q = (s + t_i[:, None, :]) @ R_k.T  # R_k p_cam0
            p_k = (q + t_k).reshape(-1, 3)
            if not jacobians:
                uv = project_points(p_k, intr, dist)
                r[:, sl] = uv.reshape(V, N, 2) - observed[:, sl]
                continue
            uv, jac = project_points(p_k, intr, dist, return_jacobians=True)
            r[:, sl] = uv.reshape(V, N, 2) - observed[:, sl]
            d_points = jac.d_points  # (V N, 2, 3)
            assert J is not None
            Jk = J[:, sl].reshape(V * N, 2, P + 6)
            cam = _camera_block(param, jac)
            if cam is not None:
                Jk[:, :, offsets[k] : offsets[k] + param.n_free] = cam
            if k >= 1:
                e = self.extrinsic_offset(k)
                Jk[:, :, e : e + 3] = _cross(q.reshape(-1, 1, 3), d_points)  # row d^T (-[q]x) = (q x d)^T
                Jk[:, :, e + 3 : e + 6] = d_points
            a = d_points @ R_k  # d uv / d p_cam0
            Jk[:, :, P : P + 3] = _cross(s.reshape(-1, 1, 3), a)
            Jk[:, :, P + 3 :] = a
            J[:, sl] = Jk.reshape(V, N, 2, P + 6)
        return _zero_unobserved(r, J, self.mask[views])

    def retract(self, state: RigPlanarState, d_shared: np.ndarray, d_views: np.ndarray) -> RigPlanarState:
        offsets = camera_offsets(self.cameras)
        cameras = tuple(
            c + p.select @ d_shared[o : o + p.n_free] for c, p, o in zip(state.cameras, self.cameras, offsets)
        )
        R_k, t_k = state.R_cam_cam0.copy(), state.t_cam_cam0.copy()
        for k in range(1, self.n_cameras):
            e = self.extrinsic_offset(k)
            R_k[k] = rodrigues_to_matrix(d_shared[e : e + 3]) @ R_k[k]
            t_k[k] = t_k[k] + d_shared[e + 3 : e + 6]
        dR = rodrigues_to_matrix(d_views[:, :3])
        return RigPlanarState(
            cameras, R_k, t_k, np.matmul(dR, state.R_cam0_target), state.t_cam0_target + d_views[:, 3:]
        )


# --------------------------------------------------------------------------- known-pose rig


@dataclass(frozen=True)
class RigChainState:
    """Unknowns of a known-pose rig.

    cameras : tuple of (5 + K_k,) full camera vectors;
    R_A : (K, 3, 3), t_A : (K, 3) metres, one ``A_k`` per camera (module docstring);
    R_B : (3, 3), t_B : (3,) metres, the shared target offset;
    delta : (M, 6) or None, the correction ``(w rad, tau m)`` of each
    observation's tracked pose ``T_world_tracked_j`` when pose noise is modelled
    (:class:`camcal_ros.core.bundle.ChainBundle`'s convention).
    """

    cameras: tuple[np.ndarray, ...]
    R_A: np.ndarray
    t_A: np.ndarray
    R_B: np.ndarray
    t_B: np.ndarray
    delta: np.ndarray | None = None


@dataclass(frozen=True)
class RigChainBundle:
    """Residuals and jacobians of ``p = A_{c_j} X_j B p_target`` (module docstring).

    Each camera's observations are a :class:`camcal_ros.core.bundle.ChainBundle`
    (the single camera's residuals and jacobians, so the two cannot drift
    apart); this class places their columns in the rig's shared vector.

    Attributes
    ----------
    object_points : (M, N, 3) array
        Target-frame points per observation (padded), metres.
    observed : (M, N, 2) array
        Pixels.
    mask : (M, N) bool array
    camera_index : (M,) int array
        Which camera made each observation.
    R_X : (M, 3, 3) array, t_X : (M, 3) array
        The known ``X_j`` as measured (metres); eye-in-hand ``X_j = inv(T_world_tracked_j)``.
    cameras : tuple of CameraParameterization
    camera_names : tuple of str
    estimate_B : bool
        Whether the target offset ``B`` is free.
    A_name, B_name : str
        Frame names for the parameter names (``"world"``, ``"tracked_target"``...).
    pose_weight : (2,) array or None
        ``(lambda_rot, lambda_trans)``, pixel^2 per rad^2 and per m^2: prior
        weight of one correction per observation of its tracked pose (the view
        blocks, 6 columns each); None: the poses are exact, no view blocks.
    X_is_inverse : bool
        Eye-in-hand: the correction perturbs ``T_world_tracked_j``, not ``X_j``.
    """

    object_points: np.ndarray
    observed: np.ndarray
    mask: np.ndarray
    camera_index: np.ndarray
    R_X: np.ndarray
    t_X: np.ndarray
    cameras: tuple[CameraParameterization, ...]
    camera_names: tuple[str, ...]
    estimate_B: bool = True
    A_name: str = "world"
    B_name: str = "T_tracked_target"
    pose_weight: np.ndarray | None = None
    X_is_inverse: bool = False
    warp_basis = None

    @property
    def has_view_blocks(self) -> bool:
        return self.pose_weight is not None

    @property
    def n_view(self) -> int:
        return 6 if self.pose_weight is not None else 0

    @property
    def n_cameras(self) -> int:
        return len(self.cameras)

    @property
    def n_shared(self) -> int:
        return sum(c.n_free for c in self.cameras) + 6 * self.n_cameras + (6 if self.estimate_B else 0)

    def A_offset(self, k: int) -> int:
        return sum(c.n_free for c in self.cameras) + 6 * k

    @property
    def B_offset(self) -> int:
        return self.A_offset(self.n_cameras)

    @property
    def shared_names(self) -> tuple[str, ...]:
        axes = ("rx", "ry", "rz", "tx", "ty", "tz")
        names: tuple[str, ...] = ()
        for name, param in zip(self.camera_names, self.cameras):
            names += tuple(f"{name}.{n}" for n in param.free_names)
        for name in self.camera_names:
            names += tuple(f"T_{name}_{self.A_name}.{a}" for a in axes)
        if self.estimate_B:
            names += tuple(f"{self.B_name}.{a}" for a in axes)
        return names

    def camera_mask(self, k: int) -> np.ndarray:
        """(M, N) bool: the points of camera ``k``'s observations."""
        return self.mask & (self.camera_index == k)[:, None]

    def with_mask(self, mask: np.ndarray) -> RigChainBundle:
        return replace(self, mask=mask)

    def select_views(self, views: np.ndarray) -> RigChainBundle:
        """The problem restricted to the observations ``views`` (index array)."""
        return replace(
            self,
            object_points=self.object_points[views],
            observed=self.observed[views],
            mask=self.mask[views],
            camera_index=self.camera_index[views],
            R_X=self.R_X[views],
            t_X=self.t_X[views],
        )

    def camera_problem(self, k: int, rows: np.ndarray) -> ChainBundle:
        """The single-camera :class:`ChainBundle` of camera ``k``'s observations ``rows``."""
        return ChainBundle(
            self.object_points[rows],
            self.observed[rows],
            self.mask[rows],
            self.cameras[k],
            self.R_X[rows],
            self.t_X[rows],
            estimate_B=self.estimate_B,
            pose_weight=self.pose_weight,
            X_is_inverse=self.X_is_inverse,
        )

    def corrected_X(self, delta: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """``R_X, t_X`` (M, 3, 3), (M, 3) with the pose corrections ``delta`` (M, 6) applied."""
        return self.camera_problem(0, np.arange(self.mask.shape[0])).corrected_X(delta)

    def evaluate(self, state: RigChainState, jacobians: bool = True, views=slice(None)):
        """Residuals ``(M, N, 2)`` and, if asked, the jacobian ``(M, N, 2, P [+ 6])``
        (shared columns, then the observation's pose correction when modelled)."""
        rows_all = np.arange(self.mask.shape[0])[views]
        M, N = len(rows_all), self.observed.shape[1]
        P = self.n_shared
        nv = self.n_view
        cam_of = self.camera_index[rows_all]
        r = np.zeros((M, N, 2))
        J = np.zeros((M, N, 2, P + nv)) if jacobians else None
        offsets = camera_offsets(self.cameras)
        delta = state.delta if self.pose_weight is not None else None
        if self.pose_weight is not None and delta is None:
            delta = np.zeros((self.mask.shape[0], 6))
        for k, param in enumerate(self.cameras):
            local = np.flatnonzero(cam_of == k)
            if not len(local):
                continue
            rows = rows_all[local]
            sub = self.camera_problem(k, rows)
            sub_state = ChainState(
                state.cameras[k],
                np.zeros(2),
                state.R_A[k],
                state.t_A[k],
                state.R_B,
                state.t_B,
                None if delta is None else delta[rows],
            )
            rk, Jk = sub.evaluate(sub_state, jacobians)
            r[local] = rk
            if J is None:
                continue
            # ChainBundle's columns: camera's free parameters, A (6), B (6 if estimated), correction (6)
            c = param.n_free
            J[local, :, :, offsets[k] : offsets[k] + c] = Jk[..., :c]
            e = self.A_offset(k)
            J[local, :, :, e : e + 6] = Jk[..., c : c + 6]
            col = c + 6
            if self.estimate_B:
                J[local, :, :, self.B_offset : self.B_offset + 6] = Jk[..., col : col + 6]
                col += 6
            if nv:
                J[local, :, :, P:] = Jk[..., col : col + 6]
        return _zero_unobserved(r, J, self.mask[views])

    def retract(self, state: RigChainState, d_shared: np.ndarray, d_views=None) -> RigChainState:
        offsets = camera_offsets(self.cameras)
        cameras = tuple(
            c + p.select @ d_shared[o : o + p.n_free] for c, p, o in zip(state.cameras, self.cameras, offsets)
        )
        R_A, t_A = state.R_A.copy(), state.t_A.copy()
        for k in range(self.n_cameras):
            e = self.A_offset(k)
            R_A[k] = rodrigues_to_matrix(d_shared[e : e + 3]) @ R_A[k]
            t_A[k] = t_A[k] + d_shared[e + 3 : e + 6]
        R_B, t_B = state.R_B, state.t_B
        if self.estimate_B:
            b = self.B_offset
            R_B = rodrigues_to_matrix(d_shared[b : b + 3]) @ R_B
            t_B = t_B + d_shared[b + 3 : b + 6]
        delta = state.delta
        if self.pose_weight is not None and d_views is not None:
            delta = (delta if delta is not None else 0.0) + d_views
        return RigChainState(cameras, R_A, t_A, R_B, t_B, delta)
