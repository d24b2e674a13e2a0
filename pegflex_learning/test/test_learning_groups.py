# SPDX-License-Identifier: Apache-2.0
"""Feature groups: one feature factor per object, the per-group mode, group truncation."""

import math

from learning_oracle import brute_force_argmax
import numpy as np
from pegflex_learning.density import CompoundKDE, DensityConfig, search, TOL
from pegflex_learning.synthetic import select, successes
import pytest


def _kde(n, seed, shuffle=False, objects=3):
    a = successes(n, objects=objects, dimension=10, seed=seed)
    if shuffle:
        a = select(a, np.random.default_rng(seed).permutation(n))
    return a, CompoundKDE.from_particles(a.object_id, a.features, a.cp, a.min_clearance,
                                         DensityConfig())


def test_groups_are_the_distinct_feature_vectors_in_any_order():
    a, kde = _kde(3000, 1, shuffle=True)
    g = kde.groups()
    assert len(g.log_mass) == 3
    for name in np.unique(a.object_id):
        members = np.unique(g.index[a.object_id == name])
        assert members.size == 1                     # one object, one group
        assert g.size[members[0]] == int((a.object_id == name).sum())
    # eq. 14: every object weighs 1/N, so does its group
    np.testing.assert_allclose(np.exp(g.log_mass), np.full(3, 1.0 / 3.0))
    # the per-kernel factor is the group factor plus the kernel's log weight
    f0 = a.features[0] + 0.01
    d = a.features.shape[1]
    e = ((a.features - f0) ** 2).sum(1) / (2 * 0.05 ** 2)
    direct = np.log(kde.weights) - 0.5 * d * math.log(2 * math.pi * 0.05 ** 2) - e
    np.testing.assert_allclose(kde.log_feature_factor(f0), direct, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize('seed', range(4))
def test_single_group_answer_equals_a_fresh_search_and_the_brute_force_grid(seed):
    a, kde = _kde(6000, 20 + seed, shuffle=bool(seed % 2))
    rng = np.random.default_rng(seed)
    f0 = a.features[rng.integers(len(a))] + rng.normal(0.0, 0.003, 10)
    result = kde.query(f0)
    cond = kde.conditional(f0)
    _, active = kde._support(f0)
    assert active.sum() == 1 and len(kde._modes) == 1    # one group: the group's mode ran
    assert result.kernels == len(cond) > TOL.merge_above
    u, dens, csum, _ = search(cond, kde.config.sigma_p)
    np.testing.assert_allclose(result.u, u, atol=1e-12)
    assert result.density == pytest.approx(dens * math.exp(cond.log_scale), rel=1e-9)
    assert result.expected_clearance == pytest.approx(csum / dens, rel=1e-9)
    assert result.particles == int(round(cond.count.sum()))
    assert result.density == pytest.approx(kde.density(result.cp[None], f0)[0], rel=1e-9)
    grid_cp, grid_density, step = brute_force_argmax(kde, f0, points=25)
    assert result.density >= grid_density * (1.0 - 1e-9)
    assert np.abs(kde.config.box.standardise(grid_cp) - result.u).max() <= step + 1e-9


def test_group_mode_does_not_depend_on_f0_but_the_density_scales_with_it():
    a, kde = _kde(2400, 5)
    f = a.features[0]
    near, far = kde.query(f), kde.query(f - 0.03)   # object 0, away from the others
    np.testing.assert_array_equal(near.cp, far.cp)
    assert near.expected_clearance == far.expected_clearance
    ratio = math.exp(-(0.03 ** 2 * 10) / (2 * 0.05 ** 2))     # Nd(f - 0.03; f, 0.05^2)
    assert far.density / near.density == pytest.approx(ratio, rel=1e-9)


def test_two_groups_carrying_weight_are_searched_together():
    # two objects whose features are 1 sigma_o apart: f0 halfway weighs both alike
    n = 1200
    rng = np.random.default_rng(3)
    cp = np.vstack([rng.normal([0.3, 0.5, 0.5], 0.08, (n, 3)),
                    rng.normal([0.9, 0.5, 0.5], 0.08, (n, 3))])
    feats = np.repeat([[0.1, 0.1], [0.1, 0.15]], n, axis=0)
    ids = ['a'] * n + ['b'] * n
    kde = CompoundKDE.from_particles(ids, feats, cp, np.full(2 * n, 1e-3), DensityConfig())
    f0 = [0.1, 0.125]
    result = kde.query(f0)
    assert result.particles == 2 * n
    grid_cp, grid_density, step = brute_force_argmax(kde, f0, points=41)
    assert result.density >= grid_density * (1.0 - 1e-9)
    assert np.abs(kde.config.box.standardise(grid_cp) - result.u).max() <= step + 1e-9
    # nearer one object, the other one's mass drops below the truncation bound
    alone = kde.query([0.1, 0.1 - 1.0])
    assert alone.particles == n


def test_truncated_groups_carry_less_than_the_stated_fraction_of_the_mass():
    a, kde = _kde(3000, 9)
    f0 = a.features[0]
    g = kde.groups()
    mass = np.exp(g.log_mass + g.log_factor(f0))
    _, active = kde._support(f0)
    assert not active.all()
    assert mass[~active].sum() < TOL.active_fraction * mass.sum()


@pytest.mark.parametrize('seed', range(3))
def test_per_particle_features_take_the_full_search_and_agree_with_brute_force(seed):
    a = successes(5000, objects=3, dimension=10, seed=40 + seed)
    rng = np.random.default_rng(seed)
    a.features[:] += rng.normal(0.0, 0.002, a.features.shape)   # no two particles share f
    kde = CompoundKDE.from_particles(a.object_id, a.features, a.cp, a.min_clearance,
                                     DensityConfig())
    f0 = a.features[rng.integers(len(a))] + rng.normal(0.0, 0.003, 10)
    result = kde.query(f0)
    assert len(kde.groups().log_mass) == len(a) and not kde._modes
    assert result.kernels > TOL.merge_above                    # the smoothed-grid path ran
    grid_cp, grid_density, step = brute_force_argmax(kde, f0, points=25)
    assert result.density >= grid_density * (1.0 - 1e-9)
    assert np.abs(kde.config.box.standardise(grid_cp) - result.u).max() <= step + 1e-9
    assert result.density == pytest.approx(kde.density(result.cp[None], f0)[0], rel=1e-9)


def test_warm_searches_every_group_once_and_changes_no_answer():
    a, cold = _kde(3000, 7)
    _, warm = _kde(3000, 7)
    assert warm.warm() == 3 and len(warm._modes) == 3
    assert warm.warm(max_groups=2) == 0                 # too many groups: nothing done
    for i in (0, 1500, 2999):
        f0 = a.features[i] + 0.002
        got, expected = warm.query(f0), cold.query(f0)
        np.testing.assert_array_equal(got.cp, expected.cp)
        assert got.density == expected.density
    features = np.random.default_rng(0).random((50, 10))  # every particle its own group
    many = CompoundKDE.from_particles(np.arange(50).astype(str), features, a.cp[:50],
                                      a.min_clearance[:50], DensityConfig())
    assert many.warm(max_groups=10) == 0 and not many._modes


def test_many_distinct_rows_are_grouped_by_hash_as_by_np_unique(monkeypatch):
    # above TOL.hash_rows_above distinct runs the groups come from a hash of each row's words
    # (density._distinct_rows), numbered by first appearance; they are np.unique's groups over
    # the rows' bytes: repeats far apart join, 0.0 and -0.0 stay apart, t counts
    import dataclasses
    from pegflex_learning import density as density_module
    from pegflex_learning.density import FeatureGroups, Kernels
    rng = np.random.default_rng(5)
    m = 20000
    f = rng.normal(size=(m, 4))
    f[rng.integers(0, m, 3000)] = f[rng.integers(0, m, 3000)]     # repeats, not consecutive
    f[100:110] = f[99]                                             # a run of equal rows
    f[::97] = 0.0
    f[5::97] = 0.0
    f[5::97, 0] = -0.0                                             # bytes differ from 0.0
    t = np.where(np.arange(m) % 5000 == 1, 0.2, 0.1)               # a few rows of another t
    t[2::97] = 0.2
    k = Kernels(rng.uniform(0.0, 1.0, (m, 3)), f, np.full(m, 0.05), t,
                np.zeros(m, dtype=np.int64), np.ones(m), rng.uniform(0.001, 0.005, m))
    w = rng.uniform(0.1, 1.0, m)
    by_hash = FeatureGroups.of(k, w)
    monkeypatch.setattr(density_module, 'TOL', dataclasses.replace(TOL, hash_rows_above=10 ** 9))
    by_unique = FeatureGroups.of(k, w)
    rows = np.column_stack([f, t])
    key = np.ascontiguousarray(rows).view(np.dtype((np.void, 40))).reshape(-1)
    assert by_hash.log_mass.size == by_unique.log_mass.size == np.unique(key).size
    # the same partition: a one-to-one map between the two numberings, and per group the same
    # members, features, t, mass and size
    pairs = np.unique(np.stack([by_hash.index, by_unique.index], 1), axis=0)
    assert pairs.shape[0] == by_hash.log_mass.size
    to_unique = np.empty(by_hash.log_mass.size, dtype=np.int64)
    to_unique[pairs[:, 0]] = pairs[:, 1]
    np.testing.assert_array_equal(by_hash.fc + by_hash.f_mean,
                                  (by_unique.fc + by_unique.f_mean)[to_unique])
    np.testing.assert_array_equal(by_hash.inv2t2, by_unique.inv2t2[to_unique])
    np.testing.assert_allclose(by_hash.log_mass, by_unique.log_mass[to_unique], rtol=1e-12)
    np.testing.assert_array_equal(by_hash.size, by_unique.size[to_unique])
    assert by_hash.index[5] != by_hash.index[0]                     # -0.0 and 0.0 apart
    assert by_hash.index[102] == by_hash.index[5] and by_hash.index[97] == by_hash.index[0]
    # numbered by first appearance: each new group is the next number
    first = np.flatnonzero(np.diff(np.maximum.accumulate(by_hash.index), prepend=-1))
    np.testing.assert_array_equal(by_hash.index[first], np.arange(by_hash.log_mass.size))
