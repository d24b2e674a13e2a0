# SPDX-License-Identifier: Apache-2.0
"""
The simulated cell the ``arm_sim`` node drives: world, arm, grasped object (ROS-free).

:class:`SimCell` owns one pybullet client (not thread-safe: callers serialise access with
:attr:`SimCell.lock`). :meth:`SimCell.grasp` builds the chain of a modelled object and closes
the coupled fingers on it; :meth:`SimCell.execute` follows a planar trajectory pose by pose:
IK for the arm, the chain at the clamp line (kinematic: beam angles for the current pitch;
dynamic: spring chain integrated over each time step), the object-rim distance, and the same
success rule as the sweep (the tip at the target depth without touching the plate before).
"""

from dataclasses import dataclass
import math
import threading
import time
from typing import Any, Callable, Dict, Optional

import numpy as np

from pegflex_sim.arm import Arm, IkError
from pegflex_sim.chain import body_angles, Chain
from pegflex_sim.clearance import TOLERANCES
from pegflex_sim.world import World

MODES = ('kinematic', 'dynamic')
#: [s] sim time at most to let the dynamic chain settle at the start pose
SETTLE_TIME = 0.3

# result codes, the same numbers as pegflex_msgs/action/ExecuteInsertion
NONE, COLLISION, NOT_INSERTED, IK_FAILED, NOT_GRASPED, INVALID_GOAL, CANCELED = range(7)


@dataclass
class Outcome:
    """What an execution ended with."""

    success: bool
    min_clearance: float
    error_code: int
    message: str


class SimCell:
    """
    The pybullet cell with the Panda and (after grasping) one object.

    :param geometry: pegflex_executor.cell_geometry.CellGeometry (plate, hole and the arm
        base at (arm_base_x, arm_base_y, arm_base_z)).
    :param mode: 'kinematic' | 'dynamic'.
    :param links: revolute joints of the object chain.
    :param gui: open the pybullet GUI instead of DIRECT.
    :param target_depth: [m] behind the plate's rear face the tip must reach.
    """

    def __init__(self, geometry: Any, mode: str = 'kinematic', links: int = 20,
                 gui: bool = False, target_depth: float = 0.0) -> None:
        if mode not in MODES:
            raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
        self.geometry = geometry
        self.mode = mode
        self.links = int(links)
        self.target_x = float(geometry.plate_back_x + target_depth)
        self.lock = threading.RLock()
        self.world = World(geometry, gui=gui)
        self.arm = Arm.for_geometry(self.world.client, geometry)
        self.object_id = ''
        self.chain: Optional[Chain] = None
        self.section = self.material = None
        self.beam_model = 'auto'
        self._angles: Dict[float, np.ndarray] = {}
        self.busy = False

    def close(self) -> None:
        """Disconnect pybullet."""
        with self.lock:
            self.world.close()

    @property
    def grasped(self) -> bool:
        """Return whether an object is held."""
        return self.chain is not None

    def grasp(self, object_id: str, section: Any, material: Any,
              beam_model: str = 'auto') -> str:
        """
        Hold a modelled object: build its chain, close the fingers on its thickness.

        :param section: pegflex_model.section.Section of the free length.
        :param material: pegflex_model.material.Material.
        :return: a one-line description.
        :raises ValueError: an unusable section or material.
        """
        from pegflex_model.beam import solve_beam
        chain = Chain.from_section(section.s, section.area, section.inertia, section.width,
                                   self.links)
        solve_beam(section, material, 0.0, beam_model)  # fails early on a bad model
        with self.lock:
            inertia = np.interp(chain.joint_s, section.s, section.inertia)
            self.world.set_chain(chain, material.density, material.youngs_modulus, inertia,
                                 exact=self.mode == 'kinematic')
            self.chain, self.section, self.material = chain, section, material
            self.object_id, self.beam_model = object_id, beam_model
            self._angles.clear()
            self.arm.set_gripper(section.thickness)
            pose = self.arm_pose()
            self.world.set_chain_pose(pose, self.angles(pose[2]))
        return (f'grasped {object_id}: free length {chain.free_length * 1e3:.1f} mm, '
                f'{chain.links} links, {self.mode} mode')

    def angles(self, pitch: float) -> np.ndarray:
        """Return the kinematic body angles at a pitch (beam solved, cached per 1e-4 rad)."""
        from pegflex_model.beam import solve_beam
        key = round(float(pitch), 4)
        if key not in self._angles:
            sol = solve_beam(self.section, self.material, key, self.beam_model)
            self._angles[key] = body_angles(self.chain, sol.s, sol.x, sol.z)
        return self._angles[key]

    def arm_pose(self) -> np.ndarray:
        """Return the current clamp-line pose (x, z, pitch) of the arm, frame cell."""
        import pybullet as p
        pos, quat = self.arm.tool_pose()
        axis = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)[:, 2]  # hand z
        return np.array([pos[0], pos[2], math.atan2(axis[2], axis[0])])

    @staticmethod
    def check_trajectory(poses: Any, times: Any) -> str:
        """Return '' for a usable trajectory, else what is wrong with it."""
        poses = np.asarray(poses, dtype=np.float64)
        times = np.asarray(times, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) < 2:
            return f'the trajectory needs at least 2 poses (x, z, pitch), got {len(poses)}'
        if times.shape != (len(poses),):
            return (f'the trajectory needs one time_from_start per pose, got {times.size} for '
                    f'{len(poses)} poses')
        if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(times))):
            bad = int(np.argmax(~np.all(np.isfinite(poses), axis=1)))
            return f'the trajectory holds NaN or inf (first at pose {bad}); expected finite'
        if times[0] < 0.0 or np.any(np.diff(times) <= 0.0):
            return 'time_from_start must start at >= 0 and increase strictly'
        return ''

    def execute(self, poses: Any, times: Any, real_time_factor: float = 1.0,
                cancelled: Callable[[], bool] = lambda: False,
                feedback: Callable[[float, float], None] = lambda p, c: None) -> Outcome:
        """
        Follow a trajectory with the grasped object; always return an Outcome.

        :param poses: (n, 3) float, gripper poses (x [m], z [m], pitch [rad]), frame cell.
        :param times: (n,) float, [s] time from start.
        :param real_time_factor: pace against the wall clock (1 = real time, 0 = flat out).
        :param cancelled: polled once per pose.
        :param feedback: called with (progress 0..1, current clearance [m]) per pose.
        """
        if not self.grasped:
            return Outcome(False, float('nan'), NOT_GRASPED,
                           'no object in the gripper: call /pegflex/grasp first')
        problem = self.check_trajectory(poses, times)
        if problem:
            return Outcome(False, float('nan'), INVALID_GOAL, problem)
        poses = np.asarray(poses, dtype=np.float64)
        times = np.asarray(times, dtype=np.float64)
        if self.mode == 'dynamic':  # hang the chain at the start and let it settle
            with self.lock:
                try:
                    self.arm.solve(poses[0])
                except IkError as exc:
                    return Outcome(False, float('nan'), IK_FAILED, f'pose 0: {exc}')
                self.world.set_chain_pose(poses[0], self.angles(poses[0][2]))
                self.world.settle(SETTLE_TIME, 1e-6)
        start = time.monotonic()
        min_d, reached = float('inf'), False
        for i, pose in enumerate(poses):
            if cancelled():
                return Outcome(False, _finite(min_d), CANCELED,
                               f'canceled at pose {i} of {len(poses)}')
            with self.lock:
                try:
                    self.arm.solve(pose)
                except IkError as exc:
                    return Outcome(False, _finite(min_d), IK_FAILED, f'pose {i}: {exc}')
                if self.mode == 'kinematic':
                    self.world.set_chain_pose(pose, self.angles(pose[2]))
                else:
                    self.world.set_chain_pose(pose, None)
                    dt = times[i] - times[i - 1] if i else 0.0
                    self.world.step_dynamic(int(math.ceil(dt / self.world.step)))
                distance = self.world.distance()
                tip = self.world.tip()
            if not reached:
                min_d = min(min_d, distance)
                if distance < TOLERANCES.contact:
                    feedback((i + 1) / len(poses), 0.0)
                    return Outcome(False, 0.0, COLLISION,
                                   f'collision with the rim at pose {i} of {len(poses)} '
                                   f'(t = {times[i]:.3f} s, tip at x = {tip[0]:.4f} m)')
                reached = tip[0] >= self.target_x
            feedback((i + 1) / len(poses), max(distance, 0.0))
            if real_time_factor > 0.0:
                ahead = times[i] / real_time_factor - (time.monotonic() - start)
                if ahead > 0.0:
                    time.sleep(ahead)
        if not reached:
            return Outcome(False, _finite(min_d), NOT_INSERTED,
                           f'the tip stopped at x = {tip[0]:.4f} m, short of the target depth '
                           f'x = {self.target_x:.4f} m')
        return Outcome(True, _finite(min_d), NONE,
                       f'inserted {self.object_id}, minimal clearance {min_d * 1e3:.2f} mm')

    def chain_bodies(self) -> list:
        """Return [(centre (3,), quaternion (x, y, z, w), size (3,))] of the chain bodies."""
        import pybullet as p
        if not self.grasped:
            return []
        with self.lock:
            base, orn = p.getBasePositionAndOrientation(self.world.chain_body,
                                                        physicsClientId=self.world.client)
            frames = [(np.array(base), orn)]
            for link in range(self.chain.links):
                state = p.getLinkState(self.world.chain_body, link,
                                       computeForwardKinematics=True,
                                       physicsClientId=self.world.client)
                frames.append((np.array(state[4]), state[5]))
        out = []
        for i, (pos, quat) in enumerate(frames):
            axis = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)[:, 0]
            length = self.chain.body_length[i]
            size = np.array([length, self.chain.width[i], self.chain.thickness[i]])
            out.append((pos + 0.5 * length * axis, quat, size))
        return out

    def camera_image(self, width: int = 160, height: int = 120) -> np.ndarray:
        """Return an RGB image (height, width, 3) uint8 of the cell from the side."""
        import pybullet as p
        g = self.geometry
        with self.lock:
            view = p.computeViewMatrix([g.hole_x - 0.1, g.hole_y - 0.45, g.hole_z + 0.1],
                                       [g.hole_x - 0.05, g.hole_y, g.hole_z], [0, 0, 1],
                                       physicsClientId=self.world.client)
            proj = p.computeProjectionMatrixFOV(50.0, width / height, 0.01, 3.0,
                                                physicsClientId=self.world.client)
            img = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER,
                                   physicsClientId=self.world.client)
        rgba = np.asarray(img[2], dtype=np.uint8).reshape(height, width, 4)
        return np.ascontiguousarray(rgba[:, :, :3])


def _finite(value: float) -> float:
    return float(value) if math.isfinite(value) else float('nan')
