# SPDX-License-Identifier: Apache-2.0
"""arm_sim and scanner over real DDS: action with feedback, grasp, joint_states, scans."""

import math
import threading
import time

import numpy as np
from pegflex_executor.cell_geometry import load
from pegflex_executor.conversions import trajectory_to_msg
from pegflex_executor.trajectory import plan_insertion
from pegflex_model.conversions import deformation_to_msg, material_to_msg, mesh_to_msg
from pegflex_msgs.action import ExecuteInsertion
from pegflex_msgs.msg import DeformationModel, ScannedObject
from pegflex_msgs.srv import GraspObject
from pegflex_sim import objects
import pytest
from rclpy.action import ActionClient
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
    # a grasp without section and mesh is refused, the node keeps serving
    bad = ros_client.call(grasp, GraspObject.Request(object=ScannedObject(object_id='x'),
                                                     model=DeformationModel()))
    assert not bad.success and bad.error_code == GraspObject.Response.INVALID_OBJECT
    assert 'density' in bad.message
    ok = ros_client.call(grasp, GraspObject.Request(object=scan, model=model))
    assert ok.success, ok.message
    # the straight-line cp inserts the 60 mm strip; feedback carries progress and clearance
    feedback = []
    _, result = send(ros_client, action, goal, lambda m: feedback.append(m.feedback))
    res = ros_client.wait(result, 90.0).result
    assert res.success, res.message
    assert res.error_code == ExecuteInsertion.Result.NONE
    assert 0.0 < res.min_clearance < 0.5 * 0.014
    time.sleep(0.5)  # feedback travels on a topic, the result on a service: let it land
    progress = [f.progress for f in feedback]
    assert len(progress) > 10 and progress == sorted(progress) and progress[-1] >= 0.9
    # feedback is the current clearance, also after the tip is at depth (not judged there)
    assert any(abs(f.clearance - res.min_clearance) < 1e-9 for f in feedback)
    # a trajectory with NaN: INVALID_GOAL with a reason, and the node stays up
    nan_goal = ExecuteInsertion.Goal(trajectory=trajectory_to_msg(traj, 's', goal.trajectory
                                                                  .header.stamp), model=model)
    nan_goal.trajectory.poses[3].z = math.nan
    _, result = send(ros_client, action, nan_goal)
    res = ros_client.wait(result, 60.0).result
    assert not res.success and res.error_code == ExecuteInsertion.Result.INVALID_GOAL
    assert 'NaN' in res.message
    # a cp that drives the 60 mm strip into the rim: collision
    low = plan_insertion(deformation.section, obj.material, (-0.5, -0.5, 1.5), load())
    _, result = send(ros_client, action, ExecuteInsertion.Goal(
        trajectory=trajectory_to_msg(low, 's', goal.trajectory.header.stamp), model=model))
    res = ros_client.wait(result, 90.0).result
    assert not res.success and res.error_code == ExecuteInsertion.Result.COLLISION, res.message
    # cancel after the first feedback
    first = threading.Event()
    handle, result = send(ros_client, action, goal, lambda m: first.set())
    assert first.wait(30.0)
    ros_client.wait(handle.cancel_goal_async(), 30.0)
    res = ros_client.wait(result, 60.0)
    assert res.result.error_code == ExecuteInsertion.Result.CANCELED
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
    # an idle cell renders no more images (at 2 Hz, four would come in 2 s): at most the one
    # of the final state, if it is still on its way
    idle = len(images.items)
    time.sleep(2.0)
    assert len(images.items) - idle <= 1
    action.destroy()


def test_arm_sim_dynamic_mode_inserts_and_reports(spawn, ros_exe, ros_client):
    node = spawn(ros_exe('pegflex_sim', 'arm_sim'), '--ros-args', '-p', 'mode:=dynamic',
                 '-p', 'links:=6', '-p', 'real_time_factor:=0.0', '-p', 'feedback_rate:=5.0')
    node.wait_for_output('arm_sim ready', timeout=60)
    n = ros_client.node
    grasp = n.create_client(GraspObject, '/pegflex/grasp')
    action = ActionClient(n, ExecuteInsertion, '/pegflex/execute_insertion')
    obj, deformation, scan, model = strip()
    assert ros_client.call(grasp, GraspObject.Request(object=scan, model=model)).success
    traj = plan_insertion(deformation.section, obj.material, (0.5, 0.5, 0.5), load())
    goal = ExecuteInsertion.Goal(trajectory=trajectory_to_msg(traj, 'strip_60',
                                                              n.get_clock().now().to_msg()),
                                 model=model)
    feedback = []
    started = time.monotonic()
    _, result = send(ros_client, action, goal, lambda m: feedback.append(m.feedback))
    res = ros_client.wait(result, 120.0).result
    elapsed = time.monotonic() - started
    assert res.success, res.message
    assert 0.0 < res.min_clearance < 0.007
    # at most feedback_rate (5 Hz) messages a second, and one for the last pose executed
    time.sleep(0.5)
    assert 1 <= len(feedback) <= 5.0 * elapsed + 2, (len(feedback), elapsed)
    assert len(feedback) < len(traj.poses)
    assert feedback[-1].progress >= 0.9
    action.destroy()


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
    scans = Inbox(n, ScannedObject, '/pegflex/scan')
    trigger = n.create_client(Trigger, '/pegflex/scan_next')
    time.sleep(1.0)  # discovery of the subscription
    replies = [ros_client.call(trigger, Trigger.Request()) for _ in range(5)]
    assert [r.success for r in replies] == [True, False, False, True, False]
    assert 'strip_999' in replies[1].message and 'strip_40' in replies[1].message
    assert 'broken.ply' in replies[2].message
    assert 'done' in replies[4].message
    first, second = scans.wait(2)[:2]
    assert first.object_id == 'strip_40-0001' and second.object_id == 'part-0002'
    assert first.material.density == pytest.approx(1150.0)
    v = np.array([(p.x, p.y, p.z) for p in first.mesh.vertices])
    exact = objects.resolve('strip_40').vertices
    assert 0.0 < np.max(np.abs(v - exact)) < 0.001  # noisy, but close
    assert first.grasp_depth > 0.0 and len(first.mesh.triangles) >= 12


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


def test_scanner_periodic_says_once_that_the_queue_is_done(spawn, ros_exe, ros_client):
    node = spawn(ros_exe('pegflex_sim', 'scanner'), '--ros-args', '-p', 'objects:=[strip_40]',
                 '-p', 'period:=0.2', '-p', 'loop:=false')
    node.wait_for_output('scanner ready', timeout=60)
    time.sleep(1.0)  # five periods with nobody listening: the conveyor holds the object
    assert 'scanned' not in node.output(), node.output()
    scans = []
    ros_client.node.create_subscription(ScannedObject, '/pegflex/scan', scans.append, 10)
    node.wait_for_output('the queue is done', timeout=60)
    assert [m.object_id for m in scans] == ['strip_40-0001']
    time.sleep(1.5)  # several more periods: the timer has stopped, nothing more is said
    trigger = ros_client.node.create_client(Trigger, '/pegflex/scan_next')
    reply = ros_client.call(trigger, Trigger.Request())
    assert not reply.success and 'the queue is done' in reply.message  # still serving
    time.sleep(0.6)
    lines = [line for line in node.output().splitlines() if 'the queue is done' in line]
    assert len(lines) == 1, node.output()
    assert '[INFO]' in lines[0] and 'ERROR' not in node.output(), node.output()
    assert 'scanned strip_40-0001' in node.output()
