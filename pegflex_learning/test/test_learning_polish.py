# SPDX-License-Identifier: Apache-2.0
"""The multi-group polish (#16): moments at one point, the 3 x 3 Newton step, grid starts."""

import numpy as np
from pegflex_learning.mixture import Conditional, TOL
from pegflex_learning.mode_search import (_derivatives, _grid_maxima, _newton_step, find_mode,
                                          grid_maxima_starts, moment_point, MomentColumns, polish,
                                          smooth_nodes)
import pytest


def _mixture(rng, n=3000, s=0.05, centres=3):
    """Return (u, log_a, clear, s2): clustered kernels of one bandwidth, some outside the box."""
    c = rng.uniform(0.1, 0.9, (centres, 3))
    u = c[rng.integers(0, centres, n)] + rng.normal(0.0, 0.12, (n, 3))
    return u, np.log(rng.uniform(0.1, 1.0, n)), rng.uniform(0.0, 0.005, n), s * s


def _moments(u, log_a, clear, s2, cuts=()):
    """moment_point over the kernels, split into blocks at the indices ``cuts``."""
    cols = MomentColumns.of(u, log_a, clear, s2)
    edges = [0, *cuts, len(u)]
    return moment_point([(cols.part(a, b), 0.0) for a, b in zip(edges[:-1], edges[1:])], s2)


@pytest.mark.parametrize('seed', range(4))
def test_moments_at_a_point_are_the_kernel_sums(seed):
    rng = np.random.default_rng(seed)
    u, log_a, clear, s2 = _mixture(rng)
    # one block, or the kernels in three blocks (a density's main block and tails): the same
    at, exact = _moments(u, log_a, clear, s2, () if seed % 2 else (len(u) // 3, len(u) - 7))
    cond = Conditional(u, np.full(len(u), s2), np.exp(log_a), clear, np.ones(len(u)), 0.0)
    for x in rng.uniform(0.0, 1.0, (6, 3)):
        dens, csum, grad, hess, target = _derivatives(cond, x[None])
        d, c, g, h, t = at(tuple(x))
        # float32 heights (~1e-7 relative each) and float32 sums of moments about the box's
        # centre: ~1e-6 relative of each sum of absolute terms, times the cancellation
        # ~(|u - x| / s)^2 in the Hessian (measured: 3e-6 of density / s in the gradient,
        # 4e-5 of density / s^2 in the Hessian)
        assert d == pytest.approx(dens[0], rel=1e-6)
        assert c == pytest.approx(csum[0], rel=1e-6)
        scale = np.abs(grad[0]).max() + dens[0] / np.sqrt(s2)
        assert np.abs(np.array(g) - grad[0]).max() <= 1e-5 * scale
        assert np.abs(np.array(h) - hess[0]).max() <= 1e-4 * (np.abs(hess[0]).max()
                                                              + dens[0] / s2)
        assert np.abs(np.array(t) - target[0]).max() <= 1e-5
        d64, c64 = exact(tuple(x))      # the answer's density and clearance: float64
        assert d64 == pytest.approx(dens[0], rel=1e-12)
        assert c64 == pytest.approx(csum[0], rel=1e-12)


def test_the_newton_step_is_numpys_on_the_free_coordinates():
    rng = np.random.default_rng(7)
    for k in range(3000):
        a = rng.normal(size=(3, 3))
        h = -(a @ a.T) - 0.1 * np.eye(3) if k % 3 else a + a.T    # definite, or any symmetric
        g = rng.normal(size=3)
        fixed = tuple(bool(v) for v in rng.random(3) < 0.3) if k % 2 else (False,) * 3
        hf, gf = h.copy(), np.where(fixed, 0.0, g)
        for j in np.flatnonzero(fixed):
            hf[j, :] = hf[:, j] = 0.0
            hf[j, j] = -1.0
        step = _newton_step(tuple(map(tuple, h)), tuple(gf), fixed)
        if np.linalg.eigvalsh(hf).max() < 0.0:          # find_mode's test
            want = -np.linalg.solve(hf, gf)
            assert step is not None
            np.testing.assert_allclose(step, want, rtol=1e-8, atol=1e-10 * np.abs(want).max())
        else:
            assert step is None


def _parabola_starts(g):
    """Return the maxima of _grid_maxima moved to each axis parabola's vertex, in numpy."""
    nodes = _grid_maxima(g, TOL.multi_ratio, TOL.plateau_candidates)
    if nodes is None:
        return None
    n = g.shape[0] - 1
    out = nodes / float(n)
    for r, node in enumerate(nodes):
        for axis in range(3):
            if 0 < node[axis] < n:
                lo, hi = node.copy(), node.copy()
                lo[axis] -= 1
                hi[axis] += 1
                gl, g0, gh = g[tuple(lo)], g[tuple(node)], g[tuple(hi)]
                curv = gl - 2.0 * g0 + gh
                if curv < 0.0:
                    out[r, axis] += np.clip(0.5 * (gl - gh) / curv, -0.5, 0.5) / n
    return np.clip(out, 0.0, 1.0)


def test_grid_starts_are_the_refined_local_maxima():
    rng = np.random.default_rng(8)
    for k in range(600):
        n = int(rng.integers(2, 22))
        if k % 4 == 0:
            g = rng.random((n + 1,) * 3)
        elif k % 4 == 1:                                # plateaus and ties
            g = np.round(rng.random((n + 1,) * 3) * 3) / 3
        elif k % 4 == 2:
            x = np.linspace(0.0, 1.0, n + 1)
            p = np.stack(np.meshgrid(x, x, x, indexing='ij'), -1)
            g = sum(np.exp(-((p - c) ** 2).sum(-1) / 0.02) for c in rng.random((3, 3)))
        else:                                           # one node on a face or an edge
            g = np.zeros((n + 1,) * 3)
            g[tuple(rng.choice([0, n], 3))] = 1.0
        got, want = grid_maxima_starts(g), _parabola_starts(g)
        assert (got is None) == (want is None)
        if want is not None:
            np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-15)
    assert grid_maxima_starts(np.zeros((5, 5, 5))) is None


@pytest.mark.parametrize('seed', range(6))
def test_polish_finds_find_modes_maximum(seed):
    rng = np.random.default_rng(20 + seed)
    u, log_a, clear, s2 = _mixture(rng, centres=2 + seed % 3)
    at, exact = _moments(u, log_a, clear, s2)
    cond = Conditional(u, np.full(len(u), s2), np.exp(log_a), clear, np.ones(len(u)), 0.0)
    starts = rng.uniform(0.0, 1.0, (1 + seed % 4, 3))
    got, dens, csum, _ = polish(at, starts, 0.05, slack=TOL.polish_slack, exact=exact)
    want, want_d, _, _ = find_mode(cond, 0.05, starts, accelerate=True,
                                   max_iterations=TOL.polish_iterations,
                                   tolerance=TOL.polish_tolerance, drop=TOL.polish_drop)
    assert (dens, csum) == exact(tuple(got))        # the answer's own float64 sums
    assert dens >= want_d * (1.0 - 1e-7)
    if dens <= want_d * (1.0 + 1e-6):               # the same maximum, not a better one
        assert np.abs(got - want).max() <= 1e-4


@pytest.mark.parametrize('s, n, groups', [(0.05, 20, 1), (0.08, 13, 3)])
def test_grid_smoothing_is_the_separable_gaussian(s, n, groups):
    rng = np.random.default_rng(9)
    big = n + 1 + 2 * 4
    g = rng.uniform(0.0, 1.0, (groups, big, big, big))
    pad = (big - n - 1) // 2
    var = (s * n) ** 2 - 1.0 / 6.0
    taps = np.exp(-0.5 * (np.arange(n + 1)[:, None] + pad - np.arange(big)[None, :]) ** 2 / var)
    want = np.einsum('ai,bj,ck,gijk->gabc', taps, taps, taps, g)   # float64, every term
    got = smooth_nodes(g, s, n)
    assert got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_a_converged_path_ends_one_evaluation_early_at_the_same_point():
    rng = np.random.default_rng(31)
    saved = 0
    for trial in range(12):
        u, log_a, clear, s2 = _mixture(rng, centres=2)
        at, exact = _moments(u, log_a, clear, s2)
        calls = []

        def counted(x, calls=calls, at=at):
            calls.append(x)
            return at(x)
        start = rng.uniform(0.2, 0.8, (1, 3))
        early = polish(counted, start, 0.05, slack=TOL.polish_slack, exact=exact)
        n_early = len(calls)
        calls.clear()
        full = polish(counted, start, 0.05, slack=TOL.polish_slack)   # ends on its own test
        # the same point: the early end takes the point the full search evaluates last
        np.testing.assert_array_equal(early[0], full[0])
        assert early[1] == pytest.approx(full[1], rel=1e-6)    # float64 against float32 sums
        assert n_early <= len(calls)
        saved += len(calls) - n_early
    assert saved >= 6                   # most paths ended one evaluation early


def test_pruned_starts_end_on_the_same_maximum_with_fewer_evaluations():
    # two blobs, the second's weights 4-8 % below the first's: where both grid maxima are starts
    # (within TOL.multi_ratio of the best), the second, whose Newton model's maximum lies more
    # than TOL.polish_prune below the best found, stops after one evaluation; the answer is the
    # unpruned search's, bit for bit
    rng = np.random.default_rng(41)
    x = np.linspace(0.0, 1.0, 21)
    nodes = np.stack(np.meshgrid(x, x, x, indexing='ij'), -1).reshape(-1, 3)
    pruned = 0
    for trial in range(8):
        c = np.array([[0.3, 0.3, 0.4], [0.7, 0.65, 0.6]]) + rng.uniform(-0.05, 0.05, (2, 3))
        which = rng.integers(0, 2, 2000)
        u = c[which] + rng.normal(0.0, 0.08, (2000, 3))
        log_a = np.log(np.where(which, 1.0 - rng.uniform(0.04, 0.08), 1.0)
                       * rng.uniform(0.9, 1.0, 2000))
        clear, s2 = rng.uniform(0.0, 0.005, 2000), 0.05 ** 2
        at, exact = _moments(u, log_a, clear, s2)
        cond = Conditional(u, np.full(len(u), s2), np.exp(log_a), clear, np.ones(len(u)), 0.0)
        starts = grid_maxima_starts(cond.evaluate(nodes)[0].reshape(21, 21, 21))
        counts, answers = [], []
        for prune in (0.0, TOL.polish_prune):
            calls = []

            def counted(p, calls=calls, at=at):
                calls.append(p)
                return at(p)
            answers.append(polish(counted, starts, 0.05, slack=TOL.polish_slack, exact=exact,
                                  prune=prune))
            counts.append(len(calls))
        np.testing.assert_array_equal(answers[1][0], answers[0][0])
        assert answers[1][1:3] == answers[0][1:3]
        if len(starts) > 1:             # (one start where the second peak fell below 0.9)
            assert counts[1] < counts[0]
            pruned += 1
        else:
            assert counts[1] == counts[0]
    assert pruned >= 3
