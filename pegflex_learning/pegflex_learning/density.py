# SPDX-License-Identifier: Apache-2.0
"""
The compound kernel density over (control point, features), paper eq. 12-14, and its argmax.

Coordinates. A control point cp = (x, z, pitch) is normalised per axis (0 = start pose P0,
1 = end pose P1, see ControlPoint.msg); its pitch coordinate is derived from an angle, so its
spread is not commensurable with x and z a priori. Before the isotropic cp kernel is applied,
every cp axis is standardised against the cp search box: ``u_k = (cp_k - lower_k) /
(upper_k - lower_k)``, so the box is the unit cube and ``sigma_p`` is a fraction of the box edge
on each of x, z and pitch alike (default box [-0.5, 1.5] on every axis, ``sigma_p`` 0.05, i.e.
0.1 in normalised cp units). Features stay in their own units; ``sigma_o`` is in those units.

Density (eq. 12-13), m kernels with weights ``w_i`` (sum 1), in standardised coordinates::

    d(u, f) = sum_i w_i N3(u; u_i, s_i^2 I) Nd(f; f_i, t_i^2 I)

with ``s_i = sigma_p`` and ``t_i = sigma_o`` for raw particles (a sparse density, see
:mod:`pegflex_learning.sparse`, has wider per-kernel bandwidths). Weights (eq. 14,
``weighting='clearance'``): ``w_ij = (1/N) c_ij / sum_j c_ij`` for the j-th success with object
i of N objects; an object whose successes all have zero clearance spreads its 1/N equally.
``weighting='equal'``: every particle weighs 1/m.

Query: for features f0, ``a_i = w_i Nd(f0; f_i, t_i^2)``. Kernels sharing one feature vector
and bandwidth t (the particles of one object: a sweep tries many control points on one scanned
object) form a feature group (:class:`FeatureGroups`), so the feature factor is computed once
per group (in log space). Truncation is per group: a group whose mass ``sum_(i in g) a_i`` is
below ``Tolerances.active_fraction`` times the mean group mass is dropped, so the dropped groups
together carry less than that fraction of the total mass (with one particle per group this is
the per-kernel rule); kernels of weight 0 never count. What remains is a weighted 3-D Gaussian
mixture over u (:class:`~pegflex_learning.mixture.Conditional`); its maximum over the unit cube
is found by :func:`~pegflex_learning.mode_search.search`. When a single group remains, the
mixture is that group's own cp mixture times the constant ``Nd(f0; f_g, t_g^2)``: its argmax
and expected clearance do not depend on f0, so :meth:`CompoundKDE.group_mode` searches it once
per group and every query of that group scales its density exactly (not an approximation).

At production scale (issue #16): above ``TOL.index_above`` groups of one bandwidth t the groups
carrying weight are found through a k-d tree over the group features (:class:`FeatureIndex`:
the same truncation rule, a documented cut-off radius and the same bound on the dropped mass),
and a query carried by several groups of raw particles takes :meth:`CompoundKDE._multi_query`
(starts from per-group grids cached per density or, with per-particle features, from one
sparse product over the kernels binned once per density; an exact Newton polish over every
active kernel). A store whose particles carry their own features (online learning: every
scan differs a little) but belong to few objects takes :meth:`CompoundKDE._cluster_query`
instead: its kernels kept object by object (:mod:`pegflex_learning.clusters`), a query
computes the feature factors and bins the start grid of the objects near f0 only, with the
same truncation rule. Caches live on the density (an immutable snapshot): the group modes, the
per-group grids, the kernel binning, every kernel in group order with its moment rows, the
kernels by object. :meth:`CompoundKDE.extended` builds the density after an insert from the
previous one and keeps what the insert left valid (the binning and the kernels by object too:
the appended rows are binned or scanned per query).

This module is the model: configuration, kernels, weights, feature groups and
:class:`CompoundKDE`. The conditional mixture and the tolerances :data:`TOL` live in
:mod:`pegflex_learning.mixture`, the searches in :mod:`pegflex_learning.mode_search`; the names
of both that callers use are importable from here too.
"""

from dataclasses import dataclass, field
import math
import threading
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from .clusters import ObjectClusters
from .mixture import Conditional, TOL, Tolerances  # noqa: F401 (Tolerances: re-exported)
from .mode_search import (find_mode, grid_maxima_starts, merge_cells,  # noqa: F401
                          moment_point, MomentColumns, node_binning, node_grids, polish,
                          search, smooth_nodes)

WEIGHTINGS = ('clearance', 'equal')


class QueryError(ValueError):
    """A query that cannot be answered; ``code`` is one of the GetControlPoint failure names."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class SearchBox:
    """
    The cp search box (normalised cp units), and the standardisation against it.

    :param lower: (3,) float, lower bounds of (x, z, pitch).
    :param upper: (3,) float, upper bounds, > lower.
    """

    lower: Tuple[float, float, float] = (-0.5, -0.5, -0.5)
    upper: Tuple[float, float, float] = (1.5, 1.5, 1.5)

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower, dtype=np.float64)
        hi = np.asarray(self.upper, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,):
            raise ValueError('search box bounds must be 3 values (x, z, pitch) each')
        if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (hi > lo).all()):
            raise ValueError(f'search box needs finite bounds with upper > lower, got '
                             f'{lo.tolist()} .. {hi.tolist()}')
        object.__setattr__(self, 'lower', tuple(float(v) for v in lo))
        object.__setattr__(self, 'upper', tuple(float(v) for v in hi))

    @property
    def span(self) -> np.ndarray:
        """Return (3,) upper - lower."""
        return np.asarray(self.upper) - np.asarray(self.lower)

    def standardise(self, cp: np.ndarray) -> np.ndarray:
        """Map cp (..., 3) to box units u (0..1 inside the box)."""
        return (np.asarray(cp, dtype=np.float64) - np.asarray(self.lower)) / self.span

    def unstandardise(self, u: np.ndarray) -> np.ndarray:
        """Map box units u (..., 3) back to normalised cp."""
        return np.asarray(self.lower) + np.asarray(u, dtype=np.float64) * self.span


@dataclass(frozen=True)
class DensityConfig:
    """Bandwidths, weighting and search box of a density."""

    sigma_p: float = 0.05
    sigma_o: float = 0.05
    weighting: str = 'clearance'
    box: SearchBox = field(default_factory=SearchBox)

    def __post_init__(self) -> None:
        for name in ('sigma_p', 'sigma_o'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be a finite number > 0, got {v!r}')
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f'weighting must be one of {WEIGHTINGS}, got {self.weighting!r}')


@dataclass(frozen=True)
class Kernels:
    """
    The kernels of a density (raw particles, or merged ones of a sparse density).

    ``u (m, 3)`` cp in box units; ``f (m, d)`` features; ``s (m,)`` cp bandwidth [box units];
    ``t (m,)`` feature bandwidth; ``obj (m,) int`` object index; ``count (m,)`` particles merged
    into the kernel (1 for raw); ``csum (m,)`` [m] sum of their clearances.
    """

    u: np.ndarray
    f: np.ndarray
    s: np.ndarray
    t: np.ndarray
    obj: np.ndarray
    count: np.ndarray
    csum: np.ndarray

    def __len__(self) -> int:
        return int(self.u.shape[0])

    @staticmethod
    def raw(u: np.ndarray, f: np.ndarray, obj: np.ndarray, clearance: np.ndarray,
            config: DensityConfig) -> 'Kernels':
        """Build one kernel per particle with the configured bandwidths."""
        m = u.shape[0]
        return Kernels(u, f, np.full(m, config.sigma_p), np.full(m, config.sigma_o),
                       np.asarray(obj, dtype=np.int64), np.ones(m), np.asarray(clearance, float))

    @staticmethod
    def concat(parts: Sequence['Kernels']) -> 'Kernels':
        """Stack kernel sets (same feature dimension)."""
        parts = [p for p in parts if len(p)] or list(parts[:1])
        if len(parts) == 1:
            return parts[0]
        return Kernels(*(np.concatenate([getattr(p, n) for p in parts])
                         for n in ('u', 'f', 's', 't', 'obj', 'count', 'csum')))


def clearance_weights(object_ids: Sequence, clearances: Sequence[float],
                      weighting: str = 'clearance') -> np.ndarray:
    """
    Return the particle weights of eq. 14 (or equal weights); they sum to 1.

    :param object_ids: (m,) object of each successful experience.
    :param clearances: (m,) float, [m], minimal clearance of each, >= 0.
    :param weighting: ``'clearance'`` (eq. 14) or ``'equal'``.
    :returns: (m,) float weights.
    """
    c = np.asarray(clearances, dtype=np.float64).reshape(-1)
    _, obj = np.unique(np.asarray(object_ids), return_inverse=True)
    if obj.shape != c.shape:
        raise ValueError('object_ids and clearances must have the same length')
    if (c < 0).any() or not np.isfinite(c).all():
        raise ValueError('clearances must be finite and >= 0')
    return kernel_weights(obj.reshape(-1), np.ones_like(c), c, weighting)


def kernel_weights(obj: np.ndarray, count: np.ndarray, csum: np.ndarray,
                   weighting: str) -> np.ndarray:
    """Return (m,) weights of kernels (object index, merged count, clearance sum); sum 1."""
    m = obj.shape[0]
    if m == 0:
        return np.zeros(0)
    if weighting == 'equal':
        return count / count.sum()
    n_obj = int(obj.max()) + 1
    c_obj = np.bincount(obj, weights=csum, minlength=n_obj)
    m_obj = np.bincount(obj, weights=count, minlength=n_obj)
    present = m_obj > 0
    n_present = int(present.sum())
    c_i = c_obj[obj]
    if (c_obj[present] > 0).all():      # every object by clearance: the same values, fewer passes
        w = csum / c_i
    else:
        with np.errstate(divide='ignore', invalid='ignore'):
            w = np.where(c_i > 0, csum / np.where(c_i > 0, c_i, 1.0), count / m_obj[obj])
    w /= n_present
    return w


@dataclass(frozen=True)
class QueryResult:
    """
    The answer to a query for features f0.

    ``cp (3,)`` normalised cp*, ``u (3,)`` cp* in box units, ``density`` d(cp*, f0) over
    standardised coordinates, ``expected_clearance`` [m] kernel-weighted mean clearance at cp*,
    ``particles`` that carried weight, ``kernels`` evaluated, ``iterations`` of the mode search.
    """

    cp: np.ndarray
    u: np.ndarray
    density: float
    expected_clearance: float
    particles: int
    kernels: int
    iterations: int


def carries_weight(log_mass: np.ndarray, groups: int) -> np.ndarray:
    """
    Return the truncation rule's mask: group masses above ``TOL.active_fraction`` x the mean.

    ``log_mass`` (k,) the log masses ``log W_g + log Nd(f0; f_g, t_g^2)`` of k of the
    ``groups`` groups (the others weigh too little to count, see :class:`FeatureIndex`);
    raise QueryError('no_support') if none weighs anything. Beyond 1024 masses, those relative
    to the largest are exponentiated in float32 (the rule compares them with a threshold at
    least ``1e-6 / groups`` of the largest: float32's 7 digits decide it but for masses within
    1e-7 of the threshold; its SIMD exp is about four times numpy's float64 one without
    AVX-512), those below exp(-87) taken at that value (no subnormals; each far below any
    threshold); fewer take float64 (the casts would cost more than they save).
    """
    top = float(log_mass.max()) if log_mass.size else -math.inf
    if not math.isfinite(top):
        raise QueryError('no_support', 'no particle carries weight near these features')
    if log_mass.size <= 1024:
        rel = np.exp(log_mass - top)
    else:
        rel = np.maximum(log_mass - top, -87.0).astype(np.float32)
        np.exp(rel, out=rel)
    return rel > TOL.active_fraction * float(rel.sum(dtype=np.float64)) / groups


@dataclass(frozen=True)
class FeatureGroups:
    """
    The kernels grouped by identical (feature vector, feature bandwidth t).

    The particles of one object share its feature vector (a sweep tries many control points on
    one scanned object), so the feature factor ``Nd(f0; f_g, t_g^2)`` is computed once per
    group. ``index (m,)`` group of each kernel; ``fc (G, d)`` group features centred on
    ``f_mean`` (against cancellation); ``fn2 (G,)`` their squared norms; ``inv2t2 (G,)``
    ``1 / 2 t_g^2``; ``log_norm (G,)`` ``-d/2 log(2 pi t_g^2)``; ``log_mass (G,)`` log of the
    members' weight sum; ``size (G,)`` members of weight > 0.
    """

    index: np.ndarray
    f_mean: np.ndarray
    fc: np.ndarray
    fn2: np.ndarray
    inv2t2: np.ndarray
    log_norm: np.ndarray
    log_mass: np.ndarray
    size: np.ndarray

    @staticmethod
    def of(kernels: Kernels, weights: np.ndarray) -> 'FeatureGroups':
        """
        Group ``kernels`` (equal bytes of features and t); O(m d) for sorted stores.

        Past ``TOL.hash_rows_above`` distinct runs (per-particle features) the runs' first rows
        are grouped by :func:`_distinct_rows` (a hash, numbered by first appearance), else by
        np.unique over their bytes.
        """
        m = len(kernels)
        d = kernels.f.shape[1] if kernels.f.ndim == 2 else 0
        fm = np.ascontiguousarray(kernels.f.reshape(m, d), dtype=np.float64)
        tm = np.ascontiguousarray(kernels.t, dtype=np.float64)
        # runs of equal consecutive rows first (stores are appended object by object), then
        # the distinct values among the runs' first rows
        heads = np.flatnonzero(np.concatenate([[True], (fm[1:] != fm[:-1]).any(1)
                                               | (tm[1:] != tm[:-1])])) \
            if m else np.zeros(0, dtype=np.int64)
        fh, th = (fm, tm) if heads.size == m else (fm[heads], tm[heads])
        found = _distinct_rows(fh, th) if heads.size > TOL.hash_rows_above else None
        if found is None:
            rows = np.ascontiguousarray(np.column_stack([fh, th]))
            key = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1])))
            _, first, run_group = np.unique(key.reshape(-1), return_index=True,
                                            return_inverse=True)
        else:
            first, run_group = found
        index = np.repeat(run_group.reshape(-1), np.diff(np.append(heads, m)))
        f = kernels.f.reshape(m, d)[heads[first]]
        t = kernels.t[heads[first]]
        f_mean = kernels.f.reshape(m, d).mean(axis=0) if m else np.zeros(d)
        fc = f - f_mean
        g = first.size
        with np.errstate(divide='ignore'):
            log_mass = np.log(np.bincount(index, weights=weights, minlength=g))
        return FeatureGroups(index, f_mean, fc, np.einsum('ij,ij->i', fc, fc), 0.5 / (t * t),
                             -0.5 * d * np.log(2.0 * np.pi * t * t), log_mass,
                             np.bincount(index, weights=weights > 0, minlength=g))

    def log_factor(self, f0: np.ndarray) -> np.ndarray:
        """Return (G,) log Nd(f0; f_g, t_g^2); raise QueryError('no_support') if none."""
        f0c = np.asarray(f0, dtype=np.float64) - self.f_mean
        e = self.fc @ (-2.0 * f0c)          # in place from here: |f_g - f0|^2 / 2 t_g^2
        e += self.fn2
        e += float(f0c @ f0c)
        e *= self.inv2t2
        np.maximum(e, 0.0, out=e)
        e_min = float(e.min())
        if not e_min <= TOL.max_exponent:
            raise QueryError('no_support', f'no particle carries weight near these features: '
                             f'the nearest is {math.sqrt(2 * e_min):.3g} sigma_o away')
        return np.subtract(self.log_norm, e, out=e)

    def subset_log_factor(self, f0: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Return log Nd(f0; f_g, t_g^2) for the groups ``idx`` (as :meth:`log_factor`)."""
        f0c = np.asarray(f0, dtype=np.float64) - self.f_mean
        e = np.take(self.fc, idx, axis=0) @ (-2.0 * f0c)
        e += np.take(self.fn2, idx)
        e += float(f0c @ f0c)
        e *= np.take(self.inv2t2, idx)
        np.maximum(e, 0.0, out=e)
        return np.subtract(self.log_norm[idx], e, out=e)


def _distinct_rows(f: np.ndarray, t: np.ndarray) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """
    Return (first row of each distinct (f, t) row, its group per row), or None.

    The groups ``np.unique`` finds over the rows' bytes (the same bytes, the same group),
    numbered in order of first appearance instead of byte order, from a 64-bit hash of each
    row's words (splitmix64's finaliser per word, combined polynomially), so one sort of
    integers replaces np.unique's sort of (d + 1) x 8-byte keys (at 1M per-particle rows of
    d = 10: about half the time). Rows sharing a hash are checked equal word for word, and
    None (the caller takes np.unique) if any two differ. Written here: numpy has no
    hash-based grouping of rows.
    """
    m, d = f.shape
    fw, tw = f.view(np.uint64), t.view(np.uint64)
    h = np.empty(m, dtype=np.uint64)
    chunk = 1 << 16                     # rows per pass: the columns stay in cache
    for lo in range(0, m, chunk):
        hi = min(lo + chunk, m)
        acc = np.zeros(hi - lo, dtype=np.uint64)
        for j in range(d + 1):          # integer arithmetic wraps modulo 2^64
            x = (fw[lo:hi, j] if j < d else tw[lo:hi]) + np.uint64(0x9E3779B97F4A7C15)
            x ^= x >> np.uint64(30)
            x *= np.uint64(0xBF58476D1CE4E5B9)
            x ^= x >> np.uint64(27)
            x *= np.uint64(0x94D049BB133111EB)
            x ^= x >> np.uint64(31)
            acc *= np.uint64(0x100000001B3)
            acc += x
        h[lo:hi] = acc
    order = np.argsort(h, kind='stable')
    hs = h[order]
    new = np.concatenate([[True], hs[1:] != hs[:-1]])
    run_of = np.cumsum(new) - 1                 # hash run of each sorted row
    starts = np.flatnonzero(new)
    sizes = np.diff(np.append(starts, m))
    if (sizes > 1).any():                       # rows sharing a hash: the same words?
        shared = np.repeat(sizes > 1, sizes)
        a, b = order[shared], order[starts[run_of[shared]]]
        if not ((fw[a] == fw[b]).all() and (tw[a] == tw[b]).all()):
            return None
    first = order[starts]                       # stable: each run's lowest row
    by_first = np.argsort(first, kind='stable')
    rank = np.empty(first.size, dtype=np.int64)
    rank[by_first] = np.arange(first.size)
    group = np.empty(m, dtype=np.int64)
    group[order] = rank[run_of]
    return first[by_first], group


class FeatureIndex:
    """
    The groups carrying weight for f0, found through a k-d tree over the group features.

    For groups of one feature bandwidth t (raw particles). The truncation rule stays that of
    :meth:`CompoundKDE.query` (a group is kept when its mass ``W_g Nd(f0; f_g, t^2)`` exceeds
    ``TOL.active_fraction`` times the mean group mass ``A / G``); the tree only avoids touching
    the groups that cannot pass it. The nearest group j (Euclidean, = largest feature factor
    for one t) has mass ``A_j <= A``; a group at distance r has mass at most
    ``max_g(W_g) Nd(r)``, so every group with ``max_g(W_g) Nd(r) < TOL.active_fraction A_j / G``
    is left out untouched (the weight cut-off: the ball of radius ``r_cut`` where equality
    holds). Each of them weighs below ``TOL.active_fraction A / G``, so together with the
    groups the rule drops inside the ball they carry less than ``TOL.active_fraction`` of the
    total mass: the bound of the brute-force rule. Inside the ball the rule is applied to
    exact masses with ``A`` summed over the ball, at most a fraction ``TOL.active_fraction``
    below the full sum, so the kept groups are the brute-force rule's, plus any whose mass lies
    within that relative margin of the threshold. On the density: every cp kernel peaks at
    ``(2 pi s^2)^-3/2``, so leaving the dropped groups out lowers ``d(cp, f0)`` at any cp by
    less than ``TOL.active_fraction * A * (2 pi s_min^2)^-3/2`` (1e-6 of the total mass, spread
    as the narrowest kernel at its peak). When more than ``1 / TOL.scan_fraction`` of the
    groups lie inside the ball (per-particle features of a few objects; counted by brute-force
    distances on a sample of ``TOL.scan_sample`` groups, in the ball of the sample's nearest
    group, which holds the nearest group's ball), every group is scanned instead (listing them
    costs more; same rule, same result). Groups added after the tree was built
    (:meth:`CompoundKDE.extended`, which hands over ``tree`` and ``sample``: the sample's
    features and group indices) are scanned always (``tail``).
    """

    def __init__(self, groups: FeatureGroups, tree: Optional[object] = None,
                 sample: Optional[object] = None) -> None:
        from scipy.spatial import cKDTree
        self.tree = cKDTree(groups.fc) if tree is None else tree
        self.inv2t2 = float(groups.inv2t2[0])
        self.log_norm = float(groups.log_norm[0])
        self.groups = groups
        self.tail = np.arange(self.tree.n, groups.log_mass.size)   # groups not in the tree
        # the scan-or-list decision counts the ball on a sample of at most TOL.scan_sample
        # groups (counting it on every group cost as much as the scan it decides on)
        if sample is not None:
            self.sample, self.picked = sample
        elif self.tree.n > TOL.scan_sample:
            self.picked = np.sort(np.random.default_rng(0).choice(self.tree.n, TOL.scan_sample,
                                                                  replace=False))
            self.sample = np.ascontiguousarray(self.tree.data[self.picked])
        else:
            self.sample, self.picked = np.ascontiguousarray(self.tree.data), \
                np.arange(self.tree.n)
        self.sample_n2 = np.einsum('ij,ij->i', self.sample, self.sample)
        finite = groups.log_mass[np.isfinite(groups.log_mass)]
        self.log_w_max = float(finite.max()) if finite.size else -math.inf

    def support(self, f0: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return (sorted group indices carrying weight, their log Nd(f0; f_g, t^2)).

        The scan-or-list decision takes its ball from the sample's nearest group (any group's
        mass bounds the total from below, so its ball holds the nearest group's); a scan then
        finds the nearest group among all (no tree search: in many dimensions, e.g. 10, it
        costs more than the scan), a listing through the tree, whose ball is the nearest's.
        """
        g = self.groups
        f0c = np.asarray(f0, dtype=np.float64) - g.f_mean
        size = g.log_mass.size
        # the sample's squared distances, brute force (at most TOL.scan_sample rows: a few
        # array calls, where two tree searches in many dimensions cost more)
        d2 = self.sample @ (-2.0 * f0c)
        d2 += self.sample_n2
        d2 += float(f0c @ f0c)
        js = int(np.argmin(d2))
        radius = self._radius(int(self.picked[js]), max(float(d2[js]), 0.0) * self.inv2t2)
        if radius is None or (int(np.count_nonzero(d2 <= radius * radius)) * TOL.scan_fraction
                              > d2.size):
            # the nearest group weighs 0 (no cut-off known), or most groups are inside the ball
            # (per-particle features of a few objects): scan them all (same rule, same result)
            idx = None
            lf = g.log_factor(f0)
        else:
            dist, j = self.tree.query(f0c, k=1)
            j = int(j)
            e_min = float(dist) ** 2 * self.inv2t2
            if self.tail.size:             # groups added after the tree was built: scanned
                d2 = ((g.fc[self.tail] - f0c) ** 2).sum(1)
                t = int(np.argmin(d2))
                if float(d2[t]) * self.inv2t2 < e_min:
                    e_min, j = float(d2[t]) * self.inv2t2, int(self.tail[t])
            if not e_min <= TOL.max_exponent * (1.0 + 1e-9):
                raise QueryError('no_support', f'no particle carries weight near these '
                                 f'features: the nearest is {math.sqrt(2 * e_min):.3g} sigma_o '
                                 f'away')
            radius = self._radius(j, e_min)
            if radius is None:
                idx = None
                lf = g.log_factor(f0)
            else:
                idx = np.asarray(self.tree.query_ball_point(f0c, radius), dtype=np.int64)
                if self.tail.size:
                    idx = np.concatenate([idx, self.tail])
                idx = np.sort(idx) if idx.size else np.array([j])
                lf = g.subset_log_factor(f0, idx)
        kept = np.flatnonzero(carries_weight(
            (g.log_mass if idx is None else g.log_mass[idx]) + lf, size))
        return (kept if idx is None else idx[kept]), lf[kept]

    def _radius(self, j: int, e_j: float) -> Optional[float]:
        """Return the cut-off ball's radius from group j at exponent e_j, or None (j weighs 0)."""
        lm_j = float(self.groups.log_mass[j]) + self.log_norm - e_j
        if not math.isfinite(lm_j):
            return None
        budget = (self.log_w_max + self.log_norm - lm_j
                  - math.log(TOL.active_fraction / self.groups.log_mass.size))
        return math.sqrt(max(budget, 0.0) / self.inv2t2) * (1.0 + 1e-9) + 1e-12


@dataclass(frozen=True)
class _GroupGrids:
    """
    The multi-group path's per-group start grids (float32 rows of ``(n + 1)^3`` nodes).

    Group g's row is ``rows[slot[g]]``, or, for ``slot[g] < 0``, ``redone[-1 - slot[g]]``: an
    extended density shares its predecessor's ``rows`` and adds only the rows of the groups
    an insert changed (copying the others cost more than the insert at a few hundred groups),
    until they outnumber ``TOL.tail_fraction`` of the rows (then one array again).
    """

    rows: np.ndarray
    slot: np.ndarray
    redone: np.ndarray
    n: int

    @staticmethod
    def of(rows: np.ndarray, n: int) -> '_GroupGrids':
        """Return the grids of one (G, nodes) array, row g for group g."""
        return _GroupGrids(rows, np.arange(rows.shape[0]), rows[:0], n)

    def combined(self, gidx: np.ndarray, rel: np.ndarray) -> np.ndarray:
        """Return ``sum_k rel[k] row(gidx[k])`` (nodes,): the start grid of a mixture."""
        slot = np.take(self.slot, gidx)
        own = slot >= 0
        grid = None
        if own.any():
            rows, w = (slot, rel) if self.redone.shape[0] == 0 else (slot[own], rel[own])
            if 4 * rows.size < self.rows.shape[0]:      # the heavy groups' rows only
                grid = w @ np.take(self.rows, rows, axis=0)
            else:                                       # over every row: no copy
                full = np.zeros(self.rows.shape[0], dtype=np.float32)
                full[rows] = w
                grid = full @ self.rows
        if not own.all():
            part = rel[~own] @ np.take(self.redone, -1 - slot[~own], axis=0)
            grid = part if grid is None else grid + part
        return grid

    def updated(self, size: int, redo: np.ndarray, rows: np.ndarray) -> '_GroupGrids':
        """Return the grids of ``size`` groups with groups ``redo`` given ``rows`` (new ones)."""
        slot = np.full(size, -1, dtype=np.int64)
        slot[:self.slot.size] = self.slot
        redone = np.concatenate([self.redone, rows]) if self.redone.shape[0] else rows
        slot[redo] = -1 - (redone.shape[0] - rows.shape[0] + np.arange(redo.size))
        if redone.shape[0] <= max(16, TOL.tail_fraction * self.rows.shape[0]):
            return _GroupGrids(self.rows, slot, redone, self.n)
        out = np.empty((size, self.rows.shape[1]), dtype=np.float32)
        own = slot >= 0
        out[own] = self.rows[slot[own]]
        out[~own] = redone[-1 - slot[~own]]
        return _GroupGrids.of(out, self.n)


@dataclass(frozen=True)
class _ByGroup:
    """Every positive-weight kernel in group order, with its moment rows (cached per density)."""

    ids: np.ndarray        # (n,) kernel indices, by group
    slot: np.ndarray       # (n,) group of each (ascending)
    start: np.ndarray      # (G + 1,) start of each group's run in these arrays
    u: np.ndarray
    log_peak: np.ndarray   # (n,) log w + log N3 peak
    moments: MomentColumns  # the polish's columns (heights exp(log_peak - ...))
    clear: np.ndarray      # (n,) mean clearance
    single: bool           # every group has one kernel (start == arange)


@dataclass(frozen=True)
class _Blocks:
    """
    The multi-group path's kernels in group order: a main block and the rows added since.

    ``main`` holds the positive-weight kernels of the density it was built for (its first
    ``main_kernels`` kernels, groups ``0 .. G_main - 1``, as they were then); ``shift (G_main,)``
    is the change of log weight of each main group's kernels since (eq. 14 changes an object's
    weights by a common factor when it gets rows, and every weight by the factor of the object
    count), -inf for a group moved to the tail; ``tail`` (or None) holds, in group order and
    with today's weights, the positive-weight kernels added after ``main_kernels`` and every
    kernel of the moved groups: those of an object whose weights no longer scale together (its
    clearance sum left 0, so eq. 14 switched it from counts to clearances) or of a group
    spanning several objects. ``rep (G_main,)`` is the index of each main group's first
    kernel (-1 if none) and ``rep_log_w`` its log weight when main was built, ``group_obj``
    the object of each main group (-1: several), ``main_obj_clear`` and ``obj_clear`` the
    clearance sum per object then and today. So an insert costs the tail's build, not the main
    block's (all kernels).
    """

    main: _ByGroup
    main_kernels: int
    shift: np.ndarray
    tail: Optional[_ByGroup]
    rep: np.ndarray
    rep_log_w: np.ndarray
    group_obj: np.ndarray
    main_obj_clear: np.ndarray
    obj_clear: np.ndarray
    tail_groups: np.ndarray     # the groups with kernels in the tail (sorted)

    @property
    def tail_size(self) -> int:
        """Return the tail's kernel count."""
        return 0 if self.tail is None else int(self.tail.ids.size)


def _run_positions(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Return the positions of the runs ``[lo[k], hi[k])``, one after the other (no loop)."""
    lengths = hi - lo
    ends = np.cumsum(lengths)
    return np.repeat(lo - ends + lengths, lengths) + np.arange(int(ends[-1]) if ends.size else 0)


def _selection(m: Optional[_ByGroup], gidx: np.ndarray,
               rel_lf: np.ndarray) -> Optional[Tuple[_ByGroup, Optional[np.ndarray], np.ndarray]]:
    """
    Return (block, positions or None for every kernel, extra log weight per kernel), or None.

    The kernels of block ``m`` in the groups ``gidx`` (sorted, each with its log feature
    factor relative to the query's top, ``rel_lf``): every kernel of the block (the others'
    extra -inf: they weigh 0) when they are at least ``TOL.all_kernels`` of it, else their
    positions (per-particle features: position = group).
    """
    if m is None or gidx.size == 0:
        return None
    lo, hi = m.start[gidx], m.start[gidx + 1]
    lengths = hi - lo
    count = int(lengths.sum())
    if count == 0:
        return None
    if count >= TOL.all_kernels * m.ids.size:
        lf_all = np.full(m.start.size - 1, -math.inf)   # the inactive groups weigh 0
        lf_all[gidx] = rel_lf
        return m, None, (lf_all if m.single else lf_all[m.slot])    # single: slot is arange
    if m.single:                        # one kernel per group (per-particle features)
        return m, gidx, rel_lf
    return m, _run_positions(lo, hi), np.repeat(rel_lf, lengths)   # the active groups' runs


class CompoundKDE:
    """
    An immutable compound KDE (eq. 12-13) over kernels; thread-safe to query.

    :param kernels: the kernels (u in box units).
    :param config: bandwidths (used for candidates), weighting and box.
    """

    def __init__(self, kernels: Kernels, config: DensityConfig,
                 _prefix: Optional['CompoundKDE'] = None) -> None:
        self.kernels = kernels
        self.config = config
        k = kernels
        self.weights = kernel_weights(k.obj, k.count, k.csum, config.weighting)
        with np.errstate(divide='ignore'):
            self._log_w = np.log(self.weights)
        self._positive = self.weights > 0
        self.particles = int(round(float(k.count.sum()))) if len(k) else 0
        # per-kernel values of the rows a previous density already had (see extended)
        m0 = 0 if _prefix is None else len(_prefix.kernels)
        tail = slice(m0, len(k))
        s2 = k.s[tail] * k.s[tail]
        mean_clear = np.where(k.count[tail] > 0,
                              k.csum[tail] / np.maximum(k.count[tail], 1e-300), 0.0)
        norm = (2.0 * np.pi * s2) ** -1.5
        if m0:
            s2 = np.concatenate([_prefix._s2, s2])
            mean_clear = np.concatenate([_prefix._mean_clear, mean_clear])
            norm = np.concatenate([_prefix._norm, norm])
        self._s2, self._mean_clear, self._norm = s2, mean_clear, norm
        # the smoothed-grid search needs one bandwidth s for all kernels (raw particles)
        self._plateau = bool(len(k)) and float(k.s.max()) <= float(k.s.min()) * (1 + 1e-9) \
            and float(k.s.min()) * TOL.plateau_cells * TOL.plateau_max_cells >= 1.0
        self._buckets: Optional[Tuple[np.ndarray, np.ndarray, float, int]] = None
        self._groups: Optional[FeatureGroups] = None
        self._modes: Dict[int, Tuple] = {}
        self._index: Optional[FeatureIndex] = None
        self._ranges: Optional[Tuple[np.ndarray, np.ndarray]] = None
        self._grids: Optional[_GroupGrids] = None
        self._sorted: Optional[_ByGroup] = None
        self._lock = threading.Lock()
        self._log_w_max_cache: Optional[np.ndarray] = None
        self._group_count_cache: Optional[np.ndarray] = None
        self._bins: Optional[Tuple[object, int, int]] = None
        self._keymap: Optional[Dict[bytes, int]] = None
        self._clusters: Optional[ObjectClusters] = None     # per-particle path
        self._cluster_choice: Optional[bool] = None
        self._cluster_w: Optional[Tuple[np.ndarray, np.ndarray]] = None

    def groups(self) -> 'FeatureGroups':
        """Return the kernels' feature grouping, built once per density on first use."""
        g = self._groups
        if g is None:
            g = self._groups = FeatureGroups.of(self.kernels, self.weights)
        return g

    def extended(self, kernels: Kernels) -> 'CompoundKDE':
        """
        Return the density of ``kernels``: this density's kernels plus rows appended after them.

        The result equals ``CompoundKDE(kernels, config)`` (up to rounding: its groups are
        numbered in another order and its features centred on this density's mean), but keeps
        what the appended rows leave valid: the feature groups (a new row joins the group of
        equal features and t, or opens one), the k-d tree (new groups are scanned until they
        are a quarter of the tree's), the kernel order by group, and the mode and start grid
        of every group whose kernels' weights only scaled. Eq. 14 weights ``w_i = c_i / (C_o
        N)`` change, for an object o that got rows, by more than a common factor (``C_o``
        changes, or its rule between clearance and count flips), and for every object by the
        common factor of N; ``'equal'`` weights change by a common factor alone. So a group
        keeps its cache unless it got rows or (clearance weighting) holds a kernel of an
        object that got rows. The multi-group path's kernels in group order keep their main
        block, each group's weight change carried as a shift, and put the new rows into a tail
        (:class:`_Blocks`; rebuilt in full once the tail outgrows ``TOL.tail_fraction`` of it).
        """
        m0 = len(self.kernels)
        if len(kernels) < m0 or self._groups is None or m0 == 0:
            return CompoundKDE(kernels, self.config)
        new = CompoundKDE(kernels, self.config, _prefix=self)
        old_g = self._groups
        rows = np.column_stack([kernels.f[m0:].reshape(len(kernels) - m0, -1), kernels.t[m0:]])
        keymap = self._keys()
        size0 = old_g.log_mass.size
        added = []
        tail_index = np.empty(rows.shape[0], dtype=np.int64)
        for r in range(rows.shape[0]):
            key = rows[r].tobytes()
            g = keymap.get(key)
            if g is None:
                g = keymap[key] = size0 + len(added)
                added.append(r)
            tail_index[r] = g
        size = size0 + len(added)
        d = old_g.fc.shape[1]
        f_add = rows[added, :d] - old_g.f_mean
        t_add = rows[added, d]
        index = np.concatenate([old_g.index, tail_index])
        with np.errstate(divide='ignore'):
            log_mass = np.log(np.bincount(index, weights=new.weights, minlength=size))
        new._groups = FeatureGroups(
            index, old_g.f_mean, np.vstack([old_g.fc, f_add]),
            np.concatenate([old_g.fn2, np.einsum('ij,ij->i', f_add, f_add)]),
            np.concatenate([old_g.inv2t2, 0.5 / (t_add * t_add)]),
            np.concatenate([old_g.log_norm, -0.5 * d * np.log(2.0 * np.pi * t_add * t_add)]),
            log_mass, np.bincount(index, weights=new.weights > 0, minlength=size))
        new._keymap = keymap
        # kernels by group: the appended rows go to the end of their groups' runs
        if self._ranges is not None:
            order, start = self._ranges
            at = np.append(start[1:], np.full(len(added), start[-1]))[tail_index]
            sort = np.argsort(at, kind='stable')
            order = np.insert(order, at[sort], np.arange(m0, len(kernels))[sort])
            counts = np.bincount(index, minlength=size)
            start = np.zeros(size + 1, dtype=np.int64)
            np.cumsum(counts, out=start[1:])
            new._ranges = (order, start)
        changed = np.zeros(size, dtype=bool)
        changed[tail_index] = True
        if self.config.weighting == 'clearance' and (self._modes or self._grids is not None):
            touched = np.unique(kernels.obj[m0:])
            changed[np.unique(index[np.isin(kernels.obj, touched)])] = True
        delta = log_mass[:size0] - old_g.log_mass
        for g, mode in list(self._modes.items()):
            if not changed[g] and math.isfinite(float(delta[g])):
                u, log_d, clearance, particles, count, it = mode
                new._modes[g] = (u, log_d + float(delta[g]), clearance, particles, count, it)
        if self._grids is not None:
            n = self._grids.n
            if size * (n + 1) ** 3 <= TOL.group_grid_values:
                redo = np.flatnonzero(changed)
                rows = new._grid_rows(redo, n) if redo.size else \
                    self._grids.rows[:0]
                new._grids = self._grids.updated(size, redo, rows)
        new._bins = self._bins           # the appended rows are binned per query (_binning)
        c = self._clusters               # the appended rows are scanned as its tail
        if c is not None and len(kernels) - c.count <= max(TOL.tail_kernels,
                                                           TOL.tail_fraction * c.count):
            new._clusters, new._cluster_choice = c, True
        new._sorted = self._extended_blocks(new)
        if self._index is not None:
            tree = self._index
            if size - tree.tree.n <= max(64, tree.tree.n // 4):
                new._index = FeatureIndex(new._groups, tree.tree, (tree.sample, tree.picked))
        return new

    def _keys(self) -> Dict[bytes, int]:
        """Return (built once) the map from a kernel's (features, t) bytes to its group."""
        keymap = self._keymap
        if keymap is None:
            g = self.groups()
            k = self.kernels
            m = len(k)
            rows = np.column_stack([k.f.reshape(m, -1), k.t])
            first = np.zeros(g.log_mass.size, dtype=np.int64)
            first[g.index[::-1]] = np.arange(m)[::-1]
            keymap = self._keymap = {rows[i].tobytes(): int(j) for j, i in enumerate(first)}
        return keymap

    def feature_index(self) -> Optional[FeatureIndex]:
        """
        Return the k-d tree over the group features, or None where the groups are scanned.

        Used for more than ``TOL.index_above`` groups of one feature bandwidth (raw
        particles: many objects, or per-particle features); built once per density.
        """
        groups = self.groups()
        if groups.log_mass.size <= TOL.index_above or \
                float(groups.inv2t2.max()) != float(groups.inv2t2.min()):
            return None
        index = self._index
        if index is None:
            with self._lock:
                index = self._index
                if index is None:
                    index = self._index = FeatureIndex(groups)
        return index

    def _active(self, f0: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return (sorted active group indices, their log feature factors) for checked f0."""
        index = self.feature_index()
        if index is not None:
            return index.support(f0)
        lf, active = self._support_checked(f0)
        gidx = np.flatnonzero(active)
        return gidx, lf[gidx]

    @property
    def _log_w_max(self) -> np.ndarray:
        """Return (G,) the largest log kernel weight of each group."""
        r = self._log_w_max_cache
        if r is None:
            order, start = self._group_ranges()
            r = self._log_w_max_cache = np.maximum.reduceat(self._log_w[order], start[:-1])
        return r

    @property
    def _group_count(self) -> np.ndarray:
        """Return (G,) the particles merged into each group's positive-weight kernels."""
        r = self._group_count_cache
        if r is None:
            g = self.groups()
            r = self._group_count_cache = np.bincount(
                g.index, weights=np.where(self._positive, self.kernels.count, 0.0),
                minlength=g.log_mass.size)
        return r

    def _group_ranges(self) -> Tuple[np.ndarray, np.ndarray]:
        """Return (kernels ordered by group, start of each group's run (G + 1,))."""
        r = self._ranges
        if r is None:
            groups = self.groups()
            order = np.argsort(groups.index, kind='stable')
            start = np.zeros(groups.log_mass.size + 1, dtype=np.int64)
            np.cumsum(np.bincount(groups.index, minlength=groups.log_mass.size),
                      out=start[1:])
            r = self._ranges = (order, start)
        return r

    def _by_group(self) -> _Blocks:
        """Return every positive-weight kernel in group order (built once per density)."""
        b = self._sorted
        if b is None:
            with self._lock:
                b = self._sorted
                if b is None:
                    order, _ = self._group_ranges()
                    b = self._sorted = self._main_blocks(
                        self._in_group_order(order[self._positive[order]]))
        return b

    def _in_group_order(self, ids: np.ndarray) -> _ByGroup:
        """Return the :class:`_ByGroup` of kernels ``ids`` (already in group order)."""
        size = self.groups().log_mass.size
        slot = self.groups().index[ids]
        u = self.kernels.u[ids]
        s2 = float(self._s2[0])
        log_peak = self._log_w[ids] + np.log(self._norm[ids])
        clear = self._mean_clear[ids]
        return _ByGroup(ids, slot, np.searchsorted(slot, np.arange(size + 1)), u, log_peak,
                        MomentColumns.of(u, log_peak, clear, s2), clear,
                        bool(ids.size == size and (np.diff(slot) == 1).all()))

    def _main_blocks(self, main: _ByGroup) -> _Blocks:
        """Return the blocks of a main block built for this density (no tail)."""
        size = main.start.size - 1
        nonempty = np.flatnonzero(main.start[1:] > main.start[:-1])
        rep = np.full(size, -1, dtype=np.int64)
        rep[nonempty] = main.ids[main.start[nonempty]]
        rep_log_w = np.full(size, -math.inf)
        rep_log_w[nonempty] = self._log_w[rep[nonempty]]
        group_obj = np.full(size, -1, dtype=np.int64)
        if nonempty.size:
            obj = self.kernels.obj[main.ids]
            lo = np.minimum.reduceat(obj, main.start[nonempty])
            group_obj[nonempty] = np.where(lo == np.maximum.reduceat(obj, main.start[nonempty]),
                                           lo, -1)
        clear = np.bincount(self.kernels.obj, weights=self.kernels.csum)
        return _Blocks(main, len(self.kernels), np.zeros(size), None, rep, rep_log_w,
                       group_obj, clear, clear, np.zeros(0, dtype=np.int64))

    def _extended_blocks(self, new: 'CompoundKDE') -> Optional[_Blocks]:
        """
        Return the blocks of ``new`` (this density plus appended rows) from this one's, or None.

        The main block carries over with each group's weight change (``shift``, from its first
        kernel); the tail is built anew: the positive-weight kernels added since the main block
        and every kernel of the groups moved out of it (see :class:`_Blocks`). None (rebuilt
        in full on first use) when there are no blocks yet or the tail would exceed
        ``TOL.tail_fraction`` of the main block (at least ``TOL.tail_kernels``).
        """
        b = self._sorted
        if b is None:
            return None
        k = new.kernels
        later = np.arange(b.main_kernels, len(k))
        later = later[new._positive[later]]
        added = np.bincount(k.obj[len(self.kernels):], weights=k.csum[len(self.kernels):])
        obj_clear = np.zeros(max(b.obj_clear.size, added.size))
        obj_clear[:b.obj_clear.size] = b.obj_clear
        obj_clear[:added.size] += added
        moved = (b.rep >= 0) & (b.group_obj < 0)      # several objects: weights apart
        if self.config.weighting == 'clearance':      # counts -> clearances: not one factor
            flipped = (b.main_obj_clear == 0.0) & (obj_clear[:b.main_obj_clear.size] > 0.0)
            if flipped.any():
                moved |= (b.group_obj >= 0) & flipped[np.maximum(b.group_obj, 0)]
        shift = np.full(b.rep.size, -math.inf)
        keep = np.flatnonzero((b.rep >= 0) & ~moved)
        shift[keep] = new._log_w[b.rep[keep]] - b.rep_log_w[keep]
        redo = np.flatnonzero(moved)
        if redo.size:
            old = b.main.ids[_run_positions(b.main.start[redo], b.main.start[redo + 1])]
            later = np.concatenate([np.sort(old[new._positive[old]]), later])
        if later.size > max(TOL.tail_kernels, TOL.tail_fraction * b.main_kernels):
            return None
        tail, groups = None, np.zeros(0, dtype=np.int64)
        if later.size:
            tail = new._in_group_order(later[np.argsort(new.groups().index[later],
                                                        kind='stable')])
            groups = tail.slot[np.flatnonzero(np.diff(tail.slot, prepend=-1))]
        return _Blocks(b.main, b.main_kernels, shift, tail, b.rep, b.rep_log_w, b.group_obj,
                       b.main_obj_clear, obj_clear, groups)

    def _binned_grid(self, ids: np.ndarray, heights: np.ndarray, s: float,
                     n: int) -> np.ndarray:
        """
        Return the start grid of kernels ``ids`` with peak heights ``heights`` (one query).

        ``node_grids(u[ids], heights, 0, 1, s, n)[0]`` by :meth:`_binning`'s sparse product
        (positions binned once per density) for the kernels it covers, binned directly for
        the rows an extended density appended after it (the grid is linear in the heights).
        """
        p, big, stop = self._binning(s, n)
        m = len(self.kernels)
        full = np.zeros(m)                # in kernel order (ids are in group order)
        full[ids] = heights
        a, tail = full[:stop], full[stop:]
        grid = smooth_nodes((p @ a).reshape(1, big, big, big), s, n)[0]
        if m > stop:
            grid += node_grids(self.kernels.u[stop:], tail, np.zeros(m - stop, dtype=np.int64),
                               1, s, n)[0]
        return grid

    def _binning(self, s: float, n: int) -> Tuple[object, int, int]:
        """
        Return (P, big, stop): the kernels' start-grid binning (:func:`node_binning`).

        Over the first ``stop`` kernels; built once per density on first use (an extended
        density keeps its previous one and bins the appended rows per query until they exceed
        an eighth of the binned ones).
        """
        b = self._bins
        m = len(self.kernels)
        if b is None or m - b[2] > max(1024, b[2] // 8):
            with self._lock:
                b = self._bins
                if b is None or m - b[2] > max(1024, b[2] // 8):
                    p, big = node_binning(self.kernels.u, s, n)
                    b = self._bins = (p, big, m)
        return b

    def _group_grids(self) -> Optional[_GroupGrids]:
        """
        Return the per-group start grids of the multi-group path, or None.

        :func:`~pegflex_learning.mode_search.node_grids` of every group's own cp mixture
        (heights ``w_i N3`` peak) divided by the group's mass (float32 rows of ``(n + 1)^3``
        nodes, so that a group whose weights only scale keeps its row across densities, see
        :meth:`extended` and :class:`_GroupGrids`), built once per density when ``G * nodes``
        stays within ``TOL.group_grid_values``; None beyond (per-particle features: the grid
        is :meth:`_binned_grid` of the active kernels per query instead).
        """
        grids = self._grids
        if grids is None and self._plateau:
            s = float(self.kernels.s[0])
            n = int(math.ceil(TOL.group_grid_cells / s))
            size = self.groups().log_mass.size
            if size * (n + 1) ** 3 > TOL.group_grid_values:
                return None
            with self._lock:
                grids = self._grids
                if grids is None:
                    grids = self._grids = _GroupGrids.of(self._grid_rows(np.arange(size), n),
                                                         n)
        return grids

    def _grid_rows(self, gidx: np.ndarray, n: int) -> np.ndarray:
        """Return the start-grid rows (float32, divided by the group mass) of groups ``gidx``."""
        order, start = self._group_ranges()
        slot = np.repeat(np.arange(gidx.size), start[gidx + 1] - start[gidx])
        ids = order[_run_positions(start[gidx], start[gidx + 1])]
        g = node_grids(self.kernels.u[ids], self.weights[ids] * self._norm[ids], slot,
                       gidx.size, float(self.kernels.s[0]), n).reshape(gidx.size, -1)
        mass = np.exp(self.groups().log_mass[gidx])
        with np.errstate(divide='ignore', invalid='ignore'):
            return np.where(mass[:, None] > 0, g / mass[:, None], 0.0).astype(np.float32)

    def buckets(self) -> Tuple[np.ndarray, np.ndarray, float, int]:
        """
        Return the spatial index of the kernels (order, sorted keys, cell edge, cells per axis).

        Uniform cells of edge ``(TOL.cut_off + TOL.gather_margin) * max s`` over the box plus
        one cell on every side (kernels farther out are clipped into the outer cells); the key
        is ``(ix * cells + iy) * cells + iz``, so each (ix, iy) column is one contiguous range.
        Built once per density on first use (idempotent, so concurrent queries may race).
        """
        b = self._buckets
        if b is None:
            edge = (TOL.cut_off + TOL.gather_margin) * float(self.kernels.s.max())
            cells = int(math.ceil(1.0 / edge)) + 2
            c = np.clip(np.floor(self.kernels.u / edge).astype(np.int64) + 1, 0, cells - 1)
            keys = (c[:, 0] * cells + c[:, 1]) * cells + c[:, 2]
            order = np.argsort(keys, kind='stable')
            self._bucket_keys = keys
            b = self._buckets = (order, keys[order], edge, cells)
        return b

    @staticmethod
    def from_particles(object_id: Sequence, features: np.ndarray, cp: np.ndarray,
                       clearance: np.ndarray, config: DensityConfig) -> 'CompoundKDE':
        """Build a density from successful experiences (one particle each)."""
        features = np.asarray(features, dtype=np.float64)
        cp = np.asarray(cp, dtype=np.float64).reshape(-1, 3)
        features = features.reshape(cp.shape[0], -1) if cp.shape[0] else \
            features.reshape(0, features.shape[-1] if features.ndim == 2 else 0)
        _, obj = np.unique(np.asarray(object_id, dtype=str), return_inverse=True)
        return CompoundKDE(Kernels.raw(config.box.standardise(cp), features, obj.reshape(-1),
                                       np.asarray(clearance, dtype=np.float64), config), config)

    @property
    def feature_dimension(self) -> int:
        """Return d, the feature dimension (0 when empty)."""
        return int(self.kernels.f.shape[1]) if len(self.kernels) else 0

    def check_features(self, f0: Sequence[float]) -> np.ndarray:
        """Coerce f0 to (d,) float or raise QueryError (no_experiences, wrong_dimension, ...)."""
        if len(self.kernels) == 0:
            raise QueryError('no_experiences', 'no experiences: the density has no particles')
        f0 = np.asarray(f0, dtype=np.float64).reshape(-1)
        if f0.size != self.feature_dimension:
            raise QueryError('wrong_dimension', f'features have dimension {f0.size}, expected '
                             f'{self.feature_dimension} (the feature dimension of the store)')
        if not np.isfinite(f0).all():
            raise QueryError('invalid_features', 'features contain NaN or inf; expected finite '
                             'values')
        return f0

    def log_feature_factor(self, f0: np.ndarray) -> np.ndarray:
        """Return (m,) log(w_i Nd(f0; f_i, t_i^2)); raise QueryError('no_support') if none."""
        groups = self.groups()
        return self._log_w + groups.log_factor(f0)[groups.index]

    def _support(self, f0: Sequence[float]) -> Tuple[np.ndarray, np.ndarray]:
        """Return (log Nd(f0; f_g, t_g^2) (G,), active (G,) bool): the groups carrying weight."""
        return self._support_checked(self.check_features(f0))

    def _support_checked(self, f0: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return :meth:`_support` for features already checked."""
        groups = self.groups()
        index = self.feature_index()
        if index is not None:
            gidx, lf_active = index.support(f0)
            lf = np.full(groups.log_mass.size, -math.inf)
            lf[gidx] = lf_active
            active = np.zeros(lf.size, dtype=bool)
            active[gidx] = True
            return lf, active
        lf = groups.log_factor(f0)
        return lf, carries_weight(groups.log_mass + lf, lf.size)

    def _conditional(self, lf: np.ndarray, active_groups: np.ndarray) -> Conditional:
        """Return the mixture over u of the weighted kernels of the active groups."""
        groups = self.groups()
        loga = self._log_w + lf[groups.index]
        active = active_groups[groups.index] & self._positive
        top = float(loga[active].max())
        rel = np.exp(loga - top, out=loga)
        k = self.kernels
        if self._plateau and int(active.sum()) > TOL.merge_above:
            order, keys, edge, cells = self.buckets()
            idx = order[active[order]]
            return Conditional(k.u[idx], self._s2[idx], rel[idx] * self._norm[idx],
                               self._mean_clear[idx], k.count[idx], top,
                               keys[active[order]], edge, cells)
        if active.all():
            return Conditional(k.u, self._s2, rel * self._norm, self._mean_clear, k.count, top)
        idx = np.flatnonzero(active)
        return Conditional(k.u[idx], self._s2[idx], rel[idx] * self._norm[idx],
                           self._mean_clear[idx], k.count[idx], top)

    def _group_conditional(self, group: int) -> Conditional:
        """
        Return one group's own cp mixture (f0 factor 1): :meth:`_conditional` of that group.

        Gathered from the group's run of kernels (not a mask over every kernel), in the same
        order and with the same values as ``_conditional(zeros, only this group)``: ascending
        kernel index, or, on the bucketed path, by bucket key with ties by index (the order of
        :meth:`buckets`' stable sort), so the group's mode is the one searched before.
        """
        order, start = self._group_ranges()
        ids = order[start[group]:start[group + 1]]
        ids = ids[self._positive[ids]]
        loga = self._log_w[ids]
        top = float(loga.max())
        rel = np.exp(loga - top)
        k = self.kernels
        if self._plateau and ids.size > TOL.merge_above:
            _, _, edge, cells = self.buckets()
            key = self._bucket_keys[ids]
            sort = np.argsort(key, kind='stable')
            ids, rel, key = ids[sort], rel[sort], key[sort]
            return Conditional(k.u[ids], self._s2[ids], rel * self._norm[ids],
                               self._mean_clear[ids], k.count[ids], top, key, edge, cells)
        return Conditional(k.u[ids], self._s2[ids], rel * self._norm[ids],
                           self._mean_clear[ids], k.count[ids], top)

    def conditional(self, f0: Sequence[float]) -> Conditional:
        """Return the density conditioned on f0, restricted to the kernels carrying weight."""
        return self._conditional(*self._support(f0))

    def density(self, cp: np.ndarray, f0: Sequence[float]) -> np.ndarray:
        """Return d(cp, f0) at cp (k, 3) (normalised cp), over every kernel carrying weight."""
        cond = self.conditional(f0)
        dens, _ = cond.evaluate(self.config.box.standardise(np.atleast_2d(cp)))
        return dens * math.exp(cond.log_scale)

    def group_mode(self, group: int) -> Tuple[np.ndarray, float, float, int, int, int]:
        """
        Return the maximum of one feature group's own cp mixture (searched once per group).

        ``(u*, log sum_i w_i N3(u*; u_i, s_i^2), expected clearance at u*, particles, kernels,
        iterations)`` over the group's kernels of weight > 0. Conditioned on any f0 whose
        support is this group alone, the density is this mixture times ``Nd(f0; f_g, t_g^2)``,
        so its argmax and clearance do not depend on f0 (see :meth:`query`).
        """
        mode = self._modes.get(group)
        if mode is None:
            cond = self._group_conditional(group)
            u, dens, csum, it = search(cond, self.config.sigma_p)
            mode = (u, math.log(dens) + cond.log_scale if dens > 0 else -math.inf,
                    float(csum / dens) if dens > 0 else 0.0,
                    int(round(float(cond.count.sum()))), len(cond), it)
            self._modes[group] = mode     # idempotent: concurrent queries may race
        return mode

    def warm(self, max_groups: int = 100) -> int:
        """
        Search every feature group's mode now, so that no query pays for it.

        Also builds the k-d tree over the group features and the multi-group path's per-group
        start grids (or, with too many groups to keep grids, its binning of the kernels), where
        they are used, whatever the number of groups.

        :return: the groups searched; 0 (no mode searched) when there are more than
            ``max_groups`` (a store whose every particle has its own features: queries search
            anyway).
        """
        count = len(self.groups().log_mass)
        if self._object_clusters() is not None:     # per-particle features: by object
            self._cluster_log_w(self._object_clusters())
            return 0
        self.feature_index()
        if count > 1 and self._plateau:     # the multi-group path's start grids
            if self._group_grids() is None:
                s = float(self.kernels.s[0])
                self._binning(s, int(math.ceil(TOL.group_grid_cells / s)))
        if count > max_groups:
            return 0
        for group in range(count):
            self.group_mode(group)
        return count

    def query(self, f0: Sequence[float]) -> QueryResult:
        """
        Return cp* = argmax over the search box of d(cp, f0), with density and clearance.

        When a single feature group carries weight (an object's particles share one feature
        vector: the common case of a sweep), the conditional is that group's own mixture
        scaled by ``Nd(f0; f_g, t_g^2)``: cp* is :meth:`group_mode`, searched once per group
        (per density: a snapshot after an insert searches again), and the density is scaled
        exactly (not approximated). Several groups of raw particles with more than
        ``TOL.merge_above`` kernels together take :meth:`_multi_query` (starts from cached
        per-group grids, polish on the kernels near each start, exact evaluation over every
        active kernel). Per-particle features of few objects take :meth:`_cluster_query`.
        Otherwise the mixture of the active groups' kernels is searched.
        """
        f0 = self.check_features(f0)
        clusters = self._object_clusters()
        if clusters is not None:
            return self._cluster_query(f0, clusters)
        gidx, lf = self._active(f0)
        if gidx.size == 1:
            g = int(gidx[0])
            u, log_d, clearance, particles, kernels, it = self.group_mode(g)
            return QueryResult(self.config.box.unstandardise(u), u.copy(),
                               math.exp(log_d + float(lf[0])), clearance, particles, kernels, it)
        if self._plateau:
            kernels = int(np.take(self.groups().size, gidx).sum())
            if kernels > TOL.merge_above:
                return self._multi_query(gidx, lf, kernels)
        return self._general_query(gidx, lf)

    def _general_query(self, gidx: np.ndarray, lf_active: np.ndarray) -> QueryResult:
        """Search the conditional mixture of the active groups (the path before #16)."""
        lf = np.full(self.groups().log_mass.size, -math.inf)
        lf[gidx] = lf_active
        active = np.zeros(lf.size, dtype=bool)
        active[gidx] = True
        cond = self._conditional(lf, active)
        u, dens, csum, it = search(cond, self.config.sigma_p)
        clearance = float(csum / dens) if dens > 0 else 0.0
        return QueryResult(self.config.box.unstandardise(u), u,
                           float(dens) * math.exp(cond.log_scale), clearance,
                           int(round(float(cond.count.sum()))), len(cond), it)

    def _multi_query(self, gidx: np.ndarray, lf: np.ndarray, kernels: int) -> QueryResult:
        """
        Return the argmax of a mixture of several groups of raw particles (one bandwidth s).

        Starts: the local maxima of the conditional's smoothed grid
        (:func:`~pegflex_learning.mode_search.node_grids`; those within
        ``TOL.multi_ratio`` of the best, at most ``TOL.plateau_candidates``), combined from
        the cached per-group grids (float32) of the groups whose mass reaches ``TOL.grid_mass``
        of the heaviest (the others change the start grid by less than that fraction of its
        best value, well inside ``TOL.multi_ratio``; they still enter the polish), or binned
        from the active kernels when there are too many groups to keep grids; each moved to the
        vertex of the grid's parabola.
        Polish: :func:`~pegflex_learning.mode_search.polish` (find_mode's accelerated search,
        one start at a time) on every active kernel
        (:func:`~pegflex_learning.mode_search.moment_point`: no cut-off), so the density and
        clearance it reports at the answer are exact. The kernels come from :meth:`_by_group`'s
        blocks: the main block's active groups (their weight change since it was built added
        to their log factor) and the tail's.
        """
        groups = self.groups()
        b = self._by_group()
        top = float((lf + np.take(self._log_w_max, gidx)).max())  # log_a below: no overflow
        rel_lf = lf - top
        gm, lm, gt, lt = gidx, rel_lf, gidx[:0], rel_lf[:0]
        if b.main_kernels < len(self.kernels):  # an extended density: shifts and a tail
            size = b.main.start.size - 1        # the main block's groups (the others: tail)
            if int(gidx[-1]) >= size:
                gm, lm = gidx[gidx < size], rel_lf[gidx < size]
            lm = lm + np.take(b.shift, gm)
            if not np.isfinite(lm).all():       # groups moved to the tail
                gm, lm = gm[np.isfinite(lm)], lm[np.isfinite(lm)]
            at = np.minimum(np.searchsorted(gidx, b.tail_groups), gidx.size - 1)
            hit = gidx[at] == b.tail_groups     # the active groups with kernels in the tail
            gt, lt = b.tail_groups[hit], rel_lf[at[hit]]
        parts = [p for p in (_selection(b.main, gm, lm), _selection(b.tail, gt, lt))
                 if p is not None]

        def take(name: str) -> np.ndarray:      # one per-kernel array of every part
            out = [getattr(m, name) if pos is None else np.take(getattr(m, name), pos, axis=0)
                   for m, pos, _ in parts]
            return out[0] if len(out) == 1 else np.concatenate(out)
        # by columns (11, n): the product at each polish step reads them several times faster
        # than a transposed view of gathered rows, and gathering columns costs as much as rows
        blocks = [(m.moments if pos is None else m.moments.take(pos), extra)
                  for m, pos, extra in parts]

        def log_peaks() -> np.ndarray:
            out = [(m.log_peak if pos is None else np.take(m.log_peak, pos)) + extra
                   for m, pos, extra in parts]
            return out[0] if len(out) == 1 else np.concatenate(out)
        s = float(self.kernels.s[0])
        grids = self._group_grids()
        peak = None
        if grids is not None:
            n = grids.n
            mass = groups.log_mass[gidx] + lf
            heavy = np.flatnonzero(mass >= float(mass.max()) + math.log(TOL.grid_mass))
            rel = np.exp(mass[heavy] - top).astype(np.float32)
            # float32: grid_maxima_starts reads float64
            grid = grids.combined(gidx[heavy], rel).reshape((n + 1,) * 3)
        else:
            n = int(math.ceil(TOL.group_grid_cells / s))
            peak = log_peaks()
            # float32 heights for the start grid (below exp(-87) taken at it: no subnormals)
            grid = self._binned_grid(take('ids'), np.exp(np.maximum(peak, -87.0).astype(
                np.float32)), s, n)
        starts = grid_maxima_starts(grid)
        if starts is None:                  # the heaviest kernel's centre
            peak = log_peaks() if peak is None else peak
            starts = np.clip(take('u')[int(np.argmax(peak))], 0.0, 1.0)[None]
        at, exact = moment_point(blocks, s * s)
        u, dens, csum, it = polish(at, starts, self.config.sigma_p, slack=TOL.polish_slack,
                                   exact=exact, prune=TOL.polish_prune)
        particles = int(round(float(np.take(self._group_count, gidx).sum())))
        return QueryResult(self.config.box.unstandardise(u), u, float(dens) * math.exp(top),
                           float(csum / dens) if dens > 0 else 0.0, particles, kernels, it)

    def _object_clusters(self) -> Optional[ObjectClusters]:
        """
        Return the kernels by object (:mod:`pegflex_learning.clusters`), or None if not used.

        Used for raw particles of one bandwidth pair (s, t), more than ``TOL.merge_above`` of
        them, whose features are mostly their own (feature groups above
        ``TOL.cluster_groups`` of the kernels) and which belong to few objects (at most
        ``groups / TOL.cluster_objects``); built once per density on first use and kept by
        :meth:`extended` (the appended rows scanned as a tail) until the tail outgrows
        ``TOL.tail_fraction`` of it (at least ``TOL.tail_kernels``).
        """
        c = self._clusters
        if c is not None or self._cluster_choice is False:
            return c
        k = self.kernels
        m = len(k)
        use = False
        if self._plateau and m > TOL.merge_above and float(k.t.max()) == float(k.t.min()):
            size = self.groups().log_mass.size
            objects = int(np.count_nonzero(np.bincount(k.obj)))
            use = size >= TOL.cluster_groups * m and objects * TOL.cluster_objects <= size
        if not use:
            self._cluster_choice = False
            return None
        with self._lock:
            c = self._clusters
            if c is None:
                s = float(k.s[0])
                c = self._clusters = ObjectClusters.of(
                    k.u, k.f.reshape(m, -1), k.obj, self._mean_clear, s,
                    int(math.ceil(TOL.group_grid_cells / s)))
                self._cluster_choice = True
        return c

    def _cluster_log_w(self, c: ObjectClusters) -> Tuple[np.ndarray, np.ndarray]:
        """Return (log weights in c's order, the largest per cluster) of this density."""
        r = self._cluster_w
        if r is None:
            lw = self._log_w[c.order]
            r = self._cluster_w = (lw, np.maximum.reduceat(lw, c.start[:-1]))
        return r

    def _cluster_query(self, f0: np.ndarray, c: ObjectClusters) -> QueryResult:
        """
        Return the argmax for per-particle features, touching only the objects near f0.

        Support: the truncation rule of :meth:`query` (a particle is kept when its mass
        ``w_i Nd(f0; f_i, t^2)`` exceeds ``TOL.active_fraction`` times the mean group mass
        ``A / G``), applied to the particles of the clusters taken in order of their bound
        (:meth:`~pegflex_learning.clusters.ObjectClusters.candidates`) until the next bound
        falls below ``TOL.active_fraction`` times the mass summed so far over G: each cluster
        left out holds only particles the rule drops, and, as for :class:`FeatureIndex`, A is
        summed over the clusters taken (at most the dropped fraction below the full sum), so
        the kept particles are the brute-force rule's, plus any within that margin of its
        threshold. The rows appended after the structure (inserts) are scanned. Then, as
        :meth:`_multi_query`: a start grid binned from the kept particles' peak heights, the
        polish over them (each cluster's run one block, dropped members at weight 0; more than
        ``TOL.cluster_runs`` runs gathered into one) and the answer's density and clearance
        in float64 over every kept particle.
        """
        k = self.kernels
        m = len(k)
        s = float(k.s[0])
        s2 = s * s
        groups = self.groups()          # one t: its feature normalisation
        inv2t2, log_norm = float(groups.inv2t2[0]), float(groups.log_norm[0])
        log_peak = -1.5 * math.log(2.0 * math.pi * s2)
        lw, lw_max = self._cluster_log_w(c)
        e_min = math.inf
        total = -math.inf
        tail_mass = None
        if m > c.count:
            e = ((k.f[c.count:].reshape(m - c.count, -1) - f0) ** 2).sum(1) * inv2t2
            e_min = float(e.min())
            tail_mass = self._log_w[c.count:] + (log_norm - e)
            total = _log_sum(tail_mass)
        by, bound, least = c.candidates(f0, lw_max, log_norm, inv2t2)
        cut = math.log(TOL.active_fraction / groups.log_mass.size)
        taken: List[Tuple[int, np.ndarray]] = []
        for j, b in zip(by.tolist(), bound.tolist()):
            if b == -math.inf or b < total + cut:
                break
            lf = c.log_factor(j, f0, log_norm, inv2t2)
            lo, hi = int(c.start[j]), int(c.start[j + 1])
            mass = lw[lo:hi] + lf
            e_min = min(e_min, log_norm - float(lf.max()))
            total = float(np.logaddexp(total, _log_sum(mass)))
            taken.append((j, mass))
        if not e_min <= TOL.max_exponent:   # the nearest particle, among every cluster
            for j in by[least < e_min].tolist():
                lf = c.log_factor(j, f0, log_norm, inv2t2)
                e_min = min(e_min, log_norm - float(lf.max()))
            if not e_min <= TOL.max_exponent:
                raise QueryError('no_support', f'no particle carries weight near these '
                                 f'features: the nearest is {math.sqrt(2 * e_min):.3g} sigma_o '
                                 f'away')
        masses = [mass for _, mass in taken] + ([] if tail_mass is None else [tail_mass])
        every = masses[0] if len(masses) == 1 else np.concatenate(masses) if masses else \
            np.full(1, -math.inf)
        kept = self._cluster_rule(c, taken, every)
        top = float(every[kept].max())
        runs, blocks, at = [], [], 0
        count = 0.0
        for j, mass in taken:
            keep = kept[at:at + mass.size]
            at += mass.size
            if not keep.any():
                continue
            lo, hi = int(c.start[j]), int(c.start[j + 1])
            extra = np.where(keep, mass - top, -math.inf)
            runs.append((j, lo, hi, extra))
            count += float(k.count[c.order[lo:hi][keep]].sum())
        kernels = int(np.count_nonzero(kept))
        if len(runs) > TOL.cluster_runs:
            pos = _run_positions(np.array([r[1] for r in runs]), np.array([r[2] for r in runs]))
            extra = np.concatenate([r[3] for r in runs])
            blocks.append((c.moments.take(pos), extra))
        else:
            blocks.extend((c.moments.part(lo, hi), extra) for _, lo, hi, extra in runs)
        heights = [(j, np.exp(np.maximum(extra + log_peak, -87.0))) for j, _, _, extra in runs]
        grid = smooth_nodes(c.start_grid(heights).reshape((1,) + (c.big,) * 3), s,
                            c.n_grid)[0]
        if tail_mass is not None:
            keep = kept[at:]
            if keep.any():
                rows = np.flatnonzero(keep) + c.count
                u_t = k.u[rows]
                log_h = tail_mass[keep] - top + log_peak
                count += float(k.count[rows].sum())
                blocks.append((MomentColumns.of(u_t, log_h, self._mean_clear[rows], s2), 0.0))
                grid += node_grids(u_t, np.exp(np.maximum(log_h, -87.0)),
                                   np.zeros(rows.size, dtype=np.int64), 1, s, c.n_grid)[0]
        starts = grid_maxima_starts(grid)
        if starts is None:                  # the heaviest kernel's centre
            best = int(np.argmax(every))
            ids = c.kernel_ids([j for j, _ in taken], m)
            starts = np.clip(k.u[ids[best]], 0.0, 1.0)[None]
        at_point, exact = moment_point(blocks, s2)
        u, dens, csum, it = polish(at_point, starts, self.config.sigma_p,
                                   slack=TOL.polish_slack, exact=exact,
                                   prune=TOL.polish_prune)
        return QueryResult(self.config.box.unstandardise(u), u, float(dens) * math.exp(top),
                           float(csum / dens) if dens > 0 else 0.0, int(round(count)), kernels,
                           it)

    def _cluster_rule(self, c: ObjectClusters, taken: List[Tuple[int, np.ndarray]],
                      every: np.ndarray) -> np.ndarray:
        """
        Return the truncation rule's mask over ``every``: per feature group, as query's.

        ``every``: the taken clusters' masses, then the tail's. Where every group is one
        kernel that is the rule on the masses themselves; otherwise (particles sharing
        features, e.g. two cps tried on one scan) the masses are summed per group first and a
        kept group keeps its members of weight > 0. A group whose members lie partly in
        clusters not taken misses their mass, each of which is below the rule's threshold.
        """
        groups = self.groups()
        size = groups.log_mass.size
        if size == len(self.kernels):
            return carries_weight(every, size)
        gid = groups.index[c.kernel_ids([j for j, _ in taken], len(self.kernels))]
        top = float(every.max()) if every.size else -math.inf
        if not math.isfinite(top):
            return carries_weight(every, size)          # raises no_support
        mass = np.bincount(gid, weights=np.exp(every - top), minlength=size)
        present = np.flatnonzero(np.bincount(gid, minlength=size))
        with np.errstate(divide='ignore'):
            keep = np.zeros(size, dtype=bool)
            keep[present[carries_weight(np.log(mass[present]) + top, size)]] = True
        return keep[gid] & np.isfinite(every)


def _log_sum(x: np.ndarray) -> float:
    """
    Return log(sum(exp(x))) (-inf for none or all -inf).

    Written here: scipy.special.logsumexp gives the same value but cost 0.67 ms against 0.04
    ms for 30k values here (its generic array handling), and the per-particle path calls it
    once per object taken.
    """
    top = float(x.max()) if x.size else -math.inf
    if not math.isfinite(top):
        return -math.inf
    return top + math.log(float(np.exp(x - top).sum()))
