# SPDX-License-Identifier: Apache-2.0
"""Dynamic mode: the spring chain's static sag against pegflex_model."""

import numpy as np
from pegflex_executor.cell_geometry import load
from pegflex_model.beam import solve_beam
from pegflex_sim import objects
from pegflex_sim.chain import Chain
from pegflex_sim.world import World
import pytest


@pytest.mark.parametrize('name', ['strip_40', 'strip_60', 'strip_80'])
def test_dynamic_chain_sags_like_the_beam_model(name):
    obj = objects.resolve(name)
    section = objects.model(obj).section
    # the chain is geometrically exact (large rotations): compare with the elastica
    reference = solve_beam(section, obj.material, pitch=0.0, model='elastica')
    chain = Chain.from_section(section.s, section.area, section.inertia, section.width, 10)
    world = World(load())
    try:
        world.set_chain(chain, obj.material.density, obj.material.youngs_modulus,
                        np.interp(chain.joint_s, section.s, section.inertia))
        world.set_chain_pose([0.2, 0.35, 0.0], np.zeros(chain.links + 1))
        world.settle(2.0)
        sag = 0.35 - world.tip()[1]
    finally:
        world.close()
    assert sag == pytest.approx(reference.tip_deflection, rel=0.05)


def test_dynamic_chain_pitched_tip_matches_the_beam_model():
    obj = objects.resolve('strip_80')
    section = objects.model(obj).section
    pitch = 0.4
    reference = solve_beam(section, obj.material, pitch=pitch, model='elastica')
    chain = Chain.from_section(section.s, section.area, section.inertia, section.width, 10)
    world = World(load())
    try:
        world.set_chain(chain, obj.material.density, obj.material.youngs_modulus,
                        np.interp(chain.joint_s, section.s, section.inertia))
        world.set_chain_pose([0.2, 0.35, pitch], np.zeros(chain.links + 1))
        world.settle(2.0)
        dx, dz = world.tip() - np.array([0.2, 0.35])
    finally:
        world.close()
    c, s = np.cos(pitch), np.sin(pitch)
    tip_gripper = np.array([c * dx + s * dz, -s * dx + c * dz])  # back into frame gripper
    assert -tip_gripper[1] == pytest.approx(reference.tip_deflection, rel=0.05)
    assert tip_gripper[0] == pytest.approx(reference.x[-1], rel=0.01)
