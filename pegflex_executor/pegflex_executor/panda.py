# SPDX-License-Identifier: Apache-2.0
"""
The Franka Panda's kinematics (ROS-free, numpy): planar gripper poses -> the seven joint angles.

The joint space of the joint-trajectory back end (``joint_backend``) and of arm_sim's
JointTrajectory interface: the joints ``panda_joint1`` .. ``panda_joint7`` of the Panda in
pybullet_data's ``franka_panda/panda.urdf`` (the arm pegflex_sim simulates), whose joint origins,
axes and limits are copied below (:data:`JOINTS`); its kinematic chain is the one of
franka_description's Panda. The tool frame is the URDF's ``panda_grasptarget``, 0.105 m in front
of the hand flange (on the real Franka Hand the TCP is 0.1034 m: :data:`TOOL_OFFSET` is the one
number to change, see the README's real-arm section).

Frames: the arm base stands at (arm_base_x, arm_base_y, arm_base_z) of frame cell with the
cell's axes (pegflex_common.cell_geometry; the simulator places it so). A planar gripper pose
(x, z, pitch) puts the clamp line (the tool origin) at (x, hole_y, z) with the hand's axes
``gripper_matrix(pitch)``: hand z along the object (gripper x), hand y up at pitch 0 (gripper
z, the fingers close along it), hand x = gripper y.

IK: damped least squares on the 6-D pose error, warm-started from the previous solution along a
trajectory, each step clipped to the joint limits; a solution is accepted within
:data:`IK_POSITION_TOLERANCE` / :data:`IK_ORIENTATION_TOLERANCE` (tighter than the simulator's
own IK, so the executed poses are the planned ones to a few micrometres).
"""

import math
from typing import Optional, Sequence, Tuple

import numpy as np

#: Names of the arm's joints in the URDF (the default of every ``joint_names`` parameter).
JOINT_NAMES = tuple(f'panda_joint{i}' for i in range(1, 8))
#: Per joint: origin xyz [m], origin rpy [rad] (to the parent link), lower, upper [rad],
#: velocity limit [rad/s]; every axis is z of the joint frame (panda.urdf).
HALF_PI = 1.57079632679
JOINTS = (
    ((0.0, 0.0, 0.333), (0.0, 0.0, 0.0), -2.9671, 2.9671, 2.1750),
    ((0.0, 0.0, 0.0), (-HALF_PI, 0.0, 0.0), -1.8326, 1.8326, 2.1750),
    ((0.0, -0.316, 0.0), (HALF_PI, 0.0, 0.0), -2.9671, 2.9671, 2.1750),
    ((0.0825, 0.0, 0.0), (HALF_PI, 0.0, 0.0), -3.1416, 0.0, 2.1750),
    ((-0.0825, 0.384, 0.0), (-HALF_PI, 0.0, 0.0), -2.9671, 2.9671, 2.6100),
    ((0.0, 0.0, 0.0), (HALF_PI, 0.0, 0.0), -0.0873, 3.8223, 2.6100),
    ((0.088, 0.0, 0.0), (HALF_PI, 0.0, 0.0), -2.9671, 2.9671, 2.6100),
)
#: [m] flange (panda_link8) from link 7 along its z
FLANGE_OFFSET = 0.107
#: [rad] the hand's rotation about the flange's z
HAND_YAW = -0.785398163397
#: [m] tool (panda_grasptarget, the clamp line) in front of the hand along its z
TOOL_OFFSET = 0.105
LOWER = np.array([j[2] for j in JOINTS])
UPPER = np.array([j[3] for j in JOINTS])
VELOCITY = np.array([j[4] for j in JOINTS])
#: the posture the simulator starts in (pegflex_sim.arm.REST), the IK's fallback seed
REST = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785)

IK_POSITION_TOLERANCE = 1e-5     # [m]
IK_ORIENTATION_TOLERANCE = 1e-4  # [rad]
_ITERATIONS = 200
_DAMPING = 0.01
_MAX_STEP = 0.2                  # [rad] joint step norm at most per iteration


class IkError(ValueError):
    """A pose the arm cannot reach within the tolerance and the joint limits."""


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _transform(rotation: np.ndarray, translation: Sequence[float]) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = translation
    return t


#: fixed parts of each joint's transform (only roll is used by the Panda's origins)
_ORIGINS = [_transform(_rot_x(rpy[0]), xyz) for xyz, rpy, *_ in JOINTS]
_TOOL = (_transform(np.eye(3), (0.0, 0.0, FLANGE_OFFSET))
         @ _transform(_rot_z(HAND_YAW), (0.0, 0.0, 0.0))
         @ _transform(np.eye(3), (0.0, 0.0, TOOL_OFFSET)))


def gripper_matrix(pitch: float) -> np.ndarray:
    """Return the hand's rotation (3, 3) in frame cell for a gripper pitch [rad]."""
    c, s = math.cos(pitch), math.sin(pitch)
    gx, gz, gy = (c, 0.0, s), (-s, 0.0, c), (0.0, 1.0, 0.0)
    return np.array([gy, gz, gx]).T  # columns: hand x, y, z in frame cell


def _frames(q: Sequence[float], base: Sequence[float]):
    """Return the joint frames (7 of (4, 4)) and the tool frame (4, 4) in frame cell."""
    t = _transform(np.eye(3), base)
    frames = []
    for origin, angle in zip(_ORIGINS, q):
        t = t @ origin @ _transform(_rot_z(float(angle)), (0.0, 0.0, 0.0))
        frames.append(t)
    return frames, t @ _TOOL


def forward(q: Sequence[float], base: Sequence[float] = (0.0, 0.0, 0.0)
            ) -> Tuple[np.ndarray, np.ndarray]:
    """Return the tool's position (3,) [m] and rotation (3, 3) in frame cell for joints q."""
    _, tool = _frames(q, base)
    return tool[:3, 3].copy(), tool[:3, :3].copy()


def planar_pose(q: Sequence[float], base: Sequence[float] = (0.0, 0.0, 0.0)
                ) -> Tuple[np.ndarray, float]:
    """Return the gripper pose (x, z, pitch) of joints q and the tool's y [m] (frame cell)."""
    pos, rot = forward(q, base)
    axis = rot[:, 2]  # hand z: along the object
    return np.array([pos[0], pos[2], math.atan2(axis[2], axis[0])]), float(pos[1])


def _jacobian(q: Sequence[float], base: Sequence[float]) -> Tuple[np.ndarray, np.ndarray]:
    frames, tool = _frames(q, base)
    p = tool[:3, 3]
    jac = np.empty((6, 7))
    for i, f in enumerate(frames):
        z = f[:3, 2]
        jac[:3, i] = np.cross(z, p - f[:3, 3])
        jac[3:, i] = z
    return jac, tool


def _errors(tool: np.ndarray, target: np.ndarray, goal: np.ndarray):
    rot = tool[:3, :3]
    e_p = target - tool[:3, 3]
    e_o = 0.5 * (np.cross(rot[:, 0], goal[:, 0]) + np.cross(rot[:, 1], goal[:, 1])
                 + np.cross(rot[:, 2], goal[:, 2]))
    cos = float(np.clip(0.5 * (np.trace(rot.T @ goal) - 1.0), -1.0, 1.0))
    return e_p, e_o, float(np.linalg.norm(e_p)), math.acos(cos)


def solve(pose: Sequence[float], y: float, base: Sequence[float] = (0.0, 0.0, 0.0),
          seed: Optional[Sequence[float]] = None) -> np.ndarray:
    """
    Return joints (7,) that put the clamp line at a planar gripper pose, within the limits.

    :param pose: (x [m], z [m], pitch [rad]) in frame cell.
    :param y: [m] the insertion plane (hole_y).
    :param base: the arm base in frame cell.
    :param seed: start posture (default :data:`REST`); the rest posture is tried after it.
    :raises IkError: the residual stays above the tolerance from every start.
    """
    x, z, pitch = (float(v) for v in pose)
    if not all(math.isfinite(v) for v in (x, z, pitch)):
        raise IkError(f'pose must be finite, got {[x, z, pitch]}')
    target = np.array([x, float(y), z])
    goal = gripper_matrix(pitch)
    best = (math.inf, math.inf)
    seeds = [np.asarray(seed, dtype=np.float64)] if seed is not None else []
    for start in seeds + [np.array(REST)]:
        q = np.clip(start, LOWER, UPPER)
        for _ in range(_ITERATIONS):
            jac, tool = _jacobian(q, base)
            e_p, e_o, err_p, err_o = _errors(tool, target, goal)
            if err_p <= IK_POSITION_TOLERANCE and err_o <= IK_ORIENTATION_TOLERANCE:
                return q
            dq = jac.T @ np.linalg.solve(jac @ jac.T + _DAMPING ** 2 * np.eye(6),
                                         np.concatenate([e_p, e_o]))
            norm = float(np.linalg.norm(dq))
            if norm > _MAX_STEP:
                dq *= _MAX_STEP / norm
            q = np.clip(q + dq, LOWER, UPPER)
        best = min(best, (err_p, err_o))
    raise IkError(f'IK reached the pose (x={x:.4f}, z={z:.4f}, pitch={pitch:.4f}) only within '
                  f'{best[0] * 1e3:.3f} mm / {math.degrees(best[1]):.3f} deg (tolerance '
                  f'{IK_POSITION_TOLERANCE * 1e3:.3f} mm / '
                  f'{math.degrees(IK_ORIENTATION_TOLERANCE):.4f} deg, joint limits kept)')


def joint_path(poses: np.ndarray, times: np.ndarray, y: float,
               base: Sequence[float] = (0.0, 0.0, 0.0),
               seed: Optional[Sequence[float]] = None) -> np.ndarray:
    """
    Return the joints (n, 7) of a trajectory's poses, each solved from the one before.

    :param poses: (n, 3) planar gripper poses; ``times`` (n,) [s] from start.
    :raises IkError: a pose cannot be reached, or two consecutive solutions are further apart
        than the joints' velocity limits allow in their time step (the IK changed branch).
    """
    poses = np.asarray(poses, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    out = np.empty((len(poses), 7))
    previous = seed
    for i, pose in enumerate(poses):
        try:
            out[i] = solve(pose, y, base, previous)
        except IkError as err:
            raise IkError(f'pose {i} of {len(poses)}: {err}') from None
        if i:
            rate = np.abs(out[i] - out[i - 1]) / max(times[i] - times[i - 1], 1e-9)
            if np.any(rate > VELOCITY):
                j = int(np.argmax(rate / VELOCITY))
                raise IkError(f'pose {i} of {len(poses)}: {JOINT_NAMES[j]} would move at '
                              f'{rate[j]:.3g} rad/s, above its limit {VELOCITY[j]:g} rad/s '
                              '(the IK changed branch or the step is too fast)')
        previous = out[i]
    return out
