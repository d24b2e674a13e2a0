# SPDX-License-Identifier: Apache-2.0
"""
Evaluate insertions of a modelled object for many control points (ROS-free).

An object is first *prepared* (:func:`prepare`): its chain, the start and end poses P0 and P1
of the trajectory core (``pegflex_executor.trajectory``) and a table of body angles over the
pitches the curves can reach (the beam solved at each tabulated pitch, kinematic mode, as in
the paper's simulator; angles are interpolated linearly in pitch in between).

A control point is then judged on ``samples`` poses of its curve, uniform in the curve
parameter t (the geometry does not depend on the timing):

- success: the tip reaches the target depth (``target_depth`` [m] behind the plate's rear
  face) without the object touching the plate at any pose up to that one;
- clearance: the smallest object-rim distance over those poses (0 on contact).

Once the tip is at depth the insertion counts as made: what the remaining motion would do to
an object resting in the hole is not judged (at P1 the gripper is level and a soft object,
modelled as hanging freely, would sag into the lower lip).

Two paths give the same answer: :func:`evaluate_fast` (numpy, batched planar box distances,
:mod:`pegflex_sim.clearance`) and :func:`evaluate_pybullet` (the reference, pybullet's
getClosestPoints on the chain in :class:`pegflex_sim.world.World`).
"""

from dataclasses import dataclass, field
import math
from typing import Any, Optional, Sequence, Tuple

import numpy as np

from pegflex_executor.trajectory import bezier_profiles
from pegflex_sim.chain import body_angles, Chain, place
from pegflex_sim.clearance import chain_distance, Judge, outcome, Rim

#: Documented default control-point box: every axis over [-0.5, 1.5], i.e. the straight line
#: (0.5) in the middle and up to one P1 - P0 of overshoot / undershoot on either side.
CP_BOX = ((-0.5, 1.5), (-0.5, 1.5), (-0.5, 1.5))


@dataclass(frozen=True)
class SweepSettings:
    """How a control point is judged."""

    links: int = 20                 # [-] revolute joints of the chain
    samples: int = 48               # [-] poses per curve, uniform in t
    target_depth: float = 0.0       # [m] behind the plate's rear face the tip must reach
    pitch_table: int = 41           # [-] tabulated pitches for the kinematic chain
    clearance_cap: float = 0.01     # [m] clearances above this are reported as this
    model: str = 'auto'             # beam model, as pegflex_model.beam.solve_beam

    def __post_init__(self) -> None:
        if self.links < 1 or self.samples < 2 or self.pitch_table < 2:
            raise ValueError('links >= 1, samples >= 2 and pitch_table >= 2 are required')
        if not (math.isfinite(self.target_depth) and self.clearance_cap > 0.0):
            raise ValueError('target_depth must be finite and clearance_cap > 0 m')


@dataclass(frozen=True)
class PreparedObject:
    """Everything the evaluation of one object needs (picklable, for worker processes)."""

    object_id: str
    chain: Chain
    start: np.ndarray
    end: np.ndarray
    pitches: np.ndarray
    angles: np.ndarray
    features: np.ndarray = field(default_factory=lambda: np.zeros(0))
    beam_model: str = ''
    geometry: Any = None
    settings: SweepSettings = SweepSettings()

    def angles_at(self, pitch: np.ndarray) -> np.ndarray:
        """Return body angles (..., links + 1) [rad] for gripper pitches (...) [rad]."""
        pitch = np.asarray(pitch, dtype=np.float64)
        pos = np.clip((pitch - self.pitches[0]) / (self.pitches[1] - self.pitches[0]), 0.0,
                      len(self.pitches) - 1.000001)
        i = np.floor(pos).astype(np.intp)
        w = (pos - i)[..., None]
        return self.angles[i] * (1.0 - w) + self.angles[i + 1] * w

    @property
    def target_x(self) -> float:
        """Return the x [m] (frame cell) the tip must reach."""
        return float(self.geometry.plate_back_x + self.settings.target_depth)


def control_points(grid: int, box: Sequence[Tuple[float, float]] = CP_BOX) -> np.ndarray:
    """Return the regular cp grid (grid^3, 3), x outer, pitch inner, over ``box``."""
    if int(grid) < 1:
        raise ValueError(f'grid must be >= 1 point per axis, got {grid}')
    axes = [np.linspace(lo, hi, int(grid)) if grid > 1 else np.array([0.5 * (lo + hi)])
            for lo, hi in box]
    mesh = np.meshgrid(*axes, indexing='ij')
    return np.column_stack([m.reshape(-1) for m in mesh])


def poses_for(obj: PreparedObject, cps: np.ndarray, samples: Optional[int] = None) -> np.ndarray:
    """Return the gripper poses (k, samples, 3) of the curves of ``cps`` (k, 3), frame cell."""
    n = samples or obj.settings.samples
    t = np.linspace(0.0, 1.0, n)
    return obj.start + bezier_profiles(t, cps) * (obj.end - obj.start)


def prepare(object_id: str, section: Any, material: Any, geometry: Any,
            settings: SweepSettings = SweepSettings(), limits: Any = None,
            features: Optional[Sequence[float]] = None,
            cp_box: Sequence[Tuple[float, float]] = CP_BOX,
            start: Optional[Sequence[float]] = None) -> PreparedObject:
    """
    Prepare one object: chain, P0 and P1 from the trajectory core, pitch table.

    :param object_id: the object's id.
    :param section: pegflex_model.section.Section of the free length.
    :param material: pegflex_model.material.Material.
    :param geometry: pegflex_common.cell_geometry.CellGeometry.
    :param settings: how cps are judged.
    :param limits: pegflex_executor.trajectory.TrajectoryLimits or None (defaults).
    :param features: (d,) float, the object's feature vector, stored with its experiences.
    :param cp_box: the cp box the pitch table must cover.
    :param start: P0 (x [m], z [m], pitch [rad], frame cell) instead of the planner's
        tip-levelled one, e.g. a fixed presentation pose (pegflex_lab.settings); P1 stays.
    :return: the prepared object.
    :raises pegflex_executor.trajectory.PlanningError: no start pose (e.g. the tip cannot be
        levelled).
    """
    from pegflex_executor.trajectory import plan_insertion, TrajectoryLimits
    from pegflex_model.beam import solve_beam
    limits = limits or TrajectoryLimits()
    traj = plan_insertion(section, material, (0.5, 0.5, 0.5), geometry, limits, settings.model)
    end = np.asarray(traj.end)
    start = np.asarray(traj.start if start is None else start, dtype=np.float64).reshape(3)
    chain = Chain.from_section(section.s, section.area, section.inertia, section.width,
                               settings.links)
    # B(t) is linear in cp, so over the box its extremes are those of the two box faces; the
    # extreme lies off t = 1/2 (e.g. 1.232 at t = 0.70 for cp = 1.5), so take a dense t grid.
    lo, hi = cp_box[2]
    b = bezier_profiles(np.linspace(0.0, 1.0, 2001),
                        np.array([[0.0, 0.0, lo], [0.0, 0.0, hi]]))[..., 2]
    reach = start[2] + np.concatenate([[0.0, 1.0], b.ravel()]) * (end[2] - start[2])
    p_lo, p_hi = float(np.min(reach)), float(np.max(reach))
    if p_hi - p_lo < 1e-6:
        p_lo, p_hi = p_lo - 1e-3, p_hi + 1e-3
    pitches = np.linspace(p_lo, p_hi, settings.pitch_table)
    model = traj.beam_model or settings.model
    angles = np.array([_angles(chain, solve_beam(section, material, float(p), model=model))
                       for p in pitches])
    return PreparedObject(object_id, chain, start, end, pitches, angles,
                          np.asarray(features if features is not None else [], dtype=np.float64),
                          model, geometry, settings)


def _angles(chain: Chain, solution: Any) -> np.ndarray:
    return body_angles(chain, solution.s, solution.x, solution.z)


def _judge(distances: np.ndarray, tip_x: np.ndarray, target_x: float
           ) -> Tuple[np.ndarray, np.ndarray]:
    """Reduce per-pose distances (k, n) and tip x (k, n) to success and clearance (k,)."""
    at_depth = tip_x >= target_x
    reached = np.any(at_depth, axis=1)
    first = np.where(reached, np.argmax(at_depth, axis=1), tip_x.shape[1] - 1)
    upto = np.arange(tip_x.shape[1])[None, :] <= first[:, None]
    min_d = np.min(np.where(upto, distances, np.inf), axis=1)
    final_tip = tip_x[np.arange(tip_x.shape[0]), first]
    return outcome(min_d, final_tip, target_x)


def evaluate_fast(obj: PreparedObject, cps: Any, chunk: int = 256
                  ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Judge control points with the vectorised path.

    :param obj: the prepared object.
    :param cps: (k, 3) float, normalised control points.
    :param chunk: control points per numpy batch (bounds the memory).
    :return: ``success`` (k,) bool and ``clearance`` (k,) float [m], 0 on contact, at most
        ``settings.clearance_cap``.
    """
    cps = np.asarray(cps, dtype=np.float64).reshape(-1, 3)
    rim = Rim.from_geometry(obj.geometry)
    chain = obj.chain
    success = np.zeros(len(cps), dtype=bool)
    clearance = np.zeros(len(cps))
    for lo in range(0, len(cps), chunk):
        part = cps[lo:lo + chunk]
        poses = poses_for(obj, part)
        k, n = poses.shape[:2]
        flat = poses.reshape(-1, 3)
        centres, directions, tip = place(chain, flat, obj.angles_at(flat[:, 2]))
        tip_x = tip[:, 0].reshape(k, n)
        # poses after the one that brings the tip to depth are not judged
        at_depth = tip_x >= obj.target_x
        first = np.where(np.any(at_depth, axis=1), np.argmax(at_depth, axis=1), n - 1)
        active = (np.arange(n)[None, :] <= first[:, None]).reshape(-1)
        dist = chain_distance(rim, centres, directions, chain.body_length, chain.thickness,
                              chain.width, obj.settings.clearance_cap, active)
        s, c = _judge(dist.reshape(k, n), tip_x, obj.target_x)
        success[lo:lo + chunk], clearance[lo:lo + chunk] = s, c
    return success, clearance


def evaluate_pybullet(obj: PreparedObject, cps: Any, world: Any = None
                      ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Judge control points with pybullet (the reference path; same poses, same rules).

    ``world``: a :class:`pegflex_sim.world.World` to reuse (its chain is replaced), or None.
    """
    from pegflex_sim.world import World
    cps = np.asarray(cps, dtype=np.float64).reshape(-1, 3)
    own = world is None
    world = world or World(obj.geometry)
    try:
        world.set_chain(obj.chain)
        cap = obj.settings.clearance_cap
        success = np.zeros(len(cps), dtype=bool)
        clearance = np.zeros(len(cps))
        for i, cp in enumerate(cps):
            poses = poses_for(obj, cp[None, :])[0]
            angles = obj.angles_at(poses[:, 2])
            _, _, tips = place(obj.chain, poses, angles)
            judge = Judge(obj.target_x)
            for j, pose in enumerate(poses):
                world.set_chain_pose(pose, angles[j])
                if not judge.add(world.distance(cap), tips[j, 0]):
                    break  # judged: contact, or the tip at depth
            success[i], clearance[i] = judge.verdict()
        return success, clearance
    finally:
        if own:
            world.close()
