# SPDX-License-Identifier: Apache-2.0
"""Experience store tests: WAL, persistence, validation, bounds, counters, refusals, exchange."""

import os
import re
import signal
import sqlite3
import sys

import numpy as np
from pegflex_learning import acks
from pegflex_learning.density import DensityConfig
from pegflex_learning.live import LiveDensity
from pegflex_learning.store import (Bounds, Experience, ExperienceArrays, ExperienceStore,
                                    open_store, OutOfBounds, StoreRefused)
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


def _fields(**kwargs) -> dict:
    fields = {'object_id': 'a', 'features': [0.1] * 3, 'cp': [0.5, 0.5, 0.5], 'success': True,
              'min_clearance': 0.002}
    fields.update(kwargs)
    return fields


def test_bounds_refuse_poisoned_values_and_name_them(tmp_path):
    with ExperienceStore(str(tmp_path / 'b.sqlite'), Bounds()) as store:
        store.add(Experience(**_fields()))
        for kwargs, field, text in (
                ({'cp': [100.0, -100.0, 50.0]}, 'cp.x', 'cp.x = 100.0 is outside the search box '
                                                        '[-0.5, 1.5]'),
                ({'cp': [0.5, 0.5, 1.6]}, 'cp.pitch', 'cp.pitch = 1.6'),
                ({'min_clearance': 1e9}, 'min_clearance', 'min_clearance = 1000000000.0 m is '
                                                          'outside [0, 0.05] m'),
                ({'min_clearance': 0.2, 'success': False}, 'min_clearance', '0.2 m'),
                ({'features': [0.1, 0.1, 10.5]}, 'features[2]', 'features[2] = 10.5 is outside '
                                                                '[0, 10.0]'),
                ({'features': [-0.1, 0.1, 0.1]}, 'features[0]', '-0.1')):
            with pytest.raises(OutOfBounds, match=re.escape(text)) as err:
                store.add(Experience(**_fields(**kwargs)))
            assert err.value.field == field
        store.add(Experience(**_fields(cp=[-0.5, 1.5, 1.5], min_clearance=0.05,
                                       features=[0.0, 10.0, 0.0])))   # bounds are inclusive
        bad = ExperienceArrays.from_experiences([Experience(**_fields()),
                                                 Experience(**_fields(min_clearance=1.0))])
        with pytest.raises(OutOfBounds, match=r'row 1'):
            store.add_arrays(bad)
        assert store.count() == 2 and store.integrity().sound
    with ExperienceStore(str(tmp_path / 'b.sqlite')) as store:   # no bounds: the core as before
        store.add(Experience(**_fields(features=[0.1, 0.1, 29.0])))
        assert store.count() == 3


def test_counter_is_kept_with_the_rows_and_differences_are_refused(tmp_path):
    path = tmp_path / 'c.sqlite'
    with ExperienceStore(str(path)) as store:
        assert store.created and not store.counter_initialised
        store.add_many([_exp(i) for i in range(1, 41)])
        store.add_arrays(ExperienceArrays.from_experiences([_exp(i) for i in range(41, 101)]))
        found = store.integrity()
        assert (found.quick_check, found.counter, found.rows) == ('ok', 100, 100)
    db = sqlite3.connect(str(path))
    db.execute('DELETE FROM experiences WHERE id > 44')
    db.commit()
    db.close()
    with pytest.raises(StoreRefused, match='100 experiences were acknowledged, 44 are stored '
                                           r'\(56 lost\)'):
        open_store(str(path))
    store, found = open_store(str(path), accept_loss=True)
    assert (found.counter, found.rows) == (100, 44)
    assert store.metadata()['accepted_loss'].startswith('counter 100, rows 44')
    store.close()
    store, found = open_store(str(path))
    assert found.sound and not store.created
    store.close()


def test_a_store_without_counter_opens_and_gets_one(tmp_path):
    path = tmp_path / 'v1.sqlite'
    with ExperienceStore(str(path)) as store:
        store.add_many([_exp(i) for i in range(1, 8)])
    db = sqlite3.connect(str(path))
    db.execute('DROP TABLE counter')
    db.execute("UPDATE meta SET value='1' WHERE key='schema_version'")
    db.commit()
    db.close()
    os.remove(f'{path}.acks')
    store, found = open_store(str(path))
    assert store.counter_initialised and (found.counter, found.rows) == (7, 7)
    assert store.acks_initialised and store.acks_path == f'{path}.acks'
    assert acks.parse(open(store.acks_path, 'rb').read()) == 7
    assert store.metadata()['schema_version'] == '2'
    store.close()
    with ExperienceStore(str(path)) as store:
        assert not store.counter_initialised and not store.acks_initialised


_ADD_AND_SLEEP = """
import sys, time
from pegflex_learning.store import Experience, ExperienceStore
store = ExperienceStore(sys.argv[1])
for i in range(100):
    store.add(Experience('strip', [0.1, 0.2, 0.3], [0.5, 0.5, 0.01 * i], i % 2 == 0, 0.001))
print('done', flush=True)
time.sleep(120)
"""


def test_commits_a_damaged_wal_drops_are_reported_as_lost(spawn, tmp_path):
    path = tmp_path / 'wal.sqlite'
    writer = spawn(sys.executable, '-c', _ADD_AND_SLEEP, path)
    writer.wait_for_output('done', 60)
    writer.popen.send_signal(signal.SIGKILL)      # no close, so the WAL is not checkpointed
    writer.popen.wait(10)
    wal = tmp_path / 'wal.sqlite-wal'
    size = wal.stat().st_size
    assert size > 100 * 4096, size                # every commit is still in the WAL
    with open(wal, 'r+b') as f:                   # damage one frame in the middle
        f.seek(size // 2)
        f.write(np.random.default_rng(3).bytes(64))
    with pytest.raises(StoreRefused) as refused:
        open_store(str(path))
    message = str(refused.value)
    m = re.search(r'100 experiences were acknowledged, (\d+) are stored \((\d+) lost\)',
                  message)
    assert m and 0 < int(m.group(1)) < 100 and int(m.group(2)) == 100 - int(m.group(1)), message
    assert 'damaged WAL' in message and 'wal.sqlite.acks' in message and '\n' not in message
    kept = int(m.group(1))
    store, found = open_store(str(path), accept_loss=True)
    assert (found.counter, found.rows, found.table_counter) == (100, kept, kept)
    assert store.metadata()['accepted_loss'].startswith(f'counter 100, rows {kept}')
    store.close()
    assert acks.parse(open(f'{path}.acks', 'rb').read()) == kept
    store, found = open_store(str(path))
    assert found.sound and (found.counter, found.rows) == (kept, kept)
    store.close()


def test_a_crash_between_commit_and_acks_append_is_not_a_loss(tmp_path):
    path = tmp_path / 'torn.sqlite'
    with ExperienceStore(str(path)) as store:
        for i in range(1, 11):
            store.add(_exp(i))
    sidecar = tmp_path / 'torn.sqlite.acks'
    data = sidecar.read_bytes()
    assert len(data) == 11 * acks.RECORD_SIZE and acks.parse(data) == 10
    sidecar.write_bytes(data[:-acks.RECORD_SIZE] + data[-acks.RECORD_SIZE:][:17])   # torn
    assert acks.parse(sidecar.read_bytes()) == 9
    store, found = open_store(str(path))
    assert found.sound and (found.counter, found.rows) == (10, 10)
    assert not store.acks_initialised
    store.close()
    assert sidecar.read_bytes() == acks.record(10)      # brought up to date, one record
    garbled = bytearray(acks.record(12))
    garbled[10] ^= 1                                    # a record whose crc fails is ignored
    assert acks.parse(acks.record(11) + bytes(garbled)) == 11
    (tmp_path / 'torn.sqlite').unlink()
    for name in ('torn.sqlite-wal', 'torn.sqlite-shm'):
        if (tmp_path / name).exists():
            (tmp_path / name).unlink()
    store, found = open_store(str(path))                # a new store over a stale .acks
    assert store.created and found.sound and found.counter == 0
    store.close()


def test_unusable_files_are_refused_with_the_reason(tmp_path):
    real = tmp_path / 'real.sqlite'
    with ExperienceStore(str(real)) as store:
        store.add_many([_exp(i, d=15) for i in range(1, 300)])
    data = bytearray(real.read_bytes())
    data[8192:16384] = np.random.default_rng(1).bytes(8192)
    real.write_bytes(bytes(data))
    (tmp_path / 'empty.sqlite').write_bytes(b'')
    (tmp_path / 'noise.sqlite').write_bytes(np.random.default_rng(2).bytes(4096))
    other = sqlite3.connect(str(tmp_path / 'other.sqlite'))
    other.execute('CREATE TABLE t (x)')
    other.commit()
    other.close()
    for name, text in (('nodir/s.sqlite', 'directory .* does not exist'),
                       ('empty.sqlite', '0 bytes, not a pegflex store'),
                       ('noise.sqlite', 'not an SQLite database'),
                       ('other.sqlite', 'not a pegflex experience store'),
                       ('real.sqlite', 'malformed|corrupt'),
                       ('.', 'is a directory')):
        with pytest.raises(StoreRefused, match=text):
            open_store(str(tmp_path / name))
    assert not (tmp_path / 'nodir').exists()
    assert (tmp_path / 'empty.sqlite').stat().st_size == 0   # never initialised over


def test_concurrent_records_commit_together_and_each_sees_its_own_count(tmp_path):
    import threading
    from pegflex_learning.density import DensityConfig
    from pegflex_learning.live import LiveDensity
    store = ExperienceStore(str(tmp_path / 'g.sqlite'))
    live = LiveDensity(store, DensityConfig())
    commits = []
    add_many = store.add_many

    def counting(exps):
        exps = list(exps)
        commits.append(len(exps))
        return add_many(exps)
    store.add_many = counting
    answers, errors = [], []
    gate = threading.Barrier(8)

    def worker(k):
        gate.wait()
        for i in range(25):
            try:
                answers.append(live.record(_exp(k * 100 + i, success=i % 5 != 0)))
            except ValueError as e:
                errors.append(e)
    threads = [threading.Thread(target=worker, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors and len(answers) == 200
    assert store.count() == 200 and live.experiences == 200
    assert live.particles == store.count(success=True) == 160
    assert sum(commits) == 200               # every experience in exactly one commit
    # each call reports the particle count right after its own experience: successes get
    # distinct counts 1..160, a failure repeats the count before it
    assert sorted(set(answers)) == list(range(1 if answers.count(0) == 0 else 0, 161))
    bad = Experience('x', np.zeros(5), np.full(3, 0.5), True, 0.001)   # wrong dimension
    with pytest.raises(ValueError):
        live.record(bad)
    assert store.count() == 200
    store.close()


def test_a_query_never_waits_for_a_commit_nor_an_insert_for_a_snapshot_build(tmp_path,
                                                                             monkeypatch):
    # the server answers queries and inserts from different threads: a query must not wait
    # behind a commit's fsync, an insert not behind the build of the density after the last one
    import threading
    from pegflex_learning.density import CompoundKDE, DensityConfig
    from pegflex_learning.live import LiveDensity
    store = ExperienceStore(str(tmp_path / 'w.sqlite'))
    live = LiveDensity(store, DensityConfig())
    live.record(_exp(1))
    before = live.snapshot()
    got = []

    def held(entered, release, call):
        def wrapper(*args):
            entered.set()
            assert release.wait(30)
            return call(*args)
        return wrapper
    in_commit, release = threading.Event(), threading.Event()
    monkeypatch.setattr(store, 'add_many', held(in_commit, release, store.add_many))
    writer = threading.Thread(target=live.record, args=(_exp(2),))
    writer.start()
    assert in_commit.wait(10)
    reader = threading.Thread(target=lambda: got.append(live.snapshot()))
    reader.start()
    reader.join(5)
    waited = reader.is_alive()
    release.set()
    writer.join(10)
    reader.join(10)
    assert not waited and got == [before]         # the committed particles, while it commits
    monkeypatch.undo()
    in_build, release = threading.Event(), threading.Event()
    monkeypatch.setattr(CompoundKDE, 'extended', held(in_build, release, CompoundKDE.extended))
    reader = threading.Thread(target=lambda: got.append(live.snapshot()))
    reader.start()
    assert in_build.wait(10)
    writer = threading.Thread(target=live.record, args=(_exp(3),))
    writer.start()
    writer.join(5)
    waited = writer.is_alive()
    release.set()
    reader.join(10)
    writer.join(10)
    assert not waited and store.count() == 3
    assert got[1].particles == 2                  # what was appended when the reader asked
    assert live.snapshot().particles == 3         # the next reader sees the insert
    store.close()


def test_a_recompression_during_a_snapshot_build_is_not_lost(tmp_path, monkeypatch):
    # a reader building the raw density while the server recompresses must not leave that
    # raw density as the answer for later readers: the next snapshot is the compressed one
    import threading
    from pegflex_learning.density import CompoundKDE, DensityConfig
    from pegflex_learning.live import LiveDensity
    store = ExperienceStore(str(tmp_path / 'r.sqlite'))
    live = LiveDensity(store, DensityConfig(), sparse_target=4)

    def one_object(i):      # one feature group: its particles can merge into few kernels
        return Experience('obj', np.full(3, 0.5), [0.1 + 0.02 * i, 0.5, 0.9], True, 0.001)
    for i in range(40):
        live.record(one_object(i))
    assert len(live.snapshot().kernels) == 40          # raw: nothing compressed yet
    live.record(one_object(40))
    entered, release = threading.Event(), threading.Event()
    extended = CompoundKDE.extended

    def held(self, kernels):
        entered.set()
        assert release.wait(30)
        return extended(self, kernels)
    monkeypatch.setattr(CompoundKDE, 'extended', held)
    got = []
    reader = threading.Thread(target=lambda: got.append(live.snapshot()))
    reader.start()
    assert entered.wait(10)
    assert live.recompress()                            # while the raw build is held
    release.set()
    reader.join(10)
    assert len(got[0].kernels) == 41                    # the reader got what it asked for
    snap = live.snapshot()
    assert snap.particles == 41 and len(snap.kernels) <= 4   # then the compressed density
    store.close()


def _open_and_read(path: str) -> int:
    with ExperienceStore(path) as store:
        return len(store.arrays())


def test_processes_opening_one_store_at_once_are_never_refused(tmp_path):
    # every open compacts the .acks file through a temporary file: with one shared temporary
    # name, a process renamed another's file away and was refused (No such file or directory)
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing
    path = str(tmp_path / 'shared.sqlite')
    with ExperienceStore(path) as store:
        store.add_many([_exp(i) for i in range(1, 6)])
    with ProcessPoolExecutor(4, mp_context=multiprocessing.get_context('spawn')) as pool:
        assert list(pool.map(_open_and_read, [path] * 400)) == [5] * 400
    assert sorted(os.listdir(tmp_path)) == ['shared.sqlite', 'shared.sqlite.acks']
    assert acks.parse(open(f'{path}.acks', 'rb').read()) == 5


def test_a_writer_keeps_its_count_when_another_opening_replaces_the_acks_file(tmp_path):
    path = str(tmp_path / 'two.sqlite')
    first = ExperienceStore(path)
    first.add_many([_exp(i) for i in range(1, 4)])
    second = ExperienceStore(path)          # its open rewrites .acks: first's handle is stale
    first.add(_exp(4))
    assert acks.parse(open(f'{path}.acks', 'rb').read()) == 4
    second.add(_exp(5))
    first.add(_exp(6))
    assert acks.parse(open(f'{path}.acks', 'rb').read()) == 6
    first.close()
    second.close()
    with ExperienceStore(path) as store:
        assert store.integrity().sound and store.integrity().counter == 6


def test_read_only_reads_and_never_writes(tmp_path):
    path = tmp_path / 'ro.sqlite'
    with ExperienceStore(str(path)) as store:
        store.add_many([_exp(i) for i in range(1, 8)])
        store.set_metadata('task', 'paper')
    sidecar = tmp_path / 'ro.sqlite.acks'
    before = (sidecar.stat().st_ino, sidecar.read_bytes(), path.read_bytes())
    with ExperienceStore(str(path), read_only=True) as store:
        assert store.read_only and len(store.arrays()) == 7 and store.count(success=True) == 7
        assert store.metadata()['task'] == 'paper' and store.feature_dimension == 3
        assert store.integrity().sound and store.integrity().counter == 7
        for write in (lambda: store.add(_exp(9)), lambda: store.add_many([_exp(9)]),
                      lambda: store.add_arrays(ExperienceArrays.from_experiences([_exp(9)])),
                      lambda: store.set_metadata('task', 'x'), store.accept_rows):
            with pytest.raises(StoreRefused, match='opened read-only'):
                write()
        assert store.count() == 7
    assert (sidecar.stat().st_ino, sidecar.read_bytes(), path.read_bytes()) == before
    with pytest.raises(StoreRefused, match='does not exist'):
        ExperienceStore(str(tmp_path / 'missing.sqlite'), read_only=True)
    assert not (tmp_path / 'missing.sqlite').exists()
    (tmp_path / 'empty.sqlite').write_bytes(b'')
    with pytest.raises(StoreRefused, match='0 bytes'):
        ExperienceStore(str(tmp_path / 'empty.sqlite'), read_only=True)
