# SPDX-License-Identifier: Apache-2.0
"""Experience store tests: WAL, persistence, failures kept, validation, import/export."""

import sqlite3

import numpy as np
from pegflex_learning.density import DensityConfig
from pegflex_learning.live import LiveDensity
from pegflex_learning.store import Experience, ExperienceStore
import pytest


def _exp(i: int, success: bool = True, d: int = 3) -> Experience:
    return Experience(f'obj{i % 2}', np.arange(d) * 0.1 + i, [0.1 * i, 0.5, 0.9], success,
                      0.001 * i, 'sim' if i % 3 else 'real')


def test_store_persists_successes_and_failures(tmp_path):
    path = tmp_path / 'sub' / 'store.sqlite'
    with ExperienceStore(str(path)) as store:
        assert store.feature_dimension is None
        assert store.add(_exp(1)) == 1
        assert store.add_many([_exp(2, False), _exp(3)]) == 2
        assert store.feature_dimension == 3
    mode = sqlite3.connect(str(path)).execute('PRAGMA journal_mode').fetchone()[0]
    assert mode == 'wal'
    with ExperienceStore(str(path)) as store:
        exps = store.experiences()
        assert [e.success for e in exps] == [True, False, True]
        assert store.count() == 3 and store.count(success=True) == 2
        np.testing.assert_allclose(exps[2].features, [3.0, 3.1, 3.2])
        np.testing.assert_allclose(exps[1].cp, [0.2, 0.5, 0.9])
        assert exps[0].source == 'sim' and exps[2].source == 'real'
        assert store.objects() == ['obj0', 'obj1']
        assert store.metadata()['feature_dimension'] == '3'


def test_store_rejects_invalid_and_batches_are_atomic(tmp_path):
    with ExperienceStore(str(tmp_path / 's.sqlite')) as store:
        store.add(_exp(1))
        with pytest.raises(ValueError, match='dimension 4'):
            store.add(_exp(2, d=4))
        with pytest.raises(ValueError, match='all or none|dimension'):
            store.add_many([_exp(5), _exp(6, d=2)])
        assert store.count() == 1
        for kwargs, text in (({'source': 'lab'}, 'source'), ({'min_clearance': -1.0}, '>= 0'),
                             ({'object_id': ''}, 'object_id'), ({'cp': [0, 1]}, 'cp')):
            fields = {'object_id': 'a', 'features': [0.0] * 3, 'cp': [0, 0, 0], 'success': True}
            fields.update(kwargs)
            with pytest.raises(ValueError, match=text):
                store.add(Experience(**fields))
        with pytest.raises(ValueError, match='finite'):
            Experience('a', [np.nan, 0, 0], [0, 0, 0], True)
        assert store.count() == 1


@pytest.mark.parametrize('ending', ['npz', 'csv'])
def test_export_import_round_trip(tmp_path, ending):
    src = ExperienceStore(str(tmp_path / 'a.sqlite'))
    src.add_many([_exp(i, success=i % 4 != 0) for i in range(1, 30)])
    out = str(tmp_path / f'data.{ending}')
    assert src.export(out) == 29
    dst = ExperienceStore(str(tmp_path / 'b.sqlite'))
    assert dst.import_(out) == 29
    a, b = src.arrays(), dst.arrays()
    np.testing.assert_array_equal(a.object_id, b.object_id)
    np.testing.assert_array_equal(a.features, b.features)
    np.testing.assert_array_equal(a.cp, b.cp)
    np.testing.assert_array_equal(a.success, b.success)
    np.testing.assert_array_equal(a.min_clearance, b.min_clearance)
    np.testing.assert_array_equal(a.source, b.source)
    np.testing.assert_array_equal(a.created_at, b.created_at)
    with pytest.raises(ValueError, match='.npz or .csv'):
        src.export(str(tmp_path / 'data.txt'))
    src.close()
    dst.close()


def test_live_density_counts_only_successes_and_reloads(tmp_path):
    path = str(tmp_path / 'live.sqlite')
    store = ExperienceStore(path)
    live = LiveDensity(store, DensityConfig())
    assert live.record(_exp(1)) == 1
    assert live.record(_exp(2, False)) == 1
    snap = live.snapshot()
    assert live.record(_exp(3)) == 2
    assert snap.particles == 1 and live.snapshot().particles == 2   # snapshots are immutable
    store.close()
    store = ExperienceStore(path)
    again = LiveDensity(store, DensityConfig(), sparse_target=1)
    assert again.particles == 2 and again.experiences == 3
    assert again.recompress() and len(again.snapshot().kernels) <= 2
    store.close()
