# SPDX-License-Identifier: Apache-2.0
"""The coordinator against real nodes over DDS: queueing, failure paths, no double handling."""

import functools
import time

from conftest import subscribed, wait_until
from pegflex_common.qos import LATCHED_EVENTS
from pegflex_model.catalogue import CATALOGUE
from pegflex_model.conversions import material_to_msg, mesh_to_msg
from pegflex_msgs.msg import CellStatus, InsertionOutcome, ScannedObject
from pegflex_msgs.srv import ComputeDeformation
import pytest

pytestmark = pytest.mark.dds


def scan_msg(name: str, object_id: str) -> ScannedObject:
    item = CATALOGUE[name]
    msg = ScannedObject(object_id=object_id, grasp_depth=item.grasp_depth,
                        material=material_to_msg(item.material))
    msg.header.frame_id = 'scanner'
    msg.mesh = mesh_to_msg(item.mesh.vertices, item.mesh.faces)
    return msg


_wait_until = functools.partial(wait_until, timeout=60.0)


@pytest.fixture
def cell_without_density(spawn, ros_exe):
    procs = [spawn(ros_exe('pegflex_model', 'deformation_node')),
             spawn(ros_exe('pegflex_model', 'feature_node')),
             spawn(ros_exe('pegflex_executor', 'coordinator'), '--ros-args',
                   '-p', 'service_timeout:=3.0')]
    for proc, ready in zip(procs, ('ready', 'ready', 'coordinator ready')):
        proc.wait_for_output(ready)
    return procs


def test_missing_density_server_fails_each_object_and_goes_on(cell_without_density, ros_client):
    outcomes, statuses = [], []
    ros_client.node.create_subscription(InsertionOutcome, '/pegflex/outcome', outcomes.append,
                                        LATCHED_EVENTS)
    ros_client.node.create_subscription(CellStatus, '/pegflex/cell_status', statuses.append,
                                        LATCHED_EVENTS)
    pub = ros_client.node.create_publisher(ScannedObject, '/pegflex/scan', 10)
    # the deformation node listens too: wait for the coordinator's own subscription
    assert _wait_until(lambda: subscribed(ros_client.node, pub, 'coordinator', 'deformation_node'))
    # wait until the coordinator sees the model services, then send three objects at once
    client = ros_client.node.create_client(ComputeDeformation, '/pegflex/compute_deformation')
    assert client.wait_for_service(timeout_sec=30)
    time.sleep(1.0)
    for i, name in enumerate(['strip_40', 'strip_60', 'strip_80']):
        pub.publish(scan_msg(name, f'obj-{i}'))
    pub.publish(scan_msg('strip_40', 'obj-0'))  # a repeated scan of the same object
    assert _wait_until(lambda: len(outcomes) >= 3), cell_without_density[2].output()
    time.sleep(1.0)
    assert [o.object_id for o in outcomes] == ['obj-0', 'obj-1', 'obj-2']
    for outcome in outcomes:
        assert not outcome.success
        assert 'control_point' in outcome.failure_reason
        assert '/pegflex/get_control_point is not available' in outcome.failure_reason
        assert len(outcome.features) > 0  # model and features ran on the real nodes
    stages = [(s.object_id, s.stage) for s in statuses]
    for oid in ('obj-0', 'obj-1', 'obj-2'):
        seen = [stage for o, stage in stages if o == oid]
        assert seen[:1] == ['scan'] and seen[-1] == 'failed'
        assert {'model', 'features', 'plan'} <= set(seen)
    assert 'already queued or handled' in cell_without_density[2].output()

    # a monitor that joins now, after every outcome was published, still gets them all
    late_outcomes, late_statuses = [], []
    ros_client.node.create_subscription(InsertionOutcome, '/pegflex/outcome',
                                        late_outcomes.append, LATCHED_EVENTS)
    ros_client.node.create_subscription(CellStatus, '/pegflex/cell_status',
                                        late_statuses.append, LATCHED_EVENTS)
    assert len(statuses) <= LATCHED_EVENTS.depth  # else the late one gets the last depth only
    assert _wait_until(lambda: len(late_outcomes) >= 3 and len(late_statuses) >= len(statuses))

    # field by field, NaN as 'nan': a failed outcome's min_clearance is NaN, which no message
    # compares equal to; not as serialised bytes either: rclpy leaves CDR padding uninitialised
    def fields(ms):
        return [(m.object_id, m.header.stamp.sec, m.header.stamp.nanosec, m.success,
                 repr(m.min_clearance), m.failure_reason,
                 (m.control_point.x, m.control_point.z, m.control_point.pitch),
                 tuple(m.features)) for m in ms]

    assert fields(late_outcomes) == fields(outcomes)
    assert late_statuses == statuses


def test_experience_source_is_checked_at_start_and_on_param_set(spawn, ros_exe, ros_client):
    """One rule for -p and param set: sim | real; a bad start value is one FATAL line, exit 2."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    refused = spawn(ros_exe('pegflex_executor', 'coordinator'), '--ros-args',
                    '-p', 'experience_source:=bogus')
    assert refused.popen.wait(60) == 2, refused.output()
    fatal = [line for line in refused.output().splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1 and "invalid start-up parameter: experience_source 'bogus' is not " \
        'one of sim, real' in fatal[0], fatal
    assert 'Traceback' not in refused.output()
    coordinator = spawn(ros_exe('pegflex_executor', 'coordinator'), '--ros-args',
                        '-p', 'experience_source:=real')
    coordinator.wait_for_output('coordinator ready')
    client = ros_client.node.create_client(SetParameters, '/coordinator/set_parameters')

    def set_source(value):
        request = SetParameters.Request(parameters=[Parameter(
            name='experience_source', value=ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                           string_value=value))])
        return ros_client.call(client, request).results[0]

    result = set_source('bogus')
    assert not result.successful and "experience_source 'bogus' is not one of" in result.reason
    assert set_source('sim').successful


@pytest.mark.parametrize('override, reason', [
    ('joint_names:=[panda_joint1, panda_joint2]',
     "joint_names has 2 names ['panda_joint1', 'panda_joint2']; expected 7 distinct"),
    ("joint_names:=[j1, j2, j3, j4, j5, j6, '']", 'an empty name or one with spaces'),
    ('arm_backend:=moveit', "arm_backend 'moveit' is not one of action, joint_trajectory"),
])
def test_a_bad_arm_back_end_parameter_is_one_fatal_line_and_exit_2(spawn, ros_exe, override,
                                                                   reason):
    refused = spawn(ros_exe('pegflex_executor', 'coordinator'), '--ros-args',
                    '-p', 'arm_backend:=joint_trajectory', '-p', override)
    assert refused.popen.wait(60) == 2, refused.output()
    fatal = [line for line in refused.output().splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1 and 'invalid start-up parameter' in fatal[0], fatal
    assert reason in fatal[0], fatal
    assert 'Traceback' not in refused.output()
