# SPDX-License-Identifier: Apache-2.0
"""NURBS surfaces and features: shared basis, the similarity law, messages, validate."""

import json

import numpy as np
from pegflex_model.catalogue import CATALOGUE, make_strip_mesh
from pegflex_model.conversions import (deformation_to_msg, section_from_model_msg,
                                       surfaces_from_model_msg)
from pegflex_model.features import feature_vector, surface_features
from pegflex_model.material import Material
from pegflex_model.nurbs import bspline_basis, clamped_knots, grid_parameters
from pegflex_model.pipeline import model_mesh
from pegflex_model.validate import main as validate_main
import pytest
from scipy.interpolate import BSpline


def strip(scale, youngs):
    mesh = make_strip_mesh(0.08 * scale, 0.015 * scale, 0.002 * scale)
    return model_mesh(mesh.vertices, mesh.faces, Material(1150.0, youngs), 0.0068 * scale)


def test_similarity_law_gives_equal_features():
    # q L^3 / (E I) ~ scale / E and grasp_depth / L are kept equal
    a, b = strip(1.0, 3.6e6), strip(0.5, 1.8e6)
    assert a.geometry.length == pytest.approx(2 * b.geometry.length)
    fa, fb = feature_vector(a, 6, 3), feature_vector(b, 6, 3)
    assert np.allclose(fa, fb, rtol=1e-6, atol=1e-12)
    c = strip(0.5, 3.6e6)                                  # same shape ratio, stiffer
    assert not np.allclose(feature_vector(c, 6, 3), fa, rtol=1e-2)


def test_feature_grid_and_basis_are_consistent():
    d = model_mesh(CATALOGUE['strip_80'].mesh.vertices, CATALOGUE['strip_80'].mesh.faces,
                   CATALOGUE['strip_80'].material, 0.0068)
    f = feature_vector(d, 5, 3)
    assert f.shape == (15,)
    u, v = grid_parameters(5, 3)
    direct = np.linalg.norm(d.undeformed.evaluate(u, v) - d.deformed.evaluate(u, v), axis=1)
    assert np.allclose(f, direct / d.free_length, rtol=1e-12)
    along = f.reshape(5, 3)[:, 1]
    assert np.all(np.diff(along) > 0)                      # the sag grows toward the tip
    # S_u fits the flat bottom face; S_d's tip follows the beam's tip within a fraction of h
    assert np.allclose(d.undeformed.evaluate(u, v)[:, 2], -0.001, atol=1e-9)
    tip = d.deformed.evaluate([1.0], [0.5])[0]
    phi = d.solution.rotation[-1]
    expected = np.array([d.solution.x[-1] + 0.001 * np.sin(phi),
                         d.solution.z[-1] - 0.001 * np.cos(phi)])
    assert np.linalg.norm(tip[[0, 2]] - expected) < 5e-4
    with pytest.raises(ValueError, match='grid'):
        surface_features(d.undeformed, d.deformed, d.free_length, 0, 3)


@pytest.mark.parametrize('knots, degree', [
    (clamped_knots(8, 3), 3),
    (np.array([-0.3, -0.1, 0.0, 0.2, 0.5, 0.5, 0.8, 1.0, 1.2, 1.4]), 2),   # not clamped
    (np.array([0.0] * 5 + [0.3, 0.6] + [1.0] * 5), 2),                    # ends > degree + 1
])
def test_bspline_basis_is_every_basis_function_over_the_whole_knot_span(knots, degree):
    t = np.random.default_rng(0).uniform(knots[0], knots[-1], 50)
    basis = bspline_basis(t, knots, degree)
    assert basis.shape == (50, knots.size - degree - 1)
    for i in range(basis.shape[1]):
        support = knots[i:i + degree + 2]
        expected = np.zeros(t.size) if support[0] == support[-1] else \
            np.nan_to_num(BSpline.basis_element(support, extrapolate=False)(t))
        assert np.allclose(basis[:, i], expected, rtol=0.0, atol=1e-12)
    # the right end is the left limit, parameters outside are clipped, NaN gives NaN
    end = bspline_basis([knots[-1], knots[-1] - 1e-12, 5.0, -5.0, np.nan], knots, degree)
    assert np.allclose(end[0], end[1], atol=1e-9) and np.array_equal(end[0], end[2])
    assert np.array_equal(end[3], bspline_basis([knots[0]], knots, degree)[0])
    assert np.all(np.isnan(end[4]))


def test_message_round_trip_keeps_section_and_features():
    obj = CATALOGUE['strip_80_tapered']
    d = model_mesh(obj.mesh.vertices, obj.mesh.faces, obj.material, obj.grasp_depth)
    msg = deformation_to_msg(d, 'tapered')
    section = section_from_model_msg(msg)
    assert np.allclose(section.area, d.section.area)
    assert np.allclose(section.inertia, d.section.inertia)
    undeformed, deformed, free_length = surfaces_from_model_msg(msg)
    assert np.allclose(surface_features(undeformed, deformed, free_length), feature_vector(d))
    assert len(msg.centerline_x) == 51 and msg.beam_model == 'elastica'
    assert msg.tip_deflection == pytest.approx(-msg.centerline_z[-1])


def test_validate_reproduces_table_2_within_1_5_mm(capsys):
    assert validate_main(['--json']) == 0
    rows = json.loads(capsys.readouterr().out)['rows']
    assert [(r['length_mm'], r['youngs_mpa']) for r in rows] == [(40, 3.6), (60, 3.6),
                                                                 (80, 3.6), (80, 4.4)]
    keys = {'length_mm', 'youngs_mpa', 'measured_mm', 'paper_mm', 'default_mm',
            'euler_bernoulli_mm', 'elastica_mm', 'timoshenko_mm'}
    assert all(set(r) == keys for r in rows)
    assert rows[3]['measured_mm'] is None and rows[3]['paper_mm'] == 28.3
    errors = [abs(r['default_mm'] - r['measured_mm']) for r in rows[:3]]
    assert max(errors) <= 1.5
    assert abs(rows[2]['euler_bernoulli_mm'] - 29.25) > 1.5   # linear theory is far off


def test_table_2_leave_one_out_fits_two_strips_and_predicts_the_third():
    from pegflex_model.validate import deflection_mm, leave_one_out, TABLE_2
    rows = leave_one_out()
    measured = [(ln, e, mm) for ln, e, mm, _ in TABLE_2 if mm is not None]
    assert [r['length_mm'] for r in rows] == [ln for ln, _, _ in measured]
    for r in rows:
        others = [(ln, e, mm) for ln, e, mm in measured if ln != r['length_mm']]

        def sse(gd_mm):
            return sum((deflection_mm(ln, e, 'auto', gd_mm * 1e-3) - mm) ** 2
                       for ln, e, mm in others)
        gd = r['grasp_depth_mm']
        assert 0.0 < gd < 20.0
        # the fitted depth is the minimum of the two other strips' squared errors
        assert sse(gd) <= min(sse(gd - 0.1), sse(gd + 0.1))
        assert abs(r['predicted_mm'] - deflection_mm(r['length_mm'], r['youngs_mpa'], 'auto',
                                                     gd * 1e-3)) < 0.01
        assert abs(r['error_mm'] - (r['predicted_mm'] - r['measured_mm'])) < 1e-9
