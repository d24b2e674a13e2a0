# SPDX-License-Identifier: Apache-2.0
"""Many feature groups (#16): the k-d tree support, the multi-group search, its caches."""

import dataclasses

from learning_oracle import brute_force_argmax
import numpy as np
from pegflex_learning import density as density_module
from pegflex_learning.density import CompoundKDE, DensityConfig, QueryError, TOL
from pegflex_learning.synthetic import many_objects, select
import pytest

CONFIG = DensityConfig(sigma_p=0.05, sigma_o=0.1)


def _kde(n, objects, seed, spacing=0.0, jitter=0.0, dimension=3, config=CONFIG):
    a = many_objects(n, objects, dimension=dimension, spacing=spacing, seed=seed, jitter=jitter)
    return a, CompoundKDE.from_particles(a.object_id, a.features, a.cp, a.min_clearance, config)


def _queries(a, rng, count):
    """Return features at objects (+ small noise) and halfway between two objects."""
    out = []
    for q in range(count):
        i, j = rng.integers(0, len(a), 2)
        if q % 2:
            out.append(0.5 * (a.features[i] + a.features[j]))
        else:
            out.append(a.features[i] + rng.normal(0.0, 0.01, a.features.shape[1]))
    return out


def _brute(monkeypatch):
    """Make every density scan its groups (no k-d tree), as before #16."""
    monkeypatch.setattr(density_module, 'TOL', dataclasses.replace(TOL, index_above=10 ** 9))


def _assert_exact(kde, f0, result, points=25):
    grid_cp, grid_density, step = brute_force_argmax(kde, f0, points=points)
    assert result.density >= grid_density * (1.0 - 1e-9)
    shift = np.abs(kde.config.box.standardise(grid_cp) - result.u).max()
    if shift > step + 1e-9:     # a near-tie of two modes only (see test_learning_density)
        box = kde.config.box
        near = np.clip(np.round(result.u / step) * step + step * np.stack(np.meshgrid(
            *[[-1, 0, 1]] * 3, indexing='ij'), -1).reshape(-1, 3), 0.0, 1.0)
        assert kde.density(box.unstandardise(near), f0).max() >= 0.97 * grid_density
    assert result.density == pytest.approx(kde.density(result.cp[None], f0)[0], rel=1e-9)


@pytest.mark.parametrize('case', [
    {'n': 6000, 'objects': 150, 'seed': 1},                    # features uniform in [0, 1]^3
    {'n': 6000, 'objects': 200, 'seed': 2, 'spacing': 0.15},   # lattice closer than 2 sigma_o
    {'n': 3000, 'objects': 3, 'seed': 3, 'jitter': 0.01},      # per-particle features
    {'n': 4000, 'objects': 100, 'seed': 4, 'dimension': 6, 'jitter': 0.002},
])
def test_tree_support_is_the_scan_support(case, monkeypatch):
    a, kde = _kde(**case)
    assert kde.feature_index() is not None
    rng = np.random.default_rng(case['seed'])
    feats = _queries(a, rng, 12)
    got = [kde._active(kde.check_features(f0)) for f0 in feats]
    _brute(monkeypatch)
    _, scan = _kde(**case)
    assert scan.feature_index() is None
    for f0, (gidx, lf) in zip(feats, got):
        lf_all, active = scan._support(f0)
        np.testing.assert_array_equal(gidx, np.flatnonzero(active))
        np.testing.assert_allclose(lf, lf_all[active], rtol=1e-12, atol=1e-12)
        # the conditional other packages sample from is the same, kernel by kernel
        monkeypatch.undo()
        cond = kde.conditional(f0)
        _brute(monkeypatch)
        ref = scan.conditional(f0)
        np.testing.assert_array_equal(cond.u, ref.u)
        np.testing.assert_allclose(cond.a, ref.a, rtol=1e-12)


def test_tree_support_refuses_far_features_like_the_scan():
    a, kde = _kde(3000, 100, 5)
    far = a.features[0] + 100.0
    with pytest.raises(QueryError) as e:
        kde.query(far)
    assert e.value.code == 'no_support'
    # the dropped groups carry less than the stated fraction of the mass (the bound)
    f0 = 0.5 * (a.features[0] + a.features[-1])
    gidx, _ = kde._active(f0)
    g = kde.groups()
    mass = np.exp(g.log_mass + g.log_factor(f0))
    dropped = np.ones(mass.size, dtype=bool)
    dropped[gidx] = False
    assert dropped.any() and mass[dropped].sum() < TOL.active_fraction * mass.sum()


@pytest.mark.parametrize('case', [
    {'n': 5000, 'objects': 20, 'seed': 11},
    {'n': 8000, 'objects': 200, 'seed': 12, 'spacing': 0.15},
    {'n': 4000, 'objects': 3, 'seed': 13, 'jitter': 0.02},     # per-particle: no grids
    {'n': 5000, 'objects': 40, 'seed': 14, 'jitter': 0.01},
    {'n': 5000, 'objects': 20, 'seed': 15,
     'config': DensityConfig(sigma_p=0.08, sigma_o=0.1, weighting='equal')},
])
def test_multi_group_answers_agree_with_brute_force(case):
    a, kde = _kde(**case)
    rng = np.random.default_rng(case['seed'])
    ran = 0
    for f0 in _queries(a, rng, 6):
        gidx, _ = kde._active(kde.check_features(f0))
        result = kde.query(f0)
        if gidx.size > 1:
            assert result.kernels == int(kde.groups().size[gidx].sum()) > TOL.merge_above
            ran += 1
        # a 21^3 grid (step 0.05 = sigma_p): the oracle's cost is the suite's largest; the
        # answer must still reach the best node and lie within one step of it
        _assert_exact(kde, f0, result, points=21)
    assert ran >= 3                     # most of the queries took the multi-group path
    if case.get('jitter', 0) >= 0.02:
        assert kde._group_grids() is None      # too many groups to keep grids: binned path


@pytest.mark.parametrize('case', [
    {'n': 6000, 'objects': 3, 'seed': 70, 'jitter': 0.004, 'dimension': 10},
    {'n': 6000, 'objects': 60, 'seed': 71, 'jitter': 0.01},     # many clusters: one block
    {'n': 5000, 'objects': 30, 'seed': 72, 'jitter': 0.02, 'spacing': 0.15,
     'config': DensityConfig(sigma_p=0.05, sigma_o=0.1, weighting='equal')},
])
def test_per_particle_features_by_object_answer_as_the_multi_group_path(case, monkeypatch):
    a, kde = _kde(**case)
    assert kde._object_clusters() is not None
    monkeypatch.setattr(density_module, 'TOL', dataclasses.replace(TOL, cluster_groups=2.0))
    _, ref = _kde(**case)
    assert ref._object_clusters() is None
    monkeypatch.undo()
    rng = np.random.default_rng(case['seed'])
    runs = 0
    for f0 in _queries(a, rng, 8):
        got = kde.query(f0)
        monkeypatch.setattr(density_module, 'TOL', dataclasses.replace(TOL, cluster_groups=2.0))
        want = ref.query(f0)
        gidx, _ = ref._active(ref.check_features(f0))
        monkeypatch.undo()
        # the same particles kept (the rule's), the same maximum to the polish's tolerance
        assert (got.particles, got.kernels) == (want.particles, want.kernels)
        assert got.kernels == int(ref.groups().size[gidx].sum())
        assert got.density == pytest.approx(want.density, rel=1e-7)
        np.testing.assert_allclose(got.u, want.u, atol=1e-4)
        objects = np.unique(kde.kernels.obj[np.isin(ref.groups().index, gidx)]).size
        runs = max(runs, objects)
    if case['objects'] > 3:
        assert runs > TOL.cluster_runs           # some query gathered its clusters into one
    _assert_exact(kde, f0, got, points=21)
    with pytest.raises(QueryError) as e:
        kde.query(a.features[0] + 100.0)
    assert e.value.code == 'no_support' and 'sigma_o away' in str(e.value)


def test_particles_sharing_features_answer_by_object_as_the_multi_group_path(
        tmp_path, monkeypatch):
    # the truncation rule is per feature group: a store whose scans each gave two particles
    # (groups of two), and a density extended by rows that repeat particles' features (they
    # join those particles' groups), keep the multi-group path's particles and answers
    from pegflex_learning.store import Experience
    a = many_objects(6000, 3, seed=71, jitter=0.01)
    a.features[1::2] = a.features[0::2]
    pairs = CompoundKDE.from_particles(a.object_id, a.features, a.cp, a.min_clearance, CONFIG)
    assert pairs._object_clusters() is not None
    b = many_objects(4000, 3, seed=72, jitter=0.01)
    store, live, snap = _live(tmp_path, b)
    snap.warm()
    for i in (5, 6, 2000):
        live.record(Experience(str(b.object_id[i]), b.features[i], [0.5, 0.5, 0.5], True, 0.004))
    ext = live.snapshot()
    assert ext._clusters is snap._clusters
    s = store.arrays()
    monkeypatch.setattr(density_module, 'TOL', dataclasses.replace(TOL, cluster_groups=2.0))
    refs = [CompoundKDE.from_particles(a.object_id, a.features, a.cp, a.min_clearance, CONFIG),
            CompoundKDE.from_particles(s.object_id[s.success], s.features[s.success],
                                       s.cp[s.success], s.min_clearance[s.success], CONFIG)]
    monkeypatch.undo()
    for kde, ref, rows in ((pairs, refs[0], a), (ext, refs[1], b)):
        for f0 in _queries(rows, np.random.default_rng(72), 8):
            got = kde.query(f0)
            monkeypatch.setattr(density_module, 'TOL',
                                dataclasses.replace(TOL, cluster_groups=2.0))
            want = ref.query(f0)
            monkeypatch.undo()
            assert (got.particles, got.kernels) == (want.particles, want.kernels)
            assert got.density == pytest.approx(want.density, rel=1e-7)
            np.testing.assert_allclose(got.u, want.u, atol=1e-4)
    store.close()


@pytest.mark.parametrize('seed', range(3))
def test_multi_group_path_keeps_the_previous_answers(seed):
    # the previous search (one conditional, plateau search) and the new path find the same
    # maximum: both stop when their steps fall below TOL.polish_tolerance (1e-5 box units),
    # so the points agree within 10 tolerances and the densities within 1e-7 (a point 1e-5
    # off a maximum of width s = 0.05 loses about (1e-5 / s)^2 / 2 = 2e-8 of its density)
    a, kde = _kde(6000, 30, 20 + seed, spacing=0.12)
    for f0 in _queries(a, np.random.default_rng(seed), 6):
        f0 = kde.check_features(f0)
        gidx, lf = kde._active(f0)
        new, old = kde.query(f0), kde._general_query(gidx, lf)
        assert new.density >= old.density * (1.0 - 1e-7)
        if new.density <= old.density * (1.0 + 1e-6):   # not a better mode of a near-tie
            assert np.abs(new.u - old.u).max() <= 1e-4
        assert (new.particles, new.kernels) == (old.particles, old.kernels)
        assert new.expected_clearance == pytest.approx(
            old.expected_clearance, rel=1e-3 if np.abs(new.u - old.u).max() <= 1e-4 else 1.0)


def test_cached_kernel_order_gives_the_same_answer():
    a, kde = _kde(5000, 40, 30)
    feats = _queries(a, np.random.default_rng(30), 12)
    first = [kde.query(f0) for f0 in feats]
    by_group = kde._sorted
    assert by_group is not None and by_group.main.ids.size == int(kde._positive.sum())
    assert by_group.tail is None                # a fresh density: one block
    # each group's run holds exactly its positive-weight kernels
    g = kde.groups()
    np.testing.assert_array_equal(np.diff(by_group.main.start), g.size)
    cold = _kde(5000, 40, 30)[1]
    for f0, r in zip(feats[::-1], first[::-1]):
        again, fresh = kde.query(f0), cold.query(f0)
        np.testing.assert_array_equal(again.u, r.u)
        assert again.density == r.density
        np.testing.assert_allclose(fresh.u, r.u, atol=1e-12)
    assert kde._sorted is by_group            # built once per density


def test_sparse_binning_is_the_direct_binning():
    from pegflex_learning.mode_search import node_binning, node_grids, smooth_nodes
    rng = np.random.default_rng(60)
    u = rng.uniform(-0.3, 1.3, (3000, 3))     # some beyond the padded grid
    heights = rng.uniform(0.0, 2.0, 3000)
    for s, n in ((0.05, 20), (0.08, 13)):
        p, big = node_binning(u, s, n)
        got = smooth_nodes((p @ heights).reshape(1, big, big, big), s, n)[0]
        want = node_grids(u, heights, np.zeros(3000, dtype=np.int64), 1, s, n)[0]
        # both smoothed in float32 (mode_search.smooth_nodes): the binned grids, equal to
        # ~1e-16, may round one float32 step apart
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6 * want.max())


def _live(tmp_path, a, config=CONFIG):
    """Return (store, LiveDensity, its first snapshot) over the rows ``a`` in a new store."""
    from pegflex_learning.live import LiveDensity
    from pegflex_learning.store import ExperienceStore
    store = ExperienceStore(str(tmp_path / 'store.sqlite'))
    store.add_arrays(a)
    live = LiveDensity(store, config)
    return store, live, live.snapshot()


@pytest.mark.parametrize('by_object', [True, False])
def test_an_extended_per_particle_density_answers_as_a_fresh_one(by_object, tmp_path):
    # by_object: 3 objects whose particles each carry their own features (the kernels by
    # object, clusters.py); else every particle its own object (too many objects to cluster:
    # the multi-group path's binned start grid)
    from pegflex_learning.store import Experience
    a = many_objects(4000, 3, seed=50, jitter=0.02)
    if not by_object:
        a.object_id[:] = np.array([f'p-{i}' for i in range(len(a))])
    store, live, snap = _live(tmp_path, a)
    snap.warm()
    if by_object:
        assert snap._object_clusters() is not None and snap._bins is None
    else:       # too many groups to keep grids: binned
        assert snap._object_clusters() is None
        assert snap._group_grids() is None and snap._bins is not None
    rng = np.random.default_rng(50)
    for i in range(3):              # new particles, each its own features: a scanned tail
        f = a.features[rng.integers(len(a))] + rng.normal(0.0, 0.01, 3)
        live.record(Experience(f'obj-{i}', np.maximum(f, 0.0), rng.uniform(0.3, 0.7, 3), True,
                               0.003))
    ext = live.snapshot()
    if by_object:
        assert ext._clusters is snap._clusters and ext._clusters.count < len(ext.kernels)
    else:
        assert ext._bins is snap._bins and ext._bins[2] < len(ext.kernels)
    s = store.arrays()
    fresh = CompoundKDE.from_particles(s.object_id[s.success], s.features[s.success],
                                       s.cp[s.success], s.min_clearance[s.success], CONFIG)
    ran = 0
    for f0 in _queries(a, rng, 6):
        gidx, _ = fresh._active(fresh.check_features(f0))
        got, want = ext.query(f0), fresh.query(f0)
        ran += gidx.size > 1
        assert got.density == pytest.approx(want.density, rel=1e-9)
        # the polish's float32 moment sums add the blocks (main, tail) in another order: the
        # point it converges to moves by ~1e-7 (moment_point), far below TOL.polish_tolerance
        np.testing.assert_allclose(got.u, want.u, atol=1e-6)
        assert (got.particles, got.kernels) == (want.particles, want.kernels)
        _assert_exact(ext, f0, got)
    assert ran >= 3
    store.close()


def _append(a, b):
    from pegflex_learning.store import ExperienceArrays
    return ExperienceArrays(*(np.concatenate([getattr(a, k), getattr(b, k)]) for k in (
        'object_id', 'features', 'cp', 'success', 'min_clearance', 'source', 'created_at')))


@pytest.mark.parametrize('weighting', ['clearance', 'equal'])
def test_an_extended_density_answers_as_a_fresh_one(weighting, tmp_path):
    from pegflex_learning.store import Experience
    config = DensityConfig(sigma_p=0.05, sigma_o=0.1, weighting=weighting)
    a = many_objects(6000, 100, spacing=0.15, seed=40)
    store, live, snap = _live(tmp_path, a, config)
    snap.warm(1000)
    feats = _queries(a, np.random.default_rng(40), 8)
    for f0 in feats:
        snap.query(f0)
    rng = np.random.default_rng(41)
    # into an existing object, a new object with new features, an existing object at zero
    # clearance, a new object sharing an existing object's features
    adds = [Experience('obj-0', a.features[0], [0.5, 0.5, 0.5], True, 0.004),
            Experience('new-1', [0.31, 0.29, 0.33], [0.2, 0.8, 0.4], True, 0.002),
            Experience(str(a.object_id[-1]), a.features[-1], [0.7, 0.3, 0.6], True, 0.0),
            Experience('new-2', a.features[len(a) // 2], [0.4, 0.4, 0.9], True, 0.003),
            Experience('obj-5', a.features[0], [0.1, 0.1, 0.1], False, 0.0)]
    rows = a
    for exp in adds:
        live.record(exp)
        if exp.success:
            rows = _append(rows, ExperienceArrays_from(exp))
        ext = live.snapshot()
        assert (ext is not snap) == exp.success and ext.particles == int(rows.success.sum())
        fresh = CompoundKDE.from_particles(rows.object_id[rows.success],
                                           rows.features[rows.success], rows.cp[rows.success],
                                           rows.min_clearance[rows.success], config)
        probe = feats + [np.asarray(exp.features) + rng.normal(0.0, 0.01, 3)]
        for f0 in probe:
            got, want = ext.query(f0), fresh.query(f0)
            assert got.density == pytest.approx(want.density, rel=1e-9)
            np.testing.assert_allclose(got.u, want.u, atol=1e-6)    # float32 sums: as above
            assert (got.particles, got.kernels) == (want.particles, want.kernels)
        snap = ext
    kept = len(ext._modes)
    assert kept > 0                       # modes of untouched groups carried over
    store.close()


def test_an_insert_keeps_the_main_block_and_answers_as_a_fresh_density(tmp_path, monkeypatch):
    from pegflex_learning.store import Experience
    a = many_objects(6000, 60, spacing=0.15, seed=44)
    twin = select(a, np.flatnonzero(a.object_id == 'obj-7')[:20])
    twin.object_id[:] = 'twin-7'        # a second object with obj-7's features: one group
    twin.cp[:] += 0.05
    a = _append(a, twin)
    zero = a.object_id == 'obj-3'
    a.min_clearance[zero] = 0.0         # eq. 14 weighs this object's particles by count
    store, live, snap = _live(tmp_path, a)
    feats = _queries(a, np.random.default_rng(44), 8)
    for f0 in feats:
        snap.query(f0)
    main = snap._sorted.main
    g3 = int(snap.groups().index[np.flatnonzero(zero)[0]])
    g7 = int(snap.groups().index[np.flatnonzero(a.object_id == 'obj-7')[0]])
    # obj-3's first clearance > 0 (its weights switch from counts to clearances: moved to the
    # tail; the group of obj-7 and twin-7 is moved too, its objects' weights scale apart), a
    # new object sharing obj-1's features (its group's main kernels are obj-1's: shifted in
    # place), a row of obj-1, then a tail too long (rebuilt in full)
    adds = [Experience('obj-3', a.features[zero][0], [0.5, 0.5, 0.5], True, 0.003),
            Experience('new-1', a.features[a.object_id == 'obj-1'][0], [0.3, 0.6, 0.5], True,
                       0.002),
            Experience('obj-1', a.features[a.object_id == 'obj-1'][0], [0.6, 0.4, 0.5], True,
                       0.004),
            Experience('obj-2', a.features[a.object_id == 'obj-2'][0], [0.4, 0.5, 0.6], True,
                       0.001)]
    rows = a
    for i, exp in enumerate(adds):
        if i == len(adds) - 1:
            monkeypatch.setattr(density_module, 'TOL', dataclasses.replace(
                TOL, tail_kernels=0, tail_fraction=0.0))
        live.record(exp)
        rows = _append(rows, ExperienceArrays_from(exp))
        ext = live.snapshot()
        blocks = ext._sorted
        if i < len(adds) - 1:
            assert blocks is not None and blocks.main is main     # carried over
            assert blocks.shift[g3] == -np.inf                     # moved to the tail
            assert blocks.shift[g7] == -np.inf
            assert np.isfinite(blocks.shift[[g for g in range(len(blocks.shift))
                                             if g not in (g3, g7)]]).all()
        else:
            assert blocks is None             # rebuilt in full on first use
        fresh = CompoundKDE.from_particles(rows.object_id[rows.success],
                                           rows.features[rows.success], rows.cp[rows.success],
                                           rows.min_clearance[rows.success], CONFIG)
        if blocks is not None:  # the tail: the positive-weight rows added or of moved groups
            moved = np.isin(rows.object_id, ['obj-3', 'obj-7', 'twin-7'])
            moved[len(a):] = True
            assert blocks.tail_size == int((moved & (fresh.weights > 0)).sum())
            assert blocks.tail_size < 300     # obj-3's old rows weigh 0 now (clearance 0)
        for f0 in feats + [np.asarray(exp.features) + 0.003]:
            got, want = ext.query(f0), fresh.query(f0)
            # the same maximum, each found to TOL.polish_tolerance (1e-5 box units) from starts
            # that differ in float32's last bits (the start grid summed from shared and redone
            # rows): the points within 10 tolerances, the densities within 1e-7 (a point 1e-5
            # off a maximum of width s = 0.05 loses about 2e-8 of its density)
            assert got.density == pytest.approx(want.density, rel=1e-7)
            np.testing.assert_allclose(got.u, want.u, atol=1e-4)
            assert (got.particles, got.kernels) == (want.particles, want.kernels)
        if i == len(adds) - 1:
            assert ext._sorted.main is not main and ext._sorted.tail is None
        snap = ext
    store.close()


def test_an_insert_of_zero_weight_keeps_the_blocks_without_a_tail(tmp_path):
    from pegflex_learning.store import Experience
    a = many_objects(3000, 30, spacing=0.15, seed=45)
    store, live, snap = _live(tmp_path, a)
    feats = _queries(a, np.random.default_rng(45), 6)
    for f0 in feats:
        snap.query(f0)
    # a success at clearance 0 of an object whose clearance sum is > 0: eq. 14 weighs it 0
    live.record(Experience('obj-2', a.features[a.object_id == 'obj-2'][0], [0.5, 0.5, 0.5],
                           True, 0.0))
    ext = live.snapshot()
    assert ext._sorted.main is snap._sorted.main and ext._sorted.tail is None
    assert not ext._sorted.shift[np.isfinite(ext._sorted.shift)].any()
    for f0 in feats:        # the same kernels and weights (its start grid redone: see above)
        got, want = ext.query(f0), snap.query(f0)
        assert got.density == pytest.approx(want.density, rel=1e-7)
        np.testing.assert_allclose(got.u, want.u, atol=1e-4)
        assert (got.particles, got.kernels) == (want.particles, want.kernels)
    store.close()


def test_start_grids_with_redone_rows_combine_as_one_array():
    from pegflex_learning.density import _GroupGrids
    rng = np.random.default_rng(80)
    dense = rng.random((40, 27)).astype(np.float32)
    grids = _GroupGrids.of(dense.copy(), 2)
    for step in range(30):              # some rows redone, sometimes a new group
        size = dense.shape[0] + (step % 3 == 0)
        redo = np.unique(np.append(rng.integers(0, dense.shape[0], 2), size - 1))
        rows = rng.random((redo.size, 27)).astype(np.float32)
        dense = np.vstack([dense, np.zeros((size - dense.shape[0], 27), np.float32)])
        dense[redo] = rows
        before = grids
        grids = grids.updated(size, redo, rows)
        assert grids.rows is before.rows or grids.redone.shape[0] == 0   # shared, or one again
        for k in (3, 30):               # a few heavy groups, or most (every row's product)
            gidx = np.sort(rng.choice(size, k, replace=False))
            rel = rng.random(k).astype(np.float32)
            np.testing.assert_allclose(grids.combined(gidx, rel), rel @ dense[gidx], rtol=1e-5)
    assert grids.redone.shape[0] <= 16


def ExperienceArrays_from(exp):  # noqa: N802 - a column view of one experience
    from pegflex_learning.store import ExperienceArrays
    return ExperienceArrays.from_experiences([exp])


def test_the_truncation_rule_in_float32_keeps_the_float64_rules_groups():
    from pegflex_learning.density import carries_weight
    rng = np.random.default_rng(70)
    for size in (5000, 100000):
        log_mass = rng.normal(0.0, 6.0, size) - rng.exponential(20.0, size)
        log_mass[rng.integers(0, size, 10)] = -np.inf           # groups of weight 0
        got = carries_weight(log_mass, size)
        rel = np.exp(log_mass - log_mass.max())                 # the rule in float64
        threshold = TOL.active_fraction * rel.sum() / size
        want = rel > threshold
        near = np.abs(rel / threshold - 1.0) < 1e-5             # float32 may differ only here
        np.testing.assert_array_equal(got[~near], want[~near])
        assert want.sum() > 100 and (~want).sum() > 100        # the rule cut something
    with pytest.raises(QueryError):
        carries_weight(np.full(3000, -np.inf), 3000)
