# SPDX-License-Identifier: Apache-2.0
"""
The simulated cell the ``arm_sim`` node drives: world, arm, grasped object (ROS-free).

:class:`SimCell` owns one pybullet client (not thread-safe: callers serialise access with
:attr:`SimCell.lock`). :meth:`SimCell.grasp` builds the chain of a modelled object and closes
the coupled fingers on it; :meth:`SimCell.execute` follows a planar trajectory pose by pose:
IK for the arm, the chain at the clamp line (kinematic: beam angles for the current pitch;
dynamic: spring chain integrated over each time step), the object-rim distance, and the same
success rule as the sweep (the tip at the target depth without touching the plate before).

A goal is checked before the arm moves (:meth:`SimCell.check_goal`): finite poses, time from
start 0 and strictly increasing, the finite-difference speed of every step within
:class:`ArmLimits`, and the object ids of the request equal to the grasped object's. Between
poses the motion waits on a ``threading.Event`` (cancel, shutdown), never in a plain sleep, so
a stop takes effect at once however far away the next pose is.
"""

from dataclasses import dataclass
import math
import threading
import time
from typing import Any, Callable, Dict, Mapping, Optional, Tuple

import numpy as np

from pegflex_executor.trajectory import TrajectoryLimits
from pegflex_sim.arm import Arm, IkError
from pegflex_sim.chain import body_angles, Chain
from pegflex_sim.clearance import Judge
from pegflex_sim.world import World

MODES = ('kinematic', 'dynamic')
#: [s] sim time at most to let the dynamic chain settle at the start pose
SETTLE_TIME = 0.3

#: [-] dynamic time steps integrated between two looks at the stop event
DYNAMIC_CHUNK = 50
#: [s] wall-clock step of a joint trajectory's approach to its first point
APPROACH_STEP = 0.02
#: [-] the arm's speed limits over the planner's (pegflex_executor TrajectoryLimits defaults,
#: the values of trajectory_node.yaml): room for the planner's rounding and a faster planner
#: configuration, while a jump (0.3 m in 1 ms) stays far outside
LIMIT_MARGIN = 1.5
#: [-] relative slack of the speed check (time_from_start is rounded to whole nanoseconds)
SPEED_SLACK = 1e-6

# result codes, the same numbers as pegflex_msgs/action/ExecuteInsertion
NONE, COLLISION, NOT_INSERTED, IK_FAILED, NOT_GRASPED, INVALID_GOAL, CANCELED = range(7)


@dataclass(frozen=True)
class ArmLimits:
    """
    Speeds the simulated arm follows at most; faster steps are refused before moving.

    Checked per step between consecutive poses, as finite differences: the norm of (dx, dz) / dt
    and |dpitch| / dt. Accelerations are not checked.
    """

    #: [m/s] norm of (dx, dz) / dt; 0.075 = 1.5 x the planner's 0.05
    max_linear_speed: float = round(LIMIT_MARGIN * TrajectoryLimits.max_linear_speed, 9)
    #: [rad/s] |dpitch| / dt; 0.75 = 1.5 x the planner's 0.5
    max_angular_speed: float = round(LIMIT_MARGIN * TrajectoryLimits.max_angular_speed, 9)

    def __post_init__(self) -> None:
        for name in ('max_linear_speed', 'max_angular_speed'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f'arm limit {name} must be a finite number > 0, got {value!r}')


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

    :param geometry: pegflex_common.cell_geometry.CellGeometry (plate, hole and the arm
        base at (arm_base_x, arm_base_y, arm_base_z)).
    :param mode: 'kinematic' | 'dynamic'.
    :param links: revolute joints of the object chain.
    :param gui: open the pybullet GUI instead of DIRECT.
    :param target_depth: [m] behind the plate's rear face the tip must reach.
    :param limits: the speeds a trajectory may ask for.
    """

    def __init__(self, geometry: Any, mode: str = 'kinematic', links: int = 20,
                 gui: bool = False, target_depth: float = 0.0,
                 limits: ArmLimits = ArmLimits()) -> None:
        if mode not in MODES:
            raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
        self.geometry = geometry
        self.limits = limits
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
              beam_model: str = 'auto', extents: Optional[Tuple[Any, Any, Any]] = None) -> str:
        """
        Hold a modelled object: build its chain, close the fingers on its thickness.

        :param section: pegflex_model.section.Section of the free length.
        :param material: pegflex_model.material.Material.
        :param extents: (s, width, thickness) of the object's real sections along its free
            length [m] (:func:`pegflex_sim.conversions.extents_from_scan`): the chain's boxes
            take them, so the clearance is the real one; None: the section's own real extents
            (``section.widths`` / ``thicknesses``, as the model sliced them), else the
            rectangle of its A and I (exact for a rectangular section).
        :return: a one-line description.
        :raises ValueError: an unusable section or material.
        """
        from pegflex_model.beam import solve_beam
        if extents is None and section.widths is not None and section.thicknesses is not None:
            extents = (section.s, section.widths, section.thicknesses)
        if extents is not None:
            chain = Chain.from_extents(float(section.s[-1]), *extents, links=self.links)
        else:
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
    def check_trajectory(poses: Any, times: Any, limits: ArmLimits = ArmLimits()) -> str:
        """
        Return '' for a trajectory the arm can follow, else what is wrong and what was expected.

        :param poses: (n, 3) float, gripper poses (x [m], z [m], pitch [rad]), frame cell.
        :param times: (n,) float, [s] time from start.
        :param limits: the speeds checked on every step (finite differences).
        """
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
        if times[0] != 0.0:
            return f'time_from_start must start at 0 s, got {times[0]:g} s at pose 0'
        dt = np.diff(times)
        if np.any(dt <= 0.0):
            i = int(np.argmax(dt <= 0.0))
            return (f'time_from_start must increase strictly, got {times[i]:.9f} s at pose {i} '
                    f'and {times[i + 1]:.9f} s at pose {i + 1}')
        steps = np.diff(poses, axis=0)
        checks = (('linear', 'm/s', np.hypot(steps[:, 0], steps[:, 1]) / dt,
                   limits.max_linear_speed),
                  ('angular', 'rad/s', np.abs(steps[:, 2]) / dt, limits.max_angular_speed))
        for what, unit, speed, limit in checks:
            if np.any(speed > limit * (1.0 + SPEED_SLACK)):
                i = int(np.argmax(speed))
                return (f'the step from pose {i} to {i + 1} needs a {what} speed of '
                        f'{speed[i]:.4g} {unit} ({dt[i]:.3g} s); expected at most the arm limit '
                        f'max_{what}_speed {limit:g} {unit}')
        return ''

    def check_goal(self, poses: Any, times: Any,
                   object_ids: Optional[Mapping[str, str]] = None) -> Optional[Outcome]:
        """
        Return the Outcome that refuses a goal (NOT_GRASPED, INVALID_GOAL), or None to run it.

        :param object_ids: where each id of the request comes from -> the id, e.g.
            ``{'the trajectory': 'strip_40', 'the model': 'strip_40'}``; each must name the
            grasped object.
        """
        if not self.grasped:
            return Outcome(False, float('nan'), NOT_GRASPED,
                           'no object in the gripper: call /pegflex/grasp first')
        for source, object_id in (object_ids or {}).items():
            if object_id != self.object_id:
                return Outcome(False, float('nan'), INVALID_GOAL,
                               f'{source} is for object_id {object_id!r}, but the gripper holds '
                               f'{self.object_id!r}; expected the id of the grasped object')
        problem = self.check_trajectory(poses, times, self.limits)
        if problem:
            return Outcome(False, float('nan'), INVALID_GOAL, problem)
        return None

    def execute(self, poses: Any, times: Any, real_time_factor: float = 1.0,
                stop: Optional[threading.Event] = None,
                feedback: Callable[[float, float, float], None] = lambda p, c, m: None,
                object_ids: Optional[Mapping[str, str]] = None) -> Outcome:
        """
        Follow a trajectory with the grasped object; always return an Outcome.

        Pose i is set when times[i] / real_time_factor has passed since the start; until then
        the motion waits on ``stop``. Once ``stop`` is set (cancel, shutdown) the motion ends
        with CANCELED before the next pose.

        :param poses: (n, 3) float, gripper poses (x [m], z [m], pitch [rad]), frame cell.
        :param times: (n,) float, [s] time from start.
        :param real_time_factor: pace against the wall clock (1 = real time, 0 = flat out).
        :param stop: set to stop the motion; checked before every pose and waited on between.
        :param feedback: called per pose with (progress 0..1, current clearance [m], the
            running minimal clearance [m] the Outcome will report).
        :param object_ids: the request's object ids, see :meth:`check_goal`.
        """
        refused = self.check_goal(poses, times, object_ids)
        if refused is not None:
            return refused
        poses = np.asarray(poses, dtype=np.float64)
        times = np.asarray(times, dtype=np.float64)
        return self._follow(poses, times, real_time_factor, stop, feedback,
                            lambda i: self.arm.solve(poses[i]), time.monotonic())

    def check_joints(self, joints: Any, times: Any) -> tuple:
        """
        Check a joint trajectory before the arm moves; return (refusing Outcome or None, poses).

        Besides the grasp, the joints must be finite and within the arm's limits, the times
        from 0 on and strictly increasing, every point's clamp line in the insertion plane with
        the hand in a planar gripper orientation (within the IK tolerance), and the clamp-line
        poses (forward kinematics) within the speed limits, as a goal's poses are.

        :param joints: (n, 7) arm joint angles [rad]; ``times`` (n,) [s] from the arrival.
        :return: the poses (n, 3) (x, z, pitch) of the points, frame cell.
        """
        from pegflex_sim.arm import gripper_matrix, IK_TOLERANCE
        import pybullet as p
        joints = np.asarray(joints, dtype=np.float64)
        times = np.asarray(times, dtype=np.float64)
        none = np.zeros((0, 3))
        if not self.grasped:
            return Outcome(False, float('nan'), NOT_GRASPED,
                           'no object in the gripper: call /pegflex/grasp first'), none
        if joints.ndim != 2 or joints.shape[1] != 7 or len(joints) < 2:
            return Outcome(False, float('nan'), INVALID_GOAL, 'the joint trajectory needs at '
                           f'least 2 points of 7 arm joints, got shape {joints.shape}'), none
        if not (np.all(np.isfinite(joints)) and np.all(np.isfinite(times))):
            return Outcome(False, float('nan'), INVALID_GOAL,
                           'the joint trajectory holds NaN or inf; expected finite'), none
        lower, upper = self.arm.arm_limits
        outside = (joints < lower - 1e-6) | (joints > upper + 1e-6)
        if np.any(outside):
            i, j = (int(v[0]) for v in np.nonzero(outside))
            return Outcome(False, float('nan'), INVALID_GOAL,
                           f'point {i}: joint {j + 1} at {joints[i, j]:.4f} rad is outside its '
                           f'limits [{lower[j]:.4f}, {upper[j]:.4f}] rad'), none
        if times[0] < 0.0 or np.any(np.diff(times) <= 0.0):
            return Outcome(False, float('nan'), INVALID_GOAL, 'time_from_start must be >= 0 '
                           'and increase strictly from point to point'), none
        poses = np.empty((len(joints), 3))
        with self.lock:
            now = self.arm.joints()
            try:
                for i, q in enumerate(joints):
                    self.arm.set_joints(q)
                    poses[i] = self.arm_pose()
                    pos, quat = self.arm.tool_pose()
                    rot = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
                    goal = gripper_matrix(poses[i][2])
                    angle = math.acos(float(np.clip(0.5 * (np.trace(rot.T @ goal) - 1.0),
                                                    -1.0, 1.0)))
                    off = abs(float(pos[1]) - self.arm.y)
                    if off > IK_TOLERANCE.position or angle > IK_TOLERANCE.orientation:
                        return Outcome(False, float('nan'), INVALID_GOAL, (
                            f'point {i}: the clamp line is {off * 1e3:.2f} mm off the '
                            f'insertion plane y = {self.arm.y:g} m and the hand '
                            f'{math.degrees(angle):.2f} deg off a planar gripper orientation; '
                            f'expected within {IK_TOLERANCE.position * 1e3:.2f} mm / '
                            f'{math.degrees(IK_TOLERANCE.orientation):.2f} deg')), none
            finally:
                self.arm.set_joints(now)
        problem = self.check_trajectory(poses, times - times[0], self.limits)
        if problem:
            return Outcome(False, float('nan'), INVALID_GOAL, problem), none
        return None, poses

    def execute_joints(self, joints: Any, times: Any, real_time_factor: float = 1.0,
                       stop: Optional[threading.Event] = None,
                       feedback: Callable[[float, float, float], None] = lambda p, c, m: None
                       ) -> Outcome:
        """
        Follow a joint trajectory (what a joint_trajectory_controller takes) with the object.

        As a controller does, the arm moves from where it stands to the first point over its
        time_from_start (joint-linear; this approach is not judged: the insertion starts at
        P0, as a goal's does); from there every point is set when due and judged exactly as a
        goal's pose, at the clamp-line pose of its joints (forward kinematics). A contact stops
        the arm where it is (COLLISION).

        :param joints: (n, 7) arm joint angles [rad]; ``times`` (n,) [s] from now.
        """
        refused, poses = self.check_joints(joints, times)
        if refused is not None:
            return refused
        joints = np.asarray(joints, dtype=np.float64)
        times = np.asarray(times, dtype=np.float64)
        stop = stop if stop is not None else threading.Event()
        start = time.monotonic()
        with self.lock:
            now = self.arm.joints()
        if real_time_factor > 0.0 and times[0] > 0.0:
            span = times[0] / real_time_factor
            while not stop.is_set():
                s = min(1.0, (time.monotonic() - start) / span)
                with self.lock:
                    self.arm.set_joints(now + s * (joints[0] - now))
                    pose = self.arm_pose()
                    self.world.set_chain_pose(pose, self.angles(pose[2]))
                if s >= 1.0:
                    break
                stop.wait(APPROACH_STEP)
        return self._follow(poses, times, real_time_factor, stop, feedback,
                            lambda i: self.arm.set_joints(joints[i]), start)

    def _follow(self, poses: np.ndarray, times: np.ndarray, real_time_factor: float,
                stop: Optional[threading.Event], feedback: Callable[[float, float, float], None],
                place: Callable[[int], Any], start: float) -> Outcome:
        """Set pose i with ``place(i)`` when times[i] (scaled) has passed since ``start``."""
        stop = stop if stop is not None else threading.Event()
        if self.mode == 'dynamic':  # hang the chain at the start and let it settle
            with self.lock:
                try:
                    place(0)
                except IkError as exc:
                    return Outcome(False, float('nan'), IK_FAILED, f'pose 0: {exc}')
                self.world.set_chain_pose(poses[0], self.angles(poses[0][2]))
                self.world.settle(SETTLE_TIME, 1e-6)
        judge = Judge(self.target_x)
        for i, pose in enumerate(poses):
            if real_time_factor > 0.0:  # pose i is due at times[i] (scaled)
                ahead = times[i] / real_time_factor - (time.monotonic() - start)
                if ahead > 0.0:
                    stop.wait(ahead)
            if stop.is_set():
                return Outcome(False, _finite(judge.min_distance), CANCELED,
                               f'canceled at pose {i} of {len(poses)}')
            with self.lock:
                try:
                    place(i)
                except IkError as exc:
                    return Outcome(False, _finite(judge.min_distance), IK_FAILED,
                                   f'pose {i}: {exc}')
                if self.mode == 'kinematic':
                    self.world.set_chain_pose(pose, self.angles(pose[2]))
                else:
                    self.world.set_chain_pose(pose, None)
                    dt = times[i] - times[i - 1] if i else 0.0
                    steps = int(math.ceil(dt / self.world.step))
                    while steps > 0 and not stop.is_set():  # a long step stops too
                        self.world.step_dynamic(min(steps, DYNAMIC_CHUNK))
                        steps -= DYNAMIC_CHUNK
                    if stop.is_set():
                        return Outcome(False, _finite(judge.min_distance), CANCELED,
                                       f'canceled at pose {i} of {len(poses)}')
                distance = self.world.distance()
                tip = self.world.tip()
            judge.add(distance, tip[0])  # judged up to the first contact or the depth
            if judge.touched:
                feedback((i + 1) / len(poses), 0.0, 0.0)
                return Outcome(False, 0.0, COLLISION,
                               f'collision with the rim at pose {i} of {len(poses)} '
                               f'(t = {times[i]:.3f} s, tip at x = {tip[0]:.4f} m)')
            feedback((i + 1) / len(poses), max(distance, 0.0), _finite(judge.min_distance))
        success, clearance = judge.verdict()
        if not success:
            return Outcome(False, _finite(clearance), NOT_INSERTED,
                           f'the tip stopped at x = {tip[0]:.4f} m, short of the target depth '
                           f'x = {self.target_x:.4f} m')
        return Outcome(True, clearance, NONE,
                       f'inserted {self.object_id}, minimal clearance {clearance * 1e3:.2f} mm')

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
