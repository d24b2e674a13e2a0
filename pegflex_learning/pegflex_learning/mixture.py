# SPDX-License-Identifier: Apache-2.0
"""
The conditional mixture and the numerical tolerances: what the density hands its mode search.

Conditioned on features f0, the density (:mod:`pegflex_learning.density`) is a weighted 3-D
Gaussian mixture over the cp in box units, ``scale * sum_i a_i N3(u; u_i, s_i^2 I)``
(:class:`Conditional`); :mod:`pegflex_learning.mode_search` finds its maximum over the unit
cube. Both modules read their tolerances from :data:`TOL`. The two live here, below both, so
that the density can call the search and the search can read the mixture without importing
each other in a cycle.
"""

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np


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
    polish_prune: float = 0.01      # multi-group polish: a later start whose Newton model's
    #                                 maximum lies this fraction below the best found stops
    prune_step: float = 0.25        # [s] ... when its first Newton step is at most this long
    polish_slack: float = 1e-6      # multi-group polish (float32 heights): a step lowering the
    #                                 density by less than this fraction still counts as ascent
    local_above: int = 20_000       # polish: larger conditionals use kernels near each point
    hash_rows_above: int = 4096     # feature groups: more distinct runs grouped by a hash
    index_above: int = 64           # more feature groups (one t): support via a k-d tree
    scan_fraction: float = 8.0      # k-d tree: more than 1 / this of the groups in the ball: scan
    scan_sample: int = 1024         # k-d tree: ... counted on a sample of this many groups
    group_grid_cells: float = 1.0   # multi-group path: start-grid cells per bandwidth s
    group_grid_values: int = 4_000_000  # per-group start grids kept up to this many values
    all_kernels: float = 0.6        # multi-group path: this fraction active: every kernel
    tail_fraction: float = 0.0625   # multi-group path: rows added since the main block beyond
    tail_kernels: int = 4096        # ... this fraction of it (and this many): rebuilt in full
    grid_mass: float = 1e-3         # multi-group path: lighter groups left out of the start grid
    multi_ratio: float = 0.9        # multi-group path: grid maxima below this x the best: dropped
    cluster_groups: float = 0.5     # per-particle path: feature groups above this x kernels ...
    cluster_objects: float = 8.0    # ... and objects at most groups / this: kernels by object
    cluster_runs: int = 4           # per-particle path: more objects carrying weight: gathered


TOL = Tolerances()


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
