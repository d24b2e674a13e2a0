# SPDX-License-Identifier: Apache-2.0
"""Mesh geometry: I = b h^3 / 12 from boxes, varying sections, pose invariance, bad meshes."""

import numpy as np
from pegflex_model.catalogue import CATALOGUE, make_strip_mesh
from pegflex_model.features import feature_vector
from pegflex_model.geometry import analyse_mesh, GraspError, MeshError
from pegflex_model.pipeline import model_mesh
import pytest
import trimesh


@pytest.mark.parametrize('dims', [(0.08, 0.015, 0.002), (0.05, 0.01, 0.004),
                                  (0.12, 0.03, 0.001)])
@pytest.mark.parametrize('max_edge', [0.0, 0.003])
def test_box_meshes_give_b_h3_over_12(dims, max_edge):
    length, b, h = dims
    mesh = make_strip_mesh(length, b, h, max_edge)
    geometry = analyse_mesh(mesh.vertices, mesh.faces, 0.005)
    assert geometry.length == pytest.approx(length)
    assert geometry.width == pytest.approx(b)
    assert geometry.thickness == pytest.approx(h)
    assert geometry.free_length == pytest.approx(length - 0.005)
    assert np.allclose(geometry.section.area, b * h, rtol=1e-9)
    assert np.allclose(geometry.section.inertia, b * h ** 3 / 12, rtol=1e-9)
    assert geometry.slenderness == pytest.approx((length - 0.005) / (h / np.sqrt(12)))
    assert np.allclose(geometry.bottom_points[:, 2], -h / 2, atol=1e-12)


def test_varying_sections_are_sliced():
    tapered = analyse_mesh(CATALOGUE['strip_80_tapered'].mesh.vertices,
                           CATALOGUE['strip_80_tapered'].mesh.faces, 0.0)
    b = 0.020 - 0.010 * tapered.section.s / 0.08          # wide end is grasped (heavier)
    assert np.allclose(tapered.section.area, b * 0.002, rtol=1e-3)
    notched = analyse_mesh(CATALOGUE['strip_80_notched'].mesh.vertices,
                           CATALOGUE['strip_80_notched'].mesh.faces, 0.0)
    s, area, inertia = notched.section.s, notched.section.area, notched.section.inertia
    inside = (s > 0.046) & (s < 0.054)                     # notch 45-55 mm from the grasp
    assert np.allclose(area[inside], 0.015 * 0.001)
    assert np.allclose(inertia[inside], 0.015 * 0.001 ** 3 / 12)
    assert np.allclose(area[s < 0.02], 0.015 * 0.002)
    holed = analyse_mesh(CATALOGUE['strip_80_holed'].mesh.vertices,
                         CATALOGUE['strip_80_holed'].mesh.faces, 0.0)
    s, area = holed.section.s, holed.section.area
    assert np.allclose(area[(s > 0.041) & (s < 0.059)], (0.015 - 0.006) * 0.002)
    assert np.allclose(area[(s < 0.039) | (s > 0.061)], 0.015 * 0.002)


@pytest.mark.parametrize('name', ['strip_80', 'strip_80_tapered', 'strip_80_notched',
                                  'strip_80_holed'])
def test_model_is_invariant_to_mesh_pose(name):
    obj = CATALOGUE[name]
    base = model_mesh(obj.mesh.vertices, obj.mesh.faces, obj.material, obj.grasp_depth)
    rng = np.random.default_rng(3)
    for _ in range(3):
        transform = trimesh.transformations.random_rotation_matrix(rng.random(3))
        transform[:3, 3] = rng.normal(size=3)
        moved = trimesh.transform_points(obj.mesh.vertices, transform)
        other = model_mesh(moved, obj.mesh.faces, obj.material, obj.grasp_depth)
        assert other.solution.tip_deflection == pytest.approx(base.solution.tip_deflection,
                                                              rel=1e-7)
        assert np.allclose(other.section.inertia, base.section.inertia, rtol=1e-7)
        assert np.allclose(feature_vector(other), feature_vector(base), rtol=1e-6, atol=1e-12)
        if name != 'strip_80':   # symmetric: either end is the grasped one
            # the gripper origin maps back onto the same material point
            assert np.allclose(trimesh.transform_points([base.geometry.origin], transform),
                               other.geometry.origin, atol=1e-9)


def test_inverted_winding_gives_the_same_model():
    obj = CATALOGUE['strip_80_notched']
    base = model_mesh(obj.mesh.vertices, obj.mesh.faces, obj.material, obj.grasp_depth)
    flipped = model_mesh(obj.mesh.vertices, obj.mesh.faces[:, ::-1], obj.material,
                         obj.grasp_depth)
    assert flipped.solution.tip_deflection == pytest.approx(base.solution.tip_deflection)


def test_bad_meshes_are_refused_with_a_reason():
    box = make_strip_mesh(0.08, 0.015, 0.002)
    v, f = np.array(box.vertices), np.array(box.faces)
    with pytest.raises(MeshError, match='empty'):
        analyse_mesh(np.zeros((0, 3)), np.zeros((0, 3), int), 0.005)
    nan = v.copy()
    nan[2, 1] = np.nan
    with pytest.raises(MeshError, match='NaN or inf'):
        analyse_mesh(nan, f, 0.005)
    inf = v.copy()
    inf[0, 0] = np.inf
    with pytest.raises(MeshError, match='NaN or inf'):
        analyse_mesh(inf, f, 0.005)
    flat = v.copy()
    flat[:, 2] = 0.0
    with pytest.raises(MeshError, match='zero thickness|degenerate'):
        analyse_mesh(flat, f, 0.005)
    degenerate = f.copy()
    degenerate[0] = (0, 0, 1)
    with pytest.raises(MeshError, match='degenerate'):
        analyse_mesh(v, degenerate, 0.005)
    with pytest.raises(MeshError, match=r'indices must lie'):
        analyse_mesh(v, f + 100, 0.005)
    for depth in (0.08, 0.1, -0.001):
        with pytest.raises(GraspError, match='grasp_depth'):
            analyse_mesh(v, f, depth)


def _notched_near_min_x():
    """Return a 70 mm strip, half its thickness cut away 8-20 mm from its min-x end."""
    from pegflex_model.catalogue import make_notched_mesh
    return make_notched_mesh(0.07, 0.015, 0.002, 0.008, 0.012, 0.001)


def test_the_grasped_end_is_an_input_and_changes_the_model():
    mesh = _notched_near_min_x()
    v, f = mesh.vertices, mesh.faces
    material = CATALOGUE['strip_70'].material
    held_at_notch = model_mesh(v, f, material, 0.0068, grasp_end='min_x')
    held_far = model_mesh(v, f, material, 0.0068, grasp_end='max_x')
    heavier = model_mesh(v, f, material, 0.0068)  # the notched half is the lighter one
    assert heavier.solution.tip_deflection == held_far.solution.tip_deflection
    # held as meant, the weak section sits near the clamp, where the moment is largest
    assert held_at_notch.solution.tip_deflection > 2.0 * held_far.solution.tip_deflection
    assert held_at_notch.geometry.grasp_end == 'min_x'
    assert np.min(held_at_notch.section.inertia[:10]) < np.min(held_far.section.inertia[:10])
    near = model_mesh(v, f, material, 0.0068, grasp_end='point',
                      grasp_point=np.array([-0.01, 0.0, 0.0]))
    assert near.solution.tip_deflection == held_at_notch.solution.tip_deflection
    # x of frame gripper runs from the held end: the clamp line is grasp_depth in from min x
    local = held_at_notch.geometry.to_gripper(v)
    assert local[:, 0].min() == pytest.approx(-0.0068) and \
        local[:, 0].max() == pytest.approx(0.07 - 0.0068)
    for v_moved in (v + [0.3, -0.2, 0.1], v @ trimesh.transformations.rotation_matrix(
            0.4, [0, 0, 1])[:3, :3].T):  # the same end, wherever the mesh lies
        moved = model_mesh(v_moved, f, material, 0.0068, grasp_end='min_x')
        assert moved.solution.tip_deflection == pytest.approx(
            held_at_notch.solution.tip_deflection, rel=1e-9)


def test_a_grasped_end_the_mesh_cannot_say_is_refused():
    mesh = _notched_near_min_x()
    material = CATALOGUE['strip_70'].material
    upright = mesh.vertices @ trimesh.transformations.rotation_matrix(
        np.pi / 2, [0, 0, 1])[:3, :3].T  # the length along the mesh's y
    with pytest.raises(GraspError, match='deg off it; use grasp_end point'):
        model_mesh(upright, mesh.faces, material, 0.0068, grasp_end='min_x')
    with pytest.raises(GraspError, match='grasp_end must be one of heavier, min_x'):
        model_mesh(mesh.vertices, mesh.faces, material, 0.0068, grasp_end='tip')
    with pytest.raises(GraspError, match='needs a finite grasp_point'):
        model_mesh(mesh.vertices, mesh.faces, material, 0.0068, grasp_end='point')
