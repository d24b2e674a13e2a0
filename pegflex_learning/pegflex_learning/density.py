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
mixture over u; its maximum over the unit cube is found by :func:`search` (for one-bandwidth
kernels :func:`plateau_search`, else :func:`find_mode`: candidates from the heaviest kernels
and the heaviest cells of a weighted histogram, then bound-constrained weighted mean-shift,
switched to a Newton step wherever the Hessian is negative definite and the step stays within
a trust radius, with an ascent check). When a single group remains, the mixture is that
group's own cp mixture times the constant ``Nd(f0; f_g, t_g^2)``: its argmax and expected
clearance do not depend on f0, so :meth:`CompoundKDE.group_mode` searches it once per group
and every query of that group scales its density exactly (not an approximation).
"""

from dataclasses import dataclass, field
import math
from typing import Callable, Dict, Optional, Sequence, Tuple

import numpy as np

WEIGHTINGS = ('clearance', 'equal')


@dataclass(frozen=True)
class Tolerances:
    """The numerical tolerances of the density and its mode search, in one place."""

    active_fraction: float = 1e-6   # groups below this x mean group mass: dropped
    max_exponent: float = 700.0     # |f0 - f_i|^2 / 2 t^2 beyond this for all i: no support
    step_tolerance: float = 1e-6    # [box units] mode search converged when every step is below
    max_iterations: int = 80        # mode search iteration cap
    grid_cells: int = 40            # search grid: at most this many cells per box edge
    grid_reach: float = 4.0         # [s_i] kernels farther than this outside the box: not binned
    grid_candidates: int = 6        # local maxima of the smoothed grid followed, at most
    grid_ratio: float = 0.3         # local maxima below this x the grid's best are not followed
    merge_above: int = 400          # conditionals with more kernels search a binned copy first
    merge_cell: float = 1.0         # [narrowest s] cell edge of the binned copy
    coarse_tolerance: float = 1e-3  # [box units] step tolerance on the binned copy
    coarse_ratio: float = 0.98      # binned modes within this of the best are polished exactly
    merge_distance: float = 1e-4    # [box units] candidates closer than this follow one path
    chunk_elements: int = 2_000_000  # (candidates x kernels) evaluated per numpy block
    plateau_cells: float = 1.5      # smoothed-grid path: grid cells per bandwidth s
    plateau_max_cells: int = 64     # ... at most this many per box edge (else the binned path)
    plateau_candidates: int = 4     # local maxima of the smoothed grid polished, at most
    plateau_ratio: float = 0.5      # ... and only those reaching this x the grid's best
    cut_off: float = 4.0            # [s] polish: kernels farther from the point are left out
    gather_margin: float = 1.5      # [s] polish: a point may move this far before re-gathering
    polish_iterations: int = 40     # polish iteration cap (Newton from a grid maximum)
    polish_tolerance: float = 1e-5  # [box units] polish converged when every step is below
    polish_drop: float = 0.005      # polish: paths this fraction below the best stop early
    local_above: int = 20_000       # polish: larger conditionals use kernels near each point


TOL = Tolerances()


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
class Conditional:
    """
    The density conditioned on f0: a weighted 3-D mixture ``scale * sum a_i N3(u; u_i, s_i)``.

    ``a`` already holds the Gaussian normaliser of each cp kernel.
    """

    u: np.ndarray
    s2: np.ndarray
    a: np.ndarray
    clear: np.ndarray
    count: np.ndarray
    log_scale: float
    keys: Optional[np.ndarray] = None   # (n,) sorted bucket cell of each kernel (or None)
    cell_edge: float = 0.0              # [box units] bucket cell edge
    cells: int = 0                      # bucket cells per axis

    def __len__(self) -> int:
        return int(self.u.shape[0])

    def evaluate(self, x: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return (density without scale, kernel-weighted clearance sum) at x (k, 3)."""
        x = np.atleast_2d(x)
        dens = np.empty(x.shape[0])
        csum = np.empty(x.shape[0])
        step = max(1, TOL.chunk_elements // max(1, self.u.shape[0]))
        for i in range(0, x.shape[0], step):
            k = self._k(x[i:i + step])
            dens[i:i + step] = k.sum(axis=1)
            csum[i:i + step] = k @ self.clear
        return dens, csum

    def _k(self, x: np.ndarray) -> np.ndarray:
        r2 = (x * x).sum(1)[:, None] - 2.0 * x @ self.u.T + (self.u * self.u).sum(1)[None, :]
        return self.a * np.exp(-np.maximum(r2, 0.0) / (2.0 * self.s2))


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


def search(cond: Conditional, sigma_p: float) -> Tuple[np.ndarray, float, float, int]:
    """
    Return (u*, density without scale, clearance sum, iterations) of the mixture's maximum.

    Small mixtures (``TOL.merge_above`` kernels or fewer) run :func:`find_mode` from
    :func:`grid_starts` directly. Larger ones first search :func:`merge_cells`' binned copy
    (far fewer kernels, same mass and second moments per cell; from :func:`grid_starts`, to
    ``TOL.coarse_tolerance``), then polish every binned mode
    within ``TOL.coarse_ratio`` of the best with :func:`find_mode` on the exact kernels, so
    that the answer is a maximum of the exact density (the binned copy only picks the basin).
    """
    if len(cond) <= TOL.merge_above:
        return find_mode(cond, sigma_p)
    if cond.keys is not None:
        return plateau_search(cond, sigma_p)
    coarse = merge_cells(cond)
    if coarse is None:
        return find_mode(cond, sigma_p)
    modes, dens, it0 = find_mode(coarse, sigma_p, all_modes=True,
                                 tolerance=TOL.coarse_tolerance)
    starts = modes[dens >= TOL.coarse_ratio * dens.max()]
    u, d, c, it = find_mode(cond, sigma_p, starts)
    return u, d, c, it0 + it


def merge_cells(cond: Conditional) -> Optional[Conditional]:
    """
    Return a binned copy of ``cond``: one kernel per occupied grid cell (moment matching).

    Cells of edge ``TOL.merge_cell`` times the narrowest ``s``, over the box plus
    ``TOL.grid_reach`` bandwidths (kernels farther outside are left out: their density in the
    box is below exp(-reach^2 / 2) of their peak); each cell's kernel carries its members' mass,
    their weighted mean and variance ``mean(s_i^2) + mean|u_i - mu|^2 / 3``. None when that
    would not reduce the kernels much (or none is near the box).
    """
    s2 = cond.s2
    s_ref = math.sqrt(float(s2.min()))
    h = max(TOL.merge_cell * s_ref, 1.0 / TOL.grid_cells)
    reach = TOL.grid_reach * math.sqrt(float(s2.max()))
    pad = int(math.ceil(reach / h))
    n = int(math.ceil(1.0 / h)) + 2 * pad
    idx = np.floor(cond.u * (1.0 / h)).astype(np.int64) + pad
    inside = ((idx >= 0) & (idx < n)).all(1)
    if not inside.all():
        idx = idx[inside]
        u, s2, a = cond.u[inside], s2[inside], cond.a[inside]
    else:
        u, a = cond.u, cond.a
    if u.shape[0] == 0:
        return None
    flat = (idx[:, 0] * n + idx[:, 1]) * n + idx[:, 2]
    cells, group = np.unique(flat, return_inverse=True)
    if cells.size > 0.5 * len(cond):
        return None
    mass = a * (2.0 * np.pi * s2) ** 1.5
    g = cells.size
    m = np.bincount(group, weights=mass, minlength=g)
    mu = np.stack([np.bincount(group, weights=mass * u[:, j], minlength=g)
                   for j in range(3)], axis=1) / m[:, None]
    second = np.bincount(group, weights=mass * (s2 + np.einsum('ij,ij->i', u, u) / 3.0),
                         minlength=g) / m
    var = np.maximum(second - np.einsum('ij,ij->i', mu, mu) / 3.0, float(s2.min()))
    return Conditional(mu, var, m * (2.0 * np.pi * var) ** -1.5, np.zeros(g), np.zeros(g),
                       cond.log_scale)


def _shift_sum(g: np.ndarray, taps: np.ndarray, axis: int) -> np.ndarray:
    """Return the correlation of g with symmetric taps (2r+1,) along axis (zeros outside)."""
    r = taps.size // 2
    out = taps[r] * g
    o = np.moveaxis(out, axis, 0)
    v = np.moveaxis(g, axis, 0)
    for j in range(1, r + 1):
        o[j:] += taps[r - j] * v[:-j]
        o[:-j] += taps[r + j] * v[j:]
    return out


def _max3(g: np.ndarray) -> np.ndarray:
    """Return the maximum over each cell's 3x3x3 neighbourhood (cells outside g ignored)."""
    out = g
    for axis in range(3):
        v = np.moveaxis(out, axis, 0)
        m = v.copy()
        np.maximum(m[1:], v[:-1], out=m[1:])
        np.maximum(m[:-1], v[1:], out=m[:-1])
        out = np.moveaxis(m, 0, axis)
    return out


def grid_starts(cond: Conditional) -> np.ndarray:
    """
    Return start points (k, 3) for the mode search: local maxima of a smoothed histogram.

    The kernels' peak heights ``a_i`` are binned on a grid over the box (cell edge the
    narrowest bandwidth ``s``, at most ``TOL.grid_cells`` cells per edge, two cells of padding
    outside into which kernels up to ``TOL.grid_reach * s_i`` outside the box are clipped;
    farther ones are left out) and smoothed by a 5-tap Gaussian of width ``s`` per axis. The
    centres of the in-box cells that are local maxima of the smoothed heights (26 neighbours
    in the box) and reach ``TOL.grid_ratio`` of the best, at most ``TOL.grid_candidates`` of
    them, best first, are the starts. If the heaviest kernel was not binned, its position
    clipped to the box is a start too.
    """
    s = np.sqrt(cond.s2)
    s_ref = float(s.min())
    n = int(min(TOL.grid_cells, max(1, math.ceil(1.0 / s_ref))))
    pad = 2
    taps = np.exp(-0.5 * (np.arange(-pad, pad + 1) / (n * s_ref)) ** 2)
    reach = TOL.grid_reach * s[:, None]
    binned = ((cond.u >= -reach) & (cond.u <= 1.0 + reach)).all(1)
    starts = []
    heavy = int(np.argmax(cond.a))
    if not binned[heavy]:
        starts.append(np.clip(cond.u[heavy], 0.0, 1.0)[None])
    if binned.any():
        u, a = (cond.u, cond.a) if binned.all() else (cond.u[binned], cond.a[binned])
        big = n + 2 * pad
        idx = np.clip(np.floor(u * n).astype(np.int64), -pad, n - 1 + pad) + pad
        flat = (idx[:, 0] * big + idx[:, 1]) * big + idx[:, 2]
        g = np.bincount(flat, weights=a, minlength=big ** 3).reshape(big, big, big)
        for axis in range(3):
            g = _shift_sum(g, taps, axis)
        g = np.ascontiguousarray(g[pad:pad + n, pad:pad + n, pad:pad + n])
        top = float(g.max())
        if top > 0:
            flat_g = g.reshape(-1)
            cand = np.flatnonzero((flat_g >= _max3(g).reshape(-1))
                                  & (flat_g >= TOL.grid_ratio * top))
            cand = cand[np.argsort(-flat_g[cand], kind='stable')][:TOL.grid_candidates]
            cells = np.stack(np.unravel_index(cand, (n, n, n)), axis=1)
            starts.append((cells + 0.5) / n)
    if not starts:
        starts.append(np.clip(cond.u[heavy], 0.0, 1.0)[None])
    return np.concatenate(starts)


def _derivatives(cond: Conditional, x: np.ndarray) -> Tuple[np.ndarray, ...]:
    """Return density (k,), gradient (k, 3), Hessian (k, 3, 3), mean-shift target (k, 3)."""
    k = x.shape[0]
    dens = np.empty(k)
    csum = np.empty(k)
    grad = np.empty((k, 3))
    hess = np.empty((k, 3, 3))
    target = np.empty((k, 3))
    inv = 1.0 / cond.s2
    half = -0.5 * inv
    eye = np.eye(3)
    for r in range(k):
        d = cond.u - x[r]                               # (n, 3)
        kk = cond.a * np.exp(np.einsum('ij,ij->i', d, d) * half)
        kw = kk * inv
        sw = kw.sum()
        dens[r] = kk.sum()
        csum[r] = kk @ cond.clear
        grad[r] = g = kw @ d
        # sum_i kw_i / s_i^2 d_i d_i^T - sw I
        hess[r] = (d.T * (kw * inv)) @ d - sw * eye
        target[r] = x[r] + (g / sw if sw > 0 else 0.0)
    return dens, csum, grad, hess, target


def find_mode(cond: Conditional, sigma_p: float, starts: Optional[np.ndarray] = None,
              all_modes: bool = False, tolerance: float = TOL.step_tolerance,
              derivatives: Optional[Callable] = None,
              max_iterations: int = TOL.max_iterations, accelerate: bool = False,
              drop: float = 0.0) -> Tuple:
    """
    Return (u*, density without scale, clearance sum, iterations): the mixture's max on [0, 1]^3.

    From ``starts`` (default :func:`grid_starts`), bound-constrained: coordinates on a face
    whose gradient points outward stay fixed; the free ones take a Newton step when the
    Hessian restricted to them is negative definite and the step is within ``sigma_p`` (trust
    radius), else the weighted mean-shift step. A step that lowered the density is replaced by
    the mean-shift step from the previous point. A path ends when its step is below
    ``TOL.step_tolerance``; it reports the point where the density was last evaluated. With
    ``all_modes`` return (modes (k, 3), densities (k,), iterations) of the distinct paths.
    ``derivatives(rows, x)`` (default: over every kernel) returns :func:`_derivatives`' tuple
    for the candidates ``rows`` at ``x``. With ``accelerate`` (for broad plateaus, where
    mean-shift crawls), a Newton step longer than ``sigma_p`` is shortened to ``sigma_p``
    instead of dropped, and mean-shift steps are lengthened by a factor doubling after every
    ascending step (back to 1 after a descent, which the ascent check undoes), both at most to
    a trust radius per path (``sigma_p``; a quarter after each descent, doubled after each
    ascent up to ``sigma_p``). With ``drop`` > 0, from the third iteration on, paths whose
    density is below ``1 - drop`` times the best path's stop.
    """
    if derivatives is None:
        def derivatives(rows: np.ndarray, x: np.ndarray) -> Tuple[np.ndarray, ...]:
            return _derivatives(cond, x)
    x = grid_starts(cond) if starts is None else np.array(starts, dtype=np.float64, ndmin=2)
    k = x.shape[0]
    prev_x = x.copy()
    prev_d = np.full(k, -np.inf)
    prev_ms = np.zeros_like(x)
    done = np.zeros(k, dtype=bool)
    dup = np.zeros(k, dtype=bool)
    at = x.copy()
    at_d = np.full(k, -np.inf)
    at_c = np.zeros(k)
    diag = np.arange(3)
    gain = np.ones(k)
    trust = np.full(k, float(sigma_p))
    it = 0
    for it in range(1, max_iterations + 1):
        li = np.flatnonzero(~done)
        xs = x[li]
        dens, csum, grad, hess, target = derivatives(li, xs)
        worse = dens < prev_d[li] * (1.0 - 1e-12)
        if worse.any():       # last Newton step went downhill: take the mean-shift step instead
            idx = li[worse]
            x[idx] = np.clip(prev_x[idx] + prev_ms[idx], 0.0, 1.0)
            out = derivatives(idx, x[idx])
            for full, part in zip((dens, csum, grad, hess, target), out):
                full[worse] = part
            xs = x[li]
        at[li], at_d[li], at_c[li] = xs, dens, csum
        fixed = ((xs <= 0.0) & (grad < 0.0)) | ((xs >= 1.0) & (grad > 0.0))
        g = np.where(fixed, 0.0, grad)
        h = hess
        if fixed.any():
            h = np.where(fixed[:, :, None] | fixed[:, None, :], 0.0, hess)
            h[:, diag, diag] = np.where(fixed, -1.0, h[:, diag, diag])
        ms = np.where(fixed, 0.0, target - xs)
        if accelerate:
            gain[li[worse]] = 1.0
            trust[li[worse]] *= 0.25
            trust[li[~worse]] = np.minimum(2.0 * trust[li[~worse]], sigma_p)
            radius = trust[li]
            step = ms * gain[li][:, None]
            length = np.sqrt((step * step).sum(1))
            step *= np.minimum(1.0, radius / np.maximum(length, 1e-300))[:, None]
            gain[li] = np.minimum(2.0 * gain[li], 1e6)
        else:
            step = ms.copy()
        newton_ok = np.linalg.eigvalsh(h).max(1) < 0.0
        if newton_ok.any():
            ns = -np.linalg.solve(h[newton_ok], g[newton_ok][:, :, None])[:, :, 0]
            length = np.sqrt((ns * ns).sum(1))
            if accelerate:
                step[newton_ok] = ns * np.minimum(1.0, radius[newton_ok] / length)[:, None]
            else:
                ok = length <= sigma_p
                step[np.flatnonzero(newton_ok)[ok]] = ns[ok]
        new = np.clip(xs + step, 0.0, 1.0)
        moved = np.abs(new - xs).max(1)
        prev_x[li] = xs
        prev_d[li] = dens
        prev_ms[li] = ms
        x[li] = new
        done[li[moved < tolerance]] = True
        if drop > 0.0 and it >= 3:      # paths well below the best so far stop climbing
            done |= at_d < (1.0 - drop) * at_d.max()
        if k > 1 and it % 2 == 0:       # candidates that met follow one path: keep one of each
            gap = np.abs(x[:, None, :] - x[None, :, :]).max(2) < TOL.merge_distance
            met = np.triu(gap, 1).any(0) & ~done
            dup |= met
            done |= met
        if done.all():
            break
    keep = np.flatnonzero(~dup)
    if all_modes:
        return at[keep], at_d[keep], it
    best = int(keep[np.argmax(at_d[keep])])
    return at[best].copy(), float(at_d[best]), float(at_c[best]), it


def smoothed_grid_starts(cond: Conditional) -> np.ndarray:
    """
    Return start points (k, 3): the heaviest local maxima of the density on a grid over the box.

    For kernels of one bandwidth ``s``: grid nodes ``j / n`` (``n = ceil(TOL.plateau_cells /
    s)``, nodes on the faces included), padded by ``TOL.grid_reach * s`` outside the box
    (kernels farther out are left out). Each kernel's mass goes to its 8 surrounding nodes
    (trilinear weights, which widen it by a variance of ``h^2 / 6`` per axis), and the grid is
    smoothed by a Gaussian of variance ``s^2 - h^2 / 6`` per axis (separable, as three batched
    matrix products), so every grid value is the density at its node up to the binning error.
    The in-box nodes that are local maxima (26 neighbours in the box), reach
    ``TOL.plateau_ratio`` of the best, at most ``TOL.plateau_candidates``, best first, are the
    starts; the heaviest kernel clipped to the box when none is near it.
    """
    s = math.sqrt(float(cond.s2.max()))
    n = int(min(TOL.plateau_max_cells, math.ceil(TOL.plateau_cells / s)))
    h = 1.0 / n
    pad = int(math.ceil(TOL.grid_reach * s / h))
    big = n + 1 + 2 * pad
    t = cond.u * n + pad
    i0 = np.floor(t).astype(np.int64)
    inside = ((i0 >= 0) & (i0 < big - 1)).all(1)
    if not inside.any():
        return np.clip(cond.u[int(np.argmax(cond.a))], 0.0, 1.0)[None]
    if not inside.all():
        t, i0, a = t[inside], i0[inside], cond.a[inside]
    else:
        a = cond.a
    lo = i0.min(0)                                  # the bins the kernels reach: a sub-box
    sub = i0.max(0) + 2 - lo
    fr = (t - i0).T                                 # (3, k): the 8 corners' weights, outer
    rest = 1.0 - fr
    wx = np.stack([rest[0] * a, fr[0] * a])         # products of per-axis (1 - fr, fr)
    wyz = np.stack([rest[1], fr[1]])[:, None, :] * np.stack([rest[2], fr[2]])[None, :, :]
    wts = wx[:, None, None, :] * wyz[None, :, :, :]  # (2, 2, 2, k)
    corner = (np.arange(2)[:, None, None] * sub[1] + np.arange(2)[None, :, None]) * sub[2] \
        + np.arange(2)[None, None, :]
    j = i0 - lo
    flat = ((j[:, 0] * sub[1] + j[:, 1]) * sub[2] + j[:, 2])[None, None, None, :] \
        + corner[:, :, :, None]
    g = np.bincount(flat.reshape(-1), weights=wts.reshape(-1),
                    minlength=int(sub.prod())).reshape(tuple(sub))
    # in-box nodes one beyond the reached bins: farther nodes only fall away from the kernels
    # (every grid value is a Gaussian mixture centred on these bins), so none of them is a
    # local maximum and the best node is among these
    first = np.clip(lo - pad - 1, 0, n)
    last = np.clip(lo + sub - 1 - pad + 1, 0, n)
    var = (s * n) ** 2 - 1.0 / 6.0                  # [cells^2], > 0 as s * n >= 1.5
    taps = [np.exp(-0.5 * (np.arange(first[k], last[k] + 1)[:, None] + pad
                           - np.arange(lo[k], lo[k] + sub[k])[None, :]) ** 2 / var)
            for k in range(3)]                      # (nodes, bins) per axis
    g = np.matmul(g, taps[2].T)                     # axis 2 (batched: no BLAS threads)
    g = np.matmul(taps[1], g)                       # axis 1
    g = np.ascontiguousarray(np.matmul(taps[0], g.transpose(1, 0, 2)).transpose(1, 0, 2))
    top = float(g.max())
    if not top > 0:
        return np.clip(cond.u[int(np.argmax(cond.a))], 0.0, 1.0)[None]
    flat_g = g.reshape(-1)
    cand = np.flatnonzero((flat_g >= _max3(g).reshape(-1)) & (flat_g >= TOL.plateau_ratio * top))
    cand = cand[np.argsort(-flat_g[cand], kind='stable')][:TOL.plateau_candidates]
    return (np.stack(np.unravel_index(cand, g.shape), axis=1) + first) * h


class _LocalSets:
    """
    Per-candidate kernel subsets for the polish: the kernels near each candidate.

    Candidate r holds the kernels within ``(TOL.cut_off + TOL.gather_margin) * s`` of its
    centre, gathered through the conditional's bucket keys (9 contiguous ranges); while
    the candidate stays within ``TOL.gather_margin * s`` of the centre, every kernel within
    ``TOL.cut_off * s`` of it is in the subset (the others weigh below exp(-cut_off^2 / 2) of
    their peak each); farther, the subset is gathered again around the new point.
    """

    def __init__(self, cond: Conditional, centres: np.ndarray) -> None:
        self.cond = cond
        s = math.sqrt(float(cond.s2.max()))
        self.margin = TOL.gather_margin * s
        self.radius = (TOL.cut_off + TOL.gather_margin) * s
        self.centres = np.array(centres, dtype=np.float64)
        self._gather()

    def _indices(self, c: np.ndarray) -> np.ndarray:
        cond, cells = self.cond, self.cond.cells
        ci = np.clip(np.floor(c / cond.cell_edge).astype(np.int64) + 1, 1, cells - 2)
        cols = ((ci[0] + np.array([-1, -1, -1, 0, 0, 0, 1, 1, 1])) * cells
                + ci[1] + np.array([-1, 0, 1] * 3)) * cells + ci[2]
        lo = np.searchsorted(cond.keys, cols - 1, side='left')
        hi = np.searchsorted(cond.keys, cols + 1, side='right')
        idx = np.concatenate([np.arange(a, b) for a, b in zip(lo, hi)])
        d = cond.u[idx] - c
        near = np.einsum('ij,ij->i', d, d) <= self.radius ** 2
        return idx[near]

    def _gather(self, rows: Optional[np.ndarray] = None) -> None:
        if rows is None:
            rows = np.arange(self.centres.shape[0])
            width = 0
        else:
            width = self.u.shape[1]
        sets = [self._indices(self.centres[r]) for r in rows]
        need = max(1, max(i.size for i in sets))
        if need > width:
            k = self.centres.shape[0]
            grown = (np.zeros((k, need, 3)), np.zeros((k, need)), np.ones((k, need)),
                     np.zeros((k, need)))
            if width:
                for new, old in zip(grown, (self.u, self.a, self.s2, self.clear)):
                    new[:, :width] = old
            self.u, self.a, self.s2, self.clear = grown
        for r, idx in zip(rows, sets):
            m = idx.size
            self.u[r, :m] = self.cond.u[idx]
            self.a[r, :m] = self.cond.a[idx]
            self.s2[r, :m] = self.cond.s2[idx]
            self.clear[r, :m] = self.cond.clear[idx]
            self.a[r, m:] = 0.0

    def derivatives(self, rows: np.ndarray, x: np.ndarray) -> Tuple[np.ndarray, ...]:
        """Return :func:`_derivatives`' tuple for candidates ``rows`` at x (len(rows), 3)."""
        far = np.abs(x - self.centres[rows]).max(1) > self.margin
        if far.any():
            self.centres[rows[far]] = x[far]
            self._gather(rows[far])
        return _mixture_derivatives(self.u[rows], self.a[rows], self.s2[rows],
                                    self.clear[rows], x)


def _mixture_derivatives(u: np.ndarray, a: np.ndarray, s2: np.ndarray, clear: np.ndarray,
                         x: np.ndarray) -> Tuple[np.ndarray, ...]:
    """
    Return :func:`_derivatives`' tuple at x (r, 3), vectorised over the r candidates.

    Kernels per candidate ``u (r, L, 3)``, ``a``, ``s2``, ``clear (r, L)``, or one set for all
    (``u (L, 3)``, the others ``(L,)``).
    """
    d = u - x[:, None, :]                           # (r, L, 3)
    inv = 1.0 / s2
    kk = a * np.exp(-0.5 * np.einsum('rlj,rlj->rl', d, d) * inv)
    kw = kk * inv
    sw = kw.sum(1)
    grad = np.einsum('rl,rlj->rj', kw, d)
    hess = np.matmul(d.transpose(0, 2, 1) * (kw * inv)[:, None, :], d)
    hess -= sw[:, None, None] * np.eye(3)
    with np.errstate(divide='ignore', invalid='ignore'):
        target = x + np.where(sw[:, None] > 0, grad / sw[:, None], 0.0)
    return kk.sum(1), (kk * clear).sum(1), grad, hess, target


def plateau_search(cond: Conditional, sigma_p: float) -> Tuple[np.ndarray, float, float, int]:
    """
    Return (u*, density without scale, clearance sum, iterations) for one-bandwidth kernels.

    The path for many kernels of one bandwidth (raw particles), e.g. an exhaustive sweep whose
    successes fill the box on a lattice (a broad plateau with shallow maxima, where the binned
    copy does not compress and mean-shift crawls): starts from :func:`smoothed_grid_starts`,
    polished together (vectorised over candidates) by :func:`find_mode` (at most
    ``TOL.polish_iterations``) on every kernel, or, above ``TOL.local_above`` kernels, on
    :class:`_LocalSets` (only the kernels near each candidate); the polished points are then
    evaluated over every kernel and the best one is the answer, so density and clearance are
    exact.
    """
    starts = smoothed_grid_starts(cond)
    if len(cond) > TOL.local_above:
        derivatives = _LocalSets(cond, starts).derivatives
    else:
        def derivatives(rows: np.ndarray, x: np.ndarray) -> Tuple[np.ndarray, ...]:
            return _mixture_derivatives(cond.u, cond.a, cond.s2, cond.clear, x)
    modes, _, it = find_mode(cond, sigma_p, starts, all_modes=True,
                             derivatives=derivatives,
                             max_iterations=TOL.polish_iterations, accelerate=True,
                             tolerance=TOL.polish_tolerance, drop=TOL.polish_drop)
    dens, csum = cond.evaluate(modes)
    best = int(np.argmax(dens))
    return modes[best].copy(), float(dens[best]), float(csum[best]), it
