# SPDX-License-Identifier: Apache-2.0
"""Mode-search internals: binned copy, grid cut-off, exact polish, fast synthetic successes."""

import math

from learning_oracle import brute_force_argmax
import numpy as np
from pegflex_learning.density import CompoundKDE, DensityConfig, merge_cells, TOL
from pegflex_learning.synthetic import successes, sweep
import pytest


def _kde(n, seed, objects=2):
    a = successes(n, objects=objects, dimension=4, seed=seed)
    return a, CompoundKDE.from_particles(a.object_id, a.features, a.cp, a.min_clearance,
                                         DensityConfig())


def test_binned_copy_keeps_mass_and_stays_within_two_percent_of_the_peak():
    a, kde = _kde(4000, 5)
    cond = kde.conditional(a.features[0])
    coarse = merge_cells(cond)
    assert coarse is not None and len(coarse) < len(cond) / 2
    mass = cond.a * (2 * np.pi * cond.s2) ** 1.5
    np.testing.assert_allclose((coarse.a * (2 * np.pi * coarse.s2) ** 1.5).sum(), mass.sum())
    x = np.random.default_rng(0).uniform(0.0, 1.0, (400, 3))
    exact, _ = cond.evaluate(x)
    binned, _ = coarse.evaluate(x)
    # the stated bound: cells of one bandwidth, moment matched -> |error| <= 2 % of the peak
    assert np.abs(binned - exact).max() <= 0.02 * exact.max()


def test_kernels_beyond_the_grid_reach_weigh_less_than_the_stated_bound():
    # one kernel just beyond reach outside the box: its density in the box is below
    # exp(-reach^2 / 2) of its own peak, the bound quoted for leaving it out of the grid
    s = 0.05
    u = np.array([[1.0 + TOL.grid_reach * s * 1.01, 0.5, 0.5]])
    kde = CompoundKDE.from_particles(['a'], [[0.0]], DensityConfig().box.unstandardise(u),
                                     [0.001], DensityConfig(sigma_p=s))
    peak = (2 * np.pi * s * s) ** -1.5
    inside = kde.density(kde.config.box.unstandardise([[1.0, 0.5, 0.5]]), [0.0])[0]
    assert inside / kde.density(kde.config.box.unstandardise(u), [0.0])[0] < \
        math.exp(-TOL.grid_reach ** 2 / 2)
    assert inside < peak
    result = kde.query([0.0])         # the fallback start still finds the face maximum
    assert result.u[0] == pytest.approx(1.0)


@pytest.mark.parametrize('seed', range(3))
def test_binned_search_then_exact_polish_agrees_with_brute_force(seed):
    a, kde = _kde(2500, seed + 10)
    f0 = a.features[-1] + np.random.default_rng(seed).normal(0.0, 0.003, 4)
    result = kde.query(f0)
    assert result.kernels > TOL.merge_above          # the binned path ran
    grid_cp, grid_density, step = brute_force_argmax(kde, f0, points=25)
    assert result.density >= grid_density * (1.0 - 1e-9)
    assert np.abs(kde.config.box.standardise(grid_cp) - result.u).max() <= step + 1e-9
    assert result.density == pytest.approx(kde.density(result.cp[None], f0)[0], rel=1e-6)


def test_fast_successes_match_the_sweep_distribution():
    n = 200_000
    fast = successes(n, objects=3, dimension=5, seed=4)
    slow = sweep(3, 60_000, 5, seed=4, success_only=True)
    assert len(fast) == n and fast.success.all()
    for o in range(3):
        name = f'strip-{o}'
        share_fast = np.mean(fast.object_id == name)
        share_slow = np.mean(slow.object_id == name)
        assert share_fast == pytest.approx(share_slow, abs=0.03)
        f = fast.cp[fast.object_id == name]
        s = slow.cp[slow.object_id == name]
        np.testing.assert_allclose(f.mean(0), s.mean(0), atol=0.02)
        np.testing.assert_allclose(f.std(0), s.std(0), rtol=0.05)
        np.testing.assert_allclose(fast.features[fast.object_id == name][0],
                                   slow.features[slow.object_id == name][0], atol=0.01)
    assert fast.min_clearance.min() >= 0.0 and fast.min_clearance.max() <= 0.0065
    assert fast.min_clearance.mean() == pytest.approx(slow.min_clearance.mean(), rel=0.05)
