# SPDX-License-Identifier: Apache-2.0
"""Core density tests: eq. 14 weights, argmax against a brute-force grid, rejections, sparse."""

from learning_oracle import brute_force_argmax
import numpy as np
from pegflex_learning.density import (clearance_weights, CompoundKDE, DensityConfig, QueryError,
                                      SearchBox)
from pegflex_learning.sparse import _row_keys, compress, l2_difference
from pegflex_learning.synthetic import successes
import pytest


def _random_density(seed: int):
    rng = np.random.default_rng(seed)
    ids, feats, cps, clear = [], [], [], []
    for o in range(int(rng.integers(1, 4))):
        f = rng.uniform(0.0, 0.3, 5)
        for _ in range(int(rng.integers(1, 4))):
            centre = rng.uniform(-0.3, 1.3, 3)
            n = int(rng.integers(5, 150))
            cps.append(centre + rng.normal(0.0, rng.uniform(0.03, 0.3), (n, 3)))
            feats.append(f + rng.normal(0.0, 0.01, (n, 5)))
            ids += [f'o{o}'] * n
            clear.append(rng.uniform(0.0, 0.004, n))
    config = DensityConfig(sigma_p=float(rng.uniform(0.03, 0.1)),
                           weighting=('clearance', 'equal')[seed % 2])
    feats = np.vstack(feats)
    kde = CompoundKDE.from_particles(ids, feats, np.vstack(cps), np.concatenate(clear), config)
    f0 = feats[rng.integers(len(ids))] + rng.normal(0.0, 0.02, 5)
    return kde, f0


@pytest.mark.parametrize('seed', range(24))
def test_argmax_agrees_with_brute_force_grid(seed):
    kde, f0 = _random_density(seed)
    result = kde.query(f0)
    grid_cp, grid_density, step = brute_force_argmax(kde, f0, points=41)
    # at least as dense as the best grid point, and within one grid step of the grid's argmax
    assert result.density >= grid_density * (1.0 - 1e-9)
    shift = np.abs(kde.config.box.standardise(grid_cp) - result.u).max()
    if shift > step + 1e-9:
        # only a near-tie of two modes may separate them: then the grid points around cp* are
        # within 3 % of the grid's best, and cp* beats it (the grid missed the finer peak)
        box = kde.config.box
        near = np.clip(np.round(result.u / step) * step + step * np.stack(np.meshgrid(
            *[[-1, 0, 1]] * 3, indexing='ij'), -1).reshape(-1, 3), 0.0, 1.0)
        best_near = kde.density(box.unstandardise(near), f0).max()
        assert best_near >= 0.97 * grid_density, \
            f'cp* {result.cp} vs grid {grid_cp}: {shift / step:.2f} steps and no near-tie'
    assert np.all(result.u >= 0.0) and np.all(result.u <= 1.0)
    assert result.density == pytest.approx(kde.density(result.cp[None], f0)[0], rel=1e-6)


def test_argmax_on_the_box_face_when_the_mode_lies_outside():
    cp = np.random.default_rng(3).normal([1.8, 0.5, 0.5], 0.05, (200, 3))
    kde = CompoundKDE.from_particles(['a'] * 200, np.zeros((200, 2)), cp, np.full(200, 1e-3),
                                     DensityConfig(box=SearchBox((0, 0, 0), (1, 1, 1))))
    result = kde.query([0.0, 0.0])
    grid_cp, _, step = brute_force_argmax(kde, [0.0, 0.0], points=41)
    assert result.cp[0] == pytest.approx(1.0)
    assert np.abs(result.cp - grid_cp).max() <= step + 1e-9


def test_eq14_weights_per_object_proportional_to_clearance():
    ids = ['a', 'a', 'a', 'b', 'b']
    c = [1.0, 2.0, 1.0, 3.0, 0.0]
    w = clearance_weights(ids, c)
    assert w.sum() == pytest.approx(1.0)
    # each of N = 2 objects weighs 1/2, split by clearance within the object
    np.testing.assert_allclose(w, [0.125, 0.25, 0.125, 0.5, 0.0])
    np.testing.assert_allclose(clearance_weights(ids, c, 'equal'), np.full(5, 0.2))
    # an object whose successes all have zero clearance spreads its 1/N equally
    np.testing.assert_allclose(clearance_weights(['a', 'b', 'b'], [1.0, 0.0, 0.0]),
                               [0.5, 0.25, 0.25])
    with pytest.raises(ValueError):
        clearance_weights(['a'], [-1.0])


def test_expected_clearance_is_the_kernel_weighted_mean():
    cp = np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 0.5]])
    kde = CompoundKDE.from_particles(['a', 'b'], [[0.0], [0.0]], cp, [0.002, 0.004],
                                     DensityConfig(weighting='equal'))
    result = kde.query([0.0])
    assert result.expected_clearance == pytest.approx(0.003)
    assert result.particles == 2
    np.testing.assert_allclose(result.cp, [0.5, 0.5, 0.5], atol=1e-6)


def test_feature_kernel_selects_the_matching_object():
    a = successes(3000, objects=3, dimension=6, seed=1)
    kde = CompoundKDE.from_particles(a.object_id, a.features, a.cp, a.min_clearance,
                                     DensityConfig(sigma_o=0.02))
    for obj in np.unique(a.object_id):
        sel = a.object_id == obj
        result = kde.query(a.features[sel][0])
        assert result.particles == int(sel.sum())   # the other objects carry no weight
        centre = np.average(a.cp[sel], axis=0, weights=a.min_clearance[sel])
        assert np.abs(result.cp - centre).max() < 0.15


def test_rejections_name_what_was_expected():
    kde = CompoundKDE.from_particles(['a'], [[0.1, 0.2]], [[0.5, 0.5, 0.5]], [0.001],
                                     DensityConfig())
    for bad, code in (([0.1], 'wrong_dimension'), ([0.1, 0.2, 0.3], 'wrong_dimension'),
                      ([np.nan, 0.2], 'invalid_features'), ([0.1, np.inf], 'invalid_features'),
                      ([100.0, 100.0], 'no_support')):
        with pytest.raises(QueryError) as err:
            kde.query(bad)
        assert err.value.code == code
    assert 'expected 2' in str(pytest.raises(QueryError, kde.query, [0.1]).value)
    empty = CompoundKDE.from_particles([], np.zeros((0, 2)), np.zeros((0, 3)), [],
                                       DensityConfig())
    with pytest.raises(QueryError, match='no experiences') as err:
        empty.query([0.1, 0.2])
    assert err.value.code == 'no_experiences'


@pytest.mark.parametrize('rows, d, distinct', [(5000, 10, 3), (20000, 3, 200), (3000, 2, 3000),
                                               (50, 1, 4), (7, 0, 1)])
def test_the_feature_cells_are_numbered_as_a_sort_of_the_rows_numbers_them(rows, d, distinct):
    rng = np.random.default_rng(rows + d)
    pool = rng.integers(-40, 40, (distinct, d))
    cells = pool[rng.integers(0, distinct, rows)]
    got = _row_keys(cells)
    want = np.unique(cells, axis=0, return_inverse=True)[1].reshape(-1) if d else \
        np.zeros(rows, dtype=np.int64)
    assert np.array_equal(got, want)


def test_sparse_density_has_fewer_wider_kernels_and_stays_close():
    a = successes(6000, objects=2, dimension=4, seed=2)
    kde = CompoundKDE.from_particles(a.object_id, a.features, a.cp, a.min_clearance,
                                     DensityConfig())
    f0 = a.features[0]
    full = kde.query(f0)
    previous = 0.0
    for target in (2000, 500, 100):
        sp = compress(kde, target)
        assert len(sp.kernels) <= target
        assert sp.particles == kde.particles
        assert sp.weights.sum() == pytest.approx(1.0)
        assert sp.kernels.s.min() >= kde.config.sigma_p - 1e-12
        res = sp.query(f0)
        assert np.abs(res.u - full.u).max() < 0.02
        diff = l2_difference(kde, sp, f0, points=17)
        assert diff < 0.05
        assert diff >= previous * 0.5      # coarser compression does not get much closer
        previous = diff
    assert compress(kde, 10 ** 6) is kde
