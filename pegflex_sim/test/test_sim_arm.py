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
