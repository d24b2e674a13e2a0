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

Query: for features f0, ``a_i = w_i Nd(f0; f_i, t_i^2)`` is computed once for all kernels (in
log space); kernels whose ``a_i`` is below ``Tolerances.active_fraction`` times the mean are
dropped (together they change the density by less than that fraction). What remains is a
weighted 3-D Gaussian mixture over u; its maximum over the unit cube is found by
:func:`find_mode`: candidates from the heaviest kernels and the heaviest cells of a weighted
histogram, then bound-constrained weighted mean-shift, switched to a Newton step wherever the
Hessian is negative definite and the step stays within a trust radius, with an ascent check.
"""

from dataclasses import dataclass, field
import math
from typing import Sequence, Tuple

import numpy as np

WEIGHTINGS = ('clearance', 'equal')


@dataclass(frozen=True)
class Tolerances:
    """The numerical tolerances of the density and its mode search, in one place."""

    active_fraction: float = 1e-9   # kernels below this x mean(a) are dropped from a query
    max_exponent: float = 700.0     # |f0 - f_i|^2 / 2 t^2 beyond this for all i: no support
    step_tolerance: float = 1e-6    # [box units] mode search converged when every step is below
    max_iterations: int = 80        # mode search iteration cap
    heavy_candidates: int = 6       # starts from the heaviest kernels
    cell_candidates: int = 6        # starts from the heaviest histogram cells (size 2 sigma_p)
    merge_distance: float = 1e-4    # [box units] candidates closer than this follow one path
    chunk_elements: int = 2_000_000  # (candidates x kernels) evaluated per numpy block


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
    uu: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, 'uu', (self.u[:, :, None] * self.u[:, None, :]).reshape(-1, 9))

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
        self.particles = int(round(float(k.count.sum()))) if len(k) else 0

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
        k = self.kernels
        diff = k.f - f0
        e = (diff * diff).sum(1) / (2.0 * k.t * k.t)
        if not (e <= TOL.max_exponent).any():
            raise QueryError('no_support', f'no particle carries weight near these features: '
                             f'the nearest is {math.sqrt(2 * e.min()):.3g} sigma_o away')
        d = f0.size
        return self._log_w - e - 0.5 * d * np.log(2.0 * np.pi * k.t * k.t)

    def conditional(self, f0: Sequence[float]) -> Conditional:
        """Return the density conditioned on f0, restricted to the kernels carrying weight."""
        f0 = self.check_features(f0)
        loga = self.log_feature_factor(f0)
        top = float(loga.max())
        if not math.isfinite(top):
            raise QueryError('no_support', 'no particle carries weight near these features')
        rel = np.exp(loga - top)
        active = rel > TOL.active_fraction * rel.sum() / rel.size
        k = self.kernels
        s2 = k.s[active] ** 2
        a = rel[active] * (2.0 * np.pi * s2) ** -1.5
        return Conditional(k.u[active], s2, a, self._mean_clear[active], k.count[active], top)

    def density(self, cp: np.ndarray, f0: Sequence[float]) -> np.ndarray:
        """Return d(cp, f0) at cp (k, 3) (normalised cp), over every kernel carrying weight."""
        cond = self.conditional(f0)
        dens, _ = cond.evaluate(self.config.box.standardise(np.atleast_2d(cp)))
        return dens * math.exp(cond.log_scale)

    def query(self, f0: Sequence[float]) -> QueryResult:
        """Return cp* = argmax over the search box of d(cp, f0), with density and clearance."""
        cond = self.conditional(f0)
        u, dens, it = find_mode(cond, self.config.sigma_p)
        d_best, c_best = cond.evaluate(u[None, :])
        clearance = float(c_best[0] / d_best[0]) if d_best[0] > 0 else 0.0
        return QueryResult(self.config.box.unstandardise(u), u,
                           float(d_best[0]) * math.exp(cond.log_scale), clearance,
                           int(round(float(cond.count.sum()))), int(cond.u.shape[0]), it)


def _candidates(cond: Conditional, sigma_p: float) -> np.ndarray:
    """Return start points (k, 3): heaviest kernels and heaviest histogram cell centroids."""
    n = cond.u.shape[0]
    h = min(TOL.heavy_candidates, n)
    heavy = np.argpartition(-cond.a, h - 1)[:h] if n > h else np.arange(n)
    starts = [np.clip(cond.u[heavy], 0.0, 1.0)]
    cells = max(1, int(math.ceil(1.0 / (2.0 * sigma_p))))
    idx = np.clip((cond.u * cells).astype(np.int64), 0, cells - 1)
    flat = (idx[:, 0] * cells + idx[:, 1]) * cells + idx[:, 2]
    mass = np.bincount(flat, weights=cond.a, minlength=cells ** 3)
    c = min(TOL.cell_candidates, int((mass > 0).sum()))
    if c > 0:
        best = np.argpartition(-mass, c - 1)[:c]
        sums = np.stack([np.bincount(flat, weights=cond.a * cond.u[:, j], minlength=cells ** 3)
                         for j in range(3)], axis=1)
        starts.append(np.clip(sums[best] / mass[best, None], 0.0, 1.0))
    return np.concatenate(starts)


def _derivatives(cond: Conditional, x: np.ndarray) -> Tuple[np.ndarray, ...]:
    """Return density (k,), gradient (k, 3), Hessian (k, 3, 3), mean-shift target (k, 3)."""
    u = cond.u
    k = cond._k(x)                                    # (k, n)
    kw = k / cond.s2                                  # (k, n)
    dens = k.sum(1)
    sw = kw.sum(1)
    mu = kw @ u                                       # (k, 3)
    grad = mu - sw[:, None] * x
    kw2 = kw / cond.s2
    # sum_i kw2_i (u_i - x)(u_i - x)^T = S2 - x mu2^T - mu2 x^T + sum(kw2) x x^T
    s_uu = (kw2 @ cond.uu).reshape(-1, 3, 3)
    mu2 = kw2 @ u
    sw2 = kw2.sum(1)
    hess = (s_uu - x[:, :, None] * mu2[:, None, :] - mu2[:, :, None] * x[:, None, :]
            + sw2[:, None, None] * x[:, :, None] * x[:, None, :]
            - sw[:, None, None] * np.eye(3)[None])
    target = mu / np.where(sw > 0, sw, 1.0)[:, None]
    return dens, grad, hess, target


def find_mode(cond: Conditional, sigma_p: float) -> Tuple[np.ndarray, float, int]:
    """
    Return (u*, density without scale, iterations): the maximum of the mixture on [0, 1]^3.

    Bound-constrained: coordinates on a face whose gradient points outward stay fixed; the
    free ones take a Newton step when the Hessian restricted to them is negative definite and
    the step is within ``sigma_p`` (trust radius), else the weighted mean-shift step. A step
    that lowered the density is replaced by the mean-shift step from the previous point.
    """
    x = _candidates(cond, sigma_p)
    k = x.shape[0]
    prev_x = x.copy()
    prev_d = np.full(k, -np.inf)
    prev_ms = np.zeros_like(x)
    done = np.zeros(k, dtype=bool)
    it = 0
    for it in range(1, TOL.max_iterations + 1):
        live = ~done
        xs = x[live]
        dens, grad, hess, target = _derivatives(cond, xs)
        worse = dens < prev_d[live] * (1.0 - 1e-12)
        if worse.any():       # last Newton step went downhill: take the mean-shift step instead
            idx = np.flatnonzero(live)[worse]
            x[idx] = np.clip(prev_x[idx] + prev_ms[idx], 0.0, 1.0)
            dens_w, grad_w, hess_w, target_w = _derivatives(cond, x[idx])
            dens[worse], grad[worse], hess[worse], target[worse] = dens_w, grad_w, hess_w, \
                target_w
            xs = x[live]
        fixed = ((xs <= 0.0) & (grad < 0.0)) | ((xs >= 1.0) & (grad > 0.0))
        g = np.where(fixed, 0.0, grad)
        h = hess.copy()
        fi = np.flatnonzero(fixed.any(1))
        for r in fi:
            for j in np.flatnonzero(fixed[r]):
                h[r, j, :] = 0.0
                h[r, :, j] = 0.0
                h[r, j, j] = -1.0
        ms = np.where(fixed, 0.0, target - xs)
        step = ms.copy()
        eig = np.linalg.eigvalsh(h)
        newton_ok = eig.max(1) < 0.0
        if newton_ok.any():
            ns = -np.linalg.solve(h[newton_ok], g[newton_ok][:, :, None])[:, :, 0]
            ok = np.linalg.norm(ns, axis=1) <= sigma_p
            sel = np.flatnonzero(newton_ok)[ok]
            step[sel] = ns[ok]
        new = np.clip(xs + step, 0.0, 1.0)
        moved = np.abs(new - xs).max(1)
        li = np.flatnonzero(live)
        prev_x[li] = xs
        prev_d[li] = dens
        prev_ms[li] = ms
        x[li] = new
        done[li[moved < TOL.step_tolerance]] = True
        if it % 2 == 0:       # candidates that met follow one path: keep one of each
            gap = np.abs(x[:, None, :] - x[None, :, :]).max(2) < TOL.merge_distance
            dup = np.triu(gap, 1).any(0) & ~done
            done |= dup
            prev_d[dup] = np.inf
        if done.all():
            break
    keep = np.flatnonzero(np.isfinite(prev_d) | ~done)
    dens, _ = cond.evaluate(x[keep])
    best = int(keep[np.argmax(dens)])
    dens = np.full(k, -np.inf)
    dens[best] = cond.evaluate(x[best][None])[0][0]
    return x[best], float(dens[best]), it


def brute_force_argmax(kde: CompoundKDE, f0: Sequence[float],
                       points: int = 41) -> Tuple[np.ndarray, float, float]:
    """
    Return (cp, density, grid step in box units): the argmax over a dense grid of the box.

    The reference the mode search is proven against; every kernel enters (no truncation).
    """
    f0 = kde.check_features(f0)
    loga = kde.log_feature_factor(f0)
    top = float(loga.max())
    k = kde.kernels
    a = np.exp(loga - top) * (2.0 * np.pi * k.s ** 2) ** -1.5
    full = Conditional(k.u, k.s ** 2, a, kde._mean_clear, k.count, top)
    g = np.linspace(0.0, 1.0, points)
    grid = np.stack(np.meshgrid(g, g, g, indexing='ij'), axis=-1).reshape(-1, 3)
    dens, _ = full.evaluate(grid)
    best = int(np.argmax(dens))
    return kde.config.box.unstandardise(grid[best]), float(dens[best]) * math.exp(top), \
        1.0 / (points - 1)
