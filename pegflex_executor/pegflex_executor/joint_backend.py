# SPDX-License-Identifier: Apache-2.0
"""
The coordinator's joint-trajectory back end: an insertion as a ros2_control JointTrajectory.

What a joint_trajectory_controller (ros2_controllers) takes on its ``~/joint_trajectory`` topic:
the planned InsertionTrajectory (gripper poses in frame cell) is turned into the arm's joint
angles by the Panda's kinematics (:mod:`pegflex_executor.panda`, warm-started from the arm's
current /joint_states), one JointTrajectoryPoint per planned pose, ``time_from_start`` = the
planned time plus ``approach_time`` (the controller moves the arm from where it stands to P0 in
that time, as a joint_trajectory_controller interpolates from its current state to the first
point). The header stamp is zero: start at once.

The arm is then followed on ``/joint_states``: the motion has ended when the joints are within
``goal_tolerance`` of the last point. What a joint-state stream cannot tell, whether the object
touched the rim and how close it came, comes from an insertion judge on ``verdict_topic``
(pegflex_msgs/InsertionOutcome of the grasped object; arm_sim publishes one after each
JointTrajectory it executes); with ``verdict_topic`` '' the outcome is the motion alone
(success = the arm reached the end in time, min_clearance NaN: not measured).
"""

import math
import threading
import time
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np
from pegflex_common.qos import EVENT_QOS
from pegflex_executor import panda
from pegflex_executor.conversions import duration, trajectory_from_msg
from pegflex_msgs.msg import InsertionOutcome
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

#: /joint_states as the follower subscribes: best effort matches a reliable publisher (arm_sim,
#: ros2_control's joint_state_broadcaster) and a best-effort one alike; a lost state is replaced
#: by the next one
JOINT_STATES_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
#: the JointTrajectory publisher: reliable, volatile, keep last 10 (a joint_trajectory_controller
#: subscribes with the system default QoS, reliable)
JOINT_TRAJECTORY_QOS = EVENT_QOS
#: insertion verdicts (/pegflex/insertion_verdict): reliable, volatile, keep last 10
VERDICT_QOS = EVENT_QOS
BACKENDS = ('action', 'joint_trajectory')
#: the controller topic of a joint_trajectory_controller named panda_arm_controller (the name
#: the Panda's ros2_control / MoveIt configurations give it)
DEFAULT_JOINT_TRAJECTORY_TOPIC = '/panda_arm_controller/joint_trajectory'
DEFAULT_VERDICT_TOPIC = '/pegflex/insertion_verdict'


def valid_topic(name: str) -> bool:
    """Return whether ``name`` is a valid ROS topic name (absolute or relative)."""
    from rclpy.validate_topic_name import validate_topic_name
    from rclpy.exceptions import InvalidTopicNameException
    try:
        validate_topic_name(name)
    except InvalidTopicNameException:
        return False
    return True


def check_joint_names(names: Sequence[str]) -> str:
    """Return '' for a usable joint_names value, else what is wrong and what is expected."""
    names = list(names)
    expected = f'{len(panda.JOINT_NAMES)} distinct non-empty names, one per arm joint in ' \
        f'the order {", ".join(panda.JOINT_NAMES)}'
    if len(names) != len(panda.JOINT_NAMES):
        return f'joint_names has {len(names)} names {names}; expected {expected}'
    bad = [n for n in names if not n or n != n.strip() or any(c.isspace() for c in n)]
    if bad:
        return f'joint_names {names} holds an empty name or one with spaces; expected {expected}'
    if len(set(names)) != len(names):
        return f'joint_names {names} names a joint twice; expected {expected}'
    return ''


class Result:
    """What an insertion through the joint-trajectory back end ended with."""

    def __init__(self, success: bool, min_clearance: float, message: str) -> None:
        self.success, self.min_clearance, self.message = success, min_clearance, message


class JointTrajectoryBackend:
    """
    Send insertions as JointTrajectory messages and follow /joint_states (see module doc).

    :param node: the coordinator (its clock, logger, publishers and subscriptions).
    :param topic: the controller's trajectory topic, e.g. /panda_arm_controller/joint_trajectory.
    :param joint_names: the arm's 7 joints in the order of :data:`panda.JOINT_NAMES`.
    :param geometry: pegflex_common CellGeometry (arm base, insertion plane).
    :param verdict_topic: the insertion judge's topic ('' = none).
    """

    def __init__(self, node, topic: str, joint_names: Sequence[str], geometry,
                 verdict_topic: str, callback_group=None) -> None:
        self._node = node
        self.topic = topic
        self.joint_names = list(joint_names)
        self._base = (geometry.arm_base_x, geometry.arm_base_y, geometry.arm_base_z)
        self._plane = geometry.hole_y
        self._cond = threading.Condition()
        self._state: Optional[np.ndarray] = None  # latest arm joints, in joint_names order
        self._state_count = 0
        self._verdicts: Dict[str, InsertionOutcome] = {}
        self._pub = node.create_publisher(JointTrajectory, topic, JOINT_TRAJECTORY_QOS)
        node.create_subscription(JointState, '/joint_states', self._on_state, JOINT_STATES_QOS,
                                 callback_group=callback_group)
        self.verdict_topic = verdict_topic
        if verdict_topic:
            node.create_subscription(InsertionOutcome, verdict_topic, self._on_verdict,
                                     VERDICT_QOS, callback_group=callback_group)

    def _on_state(self, msg: JointState) -> None:
        index = {n: i for i, n in enumerate(msg.name)}
        if not all(n in index for n in self.joint_names) or \
                len(msg.position) < len(msg.name):
            return  # another robot's or a partial state
        q = np.array([msg.position[index[n]] for n in self.joint_names])
        with self._cond:
            self._state, self._state_count = q, self._state_count + 1
            self._cond.notify_all()

    def _on_verdict(self, msg: InsertionOutcome) -> None:
        with self._cond:
            self._verdicts[msg.object_id] = msg
            self._cond.notify_all()

    def joints(self) -> Optional[np.ndarray]:
        """Return the arm's latest joint positions (joint_names order), or None."""
        with self._cond:
            return None if self._state is None else self._state.copy()

    def to_msg(self, joints: np.ndarray, times: np.ndarray, approach_time: float
               ) -> JointTrajectory:
        """Return the JointTrajectory of joint positions (n, 7) at times (n,) [s]."""
        msg = JointTrajectory(joint_names=list(self.joint_names))
        for q, t in zip(joints, times):
            msg.points.append(JointTrajectoryPoint(
                positions=[float(v) for v in q], time_from_start=duration(approach_time + t)))
        return msg

    def plan(self, trajectory, seed: Optional[Sequence[float]]) -> tuple:
        """Return (joints (n, 7), times (n,)) of an InsertionTrajectory; raises IkError."""
        poses, times = trajectory_from_msg(trajectory)
        return panda.joint_path(poses, times, self._plane, self._base, seed), times

    def execute(self, trajectory, object_id: str, *, approach_time: float,
                goal_tolerance: float, wait_timeout: float, margin: float,
                stopped: Callable[[], bool]) -> Result:
        """
        Send one insertion and follow it to its end; raise RuntimeError when it cannot start.

        :param wait_timeout: [s] wait for the first /joint_states and for a controller.
        :param margin: [s] beyond the trajectory's end before the motion counts as not finished
            (the controller is then told to stop: an empty JointTrajectory).
        :param stopped: returns True when the coordinator shuts down (the wait ends).
        """
        deadline = time.monotonic() + wait_timeout
        with self._cond:
            self._cond.wait_for(lambda: self._state is not None or stopped(),
                                max(0.0, deadline - time.monotonic()))
        seed = self.joints()
        if seed is None:
            raise RuntimeError(f'no /joint_states with the joints {self.joint_names} within '
                               f'{wait_timeout:g} s (is the arm or its joint_state_broadcaster '
                               'running, and are joint_names right?)')
        try:
            joints, times = self.plan(trajectory, seed)
        except panda.IkError as err:
            raise RuntimeError(f'IK: {err}') from None
        while self._pub.get_subscription_count() == 0 and time.monotonic() < deadline \
                and not stopped():
            time.sleep(0.02)
        if self._pub.get_subscription_count() == 0:
            raise RuntimeError(f'no controller subscribes to {self.topic} within '
                               f'{wait_timeout:g} s')
        msg = self.to_msg(joints, times, approach_time)
        end = joints[-1]
        with self._cond:
            self._verdicts.pop(object_id, None)
            count0 = self._state_count
        self._pub.publish(msg)
        limit = time.monotonic() + approach_time + float(times[-1]) + margin

        def reached() -> bool:
            return self._state_count > count0 and self._state is not None and \
                float(np.max(np.abs(self._state - end))) <= goal_tolerance

        def verdict() -> Optional[InsertionOutcome]:
            return self._verdicts.get(object_id) if self.verdict_topic else None

        with self._cond:
            if self.verdict_topic:  # the judge says when it is over (a collision stops early)
                self._cond.wait_for(lambda: verdict() is not None or stopped(),
                                    max(0.0, limit - time.monotonic()))
                got = verdict()
                if got is not None and got.success:  # the last state reaches the end too
                    self._cond.wait_for(lambda: reached() or stopped(), 2.0)
            else:
                got = None
                self._cond.wait_for(lambda: reached() or stopped(),
                                    max(0.0, limit - time.monotonic()))
            at_end = reached()
            error = math.nan if self._state is None else \
                float(np.max(np.abs(self._state - end)))
        if stopped():
            self.stop()
            raise RuntimeError('the coordinator is shutting down (the controller was told to '
                               'stop)')
        if self.verdict_topic:
            if got is None:
                self.stop()
                return Result(False, math.nan, f'no insertion verdict on {self.verdict_topic} '
                              f'within {approach_time + times[-1] + margin:.1f} s (the '
                              'controller was told to stop)')
            if got.success and not at_end:
                return Result(False, got.min_clearance, 'the judge saw the object inserted '
                              f'but /joint_states did not reach the last point (joint error '
                              f'{error:.4f} rad > goal_tolerance {goal_tolerance:g} rad)')
            return Result(got.success, got.min_clearance,
                          got.failure_reason or f'inserted, minimal clearance '
                          f'{got.min_clearance * 1e3:.2f} mm (judge: {self.verdict_topic})')
        if not at_end:
            self.stop()
            return Result(False, math.nan, 'the arm did not reach the last point within '
                          f'{approach_time + times[-1] + margin:.1f} s (joint error '
                          f'{error:.4f} rad > goal_tolerance {goal_tolerance:g} rad; the '
                          'controller was told to stop)')
        return Result(True, math.nan, 'followed the trajectory to its end (no insertion '
                      'judge: contact and clearance not measured)')

    def stop(self) -> None:
        """Tell the controller to stop: an empty JointTrajectory (it holds the position)."""
        self._pub.publish(JointTrajectory(joint_names=list(self.joint_names)))


def points_of(msg: JointTrajectory, names: Sequence[str]) -> tuple:
    """
    Return (positions (n, len(names)), times (n,) [s]) of a JointTrajectory in ``names`` order.

    :raises ValueError: a joint of ``names`` missing or given twice, points of the wrong size.
    """
    given: List[str] = list(msg.joint_names)
    missing = [n for n in names if n not in given]
    if missing or len(set(given)) != len(given):
        raise ValueError(f'the trajectory names the joints {given}; expected each of '
                         f'{list(names)} once')
    order = [given.index(n) for n in names]
    rows, times = [], []
    for i, p in enumerate(msg.points):
        if len(p.positions) != len(given):
            raise ValueError(f'point {i} has {len(p.positions)} positions for '
                             f'{len(given)} joints')
        rows.append([p.positions[k] for k in order])
        times.append(p.time_from_start.sec + p.time_from_start.nanosec * 1e-9)
    return np.array(rows, dtype=np.float64).reshape(len(rows), len(names)), \
        np.array(times, dtype=np.float64)
