# SPDX-License-Identifier: Apache-2.0
"""The Panda: IK along insertion curves within tolerance and joint limits; unreachable poses."""

import math

import numpy as np
from pegflex_common.cell_geometry import load
from pegflex_sim import objects
from pegflex_sim.arm import Arm, gripper_matrix, IK_TOLERANCE, IkError
from pegflex_sim.evaluate import control_points, poses_for, prepare
from pegflex_sim.world import World
import pytest


@pytest.fixture(scope='module')
def arm():
    g = load()
    world = World(g)
    yield Arm.for_geometry(world.client, g)
    world.close()


def test_gripper_frame_axes():
    m = gripper_matrix(0.3)
    np.testing.assert_allclose(m[:, 2], [math.cos(0.3), 0.0, math.sin(0.3)])  # along object
    np.testing.assert_allclose(m[:, 1], [-math.sin(0.3), 0.0, math.cos(0.3)])  # jaws close
    assert np.linalg.det(m) == pytest.approx(1.0)


@pytest.mark.parametrize('name', ['strip_80', 'strip_40'])
def test_ik_follows_insertion_curves_within_tolerance_and_limits(arm, name):
    g = load()
    obj = objects.resolve(name)
    d = objects.model(obj)
    prepared = prepare(name, d.section, obj.material, g)
    lower, upper = arm.arm_limits
    for cp in control_points(2):  # the corners of the cp box: the widest curves
        for pose in poses_for(prepared, cp[None, :], 12)[0]:
            q = arm.solve(pose)
            assert np.all(q >= lower - 1e-12) and np.all(q <= upper + 1e-12)
            err_p, err_o = arm.residual([pose[0], g.hole_y, pose[1]],
                                        _quat(pose[2]))
            assert err_p <= IK_TOLERANCE.position and err_o <= IK_TOLERANCE.orientation


def _quat(pitch):
    from pegflex_sim.arm import gripper_orientation
    return gripper_orientation(pitch)


def test_unreachable_and_invalid_poses_raise(arm):
    with pytest.raises(IkError, match='tolerance'):
        arm.solve([1.6, 0.35, 0.0])  # beyond the Panda's reach
    with pytest.raises(IkError, match='finite'):
        arm.solve([0.5, float('nan'), 0.0])


def test_gripper_is_one_dof(arm):
    assert arm.set_gripper(0.002) == pytest.approx(0.002)
    assert arm.gripper() == pytest.approx(0.002)
    assert arm.set_gripper(1.0) == pytest.approx(0.08)  # clipped to the finger range


def test_the_executors_panda_kinematics_are_the_simulated_arms(arm):
    """pegflex_executor.panda (numpy, no pybullet): the same forward kinematics as pybullet's."""
    from pegflex_executor import panda
    g = load()
    base = (g.arm_base_x, g.arm_base_y, g.arm_base_z)
    rng = np.random.default_rng(3)
    lower, upper = arm.arm_limits
    np.testing.assert_allclose(lower, panda.LOWER)
    np.testing.assert_allclose(upper, panda.UPPER)
    for _ in range(30):
        q = rng.uniform(lower, upper)
        arm.set_joints(q)
        pos, quat = arm.tool_pose()
        import pybullet as p
        rot = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        fk_pos, fk_rot = panda.forward(q, base)
        np.testing.assert_allclose(fk_pos, pos, atol=1e-6)
        np.testing.assert_allclose(fk_rot, rot, atol=1e-6)
    np.testing.assert_allclose(panda.gripper_matrix(0.3), gripper_matrix(0.3))


@pytest.mark.parametrize('name', ['strip_80', 'strip_40'])
def test_the_joint_path_of_an_insertion_puts_the_clamp_line_on_the_planned_poses(arm, name):
    """The joint-trajectory back end's IK, checked by pybullet's forward kinematics."""
    from pegflex_executor import panda
    from pegflex_executor.trajectory import plan_insertion
    g = load()
    base = (g.arm_base_x, g.arm_base_y, g.arm_base_z)
    obj = objects.resolve(name)
    d = objects.model(obj)
    traj = plan_insertion(d.section, obj.material, (0.5, 0.5, 0.5), g)
    joints = panda.joint_path(traj.poses, traj.times, g.hole_y, base, panda.REST)
    assert joints.shape == (len(traj.poses), 7)
    assert np.all(joints >= panda.LOWER) and np.all(joints <= panda.UPPER)
    rate = np.abs(np.diff(joints, axis=0)) / np.diff(traj.times)[:, None]
    assert np.all(rate <= panda.VELOCITY)
    import pybullet as p
    for q, pose in zip(joints[::7], traj.poses[::7]):
        arm.set_joints(q)
        pos, quat = arm.tool_pose()
        rot = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        # pybullet's quaternions carry some 1e-7 of rounding: compare the matrices (for a small
        # angle a, |R - G| is sqrt(2) a)
        np.testing.assert_allclose(pos, [pose[0], g.hole_y, pose[1]], atol=2e-5)
        assert np.linalg.norm(rot - gripper_matrix(pose[2])) <= 3e-4


def test_the_joint_path_refuses_an_unreachable_pose():
    from pegflex_executor import panda
    with pytest.raises(panda.IkError, match='pose 1 of 2'):
        panda.joint_path(np.array([[0.5, 0.35, 0.0], [1.6, 0.35, 0.0]]), np.array([0.0, 1.0]),
                         0.0, (0.0, -0.4, 0.0))
