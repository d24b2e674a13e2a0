# SPDX-License-Identifier: Apache-2.0
"""
Rational quadratic Bezier insertion trajectories (paper section 3.3.1, eq. 9-11).

A trajectory is a curve of gripper poses ``(x, z, pitch)`` in frame cell, the pose of the
clamp-line origin of frame gripper (x [m] toward and through the hole, z [m] up, pitch [rad]
> 0 raises the tip, a rotation about -y of frame cell)::

    P(t) = P0 + B(t) * (P1 - P0),  t in [0, 1]          (componentwise over x, z, pitch)
    B(t) = (2 * b1(t) * cp + b2(t)) / (b0(t) + 2 * b1(t) + b2(t))

with the Bernstein polynomials ``b0 = (1 - t)^2``, ``b1 = 2 t (1 - t)``, ``b2 = t^2``, control
points ``(0, cp, 1)`` and weights ``(1, 2, 1)``. ``cp = (0.5, 0.5, 0.5)`` is the straight line
P0 -> P1; a component of cp above 1 (below 0) makes that component overshoot P1 (undershoot P0).

Start pose P0 (:func:`start_pose`): the pitch that levels the object's tip,
``pitch + tip_angle(pitch) = 0``, solved with Brent's method on the beam model (the tip angle
itself depends on the pitch, because gravity acts differently on a pitched object), and the
gripper placed so that the tip stands ``standoff * free_length`` in front of the hole centre
(the centre of the opening on the plate's front face, ``(hole_x, hole_z)``).

End pose P1 (:func:`end_pose`): pitch 0, the gripper at the height of the hole centre, the object
taken as straight with its tip ``insertion_depth * free_length`` behind the plate's front face.
Both distances are multiples of the free length, so P0 and P1 (and the whole curve) are scaled
copies about the hole centre for objects that bend alike but differ in length (paper section
3.3.2: "the point P_0 is scaled with respect to object length").

Objects too short for the requested depth: the gripper must stay ``gripper_clearance`` in front
of the plate's front face. When ``(1 - insertion_depth) * free_length < gripper_clearance`` the
depth is reduced to ``free_length - gripper_clearance`` (the gripper stops at the clearance;
``Trajectory.depth_clamped`` is True and the scaling law no longer holds for that object). When
even that leaves the tip short of the plate's rear face, :class:`Unreachable` is raised.

Sampling and timing (:func:`time_parametrise`): the curve parameter follows the quintic
(minimum-jerk) profile ``t = 10u^3 - 15u^4 + 6u^5`` of the normalised time ``u = tau / T``, so
velocity and acceleration are zero at both ends. The duration T is the shortest for which the
linear speed (norm over x, z), the angular speed, the linear and the angular acceleration stay
within :class:`TrajectoryLimits` everywhere along the curve (evaluated analytically on a dense
grid, with a safety margin). Poses are sampled at equal time steps, densely enough that no step
between consecutive poses exceeds ``max_position_step`` (norm over x, z) or ``max_pitch_step``;
because the steps are equal in time, finite-difference speeds and accelerations of the samples
are bounded by the same limits.

This module never imports rclpy.
"""

from dataclasses import dataclass, field, fields
import math
from typing import Any, Optional, Sequence, Tuple, Union

import numpy as np

from pegflex_common.cell_geometry import CellGeometry

ArrayLike = Union[Sequence[float], np.ndarray]


class PlanningError(ValueError):
    """A plan could not be made; ``code`` names the reason for the caller."""

    code = 'invalid'


class InvalidControlPoint(PlanningError):
    """The control point is not three finite numbers."""

    code = 'invalid_control_point'


class InvalidModel(PlanningError):
    """The deformation model or its section/material cannot be used."""

    code = 'invalid_model'


class DoesNotFit(PlanningError):
    """The object's section cannot pass the hole (checked before any motion is planned)."""

    code = 'does_not_fit'


class Unreachable(PlanningError):
    """No pitch levels the tip, or a pose lies outside the workspace or too close to the plate."""

    code = 'unreachable'


@dataclass(frozen=True)
class Tolerances:
    """Numerical tolerances of the planner, in one place."""

    level_pitch_xtol: float = 1e-10     # [rad] Brent's method, pitch
    level_residual: float = 1e-6        # [rad] |pitch + tip_angle| accepted as level
    timing_grid: int = 4001             # samples of u in [0, 1] for the peak speeds and accels
    timing_margin: float = 1.02         # duration factor over the grid estimate
    scan_step: float = 0.05             # [rad] pitch step of the bracket scan from 0
    branch_jump: float = 0.5            # [rad] residual change per scan step taken as a jump


TOLERANCES = Tolerances()


def _limit(default: float, doc: str) -> Any:
    """Return a TrajectoryLimits field: its default and its unit and meaning (``doc``)."""
    return field(default=default, metadata={'doc': doc})


@dataclass(frozen=True)
class TrajectoryLimits:
    """
    Motion limits and the planning distances of an insertion.

    ``standoff`` and ``insertion_depth`` are multiples of the object's free length. Each
    field's unit and meaning is ``fields(TrajectoryLimits)[i].metadata['doc']`` (one place: the
    trajectory node's parameter descriptions read it).
    """

    max_linear_speed: float = _limit(0.05, '[m/s] gripper speed in x-z, norm of (dx, dz)/dt')
    max_angular_speed: float = _limit(0.5, '[rad/s] pitch rate |dpitch/dt|')
    max_linear_acceleration: float = _limit(
        0.25, '[m/s^2] gripper acceleration in x-z, norm of (d2x, d2z)/dt2')
    max_angular_acceleration: float = _limit(2.5, '[rad/s^2] pitch acceleration |d2pitch/dt2|')
    max_position_step: float = _limit(
        0.0005, '[m] largest x-z step between consecutive poses (norm over x, z)')
    max_pitch_step: float = _limit(math.radians(0.5),
                                   '[rad] largest pitch step between consecutive poses')
    min_poses: int = _limit(10, '[-] fewest poses of a trajectory')
    max_poses: int = _limit(100000, '[-] refuse curves that would need more poses')
    min_duration: float = _limit(0.1, '[s] shortest duration (when P0 == P1)')
    standoff: float = _limit(0.25, '[free lengths] tip in front of the hole centre at P0')
    insertion_depth: float = _limit(0.5,
                                    '[free lengths] tip behind the plate front face at P1')
    gripper_clearance: float = _limit(
        0.005, '[m] gripper always this far in front of the plate front face')
    max_pitch: float = _limit(math.radians(80.0),
                              '[rad] largest |pitch| of the start pose (< pi/2)')
    max_reach: float = _limit(0.855, '[m] largest gripper distance from the arm base (3-D), '
                                     'every pose; 0.855 m is the reach of the Franka Panda')
    min_z: float = _limit(0.0, '[m] lowest gripper z (table top), every pose')

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f'trajectory limit {f.name} must be a finite number, '
                                 f'got {value!r}')
        positive = ('max_linear_speed', 'max_angular_speed', 'max_linear_acceleration',
                    'max_angular_acceleration', 'max_position_step', 'max_pitch_step',
                    'min_duration', 'standoff', 'insertion_depth', 'max_pitch', 'max_reach')
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f'trajectory limit {name} must be > 0, got {getattr(self, name)}')
        if self.gripper_clearance < 0.0:
            raise ValueError(f'gripper_clearance must be >= 0 m, got {self.gripper_clearance}')
        if not 2 <= self.min_poses <= self.max_poses:
            raise ValueError(f'need 2 <= min_poses <= max_poses, got {self.min_poses}, '
                             f'{self.max_poses}')
        if self.max_pitch >= math.pi / 2:
            raise ValueError(f'max_pitch must be < pi/2 rad, got {self.max_pitch}')


@dataclass(frozen=True)
class Trajectory:
    """
    A timed insertion curve of gripper poses in frame cell.

    start, end : (3,) float, (x [m], z [m], pitch [rad]), frame cell; poses[0] == start and
        poses[-1] == end exactly.
    poses : (n, 3) float, the samples of P(t), n >= ``min_poses``.
    times : (n,) float, [s] time from start, strictly increasing from 0.
    params : (n,) float, the curve parameter t in [0, 1] of each pose.
    start_pitch : [rad] the pitch that levels the tip (== start[2]).
    velocities, accelerations : (n, 3) float, [m/s, m/s, rad/s] and [m/s^2, m/s^2, rad/s^2],
        analytic, zero at both ends.
    control_point : (3,) float, the cp of the curve.
    start_centerline : (m, 2) float, [m] the deformed neutral axis (x, z) at P0, frame cell.
    beam_model : the beam model used for P0 ('' when the start was given).
    insertion_depth : [m] tip behind the plate's front face at P1.
    depth_clamped : True when the object was too short for the requested depth.
    """

    start: np.ndarray
    end: np.ndarray
    poses: np.ndarray
    times: np.ndarray
    params: np.ndarray
    start_pitch: float
    velocities: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    accelerations: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    control_point: np.ndarray = field(default_factory=lambda: np.full(3, 0.5))
    start_centerline: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    beam_model: str = ''
    insertion_depth: float = float('nan')
    depth_clamped: bool = False

    @property
    def duration(self) -> float:
        """Return the time of the last pose [s]."""
        return float(self.times[-1])


def _control_point(cp: ArrayLike) -> np.ndarray:
    try:
        arr = np.asarray(cp, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InvalidControlPoint(f'control point must be 3 numbers (x, z, pitch): {exc}')
    if arr.shape != (3,):
        raise InvalidControlPoint(f'control point must be 3 numbers (x, z, pitch), '
                                  f'got shape {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise InvalidControlPoint(f'control point must be finite, got {arr.tolist()}')
    return arr


def _pose(pose: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(pose, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be 3 finite numbers (x [m], z [m], pitch [rad]), '
                         f'got {arr.tolist()}')
    return arr


def bezier_profile(t: ArrayLike, cp: ArrayLike) -> np.ndarray:
    """
    Evaluate the normalised rational quadratic Bezier B(t) componentwise (eq. 10-11).

    :param t: (n,) float, curve parameter (usually in [0, 1]).
    :param cp: (3,) float, normalised control point (x, z, pitch).
    :return: (n, 3) float, B(t); B(0) = 0 and B(1) = 1 exactly.
    """
    return _bezier(t, cp, 0)


def bezier_derivatives(t: ArrayLike, cp: ArrayLike) -> Tuple[np.ndarray, np.ndarray,
                                                             np.ndarray]:
    """
    Return B(t), dB/dt and d2B/dt2, each (n, 3), componentwise.

    :param t: (n,) float, curve parameter.
    :param cp: (3,) float, normalised control point (x, z, pitch).
    """
    return _bezier(t, cp, 0), _bezier(t, cp, 1), _bezier(t, cp, 2)


def bezier_profiles(t: ArrayLike, cps: ArrayLike) -> np.ndarray:
    """
    Evaluate B(t) for many control points at once (the sweep's batches).

    :param t: (n,) float, curve parameter.
    :param cps: (k, 3) float, normalised control points (not validated: the caller's grid).
    :return: (k, n, 3) float; row i is ``bezier_profile(t, cps[i])``, to the bit.
    """
    c = np.asarray(cps, dtype=np.float64).reshape(-1, 1, 3)
    return _bezier_values(np.asarray(t, dtype=np.float64).reshape(1, -1, 1), c, 0)


def _bezier(t: ArrayLike, cp: ArrayLike, order: int) -> np.ndarray:
    tt = np.asarray(t, dtype=np.float64).reshape(-1, 1)
    return _bezier_values(tt, _control_point(cp).reshape(1, 3), order)


def _bezier_values(tt: np.ndarray, c: np.ndarray, order: int) -> np.ndarray:
    # weights (1, 2, 1): numerator N = 2 * b1 * cp + b2, denominator w = b0 + 2 b1 + b2
    num = 4.0 * c * tt * (1.0 - tt) + tt * tt
    den = 1.0 + 2.0 * tt - 2.0 * tt * tt
    if order == 0:
        return num / den
    d_num = 4.0 * c * (1.0 - 2.0 * tt) + 2.0 * tt
    d_den = 2.0 - 4.0 * tt
    first = (d_num * den - num * d_den) / den ** 2
    if order == 1:
        return first
    dd_num = 2.0 - 8.0 * c
    dd_den = -4.0
    return (dd_num * den - num * dd_den) / den ** 2 - 2.0 * d_den * first / den


def curve(start: ArrayLike, end: ArrayLike, cp: ArrayLike, t: ArrayLike) -> np.ndarray:
    """
    Evaluate P(t) = P0 + B(t) (P1 - P0) (eq. 9).

    :param start: (3,) float, P0 (x [m], z [m], pitch [rad]), frame cell.
    :param end: (3,) float, P1, same frame and units.
    :param cp: (3,) float, normalised control point.
    :param t: (n,) float, curve parameter.
    :return: (n, 3) float, poses in frame cell.
    """
    p0 = _pose(start, 'start')
    p1 = _pose(end, 'end')
    return p0 + bezier_profile(t, cp) * (p1 - p0)


def _quintic(u: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u * u * (1.0 - u) ** 2
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return s, ds, dds


def _motion(delta: np.ndarray, cp: np.ndarray, u: np.ndarray, duration: float
            ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return t, P(t)-P0, dP/dtau, d2P/dtau2 at normalised times u for a given duration."""
    s, ds, dds = _quintic(u)
    b, db, ddb = bezier_derivatives(s, cp)
    pos = b * delta
    vel = db * delta * (ds / duration)[:, None]
    acc = (ddb * delta * (ds * ds)[:, None] + db * delta * dds[:, None]) / duration ** 2
    return s, pos, vel, acc


def _peaks(vel: np.ndarray, acc: np.ndarray) -> np.ndarray:
    return np.array([np.max(np.hypot(vel[:, 0], vel[:, 1])), np.max(np.abs(vel[:, 2])),
                     np.max(np.hypot(acc[:, 0], acc[:, 1])), np.max(np.abs(acc[:, 2]))])


def time_parametrise(start: ArrayLike, end: ArrayLike, cp: ArrayLike,
                     limits: TrajectoryLimits = TrajectoryLimits()) -> Trajectory:
    """
    Sample and time the curve from ``start`` to ``end`` under ``limits``.

    :param start: (3,) float, P0 (x [m], z [m], pitch [rad]), frame cell.
    :param end: (3,) float, P1.
    :param cp: (3,) float, normalised control point.
    :param limits: speed, acceleration and step limits.
    :return: the timed trajectory (``start_centerline`` empty, ``beam_model`` '').
    :raises InvalidControlPoint: cp is not 3 finite numbers.
    :raises PlanningError: the curve would need more than ``limits.max_poses`` poses.
    """
    p0 = _pose(start, 'start')
    p1 = _pose(end, 'end')
    c = _control_point(cp)
    delta = p1 - p0
    u = np.linspace(0.0, 1.0, TOLERANCES.timing_grid)
    _, _, vel1, acc1 = _motion(delta, c, u, 1.0)
    v1, w1, a1, al1 = _peaks(vel1, acc1)
    duration = TOLERANCES.timing_margin * max(
        v1 / limits.max_linear_speed, w1 / limits.max_angular_speed,
        math.sqrt(a1 / limits.max_linear_acceleration),
        math.sqrt(al1 / limits.max_angular_acceleration))
    duration = max(duration, limits.min_duration)
    # equal time steps; peak speed times dt bounds each step
    dt = duration
    if v1 > 0.0:
        dt = min(dt, limits.max_position_step / (v1 / duration))
    if w1 > 0.0:
        dt = min(dt, limits.max_pitch_step / (w1 / duration))
    n = max(limits.min_poses, int(math.ceil(duration / dt)) + 1)
    while True:
        if n > limits.max_poses:
            raise PlanningError(f'the curve needs more than max_poses={limits.max_poses} poses '
                                f'for steps <= {limits.max_position_step} m / '
                                f'{limits.max_pitch_step} rad; use a smaller control point')
        un = np.linspace(0.0, 1.0, n)
        params, pos, vel, acc = _motion(delta, c, un, duration)
        poses = p0 + pos
        poses[0] = p0
        poses[-1] = p1
        step = np.diff(poses, axis=0)
        if (np.max(np.hypot(step[:, 0], step[:, 1])) <= limits.max_position_step
                and np.max(np.abs(step[:, 2])) <= limits.max_pitch_step):
            break
        n = int(math.ceil(n * 1.1)) + 1
    params[0], params[-1] = 0.0, 1.0
    vel[0] = vel[-1] = 0.0
    acc[0] = acc[-1] = 0.0
    times = un * duration
    times[-1] = duration
    return Trajectory(start=p0, end=p1, poses=poses, times=times, params=params,
                      start_pitch=float(p0[2]), velocities=vel, accelerations=acc,
                      control_point=c)


def level_pitch(section, material, limits: TrajectoryLimits = TrajectoryLimits(),
                model: str = 'auto'):
    """
    Solve ``pitch + tip_angle(pitch) = 0`` on the beam model (Brent's method).

    :param section: pegflex_model.section.Section of the free length.
    :param material: pegflex_model.material.Material.
    :param limits: ``max_pitch`` bounds the search.
    :param model: beam model for pegflex_model.beam.solve_beam; 'auto' is resolved once at
        pitch 0 and that model is kept for every pitch (so the residual stays continuous).
    :return: (pitch [rad], BeamSolution at that pitch).
    :raises Unreachable: no pitch in [-max_pitch, max_pitch] levels the tip on the equilibrium
        branch continuous from pitch 0.
    :raises InvalidModel: the beam model rejects the section or material.
    """
    from pegflex_model.beam import solve_beam
    from scipy.optimize import brentq

    solutions = {}

    def solve(pitch: float):
        if pitch not in solutions:
            try:
                sol = solve_beam(section, material, pitch=pitch, model=used[0])
            except (ValueError, RuntimeError) as exc:  # RuntimeError: SolverError
                raise InvalidModel(f'the beam model failed at pitch {pitch:.6f} rad: {exc}')
            if not math.isfinite(sol.tip_angle):
                raise InvalidModel(f'the beam model gave a non-finite tip angle at pitch '
                                   f'{pitch:.6f} rad')
            solutions[pitch] = sol
        return solutions[pitch]

    used = [model]
    sol0 = solve(0.0)
    used[0] = sol0.model
    solutions.clear()
    solutions[0.0] = sol0
    f0 = sol0.tip_angle
    if abs(f0) <= TOLERANCES.level_residual:
        return 0.0, sol0
    direction = 1.0 if f0 < 0.0 else -1.0

    def residual(pitch: float) -> float:
        return pitch + solve(pitch).tip_angle

    # scan in steps of TOLERANCES.scan_step from pitch 0: the residual must change sign along
    # one continuous equilibrium branch (a jump means the solver left the hanging branch, e.g.
    # an object so soft that it would fold over when pitched up)
    lo, r_lo = 0.0, f0 * direction
    while True:
        hi = min(lo + TOLERANCES.scan_step, limits.max_pitch)
        r_hi = residual(direction * hi) * direction
        if abs(r_hi - r_lo) > TOLERANCES.branch_jump:
            raise Unreachable(
                f'the beam model has no continuous level-tip equilibrium: the tip angle jumps '
                f'from {r_lo - direction * lo:.3f} to {r_hi - direction * hi:.3f} rad between '
                f'pitch {direction * lo:.3f} and {direction * hi:.3f} rad (the object is too '
                f'soft to be held with its tip level)')
        if r_hi >= 0.0:
            break
        if hi >= limits.max_pitch:
            raise Unreachable(
                f'no pitch up to max_pitch={limits.max_pitch:.4f} rad levels the tip '
                f'(tip angle {solve(direction * hi).tip_angle:.4f} rad at pitch '
                f'{direction * hi:.4f} rad): the object is too soft for this limit')
        lo, r_lo = hi, r_hi
    a, b = sorted((direction * lo, direction * hi))
    pitch = brentq(residual, a, b, xtol=TOLERANCES.level_pitch_xtol, rtol=4 * np.finfo(float).eps)
    sol = solve(pitch)
    if abs(pitch + sol.tip_angle) > TOLERANCES.level_residual:
        raise Unreachable(f'the levelling pitch did not converge: pitch {pitch:.6f} rad leaves '
                          f'the tip at {pitch + sol.tip_angle:.2e} rad')
    return float(pitch), sol


def _to_cell(pose: np.ndarray, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Map points (x, z) of frame gripper at ``pose`` into frame cell, (m, 2)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.column_stack([pose[0] + c * x - s * z, pose[1] + s * x + c * z])


def start_pose(section, material, geometry: CellGeometry = CellGeometry(),
               limits: TrajectoryLimits = TrajectoryLimits(), model: str = 'auto'
               ) -> Tuple[np.ndarray, object]:
    """
    Return P0: the tip level and ``standoff`` free lengths in front of the hole centre.

    :param section: pegflex_model.section.Section of the free length.
    :param material: pegflex_model.material.Material.
    :param geometry: the cell (hole centre at (hole_x, hole_z), frame cell).
    :param limits: ``standoff`` [free lengths], ``max_pitch``.
    :param model: beam model passed to solve_beam ('auto' is resolved at pitch 0).
    :return: (P0 (3,) float (x [m], z [m], pitch [rad]) frame cell, BeamSolution at P0).
    :raises Unreachable: no pitch levels the tip.
    """
    pitch, sol = level_pitch(section, material, limits, model)
    length = float(section.free_length)
    target = np.array([geometry.hole_x - limits.standoff * length, geometry.hole_z])
    tip = _to_cell(np.array([0.0, 0.0, pitch]), np.asarray(sol.x[-1:]), np.asarray(sol.z[-1:]))
    origin = target - tip[0]
    return np.array([origin[0], origin[1], pitch]), sol


def end_pose(free_length: float, geometry: CellGeometry = CellGeometry(),
             limits: TrajectoryLimits = TrajectoryLimits()) -> Tuple[np.ndarray, float, bool]:
    """
    Return P1: pitch 0, the straight object's tip ``insertion_depth`` behind the front face.

    :param free_length: [m] the cantilevered length.
    :param geometry: the cell.
    :param limits: ``insertion_depth`` [free lengths], ``gripper_clearance`` [m].
    :return: (P1 (3,) float frame cell, depth [m] of the tip behind the front face,
        True when the depth was clamped because the object is too short).
    :raises Unreachable: even with the gripper at the clearance the tip stays short of the
        plate's rear face.
    """
    length = float(free_length)
    if not math.isfinite(length) or length <= 0.0:
        raise InvalidModel(f'free length must be a finite number > 0 m, got {free_length}')
    depth = limits.insertion_depth * length
    clamped = False
    if length - depth < limits.gripper_clearance:
        depth = length - limits.gripper_clearance
        clamped = True
    if depth <= geometry.plate_thickness:
        raise Unreachable(f'the object (free length {length:.4f} m) is too short: with the '
                          f'gripper {limits.gripper_clearance} m in front of the plate the tip '
                          f'reaches {depth:.4f} m into a {geometry.plate_thickness} m plate')
    return (np.array([geometry.hole_x + depth - length, geometry.hole_z, 0.0]), depth,
            clamped)


def check_workspace(poses: np.ndarray, geometry: CellGeometry = CellGeometry(),
                    limits: TrajectoryLimits = TrajectoryLimits()) -> None:
    """
    Raise Unreachable when a pose leaves the workspace.

    The workspace: gripper z >= ``min_z``, distance (3-D, the base stands ``arm_base_y`` beside
    the insertion plane) from the arm base <= ``max_reach``,
    |pitch| <= ``max_pitch``.
    """
    # in 3-D: the arm stands beside the insertion plane (y = hole_y), at arm_base_y
    reach = np.sqrt((poses[:, 0] - geometry.arm_base_x) ** 2
                    + (geometry.hole_y - geometry.arm_base_y) ** 2
                    + (poses[:, 1] - geometry.arm_base_z) ** 2)
    if np.max(reach) > limits.max_reach:
        i = int(np.argmax(reach))
        raise Unreachable(f'pose {i} {poses[i].tolist()} is {reach[i]:.3f} m from the arm base, '
                          f'more than max_reach={limits.max_reach} m')
    if np.min(poses[:, 1]) < limits.min_z:
        i = int(np.argmin(poses[:, 1]))
        raise Unreachable(f'pose {i} {poses[i].tolist()} lies below min_z={limits.min_z} m')
    if np.max(np.abs(poses[:, 2])) > limits.max_pitch:
        i = int(np.argmax(np.abs(poses[:, 2])))
        raise Unreachable(f'pose {i} has pitch {poses[i, 2]:.4f} rad, beyond '
                          f'max_pitch={limits.max_pitch:.4f} rad')


def check_fit(section, geometry: CellGeometry) -> None:
    """
    Refuse an object whose section cannot pass the hole, before anything moves.

    The section's width (across, y) and thickness (z) at the clamp, as the model gives them,
    must each be smaller than the hole's width and height.

    :raises DoesNotFit: with both sizes.
    """
    width, thickness = float(section.width), float(section.thickness)
    if width < geometry.hole_width and thickness < geometry.hole_height:
        return
    raise DoesNotFit(f'the object does not fit the hole: its section is {1e3 * width:.1f} x '
                     f'{1e3 * thickness:.1f} mm (width x thickness, at the clamp), the hole '
                     f'{1e3 * geometry.hole_width:.1f} x {1e3 * geometry.hole_height:.1f} mm '
                     '(width x height); expected a section smaller than the hole both ways')


def plan_insertion(section, material, cp: ArrayLike, geometry: CellGeometry = CellGeometry(),
                   limits: TrajectoryLimits = TrajectoryLimits(), model: str = 'auto',
                   start: Optional[ArrayLike] = None) -> Trajectory:
    """
    Plan the insertion of a modelled object for a control point.

    :param section: pegflex_model.section.Section of the free length.
    :param material: pegflex_model.material.Material.
    :param cp: (3,) float, normalised control point (x, z, pitch).
    :param geometry: the cell.
    :param limits: motion limits and planning distances.
    :param model: beam model ('auto' | 'euler_bernoulli' | 'elastica' | 'timoshenko').
    :param start: optional P0 to use instead of solving it (the beam is still solved at P0).
    :return: the timed trajectory from P0 to P1.
    :raises InvalidControlPoint, InvalidModel, DoesNotFit, Unreachable: see
        :class:`PlanningError`.
    """
    c = _control_point(cp)
    check_fit(section, geometry)
    if start is None:
        p0, sol = start_pose(section, material, geometry, limits, model)
    else:
        from pegflex_model.beam import solve_beam
        p0 = _pose(start, 'start')
        try:
            sol = solve_beam(section, material, pitch=float(p0[2]), model=model)
        except (ValueError, RuntimeError) as exc:
            raise InvalidModel(f'the beam model failed at the given start: {exc}')
    p1, depth, clamped = end_pose(section.free_length, geometry, limits)
    timed = time_parametrise(p0, p1, c, limits)
    check_workspace(timed.poses, geometry, limits)
    centerline = _to_cell(p0, np.asarray(sol.x, dtype=np.float64),
                          np.asarray(sol.z, dtype=np.float64))
    return Trajectory(start=timed.start, end=timed.end, poses=timed.poses, times=timed.times,
                      params=timed.params, start_pitch=float(p0[2]),
                      velocities=timed.velocities, accelerations=timed.accelerations,
                      control_point=c, start_centerline=centerline, beam_model=str(sol.model),
                      insertion_depth=depth, depth_clamped=clamped)
