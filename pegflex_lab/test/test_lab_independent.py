# SPDX-License-Identifier: Apache-2.0
"""The stand-in on the independent (finite-element) truth: not the model, and used by all."""

import numpy as np
from pegflex_common.cell_geometry import CellGeometry
from pegflex_lab import experiments as ex
from pegflex_lab.evaluation import QUICK_FEM
from pegflex_lab.fem_truth import FemSettings
from pegflex_lab.standin import evaluate_dynamic, StandIn
from pegflex_sim.objects import model, resolve
import pytest

GEOMETRY = CellGeometry()
COARSE = FemSettings(**QUICK_FEM)


@pytest.fixture(scope='module')
def strip_60() -> StandIn:
    return StandIn(resolve('strip_60'), GEOMETRY, truth='independent', fem_settings=COARSE)


def _sag(truth, pitch=0.0):
    return -float(truth.centreline(pitch)[2][-1])


def test_the_truth_is_not_the_model_but_close_to_it(strip_60):
    truth = strip_60.truth(np.zeros(5))
    planned = model(strip_60.obj).solution.tip_deflection
    sag = _sag(truth)
    assert sag != pytest.approx(planned, rel=1e-3)  # another model, not the planner's
    assert sag == pytest.approx(planned, rel=0.25)  # but the same physics, roughly
    s, x, z = truth.centreline(0.0)
    assert s[0] == pytest.approx(0.0) and s[-1] == pytest.approx(
        strip_60.nominal.chain.free_length, rel=0.02)
    assert np.all(np.diff(x) > 0.0) and np.all(np.diff(z) <= 1e-6)  # hangs down, no kinks


def test_the_truth_follows_its_errors(strip_60):
    base = _sag(strip_60.truth(np.zeros(5)))
    softer = _sag(strip_60.truth(np.array([-0.03, 0.0, 0.0, 0.0, 0.0])))
    stiffer = _sag(strip_60.truth(np.array([0.03, 0.0, 0.0, 0.0, 0.0])))
    assert softer > base > stiffer
    deeper = strip_60.truth(np.array([0.0, 0.002, 0.0, 0.0, 0.0]))
    assert deeper.prepared.chain.free_length == pytest.approx(
        strip_60.nominal.chain.free_length - 0.002)
    assert _sag(deeper) < base
    tilted = strip_60.truth(np.array([0.0, 0.0, 0.03, 0.0, 0.0]))
    assert float(tilted.centreline(0.0)[2][-1]) > -base  # clamped pitched up: the tip higher


def test_the_camera_sees_the_truth_and_the_correction_keeps_it(strip_60):
    truth = strip_60.truth(np.array([0.02, 0.001, 0.0, 0.0, 0.0]))
    seen = ex.observe(truth, ex.Camera(noise=0.0), np.random.default_rng(0))
    s, x, z = truth.centreline(0.0)
    assert seen[-1] == pytest.approx([x[-1], z[-1]], abs=1e-9)  # the FEM shape, not the beam
    corrected = StandIn(strip_60.obj, GEOMETRY, strip_60.settings, strip_60.grasp_depth + 0.001,
                        strip_60.material, strip_60.bias, 'independent', COARSE, strip_60._fem)
    assert corrected._fem is strip_60._fem  # the same real object, no second FEM table
    again = corrected.truth(truth.draw)
    assert _sag(again) == pytest.approx(_sag(truth))


def test_the_chain_takes_the_real_section_extents():
    notched = StandIn(resolve('strip_80_notched'), GEOMETRY, truth='independent',
                      fem_settings=COARSE)
    chain = notched.truth(np.zeros(5)).prepared.chain
    mid = chain.body_start + 0.5 * chain.body_length
    s0 = 0.045 - notched.grasp_depth  # the notch, 45-55 mm from the grasped end
    inside = (mid > s0 + 0.001) & (mid < s0 + 0.009)
    assert np.any(inside)
    assert chain.thickness[inside] == pytest.approx(0.001, abs=2e-5)
    assert chain.thickness[mid < s0 - 0.002] == pytest.approx(0.002, abs=2e-5)
    with pytest.raises(ValueError, match='model-consistent truth only'):
        evaluate_dynamic(notched, (0.5, 0.5, 0.5), np.zeros(5))


def test_an_unknown_truth_is_refused():
    with pytest.raises(ValueError, match='truth must be one of'):
        StandIn(resolve('strip_40'), GEOMETRY, truth='imagined')
