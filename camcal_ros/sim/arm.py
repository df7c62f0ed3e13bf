"""A simulated 6-joint arm: DH kinematics, inverse kinematics to key poses, and its ``/tf`` tree.

Frames (what ``robot_state_publisher`` publishes for a UR-like arm)::

    world --static--> base_link --q1--> shoulder_link --q2--> upper_arm_link --q3--> forearm_link
          --q4--> wrist_1_link --q5--> wrist_2_link --q6--> wrist_3_link --static--> tool0

six dynamic edges on ``/tf`` (one per joint) and two static ones on
``/tf_static``; ``tool0`` is the tracked frame. ``T_a_b`` maps points of ``b``
into ``a`` throughout.

Kinematics: standard Denavit-Hartenberg, ``T_{i-1,i}(q_i) = Rz(q_i) Tz(d_i)
Tx(a_i) Rx(alpha_i)`` (Denavit & Hartenberg 1955; Craig's "Introduction to
Robotics", sec. 3.4 uses the modified convention, this is the classic one),
with Universal Robots' published UR10e parameters (reach 1.3 m), so link
frames are the DH frames, not the URDF's (a simulation only needs a
consistent chain). Inverse kinematics by damped least squares on the
geometric Jacobian (Wampler 1986; Buss 2004), from several seeds, keeping the
solution nearest the previous key's joints so the arm moves smoothly.

Pose error of a real arm lives in its joints (encoder and calibration
errors): :func:`build_arm_motion` adds one joint-angle error per key pose,
held while the arm dwells and blended while it moves (as
:mod:`camcal_ros.sim.trajectory` does for flange poses), and publishes the
erroneous joint transforms while the images show the true ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import ConfigurationError
from ..core.transforms import matrix_to_rodrigues, rodrigues_to_matrix

__all__ = [
    "LINK_FRAMES",
    "TOOL_FRAME",
    "DhLink",
    "UR10E",
    "Arm",
    "ArmMotion",
    "JointSample",
    "build_arm_motion",
]

#: Link frames from the base to the last joint's frame.
LINK_FRAMES = (
    "base_link",
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)
#: The tracked frame (a static child of the last link, as URDFs name the flange).
TOOL_FRAME = "tool0"


@dataclass(frozen=True)
class DhLink:
    """Classic DH parameters of one revolute joint: offset ``d`` and length ``a`` (m), twist ``alpha`` (rad)."""

    d: float
    a: float
    alpha: float


#: Universal Robots UR10e, DH parameters as the vendor publishes them.
UR10E = (
    DhLink(0.1807, 0.0, math.pi / 2),
    DhLink(0.0, -0.6127, 0.0),
    DhLink(0.0, -0.57155, 0.0),
    DhLink(0.17415, 0.0, math.pi / 2),
    DhLink(0.11985, 0.0, -math.pi / 2),
    DhLink(0.11655, 0.0, 0.0),
)


def _dh(q: float, link: DhLink) -> np.ndarray:
    """``T_{i-1,i} = Rz(q) Tz(d) Tx(a) Rx(alpha)``."""
    cq, sq = math.cos(q), math.sin(q)
    ca, sa = math.cos(link.alpha), math.sin(link.alpha)
    return np.array(
        [
            [cq, -sq * ca, sq * sa, link.a * cq],
            [sq, cq * ca, -cq * sa, link.a * sq],
            [0.0, sa, ca, link.d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


@dataclass(frozen=True)
class Arm:
    """A 6-joint arm placed in the world.

    Attributes
    ----------
    T_world_base : (4, 4)
        The static ``world -> base_link`` edge.
    links : tuple of DhLink
        Six joints.
    T_flange_tool : (4, 4)
        The static ``wrist_3_link -> tool0`` edge.
    """

    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    links: tuple[DhLink, ...] = UR10E
    T_flange_tool: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        if len(self.links) != 6:
            raise ConfigurationError(f"the simulated arm has 6 joints, got {len(self.links)} links")

    def joint_transforms(self, q) -> np.ndarray:
        """``(6, 4, 4)``: ``T_{LINK_FRAMES[i], LINK_FRAMES[i+1]}`` at joint angles ``q`` (rad)."""
        return np.stack([_dh(float(qi), link) for qi, link in zip(q, self.links)])

    def forward(self, q) -> np.ndarray:
        """``T_world_tool`` (4, 4) at joint angles ``q`` (6,), rad."""
        T = np.array(self.T_world_base, dtype=float)
        for Ti in self.joint_transforms(q):
            T = T @ Ti
        return T @ self.T_flange_tool

    def _jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """``T_world_tool`` and the (6, 6) geometric Jacobian ``[v; w]`` in world axes."""
        T = np.array(self.T_world_base, dtype=float)
        origins, axes = [], []
        for Ti in self.joint_transforms(q):
            origins.append(T[:3, 3].copy())
            axes.append(T[:3, 2].copy())  # joint i turns about z of frame i-1
            T = T @ Ti
        T = T @ self.T_flange_tool
        J = np.zeros((6, 6))
        for i, (o, z) in enumerate(zip(origins, axes)):
            J[:3, i] = np.cross(z, T[:3, 3] - o)
            J[3:, i] = z
        return T, J

    def inverse(
        self,
        T_world_tool,
        seeds,
        *,
        tolerance_m: float = 1e-9,
        tolerance_rad: float = 1e-9,
        max_iterations: int = 300,
        damping: float = 0.05,
    ) -> np.ndarray | None:
        """Joint angles reaching ``T_world_tool``, nearest the first seed among those that converge, or None.

        Damped least squares ``dq = J^T (J J^T + lambda^2 I)^-1 e`` with ``e``
        the position error and the rotation vector of ``R_goal R^T`` (both in
        world axes).
        """
        goal = np.asarray(T_world_tool, dtype=float)
        seeds = [np.asarray(s, dtype=float) for s in seeds]
        best = None
        for k, seed in enumerate(seeds):
            q = seed.copy()
            converged = False
            for iteration in range(max_iterations):
                T, J = self._jacobian(q)
                e = np.concatenate([goal[:3, 3] - T[:3, 3], matrix_to_rodrigues(goal[:3, :3] @ T[:3, :3].T)])
                size = float(np.linalg.norm(e))
                if np.linalg.norm(e[:3]) < tolerance_m and np.linalg.norm(e[3:]) < tolerance_rad:
                    converged = True
                    break
                if iteration == 60 and size > 1e-3:
                    break  # this seed is stuck (out of reach or at a singularity): try the next
                # damping fades near the goal: Gauss-Newton's quadratic convergence at the end
                lam = damping * min(1.0, size / 0.05)
                q = q + J.T @ np.linalg.solve(J @ J.T + lam**2 * np.eye(6), e)
            if not converged:
                continue
            q = (q + np.pi) % (2 * np.pi) - np.pi  # the same configuration, angles in [-pi, pi)
            distance = float(np.linalg.norm(np.angle(np.exp(1j * (q - seeds[0])))))
            if best is None or distance < best[0]:
                best = (distance, q)
            if k == 0:
                break  # the first seed (the previous key's joints) converged: the nearest by construction
        return None if best is None else best[1]


@dataclass(frozen=True)
class JointSample:
    """One ``/tf`` message of the arm: stamp, true joint angles and the published (erroneous) ones, rad."""

    stamp_ns: int
    q: np.ndarray
    q_published: np.ndarray


@dataclass(frozen=True)
class ArmMotion:
    """The arm's motion through key poses.

    Attributes
    ----------
    key_joints : (K, 6)
        Joint angles at each key pose (rad).
    key_joint_errors : (K, 6)
        Published-joint error per key pose (rad).
    samples : tuple of JointSample
        At ``tf_rate_hz``.
    """

    key_joints: np.ndarray
    key_joint_errors: np.ndarray
    samples: tuple[JointSample, ...]


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def solve_key_joints(arm: Arm, T_world_tool_keys, rng: np.random.Generator, n_random_seeds: int = 6):
    """IK for each key pose in turn (seeded from the previous solution); None where unreachable.

    Returns a list of (6,) arrays or None, one per key.
    """
    nominal = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])
    previous = nominal
    out = []
    for T in T_world_tool_keys:
        seeds = [previous, nominal] + [rng.uniform(-math.pi, math.pi, 6) for _ in range(n_random_seeds)]
        q = arm.inverse(T, seeds)
        out.append(q)
        if q is not None:
            previous = q
    return out


def build_arm_motion(
    key_joints,
    segments,
    start_ns: int,
    period_ns: float,
    tf_rate_hz: float,
    rng: np.random.Generator,
    joint_noise_rad: float = 0.0,
) -> ArmMotion:
    """Sample the joint motion through ``key_joints`` at ``tf_rate_hz``.

    Parameters
    ----------
    key_joints : (K, 6)
    segments : list of (kind, key index, first slot, slot count)
        The frame-slot schedule of :func:`camcal_ros.sim.trajectory.schedule`
        (``"dwell"`` holds a key, ``"move"`` goes to it from the previous one,
        minimum-jerk in joint space).
    start_ns, period_ns : int, float
        Time of slot 0 and the camera frame period.
    tf_rate_hz : float
        ``/tf`` rate (robot_state_publisher publishes at the joint-state rate).
    joint_noise_rad : float
        1-sigma published-joint error per key pose.
    """
    key_joints = np.asarray(key_joints, dtype=float)
    K = len(key_joints)
    errors = rng.normal(0.0, joint_noise_rad, size=(K, 6)) if joint_noise_rad else np.zeros((K, 6))
    total_slots = segments[-1][2] + segments[-1][3]
    n = int(math.floor(total_slots * period_ns * tf_rate_hz / 1e9)) + 1
    samples = []
    for k in range(n):
        stamp = int(round(start_ns + k * 1e9 / tf_rate_hz))
        q, error = joints_at(key_joints, errors, segments, start_ns, period_ns, stamp)
        samples.append(JointSample(stamp, q, q + error))
    return ArmMotion(key_joints, errors, tuple(samples))


def joints_at(key_joints, errors, segments, start_ns: int, period_ns: float, t_ns: float):
    """(true joints (6,), published-joint error (6,)) at time ``t_ns``."""
    slot_time = (t_ns - start_ns) / period_ns
    for kind, index, first, count in segments:
        if slot_time < first + count or (kind, index) == segments[-1][:2]:
            break
    if kind == "dwell":
        return key_joints[index].copy(), errors[index]
    s = _min_jerk((slot_time - first) / count)
    # the shorter way round each joint
    delta = np.angle(np.exp(1j * (key_joints[index] - key_joints[index - 1])))
    return key_joints[index - 1] + s * delta, (1.0 - s) * errors[index - 1] + s * errors[index]


def placement(camera_mount: str) -> Arm:
    """Where ``camcal synth --pose-type tf`` puts the arm.

    Eye-to-hand: the base 1.5 m in front of the camera (beyond the board's
    key poses), turned to face it; eye-in-hand: on a table 0.75 m high, with
    the board flat on the table in front of it (see
    :func:`camcal_ros.sim.scene.wrist_scene`). A yaw and an offset make the
    static ``world -> base_link`` edge non-trivial.
    """
    from ..core.transforms import make_transform

    if camera_mount == "static":
        return Arm(T_world_base=make_transform(rodrigues_to_matrix([0.0, 0.0, math.pi]), [1.5, 0.05, 0.45]))
    if camera_mount == "tracked":
        return Arm(T_world_base=make_transform(rodrigues_to_matrix([0.0, 0.0, math.radians(30)]), [0.0, 0.0, 0.75]))
    raise ConfigurationError(f"camera_mount must be 'static' or 'tracked', got {camera_mount!r}")
