# SPDX-License-Identifier: Apache-2.0
"""Cross-section properties of a beam along its free length."""

from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass(frozen=True)
class Section:
    """
    Cross-section of the free part of an object, sampled along its length.

    s : (n,) float, [m], arc length from the clamp line; s[0] = 0, s[-1] = free length,
        strictly increasing
    area : (n,) float, [m^2], A(s) > 0
    inertia : (n,) float, [m^4], I(s) > 0 about the neutral axis (bending in z of frame gripper)
    width : float, [m], extent across (y of frame gripper) at the clamp
    thickness : float, [m], extent along the bending axis (z of frame gripper) at the clamp
    shear_coefficient : float, [-], Timoshenko shear coefficient kappa; 0 = rectangle (Cowper)
    widths, thicknesses : (n,) float or None, [m], the real extents (y, z of frame gripper) of
        each section at s, as the mesh's slices give them (None: not known, e.g. a section
        given by A and I alone); what a simulator's collision body takes, where the rectangle
        of A and I (thickness sqrt(12 I / A)) would make a round cable 13 % thinner
    """

    s: np.ndarray
    area: np.ndarray
    inertia: np.ndarray
    width: float
    thickness: float
    shear_coefficient: float = 0.0
    widths: Optional[np.ndarray] = None
    thicknesses: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        arrays = {}
        for name in ('s', 'area', 'inertia'):
            value = np.array(getattr(self, name), dtype=np.float64).reshape(-1)
            if not np.all(np.isfinite(value)):
                raise ValueError(f'section {name} must be finite')
            value.setflags(write=False)
            arrays[name] = value
            object.__setattr__(self, name, value)
        n = arrays['s'].size
        if n < 2:
            raise ValueError(f'a section needs at least 2 samples along s, got {n}')
        if arrays['area'].size != n or arrays['inertia'].size != n:
            raise ValueError('section s, area and inertia must have the same length, got '
                             f'{n}, {arrays["area"].size}, {arrays["inertia"].size}')
        if arrays['s'][0] != 0.0:
            raise ValueError(f'section s must start at 0 (the clamp line), got {arrays["s"][0]}')
        if np.any(np.diff(arrays['s']) <= 0.0):
            raise ValueError('section s must be strictly increasing')
        if np.any(arrays['area'] <= 0.0):
            raise ValueError('section area must be > 0 m^2 everywhere (a zero-thickness or '
                             'cut-through section cannot carry load)')
        if np.any(arrays['inertia'] <= 0.0):
            raise ValueError('section inertia must be > 0 m^4 everywhere')
        for name in ('width', 'thickness'):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0.0:
                raise ValueError(f'section {name} must be > 0 m, got {value}')
            object.__setattr__(self, name, value)
        kappa = float(self.shear_coefficient)
        if not np.isfinite(kappa) or kappa < 0.0 or kappa > 1.0:
            raise ValueError(f'shear coefficient must be in [0, 1], got {kappa}')
        object.__setattr__(self, 'shear_coefficient', kappa)
        for name in ('widths', 'thicknesses'):
            value = getattr(self, name)
            if value is None:
                continue
            value = np.array(value, dtype=np.float64).reshape(-1)
            if value.size != n or not np.all(np.isfinite(value)) or np.any(value <= 0.0):
                raise ValueError(f'section {name} must be {n} finite values > 0 m (one per s), '
                                 f'got {value.size}')
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @classmethod
    def uniform(cls, free_length: float, width: float, thickness: float,
                n: int = 101) -> 'Section':
        """Return the rectangular section b * h, I = b h^3 / 12, constant over the free length."""
        if not np.isfinite(free_length) or free_length <= 0.0:
            raise ValueError(f'free length must be > 0 m, got {free_length}')
        if not np.isfinite(width) or width <= 0.0 or not np.isfinite(thickness) or \
                thickness <= 0.0:
            raise ValueError(f'width and thickness must be > 0 m, got {width}, {thickness}')
        if n < 2:
            raise ValueError(f'n must be >= 2, got {n}')
        s = np.linspace(0.0, float(free_length), int(n))
        area = np.full(s.shape, width * thickness)
        inertia = np.full(s.shape, width * thickness ** 3 / 12.0)
        return cls(s=s, area=area, inertia=inertia, width=width, thickness=thickness)

    @property
    def free_length(self) -> float:
        """Return the cantilevered length [m]."""
        return float(self.s[-1])

    @property
    def slenderness(self) -> float:
        """Return L / sqrt(I / A) at the clamp [-]."""
        return self.free_length / float(np.sqrt(self.inertia[0] / self.area[0]))

    def at(self, s: np.ndarray) -> 'tuple[np.ndarray, np.ndarray]':
        """Return (area, inertia) linearly interpolated at arc lengths ``s`` [m]."""
        s = np.asarray(s, dtype=np.float64)
        return np.interp(s, self.s, self.area), np.interp(s, self.s, self.inertia)
