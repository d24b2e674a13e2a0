# SPDX-License-Identifier: Apache-2.0
"""
The flexible object as a chain of rigid boxes (paper Fig. 6), ROS-free.

numpy only, but for :func:`section_extents`, which cuts a mesh's sections with trimesh.

The free length ``L`` of the object is split into ``links`` segments of length ``l = L / links``.
The revolute joints sit at the segment midpoints ``s_j = (j + 1/2) l`` (j = 0 .. links - 1): a
rigid root stub ``[0, l/2]`` held by the gripper, ``links - 1`` full boxes and a half box at the
tip, ``links + 1`` bodies in all. Placing the joints at the midpoints makes the chain a midpoint
rule of the beam: with springs ``k = E I / l`` its static sag converges as ``1 / links^2``
(joints on the segment ends would converge as ``1 / links``, 10 % off at 20 links).

Angles are in the x-z plane of frame gripper (pitch-like: > 0 turns toward +z); the pose of
the chain in frame cell is the gripper pose (x, z, pitch), the clamp-line origin.
"""

from dataclasses import dataclass
from typing import Any, Sequence, Tuple

import numpy as np


@dataclass(frozen=True)
class Chain:
    """
    Box-chain discretisation of the free part of an object.

    ``width`` and ``thickness`` are per body, shape (links + 1,) [m]; ``Chain.uniform`` builds
    the constant-section case.
    """

    free_length: float
    links: int
    width: np.ndarray
    thickness: np.ndarray

    def __post_init__(self) -> None:
        if not (np.isfinite(self.free_length) and self.free_length > 0.0):
            raise ValueError(f'free_length must be a finite length > 0 m, got {self.free_length}')
        if int(self.links) != self.links or self.links < 1:
            raise ValueError(f'links must be an integer >= 1, got {self.links}')
        for name in ('width', 'thickness'):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (self.links + 1,) or not np.all(np.isfinite(value)) or \
                    np.any(value <= 0.0):
                raise ValueError(f'{name} must be {self.links + 1} finite values > 0 m '
                                 f'(one per body), got {value!r}')
            object.__setattr__(self, name, value)

    @classmethod
    def uniform(cls, free_length: float, width: float, thickness: float,
                links: int = 20) -> 'Chain':
        """Return a chain of constant width and thickness [m]."""
        n = int(links)
        return cls(float(free_length), n, np.full(n + 1, float(width)),
                   np.full(n + 1, float(thickness)))

    @classmethod
    def from_section(cls, s: Sequence[float], area: Sequence[float], inertia: Sequence[float],
                     width: float, links: int = 20) -> 'Chain':
        """
        Return a chain whose body thickness follows a varying section.

        The thickness of each body is that of the rectangle with the section's A and I at the
        body centre, h = sqrt(12 I / A); the width is A / h there (``width`` is used where the
        section gives no area).
        """
        s = np.asarray(s, dtype=np.float64)
        area = np.asarray(area, dtype=np.float64)
        inertia = np.asarray(inertia, dtype=np.float64)
        if s.ndim != 1 or s.size < 2 or area.shape != s.shape or inertia.shape != s.shape:
            raise ValueError('section s, area and inertia must be 1-D arrays of one length >= 2')
        if np.any(area <= 0.0) or np.any(inertia <= 0.0) or np.any(np.diff(s) <= 0.0):
            raise ValueError('section needs area > 0, inertia > 0 and s strictly increasing')
        chain = cls.uniform(float(s[-1]), width, 1.0, links)
        mid = chain.body_start + 0.5 * chain.body_length
        a = np.interp(mid, s, area)
        h = np.sqrt(12.0 * np.interp(mid, s, inertia) / a)
        return cls(chain.free_length, chain.links, a / h, h)

    @classmethod
    def from_extents(cls, free_length: float, stations: Sequence[float], width: Sequence[float],
                     thickness: Sequence[float], links: int = 20) -> 'Chain':
        """
        Return a chain whose bodies take the object's real section extents.

        Each body is as wide and as thick as the section at its centre (``stations`` (k,) [m]
        from the clamp line, increasing; ``width``, ``thickness`` (k,) [m] there, e.g. from
        :func:`section_extents`): a round cable is as thick as it is, where
        :meth:`from_section`'s ``sqrt(12 I / A)`` would make it 13 % thinner.
        """
        stations = np.asarray(stations, dtype=np.float64)
        if stations.ndim != 1 or stations.size < 2 or np.any(np.diff(stations) <= 0.0):
            raise ValueError('extents need stations strictly increasing, at least 2')
        chain = cls.uniform(float(free_length), 1.0, 1.0, links)
        mid = chain.body_start + 0.5 * chain.body_length
        return cls(chain.free_length, chain.links, np.interp(mid, stations, width),
                   np.interp(mid, stations, thickness))

    @property
    def segment(self) -> float:
        """Return the joint spacing l = free_length / links [m]."""
        return self.free_length / self.links

    @property
    def body_start(self) -> np.ndarray:
        """Return the arc length where each body starts, (links + 1,) [m] from the clamp."""
        starts = (np.arange(self.links + 1) - 0.5) * self.segment
        starts[0] = 0.0
        return starts

    @property
    def body_length(self) -> np.ndarray:
        """Return the length of each body, (links + 1,) [m]: l/2, l, ..., l, l/2."""
        lengths = np.full(self.links + 1, self.segment)
        lengths[0] = lengths[-1] = 0.5 * self.segment
        return lengths

    @property
    def joint_s(self) -> np.ndarray:
        """Return the arc length of the revolute joints, (links,) [m]."""
        return (np.arange(self.links) + 0.5) * self.segment


def joint_inertia(chain: Chain, s: Any, inertia: Any, samples: int = 64) -> np.ndarray:
    """
    Return the second moment of area each joint's spring stands for, (links,) [m^4].

    Joint j lumps the bending of its segment ``[j l, (j + 1) l]``: the segment's rotation
    under a moment M is ``M * integral(ds / (E I))``, so the spring ``k = E I_j / l`` needs
    the harmonic mean of I over the segment (a notch or hole inside a segment weakens its
    joint by what it removes, wherever the joint sits; equal to I for a constant section).

    :param s: (k,) float, [m], arc length of the section samples, increasing.
    :param inertia: (k,) float, [m^4], I at those samples, > 0.
    """
    s = np.asarray(s, dtype=np.float64)
    inertia = np.asarray(inertia, dtype=np.float64)
    if s.ndim != 1 or s.size < 2 or inertia.shape != s.shape or np.any(inertia <= 0.0):
        raise ValueError('section s and inertia must be 1-D arrays of one length >= 2 with '
                         'inertia > 0')
    u = (np.arange(samples) + 0.5) / samples  # midpoint rule inside each segment
    points = (np.arange(chain.links)[:, None] + u[None, :]) * chain.segment
    return 1.0 / np.mean(1.0 / np.interp(points, s, inertia), axis=1)


def body_angles(chain: Chain, s: Any, x: Any, z: Any) -> np.ndarray:
    """
    Return the absolute body angles that lay the chain on a deformed centreline.

    :param chain: the chain to lay.
    :param s: (k,) float, [m], arc length from the clamp (a BeamSolution's ``s``).
    :param x: (k,) float, [m], deformed neutral axis x, frame gripper.
    :param z: (k,) float, [m], deformed neutral axis z, frame gripper.
    :return: (links + 1,) float, [rad], frame gripper: body 0 (the clamped stub) is 0; body i
        is the direction of the chord of the centreline over its span.
    """
    s = np.asarray(s, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)
    if s.ndim != 1 or s.size < 2 or x.shape != s.shape or z.shape != s.shape:
        raise ValueError('centreline s, x, z must be 1-D arrays of one length >= 2')
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(x)) and np.all(np.isfinite(z))):
        raise ValueError('centreline contains NaN or inf')
    scale = s[-1] / chain.free_length  # tolerate a model sampled on a slightly different length
    a = chain.body_start * scale
    b = a + chain.body_length * scale
    dx = np.interp(b, s, x) - np.interp(a, s, x)
    dz = np.interp(b, s, z) - np.interp(a, s, z)
    angles = np.arctan2(dz, dx)
    angles[0] = 0.0
    return angles


def joint_angles(absolute: np.ndarray) -> np.ndarray:
    """Return the relative joint angles (..., links) from absolute body angles (..., links+1)."""
    return np.diff(np.asarray(absolute, dtype=np.float64), axis=-1)


def place(chain: Chain, poses: Any, angles: Any) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Place the chain at gripper poses, vectorised.

    :param chain: the chain.
    :param poses: (m, 3) float, (x [m], z [m], pitch [rad]) of the clamp-line origin, frame
        cell.
    :param angles: (m, links + 1) or (links + 1,) float, [rad], absolute body angles, frame
        gripper.
    :return: ``centres`` (m, links + 1, 2) float [m], body centres (x, z), frame cell;
        ``directions`` (m, links + 1) float [rad], body axis angle from +x of frame cell;
        ``tip`` (m, 2) float [m], the tip (x, z), frame cell.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    angles = np.broadcast_to(np.asarray(angles, dtype=np.float64),
                             (poses.shape[0], chain.links + 1))
    directions = poses[:, 2:3] + angles
    cos, sin = np.cos(directions), np.sin(directions)
    lengths = chain.body_length
    step_x, step_z = cos * lengths, sin * lengths
    start_x = poses[:, 0:1] + np.cumsum(step_x, axis=1) - step_x
    start_z = poses[:, 1:2] + np.cumsum(step_z, axis=1) - step_z
    centres = np.stack([start_x + 0.5 * step_x, start_z + 0.5 * step_z], axis=-1)
    tip = np.stack([start_x[:, -1] + step_x[:, -1], start_z[:, -1] + step_z[:, -1]], axis=-1)
    return centres, directions, tip


def section_extents(vertices: np.ndarray, faces: np.ndarray, stations: np.ndarray
                    ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the width (y) and thickness (z) extents [m] of a mesh's sections x = stations.

    trimesh's multi-plane section; a station that cuts no material gets the neighbours'.
    """
    import trimesh
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    lo = float(vertices[:, 0].min())
    sections = mesh.section_multiplane([lo, 0.0, 0.0], [1.0, 0.0, 0.0],
                                       np.asarray(stations) - lo)
    width = np.full(len(stations), np.nan)
    thickness = np.full(len(stations), np.nan)
    for i, path in enumerate(sections):
        if path is not None and len(path.vertices):
            lo_, hi_ = path.to_3D().bounds  # back in the mesh's frame
            width[i], thickness[i] = float(hi_[1] - lo_[1]), float(hi_[2] - lo_[2])
    ok = np.isfinite(width)
    if not np.any(ok):
        raise ValueError('the mesh has no cross-section along its free length')
    width = np.interp(stations, np.asarray(stations)[ok], width[ok])
    thickness = np.interp(stations, np.asarray(stations)[ok], thickness[ok])
    return width, thickness
