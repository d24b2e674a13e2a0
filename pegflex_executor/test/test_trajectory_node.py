# SPDX-License-Identifier: Apache-2.0
"""trajectory_node over real DDS: plan, publish, refuse bad input and keep serving."""

import math
import threading

from nav_msgs.msg import Path
import numpy as np
from pegflex_common.cell_geometry import CellGeometry
from pegflex_model.beam import solve_beam
from pegflex_model.material import Material
from pegflex_model.section import Section
from pegflex_msgs.msg import DeformationModel, InsertionTrajectory
from pegflex_msgs.srv import PlanInsertion
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import MarkerArray

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _model(length=0.074, youngs_modulus=3.6e6, object_id='strip80'):
    section = Section.uniform(length, 0.015, 0.002)
    material = Material(density=1150.0, youngs_modulus=youngs_modulus)
    sol = solve_beam(section, material, 0.0)
    msg = DeformationModel(object_id=object_id, beam_model=sol.model, length=length + 0.006,
                           free_length=length, thickness=0.002, width=0.015,
                           slenderness=section.slenderness, pitch=0.0,
                           tip_deflection=sol.tip_deflection, tip_angle=sol.tip_angle)
    msg.header.frame_id = 'gripper'
    msg.centerline_x = sol.x.tolist()
    msg.centerline_z = sol.z.tolist()
    msg.section_s = section.s.tolist()
    msg.section_area = section.area.tolist()
    msg.section_inertia = section.inertia.tolist()
    msg.material.density = material.density
    msg.material.youngs_modulus = material.youngs_modulus
    msg.material.poisson_ratio = material.poisson_ratio
    return msg


def _request(model, cp=(0.5, 0.5, 0.5)):
    req = PlanInsertion.Request(model=model)
    req.control_point.x, req.control_point.z, req.control_point.pitch = cp
    return req


class _Inbox:
    """Collect messages of one topic; wait for the first one, bounded."""

    def __init__(self):
        self.messages = []
        self._event = threading.Event()

    def __call__(self, msg):
        self.messages.append(msg)
        self._event.set()

    def wait(self, timeout=15.0):
        assert self._event.wait(timeout), f'no message within {timeout} s'
        return self.messages[-1]


@pytest.fixture
def node(spawn, ros_exe):
    proc = spawn(ros_exe('pegflex_executor', 'trajectory_node'), '--ros-args',
                 '-p', 'max_linear_speed:=0.04', '-p', 'min_poses:=12')
    proc.wait_for_output('trajectory_node ready', timeout=30)
    return proc


def test_plans_and_publishes_over_dds(node, ros_client):
    rc = ros_client.node
    inboxes = {'traj': _Inbox(), 'path': _Inbox(), 'markers': _Inbox()}
    rc.create_subscription(InsertionTrajectory, '/pegflex/trajectory', inboxes['traj'], 10)
    rc.create_subscription(Path, '/pegflex/trajectory_path', inboxes['path'], LATCHED)
    rc.create_subscription(MarkerArray, '/pegflex/markers', inboxes['markers'], LATCHED)
    client = rc.create_client(PlanInsertion, '/pegflex/plan_insertion')
    cp = (0.3, 1.2, 0.6)
    response = ros_client.call(client, _request(_model(), cp))
    assert response.success, response.message
    assert response.error_code == PlanInsertion.Response.NONE
    traj = response.trajectory
    assert traj.header.frame_id == 'cell' and traj.object_id == 'strip80'
    assert len(traj.poses) >= 12 and len(traj.time_from_start) == len(traj.poses)
    times = np.array([d.sec + d.nanosec * 1e-9 for d in traj.time_from_start])
    assert times[0] == 0.0 and np.all(np.diff(times) > 0.0)
    poses = np.array([[p.x, p.z, p.pitch] for p in traj.poses])
    assert np.array_equal(poses[0], [traj.start.x, traj.start.z, traj.start.pitch])
    assert np.array_equal(poses[-1], [traj.end.x, traj.end.z, traj.end.pitch])
    assert (traj.control_point.x, traj.control_point.z, traj.control_point.pitch) == cp
    speed = np.hypot(*(np.diff(poses[:, :2], axis=0) / np.diff(times)[:, None]).T)
    assert speed.max() <= 0.04 * (1 + 1e-6)                     # the parameter was applied
    # the start levels the tip of the object the request describes
    geometry = CellGeometry()
    section = Section.uniform(0.074, 0.015, 0.002)
    sol = solve_beam(section, Material(density=1150.0, youngs_modulus=3.6e6),
                     traj.start.pitch, 'elastica')
    assert abs(math.degrees(traj.start.pitch + sol.tip_angle)) < 0.1
    assert traj.end.pitch == 0.0 and traj.end.z == pytest.approx(geometry.hole_z)

    published = inboxes['traj'].wait()
    assert published.object_id == 'strip80' and len(published.poses) == len(traj.poses)
    path = inboxes['path'].wait()
    assert path.header.frame_id == 'cell' and len(path.poses) == len(traj.poses)
    first = path.poses[0].pose
    assert first.position.x == pytest.approx(traj.start.x)
    assert first.position.z == pytest.approx(traj.start.z)
    pitch = traj.start.pitch
    q = first.orientation
    assert (q.w, q.x, q.y, q.z) == pytest.approx((math.cos(pitch / 2), 0.0,
                                                  -math.sin(pitch / 2), 0.0))
    markers = inboxes['markers'].wait().markers
    namespaces = {m.ns for m in markers}
    assert {'object', 'plate', 'curve'} <= namespaces
    assert all(m.header.frame_id == 'cell' for m in markers)
    obj = next(m for m in markers if m.ns == 'object')
    tip = obj.points[-1]
    assert tip.x == pytest.approx(geometry.hole_x - 0.25 * 0.074, abs=1e-6)
    assert tip.z == pytest.approx(geometry.hole_z, abs=1e-6)
    assert len([m for m in markers if m.ns == 'plate']) == 4


def test_bad_input_is_refused_and_the_node_keeps_serving(node, ros_client):
    client = ros_client.node.create_client(PlanInsertion, '/pegflex/plan_insertion')
    codes = PlanInsertion.Response
    bad_cp = ros_client.call(client, _request(_model(), (math.nan, 0.5, 0.5)))
    assert not bad_cp.success and bad_cp.error_code == codes.INVALID_CONTROL_POINT
    assert 'finite' in bad_cp.message
    no_centerline = _model()
    no_centerline.centerline_x = []
    no_centerline.centerline_z = []
    bad_model = ros_client.call(client, _request(no_centerline))
    assert not bad_model.success and bad_model.error_code == codes.INVALID_MODEL
    assert 'centerline' in bad_model.message
    no_section = _model()
    no_section.section_s = []
    bad_section = ros_client.call(client, _request(no_section))
    assert not bad_section.success and bad_section.error_code == codes.INVALID_MODEL
    too_soft = ros_client.call(client, _request(_model(youngs_modulus=3.0e5)))
    assert not too_soft.success and too_soft.error_code == codes.UNREACHABLE
    assert 'too soft' in too_soft.message
    assert len(too_soft.trajectory.poses) == 0
    wide = _model()  # a 34 mm strip for the 30 mm hole: refused before any motion is planned
    wide.width = 0.034
    too_wide = ros_client.call(client, _request(wide))
    assert not too_wide.success and too_wide.error_code == codes.DOES_NOT_FIT
    assert '34.0 x 2.0 mm' in too_wide.message and '30.0 x 14.0 mm' in too_wide.message
    assert len(too_wide.trajectory.poses) == 0
    good = ros_client.call(client, _request(_model(length=0.034, object_id='strip40')))
    assert good.success, good.message
    assert good.trajectory.object_id == 'strip40' and len(good.trajectory.poses) >= 12
