# SPDX-License-Identifier: Apache-2.0
"""
The picture of one insertion: a side view of the plate, the hole and the object along its path.

ROS-free (numpy, matplotlib). From what the cell publishes about an object (its DeformationModel
as section and material, the InsertionTrajectory's poses) this draws, in x-z of frame cell:

- the plate with the hole (its lips from :class:`pegflex_sim.clearance.Rim`, the cell geometry's
  one definition);
- the object's modelled shape (the box chain the simulator judges, laid on the beam's
  deflection at each pose's pitch) at P0, at a few poses along the path, at the pose that
  brings the tip to depth (where the judge stops) and, in outline, at P1, and the gripper's
  jaws behind the clamp line at each;
- the pose of the minimal clearance (as the simulator's judge measures it, up to the pose that
  brings the tip to depth) in red, with the closest points of object and rim joined and the
  clearance written beside them. When the closest part is the rim beside the hole (in y, which
  a side view does not show), the label says so.

The figure is a picture, not a measurement: its clearance figure is the judge's
(:func:`pegflex_sim.clearance.chain_distance`); the joined points are the closest corners and
edge samples of the drawn boxes and lips.
"""

from dataclasses import dataclass
from typing import Any, Optional, Sequence, Tuple

import numpy as np

from pegflex_sim.chain import Chain, place
from pegflex_sim.clearance import chain_distance, Rim

#: Poses drawn between P0 and P1 (besides them and the minimal-clearance pose).
BETWEEN = 5
#: [m] the gripper's jaws as drawn behind the clamp line.
JAW_LENGTH = 0.010


@dataclass(frozen=True)
class InsertionPicture:
    """What the picture shows, as numbers (a test reads them; the PNG shows them)."""

    clearance: np.ndarray        # (n,) [m] per pose, the judge's distance (cap when far)
    at_depth: int                # the first pose with the tip at depth (the last judged)
    closest_pose: int            # index of the minimal clearance (up to the pose at depth)
    min_clearance: float         # [m] the judge's, at that pose
    beside: bool                 # the closest part is the rim beside the hole (in y)
    points: np.ndarray           # (2, 2) [m] the joined points: object, rim (x, z)
    tip: np.ndarray              # (n, 2) [m] the tip along the path


def _body_outline(centre: np.ndarray, direction: float, length: float, thickness: float,
                  samples: int = 9) -> np.ndarray:
    """Return points (4 * samples, 2) on a body's rectangle outline, frame cell."""
    u = np.array([np.cos(direction), np.sin(direction)])
    n = np.array([-u[1], u[0]])
    t = np.linspace(-0.5, 0.5, samples)
    edges = [(t * length)[:, None] * u + (s * 0.5 * thickness) * n for s in (-1.0, 1.0)]
    ends = [(s * 0.5 * length) * u + (t * thickness)[:, None] * n for s in (-1.0, 1.0)]
    return centre + np.vstack(edges + ends)


def _box_outline(box: Sequence[float], samples: int = 41) -> np.ndarray:
    x0, x1, z0, z1 = box
    tx, tz = np.linspace(x0, x1, samples), np.linspace(z0, z1, samples)
    return np.vstack([np.column_stack([tx, np.full(samples, z0)]),
                      np.column_stack([tx, np.full(samples, z1)]),
                      np.column_stack([np.full(samples, x0), tz]),
                      np.column_stack([np.full(samples, x1), tz])])


def analyse(chain: Chain, poses: np.ndarray, angles: np.ndarray, geometry: Any,
            target_x: float, cap: float = 0.02) -> Tuple[InsertionPicture, Tuple[Any, ...]]:
    """
    Judge every pose as the simulator does and find the closest points of the worst one.

    :param chain: the object's box chain.
    :param poses: (n, 3) gripper poses (x, z, pitch), frame cell.
    :param angles: (n, links + 1) body angles at each pose (frame gripper).
    :param geometry: pegflex_common.cell_geometry.CellGeometry.
    :param target_x: [m] the tip's x at depth; poses after the first at depth are not judged.
    :return: the picture's numbers and the placed chain (centres, directions, tip).
    """
    rim = Rim.from_geometry(geometry)
    centres, directions, tip = place(chain, poses, angles)
    at_depth = tip[:, 0] >= target_x
    last = int(np.argmax(at_depth)) if np.any(at_depth) else len(poses) - 1
    active = np.arange(len(poses)) <= last
    dist = chain_distance(rim, centres, directions, chain.body_length, chain.thickness,
                          chain.width, cap, active)
    k = int(np.argmin(np.where(active, dist, np.inf)))
    outline = np.vstack([_body_outline(centres[k, b], directions[k, b], chain.body_length[b],
                                       chain.thickness[b]) for b in range(chain.links + 1)])
    lips = np.vstack([_box_outline(box) for box in rim.boxes])
    d2 = ((outline[:, None, :] - lips[None, :, :]) ** 2).sum(axis=2)
    i, j = np.unravel_index(int(np.argmin(d2)), d2.shape)
    in_plane = float(np.sqrt(d2[i, j]))
    beside = bool(float(dist[k]) < in_plane - 1e-4)  # the judge found something closer in y
    picture = InsertionPicture(dist, last, k, float(dist[k]), beside,
                               np.array([outline[i], lips[j]]), tip)
    return picture, (centres, directions, tip)


def draw(path: str, chain: Chain, poses: np.ndarray, angles: np.ndarray, geometry: Any,
         target_x: float, title: str = '', success: Optional[bool] = None,
         reported_clearance: Optional[float] = None, dpi: int = 150) -> InsertionPicture:
    """
    Write the side view of one insertion as a PNG (about 1650 x 900 pixels); return its numbers.

    :param path: the PNG to write.
    :param title: e.g. the object id.
    :param success: the cell's outcome (shown in the title when given).
    :param reported_clearance: [m] the cell's reported minimal clearance (shown beside the
        picture's own, which judges the modelled shape along the recorded poses).
    """
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot as plt
    from matplotlib.patches import Polygon, Rectangle
    picture, (centres, directions, tip) = analyse(chain, poses, angles, geometry, target_x)
    rim = Rim.from_geometry(geometry)
    mm = 1e3
    fig, ax = plt.subplots(figsize=(11, 6))
    for x0, x1, z0, z1 in rim.boxes:
        ax.add_patch(Rectangle((x0 * mm, z0 * mm), (x1 - x0) * mm, (z1 - z0) * mm,
                               facecolor='0.75', edgecolor='0.3', zorder=1))
    n = len(poses)
    between = np.unique(np.linspace(0, n - 1, BETWEEN + 2).round().astype(int))[1:-1]
    depth = picture.at_depth
    drawn = [(int(i), '0.65', 0.5, None, True) for i in between if i < depth]
    drawn += [(0, 'tab:blue', 0.9, 'P0', True)]
    if depth < n - 1:  # the judge stops where the tip reaches depth; P1 lies beyond
        drawn += [(n - 1, 'tab:green', 0.9, 'P1 (beyond depth: not judged)', False)]
    drawn += [(depth, 'tab:green', 0.9, f'tip at depth (pose {depth + 1})', True),
              (picture.closest_pose, 'tab:red', 1.0, 'minimal clearance', True)]
    for i, colour, alpha, label, filled in drawn:
        for b in range(chain.links + 1):
            corners = _body_outline(centres[i, b], directions[i, b], chain.body_length[b],
                                    chain.thickness[b], samples=2)[[0, 1, 3, 2]]
            ax.add_patch(Polygon(corners * mm, closed=True, alpha=alpha, lw=0.8,
                                 facecolor=colour if filled else 'none',
                                 edgecolor='none' if filled else colour,
                                 zorder=2 + (label is not None),
                                 label=label if b == 0 else None))
        x, z, pitch = poses[i]
        back = np.array([x - JAW_LENGTH * np.cos(pitch), z - JAW_LENGTH * np.sin(pitch)])
        ax.plot([back[0] * mm, x * mm], [back[1] * mm, z * mm], color='0.15', lw=4,
                solid_capstyle='butt', zorder=4)
    ax.plot(tip[:, 0] * mm, tip[:, 1] * mm, ':', color='0.2', lw=1, label='tip path', zorder=3)
    p = picture.points * mm
    ax.plot(p[:, 0], p[:, 1], '-', color='tab:red', lw=1.5, zorder=5)
    text = f'{picture.min_clearance * mm:.2f} mm' + (' (beside the hole, in y)'
                                                     if picture.beside else '')
    ax.annotate(text, xy=p[1], xytext=(-150, 14), textcoords='offset points',
                color='tab:red', arrowprops={'arrowstyle': '->', 'color': 'tab:red'}, zorder=6)
    ax.axvline(target_x * mm, color='0.4', ls='--', lw=0.8, label='depth to reach')
    lo_x = min(float(tip[:, 0].min()), float(poses[:, 0].min()) - JAW_LENGTH) * mm - 5
    hi_x = max(float(rim.back_x), target_x) * mm + 5
    z_all = np.concatenate([centres[..., 1].ravel(), [rim.hole_z]]) * mm
    pad = 0.5 * rim.hole_height * mm + 8
    ax.set_xlim(lo_x, hi_x)
    ax.set_ylim(min(z_all.min(), rim.hole_z * mm - pad),
                max(z_all.max(), rim.hole_z * mm + pad) + 4)
    ax.set_aspect('equal')
    ax.set_xlabel('x [mm], frame cell')
    ax.set_ylabel('z [mm], frame cell')
    verdict = '' if success is None else (' inserted' if success else ' FAILED')
    reported = '' if reported_clearance is None else \
        f', the cell reported {reported_clearance * mm:.2f} mm'
    ax.set_title(f'{title}{verdict}: minimal clearance {picture.min_clearance * mm:.2f} mm at '
                 f'pose {picture.closest_pose + 1} of {n}{reported}')
    ax.legend(loc='upper left', fontsize=8, framealpha=0.6)
    ax.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return picture
