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

This module is the model: configuration, kernels, weights, feature groups and
:class:`CompoundKDE`. The conditional mixture and the tolerances :data:`TOL` live in
:mod:`pegflex_learning.mixture`, the searches in :mod:`pegflex_learning.mode_search`; the names
of both that callers use are importable from here too.
"""

from dataclasses import dataclass, field
import math
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from .mixture import Conditional, TOL, Tolerances  # noqa: F401 (Tolerances: re-exported)
from .mode_search import merge_cells, search  # noqa: F401 (merge_cells: re-exported)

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
    with np.errstate(divide='ignore', invalid='ignore'):
        w = np.where(c_i > 0, csum / np.where(c_i > 0, c_i, 1.0), count / m_obj[obj])
    return w / n_present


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
        """Group ``kernels`` (exact equality of features and t); O(m d) for sorted stores."""
        m = len(kernels)
        d = kernels.f.shape[1] if kernels.f.ndim == 2 else 0
        rows = np.ascontiguousarray(np.column_stack([kernels.f.reshape(m, d), kernels.t]))
        # runs of equal consecutive rows first (stores are appended object by object), then
        # the distinct values among the runs' first rows
        heads = np.flatnonzero(np.concatenate([[True], (rows[1:] != rows[:-1]).any(1)])) \
            if m else np.zeros(0, dtype=np.int64)
        key = rows[heads].view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1])))
        _, first, run_group = np.unique(key.reshape(-1), return_index=True,
                                        return_inverse=True)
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
        e = (self.fn2 - 2.0 * (self.fc @ f0c) + float(f0c @ f0c)) * self.inv2t2
        np.maximum(e, 0.0, out=e)
        e_min = float(e.min())
        if not e_min <= TOL.max_exponent:
            raise QueryError('no_support', f'no particle carries weight near these features: '
                             f'the nearest is {math.sqrt(2 * e_min):.3g} sigma_o away')
        return np.subtract(self.log_norm, e, out=e)


class CompoundKDE:
    """
    An immutable compound KDE (eq. 12-13) over kernels; thread-safe to query.

    :param kernels: the kernels (u in box units).
    :param config: bandwidths (used for candidates), weighting and box.
    """

    def __init__(self, kernels: Kernels, config: DensityConfig) -> None:
        self.kernels = kernels
        self.config = config
        k = kernels
        self.weights = kernel_weights(k.obj, k.count, k.csum, config.weighting)
        with np.errstate(divide='ignore'):
            self._log_w = np.log(self.weights)
        self._mean_clear = np.where(k.count > 0, k.csum / np.maximum(k.count, 1e-300), 0.0)
        self._positive = self.weights > 0
        self.particles = int(round(float(k.count.sum()))) if len(k) else 0
        self._s2 = k.s * k.s
        self._norm = (2.0 * np.pi * self._s2) ** -1.5
        # the smoothed-grid search needs one bandwidth s for all kernels (raw particles)
        self._plateau = bool(len(k)) and float(k.s.max()) <= float(k.s.min()) * (1 + 1e-9) \
            and float(k.s.min()) * TOL.plateau_cells * TOL.plateau_max_cells >= 1.0
        self._buckets: Optional[Tuple[np.ndarray, np.ndarray, float, int]] = None
        self._groups: Optional[FeatureGroups] = None
        self._modes: Dict[int, Tuple] = {}

    def groups(self) -> 'FeatureGroups':
        """Return the kernels' feature grouping, built once per density on first use."""
        g = self._groups
        if g is None:
            g = self._groups = FeatureGroups.of(self.kernels, self.weights)
        return g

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
        f0 = self.check_features(f0)
        groups = self.groups()
        lf = groups.log_factor(f0)
        log_mass = groups.log_mass + lf
        top = float(log_mass.max())
        if not math.isfinite(top):
            raise QueryError('no_support', 'no particle carries weight near these features')
        rel = np.exp(log_mass - top)
        return lf, rel > TOL.active_fraction * rel.sum() / rel.size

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
            only = np.zeros(len(self.groups().log_mass), dtype=bool)
            only[group] = True
            cond = self._conditional(np.zeros(only.size), only)
            u, dens, csum, it = search(cond, self.config.sigma_p)
            mode = (u, math.log(dens) + cond.log_scale if dens > 0 else -math.inf,
                    float(csum / dens) if dens > 0 else 0.0,
                    int(round(float(cond.count.sum()))), len(cond), it)
            self._modes[group] = mode     # idempotent: concurrent queries may race
        return mode

    def warm(self, max_groups: int = 100) -> int:
        """
        Search every feature group's mode now, so that no query pays for it.

        :return: the groups searched; 0 (nothing done) when there are more than ``max_groups``
            (a store whose every particle has its own features: queries search anyway).
        """
        count = len(self.groups().log_mass)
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
        exactly (not approximated). Otherwise the mixture of the active groups' kernels is
        searched.
        """
        lf, active = self._support(f0)
        if int(active.sum()) == 1:
            g = int(np.argmax(active))
            u, log_d, clearance, particles, kernels, it = self.group_mode(g)
            return QueryResult(self.config.box.unstandardise(u), u.copy(),
                               math.exp(log_d + float(lf[g])), clearance, particles, kernels, it)
        cond = self._conditional(lf, active)
        u, dens, csum, it = search(cond, self.config.sigma_p)
        clearance = float(csum / dens) if dens > 0 else 0.0
        return QueryResult(self.config.box.unstandardise(u), u,
                           float(dens) * math.exp(cond.log_scale), clearance,
                           int(round(float(cond.count.sum()))), len(cond), it)
