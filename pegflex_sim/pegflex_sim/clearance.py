# SPDX-License-Identifier: Apache-2.0
"""
The fast, vectorised collision and clearance path (numpy, ROS-free).

The plate with its hole is, in 3-D, four boxes around a rectangular opening. The object is a
chain of boxes centred on the hole's y (the gripper moves in the insertion plane x-z of frame
cell). For such boxes the 3-D distance to the upper and lower lips (which span the plate's
whole width) is their planar distance in x-z, and the distance to the two side parts is
``hypot(dy, d_xz)`` with ``dy = (hole_width - width) / 2`` and ``d_xz`` the planar distance to
the plate's x slab. So the 3-D clearance is computed exactly as 2-D rectangle distances:
separating-axis test for overlap, else the smallest vertex-to-rectangle distance both ways
(exact for disjoint convex polygons). Negative values are a penetration estimate (the largest
separating-axis gap), i.e. contact.
"""

from dataclasses import dataclass
from typing import Any, Optional, Tuple

import numpy as np


@dataclass(frozen=True)
class Tolerances:
    """Tolerances of the sweep, in one place."""

    contact: float = 1e-6          # [m] a distance below this is contact
    clearance_cap: float = 0.05    # [m] distances above this are reported as this (far away)


TOLERANCES = Tolerances()


@dataclass(frozen=True)
class Rim:
    """
    The plate around the hole as axis-aligned rectangles in x-z of frame cell.

    ``boxes`` (k, 4): xmin, xmax, zmin, zmax [m] of the lips (distance is planar);
    ``slab`` (4,): the plate's x slab over its full height, for the side parts, which lie
    ``hole_width / 2`` from the hole's y.
    """

    boxes: np.ndarray
    slab: np.ndarray
    hole_width: float
    hole_y: float
    front_x: float
    back_x: float
    hole_z: float
    hole_height: float

    @classmethod
    def from_geometry(cls, geometry: Any) -> 'Rim':
        """Build the rim from a ``pegflex_common.cell_geometry.CellGeometry``."""
        g = geometry
        x0, x1 = g.hole_x, g.plate_back_x
        top, bottom = g.hole_z + 0.5 * g.plate_height, g.hole_z - 0.5 * g.plate_height
        lips = np.array([[x0, x1, g.hole_z + 0.5 * g.hole_height, top],
                         [x0, x1, bottom, g.hole_z - 0.5 * g.hole_height]])
        return cls(lips, np.array([x0, x1, bottom, top]), float(g.hole_width), float(g.hole_y),
                   float(x0), float(x1), float(g.hole_z), float(g.hole_height))


def rect_distance(centres: np.ndarray, directions: np.ndarray, half_length: np.ndarray,
                  half_thickness: np.ndarray, box: np.ndarray) -> np.ndarray:
    """
    Return the signed planar distance of oriented rectangles to one axis-aligned rectangle.

    :param centres: (..., 2) float, [m], rectangle centres (x, z).
    :param directions: (...) float, [rad], angle of each rectangle's long axis from +x.
    :param half_length: (...) float, [m], broadcastable to ``directions``.
    :param half_thickness: (...) float, [m], broadcastable to ``directions``.
    :param box: (4,) float, [m], xmin, xmax, zmin, zmax.
    :return: (...) float, [m]: the distance when apart, <= 0 (minus the smallest overlap along
        a separating axis) when the rectangles overlap.
    """
    ux, uz = np.cos(directions), np.sin(directions)
    ex, ez = 0.5 * (box[1] - box[0]), 0.5 * (box[3] - box[2])
    dx = 0.5 * (box[0] + box[1]) - centres[..., 0]
    dz = 0.5 * (box[2] + box[3]) - centres[..., 1]
    aux, auz = np.abs(ux), np.abs(uz)
    # separating axes: x, z (the box's), u, n (the rectangle's)
    sep = np.maximum.reduce([
        np.abs(dx) - ex - half_length * aux - half_thickness * auz,
        np.abs(dz) - ez - half_length * auz - half_thickness * aux,
        np.abs(dx * ux + dz * uz) - half_length - ex * aux - ez * auz,
        np.abs(dz * ux - dx * uz) - half_thickness - ex * auz - ez * aux,
    ])
    apart = sep > 0.0
    if not np.any(apart):
        return sep
    best = np.full(sep.shape, np.inf)
    # rectangle corners against the box
    for a in (-1.0, 1.0):
        for b in (-1.0, 1.0):
            px = -dx + a * half_length * ux - b * half_thickness * uz
            pz = -dz + a * half_length * uz + b * half_thickness * ux
            gx = np.maximum(np.abs(px) - ex, 0.0)
            gz = np.maximum(np.abs(pz) - ez, 0.0)
            np.minimum(best, np.hypot(gx, gz), out=best)
    # box corners against the rectangle (in the rectangle's frame)
    for a in (-1.0, 1.0):
        for b in (-1.0, 1.0):
            qx, qz = dx + a * ex, dz + b * ez
            gu = np.maximum(np.abs(qx * ux + qz * uz) - half_length, 0.0)
            gn = np.maximum(np.abs(qz * ux - qx * uz) - half_thickness, 0.0)
            np.minimum(best, np.hypot(gu, gn), out=best)
    return np.where(apart, best, sep)


def _lip_distance(cx: np.ndarray, cz: np.ndarray, ux: np.ndarray, uz: np.ndarray,
                  hl: np.ndarray, ht: np.ndarray, box: np.ndarray, edge: float,
                  sign: float) -> np.ndarray:
    """
    Return the signed distance of rectangles to one lip (upper: sign 1, lower: sign -1).

    Same result as :func:`rect_distance` for distances below the lip's own size: only the
    lip's two corners on the hole's edge can be nearest, and its far face is never reached.
    """
    ex, ez = 0.5 * (box[1] - box[0]), 0.5 * (box[3] - box[2])
    mx, mz = 0.5 * (box[0] + box[1]), 0.5 * (box[2] + box[3])
    dx, dz = mx - cx, mz - cz
    aux, auz = np.abs(ux), np.abs(uz)
    sep = np.maximum(np.maximum(
        np.abs(dx) - ex - hl * aux - ht * auz,
        np.abs(dz) - ez - hl * auz - ht * aux), np.maximum(
        np.abs(dx * ux + dz * uz) - hl - ex * aux - ez * auz,
        np.abs(dz * ux - dx * uz) - ht - ex * auz - ez * aux))
    best = np.full(sep.shape, np.inf)
    for a in (-1.0, 1.0):  # rectangle corners against the lip (a half-strip near its edge)
        for b in (-1.0, 1.0):
            px = cx + a * hl * ux - b * ht * uz
            pz = cz + a * hl * uz + b * ht * ux
            gx = np.maximum(np.abs(px - mx) - ex, 0.0)
            gz = np.maximum(sign * (edge - pz), 0.0)
            np.minimum(best, np.hypot(gx, gz), out=best)
    for x in (box[0], box[1]):  # the lip's two corners on the hole's edge
        qx, qz = x - cx, edge - cz
        gu = np.maximum(np.abs(qx * ux + qz * uz) - hl, 0.0)
        gn = np.maximum(np.abs(qz * ux - qx * uz) - ht, 0.0)
        np.minimum(best, np.hypot(gu, gn), out=best)
    return np.where(sep > 0.0, best, sep)


def chain_distance(rim: Rim, centres: np.ndarray, directions: np.ndarray, length: np.ndarray,
                   thickness: np.ndarray, width: np.ndarray,
                   cap: float = TOLERANCES.clearance_cap,
                   active: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return the signed distance of a placed chain to the rim, per pose.

    :param rim: the plate around the hole.
    :param centres: (m, b, 2) float, [m], body centres, frame cell (from ``chain.place``).
    :param directions: (m, b) float, [rad], body axis angles.
    :param length: (b,) float, [m], per body.
    :param thickness: (b,) float, [m], per body.
    :param width: (b,) float, [m], per body.
    :param cap: [m], poses whose bodies are all farther than this report ``cap``.
    :param active: (m,) bool or None, poses to evaluate (the others report ``cap``).
    :return: (m,) float, [m], the smallest distance over the bodies (<= 0 on contact), at most
        ``cap``.
    """
    hl = 0.5 * np.asarray(length, dtype=np.float64)
    ht = 0.5 * np.asarray(thickness, dtype=np.float64)
    out = np.full(centres.shape[0], float(cap))
    ux, uz = np.cos(directions), np.sin(directions)
    # x extent of every body; bodies farther than cap from the plate's x slab cannot matter
    reach_x = hl * np.abs(ux) + ht * np.abs(uz)
    gap_x = np.maximum(rim.front_x - centres[..., 0], centres[..., 0] - rim.back_x) - reach_x
    near = gap_x < cap
    if active is not None:
        near &= np.asarray(active, dtype=bool)[:, None]
    pose_idx, body_idx = np.nonzero(near)
    if pose_idx.size == 0:
        return out
    cx, cz = centres[pose_idx, body_idx, 0], centres[pose_idx, body_idx, 1]
    bux, buz = ux[pose_idx, body_idx], uz[pose_idx, body_idx]
    h_l, h_t = hl[body_idx], ht[body_idx]
    upper, lower = rim.boxes
    dist = np.minimum(_lip_distance(cx, cz, bux, buz, h_l, h_t, upper, upper[2], 1.0),
                      _lip_distance(cx, cz, bux, buz, h_l, h_t, lower, lower[3], -1.0))
    # side parts: beside the opening, dy away in y; in x-z the plate's slab (a vertical band)
    dy = 0.5 * (rim.hole_width - np.asarray(width, dtype=np.float64)[body_idx])
    band = np.maximum(gap_x[pose_idx, body_idx], 0.0)
    side = np.where(dy > 0.0, np.hypot(np.maximum(dy, 0.0), band), gap_x[pose_idx, body_idx])
    np.minimum(dist, side, out=dist)
    np.minimum.at(out, pose_idx, dist)
    return out


def outcome(min_distance: np.ndarray, tip_x: np.ndarray, target_x: float,
            contact: float = TOLERANCES.contact) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (success, clearance) per trajectory from its distances and final tip.

    :param min_distance: (k,) float, [m], smallest distance over each trajectory's poses.
    :param tip_x: (k,) float, [m], x of the tip at the last judged pose, frame cell.
    :param target_x: [m], the tip must reach at least this x (the target depth).
    :param contact: [m], a distance below this is contact.
    :return: ``success`` (k,) bool, no contact and the tip at depth; ``clearance`` (k,) float
        [m], the minimal clearance, 0 on contact.
    """
    touched = min_distance < contact
    success = ~touched & (tip_x >= target_x)
    return success, np.where(touched, 0.0, min_distance)


class Judge:
    """
    The success rule of :func:`outcome`, pose by pose (the cell's motion, the dynamic stand-in).

    Each pose's smallest distance to the rim and tip x go in with :meth:`add` until it returns
    False: at the first contact, or at the pose that brings the tip to depth (what the
    vectorised path truncates to: poses after that one are not judged). The verdict is
    :func:`outcome` of what was seen, so every path judges alike.
    """

    def __init__(self, target_x: float, contact: float = TOLERANCES.contact) -> None:
        self.target_x = float(target_x)
        self.contact = float(contact)
        self.min_distance = float('inf')
        self.tip_x = -float('inf')
        self.touched = False
        self.reached = False

    def add(self, distance: float, tip_x: float) -> bool:
        """Judge one pose [m]; return True while the poses still count (no contact, not deep)."""
        if self.touched or self.reached:
            return False
        self.min_distance = min(self.min_distance, float(distance))
        self.tip_x = float(tip_x)
        self.touched = self.min_distance < self.contact
        self.reached = self.tip_x >= self.target_x
        return not (self.touched or self.reached)

    def verdict(self) -> Tuple[bool, float]:
        """Return (success, clearance [m]) as :func:`outcome` gives them."""
        success, clearance = outcome(np.array([self.min_distance]), np.array([self.tip_x]),
                                     self.target_x, self.contact)
        return bool(success[0]), float(clearance[0])
