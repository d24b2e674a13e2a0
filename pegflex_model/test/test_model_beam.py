# SPDX-License-Identifier: Apache-2.0
"""Beam models: eq. 6 vs numerical, limits, pitch, the solve_bvp reference, auto."""

import math

import numpy as np
from pegflex_model.beam import (euler_bernoulli_analytic, shear_coefficient, solve_beam)
from pegflex_model.material import Material, SILICONE_SHORE_A60
from pegflex_model.reference import elastica_bvp
from pegflex_model.section import Section
import pytest

STRIP = Section.uniform(0.0732, 0.015, 0.002)


def tapered(length=0.07, n=41):
    s = np.linspace(0.0, length, n)
    b = 0.02 - 0.01 * s / length
    return Section(s=s, area=b * 0.002, inertia=b * 0.002 ** 3 / 12, width=0.02,
                   thickness=0.002)


def test_eq6_matches_numerical_euler_bernoulli():
    m = SILICONE_SHORE_A60
    closed = solve_beam(STRIP, m, 0.0, 'euler_bernoulli')
    numeric = solve_beam(STRIP, m, 0.0, 'euler_bernoulli', closed_form=False)
    q = m.density * 9.81 * STRIP.area[0]
    w = euler_bernoulli_analytic(closed.s, q, m.youngs_modulus * STRIP.inertia[0],
                                 STRIP.free_length)
    assert np.allclose(-closed.z, w, rtol=1e-12, atol=0.0)
    assert abs(numeric.tip_deflection / closed.tip_deflection - 1.0) < 1e-3
    assert np.max(np.abs(numeric.z - closed.z)) < 1e-3 * closed.tip_deflection
    assert closed.tip_deflection == pytest.approx(q * STRIP.free_length ** 4 /
                                                  (8 * m.youngs_modulus * STRIP.inertia[0]))


def test_elastica_tends_to_euler_bernoulli_as_load_vanishes():
    for section in (STRIP, tapered()):
        ratios = []
        for g in (9.81e-1, 9.81e-2, 9.81e-3):
            el = solve_beam(section, SILICONE_SHORE_A60, 0.0, 'elastica', gravity=g)
            be = solve_beam(section, SILICONE_SHORE_A60, 0.0, 'euler_bernoulli', gravity=g)
            ratios.append(abs(el.tip_deflection / be.tip_deflection - 1.0))
        assert ratios[-1] < 1e-4
        assert ratios[0] > ratios[1] > ratios[2]


def test_elastica_is_below_linear_theory_for_large_sag():
    el = solve_beam(STRIP, SILICONE_SHORE_A60, 0.0, 'elastica')
    be = solve_beam(STRIP, SILICONE_SHORE_A60, 0.0, 'euler_bernoulli')
    assert el.tip_deflection < 0.9 * be.tip_deflection
    assert el.x[-1] < STRIP.free_length          # inextensible: the tip comes back
    arc = np.sum(np.hypot(np.diff(el.x), np.diff(el.z)))
    assert arc == pytest.approx(STRIP.free_length, rel=1e-4)
    assert el.tip_angle == el.theta[-1] < 0.0


@pytest.mark.parametrize('pitch', [0.0, 0.4, -0.3])
def test_elastica_matches_solve_bvp_to_a_micrometre(pitch):
    for section in (STRIP, tapered()):
        ours = solve_beam(section, SILICONE_SHORE_A60, pitch, 'elastica').tip_deflection
        ref = elastica_bvp(section, SILICONE_SHORE_A60, pitch, tol=1e-8)
        assert abs(ours - ref) < 1e-6


def test_timoshenko_tends_to_euler_bernoulli_when_slender():
    m = Material(1150.0, 3.6e6)
    slender = Section.uniform(0.1, 0.01, 0.0002)          # slenderness ~ 1700
    stubby = Section.uniform(0.01, 0.01, 0.004)           # slenderness ~ 9
    for section, bound in ((slender, 1e-4), (stubby, None)):
        ti = solve_beam(section, m, 0.0, 'timoshenko').tip_deflection
        be = solve_beam(section, m, 0.0, 'euler_bernoulli').tip_deflection
        extra = ti - be
        kappa = shear_coefficient(section, m)
        q = m.density * 9.81 * section.area[0]
        expected = q * section.free_length ** 2 / (2 * kappa * m.shear_modulus * section.area[0])
        assert extra == pytest.approx(expected, rel=1e-3)
        if bound is not None:
            assert extra / be < bound
    assert shear_coefficient(slender, m) == pytest.approx(10 * 1.49 / (12 + 11 * 0.49))


def test_pitch_scales_the_transverse_load():
    be0 = solve_beam(STRIP, SILICONE_SHORE_A60, 0.0, 'euler_bernoulli').tip_deflection
    be = solve_beam(STRIP, SILICONE_SHORE_A60, 0.5, 'euler_bernoulli').tip_deflection
    assert be == pytest.approx(be0 * math.cos(0.5))
    up = solve_beam(STRIP, SILICONE_SHORE_A60, 0.5, 'elastica')
    level = solve_beam(STRIP, SILICONE_SHORE_A60, 0.0, 'elastica')
    down = solve_beam(STRIP, SILICONE_SHORE_A60, -0.5, 'elastica')
    # in frame cell the tip rises with the pitch; in frame gripper the axial compression of a
    # raised strip makes it sag more than a level one
    heights = [r.x[-1] * math.sin(p) + r.z[-1] * math.cos(p)
               for r, p in ((down, -0.5), (level, 0.0), (up, 0.5))]
    assert heights[0] < heights[1] < heights[2]
    assert up.tip_deflection > level.tip_deflection
    vertical = solve_beam(STRIP, SILICONE_SHORE_A60, math.pi / 2, 'elastica')
    assert abs(vertical.tip_deflection) < 1e-9


def test_auto_picks_by_deflection_and_slenderness():
    assert solve_beam(STRIP, SILICONE_SHORE_A60).model == 'elastica'
    rigid = Material(1200.0, 50e9)
    assert solve_beam(Section.uniform(0.05, 0.015, 0.002), rigid).model == 'timoshenko'
    assert solve_beam(Section.uniform(0.30, 0.015, 0.002), rigid).model == 'euler_bernoulli'


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match='unknown beam model'):
        solve_beam(STRIP, SILICONE_SHORE_A60, 0.0, 'kirchhoff')
    with pytest.raises(ValueError, match='pitch'):
        solve_beam(STRIP, SILICONE_SHORE_A60, float('nan'))
    with pytest.raises(ValueError, match='density'):
        Material(0.0, 3.6e6)
    with pytest.raises(ValueError, match='Young'):
        Material(1150.0, -1.0)
    with pytest.raises(ValueError, match='area'):
        Section(s=[0.0, 0.1], area=[1e-5, 0.0], inertia=[1e-12, 1e-12], width=0.01,
                thickness=0.001)
