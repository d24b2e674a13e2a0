# SPDX-License-Identifier: Apache-2.0
"""``arm_sim``: the simulated arm, gripper and object (action execute_insertion, grasp)."""

import math
import threading
import time
from typing import Dict

from pegflex_common.executor import CellExecutor, run_node, StartupRefused
from pegflex_common.qos import LATCHED_SCENE
from pegflex_executor.conversions import trajectory_from_msg
from pegflex_executor.joint_backend import (check_joint_names, DEFAULT_JOINT_TRAJECTORY_TOPIC,
                                            DEFAULT_VERDICT_TOPIC, JOINT_TRAJECTORY_QOS,
                                            points_of, valid_topic, VERDICT_QOS)
from pegflex_executor.panda import JOINT_NAMES
from pegflex_msgs.action import ExecuteInsertion
from pegflex_msgs.msg import InsertionOutcome
from pegflex_msgs.srv import GraspObject
from pegflex_sim.cell import ArmLimits, SimCell
from pegflex_sim.conversions import (extents_from_scan, image_msg, joint_state_msg, markers_msg,
                                     object_from_model)
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image, JointState
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray


class ArmSim(Node):
    """The pybullet cell behind /pegflex/grasp and /pegflex/execute_insertion."""

    def __init__(self, **kwargs) -> None:
        super().__init__('arm_sim', **kwargs)
        d = self.declare_parameter
        d('mode', 'kinematic', ParameterDescriptor(
            description='object chain: kinematic (beam angles per pitch) | dynamic (springs)',
            read_only=True))
        d('links', 20, ParameterDescriptor(description='revolute joints of the object chain',
                                           read_only=True,
                                           integer_range=[IntegerRange(from_value=1,
                                                                       to_value=200)]))
        d('real_time_factor', 1.0, ParameterDescriptor(
            description='pace of the execution against the wall clock (0 = as fast as possible)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=100.0)]))
        d('camera', False, ParameterDescriptor(
            description='publish /pegflex/camera/image_raw (at camera_rate while the arm or the '
                        'object moves, one image when it stops; none while nothing changes)'))
        d('camera_rate', 1.0, ParameterDescriptor(description='[Hz] camera images', read_only=True,
                                                  floating_point_range=[FloatingPointRange(
                                                      from_value=0.1, to_value=30.0)]))
        d('state_rate', 20.0, ParameterDescriptor(description='[Hz] /joint_states and markers '
                                                              'while the arm or the object moves',
                                                  read_only=True,
                                                  floating_point_range=[FloatingPointRange(
                                                      from_value=1.0, to_value=200.0)]))
        d('feedback_rate', 20.0, ParameterDescriptor(
            description='[Hz] most action feedback messages per second (wall clock); the last '
                        'pose executed always gets one', read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.1, to_value=10000.0)]))
        d('idle_state_rate', 1.0, ParameterDescriptor(
            description='[Hz] /joint_states and markers while nothing moves (an idle arm costs '
                        'the executor little)', read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.1, to_value=200.0)]))
        d('geometry_file', '', ParameterDescriptor(
            description="cell geometry YAML ('' = pegflex_common's); also places the arm base",
            read_only=True))
        d('gui', False, ParameterDescriptor(description='pybullet GUI instead of DIRECT',
                                            read_only=True))
        d('max_linear_speed', ArmLimits.max_linear_speed, ParameterDescriptor(
            description='[m/s] fastest gripper speed in x-z a goal may ask for (finite '
                        'difference per step; default 1.5 x the planner default 0.05)',
            read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.001, to_value=10.0)]))
        d('max_angular_speed', ArmLimits.max_angular_speed, ParameterDescriptor(
            description='[rad/s] fastest pitch rate a goal may ask for (finite difference per '
                        'step; default 1.5 x the planner default 0.5)', read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.001, to_value=100.0)]))
        d('joint_names', list(JOINT_NAMES), ParameterDescriptor(
            description='the names of the arm joints panda_joint1 .. panda_joint7 on '
                        '/joint_states and in a JointTrajectory (as a real arm names them)',
            read_only=True))
        d('joint_trajectory_topic', DEFAULT_JOINT_TRAJECTORY_TOPIC, ParameterDescriptor(
            description='JointTrajectory topic served as a joint_trajectory_controller serves '
                        "its ~/joint_trajectory ('' = none)", read_only=True))
        d('verdict_topic', DEFAULT_VERDICT_TOPIC, ParameterDescriptor(
            description='where the outcome of each JointTrajectory goes (InsertionOutcome)',
            read_only=True))
        p = {n: self.get_parameter(n).value for n in
             ('mode', 'links', 'real_time_factor', 'camera', 'camera_rate', 'state_rate',
              'idle_state_rate', 'geometry_file', 'gui', 'max_linear_speed',
              'max_angular_speed', 'joint_names', 'joint_trajectory_topic', 'verdict_topic')}
        if p['mode'] not in ('kinematic', 'dynamic'):
            raise StartupRefused(f"invalid start-up parameter: mode must be 'kinematic' or "
                                 f"'dynamic', got {p['mode']!r}")
        problem = check_joint_names(p['joint_names'])
        if problem:
            raise StartupRefused(f'invalid start-up parameter: {problem}')
        for name in ('joint_trajectory_topic', 'verdict_topic'):
            if p[name] and not valid_topic(p[name]):
                raise StartupRefused(f'invalid start-up parameter: {name} {p[name]!r} is not '
                                     'a valid ROS topic name')
        self._joint_names = list(p['joint_names'])
        from pegflex_common.cell_geometry import load
        try:
            geometry = load(p['geometry_file'] or None)
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise StartupRefused('invalid start-up parameter: geometry_file '
                                 f"{p['geometry_file']!r}: {err}") from None
        self._cell = SimCell(geometry, p['mode'], p['links'],
                             gui=p['gui'], limits=ArmLimits(p['max_linear_speed'],
                                                            p['max_angular_speed']))
        self._goal_lock = threading.Lock()
        self._accept_lock = threading.Lock()
        # per accepted goal: the event that stops its motion (set on cancel and on shutdown)
        # and the monotonic time a cancel was accepted
        self._stops: Dict[bytes, threading.Event] = {}
        self._cancel_times: Dict[bytes, float] = {}
        self._stops_lock = threading.Lock()
        self._stopping = False
        self.context.on_shutdown(self.stop_motion)
        group = ReentrantCallbackGroup()
        self._joints = self.create_publisher(JointState, '/joint_states', 10)
        self._markers = self.create_publisher(MarkerArray, '/pegflex/markers', LATCHED_SCENE)
        self._images = self.create_publisher(Image, '/pegflex/camera/image_raw',
                                             qos_profile_sensor_data)
        self.create_service(GraspObject, '/pegflex/grasp', self._grasp, callback_group=group)
        self._action = ActionServer(self, ExecuteInsertion, '/pegflex/execute_insertion',
                                    self._execute, goal_callback=self._accept,
                                    handle_accepted_callback=self._accepted,
                                    cancel_callback=self._cancel, callback_group=group)
        self._verdicts = self.create_publisher(InsertionOutcome, p['verdict_topic'],
                                               VERDICT_QOS) if p['verdict_topic'] else None
        self._joint_stop = threading.Event()
        if p['joint_trajectory_topic']:
            self.create_subscription(JointTrajectory, p['joint_trajectory_topic'],
                                     self._on_joint_trajectory, JOINT_TRAJECTORY_QOS,
                                     callback_group=group)
        self._moving_period = int(1e9 / p['state_rate'])
        self._idle_period = int(1e9 / p['idle_state_rate'])
        self._state_lock = threading.Lock()
        self._moved = True  # publish at state_rate until the state has been published once
        self._scene_changed = True  # render one camera image, then only while things move
        self._state_timer = self.create_timer(1.0 / p['state_rate'], self._publish_state,
                                              callback_group=group)
        self.create_timer(1.0 / p['camera_rate'], self._publish_image, callback_group=group)
        self.get_logger().info(f'parameters: {p}')
        self.get_logger().info('arm_sim ready')

    def _grasp(self, request: GraspObject.Request, response: GraspObject.Response):
        with self._accept_lock:  # no goal is accepted while the chain is being swapped
            return self._grasp_locked(request, response)

    def _grasp_locked(self, request: GraspObject.Request, response: GraspObject.Response):
        if self._cell.busy:
            response.error_code = GraspObject.Response.BUSY
            response.message = 'an insertion is running; grasp again when it has finished'
            return response
        try:
            object_id, section, material = object_from_model(request.model)
            # the model's own section extents (DeformationModel section_width/thickness);
            # a client that sends a model without them may send the scan instead
            extents = None if len(request.model.section_width) else extents_from_scan(
                request.object, request.model)
            response.message = self._cell.grasp(object_id, section, material,
                                                request.model.beam_model or 'auto', extents)
        except (ValueError, RuntimeError) as exc:
            response.error_code = GraspObject.Response.INVALID_OBJECT
            response.message = f'cannot grasp the object: {exc}'
            self.get_logger().error(response.message)
            return response
        response.success = True
        self._moving()
        self.get_logger().info(response.message)
        return response

    def _accept(self, goal: ExecuteInsertion.Goal) -> GoalResponse:
        with self._accept_lock:  # check and reserve in one step: two goals never both pass
            if self._cell.busy:
                self.get_logger().warning('goal rejected: an insertion is already running')
                return GoalResponse.REJECT
            self._cell.busy = True  # cleared when _execute ends
        self._moving()
        return GoalResponse.ACCEPT

    def _accepted(self, goal_handle: ServerGoalHandle) -> None:
        with self._stops_lock:
            self._stops[_uuid(goal_handle)] = stop = threading.Event()
            if self._stopping:
                stop.set()
        goal_handle.execute()

    def _cancel(self, goal_handle: ServerGoalHandle) -> CancelResponse:
        """Accept every cancel and wake the goal's motion at once (it ends CANCELED)."""
        with self._stops_lock:
            stop = self._stops.get(_uuid(goal_handle))
            if stop is not None and not stop.is_set():
                self._cancel_times[_uuid(goal_handle)] = time.monotonic()
                stop.set()
        return CancelResponse.ACCEPT

    def goal_running(self) -> bool:
        """Return whether a goal is executing (its motion, or its end still to be said)."""
        with self._stops_lock:
            return self._cell.busy or bool(self._stops)

    def stop_motion(self) -> None:
        """Stop every motion under way and every goal still to come (shutdown)."""
        self._joint_stop.set()
        with self._stops_lock:
            self._stopping = True
            for stop in self._stops.values():
                stop.set()

    def _execute(self, goal_handle: ServerGoalHandle) -> ExecuteInsertion.Result:
        uuid = _uuid(goal_handle)
        with self._stops_lock:
            stop = self._stops.setdefault(uuid, threading.Event())
        result = ExecuteInsertion.Result()
        request = goal_handle.request
        with self._goal_lock:
            try:
                poses, times = trajectory_from_msg(request.trajectory)

                period = 1.0 / self.get_parameter('feedback_rate').value
                last, held = [-math.inf], []  # held: the latest pose not reported yet

                def feedback(progress: float, clearance: float, least: float) -> None:
                    held[:] = [ExecuteInsertion.Feedback(progress=float(progress),
                                                         clearance=float(clearance),
                                                         min_clearance=float(least))]
                    now = time.monotonic()
                    if now - last[0] >= period:  # at most feedback_rate messages a second
                        last[0] = now
                        goal_handle.publish_feedback(held.pop())

                out = self._cell.execute(
                    poses, times, self.get_parameter('real_time_factor').value, stop, feedback,
                    {'the trajectory': request.trajectory.object_id,
                     'the model': request.model.object_id})
                if held and self.context.ok():
                    goal_handle.publish_feedback(held.pop())  # the last pose executed
            except Exception as exc:  # the goal must always end with a result
                out = None
                result.error_code = ExecuteInsertion.Result.INVALID_GOAL
                result.message = f'execution failed: {exc}'
                result.min_clearance = float('nan')
            finally:
                self._cell.busy = False
                with self._state_lock:
                    self._moved = True  # the final state goes out at state_rate too
                    self._scene_changed = True  # and one image of it
                with self._stops_lock:
                    self._stops.pop(uuid, None)
                    canceled_at = self._cancel_times.pop(uuid, None)
        if out is not None:
            result.success, result.min_clearance = out.success, out.min_clearance
            result.error_code, result.message = out.error_code, out.message
        if not self.context.ok():
            return result  # shutting down: nothing can be published any more
        if result.error_code == ExecuteInsertion.Result.CANCELED:
            if canceled_at is None:
                result.message += ' (arm_sim is shutting down)'
            else:
                result.message += (f', {(time.monotonic() - canceled_at) * 1e3:.1f} ms after '
                                   'the cancel request')
                _wait_canceling(goal_handle)
        if result.error_code == ExecuteInsertion.Result.CANCELED and \
                goal_handle.is_cancel_requested:
            goal_handle.canceled()
        elif result.success:
            goal_handle.succeed()
        else:
            goal_handle.abort()  # also a motion stopped by shutdown
        self.get_logger().info(f'execute_insertion: {result.message}')
        return result

    def _on_joint_trajectory(self, msg: JointTrajectory) -> None:
        """
        Execute a JointTrajectory as a joint_trajectory_controller would; say the outcome.

        An empty one stops a running joint motion (the arm holds where it is). One that
        arrives while the arm is busy is refused (a controller would replace the running one:
        not done here), with its outcome published as for any other.
        """
        if not msg.points:
            self._joint_stop.set()
            self.get_logger().info('empty JointTrajectory: stopping the joint motion')
            return
        with self._accept_lock:
            busy = self._cell.busy
            if not busy:
                self._cell.busy = True
                self._joint_stop = stop = threading.Event()
        if busy:
            self._verdict(False, float('nan'), 'JointTrajectory refused: the arm is busy with '
                          'another motion')
            return
        self._moving()
        with self._stops_lock:
            if self._stopping:
                stop.set()
        try:
            try:
                joints, times = points_of(msg, self._joint_names)
            except ValueError as err:
                out = None
                self._verdict(False, float('nan'), f'JointTrajectory refused: {err}')
            else:
                out = self._cell.execute_joints(joints, times,
                                                self.get_parameter('real_time_factor').value,
                                                stop)
        except Exception as exc:  # noqa: B902 - the trajectory must always get an outcome
            out = None
            self._verdict(False, float('nan'), f'JointTrajectory execution failed: {exc}')
        finally:
            self._cell.busy = False
            with self._state_lock:
                self._moved = True
                self._scene_changed = True
        if out is not None:
            # where the motion ended goes out on /joint_states before the verdict, as a
            # controller's joint_state_broadcaster shows the goal reached: the state timer alone
            # could miss it (a motion faster than real time, shorter than one state period, and
            # the next trajectory already moving the arm on a loaded machine)
            if self.context.ok():
                self._publish_state()
            self._verdict(out.success, out.min_clearance, '' if out.success else out.message)
            self.get_logger().info(f'joint trajectory: {out.message}')

    def _verdict(self, success: bool, clearance: float, reason: str) -> None:
        if not success:
            self.get_logger().error(reason)
        if self._verdicts is None or not self.context.ok():
            return
        msg = InsertionOutcome(object_id=self._cell.object_id, success=bool(success),
                               min_clearance=float(clearance), failure_reason=reason)
        msg.header.stamp = self.get_clock().now().to_msg()
        self._verdicts.publish(msg)

    def _moving(self) -> None:
        """Publish the state at state_rate from now on, until the cell is idle again."""
        with self._state_lock:
            self._moved = True
            self._scene_changed = True
            if self._state_timer.timer_period_ns != self._moving_period:
                self._state_timer.timer_period_ns = self._moving_period
                self._state_timer.reset()  # the new period starts now, not after the idle one

    def _publish_state(self) -> None:
        from pegflex_sim.arm import GRIPPER_JOINT
        with self._state_lock:  # after this state, idle_state_rate unless something moves
            moving, self._moved = self._cell.busy or self._moved, False
            period = self._moving_period if moving else self._idle_period
            if self._state_timer.timer_period_ns != period:
                self._state_timer.timer_period_ns = period
        stamp = self.get_clock().now().to_msg()
        with self._cell.lock:
            q = list(self._cell.arm.joints()) + [0.5 * self._cell.arm.gripper()]
        self._joints.publish(joint_state_msg(self._joint_names + [GRIPPER_JOINT], q, stamp))
        self._markers.publish(markers_msg(self._cell.geometry, self._cell.chain_bodies(),
                                          stamp))

    def _publish_image(self) -> None:
        if not self.get_parameter('camera').value:
            return
        with self._state_lock:  # an unchanged scene is not rendered again (a render holds the
            fresh, self._scene_changed = self._cell.busy or self._scene_changed, False  # GIL)
        if fresh:
            self._images.publish(image_msg(self._cell.camera_image(),
                                           self.get_clock().now().to_msg(), 'camera'))

    def destroy_node(self) -> None:
        """Stop any motion, disconnect pybullet, then destroy the node."""
        self.stop_motion()
        self._cell.close()
        super().destroy_node()


def _uuid(goal_handle: ServerGoalHandle) -> bytes:
    return bytes(goal_handle.goal_id.uuid)


def _wait_canceling(goal_handle: ServerGoalHandle, timeout: float = 1.0) -> None:
    """
    Wait, bounded, until the goal's state is CANCELING.

    The cancel callback wakes the motion before rclpy moves the goal to CANCELING (right after
    the callback returns); ``canceled()`` is only valid from there.
    """
    deadline = time.monotonic() + timeout
    while not goal_handle.is_cancel_requested and time.monotonic() < deadline:
        time.sleep(0.0005)


def _let_the_goal_end(node: ArmSim, executor: CellExecutor) -> None:
    """On the way out: stop the motion, then let the stopped goal end on the graph."""
    node.stop_motion()  # SIGINT leaves the context up: stop the goal before waiting for it
    # let the stopped goal end on the graph (its result, rclpy's status updates) before
    # the executor drops its queued work: bounded, and only while the context is up. The
    # result goes out from a task the result's future schedules once the execute callback
    # has returned (tasks_pending), after the goal stopped running and its callback left
    # the pool
    deadline = time.monotonic() + 1.0
    while node.context.ok() and time.monotonic() < deadline and \
            (node.goal_running() or executor.in_flight() or executor.tasks_pending()):
        executor.spin_once(timeout_sec=0.02)


def main(args=None) -> int:
    """Run arm_sim under the cell's multi-threaded executor (exit 2: a start-up refusal)."""
    return run_node(ArmSim,
                    lambda node: CellExecutor(num_threads=4, report=node.get_logger().error),
                    args=args, shutdown_timeout=5.0, on_stop=_let_the_goal_end)


if __name__ == '__main__':
    main()
