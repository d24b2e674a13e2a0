# SPDX-License-Identifier: Apache-2.0
"""
A stand-in for the real cell: the errors a real setup has, drawn per trial (ROS-free).

The cell plans with its *model* of an object (the scanned mesh at the nominal grasp depth, the
catalogue material, the nominal plate); the stand-in executes that plan on the *truth*, which
differs by a :class:`Perturbation` drawn fresh for every trial:

- ``youngs_modulus``: every object of the real cell has its own, unknown, E: the catalogue's
  times ``1 + b``, ``b`` drawn once per object (:meth:`Perturbation.bias`, uniform in
  ``[-bound, +bound]``, default 20 %: the spread of a silicone's Shore hardness between batches).
  A systematic error is what two-step learning can learn away and a camera can measure;
- ``youngs_modulus_spread``: on top, E varies per trial by ``1 + e``, ``e`` uniform in
  ``[-bound, +bound]`` (default 3 %: temperature, ageing);
- ``grasp_offset``: the object sits this much deeper in the jaws (> 0: a shorter free length)
  [m], per trial, uniform in ``[-bound, +bound]`` (default 2 mm);
- ``grasp_angle``: the object is clamped pitched by this angle against the jaws [rad], per
  trial, uniform in ``[-bound, +bound]`` (default 2 degrees);
- ``hole_x`` / ``hole_z``: the plate stands this far off its nominal place along x / z [m],
  per trial, uniform in ``[-bound, +bound]`` (default 1 mm each).

Two fidelities judge a trial, with the success rule of the sweep (the tip at the plate's rear
face without touching the plate before; the minimal clearance up to then):

- :func:`evaluate` (``quasi-static``, the default): the true object's static shape under
  gravity at every pose (the beam solved with the true section, E and clamp angle), placed along
  the planned poses against the true plate; batched numpy, thousands of trials a minute.
- :func:`evaluate_dynamic` (``dynamic``): the pybullet spring-damper chain of
  :mod:`pegflex_sim.world`, its clamp driven along the timed plan by a constraint (inertia,
  the clamp's accelerations, vibration, contact); about a second per trial at 6 links (the
  explicit springs need time steps that shrink with the square of the link length), so it
  judges a few dozen draws per object beside the quasi-static stand-in's hundreds.
"""

from dataclasses import dataclass, replace
import math
from typing import Any, Iterator, Optional, Sequence, Tuple
import zlib

import numpy as np

from pegflex_sim.chain import body_angles, Chain, joint_inertia
from pegflex_sim.evaluate import evaluate_fast, prepare, PreparedObject, SweepSettings

#: A per-trial draw's columns (:meth:`Perturbation.sample`): E's per-trial part [-], grasp
#: offset [m], grasp angle [rad], hole x and z errors [m].
COMPONENTS = ('youngs_modulus_spread', 'grasp_offset', 'grasp_angle', 'hole_x', 'hole_z')


@dataclass(frozen=True)
class Perturbation:
    """The bounds of the errors of a real cell; each is drawn uniformly in [-bound, +bound]."""

    youngs_modulus: float = 0.20                # [-] per object: systematic relative E error
    youngs_modulus_spread: float = 0.03         # [-] per trial: relative E variation
    grasp_offset: float = 0.002                 # [m] per trial: grasp depth error (> 0 deeper)
    grasp_angle: float = math.radians(2.0)      # [rad] per trial: the object's pitch in the jaws
    hole_x: float = 0.001                       # [m] per trial: plate position error along x
    hole_z: float = 0.001                       # [m] per trial: hole position error along z

    def __post_init__(self) -> None:
        for name in ('youngs_modulus',) + COMPONENTS:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f'perturbation bound {name} must be a finite number >= 0, '
                                 f'got {value!r}')
        if (1.0 - self.youngs_modulus) * (1.0 - self.youngs_modulus_spread) <= 0.0:
            raise ValueError('the relative errors of E must stay below 1 (100 %), got '
                             f'{self.youngs_modulus} and {self.youngs_modulus_spread}')

    def bias(self, seed: int, object_id: str) -> float:
        """Return an object's systematic relative E error in this cell (fixed by the seed)."""
        rng = object_rng(seed, object_id, 0)
        return float(rng.uniform(-1.0, 1.0) * self.youngs_modulus)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Return n per-trial draws (n, 5), columns as :data:`COMPONENTS`."""
        bounds = np.array([getattr(self, name) for name in COMPONENTS])
        return rng.uniform(-1.0, 1.0, (int(n), len(COMPONENTS))) * bounds

    def describe(self) -> str:
        """Return the bounds in words (for reports)."""
        return (f'E per object {100 * self.youngs_modulus:.0f} % and per trial '
                f'{100 * self.youngs_modulus_spread:.0f} %, grasp offset '
                f'{1e3 * self.grasp_offset:.1f} mm, grasp angle '
                f'{math.degrees(self.grasp_angle):.1f} deg, hole x {1e3 * self.hole_x:.1f} mm, '
                f'hole z {1e3 * self.hole_z:.1f} mm (each uniform in +-bound)')


#: A perfect cell: the truth is the model.
EXACT = Perturbation(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def object_rng(seed: int, name: str, stream: int = 0) -> np.random.Generator:
    """Return the generator of one object's draws (repeatable, independent of the others)."""
    return np.random.default_rng((int(seed), zlib.crc32(name.encode()), int(stream)))


@dataclass(frozen=True)
class Truth:
    """What one trial really holds: the true object as the sweep judges it, and its errors."""

    prepared: PreparedObject
    draw: np.ndarray            # (5,) the perturbation drawn, columns as COMPONENTS
    section: Any                # pegflex_model.section.Section, the true free length
    material: Any               # pegflex_model.material.Material, the true E
    geometry: Any               # pegflex_executor.cell_geometry.CellGeometry, the true plate


class StandIn:
    """
    One object in the stand-in cell: its nominal model and plan, and trials on its truth.

    :param obj: a :class:`pegflex_sim.objects.SimObject`.
    :param geometry: the nominal cell geometry.
    :param settings: how a cp is judged (``pitch_table`` beam solves per trial).
    :param grasp_depth: [m] the grasp depth the cell models (default: the object's nominal
        one); the truth is always relative to the nominal grasp.
    :param material: the material the cell models (default: the object's); the truth's E is
        relative to the object's.
    :param bias: the object's systematic relative E error in this cell (the truth's E is the
        object's times ``1 + bias``, times the per-trial part).
    """

    def __init__(self, obj: Any, geometry: Any,
                 settings: SweepSettings = SweepSettings(pitch_table=15),
                 grasp_depth: Optional[float] = None, material: Any = None,
                 bias: float = 0.0) -> None:
        from pegflex_model.features import feature_vector
        from pegflex_model.geometry import analyse_mesh
        from pegflex_model.pipeline import deform
        self.obj = obj
        self.bias = float(bias)
        self.geometry = geometry
        self.settings = settings
        self.grasp_depth = obj.grasp_depth if grasp_depth is None else float(grasp_depth)
        self.material = material or obj.material
        self.mesh_geometry = analyse_mesh(obj.vertices, obj.faces, self.grasp_depth)
        self.section = self.mesh_geometry.section
        deformation = deform(self.mesh_geometry, self.material, 0.0, settings.model)
        self.features = np.asarray(feature_vector(deformation), dtype=np.float64)
        self.nominal = prepare(obj.object_id, self.section, self.material, geometry, settings,
                               features=self.features)
        self._true_geometry = analyse_mesh(obj.vertices, obj.faces, obj.grasp_depth) \
            if self.grasp_depth != obj.grasp_depth else self.mesh_geometry

    def truth(self, draw: Sequence[float]) -> Truth:
        """Return the true object of one trial from a perturbation draw (5,)."""
        from pegflex_model.geometry import analyse_mesh
        from pegflex_model.beam import solve_beam
        e, offset, angle, dx, dz = (float(v) for v in draw)
        if offset:
            section = analyse_mesh(self.obj.vertices, self.obj.faces,
                                   self.obj.grasp_depth + offset).section
        else:
            section = self._true_geometry.section
        material = replace(self.obj.material, youngs_modulus=self.obj.material.youngs_modulus *
                           (1.0 + self.bias) * (1.0 + e))
        geometry = replace(self.geometry, hole_x=self.geometry.hole_x + dx,
                           hole_z=self.geometry.hole_z + dz)
        chain = Chain.from_section(section.s, section.area, section.inertia, section.width,
                                   self.settings.links)
        pitches = self.nominal.pitches
        model = self.nominal.beam_model
        angles = []
        for p in pitches:  # clamped at pitch + angle; angles in the frame of the jaws
            sol = solve_beam(section, material, float(p) + angle, model)
            angles.append(body_angles(chain, sol.s, sol.x, sol.z) + angle)
        prepared = replace(self.nominal, chain=chain, angles=np.array(angles),
                           geometry=geometry)
        return Truth(prepared, np.asarray(draw, dtype=np.float64), section, material, geometry)

    def evaluate(self, cps: Any, draw: Sequence[float]) -> Tuple[np.ndarray, np.ndarray]:
        """Judge control points (k, 3) on the truth of one draw: success (k,), clearance (k,)."""
        return evaluate_fast(self.truth(draw).prepared, np.asarray(cps, dtype=np.float64))


def trials(standin: StandIn, cps: Any, draws: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Judge the same control points on many draws (paired trials).

    :param cps: (k, 3) normalised control points.
    :param draws: (n, 5) perturbation draws.
    :return: success (n, k) bool and clearance (n, k) [m].
    """
    cps = np.asarray(cps, dtype=np.float64).reshape(-1, 3)
    success = np.zeros((len(draws), len(cps)), dtype=bool)
    clearance = np.zeros((len(draws), len(cps)))
    for i, draw in enumerate(draws):
        success[i], clearance[i] = standin.evaluate(cps, draw)
    return success, clearance


def follow(world: Any, times: Any, poses: Any, velocities: Any) -> Iterator[int]:
    """
    Drive a world's clamp (a chain set with ``driven=True``) along a timed plan.

    The commanded pose is the plan's cubic Hermite interpolation (its poses and analytic
    velocities, so the command's accelerations are those of the plan) at every time step;
    the chain is integrated in between. Yields the index of each plan pose once the
    integration has reached its time (0 first, before any step).

    :param times: (m,) float, [s], strictly increasing.
    :param poses: (m, 3) float, (x [m], z [m], pitch [rad]), frame cell.
    :param velocities: (m, 3) float, [m/s, m/s, rad/s].
    """
    from scipy.interpolate import CubicHermiteSpline
    times = np.asarray(times, dtype=np.float64)
    path = CubicHermiteSpline(times, np.asarray(poses, dtype=np.float64),
                              np.asarray(velocities, dtype=np.float64))
    clock = float(times[0])
    yield 0
    for i in range(1, len(times)):
        steps = int(math.ceil((times[i] - clock) / world.step - 1e-9))
        if steps > 0:
            t = clock + world.step * np.arange(1, steps + 1)
            world.step_dynamic(steps, path(np.minimum(t, times[-1])))
            clock = float(t[-1])
        yield i


def evaluate_dynamic(standin: StandIn, cp: Sequence[float], draw: Sequence[float],
                     links: int = 8, settle: float = 0.3) -> Tuple[bool, float]:
    """
    Judge one control point on the dynamic pybullet chain of the truth of one draw.

    The timed plan of the nominal model (``pegflex_executor.trajectory.plan_insertion``) drives
    the clamp; the chain (``links`` spring joints, the true section, E and clamp angle) hangs
    at the start pose, settles for up to ``settle`` s with the clamp held there, then the
    clamp's constraint follows the plan (:func:`follow`), so its accelerations load the chain.
    Distances and the tip are checked at every plan pose.

    :return: (success, minimal clearance [m]) under the sweep's rule.
    """
    from pegflex_executor.trajectory import plan_insertion
    from pegflex_model.beam import solve_beam
    from pegflex_sim.clearance import TOLERANCES
    from pegflex_sim.world import World
    truth = standin.truth(draw)
    angle = float(truth.draw[2])
    traj = plan_insertion(standin.section, standin.material, cp, standin.geometry,
                          model=standin.nominal.beam_model)
    tilt = np.array([0.0, 0.0, angle])
    poses = np.asarray(traj.poses) + tilt
    section, material = truth.section, truth.material
    chain = Chain.from_section(section.s, section.area, section.inertia, section.width, links)
    world = World(truth.geometry)
    try:
        world.set_chain(chain, material.density, material.youngs_modulus,
                        joint_inertia(chain, section.s, section.inertia), exact=False,
                        driven=True)
        sol = solve_beam(section, material, float(poses[0][2]), standin.nominal.beam_model)
        world.set_chain_pose(poses[0], body_angles(chain, sol.s, sol.x, sol.z))
        world.settle(settle, 1e-6)
        target = truth.geometry.plate_back_x + standin.settings.target_depth
        cap = standin.settings.clearance_cap
        min_d = cap
        for _ in follow(world, traj.times, poses, traj.velocities):
            min_d = min(min_d, world.distance(cap))
            if min_d < TOLERANCES.contact:
                return False, 0.0
            if world.tip()[0] >= target:
                return True, float(min_d)
        return False, float(min_d)
    finally:
        world.close()
