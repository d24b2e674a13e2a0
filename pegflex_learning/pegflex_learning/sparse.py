# SPDX-License-Identifier: Apache-2.0
"""
Sparse density (paper 4.1): fewer kernels with larger bandwidths.

The successful cps of one object form near-convex clouds, so neighbouring particles can be
merged. Particles are grouped by object, by feature cell and by cp cell of edge ``h`` (box
units); ``h`` is found by bisection so that the number of groups just reaches the target.
Each group becomes one kernel by moment matching under the weighting's particle weights
(clearance or count): mean at the weighted centroid, isotropic variance
``s^2 = mean(s_i^2) + mean |u_i - mu|^2 / 3`` (and likewise ``t^2`` over the d features), count
and clearance sums carried along, so eq. 14 weights of the merged kernels equal the sums of
their members' weights.
"""

import math
from typing import Dict, List, Sequence

import numpy as np

from .density import CompoundKDE, Kernels


def _group_keys(k: Kernels, h: float, fkey: np.ndarray) -> np.ndarray:
    cells = int(math.ceil(1.0 / h)) + 3
    c = np.clip(np.floor(k.u / h).astype(np.int64) + 1, 0, cells - 1)
    return (((k.obj * (int(fkey.max()) + 1) + fkey) * cells + c[:, 0]) * cells
            + c[:, 1]) * cells + c[:, 2]


def _row_keys(cells: np.ndarray) -> np.ndarray:
    """
    Return each row's index among the distinct rows of ``cells`` (n, d), sorted as rows.

    What ``np.unique(cells, axis=0, return_inverse=True)[1]`` returns, without its sort of n
    rows as structured records (2.7-4.2 s for 1M rows of 10): the rows are hashed to one
    int64 each (a wrapping multiply-add), told apart by ``np.unique`` of the hashes, checked
    (a collision falls back to ``np.unique`` of the rows), and the few distinct rows ranked
    with ``np.lexsort``. Written here: numpy has no hashed unique of rows.
    """
    if cells.shape[1] == 0:
        return np.zeros(cells.shape[0], dtype=np.int64)
    odd = np.random.default_rng(0).integers(1, 2 ** 62, cells.shape[1], dtype=np.int64) | 1
    with np.errstate(over='ignore'):
        hashes = (cells * odd).sum(axis=1)                  # int64: wraps, as a hash may
    _, first, inverse = np.unique(hashes, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    distinct = cells[first]
    if not np.array_equal(distinct[inverse], cells):        # two cells share a hash
        return np.unique(cells, axis=0, return_inverse=True)[1].reshape(-1)
    rank = np.empty(first.size, dtype=np.int64)
    rank[np.lexsort(distinct.T[::-1])] = np.arange(first.size)
    return rank[inverse]


def compress(kde: CompoundKDE, target: int) -> CompoundKDE:
    """
    Return a density with at most about ``target`` kernels (``kde`` itself if it has fewer).

    :param kde: the density to compress.
    :param target: the number of kernels wanted (>= 1).
    """
    k = kde.kernels
    if target < 1:
        raise ValueError(f'target must be >= 1 kernel, got {target}')
    if len(k) <= target:
        return kde
    cfg = kde.config
    fkey = _row_keys(np.round(k.f / (0.5 * cfg.sigma_o)).astype(np.int64))
    lo, hi = 1e-4, 2.0
    if np.unique(_group_keys(k, lo, fkey)).size <= target:
        hi = lo
    for _ in range(30):
        if hi / lo < 1.02:
            break
        mid = math.sqrt(lo * hi)
        if np.unique(_group_keys(k, mid, fkey)).size <= target:
            hi = mid
        else:
            lo = mid
    _, group = np.unique(_group_keys(k, hi, fkey), return_inverse=True)
    return CompoundKDE(merge(k, group.reshape(-1), cfg.weighting), cfg)


def merge(k: Kernels, group: np.ndarray, weighting: str) -> Kernels:
    """Merge kernels sharing a group index into one each (moment matching)."""
    g = int(group.max()) + 1
    if weighting == 'clearance':
        # an object whose clearances are all zero weighs its particles by count
        n_obj = int(k.obj.max()) + 1
        c_obj = np.bincount(k.obj, weights=k.csum, minlength=n_obj)
        q = np.where(c_obj[k.obj] > 0, k.csum, k.count)
    else:
        q = k.count
    qs = np.bincount(group, weights=q, minlength=g)
    empty = qs <= 0
    if empty.any():       # groups whose members all weigh 0: moments by count
        q = np.where(empty[group], k.count, q)
        qs = np.bincount(group, weights=q, minlength=g)

    def mean(values: np.ndarray) -> np.ndarray:
        return np.stack([np.bincount(group, weights=q * values[:, j], minlength=g)
                         for j in range(values.shape[1])], axis=1) / qs[:, None]

    mu = mean(k.u)
    du = ((k.u - mu[group]) ** 2).sum(1) / 3.0
    s2 = np.bincount(group, weights=q * (k.s ** 2 + du), minlength=g) / qs
    mf = mean(k.f)
    df = ((k.f - mf[group]) ** 2).sum(1) / max(1, k.f.shape[1])
    t2 = np.bincount(group, weights=q * (k.t ** 2 + df), minlength=g) / qs
    first = np.zeros(g, dtype=np.int64)
    first[group[::-1]] = np.arange(group.size)[::-1]
    return Kernels(mu, mf, np.sqrt(s2), np.sqrt(t2), k.obj[first],
                   np.bincount(group, weights=k.count, minlength=g),
                   np.bincount(group, weights=k.csum, minlength=g))


def l2_difference(a: CompoundKDE, b: CompoundKDE, f0: Sequence[float],
                  points: int = 33) -> float:
    """Return ||d_a(., f0) - d_b(., f0)||_2 / ||d_a(., f0)||_2 over the search box (grid)."""
    g = (np.arange(points) + 0.5) / points
    grid = np.stack(np.meshgrid(g, g, g, indexing='ij'), axis=-1).reshape(-1, 3)
    cp = a.config.box.unstandardise(grid)
    da = a.density(cp, f0)
    db = b.density(cp, f0)
    return float(np.linalg.norm(da - db) / np.linalg.norm(da))


def study(kde: CompoundKDE, f0: Sequence[float], targets: Sequence[int]) -> List[Dict]:
    """
    Return one row per target: kernels, compression ratio, argmax shift and L2 difference.

    The argmax shift is the max-norm distance in box units between the sparse and the full
    density's cp*; the L2 difference is :func:`l2_difference` (relative).
    """
    import time
    full = kde.query(f0)
    rows = []
    for target in targets:
        t0 = time.perf_counter()
        sp = compress(kde, target)
        t1 = time.perf_counter()
        res = sp.query(f0)
        t2 = time.perf_counter()
        rows.append({'target': int(target), 'kernels': len(sp.kernels),
                     'ratio': kde.particles / max(1, len(sp.kernels)),
                     'argmax_shift': float(np.abs(res.u - full.u).max()),
                     'l2_difference': l2_difference(kde, sp, f0),
                     'compress_s': t1 - t0, 'query_ms': (t2 - t1) * 1e3})
    return rows
