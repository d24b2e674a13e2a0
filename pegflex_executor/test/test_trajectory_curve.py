# SPDX-License-Identifier: Apache-2.0
"""The rational Bezier curve, its sampling and its timing (no beam model involved)."""

import math

import numpy as np
from pegflex_executor.trajectory import (bezier_derivatives, bezier_profile, bezier_profiles,
                                         curve, InvalidControlPoint, time_parametrise,
                                         TrajectoryLimits)
import pytest

P0 = np.array([0.50, 0.32, 0.6])
P1 = np.array([0.57, 0.35, 0.0])
CPS = [(0.5, 0.5, 0.5), (0.2, 0.9, 0.1), (1.4, -0.3, 0.5), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0),
       (2.5, 0.5, -1.0)]


def _bezier_reference(t, c):
    """Eq. 10 literally: sum b_i w_i P_i / sum b_i w_i with P = (0, c, 1), w = (1, 2, 1)."""
    b = [(1 - t) ** 2, 2 * t * (1 - t), t ** 2]
    w = [1.0, 2.0, 1.0]
    p = [0.0, c, 1.0]
    return sum(bi * wi * pi for bi, wi, pi in zip(b, w, p)) / sum(bi * wi for bi, wi in zip(b, w))


@pytest.mark.parametrize('cp', CPS)
def test_profile_is_eq_10_with_weights_1_2_1(cp):
    t = np.linspace(0.0, 1.0, 57)
    expected = np.column_stack([_bezier_reference(t, c) for c in cp])
    np.testing.assert_allclose(bezier_profile(t, cp), expected, rtol=0, atol=1e-14)


def test_the_batch_curve_of_the_sweep_is_the_planner_curve_to_the_bit():
    t = np.linspace(0.0, 1.0, 101)
    batch = bezier_profiles(t, CPS)
    assert batch.shape == (len(CPS), len(t), 3)
    for row, cp in zip(batch, CPS):
        assert np.array_equal(row, bezier_profile(t, cp))


def test_derivatives_match_finite_differences():
    cp = (0.3, 1.7, -0.4)
    t = np.linspace(0.01, 0.99, 40)
    h = 1e-6
    _, d1, d2 = bezier_derivatives(t, cp)
    fd1 = (bezier_profile(t + h, cp) - bezier_profile(t - h, cp)) / (2 * h)
    fd2 = (bezier_derivatives(t + h, cp)[1] - bezier_derivatives(t - h, cp)[1]) / (2 * h)
    np.testing.assert_allclose(d1, fd1, atol=1e-7)
    np.testing.assert_allclose(d2, fd2, atol=1e-6)


@pytest.mark.parametrize('cp', CPS)
def test_endpoints_exact_and_every_pose_on_the_curve(cp):
    traj = time_parametrise(P0, P1, cp)
    assert np.array_equal(traj.poses[0], P0)
    assert np.array_equal(traj.poses[-1], P1)
    assert np.array_equal(traj.start, P0) and np.array_equal(traj.end, P1)
    assert traj.params[0] == 0.0 and traj.params[-1] == 1.0
    assert np.all(np.diff(traj.params) >= 0.0)
    expected = P0 + np.column_stack([_bezier_reference(traj.params, c) for c in cp]) * (P1 - P0)
    np.testing.assert_allclose(traj.poses, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(curve(P0, P1, cp, traj.params), traj.poses, atol=1e-15)


def test_straight_line_for_half_control_point():
    traj = time_parametrise(P0, P1, (0.5, 0.5, 0.5))
    # every pose is P0 + lambda (P1 - P0) with one lambda for all three components
    lam = (traj.poses - P0) / (P1 - P0)
    np.testing.assert_allclose(lam, np.repeat(lam[:, :1], 3, axis=1), atol=1e-12)
    assert np.all(np.diff(lam[:, 0]) >= 0.0)
    assert lam[0, 0] == 0.0 and lam[-1, 0] == 1.0


@pytest.mark.parametrize('component', [0, 1, 2])
def test_control_point_above_one_overshoots_that_component(component):
    cp = np.full(3, 0.5)
    cp[component] = 1.3
    traj = time_parametrise(P0, P1, cp)
    lam = (traj.poses - P0) / (P1 - P0)
    assert lam[:, component].max() > 1.0 + 1e-3
    for other in set(range(3)) - {component}:
        assert lam[:, other].max() <= 1.0 + 1e-12
    cp[component] = -0.3
    lam = (time_parametrise(P0, P1, cp).poses - P0) / (P1 - P0)
    assert lam[:, component].min() < -1e-3


@pytest.mark.parametrize('cp', CPS)
def test_timing_limits_and_rest_at_both_ends(cp):
    limits = TrajectoryLimits()
    traj = time_parametrise(P0, P1, cp, limits)
    times, poses = traj.times, traj.poses
    assert len(poses) >= limits.min_poses and len(times) == len(poses)
    assert times[0] == 0.0 and np.all(np.diff(times) > 0.0)
    # analytic velocity and acceleration: zero at both ends, within the limits everywhere
    assert np.all(traj.velocities[0] == 0.0) and np.all(traj.velocities[-1] == 0.0)
    assert np.all(traj.accelerations[0] == 0.0) and np.all(traj.accelerations[-1] == 0.0)
    assert np.hypot(traj.velocities[:, 0], traj.velocities[:, 1]).max() <= \
        limits.max_linear_speed
    assert np.abs(traj.velocities[:, 2]).max() <= limits.max_angular_speed
    assert np.hypot(traj.accelerations[:, 0], traj.accelerations[:, 1]).max() <= \
        limits.max_linear_acceleration
    assert np.abs(traj.accelerations[:, 2]).max() <= limits.max_angular_acceleration
    # the samples themselves: finite differences stay within the same limits
    dt = np.diff(times)
    vel = np.diff(poses, axis=0) / dt[:, None]
    acc = np.diff(vel, axis=0) / ((dt[1:] + dt[:-1]) / 2.0)[:, None]
    tol = 1.0 + 1e-9
    assert np.hypot(vel[:, 0], vel[:, 1]).max() <= limits.max_linear_speed * tol
    assert np.abs(vel[:, 2]).max() <= limits.max_angular_speed * tol
    assert np.hypot(acc[:, 0], acc[:, 1]).max() <= limits.max_linear_acceleration * tol
    assert np.abs(acc[:, 2]).max() <= limits.max_angular_acceleration * tol
    # starting and ending at rest: the first and last steps are those of a body accelerating
    # from zero velocity (|dP| <= a dt^2 / 2)
    for i in (0, -1):
        step = np.abs(poses[i] - poses[i - 1 if i == -1 else 1])
        assert math.hypot(step[0], step[1]) <= limits.max_linear_acceleration * dt[i] ** 2 / 2
        assert step[2] <= limits.max_angular_acceleration * dt[i] ** 2 / 2


@pytest.mark.parametrize('cp', CPS)
def test_no_step_exceeds_the_documented_bounds(cp):
    limits = TrajectoryLimits(max_position_step=0.0002, max_pitch_step=math.radians(0.2))
    traj = time_parametrise(P0, P1, cp, limits)
    step = np.diff(traj.poses, axis=0)
    assert np.hypot(step[:, 0], step[:, 1]).max() <= limits.max_position_step
    assert np.abs(step[:, 2]).max() <= limits.max_pitch_step


def test_limits_are_reached_not_just_respected():
    """The duration is the shortest for the profile: some limit is nearly active."""
    limits = TrajectoryLimits()
    traj = time_parametrise(P0, P1, (0.2, 0.9, 0.1), limits)
    ratios = [np.hypot(traj.velocities[:, 0], traj.velocities[:, 1]).max()
              / limits.max_linear_speed,
              np.abs(traj.velocities[:, 2]).max() / limits.max_angular_speed,
              np.hypot(traj.accelerations[:, 0], traj.accelerations[:, 1]).max()
              / limits.max_linear_acceleration,
              np.abs(traj.accelerations[:, 2]).max() / limits.max_angular_acceleration]
    assert max(ratios) > 0.95


def test_slower_limits_give_longer_trajectories():
    fast = time_parametrise(P0, P1, (0.5, 0.5, 0.5), TrajectoryLimits())
    slow = time_parametrise(P0, P1, (0.5, 0.5, 0.5),
                            TrajectoryLimits(max_linear_speed=0.005, max_angular_speed=0.05))
    assert slow.duration > 5.0 * fast.duration


def test_zero_motion_still_gives_a_valid_trajectory():
    traj = time_parametrise(P0, P0, (0.5, 0.5, 0.5))
    assert len(traj.poses) >= 10 and np.all(np.diff(traj.times) > 0.0)
    assert np.all(traj.poses == P0)


@pytest.mark.parametrize('cp', [(math.nan, 0.5, 0.5), (0.5, math.inf, 0.5), (0.5, 0.5),
                                'abc'])
def test_bad_control_point_is_rejected(cp):
    with pytest.raises(InvalidControlPoint, match='control point'):
        time_parametrise(P0, P1, cp)


@pytest.mark.parametrize('bad', [{'max_linear_speed': 0.0}, {'max_pitch_step': -1.0},
                                 {'min_poses': 1}, {'max_pitch': 2.0},
                                 {'standoff': math.nan}])
def test_bad_limits_are_rejected(bad):
    with pytest.raises(ValueError):
        TrajectoryLimits(**bad)
