# SPDX-License-Identifier: Apache-2.0
"""The real-arm path over real DDS: the coordinator's JointTrajectory back end against arm_sim."""

import functools
import math

from conftest import wait_until
import numpy as np
from pegflex_executor.joint_backend import JOINT_STATES_QOS
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from test_bringup_cell import _listen, _planning, _start, STRIPS
from trajectory_msgs.msg import JointTrajectory

pytestmark = pytest.mark.dds
_wait_until = functools.partial(wait_until, timeout=120.0)
#: joint names other than the default, given to both ends: the names travel by parameter
NAMES = [f'arm_j{i}' for i in range(1, 8)]
TOPIC = '/panda_arm_controller/joint_trajectory'


def _run(spawn, ros_exe, ros_client, tmp_path, *backend):
    """Insert the three strips with the separate-process cell; return (outcomes, processes)."""
    tmp_path.mkdir()
    outcomes, statuses = _listen(ros_client)
    names = '-p', f"joint_names:=[{', '.join(NAMES)}]"
    procs = _start(spawn, ros_exe, *_planning(tmp_path),
                   ('pegflex_sim', 'arm_sim', '-p', 'real_time_factor:=0.0', *names),
                   ('pegflex_executor', 'coordinator', *names, *backend))
    if backend:     # the test's JointTrajectory subscription has discovered the coordinator's
        # publisher before the first object comes (a fresh-clone run's subscription missed a
        # trajectory the coordinator sent and arm_sim followed: 3 insertions, fewer than 3 seen)
        assert _wait_until(lambda: ros_client.node.count_publishers(TOPIC) >= 1)
    procs += _start(spawn, ros_exe, ('pegflex_sim', 'scanner', '-p', f'objects:={STRIPS}',
                                     '-p', 'period:=0.3', '-p', 'min_subscribers:=2'))
    assert _wait_until(lambda: len(outcomes) >= 3), \
        (procs[-2].output(), [(s.object_id, s.stage) for s in statuses])
    return {o.object_id: o for o in outcomes}, procs


def test_the_joint_trajectory_back_end_inserts_as_the_action_does(spawn, ros_exe, ros_client,
                                                                  tmp_path):
    by_action, procs = _run(spawn, ros_exe, ros_client, tmp_path / 'action')
    for proc in procs:
        proc.stop()

    sent, states = [], []
    ros_client.node.create_subscription(
        JointTrajectory, TOPIC, sent.append,
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    ros_client.node.create_subscription(JointState, '/joint_states', states.append,
                                        JOINT_STATES_QOS)
    by_joints, procs = _run(spawn, ros_exe, ros_client, tmp_path / 'joints',
                            '-p', 'arm_backend:=joint_trajectory', '-p', 'approach_time:=1.0')
    coordinator = procs[-2].output()
    assert f'arm back end: joint_trajectory on {TOPIC}' in coordinator
    assert 'execute_insertion' not in coordinator  # no goal was sent

    # the same outcome per object, through the action and through the JointTrajectory
    assert sorted(by_action) == sorted(by_joints)
    for oid, via_action in by_action.items():
        via_joints = by_joints[oid]
        print(f'{oid}: action success={via_action.success} clearance='
              f'{via_action.min_clearance * 1e3:.4f} mm | joint_trajectory '
              f'success={via_joints.success} clearance={via_joints.min_clearance * 1e3:.4f} mm')
        assert via_action.success, via_action.failure_reason
        assert via_joints.success == via_action.success, via_joints.failure_reason
        # the IK puts the clamp line on the planned poses to 10 um / 1e-4 rad
        assert math.isclose(via_joints.min_clearance, via_action.min_clearance, abs_tol=5e-5)
        cp_a, cp_j = via_action.control_point, via_joints.control_point
        assert (cp_j.x, cp_j.z, cp_j.pitch) == (cp_a.x, cp_a.z, cp_a.pitch)

    # one JointTrajectory per object, the configured joints, P0 at approach_time
    assert _wait_until(lambda: len(sent) >= 3, timeout=10)
    for msg in sent:
        assert list(msg.joint_names) == NAMES
        assert len(msg.points) >= 10
        first = msg.points[0].time_from_start
        assert first.sec + first.nanosec * 1e-9 == pytest.approx(1.0)
    # and /joint_states, under those names, followed each one to its last point
    arm = [s for s in states if list(s.name[:7]) == NAMES]
    assert arm, [list(s.name) for s in states[:3]]
    for msg in sent:
        end = np.array(msg.points[-1].positions)
        assert any(np.max(np.abs(np.array(s.position[:7]) - end)) < 1e-6 for s in arm), \
            'no /joint_states at the last point of a JointTrajectory'
