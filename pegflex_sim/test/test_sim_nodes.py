# SPDX-License-Identifier: Apache-2.0
"""
arm_sim and scanner over real DDS: action with feedback, grasp, joint_states, scans.

arm_sim: cancel and SIGINT within a bound during an hour-long wait, refused goals, and the
planner's trajectories followed.
"""

import copy
import math
import os
import re
import signal
import subprocess
import threading
import time

from conftest import wait_until
import numpy as np
from pegflex_common.cell_geometry import load
from pegflex_executor.conversions import trajectory_to_msg
# rclpy's ActionClient can drop a goal's fast answer under a multi-threaded executor (see
# pegflex_executor/test/test_executor_action_client.py); the coordinator's does not
from pegflex_executor.coordinator_node import SerialisedActionClient as ActionClient
from pegflex_executor.trajectory import plan_insertion
from pegflex_model.conversions import deformation_to_msg, material_to_msg, mesh_to_msg, scan_mesh
from pegflex_msgs.action import ExecuteInsertion
from pegflex_msgs.msg import DeformationModel, ScannedObject
from pegflex_msgs.srv import GraspObject
from pegflex_sim import objects
import pytest
from sensor_msgs.msg import Image, JointState
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

pytestmark = pytest.mark.dds


class Inbox:
    """Messages of one topic, collected by the test node's executor thread."""

    def __init__(self, node, msg_type, topic, qos=10):
        self.items, self._event = [], threading.Event()
        self.sub = node.create_subscription(msg_type, topic, self._on, qos)

    def _on(self, msg):
        self.items.append(msg)
        self._event.set()

    def wait(self, count=1, timeout=30.0):
        deadline = time.monotonic() + timeout
        while len(self.items) < count:
            assert time.monotonic() < deadline, f'only {len(self.items)} messages in {timeout} s'
            time.sleep(0.02)
        return self.items


class Feedback:
    """
    The action's feedback topic, read directly; messages in arrival order, per goal.

    rclpy's ActionClient stops calling a goal's feedback callback once it has its result, but
    the last feedback may land after the result (topic vs service): this subscription keeps it.
    """

    TOPIC = '/pegflex/execute_insertion/_action/feedback'

    def __init__(self, node):
        self._items, self._cond = [], threading.Condition()
        self.sub = node.create_subscription(ExecuteInsertion.Impl.FeedbackMessage, self.TOPIC,
                                            self._on, 100)

    def _on(self, msg):
        with self._cond:
            self._items.append(msg)
            self._cond.notify_all()

    def matched(self, timeout=30.0):
        """Wait until the subscription is matched with arm_sim's feedback publisher."""
        deadline = time.monotonic() + timeout
        while self.sub.get_publisher_count() < 1:
            assert time.monotonic() < deadline, f'{self.TOPIC} not matched in {timeout} s'
            time.sleep(0.01)

    def of(self, handle):
        """Return the feedback of one goal (ClientGoalHandle), in arrival order."""
        with self._cond:
            return [m.feedback for m in self._items
                    if bytes(m.goal_id.uuid) == bytes(handle.goal_id.uuid)]

    def wait_final(self, handle, timeout=30.0):
        """Wait for the goal's feedback of its last pose (progress 1) and return it."""
        with self._cond:
            assert self._cond.wait_for(lambda: any(f.progress >= 1.0 for f in self.of(handle)),
                                       timeout), \
                f'no feedback with progress 1 in {timeout} s: {self.of(handle)[-3:]}'
            return self.of(handle)[-1]


def strip(name='strip_60'):
    obj = objects.resolve(name)
    deformation = objects.model(obj)
    scan = ScannedObject(object_id=name, mesh=mesh_to_msg(obj.vertices, obj.faces),
                         material=material_to_msg(obj.material), grasp_depth=obj.grasp_depth)
    return obj, deformation, scan, deformation_to_msg(deformation, name)


def send(ros_client, action, goal, feedback=None, timeout=90.0):
    assert action.wait_for_server(timeout_sec=30.0), 'execute_insertion not available'
    handle = ros_client.wait(action.send_goal_async(goal, feedback_callback=feedback), 30.0)
    assert handle.accepted
    return handle, handle.get_result_async()


def test_arm_sim_grasp_execute_feedback_cancel_and_bad_input(spawn, ros_exe, ros_client):
    # feedback for every pose (a pose every 10 ms at 0.05 m/s), so that its clearances are
    # the motion's own
    node = spawn(ros_exe('pegflex_sim', 'arm_sim'), '--ros-args', '-p', 'links:=10',
                 '-p', 'real_time_factor:=1.0', '-p', 'camera:=true', '-p', 'camera_rate:=2.0',
                 '-p', 'feedback_rate:=10000.0')
    node.wait_for_output('arm_sim ready', timeout=60)
    n = ros_client.node
    joints = Inbox(n, JointState, '/joint_states')
    markers = Inbox(n, MarkerArray, '/pegflex/markers')
    from rclpy.qos import qos_profile_sensor_data
    images = Inbox(n, Image, '/pegflex/camera/image_raw', qos_profile_sensor_data)
    grasp = n.create_client(GraspObject, '/pegflex/grasp')
    action = ActionClient(n, ExecuteInsertion, '/pegflex/execute_insertion')
    obj, deformation, scan, model = strip()
    traj = plan_insertion(deformation.section, obj.material, (0.5, 0.5, 0.5), load())
    goal = ExecuteInsertion.Goal(trajectory=trajectory_to_msg(traj, 'strip_60',
                                                              n.get_clock().now().to_msg()),
                                 model=model)
    # nothing grasped yet
    _, result = send(ros_client, action, goal)
    res = ros_client.wait(result, 60.0).result
    assert not res.success and res.error_code == ExecuteInsertion.Result.NOT_GRASPED
    # a grasp without section is refused, the node keeps serving
    bad = ros_client.call(grasp, GraspObject.Request(model=DeformationModel(object_id='x')))
    assert not bad.success and bad.error_code == GraspObject.Response.INVALID_OBJECT
    assert 'carries no section' in bad.message and 'compute_deformation' in bad.message
    ok = ros_client.call(grasp, GraspObject.Request(model=model))
    assert ok.success, ok.message
    # the straight-line cp inserts the 60 mm strip; feedback carries progress and clearance
    feedback = Feedback(n)
    feedback.matched()
    handle, result = send(ros_client, action, goal)
    res = ros_client.wait(result, 90.0).result
    assert res.success, res.message
    assert res.error_code == ExecuteInsertion.Result.NONE
    assert 0.0 < res.min_clearance < 0.5 * 0.014
    # feedback travels on a topic (keep last 10: some may be dropped), the result on a
    # service: the last pose's feedback (progress 1) comes, but maybe after the result
    final = feedback.wait_final(handle, 30.0)
    assert final.min_clearance == pytest.approx(res.min_clearance, rel=0.0, abs=1e-12)
    progress = [f.progress for f in feedback.of(handle)]
    assert progress == sorted(progress)
    least = [f.min_clearance for f in feedback.of(handle)]
    assert least == sorted(least, reverse=True)  # a running minimum
    # a trajectory with NaN: INVALID_GOAL with a reason, and the node stays up
    nan_goal = ExecuteInsertion.Goal(trajectory=trajectory_to_msg(traj, 'strip_60', goal
                                                                  .trajectory.header.stamp),
                                     model=model)
    nan_goal.trajectory.poses[3].z = math.nan
    _, result = send(ros_client, action, nan_goal)
    res = ros_client.wait(result, 60.0).result
    assert not res.success and res.error_code == ExecuteInsertion.Result.INVALID_GOAL
    assert 'NaN' in res.message
    # a cp that drives the 60 mm strip into the rim: collision
    low = plan_insertion(deformation.section, obj.material, (-0.5, -0.5, 1.5), load())
    _, result = send(ros_client, action, ExecuteInsertion.Goal(
        trajectory=trajectory_to_msg(low, 'strip_60', goal.trajectory.header.stamp),
        model=model))
    res = ros_client.wait(result, 90.0).result
    assert not res.success and res.error_code == ExecuteInsertion.Result.COLLISION, res.message
    # cancel after the first feedback, on the same path 5x slower (6 s: a 1.2 s motion ended
    # before a cancel sent at its first feedback arrived, once, on a busy CI machine)
    slow = copy.deepcopy(goal)
    for stamp in slow.trajectory.time_from_start:
        total = 5 * (stamp.sec * 1_000_000_000 + stamp.nanosec)
        stamp.sec, stamp.nanosec = divmod(total, 1_000_000_000)
    first = threading.Event()
    handle, result = send(ros_client, action, slow, lambda m: first.set())
    assert first.wait(30.0)
    sent = time.monotonic()
    ros_client.wait(handle.cancel_goal_async(), 30.0)
    answered = time.monotonic() - sent
    res = ros_client.wait(result, 60.0)
    assert res.result.error_code == ExecuteInsertion.Result.CANCELED, \
        f'{res.result.message} (the cancel answered {answered:.2f} s after it was sent)'
    # the state topics
    names = joints.wait()[-1].name
    assert names[:7] == [f'panda_joint{i}' for i in range(1, 8)]
    assert names[7] == 'panda_finger_joint1' and len(names) == 8
    assert joints.items[-1].position[7] == pytest.approx(0.5 * 0.002, abs=1e-6)  # jaws closed
    bodies = [m for m in markers.wait()[-1].markers if m.ns == 'sim_object']
    assert len(bodies) == 11
    img = images.wait()[-1]
    assert (img.width, img.height, img.encoding) == (160, 120, 'rgb8')
    assert len(img.data) == 160 * 120 * 3
    # an idle cell renders no more images. The end of the motion still comes: the image of the
    # final state (stamped ~0.1-0.4 s after the result here) and, on a loaded machine, images
    # published while the arm moved that arrive after the result (a topic is not ordered with
    # the action's result: two came after it in one CI run, where one was allowed); then the
    # images stop: a cell rendering at 2 Hz sends one every 0.5 s, never a 1.5 s gap
    deadline = time.monotonic() + 15.0
    while True:
        seen = len(images.items)
        time.sleep(1.5)
        if len(images.items) == seen:
            break
        assert time.monotonic() < deadline, 'the idle cell kept rendering camera images'
    time.sleep(2.0)
    assert len(images.items) == seen


# [s] the cancel takes effect in the node within 0.1 s (measured there, from the cancel
# callback to the result, and reported in the result's message); seen from the test, the
# cancel response and the result each cross DDS on a 2-core machine that runs other builds
# and tests, where a round trip has been seen to take some 100 ms: 1 s still tells a stop at
# once from a motion that waits for its next pose, an hour away
CANCEL_BOUND = 1.0
# [s] SIGINT to process exit: stop the motion, join the executor, disconnect pybullet, exit
SIGINT_BOUND = 1.0


def arm_with(spawn, ros_exe, ros_client, name, *params, cp=(0.5, 0.5, 0.5)):
    """Start arm_sim, grasp the catalogue object ``name``; return (node, action, planned)."""
    node = spawn(ros_exe('pegflex_sim', 'arm_sim'), '--ros-args', '-p', 'links:=6', *params)
    node.wait_for_output('arm_sim ready', timeout=60)
    n = ros_client.node
    grasp = n.create_client(GraspObject, '/pegflex/grasp')
    obj, deformation, scan, model = strip(name)
    reply = ros_client.call(grasp, GraspObject.Request(model=model))
    assert reply.success, reply.message
    action = ActionClient(n, ExecuteInsertion, '/pegflex/execute_insertion')
    return node, action, planned_goal(ros_client, name, cp)


def planned_goal(ros_client, name, cp=(0.5, 0.5, 0.5)):
    """Return the goal the cell sends for ``name``: the planner's trajectory and the model."""
    obj, deformation, _, model = strip(name)
    traj = plan_insertion(deformation.section, obj.material, cp, load())
    stamp = ros_client.node.get_clock().now().to_msg()
    return ExecuteInsertion.Goal(trajectory=trajectory_to_msg(traj, name, stamp), model=model)


def hour_goal(goal):
    """Return the goal's first two poses, the second due 3600 s after the first."""
    from builtin_interfaces.msg import Duration
    slow = copy.deepcopy(goal)
    slow.trajectory.poses = slow.trajectory.poses[:2]
    slow.trajectory.time_from_start = [Duration(), Duration(sec=3600)]
    return slow


def test_arm_sim_cancels_a_goal_whose_next_pose_is_an_hour_away(spawn, ros_exe, ros_client):
    from action_msgs.msg import GoalStatus
    from action_msgs.srv import CancelGoal
    _, action, goal = arm_with(spawn, ros_exe, ros_client, 'strip_60')
    first = threading.Event()
    handle, result = send(ros_client, action, hour_goal(goal), lambda m: first.set())
    assert first.wait(30.0), 'no feedback for pose 0'  # pose 0 is done; pose 1 is an hour off
    # times taken as each wait returns (a future's done callbacks run later, on the executor)
    stamps = {}
    sent = time.monotonic()
    cancel = handle.cancel_goal_async()
    reply = ros_client.wait(cancel, 30.0)
    stamps['accepted'] = time.monotonic()
    assert reply.return_code == CancelGoal.Response.ERROR_NONE and reply.goals_canceling
    wrapped = ros_client.wait(result, 30.0)
    stamps['result'] = time.monotonic()
    assert wrapped.status == GoalStatus.STATUS_CANCELED
    res = wrapped.result
    assert res.error_code == ExecuteInsertion.Result.CANCELED and not res.success
    assert 'canceled at pose 1 of 2' in res.message, res.message
    in_node = float(re.search(r'([\d.]+) ms after the cancel request', res.message).group(1))
    seen = {k: t - sent for k, t in stamps.items()}
    print(f'cancel: {in_node:.1f} ms in the node; from the request, the response after '
          f'{seen["accepted"] * 1e3:.1f} ms, the result after {seen["result"] * 1e3:.1f} ms')
    assert in_node < 100.0, res.message
    assert stamps['result'] - stamps['accepted'] < CANCEL_BOUND, seen
    assert seen['result'] < CANCEL_BOUND, seen
    assert res.min_clearance > 0.0  # the distance at pose 0
    # the cell is free again: the planned trajectory is accepted and inserts
    _, result = send(ros_client, action, goal)
    res = ros_client.wait(result, 90.0).result
    assert res.success and res.error_code == ExecuteInsertion.Result.NONE, res.message


def test_arm_sim_exits_cleanly_on_sigint_during_a_goal(spawn, ros_exe, ros_client):
    node, action, goal = arm_with(spawn, ros_exe, ros_client, 'strip_60')
    first = threading.Event()
    send(ros_client, action, hour_goal(goal), lambda m: first.set())
    assert first.wait(30.0), 'no feedback for pose 0'
    sent = time.monotonic()
    os.killpg(node.popen.pid, signal.SIGINT)
    try:
        code = node.popen.wait(10.0)
    except subprocess.TimeoutExpired:
        raise AssertionError(f'arm_sim still running 10 s after SIGINT:\n{node.output()}')
    elapsed = time.monotonic() - sent
    print(f'SIGINT to exit: {elapsed * 1e3:.0f} ms')
    assert code == 0, node.output()
    assert elapsed < SIGINT_BOUND, (elapsed, node.output())
    assert 'Traceback' not in node.output(), node.output()


def test_arm_sim_refuses_goals_it_must_not_follow_and_says_why(spawn, ros_exe, ros_client):
    from builtin_interfaces.msg import Duration
    # (1, 1, 0) is a control point that inserts the 80 mm strip (the straight line collides)
    _, action, goal = arm_with(spawn, ros_exe, ros_client, 'strip_80',
                               '-p', 'real_time_factor:=0.0', cp=(1.0, 1.0, 0.0))

    def refused(bad, *words):
        feedback = []
        _, result = send(ros_client, action, bad, feedback.append)
        res = ros_client.wait(result, 60.0).result
        assert not res.success and res.error_code == ExecuteInsertion.Result.INVALID_GOAL, \
            res.message
        assert math.isnan(res.min_clearance), res  # refused before the arm moved
        for word in words:
            assert word in res.message, (word, res.message)
        return res.message

    # another object's trajectory and model: the message names both objects
    refused(planned_goal(ros_client, 'strip_40'), "'strip_40'", "'strip_80'", 'trajectory')
    wrong_model = copy.deepcopy(goal)
    wrong_model.model.object_id = 'strip_40'
    refused(wrong_model, 'model', "'strip_40'", "'strip_80'")
    # time_from_start must start at 0 and increase strictly
    late = copy.deepcopy(goal)
    late.trajectory.time_from_start[0] = Duration(nanosec=1000)
    refused(late, 'start at 0', 'pose 0')
    flat = copy.deepcopy(goal)
    flat.trajectory.time_from_start[2] = flat.trajectory.time_from_start[1]
    refused(flat, 'increase strictly', 'pose 1', 'pose 2')
    # a 0.3 m step within 1 ms (300 m/s) and a 0.1 rad turn within 1 ms (100 rad/s)
    jump = copy.deepcopy(goal)
    jump.trajectory.poses[1].x += 0.3
    jump.trajectory.time_from_start[1] = Duration(nanosec=1_000_000)
    refused(jump, 'pose 0 to 1', 'linear speed', '300 m/s', 'max_linear_speed 0.075 m/s')
    turn = copy.deepcopy(goal)
    turn.trajectory.poses[1].pitch += 0.1
    turn.trajectory.time_from_start[1] = Duration(nanosec=1_000_000)
    refused(turn, 'pose 0 to 1', 'angular speed', 'max_angular_speed 0.75 rad/s')
    # NaN stays refused as before
    nan = copy.deepcopy(goal)
    nan.trajectory.poses[3].z = math.nan
    refused(nan, 'NaN', 'pose 3')
    # the planner's own trajectory, as the cell sends it, is followed
    _, result = send(ros_client, action, goal)
    res = ros_client.wait(result, 90.0).result
    assert res.success and res.error_code == ExecuteInsertion.Result.NONE, res.message


def test_arm_sim_dynamic_mode_inserts_and_reports(spawn, ros_exe, ros_client):
    node = spawn(ros_exe('pegflex_sim', 'arm_sim'), '--ros-args', '-p', 'mode:=dynamic',
                 '-p', 'links:=6', '-p', 'real_time_factor:=0.0', '-p', 'feedback_rate:=5.0')
    node.wait_for_output('arm_sim ready', timeout=60)
    n = ros_client.node
    grasp = n.create_client(GraspObject, '/pegflex/grasp')
    action = ActionClient(n, ExecuteInsertion, '/pegflex/execute_insertion')
    obj, deformation, scan, model = strip()
    assert ros_client.call(grasp, GraspObject.Request(model=model)).success
    traj = plan_insertion(deformation.section, obj.material, (0.5, 0.5, 0.5), load())
    goal = ExecuteInsertion.Goal(trajectory=trajectory_to_msg(traj, 'strip_60',
                                                              n.get_clock().now().to_msg()),
                                 model=model)
    feedback = Feedback(n)
    feedback.matched()
    started = time.monotonic()
    handle, result = send(ros_client, action, goal)
    res = ros_client.wait(result, 120.0).result
    elapsed = time.monotonic() - started
    assert res.success, res.message
    assert 0.0 < res.min_clearance < 0.007
    # at most feedback_rate (5 Hz) messages a second, and one for the last pose executed
    assert feedback.wait_final(handle).min_clearance == res.min_clearance
    received = feedback.of(handle)
    assert 1 <= len(received) <= 5.0 * elapsed + 2, (len(received), elapsed)
    assert len(received) < len(traj.poses)


def test_scanner_on_request_with_bad_entries(spawn, ros_exe, ros_client, tmp_path):
    good = tmp_path / 'part.stl'
    import trimesh
    trimesh.creation.box(extents=(0.05, 0.015, 0.002)).export(good)
    broken = tmp_path / 'broken.ply'
    broken.write_text('ply\nthis is not a mesh\n')
    node = spawn(ros_exe('pegflex_sim', 'scanner'), '--ros-args', '-p',
                 f'objects:=[strip_40, strip_999, {broken}, {good}]', '-p', 'noise:=0.0001')
    node.wait_for_output('scanner ready', timeout=60)
    n = ros_client.node
    trigger = n.create_client(Trigger, '/pegflex/scan_next')
    # nobody listens yet, so the scanner refuses (nothing scanned): a request safe to send
    # until answered, after which this client's replies are not dropped (RosClient.matched)
    probe = ros_client.matched(trigger, Trigger.Request())
    assert not probe.success and 'nothing scanned' in probe.message, probe.message
    scans = Inbox(n, ScannedObject, '/pegflex/scan')
    # the scanner refuses to scan until its publisher has matched this test's subscription
    waiting = []

    def first_reply():
        reply = ros_client.call(trigger, Trigger.Request())
        waiting.append(reply)
        return 'nothing scanned, ask again' not in reply.message

    assert wait_until(first_reply, timeout=60.0, interval=0.1), waiting[-1].message
    replies = [waiting[-1]] + [ros_client.call(trigger, Trigger.Request()) for _ in range(4)]
    assert [r.success for r in replies] == [True, False, False, True, False]
    assert 'strip_999' in replies[1].message and 'strip_40' in replies[1].message
    assert 'broken.ply' in replies[2].message
    assert 'done' in replies[4].message
    first, second = scans.wait(2)[:2]
    assert first.object_id == 'strip_40-0001' and second.object_id == 'part-0002'
    assert first.material.density == pytest.approx(1150.0)
    # packed by default: no shape_msgs/Mesh, the vertices as one float64 array
    assert len(first.mesh.vertices) == 0 and len(first.mesh_vertices) > 0
    v, faces = scan_mesh(first)
    exact = objects.resolve('strip_40').vertices
    assert 0.0 < np.max(np.abs(v - exact)) < 0.001  # noisy, but close
    assert first.grasp_depth > 0.0 and len(faces) >= 12


def test_scanner_periodic_from_a_folder(spawn, ros_exe, ros_client, tmp_path):
    import trimesh
    for i, length in enumerate((0.04, 0.07)):
        trimesh.creation.box(extents=(length, 0.015, 0.002)).export(tmp_path / f'm{i}.obj')
    node = spawn(ros_exe('pegflex_sim', 'scanner'), '--ros-args', '-p', 'objects:=[""]',
                 '-p', f'folder:={tmp_path}', '-p', 'period:=0.2', '-p', 'loop:=true')
    node.wait_for_output('scanner ready', timeout=60)
    scans = Inbox(ros_client.node, ScannedObject, '/pegflex/scan')
    ids = [m.object_id for m in scans.wait(4, timeout=30.0)]
    assert {i.split('-')[0] for i in ids} == {'m0', 'm1'}


def test_scanner_reads_meshes_in_the_unit_given(spawn, ros_exe, ros_client, tmp_path):
    import trimesh
    trimesh.creation.box(extents=(50.0, 15.0, 2.0)).export(tmp_path / 'cad.stl')  # mm
    trimesh.creation.box(extents=(0.07, 0.015, 0.002)).export(tmp_path / 'own.stl')
    (tmp_path / 'own.yaml').write_text('unit: m\nsupport_point: [0, 0, -0.001]\n'
                                       'support_normal: [0, 0, 1]\n')  # its own sidecar wins
    node = spawn(ros_exe('pegflex_sim', 'scanner'), '--ros-args', '-p', 'objects:=[""]',
                 '-p', f'folder:={tmp_path}', '-p', 'period:=0.2', '-p', 'mesh_unit:=mm')
    node.wait_for_output('scanner ready', timeout=60)
    scans = {m.object_id.split('-')[0]: m for m in
             Inbox(ros_client.node, ScannedObject, '/pegflex/scan').wait(2, timeout=30.0)}
    for name, length in (('cad', 0.05), ('own', 0.07)):
        x = scan_mesh(scans[name])[0][:, 0]
        assert max(x) - min(x) == pytest.approx(length)
    own, cad = scans['own'], scans['cad']      # the plane the part lay on, as its sidecar says
    assert (own.support_point.z, own.support_normal.z) == (-0.001, 1.0)
    assert (cad.support_normal.x, cad.support_normal.y, cad.support_normal.z) == (0.0, 0.0, 0.0)
    bad = spawn(ros_exe('pegflex_sim', 'scanner'), '--ros-args', '-p', 'mesh_unit:=cm')
    assert bad.popen.wait(60) == 2, bad.output()
    assert 'mesh_unit must be one of m, mm, inch' in bad.output()
    assert 'Traceback' not in bad.output()


def test_scanner_periodic_says_once_that_the_queue_is_done(spawn, ros_exe, ros_client):
    node = spawn(ros_exe('pegflex_sim', 'scanner'), '--ros-args', '-p', 'objects:=[strip_40]',
                 '-p', 'period:=0.2', '-p', 'loop:=false')
    node.wait_for_output('scanner ready', timeout=60)
    time.sleep(1.0)  # five periods with nobody listening: the conveyor holds the object
    assert 'scanned' not in node.output(), node.output()
    scans = []
    ros_client.node.create_subscription(ScannedObject, '/pegflex/scan', scans.append, 10)
    node.wait_for_output('the queue is done', timeout=60)
    # the scan was published before the queue was said done; its delivery may end after that
    assert wait_until(lambda: len(scans) >= 1, timeout=30.0), node.output()
    assert [m.object_id for m in scans] == ['strip_40-0001']
    time.sleep(1.5)  # several more periods: the timer has stopped, nothing more is said
    trigger = ros_client.node.create_client(Trigger, '/pegflex/scan_next')
    # the queue is done: a refusal, safe to send again while unanswered
    reply = ros_client.call(trigger, Trigger.Request(), resend=True)
    assert not reply.success and 'the queue is done' in reply.message  # still serving
    time.sleep(0.6)
    lines = [line for line in node.output().splitlines() if 'the queue is done' in line]
    assert len(lines) == 1, node.output()
    assert '[INFO]' in lines[0] and 'ERROR' not in node.output(), node.output()
    assert 'scanned strip_40-0001' in node.output()


def test_markers_are_latched_for_late_joiners_and_a_recorder(spawn, ros_exe, ros_client,
                                                             tmp_path):
    """arm_sim and trajectory_node offer /pegflex/markers alike: reliable, transient local."""
    from conftest import wait_until
    from pegflex_executor import bag
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    # one state (joints + markers) at start, then one every 10 s: a late joiner that gets
    # markers before then got the latched sample
    arm = spawn(ros_exe('pegflex_sim', 'arm_sim'), '--ros-args', '-p', 'links:=5',
                '-p', 'idle_state_rate:=0.1')
    planner = spawn(ros_exe('pegflex_executor', 'trajectory_node'))
    arm.wait_for_output('arm_sim ready', timeout=60)
    planner.wait_for_output('trajectory_node ready', timeout=60)
    n = ros_client.node
    topic = '/pegflex/markers'

    def offered():
        return {i.node_name: i.qos_profile for i in n.get_publishers_info_by_topic(topic)}
    assert wait_until(lambda: {'arm_sim', 'trajectory_node'} <= set(offered()), 30.0)
    for name, qos in offered().items():
        assert qos.durability == DurabilityPolicy.TRANSIENT_LOCAL, name
        assert qos.reliability == ReliabilityPolicy.RELIABLE, name
    early = Inbox(n, MarkerArray, topic)
    first = early.wait(1, timeout=30.0)[-1]
    assert any(m.ns == 'plate' for m in first.markers)  # no object grasped: the plate

    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    late = Inbox(n, MarkerArray, topic, latched)
    got = late.wait(1, timeout=30.0)[-1]
    assert got.markers[0].header.stamp == early.items[-1].markers[0].header.stamp
    assert got == early.items[-1]  # the latest arm_sim published, not a new one

    path = tmp_path / 'markers.mcap'
    recorder = spawn(ros_exe('pegflex_executor', 'recorder'), '--ros-args',
                     '-p', f'output:={path}', '-p', f"topics:=['{topic}']",
                     '-p', 'discovery_period:=0.1', '-p', 'flush_period:=0.1')
    recorder.wait_for_output(f'recording {topic}', timeout=30)

    def recorded():
        if not path.exists():
            return []
        try:
            return [deserialize_message(m.data, MarkerArray)
                    for m in bag.read_bag(str(path), [topic]).messages]
        except ValueError:  # the header is not on disk yet
            return []
    # trajectory_node publishes markers only after a plan: these are arm_sim's
    assert wait_until(lambda: any(any(k.ns == 'plate' for k in m.markers)
                                  for m in recorded()), 30.0), recorder.output()
    assert recorder.stop(signal.SIGINT) == 0, recorder.output()


@pytest.mark.parametrize('executable, override, reason', [
    ('arm_sim', 'mode:=bogus', "mode must be 'kinematic' or 'dynamic', got 'bogus'"),
    ('arm_sim', 'joint_names:=[a, b, c]', "joint_names has 3 names ['a', 'b', 'c']; expected 7"),
    ('arm_sim', 'joint_names:=[a, b, c, d, e, f, a]', 'names a joint twice'),
    ('arm_sim', 'joint_trajectory_topic:=no spaces', "'no spaces' is not a valid ROS topic"),
    ('arm_sim', 'geometry_file:=/no/such.yaml', "geometry_file '/no/such.yaml': [Errno 2]"),
    ('scanner', 'period:=-1.0', 'Parameter period out of range'),
])
def test_a_bad_start_up_parameter_is_one_fatal_line_and_exit_2(spawn, ros_exe, executable,
                                                               override, reason):
    node = spawn(ros_exe('pegflex_sim', executable), '--ros-args', '-p', override)
    assert node.popen.wait(60) == 2, node.output()
    fatal = [line for line in node.output().splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1 and 'invalid start-up parameter' in fatal[0], fatal
    assert reason in fatal[0]
    assert 'Traceback' not in node.output()


def test_a_round_cable_is_judged_with_its_real_thickness(spawn, ros_exe, ros_client):
    # issue #12 item 5: the box chain of A and I alone makes a 3 mm round cable
    # sqrt(12 I / A) = 2.6 mm thick, and its clearance exceeds the physical maximum
    import trimesh
    from builtin_interfaces.msg import Time
    from pegflex_model.material import Material
    from pegflex_model.pipeline import model_mesh
    from pegflex_sim.conversions import extents_from_scan, scanned_object_msg
    g = load()
    radius = 0.0015
    cable = trimesh.creation.cylinder(radius=radius, height=0.06, sections=64)
    cable.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
    material = Material(density=1200.0, youngs_modulus=5e7)
    deformation = model_mesh(cable.vertices, cable.faces, material, 0.006)
    model = deformation_to_msg(deformation, 'cable')
    scan = scanned_object_msg('cable', cable.vertices, cable.faces, material, 0.006, Time(),
                              'scanner')
    node = spawn(ros_exe('pegflex_sim', 'arm_sim'), '--ros-args', '-p', 'links:=10',
                 '-p', 'real_time_factor:=0.0')
    node.wait_for_output('arm_sim ready', timeout=60)
    grasp = ros_client.node.create_client(GraspObject, '/pegflex/grasp')
    action = ActionClient(ros_client.node, ExecuteInsertion, '/pegflex/execute_insertion')
    traj = plan_insertion(deformation.section, material, (0.5, 0.5, 0.5), g)
    stamp = ros_client.node.get_clock().now().to_msg()
    goal = ExecuteInsertion.Goal(trajectory=trajectory_to_msg(traj, 'cable', stamp), model=model)
    physical = 0.5 * (g.hole_height - 2.0 * radius)  # the most a 3 mm cable can clear
    assert len(model.section_width) == len(model.section_s)   # the model's real extents
    s, width, thickness = extents_from_scan(scan, model)       # trimesh's cut of the mesh
    np.testing.assert_allclose(np.interp(s, model.section_s, model.section_width), width,
                               rtol=1e-3)
    np.testing.assert_allclose(np.interp(s, model.section_s, model.section_thickness),
                               thickness, rtol=1e-3)
    bare = copy.deepcopy(model)                 # a model without them: a third-party client's
    bare.section_width, bare.section_thickness = [], []
    clearances = {}
    for label, request in (('model', GraspObject.Request(model=model)),
                           ('scan', GraspObject.Request(object=scan, model=bare)),
                           ('A and I', GraspObject.Request(model=bare))):
        reply = ros_client.call(grasp, request)
        assert reply.success, reply.message
        _, result = send(ros_client, action, goal)
        outcome = ros_client.wait(result, 90.0).result
        assert outcome.success, outcome.message
        clearances[label] = outcome.min_clearance
    # the model's extents (its own slices) and the scan's (trimesh's) make the real cable:
    # never above the physical bound
    assert clearances['model'] <= physical + 1e-5, clearances
    assert clearances['scan'] == pytest.approx(clearances['model'], abs=1e-5), clearances
    # without either, the rectangle of A and I: sqrt(3) r thick, thinner than the cable by
    # (2 - sqrt(3)) r, so on the same path the rim seems half that farther away
    assert clearances['A and I'] - clearances['model'] == pytest.approx(
        0.5 * (2.0 - math.sqrt(3.0)) * radius, abs=2e-5), clearances


def test_real_extents_of_the_scan_need_its_pose_and_equal_the_models():
    from builtin_interfaces.msg import Time
    from pegflex_sim.conversions import extents_from_scan, scanned_object_msg
    obj, deformation, _, model = strip('strip_60')
    scan = scanned_object_msg('strip_60', obj.vertices, obj.faces, obj.material,
                              obj.grasp_depth, Time(), 'scanner')
    s, width, thickness = extents_from_scan(scan, model)
    assert s[0] == 0.0 and s[-1] == pytest.approx(model.free_length)
    assert np.allclose(width, model.width) and np.allclose(thickness, model.thickness)
    assert extents_from_scan(ScannedObject(), model) is None  # no mesh: A and I
    assert extents_from_scan(scan, DeformationModel()) is None  # an empty model: A and I
    for name in ('strip_80_tapered', 'strip_80_notched'):   # varying width, thickness
        obj, _, _, model = strip(name)
        scan = scanned_object_msg(name, obj.vertices, obj.faces, obj.material,
                                  obj.grasp_depth, Time(), 'scanner')
        # trimesh's cut of the mesh at the model's own stations: the same extents
        s, width, thickness = extents_from_scan(scan, model, stations=len(model.section_s))
        np.testing.assert_allclose(s, model.section_s, atol=1e-12)
        np.testing.assert_allclose(model.section_width, width, rtol=1e-3)  # end insets differ
        np.testing.assert_allclose(model.section_thickness, thickness, rtol=1e-3)


def test_scanner_waits_for_the_nodes_named_in_wait_for_nodes(spawn, ros_exe, ros_client):
    import rclpy
    node = spawn(ros_exe('pegflex_sim', 'scanner'), '--ros-args', '-p', 'objects:=[strip_40]',
                 '-p', 'period:=0.2', '-p', "wait_for_nodes:=['late_reader']")
    node.wait_for_output('scanner ready', timeout=60)
    scans = Inbox(ros_client.node, ScannedObject, '/pegflex/scan')   # someone else listens
    trigger = ros_client.node.create_client(Trigger, '/pegflex/scan_next')
    assert wait_until(lambda: ros_client.node.count_publishers('/pegflex/scan') == 1, 30.0)
    time.sleep(1.0)  # five periods: a subscriber is matched, but not the one named
    # a refusal while late_reader is missing: safe to send again while unanswered
    reply = ros_client.call(trigger, Trigger.Request(), resend=True)
    assert not reply.success and 'waiting for late_reader' in reply.message, reply.message
    assert 'min_subscribers is 1' in reply.message and not scans.items
    assert 'scanned' not in node.output(), node.output()
    late = rclpy.create_node('late_reader', context=ros_client.context)
    try:
        heard = Inbox(late, ScannedObject, '/pegflex/scan')
        ros_client.executor.add_node(late)
        assert [m.object_id for m in heard.wait(1)] == ['strip_40-0001']
        assert [m.object_id for m in scans.wait(1)] == ['strip_40-0001']
    finally:
        ros_client.executor.remove_node(late)
        late.destroy_node()
    bad = spawn(ros_exe('pegflex_sim', 'scanner'), '--ros-args', '-p',
                "wait_for_nodes:=['/ns/reader']")
    assert bad.popen.wait(60) == 2, bad.output()
    assert 'wait_for_nodes must be node names (no namespace)' in bad.output()
    assert 'Traceback' not in bad.output()
