# SPDX-License-Identifier: Apache-2.0
"""Start and end poses from the deformation model, and the length scaling of the plan."""

import math

import numpy as np
from pegflex_common.cell_geometry import CellGeometry
from pegflex_executor.trajectory import (curve, end_pose, level_pitch, plan_insertion,
                                         start_pose, TrajectoryLimits, Unreachable)
from pegflex_model.beam import solve_beam
from pegflex_model.material import Material
from pegflex_model.section import Section
import pytest

GRASP = 0.006          # [m] held between the jaws
SILICONE = Material(density=1150.0, youngs_modulus=3.6e6)
GEOMETRY = CellGeometry()
LIMITS = TrajectoryLimits()


def _strip(length, width=0.015, thickness=0.002):
    return Section.uniform(length - GRASP, width, thickness)


OBJECTS = {
    '40mm': (_strip(0.040), SILICONE),
    '60mm': (_strip(0.060), SILICONE),
    '80mm': (_strip(0.080), SILICONE),
    # steel-like stiffness: nearly straight, the levelling pitch is tiny
    'stiff': (_strip(0.080), Material(density=7800.0, youngs_modulus=2.0e11, poisson_ratio=0.3)),
    # hangs about 49 degrees at pitch 0 and needs about 62 degrees to level its tip
    'very_soft': (_strip(0.080), Material(density=1150.0, youngs_modulus=2.0e6)),
}


def _tip_in_cell(pose, sol):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    x, z = sol.x[-1], sol.z[-1]
    return np.array([pose[0] + c * x - s * z, pose[1] + s * x + c * z])


@pytest.mark.parametrize('name', sorted(OBJECTS))
def test_tip_is_level_and_stands_off_at_start(name):
    section, material = OBJECTS[name]
    traj = plan_insertion(section, material, (0.5, 0.5, 0.5), GEOMETRY, LIMITS)
    assert traj.start_pitch == traj.start[2] > 0.0
    # re-evaluate the deformation model at the solved pitch, independently of the planner
    sol = solve_beam(section, material, pitch=traj.start_pitch, model=traj.beam_model)
    assert abs(math.degrees(traj.start_pitch + sol.tip_angle)) < 0.1
    tip = _tip_in_cell(traj.start, sol)
    np.testing.assert_allclose(
        tip, [GEOMETRY.hole_x - LIMITS.standoff * section.free_length, GEOMETRY.hole_z],
        atol=1e-9)
    np.testing.assert_allclose(traj.start_centerline[-1], tip, atol=1e-9)
    np.testing.assert_allclose(traj.start_centerline[0], traj.start[:2], atol=1e-12)


def test_levelling_pitch_is_not_one_linear_correction():
    """The tip angle depends on the pitch: -tip_angle(0) does not level the tip."""
    section, material = OBJECTS['80mm']
    at_zero = solve_beam(section, material, pitch=0.0, model='elastica')
    pitch, sol = level_pitch(section, material, LIMITS, 'elastica')
    one_step = -at_zero.tip_angle
    relevelled = solve_beam(section, material, pitch=one_step, model='elastica')
    assert abs(math.degrees(one_step + relevelled.tip_angle)) > 1.0
    assert abs(math.degrees(pitch + sol.tip_angle)) < 1e-4


def test_softer_objects_need_more_pitch():
    names = ('stiff', '40mm', '60mm', '80mm', 'very_soft')
    pitches = [level_pitch(*OBJECTS[name])[0] for name in names]
    assert np.all(np.diff(pitches) > 0.0)
    assert math.degrees(pitches[0]) < 0.1 and math.degrees(pitches[-1]) > 45.0


@pytest.mark.parametrize('name', ['40mm', '80mm'])
def test_end_pose_is_straight_in_front_of_the_hole(name):
    section, _ = OBJECTS[name]
    length = section.free_length
    p1, depth, clamped = end_pose(length, GEOMETRY, LIMITS)
    assert not clamped
    assert p1[2] == 0.0 and p1[1] == GEOMETRY.hole_z
    assert depth == pytest.approx(LIMITS.insertion_depth * length)
    tip_x = p1[0] + length
    assert tip_x == pytest.approx(GEOMETRY.hole_x + depth)
    assert tip_x > GEOMETRY.plate_back_x                                 # behind the plate
    assert p1[0] <= GEOMETRY.hole_x - LIMITS.gripper_clearance            # gripper in front


def test_short_object_gets_a_clamped_depth_and_too_short_is_unreachable():
    limits = TrajectoryLimits(insertion_depth=0.9, gripper_clearance=0.005)
    p1, depth, clamped = end_pose(0.020, GEOMETRY, limits)
    assert clamped and depth == pytest.approx(0.015)
    assert p1[0] == pytest.approx(GEOMETRY.hole_x - 0.005)
    with pytest.raises(Unreachable, match='too short'):
        end_pose(0.009, GEOMETRY, limits)


def test_scaled_objects_give_scaled_trajectories():
    """
    Equal features, different length: all dimensions x2 and E x2 bend alike (q L^3 / EI).

    The plans are copies scaled by 2 about the hole centre in position, with equal pitch.
    """
    small = Section.uniform(0.037, 0.0075, 0.001)
    large = Section.uniform(0.074, 0.015, 0.002)
    soft = Material(density=1150.0, youngs_modulus=1.8e6)
    stiff = Material(density=1150.0, youngs_modulus=3.6e6)
    cp = (0.3, 1.2, 0.7)
    a = plan_insertion(small, soft, cp, GEOMETRY, LIMITS)
    b = plan_insertion(large, stiff, cp, GEOMETRY, LIMITS)
    assert a.beam_model == b.beam_model
    hole = np.array([GEOMETRY.hole_x, GEOMETRY.hole_z])
    np.testing.assert_allclose(b.start[:2] - hole, 2.0 * (a.start[:2] - hole), atol=1e-9)
    np.testing.assert_allclose(b.end[:2] - hole, 2.0 * (a.end[:2] - hole), atol=1e-12)
    assert b.start_pitch == pytest.approx(a.start_pitch, abs=1e-9)
    assert b.start_pitch > 0.3
    # the same curve parameter maps to scaled positions and equal pitch
    t = np.linspace(0.0, 1.0, 101)
    pa, pb = curve(a.start, a.end, cp, t), curve(b.start, b.end, cp, t)
    np.testing.assert_allclose(pb[:, :2] - hole, 2.0 * (pa[:, :2] - hole), atol=1e-9)
    np.testing.assert_allclose(pb[:, 2], pa[:, 2], atol=1e-9)
    np.testing.assert_allclose(b.start_centerline - hole, 2.0 * (a.start_centerline - hole),
                               atol=1e-9)
    # and the planned samples of each lie on their own curve
    np.testing.assert_allclose(curve(a.start, a.end, cp, a.params), a.poses, atol=1e-12)


def test_start_scales_with_the_length():
    """P0's stand-off is in free lengths: a longer object starts farther from the hole."""
    section, material = OBJECTS['60mm']
    p0, sol = start_pose(section, material, GEOMETRY, LIMITS)
    longer = TrajectoryLimits(standoff=2.0 * LIMITS.standoff)
    p0_far, _ = start_pose(section, material, GEOMETRY, longer)
    assert p0_far[0] == pytest.approx(p0[0] - LIMITS.standoff * section.free_length)
    assert p0_far[1:] == pytest.approx(p0[1:])


def test_too_soft_object_is_unreachable():
    section = _strip(0.080)
    with pytest.raises(Unreachable, match='too soft'):
        plan_insertion(section, Material(density=1150.0, youngs_modulus=3.0e5), (0.5,) * 3)
    with pytest.raises(Unreachable, match='max_pitch'):
        plan_insertion(section, SILICONE, (0.5,) * 3,
                       limits=TrajectoryLimits(max_pitch=math.radians(10.0)))


def test_start_outside_the_workspace_is_unreachable():
    far = CellGeometry(hole_x=2.0)
    section, material = OBJECTS['40mm']
    with pytest.raises(Unreachable, match='max_reach'):
        plan_insertion(section, material, (0.5,) * 3, far, LIMITS)
    # the base beside the insertion plane counts: the same plane, the arm 0.9 m to the side
    aside = CellGeometry(arm_base_y=-0.9)
    with pytest.raises(Unreachable, match='max_reach'):
        plan_insertion(section, material, (0.5,) * 3, aside, LIMITS)
    plan_insertion(section, material, (0.5,) * 3, CellGeometry(), LIMITS)  # the cell's own
    low = CellGeometry(hole_z=0.001)
    with pytest.raises(Unreachable, match='min_z'):
        plan_insertion(*OBJECTS['80mm'], (0.5,) * 3, low, LIMITS)
