# SPDX-License-Identifier: Apache-2.0
"""
Per-particle features by object (#16): a query touches only the objects near its f0.

The kernels of a store whose particles carry their own features, kept object by object.

Online learning gives every particle its own, slightly noisy feature vector (each scan of an
object differs a little), so nearly every feature group holds one particle: the group-level
support, start grids and kernel blocks of the multi-group path (``density``) then cost one
pass over every particle per query. Here the particles of an object form one cluster with a
centre ``f_c`` (their mean) and a reach ``r_c = max_i |f_i - f_c|``. A particle's feature
factor is computed from its offset ``delta_i = f_i - f_c`` (one product per cluster, no
cancellation against a distant mean), and a cluster whose particles can carry no weight is
left untouched: every particle of cluster c lies at least ``max(|f0 - f_c| - r_c, 0)`` from
f0, which bounds its log mass by ``max_i log w_i + log Nd(that distance)``.

Written here rather than through scipy's cKDTree (which the feature groups use): a query
between objects keeps tens of thousands of particles, which a ball query over every particle's
features lists one by one (slower than the scan it replaces, see FeatureIndex); the objects
are a one-level tree whose leaves are contiguous runs, so a query costs per object, and each
run is a block the polish reads in place.

ROS-free and independent of :mod:`pegflex_learning.density` (which builds and queries it):
the structure depends on the kernels' positions, features and clearances only (the weights
are read from the density per query), so a density extended by inserts keeps it and scans
the appended rows as a tail.
"""

from dataclasses import dataclass
import math
from typing import List, Tuple

import numpy as np

from .mode_search import MomentColumns, node_corners


@dataclass(frozen=True)
class ObjectClusters:
    """
    Kernels ``0 .. count - 1`` of a density in object order, with what a query reads of them.

    ``order (n,)`` kernel index of each position (object by object, ascending within one);
    ``start (C + 1,)`` each cluster's run; ``centre (C, d)`` mean features; ``reach (C,)``
    largest distance of a member from the centre; ``delta (n, d)`` ``f_i - f_c``; ``dn2 (n,)``
    ``|delta|^2``; ``moments`` the polish's columns
    (:class:`~pegflex_learning.mode_search.MomentColumns`, of heights ``N3 peak``: the log
    weight is added per query); ``bins`` per cluster the start
    grid's trilinear binning of its members (:func:`~pegflex_learning.mode_search.
    node_corners` as a scipy CSC matrix ``big^3 x members``: a product reads only its 8
    entries per member; ``big`` nodes per axis, ``n_grid`` cells).
    """

    count: int
    order: np.ndarray
    start: np.ndarray
    centre: np.ndarray
    reach: np.ndarray
    delta: np.ndarray
    dn2: np.ndarray
    moments: MomentColumns
    bins: Tuple[object, ...]
    big: int
    n_grid: int

    @staticmethod
    def of(u: np.ndarray, f: np.ndarray, obj: np.ndarray, clearance: np.ndarray, s: float,
           n_grid: int) -> 'ObjectClusters':
        """Build the clusters of kernels ``u (m, 3)``, ``f (m, d)``, ``obj (m,)`` (one s)."""
        m = u.shape[0]
        order = np.argsort(obj, kind='stable')
        sizes = np.bincount(obj, minlength=int(obj.max()) + 1 if m else 0)
        sizes = sizes[sizes > 0]
        start = np.zeros(sizes.size + 1, dtype=np.int64)
        np.cumsum(sizes, out=start[1:])
        fo = f[order]
        centre = np.add.reduceat(fo, start[:-1], axis=0) / sizes[:, None]
        delta = fo - np.repeat(centre, sizes, axis=0)
        dn2 = np.einsum('ij,ij->i', delta, delta)
        reach = np.sqrt(np.maximum.reduceat(dn2, start[:-1]))
        uo = np.ascontiguousarray(u[order])
        s2 = s * s
        rows, weights, big = node_corners(uo, s, n_grid)
        from scipy.sparse import csc_matrix
        bins = tuple(csc_matrix((weights[lo:hi].reshape(-1), rows[lo:hi].reshape(-1),
                                 np.arange(0, 8 * (hi - lo) + 1, 8)), shape=(big ** 3, hi - lo))
                     for lo, hi in zip(start[:-1].tolist(), start[1:].tolist()))
        peak = np.full(m, -1.5 * math.log(2.0 * math.pi * s2))
        return ObjectClusters(m, order, start, centre, reach, delta, dn2,
                              MomentColumns.of(uo, peak, clearance[order], s2), bins, big,
                              n_grid)

    def candidates(self, f0: np.ndarray, log_w_max: np.ndarray, log_norm: float,
                   inv2t2: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Return (clusters by decreasing bound, the bound, the least exponent) per cluster.

        ``log_w_max (C,)`` the largest log weight in each cluster (of the density queried);
        the least exponent ``max(|f0 - f_c| - r_c, 0)^2 inv2t2`` bounds every member's
        ``|f0 - f_i|^2 / 2 t^2`` from below, the bound ``log_w_max + log_norm -`` it its log
        mass from above.
        """
        dc = np.sqrt(((self.centre - f0) ** 2).sum(1))
        near = np.maximum(dc - self.reach, 0.0)
        least = near * near * inv2t2
        bound = log_w_max + log_norm - least
        by = np.argsort(-bound, kind='stable')
        return by, bound[by], least[by]

    def log_factor(self, c: int, f0: np.ndarray, log_norm: float,
                   inv2t2: float) -> np.ndarray:
        """Return cluster c's members' ``log Nd(f0; f_i, t^2)`` (from their offsets)."""
        lo, hi = int(self.start[c]), int(self.start[c + 1])
        v = f0 - self.centre[c]
        e = self.delta[lo:hi] @ (-2.0 * v)      # |f0 - f_c - delta_i|^2, expanded
        e += self.dn2[lo:hi]
        e += float(v @ v)
        np.maximum(e, 0.0, out=e)
        e *= inv2t2
        return np.subtract(log_norm, e, out=e)

    def kernel_ids(self, clusters: List[int], total: int) -> np.ndarray:
        """Return the kernel indices of ``clusters``' runs, then of the tail up to ``total``."""
        parts = [self.order[int(self.start[j]):int(self.start[j + 1])] for j in clusters]
        parts.append(np.arange(self.count, total))
        return np.concatenate(parts)

    def start_grid(self, runs: List[Tuple[int, np.ndarray]]) -> np.ndarray:
        """
        Return the binned (unsmoothed) start grid ``(big^3,)`` of clusters' peak heights.

        ``runs``: ``(cluster, heights (members,))``.
        """
        grid = None
        for j, heights in runs:
            part = self.bins[j] @ heights
            grid = part if grid is None else grid + part
        return np.zeros(self.big ** 3) if grid is None else grid
