# SPDX-License-Identifier: Apache-2.0
"""The box chain: discretisation, placement, and agreement with the pybullet chain."""

import math

import numpy as np
from pegflex_common.cell_geometry import CellGeometry
from pegflex_model.beam import solve_beam
from pegflex_model.material import Material
from pegflex_model.section import Section
from pegflex_sim.chain import (body_angles, Chain, joint_angles, joint_inertia, place,
                               section_extents)
from pegflex_sim.world import World
import pytest


def test_chain_bodies_cover_the_free_length_with_midpoint_joints():
    chain = Chain.uniform(0.074, 0.015, 0.002, links=10)
    assert chain.body_length.sum() == pytest.approx(0.074)
    assert chain.body_length[0] == pytest.approx(0.0037)
    assert chain.body_length[-1] == pytest.approx(0.0037)
    np.testing.assert_allclose(chain.joint_s, (np.arange(10) + 0.5) * 0.0074)
    np.testing.assert_allclose(chain.body_start[1:], chain.joint_s)


def test_chain_rejects_bad_input():
    with pytest.raises(ValueError, match='free_length'):
        Chain.uniform(float('nan'), 0.015, 0.002)
    with pytest.raises(ValueError, match='links'):
        Chain.uniform(0.05, 0.015, 0.002, links=0)
    with pytest.raises(ValueError, match='thickness'):
        Chain.uniform(0.05, 0.015, -0.002)


def test_from_section_recovers_the_rectangle():
    section = Section.uniform(0.06, 0.015, 0.002)
    chain = Chain.from_section(section.s, section.area, section.inertia, 0.015, links=8)
    np.testing.assert_allclose(chain.thickness, 0.002)
    np.testing.assert_allclose(chain.width, 0.015)


def test_chain_follows_the_beam_centreline_and_pitch():
    section = Section.uniform(0.074, 0.015, 0.002)
    material = Material(density=1150.0, youngs_modulus=3.6e6)
    sol = solve_beam(section, material, pitch=0.0, model='elastica')
    chain = Chain.uniform(section.free_length, 0.015, 0.002, links=40)
    angles = body_angles(chain, sol.s, sol.x, sol.z)
    assert angles[0] == 0.0 and np.all(np.diff(angles) <= 1e-12)  # bends monotonically down
    _, _, tip = place(chain, [0.0, 0.0, 0.0], angles)
    assert tip[0, 0] == pytest.approx(sol.x[-1], abs=2e-4)
    assert tip[0, 1] == pytest.approx(sol.z[-1], abs=2e-4)
    # a pitch rotates the whole chain about the clamp (about -y: > 0 raises the tip)
    _, _, straight = place(chain, [0.1, 0.2, 0.3], np.zeros(41))
    assert straight[0] == pytest.approx([0.1 + 0.074 * math.cos(0.3), 0.2 + 0.074 * math.sin(0.3)])


def test_placement_matches_the_pybullet_chain():
    chain = Chain.uniform(0.06, 0.015, 0.002, links=12)
    rng = np.random.default_rng(3)
    world = World(CellGeometry())
    try:
        world.set_chain(chain)
        for _ in range(5):
            pose = [rng.uniform(0.3, 0.5), rng.uniform(0.2, 0.4), rng.uniform(-0.5, 0.5)]
            angles = np.concatenate([[0.0], np.cumsum(rng.uniform(-0.2, 0.2, 12))])
            world.set_chain_pose(pose, angles)
            np.testing.assert_allclose(world.joint_positions(), joint_angles(angles), atol=1e-12)
            _, _, tip = place(chain, pose, angles)
            np.testing.assert_allclose(world.tip(), tip[0], atol=1e-7)
    finally:
        world.close()


def test_pitch_table_matches_the_beam_at_any_pitch():
    from pegflex_common.cell_geometry import load
    from pegflex_sim import objects
    from pegflex_sim.evaluate import prepare
    obj = objects.resolve('strip_80')
    d = objects.model(obj)
    prepared = prepare('strip_80', d.section, obj.material, load())
    rng = np.random.default_rng(5)
    for pitch in rng.uniform(prepared.pitches[0], prepared.pitches[-1], 5):
        sol = solve_beam(d.section, obj.material, pitch=pitch, model=prepared.beam_model)
        exact = body_angles(prepared.chain, sol.s, sol.x, sol.z)
        np.testing.assert_allclose(prepared.angles_at(np.array([pitch]))[0], exact, atol=2e-3)


def test_joint_inertia_is_the_harmonic_mean_over_each_segment():
    chain = Chain.uniform(0.06, 0.02, 0.002, 6)
    s = np.linspace(0.0, 0.06, 601)
    inertia = np.full(s.shape, 2e-12)
    assert np.allclose(joint_inertia(chain, s, inertia), 2e-12)
    # a notch (I / 4) over the first half of segment 2 ([20, 25] mm of [20, 30] mm): the
    # segment's compliance is 1/2 + 4/2 = 2.5 times the plain one, the others keep theirs
    inertia[(s >= 0.02) & (s <= 0.025)] = 0.5e-12
    lumped = joint_inertia(chain, s, inertia, samples=400)
    assert lumped[2] == pytest.approx(2e-12 / 2.5, rel=0.02)
    assert np.allclose(np.delete(lumped, 2), 2e-12, rtol=0.02)
    with pytest.raises(ValueError, match='inertia > 0'):
        joint_inertia(chain, s, -inertia)


def test_from_extents_takes_a_round_section_as_thick_as_it_is():
    import trimesh
    radius, length = 0.0015, 0.06
    cable = trimesh.creation.cylinder(radius=radius, height=length, sections=128)
    cable.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    cable.apply_translation([0.5 * length, 0.0, 0.0])  # x from 0 to the length
    stations = np.linspace(0.001, length - 0.001, 41)
    width, thickness = section_extents(cable.vertices, cable.faces, stations)
    assert np.allclose(width, 2 * radius, rtol=1e-3)
    assert np.allclose(thickness, 2 * radius, rtol=1e-3)
    chain = Chain.from_extents(length - 0.001, stations, width, thickness, links=8)
    assert np.allclose(chain.thickness, 2 * radius, rtol=1e-3)
    # the rectangle of the same A and I is sqrt(3) r thick: 13 % thinner
    area, inertia = np.pi * radius ** 2, np.pi * radius ** 4 / 4
    rect = Chain.from_section(stations, np.full(41, area), np.full(41, inertia), 0.003, 8)
    assert rect.thickness[0] == pytest.approx(np.sqrt(3) * radius)
