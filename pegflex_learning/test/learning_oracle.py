# SPDX-License-Identifier: Apache-2.0
"""
Test oracle: the argmax of a density over a dense grid of the box (not collected by pytest).

The density's mode search is proven against it: every kernel enters (no truncation, no
binning) and every grid node is evaluated, so the search's answer must reach the best node's
density and lie within one grid step of it.
"""

import math
from typing import Sequence, Tuple

import numpy as np
from pegflex_learning.density import CompoundKDE, Conditional


def brute_force_argmax(kde: CompoundKDE, f0: Sequence[float],
                       points: int = 41) -> Tuple[np.ndarray, float, float]:
    """Return (cp, density, grid step in box units): the argmax over a dense grid of the box."""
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
