# SPDX-License-Identifier: Apache-2.0
"""
The pybullet cell: the plate with its hole and the flexible object as a box chain (ROS-free).

One :class:`World` owns one pybullet client (DIRECT, headless, unless ``gui=True``). The plate
comes from the one cell geometry (``pegflex_common.cell_geometry``); the chain from
:class:`pegflex_sim.chain.Chain`. Two modes:

- kinematic: the chain's joints are set to the angles of the beam model for the current pitch
  (the paper's simulator); nothing is integrated.
- dynamic: each joint is a rotational spring ``k = E I(s_j) / l`` with damping
  ``c = damping_ratio * 2 * sqrt(k * J)`` (J the rotational inertia about the joint of
  the joint's own link), integrated by pybullet under gravity with a time step small enough
  for the stiffest spring (``STABILITY / omega``), plus mass-proportional damping
  ``-beta M(q) dq`` (beta = 2 damping_ratio omega_1 of the first cantilever mode) that settles
  the slow bending modes, so the chain sags by itself
  and bends on contact. The base (the clamp) is either set pose by pose (``driven=False``: a
  fixed base teleported, its accelerations never load the chain) or *driven*
  (``driven=True``): the root stub is a floating base with its own mass, held by a fixed
  constraint (``CLAMP_FORCE``) whose pivot and orientation follow the commanded pose every
  time step (:meth:`World.step_dynamic` ``drive``), so the clamp's accelerations load the
  chain as a gripper's do.

The plate's collision margins are 0; the chain's bodies are convex hulls of their boxes whose
pybullet margin (fixed at 1 mm on multibody links) is added back, so distances are those of
the exact boxes (a box shape would instead round its corners by the margin).
"""

from typing import Any, Optional, Sequence

import numpy as np
from pegflex_common.cell_geometry import pitch_quaternion
from pegflex_model.constants import GRAVITY  # [m/s^2], one value for model and sim

from pegflex_sim.chain import Chain, joint_angles
from pegflex_sim.clearance import TOLERANCES

#: omega * dt of the stiffest link spring in dynamic mode (explicit integration is stable < 2)
STABILITY = 0.2
#: steps between updates of the chain's mass matrix (mass-proportional damping)
MASS_MATRIX_EVERY = 10
#: [N] the largest force (and, in pybullet's units, torque) the driven clamp's constraint
#: applies: far above an object's weight and inertial loads, so the root follows the command
CLAMP_FORCE = 1000.0


class World:
    """A pybullet client with the plate and (after :meth:`set_chain`) the object chain."""

    def __init__(self, geometry: Any, gui: bool = False, time_step: float = 1e-4) -> None:
        import pybullet as p
        self._p = p
        self.geometry = geometry
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        self.time_step = float(time_step)
        p.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=self.client)
        p.setTimeStep(self.time_step, physicsClientId=self.client)
        self.plate = self._make_plate()
        self.chain: Optional[Chain] = None
        self.chain_body: Optional[int] = None
        self.stiffness = np.zeros(0)
        self.damping = np.zeros(0)
        self.step = self.time_step
        self.mass_damping = 0.0
        self.y = float(geometry.hole_y)
        self.clamp: Optional[int] = None

    def close(self) -> None:
        """Disconnect the pybullet client."""
        if self.client is not None:
            self._p.disconnect(physicsClientId=self.client)
            self.client = None

    def _make_plate(self) -> list:
        p, g = self._p, self.geometry
        t = g.plate_thickness
        x = g.hole_x + 0.5 * t
        lip = 0.5 * (g.plate_height - g.hole_height)
        side = 0.5 * (g.plate_width - g.hole_width)
        half, pos = [], []
        for sign in (1.0, -1.0):  # upper and lower lips, over the plate's whole width
            half.append([0.5 * t, 0.5 * g.plate_width, 0.5 * lip])
            pos.append([x, g.hole_y, g.hole_z + sign * 0.5 * (g.hole_height + lip)])
        for sign in (1.0, -1.0):  # side parts beside the opening
            half.append([0.5 * t, 0.5 * side, 0.5 * g.hole_height])
            pos.append([x, g.hole_y + sign * 0.5 * (g.hole_width + side), g.hole_z])
        bodies = []
        for h, c in zip(half, pos):  # separate bodies: pybullet reports one point per pair
            shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=h,
                                           physicsClientId=self.client)
            visual = p.createVisualShape(p.GEOM_BOX, halfExtents=h,
                                         rgbaColor=[0.6, 0.6, 0.65, 1.0],
                                         physicsClientId=self.client)
            body = p.createMultiBody(0.0, shape, visual, c, physicsClientId=self.client)
            p.changeDynamics(body, -1, collisionMargin=0.0, physicsClientId=self.client)
            bodies.append(body)
        return bodies

    def set_chain(self, chain: Chain, density: float = 1150.0, youngs_modulus: float = 3.6e6,
                  inertia: Optional[Sequence[float]] = None, damping_ratio: float = 0.7,
                  exact: bool = True, driven: bool = False) -> int:
        """
        Replace the object chain; return its pybullet body id.

        :param chain: the box chain.
        :param density: [kg/m^3].
        :param youngs_modulus: [Pa].
        :param inertia: (links,) float, [m^4], I at each joint (default: b h^3 / 12 of the
            bodies after each joint).
        :param damping_ratio: [-], of each joint against its own link and of the first bending
            mode (mass-proportional part).
        :param exact: bodies as convex hulls whose margin :meth:`distance` adds back (exact
            distances, but contacts act 1 mm early: for kinematic use); False: box shapes,
            whose margin lies inside (exact faces, corners rounded by 1 mm: for dynamic use,
            distances at corners read up to 0.4 mm large).
        :param driven: the root stub is a floating base (its own mass) held at the commanded
            pose by a fixed constraint (dynamic mode, :meth:`step_dynamic` ``drive``); False:
            a fixed base that :meth:`set_chain_pose` teleports.
        """
        p = self._p
        if self.clamp is not None:
            p.removeConstraint(self.clamp, physicsClientId=self.client)
            self.clamp = None
        if self.chain_body is not None:
            p.removeBody(self.chain_body, physicsClientId=self.client)
        lengths = chain.body_length
        shapes, visuals, masses = [], [], []
        for i in range(chain.links + 1):
            half = [0.5 * lengths[i], 0.5 * chain.width[i], 0.5 * chain.thickness[i]]
            frame = [0.5 * lengths[i], 0.0, 0.0]
            if exact:
                corners = [[x, y, z] for x in (0.0, lengths[i]) for y in (-half[1], half[1])
                           for z in (-half[2], half[2])]
                shapes.append(p.createCollisionShape(p.GEOM_MESH, vertices=corners,
                                                     physicsClientId=self.client))
            else:
                shapes.append(p.createCollisionShape(p.GEOM_BOX, halfExtents=half,
                                                     collisionFramePosition=frame,
                                                     physicsClientId=self.client))
            visuals.append(p.createVisualShape(p.GEOM_BOX, halfExtents=half,
                                               visualFramePosition=frame,
                                               rgbaColor=[0.9, 0.3, 0.2, 1.0],
                                               physicsClientId=self.client))
            masses.append(density * lengths[i] * chain.width[i] * chain.thickness[i])
        n = chain.links
        body = p.createMultiBody(
            masses[0] if driven else 0.0, shapes[0], visuals[0], [0.0, self.y, 0.0],
            linkMasses=masses[1:], linkCollisionShapeIndices=shapes[1:],
            linkVisualShapeIndices=visuals[1:],
            linkPositions=[[lengths[i], 0.0, 0.0] for i in range(n)],
            linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
            linkInertialFramePositions=[[0.5 * lengths[i + 1], 0.0, 0.0] for i in range(n)],
            linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
            linkParentIndices=list(range(n)), linkJointTypes=[p.JOINT_REVOLUTE] * n,
            linkJointAxis=[[0.0, -1.0, 0.0]] * n, physicsClientId=self.client)
        for link in range(-1, n):
            p.changeDynamics(body, link, collisionMargin=0.0, linearDamping=0.0,
                             angularDamping=0.0, jointDamping=0.0, physicsClientId=self.client)
        self._margin = self._calibrate_margins(body, chain)
        p.setJointMotorControlArray(body, list(range(n)), p.VELOCITY_CONTROL,
                                    forces=[0.0] * n, physicsClientId=self.client)
        if inertia is None:
            inertia = (chain.width * chain.thickness ** 3 / 12.0)[1:]
        self.stiffness = youngs_modulus * np.asarray(inertia, dtype=np.float64) / chain.segment
        # explicit springs and dampers: damp each joint against the inertia of its own link
        # about the joint (the fastest local mode), and keep the step well inside stability
        mass = np.asarray(masses)
        own = mass[1:] * lengths[1:] ** 2 / 3.0
        self.damping = damping_ratio * 2.0 * np.sqrt(self.stiffness * own)
        omega = float(np.max(np.sqrt(self.stiffness / own)))
        self.step = min(self.time_step, STABILITY / omega)
        # mass-proportional (Rayleigh) damping for the slow bending modes: damping_ratio of the
        # first cantilever mode, omega_1 = 1.875^2 sqrt(E I / (rho A L^4)) at the clamp
        ei = youngs_modulus * float(inertia[0])
        rho_a = density * float(chain.width[0] * chain.thickness[0])
        omega_1 = 1.875 ** 2 * np.sqrt(ei / (rho_a * chain.free_length ** 4))
        self.mass_damping = min(2.0 * damping_ratio * omega_1, 0.5 / self.step)
        p.setTimeStep(self.step, physicsClientId=self.client)
        self.chain, self.chain_body = chain, body
        if driven:  # the clamp line (the base frame's origin) pinned to the commanded pose
            self.clamp = p.createConstraint(body, -1, -1, -1, p.JOINT_FIXED, [0.0, 0.0, 0.0],
                                            [0.0, 0.0, 0.0], [0.0, self.y, 0.0],
                                            physicsClientId=self.client)
            self.drive([0.0, 0.0, 0.0])
        return body

    def _calibrate_margins(self, body: int, chain: Chain) -> dict:
        """
        Measure the collision margin pybullet applies to each chain body.

        pybullet keeps a margin (1 mm) on multibody links whatever changeDynamics reports, and a
        convex hull is inflated by exactly its margin; a zero-margin probe slab at a known gap
        above the straight chain reveals it, and :meth:`distance` adds it back.
        """
        p = self._p
        gap = 0.01
        top = float(np.max(chain.thickness)) * 0.5
        probe_half = [chain.free_length + 0.1, 0.1, 0.01]
        probe = p.createMultiBody(
            0.0, p.createCollisionShape(p.GEOM_BOX, halfExtents=probe_half,
                                        physicsClientId=self.client),
            -1, [0.5 * chain.free_length, self.y, 10.0 + top + gap + probe_half[2]],
            physicsClientId=self.client)
        p.changeDynamics(probe, -1, collisionMargin=0.0, physicsClientId=self.client)
        p.resetBasePositionAndOrientation(body, [0.0, self.y, 10.0], [0.0, 0.0, 0.0, 1.0],
                                          physicsClientId=self.client)
        margins = {}
        for link in range(-1, chain.links):
            points = p.getClosestPoints(body, probe, 1.0, linkIndexA=link,
                                        physicsClientId=self.client)
            half = 0.5 * chain.thickness[link + 1]
            margins[link] = (gap + top - half) - min(pt[8] for pt in points)
        p.removeBody(probe, physicsClientId=self.client)
        return margins

    def set_chain_pose(self, pose: Sequence[float], angles: Optional[Sequence[float]] = None,
                       ) -> None:
        """
        Put the clamp at a gripper pose; in kinematic use also set the body angles.

        :param pose: (3,) float, (x [m], z [m], pitch [rad]), frame cell.
        :param angles: (links + 1,) float, [rad], absolute body angles in frame gripper, or None
            to keep the joints as they are (dynamic mode).
        """
        p = self._p
        x, z, pitch = (float(v) for v in pose)
        p.resetBasePositionAndOrientation(self.chain_body, [x, self.y, z],
                                          pitch_quaternion(pitch), physicsClientId=self.client)
        if self.clamp is not None:  # at rest at the new pose
            p.resetBaseVelocity(self.chain_body, [0.0] * 3, [0.0] * 3,
                                physicsClientId=self.client)
            self.drive(pose)
        if angles is not None:
            for j, q in enumerate(joint_angles(angles)):
                p.resetJointState(self.chain_body, j, float(q), 0.0, physicsClientId=self.client)

    def drive(self, pose: Sequence[float]) -> None:
        """
        Command the driven clamp to a gripper pose (the constraint pulls the root there).

        :param pose: (3,) float, (x [m], z [m], pitch [rad]), frame cell.
        """
        if self.clamp is None:
            raise ValueError('drive needs a chain set with driven=True')
        x, z, pitch = (float(v) for v in pose)
        self._p.changeConstraint(self.clamp, [x, self.y, z], pitch_quaternion(pitch),
                                 maxForce=CLAMP_FORCE, physicsClientId=self.client)

    def root(self) -> np.ndarray:
        """Return the clamp's actual pose (x [m], z [m], pitch [rad]), frame cell."""
        pos, orn = self._p.getBasePositionAndOrientation(self.chain_body,
                                                         physicsClientId=self.client)
        axis = np.array(self._p.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 0]
        return np.array([pos[0], pos[2], float(np.arctan2(axis[2], axis[0]))])

    def joint_positions(self) -> np.ndarray:
        """Return the chain's joint angles (links,) [rad]."""
        states = self._p.getJointStates(self.chain_body, list(range(self.chain.links)),
                                        physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def step_dynamic(self, steps: int = 1, drive: Optional[Any] = None) -> None:
        """
        Integrate the spring-damper chain for ``steps`` time steps (dynamic mode).

        :param drive: (steps, 3) float, the driven clamp's commanded pose (x [m], z [m],
            pitch [rad]) at the end of each step, or None to keep the command.
        """
        p = self._p
        n = self.chain.links
        joints = list(range(n))
        mass = None
        base = 6 if self.clamp is not None else 0  # a floating base's dofs lead M(q)
        if drive is not None:
            drive = np.asarray(drive, dtype=np.float64).reshape(-1, 3)
            if len(drive) != int(steps):
                raise ValueError(f'drive needs one pose per step ({int(steps)}), got '
                                 f'{len(drive)}')
        for k in range(int(steps)):
            if drive is not None:
                self.drive(drive[k])
            states = p.getJointStates(self.chain_body, joints, physicsClientId=self.client)
            q = np.array([s[0] for s in states])
            dq = np.array([s[1] for s in states])
            if k % MASS_MATRIX_EVERY == 0:  # M(q) changes slowly against the time step
                mass = np.asarray(p.calculateMassMatrix(self.chain_body, q.tolist(),
                                                        physicsClientId=self.client)
                                  )[base:, base:]
            torque = -self.stiffness * q - self.damping * dq - self.mass_damping * (mass @ dq)
            p.setJointMotorControlArray(self.chain_body, joints, p.TORQUE_CONTROL,
                                        forces=torque.tolist(), physicsClientId=self.client)
            p.stepSimulation(physicsClientId=self.client)

    def settle(self, seconds: float = 1.0, tolerance: float = 1e-7) -> float:
        """
        Integrate until the tip stops moving (or ``seconds`` pass); return the sim time [s].

        Settled: the tip moved less than ``tolerance`` [m] over the last 0.01 s.
        """
        steps = max(1, int(round(0.01 / self.step)))
        elapsed, last = 0.0, self.tip()
        while elapsed < seconds:
            self.step_dynamic(steps)
            elapsed += steps * self.step
            tip = self.tip()
            if float(np.hypot(*(tip - last))) < tolerance:
                break
            last = tip
        return elapsed

    def tip(self) -> np.ndarray:
        """Return the tip of the chain, (x, z) [m] in frame cell."""
        p = self._p
        state = p.getLinkState(self.chain_body, self.chain.links - 1,
                               computeForwardKinematics=True, physicsClientId=self.client)
        pos, orn = np.array(state[4]), state[5]
        axis = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 0]
        end = pos + self.chain.body_length[-1] * axis
        return np.array([end[0], end[2]])

    def distance(self, cap: float = TOLERANCES.clearance_cap) -> float:
        """Return the signed smallest distance [m] chain <-> plate (<= 0 on contact, <= cap)."""
        best = float(cap)
        for part in self.plate:
            for pt in self._p.getClosestPoints(self.chain_body, part, cap,
                                               physicsClientId=self.client):
                best = min(best, float(pt[8]) + self._margin[pt[3]])
        return best
