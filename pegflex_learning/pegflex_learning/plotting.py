# SPDX-License-Identifier: Apache-2.0
"""Figures: the Fig. 7 style cloud of successful cps per object, and a density slice at cp*."""

from typing import Sequence

import numpy as np

from .density import CompoundKDE, QueryResult
from .store import ExperienceArrays


def plot_store(path: str, arr: ExperienceArrays, kde: CompoundKDE,
               f0: Sequence[float], points: int = 120) -> QueryResult:
    """
    Write a PNG with two panels and return the query result at f0.

    Left: 3-D point cloud of the successful cps (x, z, pitch), one colour per object, point
    size by clearance (paper Fig. 7). Right: d(cp, f0) on the x-z plane through cp* (pitch
    fixed at cp*'s), with cp* marked.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    result = kde.query(f0)
    fig = plt.figure(figsize=(12, 5.2))
    ax = fig.add_subplot(1, 2, 1, projection='3d')
    for obj in np.unique(arr.object_id):
        sel = arr.object_id == obj
        c = arr.min_clearance[sel]
        size = 2.0 + 18.0 * c / max(float(arr.min_clearance.max()), 1e-12)
        ax.scatter(arr.cp[sel, 0], arr.cp[sel, 1], arr.cp[sel, 2], s=size, alpha=0.5,
                   label=f'{obj} ({int(sel.sum())})')
    ax.scatter(*result.cp, c='k', marker='*', s=200, label='cp*')
    ax.set_xlabel('cp x [-]')
    ax.set_ylabel('cp z [-]')
    ax.set_zlabel('cp pitch [-]')
    ax.set_title('successful control points per object')
    ax.legend(loc='upper left', fontsize=8)

    box = kde.config.box
    gx = np.linspace(box.lower[0], box.upper[0], points)
    gz = np.linspace(box.lower[1], box.upper[1], points)
    xx, zz = np.meshgrid(gx, gz, indexing='xy')
    cp = np.column_stack([xx.ravel(), zz.ravel(), np.full(xx.size, result.cp[2])])
    dens = kde.density(cp, f0).reshape(xx.shape)
    ax2 = fig.add_subplot(1, 2, 2)
    im = ax2.imshow(dens, origin='lower', extent=(gx[0], gx[-1], gz[0], gz[-1]),
                    aspect='auto', cmap='viridis')
    ax2.plot(result.cp[0], result.cp[1], 'r*', markersize=14)
    ax2.set_xlabel('cp x [-]')
    ax2.set_ylabel('cp z [-]')
    ax2.set_title(f'd(cp, f0) at pitch = {result.cp[2]:.3f}; cp* = '
                  f'({result.cp[0]:.3f}, {result.cp[1]:.3f})')
    fig.colorbar(im, ax=ax2, label='density [-]')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return result
