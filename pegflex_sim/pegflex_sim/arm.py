# SPDX-License-Identifier: Apache-2.0
"""
The Franka Panda of pybullet_data with its two fingers coupled as one DOF (ROS-free).

The clamp line (origin of frame gripper) is the Panda's ``panda_grasptarget`` (between the
fingertips, 0.105 m in front of the hand): the object is held between the finger pads and its
free part starts there. Frame gripper in the hand's axes: gripper x (along the object) = hand
z (approach), gripper z = hand y (the fingers close along it, on the object's flat faces),
gripper y = hand x. The arm base sits at (arm_base_x, arm_base_y, arm_base_z) of frame cell
(pegflex_common's cell geometry: beside the insertion plane y = hole_y).

Inverse kinematics: damped least squares on the 6-D pose error (pybullet's Jacobian) from the
current posture, every step clipped to the joint limits, with a small null-space pull toward a
rest posture; the result is checked by forward kinematics against :data:`IK_TOLERANCE`
(0.5 mm, 0.29 deg); a pose outside the tolerance is an IK failure. (pybullet's own
calculateInverseKinematics ignores joint limits without its null-space mode and does not
converge on this arm with it.)
"""

from dataclasses import dataclass
import math
import os
from typing import Any, List, Sequence, Tuple

import numpy as np

ARM_JOINTS = tuple(f'panda_joint{i}' for i in range(1, 8))
FINGER_JOINTS = ('panda_finger_joint1', 'panda_finger_joint2')
#: The one gripper DOF published on /joint_states (the second finger mimics it).
GRIPPER_JOINT = 'panda_finger_joint1'
REST = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785)


@dataclass(frozen=True)
class IkTolerance:
    """Accepted IK residuals."""

    position: float = 5e-4      # [m] grasp target from the requested clamp-line origin
    orientation: float = 5e-3   # [rad] angle between requested and reached orientation
    iterations: int = 300       # damped least-squares steps at most, per start
    damping: float = 0.02       # [-] damping of the least squares
    max_step: float = 0.2       # [rad] joint step norm at most
    restarts: int = 6           # seeded random starts after the current and rest postures


IK_TOLERANCE = IkTolerance()


class IkError(RuntimeError):
    """The arm cannot reach a pose within the tolerance or the joint limits."""


def gripper_matrix(pitch: float) -> np.ndarray:
    """Return the hand's rotation (3, 3) in frame cell for a gripper pitch [rad]."""
    c, s = math.cos(pitch), math.sin(pitch)
    gx, gz, gy = (c, 0.0, s), (-s, 0.0, c), (0.0, 1.0, 0.0)
    return np.array([gy, gz, gx]).T  # columns: hand x, y, z in frame cell


def gripper_orientation(pitch: float) -> Tuple[float, float, float, float]:
    """Return the hand's pybullet quaternion (x, y, z, w) for a gripper pitch [rad]."""
    from scipy.spatial.transform import Rotation
    # scipy's as_quat is scalar-last (x, y, z, w), pybullet's order
    return tuple(float(v) for v in Rotation.from_matrix(gripper_matrix(pitch)).as_quat())


class Arm:
    """The Panda in a pybullet client; joint angles by name; IK for planar gripper poses."""

    def __init__(self, client: int, base: Sequence[float] = (0.0, 0.0, 0.0),
                 y: float = 0.0) -> None:
        import pybullet as p
        import pybullet_data
        self._p = p
        self.client = client
        self.y = float(y)
        path = os.path.join(pybullet_data.getDataPath(), 'franka_panda', 'panda.urdf')
        self.body = p.loadURDF(path, list(base), useFixedBase=True,
                               flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT,
                               physicsClientId=client)
        self.index = {}
        self.lower, self.upper = [], []
        self.movable: List[int] = []
        for j in range(p.getNumJoints(self.body, physicsClientId=client)):
            info = p.getJointInfo(self.body, j, physicsClientId=client)
            name = info[1].decode()
            self.index[name] = j
            if info[12].decode() == 'panda_grasptarget':
                self.tool = j
            if info[2] != p.JOINT_FIXED:
                self.movable.append(j)
                self.lower.append(info[8])
                self.upper.append(info[9])
        self.arm = [self.index[n] for n in ARM_JOINTS]
        self.fingers = [self.index[n] for n in FINGER_JOINTS]
        self.set_joints(REST)
        self.set_gripper(0.08)

    @classmethod
    def for_geometry(cls, client: int, geometry: Any) -> 'Arm':
        """Return the arm placed by a CellGeometry (base and insertion plane y = hole_y)."""
        return cls(client, (geometry.arm_base_x, geometry.arm_base_y, geometry.arm_base_z),
                   y=geometry.hole_y)

    @property
    def arm_limits(self) -> Tuple[np.ndarray, np.ndarray]:
        """Return the arm joints' (lower, upper) limits [rad]."""
        k = [self.movable.index(j) for j in self.arm]
        return np.array(self.lower)[k], np.array(self.upper)[k]

    def set_joints(self, q: Sequence[float]) -> None:
        """Put the seven arm joints at ``q`` [rad] (kinematic)."""
        for j, v in zip(self.arm, q):
            self._p.resetJointState(self.body, j, float(v), physicsClientId=self.client)

    def joints(self) -> np.ndarray:
        """Return the seven arm joint angles [rad]."""
        states = self._p.getJointStates(self.body, self.arm, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def set_gripper(self, width: float) -> float:
        """Open the coupled fingers to ``width`` [m] between the pads (0..0.08); return it."""
        finger = float(np.clip(0.5 * width, 0.0, 0.04))
        for j in self.fingers:
            self._p.resetJointState(self.body, j, finger, physicsClientId=self.client)
        return 2.0 * finger

    def gripper(self) -> float:
        """Return the opening between the finger pads [m] (the one gripper DOF, times 2)."""
        return 2.0 * self._p.getJointState(self.body, self.fingers[0],
                                           physicsClientId=self.client)[0]

    def tool_pose(self) -> Tuple[np.ndarray, np.ndarray]:
        """Return the grasp target's position (3,) [m] and quaternion (x, y, z, w)."""
        state = self._p.getLinkState(self.body, self.tool, computeForwardKinematics=True,
                                     physicsClientId=self.client)
        return np.array(state[4]), np.array(state[5])

    def solve(self, pose: Sequence[float]) -> np.ndarray:
        """
        Move the arm so that the clamp line is at a planar gripper pose; return the joints.

        Damped least squares on the 6-D pose error, warm-started from the current posture (so
        a trajectory is followed continuously), then from the rest posture and from a fixed
        set of seeded postures; every step is clipped to the joint limits.

        :param pose: (3,) float, (x [m], z [m], pitch [rad]), frame cell.
        :raises IkError: residual above IK_TOLERANCE from every start (the arm is left at
            the rest posture).
        """
        x, z, pitch = (float(v) for v in pose)
        if not all(math.isfinite(v) for v in (x, z, pitch)):
            raise IkError(f'pose must be finite, got {[x, z, pitch]}')
        target = np.array([x, self.y, z])
        goal = gripper_matrix(pitch)
        lower, upper = self.arm_limits
        seeds = [self.joints(), np.array(REST)]
        rng = np.random.default_rng(7)
        seeds += [rng.uniform(lower, upper) for _ in range(IK_TOLERANCE.restarts)]
        best = (float('inf'), float('inf'))
        for seed in seeds:
            q, err = self._dls(target, goal, seed, lower, upper)
            if err[0] <= IK_TOLERANCE.position and err[1] <= IK_TOLERANCE.orientation:
                return q
            best = min(best, err)
        self.set_joints(REST)
        raise IkError(f'IK reached the pose (x={x:.4f}, z={z:.4f}, pitch={pitch:.4f}) only '
                      f'within {best[0] * 1e3:.2f} mm / {math.degrees(best[1]):.2f} deg '
                      f'(tolerance {IK_TOLERANCE.position * 1e3:.2f} mm / '
                      f'{math.degrees(IK_TOLERANCE.orientation):.2f} deg, joint limits kept)')

    def _dls(self, target: np.ndarray, goal: np.ndarray, q: np.ndarray, lower: np.ndarray,
             upper: np.ndarray) -> Tuple[np.ndarray, Tuple[float, float]]:
        p = self._p
        fingers = [self.gripper() / 2.0] * 2
        err = (float('inf'), float('inf'))
        q = np.clip(q, lower, upper)
        for _ in range(IK_TOLERANCE.iterations):
            self.set_joints(q)
            pos, quat = self.tool_pose()
            rot = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
            e_p = target - pos
            e_o = 0.5 * (np.cross(rot[:, 0], goal[:, 0]) + np.cross(rot[:, 1], goal[:, 1]) +
                         np.cross(rot[:, 2], goal[:, 2]))
            cos = np.clip(0.5 * (np.trace(rot.T @ goal) - 1.0), -1.0, 1.0)
            err = (float(np.linalg.norm(e_p)), float(math.acos(cos)))
            if err[0] <= 0.05 * IK_TOLERANCE.position and \
                    err[1] <= 0.05 * IK_TOLERANCE.orientation:
                break
            lin, ang = p.calculateJacobian(self.body, self.tool, [0.0, 0.0, 0.0],
                                           list(q) + fingers, [0.0] * 9, [0.0] * 9,
                                           physicsClientId=self.client)
            jac = np.vstack([np.asarray(lin)[:, :7], np.asarray(ang)[:, :7]])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + IK_TOLERANCE.damping ** 2 * np.eye(6),
                                         np.concatenate([e_p, e_o]))
            norm = float(np.linalg.norm(dq))
            if norm > IK_TOLERANCE.max_step:
                dq *= IK_TOLERANCE.max_step / norm
            q = np.clip(q + dq, lower, upper)
        return q, err

    def residual(self, target: Any, orn: Any) -> Tuple[float, float]:
        """Return (position error [m], orientation error [rad]) of the grasp target."""
        pos, q = self.tool_pose()
        err_p = float(np.linalg.norm(pos - np.asarray(target)))
        dot = abs(float(np.dot(q, np.asarray(orn))))
        return err_p, 2.0 * math.acos(min(1.0, dot))
