# SPDX-License-Identifier: Apache-2.0
"""
The mode search: the maximum over the unit cube of the density conditioned on f0.

Conditioned on f0, the density is a weighted 3-D Gaussian mixture over the cp in box units
(:class:`~pegflex_learning.mixture.Conditional`)::

    g(u) = sum_i a_i N3(u; u_i, s_i^2 I),   u in [0, 1]^3

:func:`search` returns its maximum, by one of three paths chosen by the mixture's size and
bandwidths:

- small mixtures (``TOL.merge_above`` kernels or fewer): :func:`find_mode` over the exact
  kernels, from :func:`grid_starts`;
- large mixtures of one bandwidth (raw particles, e.g. an exhaustive sweep whose successes fill
  the box on a lattice: a broad plateau with shallow maxima), which the density hands over
  with bucket keys: :func:`plateau_search`, from :func:`smoothed_grid_starts`, polished on the
  kernels near each start (:class:`_LocalSets`);
- other large mixtures (several bandwidths, as in a sparse density, or one too narrow for the
  plateau grid): :func:`find_mode` on :func:`merge_cells`' binned copy picks the basins, then
  on the exact kernels from the best binned modes.

Every path ends on the exact kernels, so the answer is a maximum of the exact mixture and its
density and clearance are exact. The density's multi-group path (several feature groups of raw
particles, :meth:`~pegflex_learning.density.CompoundKDE._multi_query`) uses the helpers at the
end: :func:`node_grids` (per-group start grids), :func:`node_binning` and
:func:`smooth_nodes` (the same grid from kernels binned once), :func:`grid_maxima_starts`
(refined on the grid), and :func:`moment_point` over :func:`moment_table` (the
derivatives of a one-bandwidth mixture by moments) for :func:`polish` (find_mode's search from
one start at a time).

:func:`find_mode` is bound-constrained weighted mean-shift, switched to a Newton step wherever
the Hessian is negative definite and the step stays within a trust radius, with an ascent
check. With ``d_i = u_i - x`` and ``k_i = a_i exp(-|d_i|^2 / 2
s_i^2)``, the derivatives it takes are::

    g = sum_i k_i,   grad g = sum_i k_i d_i / s_i^2,
    hess g = sum_i k_i (d_i d_i^T / s_i^2 - I) / s_i^2,   mean-shift target x + grad g / w,
    w = sum_i k_i / s_i^2
"""

import functools
import math
from typing import Callable, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from .mixture import Conditional, TOL


def search(cond: Conditional, sigma_p: float) -> Tuple[np.ndarray, float, float, int]:
    """
    Return (u*, density without scale, clearance sum, iterations) of the mixture's maximum.

    Small mixtures (``TOL.merge_above`` kernels or fewer) run :func:`find_mode` from
    :func:`grid_starts` directly. Larger ones that carry bucket keys (one bandwidth, see
    :meth:`~pegflex_learning.density.CompoundKDE.buckets`) run :func:`plateau_search`. The
    others first search :func:`merge_cells`' binned copy (far fewer kernels, same mass and
    second moments per cell; from :func:`grid_starts`, to ``TOL.coarse_tolerance``), then
    polish every binned mode within ``TOL.coarse_ratio`` of the best with :func:`find_mode` on
    the exact kernels, so that the answer is a maximum of the exact density (the binned copy
    only picks the basin); without a binned copy (it would not reduce the kernels much),
    :func:`find_mode` runs on the exact kernels.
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

    Kernels of several bandwidths (a sparse density, :func:`merge_cells`' binned copy) are why
    this is not :func:`smoothed_grid_starts`: no single smoothing turns their binned mass into
    the density, so the histogram only points at the basins and :func:`find_mode` climbs from
    its cells. The two grids give different starts, so one in place of the other would change
    the answers.
    """
    s = np.sqrt(cond.s2)
    s_ref = float(s.min())
    n = int(min(TOL.grid_cells, max(1, math.ceil(1.0 / s_ref))))
    pad = 2
    taps = np.exp(-0.5 * (np.arange(-pad, pad + 1) / (n * s_ref)) ** 2)
    reach = TOL.grid_reach * s[:, None]
    binned = ((cond.u >= -reach) & (cond.u <= 1.0 + reach)).all(1)
    starts = [] if binned[int(np.argmax(cond.a))] else [_heaviest_start(cond)]
    if binned.any():
        u, a = (cond.u, cond.a) if binned.all() else (cond.u[binned], cond.a[binned])
        big = n + 2 * pad
        idx = np.clip(np.floor(u * n).astype(np.int64), -pad, n - 1 + pad) + pad
        flat = (idx[:, 0] * big + idx[:, 1]) * big + idx[:, 2]
        g = np.bincount(flat, weights=a, minlength=big ** 3).reshape(big, big, big)
        for axis in range(3):
            g = _shift_sum(g, taps, axis)
        g = np.ascontiguousarray(g[pad:pad + n, pad:pad + n, pad:pad + n])
        cells = _grid_maxima(g, TOL.grid_ratio, TOL.grid_candidates)
        if cells is not None:
            starts.append((cells + 0.5) / n)
    return np.concatenate(starts or [_heaviest_start(cond)])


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
    starts; the heaviest kernel clipped to the box when none is near it. One bandwidth is what
    makes the grid the density (unlike :func:`grid_starts`' histogram), so its maxima are close
    enough to be polished with few iterations.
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
        return _heaviest_start(cond)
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
    nodes = _grid_maxima(g, TOL.plateau_ratio, TOL.plateau_candidates)
    if nodes is None:
        return _heaviest_start(cond)
    return (nodes + first) * h


def _grid_maxima(g: np.ndarray, ratio: float, count: int) -> Optional[np.ndarray]:
    """
    Return the indices (k, 3) of g's heaviest local maxima, best first; None if g is not > 0.

    A local maximum is at least each of its 26 neighbours within g; those reaching ``ratio``
    times g's maximum count, at most ``count`` of them.
    """
    top = float(g.max())
    if not top > 0:
        return None
    flat_g = g.reshape(-1)
    cand = np.flatnonzero(flat_g >= ratio * top)
    if cand.size * 27 < flat_g.size:    # few nodes reach the ratio: test only their neighbours
        # a neighbour index clipped into g is the node itself or another of its neighbours
        shape = np.array(g.shape)
        ijk = np.stack(np.unravel_index(cand, g.shape), axis=1)
        near = np.clip(ijk[:, None, :] + _OFFSETS[None, :, :], 0, shape - 1)
        flat = (near[..., 0] * shape[1] + near[..., 1]) * shape[2] + near[..., 2]
        cand = cand[flat_g[cand] >= flat_g[flat].max(1)]
    else:
        cand = cand[flat_g[cand] >= _max3(g).reshape(-1)[cand]]
    cand = cand[np.argsort(-flat_g[cand], kind='stable')][:count]
    return np.stack(np.unravel_index(cand, g.shape), axis=1)


# the 27 offsets of a node's 3x3x3 neighbourhood (itself included)
_OFFSETS = np.stack(np.meshgrid(*[[-1, 0, 1]] * 3, indexing='ij'), axis=-1).reshape(-1, 3)


def _heaviest_start(cond: Conditional) -> np.ndarray:
    """Return (1, 3): the centre of the heaviest kernel clipped to the box (a fallback start)."""
    return np.clip(cond.u[int(np.argmax(cond.a))], 0.0, 1.0)[None]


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
    ``tolerance``, or after ``max_iterations``; it reports the point where the density was last
    evaluated. With ``all_modes`` return (modes (k, 3), densities (k,), iterations) of the
    distinct paths. ``derivatives(rows, x)`` (default: :func:`_derivatives` over every kernel)
    returns :func:`_derivatives`' tuple for the candidates ``rows`` at ``x``. With
    ``accelerate`` (for broad plateaus, where mean-shift crawls), a Newton step longer than
    ``sigma_p`` is shortened to ``sigma_p`` instead of dropped, and mean-shift steps are
    lengthened by a factor doubling after every ascending step (back to 1 after a descent,
    which the ascent check undoes), both at most to a trust radius per path (``sigma_p``; a
    quarter after each descent, doubled after each ascent up to ``sigma_p``). With ``drop`` >
    0, from the third iteration on, paths whose density is below ``1 - drop`` times the best
    path's stop.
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


def _derivatives(cond: Conditional, x: np.ndarray) -> Tuple[np.ndarray, ...]:
    """
    Return density, clearance sum (k,), gradient (k, 3), Hessian (k, 3, 3), target (k, 3).

    Over every kernel of ``cond``, one candidate at a time, so that the temporaries stay (n, 3)
    however many kernels the conditional has. :func:`_mixture_derivatives` computes the same
    quantities vectorised over candidates, but its sums run in another order (einsum instead of
    BLAS products), so the two differ in the last bits and the searches built on each keep
    their own.
    """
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


def node_grids(u: np.ndarray, a: np.ndarray, group: np.ndarray, groups: int, s: float,
               n: int) -> np.ndarray:
    """
    Return (groups, n+1, n+1, n+1): each group's smoothed-grid density at the in-box nodes.

    The construction of :func:`smoothed_grid_starts` (trilinear binning on nodes ``j / n``,
    padded by ``TOL.grid_reach * s``, smoothed by a Gaussian of variance ``s^2 - h^2 / 6``
    per axis) for every group at once: ``u (k, 3)`` box units, ``a (k,)`` peak heights,
    ``group (k,)`` in ``0 .. groups - 1``. The grid is linear in ``a``, so the grid of a
    mixture of groups weighted ``r_g`` is ``sum_g r_g grid_g`` (how the multi-group path
    finds its starts without binning the kernels per query). Needs ``s * n >= 1``. Written
    here (numpy has no batched binned Gaussian smoothing) to reuse the plateau grid's rule.
    """
    rows, weights, big = node_corners(u, s, n)     # kernels outside: weight 0
    g = np.zeros(groups * big ** 3)
    offset = group * big ** 3
    for corner in range(8):
        g += np.bincount(offset + rows[:, corner], weights=weights[:, corner] * a,
                         minlength=g.size)
    return smooth_nodes(g.reshape(groups, big, big, big), s, n)


def smooth_nodes(g: np.ndarray, s: float, n: int) -> np.ndarray:
    """
    Return (groups, n+1, n+1, n+1) float32: binned node grids (groups, big, big, big) smoothed.

    The smoothing of :func:`node_grids` (a Gaussian of variance ``s^2 - h^2 / 6`` per axis,
    the padding cropped), for grids binned elsewhere (:func:`node_binning`). Per group, three
    float32 matrix products, each contracting the grid's leading axis into its last: the
    grid only places the starts (float32's 7 digits are plenty), and these are about twice
    as fast as float64 products batched over groups.
    """
    groups, big = g.shape[0], g.shape[1]
    pad = (big - n - 1) // 2
    m = n + 1
    var = (s * n) ** 2 - 1.0 / 6.0
    taps = np.exp(-0.5 * (np.arange(m)[:, None] + pad - np.arange(big)[None, :]) ** 2
                  / var).astype(np.float32)            # (nodes, bins)
    out = np.empty((groups, m, m, m), dtype=np.float32)
    for k in range(groups):
        a = np.asarray(g[k], dtype=np.float32).reshape(big * big, big) @ taps.T  # (b0, b1, m2)
        a = taps @ a.reshape(big, big, m).transpose(1, 0, 2).reshape(big, big * m)  # (m1, b0, m2)
        a = taps @ a.reshape(m, big, m).transpose(1, 0, 2).reshape(big, m * m)  # (m0, m1, m2)
        out[k] = a.reshape(m, m, m)
    return out


def node_corners(u: np.ndarray, s: float, n: int) -> Tuple[np.ndarray, np.ndarray, int]:
    """
    Return (rows (k, 8) int64, weights (k, 8), big): each kernel's trilinear binning.

    The 8 padded-grid nodes around each of ``u (k, 3)`` (flat indices into ``big^3``) and
    their weights, as :func:`node_grids` bins them; a kernel outside the padded grid gets
    row 0 and weight 0 (node_grids leaves it out).
    """
    h = 1.0 / n
    pad = int(math.ceil(TOL.grid_reach * s / h))
    big = n + 1 + 2 * pad
    t = u * n + pad
    i0 = np.floor(t).astype(np.int64)
    inside = ((i0 >= 0) & (i0 < big - 1)).all(1)
    i0[~inside] = 0
    fr = t - i0
    base = (i0[:, 0] * big + i0[:, 1]) * big + i0[:, 2]
    rows = np.empty((u.shape[0], 8), dtype=np.int64)
    weights = np.empty((u.shape[0], 8))
    k = 0
    for cx in range(2):
        for cy in range(2):
            for cz in range(2):
                weights[:, k] = ((fr[:, 0] if cx else 1.0 - fr[:, 0])
                                 * (fr[:, 1] if cy else 1.0 - fr[:, 1])
                                 * (fr[:, 2] if cz else 1.0 - fr[:, 2]))
                rows[:, k] = base + (cx * big + cy) * big + cz
                k += 1
    weights[~inside] = 0.0
    return rows, weights, big


def node_binning(u: np.ndarray, s: float, n: int):
    """
    Return (P, big): :func:`node_grids`' trilinear binning of ``u (k, 3)`` as a sparse matrix.

    ``P`` (``big^3 x k``, scipy CSR, 8 entries per kernel inside the padded grid, from
    :func:`node_corners`) maps peak heights ``a (k,)`` to the binned grid ``P @ a`` (``big``
    nodes per axis, padding included), so that ``smooth_nodes((P @ a).reshape(1, big, big,
    big), s, n)`` is ``node_grids(u, a, 0, 1, s, n)``: the positions are binned once (per
    density) and a query whose heights change with f0 for every kernel (per-particle
    features) pays one sparse product instead of the binning.
    """
    from scipy.sparse import csr_matrix
    rows, weights, big = node_corners(u, s, n)
    inside = np.flatnonzero(weights.any(1))
    p = csr_matrix((weights[inside].T.reshape(-1), (rows[inside].T.reshape(-1),
                                                    np.tile(inside, 8))),
                   shape=(big ** 3, u.shape[0]))
    return p, big


def grid_maxima_starts(g: np.ndarray) -> Optional[np.ndarray]:
    """
    Return starts (k, 3) at the heaviest local maxima of a node grid over the box, or None.

    The maxima of :func:`_grid_maxima` (those reaching ``TOL.multi_ratio`` of the grid's
    best, at most ``TOL.plateau_candidates``, best first; None if the grid is not > 0), each
    moved to the vertex of the parabola through the node and its two neighbours along each
    axis where both lie in g and the curvature is negative (at most half a cell per axis,
    staying in the box): it only brings the polish closer (the answer is still polished on
    the exact kernels). The grid is copied into one padded by a layer of zeros (no candidate,
    > 0, is below one), so every node's 26 neighbours are fixed flat offsets: a few array
    calls where :func:`_grid_maxima` clips indices (their per-call cost was most of this
    step).
    """
    size = g.shape[0]
    n = size - 1
    padded = np.zeros((size + 2,) * 3)
    padded[1:-1, 1:-1, 1:-1] = g
    flat = padded.reshape(-1)
    top = float(flat.max())
    if not top > 0.0:
        return None
    cand = np.flatnonzero(flat >= TOL.multi_ratio * top)
    cand = cand[flat[cand] >= flat[cand[:, None] + _padded_offsets(size + 2)].max(1)]
    cand = cand[np.argsort(-flat[cand], kind='stable')][:TOL.plateau_candidates].tolist()
    plane, row = (size + 2) ** 2, size + 2
    out = []
    for at in cand:
        i, r = divmod(at, plane)
        node = (i - 1, r // row - 1, r % row - 1)
        g0 = flat[at]
        start = []
        for axis, stride in enumerate((plane, row, 1)):
            step = 0.0
            if 0 < node[axis] < n:
                gl, gh = flat[at - stride], flat[at + stride]
                curv = gl - 2.0 * g0 + gh
                if curv < 0.0:
                    step = min(max(0.5 * (gl - gh) / curv, -0.5), 0.5)
            start.append(min(max(node[axis] / n + step / n, 0.0), 1.0))
        out.append(start)
    return np.array(out, dtype=np.float64)


@functools.lru_cache(maxsize=8)
def _padded_offsets(size: int) -> np.ndarray:
    """Return the 27 flat offsets of a node's 3x3x3 neighbourhood in a (size,)*3 grid."""
    return (_OFFSETS @ np.array([size * size, size, 1])).astype(np.int64)


MOMENT_CENTRE = 0.5     # [box units] the moments' origin: the search box's centre


def moment_table(u: np.ndarray, clear: np.ndarray) -> np.ndarray:
    """
    Return (11, n) float32 ``[1, u (3), u_j u_k (j <= k, 6), clear]`` for :func:`moment_point`.

    ``u`` relative to :data:`MOMENT_CENTRE` (:class:`MomentColumns`), so that the raw moments
    cancel in the Hessian only by ~(|u - x| / s)^2 over the kernels that weigh (about their
    distance from the point, not from the box's corner). One column per kernel, each
    quantity a contiguous row (a subset of kernels is a gather along axis 1), so the moments
    at a point are one matrix-vector product, which numpy reads several times faster by rows
    than through a transposed (n, 11) array; built row by row (a transposed copy of the (n,
    11) table cost as much as the rest of a 1M-kernel build).
    """
    n = u.shape[0]
    out = np.empty((11, n), dtype=np.float32)
    ut = np.asarray(u, dtype=np.float64).T
    out[0] = 1.0
    out[1:4] = ut
    j, k = np.triu_indices(3)
    for r, (a, b) in enumerate(zip(j.tolist(), k.tolist())):
        out[4 + r] = ut[a] * ut[b]
    out[10] = clear
    return out


class MomentColumns(NamedTuple):
    """
    Kernels of one bandwidth s as :func:`moment_point` reads them (one row or column each).

    Coordinates relative to :data:`MOMENT_CENTRE` (c): ``u_over_s2 (n, 3)`` ``(u - c) / s^2``
    and ``base (n,)`` ``log_a - |u - c|^2 / 2 s^2`` (float64: the answer's exponents),
    ``clear (n,)`` the clearance (float64) and ``table (11, n)`` (:func:`moment_table` of
    ``u - c``, float32) for the polish's evaluations. Per kernel 84 bytes, against 120 with
    the float64 table it replaces: every polish step reads them all.
    """

    u_over_s2: np.ndarray
    base: np.ndarray
    clear: np.ndarray
    table: np.ndarray

    @staticmethod
    def of(u: np.ndarray, log_a: np.ndarray, clear: np.ndarray, s2: float) -> 'MomentColumns':
        """Return the columns of kernels at ``u (n, 3)`` with log heights ``log_a (n,)``."""
        uc = np.asarray(u, dtype=np.float64) - MOMENT_CENTRE
        uo = uc / s2
        return MomentColumns(uo, log_a - np.einsum('ij,ij->i', uc, uc) * (0.5 / s2),
                             np.asarray(clear, dtype=np.float64), moment_table(uc, clear))

    def take(self, pos: np.ndarray) -> 'MomentColumns':
        """Return the kernels at positions ``pos`` (a copy)."""
        return MomentColumns(np.take(self.u_over_s2, pos, axis=0), np.take(self.base, pos),
                             np.take(self.clear, pos), np.take(self.table, pos, axis=1))

    def part(self, lo: int, hi: int) -> 'MomentColumns':
        """Return the kernels ``lo .. hi - 1`` (views)."""
        return MomentColumns(self.u_over_s2[lo:hi], self.base[lo:hi], self.clear[lo:hi],
                             self.table[:, lo:hi])


def moment_point(blocks: Sequence[Tuple[MomentColumns, object]],
                 s2: float) -> Tuple[Callable, Callable]:
    """
    Return ``(at, exact)``: :func:`_derivatives`' quantities at one point, by moments.

    For kernels of one bandwidth s, given in blocks ``(columns, extra)`` whose moments add up
    (:class:`MomentColumns`; ``extra`` a log weight added to each kernel's, an array or a
    float): heights ``k_i = exp(base_i + extra_i + v_i . y - |y|^2 / 2 s^2)`` with ``v_i =
    (u_i - c) / s^2`` and ``y = x - c`` over every kernel; one product with the table gives
    ``M0 = sum k_i``, ``M1 = sum k_i (u_i - c)``, ``M2 = sum k_i (u_i - c) (u_i - c)^T`` and
    the clearance sum, and ``grad = (M1 - M0 y) / s^2``, ``hess = (M2 - M1 y^T - y M1^T + M0
    y y^T) / s^4 - M0 / s^2 I``, the mean-shift target ``c + M1 / M0``.

    ``at(x)`` (x: 3 floats) returns (density, clearance sum, gradient (3,), Hessian rows (3,
    3), target (3,)) as floats for :func:`polish`: the exponents in float64 (relative to
    their largest, so the heights that matter keep 7 digits), the exponential in float32
    (numpy's exp has SIMD code for float64 only with AVX-512: elsewhere float32's is about
    four times faster) and the product with the float32 table (half the bytes each step reads
    of the float64 table it replaces: 2x faster at 100k kernels; about the centre the raw
    moments cancel by ~(|u - x| / s)^2, where raw float32 sums about the box's origin lost
    0.2 % of the Hessian). On the clustered mixtures of the tests the density and clearance
    sum are good to ~4e-7 relative, the gradient to ~3e-6 of ``density / s`` (the point it
    converges to: ~3e-6 s, far below ``TOL.polish_tolerance``), the Hessian to ~4e-5 of
    ``density / s^2``; ``exact(x)`` returns the density and clearance sum in float64 (the
    answer's). Written here because numpy/scipy have no Gaussian-mixture derivative routine.
    """
    half = 0.5 / s2
    inv, inv2 = 1.0 / s2, 1.0 / (s2 * s2)
    c = MOMENT_CENTRE
    base = [cols.base + extra for cols, extra in blocks]
    cols = [b[0] for b in blocks]

    def exponents(y: np.ndarray) -> List[np.ndarray]:
        out = []
        for col, b in zip(cols, base):
            e = col.u_over_s2 @ y
            e += b
            out.append(e)
        return out

    def at(x: Tuple[float, float, float]) -> Tuple:
        y0, y1, y2 = x[0] - c, x[1] - c, x[2] - c
        es = exponents(np.array((y0, y1, y2)))
        top = max(float(e.max()) for e in es)
        moments = None
        for e, col in zip(es, cols):
            e32 = np.subtract(e, top, out=np.empty(e.shape, np.float32), casting='same_kind')
            np.maximum(e32, -87.0, out=e32)  # exp(-87) ~ 1.6e-38: no subnormals
            np.exp(e32, out=e32)
            part = col.table @ e32
            moments = part.astype(np.float64) if moments is None else moments + part
        m0, a0, a1, a2, q00, q01, q02, q11, q12, q22, csum = moments.tolist()
        scale = math.exp(top - (y0 * y0 + y1 * y1 + y2 * y2) * half)
        si, si2 = scale * inv, scale * inv2
        grad = ((a0 - m0 * y0) * si, (a1 - m0 * y1) * si, (a2 - m0 * y2) * si)
        # (M2 - M1 y^T - y M1^T + M0 y y^T) / s^4 - M0 / s^2 I
        h01 = (q01 - a0 * y1 - y0 * a1 + m0 * y0 * y1) * si2
        h02 = (q02 - a0 * y2 - y0 * a2 + m0 * y0 * y2) * si2
        h12 = (q12 - a1 * y2 - y1 * a2 + m0 * y1 * y2) * si2
        hess = (((q00 - 2.0 * a0 * y0 + m0 * y0 * y0) * si2 - m0 * si, h01, h02),
                (h01, (q11 - 2.0 * a1 * y1 + m0 * y1 * y1) * si2 - m0 * si, h12),
                (h02, h12, (q22 - 2.0 * a2 * y2 + m0 * y2 * y2) * si2 - m0 * si))
        target = (c + a0 / m0, c + a1 / m0, c + a2 / m0) if m0 > 0.0 else tuple(x)
        return m0 * scale, csum * scale, grad, hess, target

    def exact(x: Tuple[float, float, float]) -> Tuple[float, float]:
        y = np.array((x[0] - c, x[1] - c, x[2] - c))
        dens = csum = 0.0
        for col, e in zip(cols, exponents(y)):
            e -= float(y @ y) * half
            # heights below exp(-700) (~1e-304 of the heaviest kernel's) are taken at that
            # value, so that no subnormal reaches exp (slow on x86); their sum stays below
            # 1e-298 of it
            np.maximum(e, -700.0, out=e)
            np.exp(e, out=e)
            dens += float(e.sum())
            csum += float(e @ col.clear)
        return dens, csum
    return at, exact


def _newton_step(hess: Tuple, g: Tuple[float, float, float],
                 fixed: Tuple[bool, bool, bool]) -> Optional[Tuple[float, float, float]]:
    """
    Return the Newton step ``-hess^-1 g`` on the free coordinates, or None if not an ascent.

    None when the Hessian restricted to the free coordinates is not negative definite (its
    negative has no Cholesky factor: the test ``eigvalsh(h).max() < 0`` of :func:`find_mode`);
    fixed coordinates take no step (their rows and columns replaced by ``-I``'s, as
    find_mode does, and their gradient by 0). A 3 x 3 Cholesky on floats, written out because
    numpy.linalg's per-call cost is most of the work at this size.
    """
    if fixed[0] or fixed[1] or fixed[2]:
        hess = tuple(tuple(-1.0 if (r == c and fixed[r]) else
                           0.0 if (fixed[r] or fixed[c]) else hess[r][c] for c in range(3))
                     for r in range(3))
        g = tuple(0.0 if fixed[r] else g[r] for r in range(3))
    a00, a01, a02 = -hess[0][0], -hess[0][1], -hess[0][2]
    a11, a12, a22 = -hess[1][1], -hess[1][2], -hess[2][2]
    if not a00 > 0.0:
        return None
    l00 = math.sqrt(a00)
    l10, l20 = a01 / l00, a02 / l00
    d1 = a11 - l10 * l10
    if not d1 > 0.0:
        return None
    l11 = math.sqrt(d1)
    l21 = (a12 - l20 * l10) / l11
    d2 = a22 - l20 * l20 - l21 * l21
    if not d2 > 0.0:
        return None
    l22 = math.sqrt(d2)
    y0 = g[0] / l00                         # low y = g, low^T z = y: z = (-hess)^-1 g
    y1 = (g[1] - l10 * y0) / l11
    y2 = (g[2] - l20 * y0 - l21 * y1) / l22
    z2 = y2 / l22
    z1 = (y1 - l21 * z2) / l11
    return (y0 - l10 * z1 - l20 * z2) / l00, z1, z2


def polish(at: Callable, starts: np.ndarray, sigma_p: float,
           max_iterations: int = TOL.polish_iterations,
           tolerance: float = TOL.polish_tolerance, drop: float = TOL.polish_drop,
           slack: float = 1e-12,
           exact: Optional[Callable] = None,
           prune: float = 0.0) -> Tuple[np.ndarray, float, float, int]:
    """
    Return (u*, density without scale, clearance sum, iterations): :func:`find_mode` per start.

    The accelerated search of :func:`find_mode` (``accelerate=True``: Newton step within a
    trust radius, else the lengthened mean-shift step, ascent check, bounds) run from each of
    ``starts`` in turn (best first) on one point at a time, with ``at`` from
    :func:`moment_point`; a later path stops from its third iteration on once its density is
    below ``1 - drop`` times the best finished path's (find_mode compares paths running side
    by side instead, and merges paths that meet); with ``prune`` > 0 a later path stops after
    its first evaluation when its Newton step is at most ``TOL.prune_step`` s long (the start
    lies near a maximum, where the quadratic model holds to about (step / s)^3) and that
    model's maximum ``density + g . step / 2`` lies more than ``prune`` below the best
    finished path's density (the multi-group path's grid maxima within ``TOL.multi_ratio`` of
    the best are mostly such nearby lower maxima). A step that lowers the density by less than
    ``slack`` (relative) counts as an ascent (find_mode: 1e-12; float32 heights need more). With
    ``exact(x) -> (density, clearance sum)`` the best path's end is evaluated by it, and a
    path converging quadratically ends one evaluation early: after two full Newton steps
    (inside the trust radius and the box) of lengths L' > L with L^3 / L'^2 (the next step's
    length under quadratic convergence) below a tenth of ``tolerance``, the point after the
    second is taken if ``exact`` finds it no lower (else the search goes on from it).
    Iterations: the longest path's. The multi-group path's polish (most queries have one
    start): find_mode's vectorised bookkeeping costs more than the kernel sums at this size.
    """
    best, best_exact = (None, -math.inf, 0.0), False
    longest = 0
    reach = TOL.prune_step * float(sigma_p)
    for start in np.asarray(starts, dtype=np.float64).reshape(-1, 3):
        floor = (1.0 - drop) * best[1] if drop > 0.0 else -math.inf
        x = tuple(float(v) for v in start)
        prev_x, prev_d, prev_ms = x, -math.inf, (0.0, 0.0, 0.0)
        gain, trust = 1.0, float(sigma_p)
        here, here_exact = (x, -math.inf, 0.0), False
        newton = None       # the last full Newton step's length
        it = 0
        for it in range(1, max_iterations + 1):
            dens, csum, grad, hess, target = at(x)
            worse = dens < prev_d * (1.0 - slack)
            if worse:       # last Newton step went downhill: take the mean-shift step instead
                x = tuple(min(max(p + m, 0.0), 1.0) for p, m in zip(prev_x, prev_ms))
                dens, csum, grad, hess, target = at(x)
                gain, trust = 1.0, 0.25 * trust
            else:
                trust = min(2.0 * trust, sigma_p)
            here = (x, dens, csum)
            (x0, x1, x2), (g0, g1, g2), (t0, t1, t2) = x, grad, target
            # a coordinate on a face whose gradient points outward stays fixed
            f0 = (x0 <= 0.0 and g0 < 0.0) or (x0 >= 1.0 and g0 > 0.0)
            f1 = (x1 <= 0.0 and g1 < 0.0) or (x1 >= 1.0 and g1 > 0.0)
            f2 = (x2 <= 0.0 and g2 < 0.0) or (x2 >= 1.0 and g2 > 0.0)
            ms = (0.0 if f0 else t0 - x0, 0.0 if f1 else t1 - x1, 0.0 if f2 else t2 - x2)
            step = _newton_step(hess, (0.0 if f0 else g0, 0.0 if f1 else g1,
                                       0.0 if f2 else g2), (f0, f1, f2))
            if step is None:        # the mean-shift step, lengthened by the gain
                s0, s1, s2 = ms[0] * gain, ms[1] * gain, ms[2] * gain
                length = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
                scale = min(1.0, trust / max(length, 1e-300))
            else:
                s0, s1, s2 = step
                length = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
                scale = min(1.0, trust / length) if length > 0.0 else 1.0
            gain = min(2.0 * gain, 1e6)
            new = (min(max(x0 + scale * s0, 0.0), 1.0), min(max(x1 + scale * s1, 0.0), 1.0),
                   min(max(x2 + scale * s2, 0.0), 1.0))
            moved = max(abs(new[0] - x0), abs(new[1] - x1), abs(new[2] - x2))
            prev_x, prev_d, prev_ms, x = x, dens, ms, new
            if moved < tolerance or (it >= 3 and dens < floor):
                break
            if (prune > 0.0 and it == 1 and step is not None and length <= reach
                    and dens + 0.5 * (g0 * s0 + g1 * s1 + g2 * s2) < (1.0 - prune) * best[1]):
                break       # a later start whose nearby maximum lies well below the best
            full = (step is not None and scale == 1.0 and not worse
                    and new == (x0 + s0, x1 + s1, x2 + s2))
            if (exact is not None and full and newton is not None and length < newton
                    and length ** 3 < 0.1 * tolerance * newton ** 2):
                d_new, c_new = exact(new)   # converged: the next step would be below tolerance
                if d_new >= dens * (1.0 - slack):
                    here, here_exact = (new, d_new, c_new), True
                    break
            newton = length if full else None
        longest = max(longest, it)
        if here[1] > best[1]:
            best, best_exact = here, here_exact
    if exact is not None and not best_exact:
        best = (best[0],) + exact(best[0])
    return np.array(best[0]), float(best[1]), float(best[2]), longest
