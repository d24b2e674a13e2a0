# SPDX-License-Identifier: Apache-2.0
"""The stand-in for the real cell and the transfer experiments (ROS-free, real pybullet)."""

import math

import numpy as np
from pegflex_common.cell_geometry import CellGeometry
from pegflex_lab import experiments as ex
from pegflex_lab.standin import (COMPONENTS, evaluate_dynamic, EXACT, Perturbation, StandIn,
                                 trials)
from pegflex_learning.density import CompoundKDE, DensityConfig
from pegflex_model.beam import solve_beam
from pegflex_sim.chain import body_angles
from pegflex_sim.evaluate import control_points, evaluate_fast, prepare
from pegflex_sim.objects import resolve
import pytest

GEOMETRY = CellGeometry()


@pytest.fixture(scope='module')
def strip_80() -> StandIn:
    return StandIn(resolve('strip_80'), GEOMETRY)


def test_wilson_interval_known_values_and_coverage():
    lo, hi = ex.wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = ex.wilson(195, 200)
    assert lo == pytest.approx(0.9428, abs=1e-4) and hi == pytest.approx(0.9893, abs=1e-4)
    for k in range(0, 21):
        lo, hi = ex.wilson(k, 20)
        assert 0.0 <= lo <= k / 20 <= hi <= 1.0
    rate = ex.Rate.of(np.array([True, True, False, True]), np.array([0.004, 0.002, 0.0, 0.002]))
    assert rate.successes == 3 and rate.n == 4
    assert rate.clearance == pytest.approx(0.002)


def test_perturbation_draws_stay_in_bounds_and_bias_is_fixed_per_object():
    p = Perturbation()
    draws = p.sample(np.random.default_rng(3), 500)
    bounds = np.array([getattr(p, c) for c in COMPONENTS])
    assert draws.shape == (500, len(COMPONENTS))
    assert np.all(np.abs(draws) <= bounds + 1e-15)
    assert np.all(draws.max(axis=0) > 0.8 * bounds)  # the whole range is used
    assert p.bias(0, 'strip_80') == p.bias(0, 'strip_80')
    assert p.bias(0, 'strip_80') != p.bias(1, 'strip_80')
    assert all(abs(p.bias(s, 'strip_60')) <= p.youngs_modulus for s in range(20))
    with pytest.raises(ValueError, match='grasp_offset'):
        Perturbation(grasp_offset=-0.001)
    with pytest.raises(ValueError, match='below 1'):
        Perturbation(youngs_modulus=1.0)


def test_exact_truth_is_the_model(strip_80):
    cps = control_points(5)
    nominal = prepare('strip_80', strip_80.section, strip_80.material, GEOMETRY,
                      strip_80.settings)
    s0, c0 = evaluate_fast(nominal, cps)
    s1, c1 = strip_80.evaluate(cps, np.zeros(len(COMPONENTS)))
    assert s0.any() and not s0.all()  # the grid holds both outcomes
    np.testing.assert_array_equal(s0, s1)
    np.testing.assert_allclose(c0, c1, atol=1e-9)


def test_truth_follows_each_error(strip_80):
    zero = np.zeros(len(COMPONENTS))
    base = strip_80.truth(zero)
    # a softer object sags more: its tip lies lower at the same pitch
    softer = StandIn(strip_80.obj, GEOMETRY, bias=-0.2).truth(zero)
    i = len(base.prepared.pitches) // 2
    assert softer.material.youngs_modulus == pytest.approx(
        0.8 * strip_80.material.youngs_modulus)
    assert np.all(softer.prepared.angles[i][1:] < base.prepared.angles[i][1:])
    # held 2 mm deeper: 2 mm less free length
    deeper = strip_80.truth([0.0, 0.002, 0.0, 0.0, 0.0])
    assert deeper.prepared.chain.free_length == pytest.approx(
        base.prepared.chain.free_length - 0.002, abs=1e-6)
    # clamped pitched: the beam hangs as at pitch + angle, every body turned with the jaws
    tilted = strip_80.truth([0.0, 0.0, 0.01, 0.0, 0.0])
    pitch = float(base.prepared.pitches[i])
    sol = solve_beam(base.section, base.material, pitch + 0.01, strip_80.nominal.beam_model)
    expected = body_angles(tilted.prepared.chain, sol.s, sol.x, sol.z) + 0.01
    np.testing.assert_allclose(tilted.prepared.angles[i], expected, atol=1e-12)
    assert tilted.prepared.angles[i][0] == pytest.approx(0.01)
    # the plate moves, the plan does not
    moved = strip_80.truth([0.0, 0.0, 0.0, 0.001, -0.001])
    assert moved.geometry.hole_z == pytest.approx(GEOMETRY.hole_z - 0.001)
    assert moved.geometry.plate_back_x == pytest.approx(GEOMETRY.plate_back_x + 0.001)
    np.testing.assert_array_equal(moved.prepared.start, base.prepared.start)


def test_errors_cost_clearance_on_paired_trials(strip_80):
    cp = np.array([[1.31, 0.2, 0.03]])
    draws = Perturbation().sample(np.random.default_rng(0), 40)
    _, exact_c = strip_80.evaluate(cp, np.zeros(len(COMPONENTS)))
    success, clearance = trials(strip_80, cp, draws)
    assert success.shape == clearance.shape == (40, 1)
    assert clearance.mean() < exact_c[0]  # the real cell leaves less room than the model
    none = trials(strip_80, cp, EXACT.sample(np.random.default_rng(0), 3))
    assert none[0].all() == bool(strip_80.evaluate(cp, np.zeros(5))[0][0])


def test_sample_cps_follow_the_conditional_density():
    config = DensityConfig(sigma_p=0.05, sigma_o=0.05)
    kde = CompoundKDE.from_particles(['a', 'b'], np.array([[0.0], [1.0]]),
                                     np.array([[0.3, 0.4, 0.5], [1.2, 1.2, 1.2]]),
                                     np.array([0.005, 0.005]), config)
    cps = ex.sample_cps(kde, np.array([0.0]), 4000, np.random.default_rng(1))
    assert cps.shape == (4000, 3)
    # object a only (b is 20 sigma_o away); sigma_p in box units times the box span (2)
    np.testing.assert_allclose(cps.mean(axis=0), [0.3, 0.4, 0.5], atol=0.01)
    np.testing.assert_allclose(cps.std(axis=0), 0.1, rtol=0.1)
    # two particles of one object: eq. 14 weighs them by clearance, 3 : 1
    pair = CompoundKDE.from_particles(['a', 'a'], np.array([[0.0], [0.0]]),
                                      np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]),
                                      np.array([0.003, 0.001]), config)
    split = ex.sample_cps(pair, np.array([0.0]), 4000, np.random.default_rng(3))
    assert np.mean(split[:, 0] < 0.5) == pytest.approx(0.75, abs=0.03)
    edge = CompoundKDE.from_particles(['a'], np.array([[0.0]]), np.array([[-0.5, 0.5, 0.5]]),
                                      np.array([0.005]), config)
    inside = ex.sample_cps(edge, np.array([0.0]), 500, np.random.default_rng(2))
    assert inside[:, 0].min() >= -0.5  # truncated to the search box


def test_camera_fit_recovers_e_and_grasp_offset(strip_80):
    truth = strip_80.truth([0.0, 0.0015, 0.0, 0.0, 0.0])
    truth = type(truth)(truth.prepared, truth.draw, truth.section,
                        ex._scaled(truth.material, -0.15), truth.geometry)
    seen = ex.observe(truth, ex.Camera(noise=0.0), np.random.default_rng(0))
    e, offset, rms = ex.fit_model(strip_80, seen)
    assert e == pytest.approx(-0.15, abs=0.01)
    assert offset == pytest.approx(0.0015, abs=2e-4)
    assert rms < 1e-4
    noisy = ex.observe(truth, ex.Camera(noise=0.0003), np.random.default_rng(0))
    e, offset, rms = ex.fit_model(strip_80, noisy)
    assert e == pytest.approx(-0.15, abs=0.03) and rms == pytest.approx(0.0003, rel=0.5)


def test_shifted_section_keeps_the_profile(strip_80):
    shifted = ex.shifted_section(strip_80.section, 0.002)
    assert shifted.s[-1] == pytest.approx(strip_80.section.s[-1] - 0.002)
    tip = solve_beam(shifted, strip_80.material).tip_deflection
    assert tip < solve_beam(strip_80.section, strip_80.material).tip_deflection


def test_dynamic_chain_agrees_with_the_quasi_static_stand_in():
    si = StandIn(resolve('strip_60'), GEOMETRY)
    cp = np.array([1.27, 0.19, 0.02])
    draw = np.array([0.0, 0.001, math.radians(1.0), 0.0, 0.0005])
    ok_dynamic, clearance_dynamic = evaluate_dynamic(si, cp, draw, links=4)
    ok_static, clearance_static = si.evaluate(cp[None, :], draw)
    assert ok_dynamic and ok_static[0]
    assert clearance_dynamic == pytest.approx(clearance_static[0], abs=0.0005)


def test_camera_correction_refuses_an_object_it_cannot_plan():
    # a 100 mm strip 30 % softer than its catalogue E: the camera sees it, the remodelled strip
    # cannot be levelled at any pitch, so the cell does not insert (and says why)
    density = ex.Density.load(_dataset(), objects=('strip_40', 'strip_60', 'strip_80'))
    si = StandIn(resolve('strip_100'), GEOMETRY, bias=-0.3)
    fix = ex.correct_and_insert(si, density, si.truth(np.zeros(len(COMPONENTS))),
                                ex.Camera(noise=0.0), np.random.default_rng(0))
    assert fix.e == pytest.approx(-0.3, abs=0.01)
    assert not fix.success and fix.model is None
    assert 'levels the tip' in fix.refused


def _dataset() -> str:
    from pegflex_lab.paper_report import default_dataset
    return default_dataset()
