# SPDX-License-Identifier: Apache-2.0
"""The fast clearance path: exact rectangle distances and agreement with pybullet."""

import math

import numpy as np
from pegflex_common.cell_geometry import load
from pegflex_sim import objects
from pegflex_sim.clearance import chain_distance, rect_distance, Rim
from pegflex_sim.evaluate import (control_points, CP_BOX, evaluate_fast, evaluate_pybullet,
                                  prepare, SweepSettings)
import pytest

BOX = np.array([0.0, 1.0, 0.0, 1.0])


def test_rect_distance_known_cases():
    # face to face: 0.5 apart along x
    assert rect_distance(np.array([-0.6, 0.5]), np.array(0.0), 0.1, 0.05, BOX) == \
        pytest.approx(0.5)
    # corner to corner: the rectangle's corner (-0.3, -0.4) from the box corner (0, 0)
    assert rect_distance(np.array([-0.4, -0.45]), np.array(0.0), 0.1, 0.05, BOX) == \
        pytest.approx(0.5)
    # rotated 45 degrees, its corner pointing at the box's face
    d = rect_distance(np.array([-0.5, 0.5]), np.array(math.pi / 4), 0.1, 0.1, BOX)
    assert d == pytest.approx(0.5 - 0.1 * math.sqrt(2))
    # overlapping: negative
    assert rect_distance(np.array([0.05, 0.5]), np.array(0.3), 0.1, 0.05, BOX) < 0.0


def test_chain_distance_inside_the_hole_is_the_gap_to_the_lips():
    g = load()
    rim = Rim.from_geometry(g)
    # one straight 2 mm thick body centred in the hole, across the plate
    centres = np.array([[[g.hole_x + 0.5 * g.plate_thickness, g.hole_z]]])
    d = chain_distance(rim, centres, np.zeros((1, 1)), np.array([0.02]), np.array([0.002]),
                       np.array([0.015]))
    assert d[0] == pytest.approx(0.5 * g.hole_height - 0.001)
    # as wide as the hole: it touches the side parts
    d = chain_distance(rim, centres, np.zeros((1, 1)), np.array([0.02]), np.array([0.002]),
                       np.array([g.hole_width + 1e-3]))
    assert d[0] <= 0.0


@pytest.fixture(scope='module')
def strips():
    g = load()
    prepared = []
    for name in ('strip_40', 'strip_60', 'strip_80'):
        obj = objects.resolve(name)
        deformation = objects.model(obj)
        prepared.append(prepare(name, deformation.section, obj.material, g, SweepSettings()))
    return prepared


def test_fast_path_agrees_with_pybullet_on_a_random_sample(strips):
    rng = np.random.default_rng(2026)
    agree, total, worst = 0, 0, 0.0
    for obj in strips:
        cps = np.column_stack([rng.uniform(lo, hi, 120) for lo, hi in CP_BOX])
        fast_ok, fast_c = evaluate_fast(obj, cps)
        ref_ok, ref_c = evaluate_pybullet(obj, cps)
        agree += int(np.sum(fast_ok == ref_ok))
        total += len(cps)
        both = fast_ok & ref_ok
        if np.any(both):
            worst = max(worst, float(np.max(np.abs(fast_c[both] - ref_c[both]))))
    assert agree / total >= 0.995, f'classification agrees on {agree}/{total}'
    assert worst <= 1e-4, f'clearance differs by {worst * 1e3:.4f} mm'


def test_table_trend_shorter_strips_succeed_more(strips):
    cps = control_points(8)
    rates, clearances = [], []
    for obj in strips:
        ok, c = evaluate_fast(obj, cps)
        rates.append(ok.mean())
        clearances.append(c[ok].mean() if ok.any() else 0.0)
    assert rates[0] > rates[1] > rates[2]
    assert clearances[0] > clearances[1] > clearances[2]
    assert 0.0 < rates[2] < 1.0
