# SPDX-License-Identifier: Apache-2.0
"""Dynamic mode: the spring chain's static sag against pegflex_model, and the driven clamp."""

import math

import numpy as np
from pegflex_common.cell_geometry import load
from pegflex_executor.trajectory import time_parametrise, TrajectoryLimits
from pegflex_lab.standin import follow
from pegflex_model.beam import solve_beam
from pegflex_sim import objects
from pegflex_sim.chain import Chain, joint_inertia
from pegflex_sim.world import World
import pytest


@pytest.mark.parametrize('driven', [False, True])
@pytest.mark.parametrize('name', ['strip_40', 'strip_60', 'strip_80'])
def test_dynamic_chain_sags_like_the_beam_model(name, driven):
    obj = objects.resolve(name)
    section = objects.model(obj).section
    # the chain is geometrically exact (large rotations): compare with the elastica
    reference = solve_beam(section, obj.material, pitch=0.0, model='elastica')
    chain = Chain.from_section(section.s, section.area, section.inertia, section.width, 10)
    tip = _settled_tip(chain, obj.material, np.interp(chain.joint_s, section.s, section.inertia),
                       [0.2, 0.35, 0.0], driven=driven)
    assert 0.35 - tip[1] == pytest.approx(reference.tip_deflection, rel=0.05)


def _settled_tip(chain, material, inertia, pose, **options):
    """Return the tip (x, z) of the chain hung straight at ``pose`` and settled for 2 s."""
    world = World(load())
    try:
        world.set_chain(chain, material.density, material.youngs_modulus, inertia, **options)
        world.set_chain_pose(pose, np.zeros(chain.links + 1))
        world.settle(2.0)
        return world.tip()
    finally:
        world.close()


def test_dynamic_chain_pitched_tip_matches_the_beam_model():
    obj = objects.resolve('strip_80')
    section = objects.model(obj).section
    pitch = 0.4
    reference = solve_beam(section, obj.material, pitch=pitch, model='elastica')
    chain = Chain.from_section(section.s, section.area, section.inertia, section.width, 10)
    dx, dz = _settled_tip(chain, obj.material,
                          np.interp(chain.joint_s, section.s, section.inertia),
                          [0.2, 0.35, pitch]) - np.array([0.2, 0.35])
    c, s = np.cos(pitch), np.sin(pitch)
    tip_gripper = np.array([c * dx + s * dz, -s * dx + c * dz])  # back into frame gripper
    assert -tip_gripper[1] == pytest.approx(reference.tip_deflection, rel=0.05)
    assert tip_gripper[0] == pytest.approx(reference.x[-1], rel=0.01)


@pytest.mark.parametrize('name', ['notched_60.stl', 'strip_80_notched'])
def test_dynamic_chain_with_a_notch_sags_like_the_beam_model(name):
    # 6 links, the notch inside one segment: its joint's spring carries the segment's harmonic
    # mean of I (the joint's own I(s_j) is 28 % off for notched_60)
    from pegflex_lab.paper_report import mesh_files
    if name.endswith('.stl'):
        name = next(path for path in mesh_files() if path.endswith(name))
    obj = objects.resolve(name)
    section = objects.model(obj).section
    reference = solve_beam(section, obj.material, pitch=0.0, model='elastica')
    chain = Chain.from_section(section.s, section.area, section.inertia, section.width, 6)
    tip = _settled_tip(chain, obj.material, joint_inertia(chain, section.s, section.inertia),
                       [0.2, 0.35, 0.0], exact=False, driven=True)
    sag = 0.35 - tip[1]
    assert sag == pytest.approx(reference.tip_deflection, rel=0.05)


# a straight move of the clamp 100 mm along x and 20 mm down, pitch kept: the static shape in
# the clamp's frame never changes, so whatever the tip does there is the motion's load
START, END = np.array([0.2, 0.35, 0.0]), np.array([0.3, 0.33, 0.0])
FAST = TrajectoryLimits(max_linear_speed=1.0, max_angular_speed=10.0,
                        max_linear_acceleration=20.0, max_angular_acceleration=200.0)


def _carry(limits, driven, pitch=0.0):
    """Move strip_80 (6 links) along a plan; return (tip excursion, root error, pitch error)."""
    obj = objects.resolve('strip_80')
    section = objects.model(obj).section
    chain = Chain.from_section(section.s, section.area, section.inertia, section.width, 6)
    end = END + np.array([0.0, 0.0, pitch])
    plan = time_parametrise(START, end, (0.5, 0.5, 0.5), limits)
    world = World(load())

    def tip_in_clamp_frame():
        x, z, p = world.root()
        dx, dz = world.tip() - np.array([x, z])
        return np.array([math.cos(p) * dx + math.sin(p) * dz,
                         -math.sin(p) * dx + math.cos(p) * dz])

    try:
        world.set_chain(chain, obj.material.density, obj.material.youngs_modulus,
                        np.interp(chain.joint_s, section.s, section.inertia), exact=False,
                        driven=driven)
        world.set_chain_pose(START, np.zeros(chain.links + 1))
        world.settle(2.0)
        rest = tip_in_clamp_frame()
        excursion, root_error, pitch_error = 0.0, 0.0, 0.0
        if driven:
            for i in follow(world, plan.times, plan.poses, plan.velocities):
                excursion = max(excursion, float(np.linalg.norm(tip_in_clamp_frame() - rest)))
                root = world.root()
                root_error = max(root_error, float(np.hypot(*(root[:2] - plan.poses[i][:2]))))
                pitch_error = max(pitch_error, abs(float(root[2] - plan.poses[i][2])))
        else:  # the clamp set pose by pose: teleported with the chain, nothing loads it
            for i, pose in enumerate(plan.poses):
                world.set_chain_pose(pose, None)
                if i:
                    world.step_dynamic(int(math.ceil((plan.times[i] - plan.times[i - 1]) /
                                                     world.step)))
                excursion = max(excursion, float(np.linalg.norm(tip_in_clamp_frame() - rest)))
        return excursion, root_error, pitch_error
    finally:
        world.close()


def test_driven_clamp_accelerations_load_the_chain():
    # 20 m/s^2 at the clamp (twice gravity) swings the 80 mm strip's tip by millimetres; the
    # default limits (0.25 m/s^2) barely move it; a teleported clamp never loads the chain
    fast, _, _ = _carry(FAST, driven=True)
    slow, _, _ = _carry(TrajectoryLimits(), driven=True)
    teleported, _, _ = _carry(FAST, driven=False)
    assert fast > 1e-3
    assert fast > 10.0 * slow
    assert teleported < 0.1 * fast


def test_driven_clamp_holds_the_root_on_the_plan():
    # the constraint keeps the clamp within 0.1 mm and 1 mrad of the default-limits plan,
    # pitch turning by 0.2 rad on the way
    _, root_error, pitch_error = _carry(TrajectoryLimits(), driven=True, pitch=0.2)
    assert root_error < 1e-4
    assert pitch_error < 1e-3


def test_drive_needs_a_driven_chain():
    obj = objects.resolve('strip_40')
    section = objects.model(obj).section
    world = World(load())
    try:
        world.set_chain(Chain.from_section(section.s, section.area, section.inertia,
                                           section.width, 4))
        with pytest.raises(ValueError, match='driven=True'):
            world.drive([0.2, 0.35, 0.0])
    finally:
        world.close()
