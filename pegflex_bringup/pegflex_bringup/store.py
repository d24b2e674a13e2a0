# SPDX-License-Identifier: Apache-2.0
"""
The cell's files and its experience store.

The share directory of this package, and the experience store the density server serves
(``store_path``, or the shipped dataset imported once into a cache).

Light on purpose (no node is imported): the launch file uses it before any node starts.
"""

import hashlib
import os

from pegflex_learning.store import ExperienceStore


class CellRefused(RuntimeError):
    """The cell cannot start; the message says why and what to do."""


def share_file(*parts: str) -> str:
    """Return a file of this package's share directory (or of the source tree)."""
    from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
    try:
        base = get_package_share_directory('pegflex_bringup')
    except PackageNotFoundError:
        base = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return os.path.join(base, *parts)


def prepare_store(store_path: str, dataset: str) -> str:
    """
    Return the store the density server serves, refusing a missing or empty one.

    An empty ``store_path`` means: the ``dataset`` file imported once into
    ``~/.cache/pegflex/<name>-<sha1>.sqlite`` (reused while the dataset is unchanged).
    """
    if store_path:
        path = os.path.expanduser(store_path)
        if not os.path.exists(path):
            raise CellRefused(f'store_path {path} does not exist; give an experience store '
                              'made by `sweep --store` or `density_tool import`, or leave '
                              'store_path empty to use the shipped dataset')
    else:
        if not os.path.exists(dataset):
            raise CellRefused(f'dataset {dataset} does not exist (expected an npz or CSV '
                              'export of an experience store)')
        with open(dataset, 'rb') as f:
            digest = hashlib.sha1(f.read()).hexdigest()[:12]
        cache = os.path.expanduser('~/.cache/pegflex')
        os.makedirs(cache, exist_ok=True)
        name = os.path.splitext(os.path.basename(dataset))[0]
        path = os.path.join(cache, f'{name}-{digest}.sqlite')
        if not os.path.exists(path):
            # Import into a private file, then rename: concurrent cells never see half a store.
            # Its .acks (the count of acknowledged experiences) goes with it, before the store:
            # renamed alone, the .acks stayed behind as a stray file and the cache was opened
            # as a store without its count.
            partial = f'{path}.{os.getpid()}.partial'
            with ExperienceStore(partial) as store:
                store.import_(dataset)
                acks = store.acks_path
            os.replace(acks, path + '.acks')
            os.replace(partial, path)
    with ExperienceStore(path, read_only=True) as store:
        successes = store.count(success=True)
    if successes == 0:
        raise CellRefused(f'the experience store {path} holds no successful experience: the '
                          'density would be empty; run the sweep first (see README)')
    return path
