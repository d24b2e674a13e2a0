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

Two truths can stand for the real object (``truth``):

- ``independent`` (what a result is judged on): the object's static shape under gravity from
  3-D finite elements of its mesh with large deformation (:mod:`pegflex_lab.fem_truth`,
  NGSolve), a model family the planner does not use and no code shared with
  :mod:`pegflex_model`'s solvers; its box chain takes the mesh's real section extents
  (trimesh sections), not the planner's ``sqrt(12 I / A)``. The jaws hold the end the cell
  grasps (the cell's placement of the mesh in frame gripper, which is a decision, not physics).
  E's errors act as a load factor ``1 / ((1 + bias)(1 + e))`` (the shape depends on
  ``rho g / E`` only), tabulated with the grasp offset and the pitch once per object;
- ``model`` (the "model-consistent" condition): the planner's own beam solved with the true
  section, E and clamp angle; truth equals model at zero perturbation.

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

from pegflex_sim.chain import body_angles, Chain, joint_inertia, section_extents
from pegflex_sim.evaluate import evaluate_fast, prepare, PreparedObject, SweepSettings

#: Truths a stand-in can use (see the module docstring).
TRUTHS = ('model', 'independent')
#: The independent truth's table, per object: FEM_PITCH_POINTS gripper pitches over the reach
#: of the object's curves widened by FEM_PITCH_WIDEN of its span on each side plus
#: FEM_PITCH_MARGIN [rad] (the clamp angle, and a camera-corrected plan's other P0), load
#: factors [-] (E errors of +-20 % per object and +-3 % per trial: 1 / (1.2 * 1.03) .. 1 /
#: (0.8 * 0.97)) and grasp offsets [m] (+-2 mm per trial); linear in each in between.
FEM_PITCH_POINTS, FEM_PITCH_WIDEN, FEM_PITCH_MARGIN = 9, 0.4, 0.06
FEM_LOAD_FACTORS = (0.8, 0.9, 1.0, 1.15, 1.3)
FEM_OFFSETS = (-0.002, 0.0, 0.002)
_FEM_TABLES: dict = {}  # in-process memo of the tables, by FemTruth.key()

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
    geometry: Any               # pegflex_common.cell_geometry.CellGeometry, the true plate
    centreline: Any = None      # pitch [rad] -> (s, x, z) [m], frame gripper: the true shape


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
    :param truth: 'model' or 'independent' (:data:`TRUTHS`).
    :param fem_settings: the independent truth's discretisation
        (:class:`pegflex_lab.fem_truth.FemSettings`; default its own).
    :param independent: reuse this :class:`IndependentObject` (the same real object, e.g.
        after a camera's correction of the model) instead of building one.
    :param task: the task setting (:class:`pegflex_lab.task.TaskSetting`: the hole and how
        P0 is chosen; default the planner's tip-levelled P0).
    """

    def __init__(self, obj: Any, geometry: Any,
                 settings: SweepSettings = SweepSettings(pitch_table=15),
                 grasp_depth: Optional[float] = None, material: Any = None,
                 bias: float = 0.0, truth: str = 'model', fem_settings: Any = None,
                 independent: Optional['IndependentObject'] = None, task: Any = None) -> None:
        from pegflex_model.features import feature_vector
        from pegflex_model.geometry import analyse_mesh
        from pegflex_model.pipeline import deform
        from pegflex_lab.task import task as task_setting
        if truth not in TRUTHS:
            raise ValueError(f'truth must be one of {", ".join(TRUTHS)}, got {truth!r}')
        self.obj = obj
        self.truth_kind = truth
        self.fem_settings = fem_settings
        self.bias = float(bias)
        self.task = task or task_setting(None)
        self.geometry = geometry = self.task.geometry(geometry)
        self.settings = settings
        self.grasp_depth = obj.grasp_depth if grasp_depth is None else float(grasp_depth)
        self.material = material or obj.material
        self.mesh_geometry = analyse_mesh(obj.vertices, obj.faces, self.grasp_depth,
                                          grasp_end=obj.grasp_end)
        self.section = self.mesh_geometry.section
        deformation = deform(self.mesh_geometry, self.material, 0.0, settings.model)
        self.features = np.asarray(feature_vector(deformation), dtype=np.float64)
        self.nominal = prepare(obj.object_id, self.section, self.material, geometry, settings,
                               features=self.features,
                               start=self.task.start(float(self.section.free_length), geometry))
        self._true_geometry = analyse_mesh(obj.vertices, obj.faces, obj.grasp_depth,
                                           grasp_end=obj.grasp_end) \
            if self.grasp_depth != obj.grasp_depth else self.mesh_geometry
        self._fem = None
        if truth == 'independent':
            self._fem = independent or _independent(obj, self._true_geometry, fem_settings,
                                                    self.nominal.pitches)

    def truth(self, draw: Sequence[float]) -> Truth:
        """Return the true object of one trial from a perturbation draw (5,)."""
        from pegflex_model.geometry import analyse_mesh
        from pegflex_model.beam import solve_beam
        e, offset, angle, dx, dz = (float(v) for v in draw)
        if self._fem is not None:
            return self._independent_truth(draw)
        if offset:
            section = analyse_mesh(self.obj.vertices, self.obj.faces,
                                   self.obj.grasp_depth + offset,
                                   grasp_end=self.obj.grasp_end).section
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

    def _independent_truth(self, draw: Sequence[float]) -> Truth:
        e, offset, angle, dx, dz = (float(v) for v in draw)
        fem = self._fem
        material = replace(self.obj.material, youngs_modulus=self.obj.material.youngs_modulus *
                           (1.0 + self.bias) * (1.0 + e))
        load = self.obj.material.youngs_modulus / material.youngs_modulus
        geometry = replace(self.geometry, hole_x=self.geometry.hole_x + dx,
                           hole_z=self.geometry.hole_z + dz)
        chain = fem.chain(offset, self.settings.links)

        def centreline(pitch: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
            s, x, z = fem.table.shape(float(pitch) + angle, load, offset)
            c, si = math.cos(angle), math.sin(angle)  # the object is clamped pitched by angle
            return s, c * x - si * z, si * x + c * z

        angles = []
        for p in self.nominal.pitches:
            s, x, z = fem.table.shape(float(p) + angle, load, offset)
            angles.append(body_angles(chain, s, x, z) + angle)
        prepared = replace(self.nominal, chain=chain, angles=np.array(angles),
                           geometry=geometry)
        return Truth(prepared, np.asarray(draw, dtype=np.float64), None, material, geometry,
                     centreline)

    def evaluate(self, cps: Any, draw: Sequence[float]) -> Tuple[np.ndarray, np.ndarray]:
        """Judge control points (k, 3) on the truth of one draw: success (k,), clearance (k,)."""
        return evaluate_fast(self.truth(draw).prepared, np.asarray(cps, dtype=np.float64))


@dataclass(frozen=True)
class IndependentObject:
    """
    The independent truth of one object: its FEM shape table and its real section extents.

    ``stations`` (k,) [m] along frame gripper x from the clamp line (offset 0), ``width`` and
    ``thickness`` (k,) [m] the extents of the mesh's real cross-section there (trimesh).
    """

    table: Any                  # pegflex_lab.fem_truth.ShapeTable
    free_length: float          # [m] at the nominal grasp
    stations: np.ndarray
    width: np.ndarray
    thickness: np.ndarray

    def chain(self, offset: float, links: int) -> Chain:
        """Return the box chain of the free part with the grasp ``offset`` [m] deeper."""
        return Chain.from_extents(self.free_length - offset, self.stations - offset,
                                  self.width, self.thickness, links)


def solid(vertices: np.ndarray, faces: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return a mesh as one closed manifold surface, as a tetrahedral mesher needs it.

    A mesh of several closed parts touching face to face (the catalogue's notched, holed and
    stepped strips) is welded by trimesh's boolean union (engine manifold).

    :raises ValueError: the mesh is no closed solid, also after the union.
    """
    import trimesh
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    if not mesh.is_volume:
        parts = mesh.split(only_watertight=False)
        if len(parts) > 1:
            mesh = trimesh.boolean.union(parts, engine='manifold')
    if not mesh.is_volume:
        raise ValueError('the mesh is not a closed manifold solid (watertight '
                         f'{mesh.is_watertight}, {len(mesh.faces)} faces); the finite '
                         'elements need one')
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _independent(obj: Any, mesh_geometry: Any, fem_settings: Any, reach: np.ndarray
                 ) -> IndependentObject:
    """
    Return (memoised in-process, tables cached on disk) an object's independent truth.

    :param reach: (k,) [rad] the gripper pitches the object's curves reach.
    """
    from pegflex_lab.fem_truth import FemSettings, FemTruth
    # The mesh placed as the cell holds it: frame gripper, grasped end at min x.
    local = (np.asarray(obj.vertices) - mesh_geometry.origin) @ mesh_geometry.rotation.T
    local[:, 0] += mesh_geometry.grasp_depth  # origin at the grasped end, x toward the tip
    local, faces = solid(local, obj.faces)
    m = obj.material
    fem = FemTruth(local, faces, m.density, m.youngs_modulus, m.poisson_ratio,
                   obj.grasp_depth, 'min_x', fem_settings or FemSettings())
    lo, hi = float(np.min(reach)), float(np.max(reach))
    widen = FEM_PITCH_WIDEN * (hi - lo) + FEM_PITCH_MARGIN
    pitches = np.round(np.linspace(lo - widen, hi + widen, FEM_PITCH_POINTS), 6)
    key = fem.key(repr((pitches.tolist(), FEM_LOAD_FACTORS, FEM_OFFSETS)).encode())
    if key not in _FEM_TABLES:
        table = fem.table(pitches, FEM_LOAD_FACTORS, FEM_OFFSETS)
        clamp = float(local[:, 0].min()) + obj.grasp_depth
        free = float(local[:, 0].max()) - clamp
        stations = np.linspace(0.0, free, 201)
        inset = 1e-6 * free
        width, thickness = section_extents(local, faces,
                                           clamp + np.clip(stations, inset, free - inset))
        _FEM_TABLES[key] = IndependentObject(table, free, stations, width, thickness)
    return _FEM_TABLES[key]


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
    from pegflex_sim.clearance import Judge
    from pegflex_sim.world import World
    if standin.truth_kind != 'model':
        raise ValueError('the dynamic stand-in judges the model-consistent truth only '
                         f'(truth {standin.truth_kind!r})')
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
        judge = Judge(target)
        judge.min_distance = cap  # distances are capped: the far-away value
        for _ in follow(world, traj.times, poses, traj.velocities):
            if not judge.add(world.distance(cap), world.tip()[0]):
                break
        return judge.verdict()
    finally:
        world.close()
