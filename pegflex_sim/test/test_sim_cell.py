# SPDX-License-Identifier: Apache-2.0
"""SimCell without ROS: the goal checks pass the planner's trajectories; a stop ends any wait."""

import itertools
import threading
import time

import numpy as np
from pegflex_common.cell_geometry import load
from pegflex_executor.trajectory import plan_insertion, PlanningError, TrajectoryLimits
from pegflex_sim import objects
from pegflex_sim.cell import ArmLimits, CANCELED, INVALID_GOAL, SimCell
import pytest


def test_arm_limits_are_the_planner_defaults_with_a_margin():
    planner = TrajectoryLimits()
    assert ArmLimits().max_linear_speed == pytest.approx(1.5 * planner.max_linear_speed)
    assert ArmLimits().max_angular_speed == pytest.approx(1.5 * planner.max_angular_speed)
    with pytest.raises(ValueError, match='max_linear_speed'):
        ArmLimits(max_linear_speed=0.0)


@pytest.mark.parametrize('name', ['strip_40', 'strip_60', 'strip_80'])
def test_planned_trajectories_pass_the_goal_checks(name):
    obj = objects.resolve(name)
    d = objects.model(obj)
    planned = 0
    for cp in itertools.product((-0.5, 1.5), repeat=3):  # the corners of the cp box
        try:
            traj = plan_insertion(d.section, obj.material, cp, load())
        except PlanningError:
            continue
        planned += 1
        assert SimCell.check_trajectory(traj.poses, traj.times) == '', cp
    assert planned >= 4


def test_bad_timing_and_fast_steps_are_named():
    poses = np.array([[0.5, 0.3, 0.0], [0.5005, 0.3, 0.0], [0.501, 0.3, 0.0]])
    assert SimCell.check_trajectory(poses, [0.0, 0.01, 0.02]) == ''
    assert 'start at 0' in SimCell.check_trajectory(poses, [0.01, 0.02, 0.03])
    assert 'increase strictly' in SimCell.check_trajectory(poses, [0.0, 0.01, 0.01])
    jump = poses.copy()
    jump[1, 0] += 0.3
    assert 'linear speed' in SimCell.check_trajectory(jump, [0.0, 0.001, 0.02])
    turn = poses.copy()
    turn[2, 2] = 0.1
    assert 'angular speed' in SimCell.check_trajectory(turn, [0.0, 0.01, 0.02])


@pytest.fixture(scope='module')
def strip_60_cell():
    g = load()
    obj = objects.resolve('strip_60')
    d = objects.model(obj)
    cells = {}
    for mode in ('kinematic', 'dynamic'):
        cells[mode] = SimCell(g, mode, 6)
        cells[mode].grasp('strip_60', d.section, obj.material)
    traj = plan_insertion(d.section, obj.material, (0.5, 0.5, 0.5), g)
    yield cells, traj
    for cell in cells.values():
        cell.close()


@pytest.mark.parametrize('mode', ['kinematic', 'dynamic'])
def test_a_stop_ends_an_hour_long_step_at_once(strip_60_cell, mode):
    cells, traj = strip_60_cell
    # real time: the second pose is due in an hour; flat out (dynamic): an hour to integrate
    factor = 1.0 if mode == 'kinematic' else 0.0
    stop, started, seen = threading.Event(), [], []

    def feedback(progress, clearance, least):
        seen.append((progress, clearance, least))
        timer = threading.Timer(0.2, stop.set)
        started.append(time.monotonic())
        timer.start()

    out = cells[mode].execute(traj.poses[:2], [0.0, 3600.0], factor, stop, feedback,
                              {'the trajectory': 'strip_60'})
    latency = time.monotonic() - started[0] - 0.2
    assert out.error_code == CANCELED and 'pose 1 of 2' in out.message
    assert latency < 0.1, latency
    assert out.min_clearance == seen[-1][2]


def test_another_object_is_refused_naming_both(strip_60_cell):
    cells, traj = strip_60_cell
    out = cells['kinematic'].execute(traj.poses, traj.times, 0.0,
                                     object_ids={'the trajectory': 'strip_40'})
    assert out.error_code == INVALID_GOAL
    assert "'strip_40'" in out.message and "'strip_60'" in out.message


def _grasped(name):
    from pegflex_sim.cell import SimCell
    obj = objects.resolve(name)
    d = objects.model(obj)
    cell = SimCell(load(), links=10)
    cell.grasp(name, d.section, obj.material)
    return cell, d, obj


def test_a_joint_trajectory_ends_as_the_same_goal_does_collisions_included():
    """execute_joints (the JointTrajectory interface) against execute (the action's goal)."""
    from pegflex_executor import panda
    from pegflex_sim.cell import COLLISION, NONE
    g = load()
    base = (g.arm_base_x, g.arm_base_y, g.arm_base_z)
    cell, d, obj = _grasped('strip_80')
    codes = set()
    try:
        for cp in [(0.5, 0.5, 0.5)] + list(itertools.product((-0.5, 1.5), repeat=3)):
            try:
                traj = plan_insertion(d.section, obj.material, cp, g)
            except PlanningError:
                continue
            goal = cell.execute(traj.poses, traj.times, 0.0)
            joints = panda.joint_path(traj.poses, traj.times, g.hole_y, base, cell.arm.joints())
            via_joints = cell.execute_joints(joints, traj.times + 0.5, 0.0)
            assert via_joints.error_code == goal.error_code, (cp, goal, via_joints)
            assert via_joints.success == goal.success
            assert abs(via_joints.min_clearance - goal.min_clearance) <= 5e-5, cp
            codes.add(goal.error_code)
    finally:
        cell.close()
    assert {NONE, COLLISION} <= codes  # both kinds of end were compared


def test_a_joint_trajectory_off_the_insertion_plane_or_too_fast_is_refused():
    from pegflex_executor import panda
    g = load()
    base = (g.arm_base_x, g.arm_base_y, g.arm_base_z)
    cell, d, obj = _grasped('strip_60')
    try:
        traj = plan_insertion(d.section, obj.material, (0.5, 0.5, 0.5), g)
        joints = panda.joint_path(traj.poses, traj.times, g.hole_y, base, panda.REST)
        off = panda.joint_path(traj.poses[:3], traj.times[:3], g.hole_y + 0.01, base, joints[0])
        out = cell.execute_joints(off, traj.times[:3], 0.0)
        assert out.error_code == INVALID_GOAL and 'off the insertion plane' in out.message
        out = cell.execute_joints(joints, traj.times * 0.1, 0.0)
        assert out.error_code == INVALID_GOAL and 'max_linear_speed' in out.message
        bad = joints.copy()
        bad[1, 3] = 1.0  # panda_joint4 only goes to 0 rad
        out = cell.execute_joints(bad, traj.times, 0.0)
        assert out.error_code == INVALID_GOAL and 'outside its limits' in out.message
    finally:
        cell.close()
