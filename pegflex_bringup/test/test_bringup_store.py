# SPDX-License-Identifier: Apache-2.0
"""prepare_store: the shipped dataset imported once into the cache, with its count."""

import os

from pegflex_bringup.store import prepare_store
from pegflex_learning import acks
from pegflex_learning.shipped import dataset_path
from pegflex_learning.store import ExperienceStore


def test_the_dataset_cache_is_a_whole_store_with_its_count_and_leaves_nothing_else(
        tmp_path, monkeypatch):
    monkeypatch.setenv('HOME', str(tmp_path))
    path = prepare_store('', dataset_path())
    cache = os.path.dirname(path)
    assert cache == str(tmp_path / '.cache' / 'pegflex')
    name = os.path.basename(path)

    def files():     # SQLite's own -wal and -shm aside
        return sorted(f for f in os.listdir(cache) if not f.endswith(('-wal', '-shm')))
    assert files() == [name, name + '.acks']            # no stray .partial files
    with ExperienceStore(path) as store:
        assert not store.acks_initialised        # its count came with it
        rows = store.count()
    assert rows > 0 and acks.parse(open(path + '.acks', 'rb').read()) == rows
    assert prepare_store('', dataset_path()) == path               # reused, not imported again
    assert files() == [name, name + '.acks']
