# SPDX-License-Identifier: Apache-2.0
"""
Tensor-product NURBS surfaces: evaluation, least-squares fit, and the deformed surface.

A surface S(u, v) = sum_ij R_ij(u, v) P_ij with R_ij = N_i(u) M_j(v) w_ij / sum_kl N_k M_l w_kl.
The undeformed S_u and the deformed S_d share degrees, knots and weights, so on any parameter
grid S_d - S_u = R (P_d - P_u) with one rational basis matrix R, computed once per grid and
cached (:func:`basis_matrix`). The B-spline basis is scipy's ``BSpline.design_matrix``.
"""

from dataclasses import dataclass
from functools import lru_cache
from typing import Tuple

import numpy as np

from pegflex_model.constants import TOL


def clamped_knots(count: int, degree: int) -> np.ndarray:
    """Return the clamped uniform knot vector on [0, 1], length count + degree + 1."""
    if degree < 1 or count < degree + 1:
        raise ValueError(f'a NURBS direction needs degree >= 1 and count >= degree + 1, got '
                         f'degree {degree}, count {count}')
    inner = np.linspace(0.0, 1.0, count - degree + 1)[1:-1]
    return np.concatenate([np.zeros(degree + 1), inner, np.ones(degree + 1)])


def bspline_basis(t: np.ndarray, knots: np.ndarray, degree: int) -> np.ndarray:
    """
    Return the B-spline basis N (m, count) at parameters t (m,) (scipy's design matrix).

    t is clipped to [knots[0], knots[-1]]; at the right end the last basis function is 1; a
    NaN parameter gives a NaN row. scipy evaluates on [t_k, t_n] and needs degree + 1 copies of
    an end knot, so the ends are re-padded to that: N_i is the padded basis function i + shift,
    and one whose knots all sit at an end is zero.
    """
    from scipy.interpolate import BSpline
    t = np.clip(np.asarray(t, dtype=np.float64).reshape(-1), knots[0], knots[-1])
    count = knots.size - degree - 1
    first = int(np.searchsorted(knots, knots[0], side='right'))           # copies of t_0
    last = knots.size - int(np.searchsorted(knots, knots[-1], side='left'))
    padded = np.concatenate([np.full(degree + 1, knots[0]), knots[first:knots.size - last],
                             np.full(degree + 1, knots[-1])])
    column = np.arange(count) + degree + 1 - first
    used = (column >= 0) & (column < padded.size - degree - 1)
    basis = np.full((t.size, count), np.nan)
    known = ~np.isnan(t)
    if np.any(known):
        matrix = BSpline.design_matrix(t[known], padded, degree).toarray()
        basis[known] = 0.0
        basis[np.ix_(known, used)] = matrix[:, column[used]]
    return basis


@dataclass(frozen=True)
class NurbsSurface:
    """
    A tensor-product NURBS surface; u along the object (0 clamp, 1 tip), v across.

    degree_u, degree_v : int >= 1
    knots_u : (count_u + degree_u + 1,) float, clamped, non-decreasing
    knots_v : (count_v + degree_v + 1,) float
    control_points : (count_u, count_v, 3) float, [m], frame gripper
    weights : (count_u * count_v,) float > 0, row-major (index i * count_v + j)
    """

    degree_u: int
    degree_v: int
    knots_u: np.ndarray
    knots_v: np.ndarray
    control_points: np.ndarray
    weights: np.ndarray

    def __post_init__(self) -> None:
        points = np.array(self.control_points, dtype=np.float64)
        if points.ndim != 3 or points.shape[2] != 3:
            raise ValueError(f'control points must be (count_u, count_v, 3), got {points.shape}')
        cu, cv = points.shape[:2]
        for name, degree, count in (('u', self.degree_u, cu), ('v', self.degree_v, cv)):
            knots = np.array(getattr(self, 'knots_' + name), dtype=np.float64).reshape(-1)
            if degree < 1 or count < degree + 1:
                raise ValueError(f'degree_{name} = {degree} needs count_{name} >= degree + 1 '
                                 f'(got {count})')
            if knots.size != count + degree + 1:
                raise ValueError(f'knots_{name} has {knots.size} values, expected count + degree'
                                 f' + 1 = {count + degree + 1}')
            if not np.all(np.isfinite(knots)) or np.any(np.diff(knots) < 0) or \
                    knots[-1] <= knots[0]:
                raise ValueError(f'knots_{name} must be finite and non-decreasing')
            knots.setflags(write=False)
            object.__setattr__(self, 'knots_' + name, knots)
        weights = np.array(self.weights, dtype=np.float64).reshape(-1)
        if weights.size != cu * cv:
            raise ValueError(f'{weights.size} weights, expected count_u * count_v = {cu * cv}')
        if not np.all(np.isfinite(points)) or not np.all(np.isfinite(weights)):
            raise ValueError('control points and weights must be finite')
        if np.any(weights <= 0.0):
            raise ValueError('weights must be > 0')
        points.setflags(write=False)
        weights.setflags(write=False)
        object.__setattr__(self, 'control_points', points)
        object.__setattr__(self, 'weights', weights)
        object.__setattr__(self, 'degree_u', int(self.degree_u))
        object.__setattr__(self, 'degree_v', int(self.degree_v))

    @property
    def count_u(self) -> int:
        """Return the number of control points along u."""
        return int(self.control_points.shape[0])

    @property
    def count_v(self) -> int:
        """Return the number of control points along v."""
        return int(self.control_points.shape[1])

    def with_control_points(self, points: np.ndarray) -> 'NurbsSurface':
        """Return a surface with the same basis (degrees, knots, weights) and new points."""
        points = np.asarray(points, dtype=np.float64).reshape(self.control_points.shape)
        return NurbsSurface(self.degree_u, self.degree_v, self.knots_u, self.knots_v, points,
                            self.weights)

    def check_shares_basis(self, other: 'NurbsSurface') -> None:
        """Raise ValueError unless ``other`` has the same degrees, counts, knots and weights."""
        same = (self.degree_u == other.degree_u and self.degree_v == other.degree_v and
                self.control_points.shape == other.control_points.shape and
                np.array_equal(self.knots_u, other.knots_u) and
                np.array_equal(self.knots_v, other.knots_v) and
                np.allclose(self.weights, other.weights, rtol=1e-12, atol=0.0))
        if not same:
            raise ValueError('the undeformed and deformed surfaces must share degrees, counts, '
                             'knots and weights')

    def basis(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Return the rational basis R (m, count_u * count_v) at the points (u[k], v[k])."""
        nu = bspline_basis(u, self.knots_u, self.degree_u)
        nv = bspline_basis(v, self.knots_v, self.degree_v)
        r = (nu[:, :, None] * nv[:, None, :]).reshape(nu.shape[0], -1) * self.weights[None, :]
        return r / r.sum(axis=1, keepdims=True)

    def evaluate(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Return S(u[k], v[k]) (m, 3) [m]."""
        return self.basis(u, v) @ self.control_points.reshape(-1, 3)


def grid_parameters(grid_u: int, grid_v: int) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the feature grid (u, v), each (grid_u * grid_v,), row-major (u outer, v inner).

    u_i = (i + 1) / grid_u (the clamp line u = 0 never moves, so it is left out, the tip u = 1
    is in); v_j = j / (grid_v - 1) across the whole width (v = 0.5 when grid_v = 1).
    """
    if grid_u < 1 or grid_v < 1:
        raise ValueError(f'grid sizes must be >= 1, got {grid_u} x {grid_v}')
    u = np.arange(1, grid_u + 1) / grid_u
    v = np.array([0.5]) if grid_v == 1 else np.linspace(0.0, 1.0, grid_v)
    uu, vv = np.meshgrid(u, v, indexing='ij')
    return uu.reshape(-1), vv.reshape(-1)


@lru_cache(maxsize=64)
def _cached_basis(degree_u: int, degree_v: int, knots_u: bytes, knots_v: bytes, weights: bytes,
                  cu: int, cv: int, grid_u: int, grid_v: int) -> np.ndarray:
    surface = NurbsSurface(degree_u, degree_v, np.frombuffer(knots_u), np.frombuffer(knots_v),
                           np.zeros((cu, cv, 3)), np.frombuffer(weights))
    r = surface.basis(*grid_parameters(grid_u, grid_v))
    r.setflags(write=False)
    return r


def basis_matrix(surface: NurbsSurface, grid_u: int, grid_v: int) -> np.ndarray:
    """Return the cached rational basis (grid_u * grid_v, count_u * count_v) on the grid."""
    return _cached_basis(surface.degree_u, surface.degree_v, surface.knots_u.tobytes(),
                         surface.knots_v.tobytes(), surface.weights.tobytes(),
                         surface.count_u, surface.count_v, int(grid_u), int(grid_v))


def fit_surface(points: np.ndarray, u: np.ndarray, v: np.ndarray, degree_u: int = 3,
                degree_v: int = 2, count_u: int = 8, count_v: int = 4,
                smoothing: float = TOL.nurbs_smoothing) -> NurbsSurface:
    """
    Fit a NURBS surface (unit weights, clamped uniform knots) to points by least squares.

    :param points: (m, 3) float, [m], samples of the surface.
    :param u, v: (m,) float in [0, 1], their parameters.
    :param smoothing: relative weight of a second-difference penalty on the control net, which
        keeps the system regular where the samples leave gaps (holes).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    knots_u, knots_v = clamped_knots(count_u, degree_u), clamped_knots(count_v, degree_v)
    weights = np.ones(count_u * count_v)
    template = NurbsSurface(degree_u, degree_v, knots_u, knots_v,
                            np.zeros((count_u, count_v, 3)), weights)
    a = template.basis(u, v)
    ata = a.T @ a
    penalty = np.zeros((count_u * count_v, count_u * count_v))
    for shape, axis in (((count_u, count_v), 0), ((count_u, count_v), 1)):
        n = shape[axis]
        if n < 3:
            continue
        d = np.diff(np.eye(n), 2, axis=0)
        other = np.eye(shape[1 - axis])
        dd = np.kron(d, other) if axis == 0 else np.kron(other, d)
        penalty += dd.T @ dd
    lam = smoothing * np.trace(ata) / max(np.trace(penalty), 1.0)
    control = np.linalg.solve(ata + lam * penalty, a.T @ points)
    return NurbsSurface(degree_u, degree_v, knots_u, knots_v,
                        control.reshape(count_u, count_v, 3), weights)


def deform_surface(surface: NurbsSurface, s: np.ndarray, x: np.ndarray, z: np.ndarray,
                   rotation: np.ndarray) -> NurbsSurface:
    """
    Return S_d: the control points moved with the beam's displacement and section rotation.

    A control point (px, py, pz) in frame gripper sits at arc length s = px on the axis, pz
    above it. It moves to (x(s) - pz sin phi(s), py, z(s) + pz cos phi(s)), phi the section
    rotation; beyond the tip it follows the tip section rigidly, before the clamp it stays.
    """
    points = surface.control_points.reshape(-1, 3)
    px, py, pz = points[:, 0], points[:, 1], points[:, 2]
    length = float(s[-1])
    sc = np.clip(px, 0.0, length)
    ax, az = np.interp(sc, s, x), np.interp(sc, s, z)
    phi = np.interp(sc, s, rotation)
    beyond = px - sc          # > 0 past the tip, < 0 before the clamp
    phi_end = np.where(px > length, phi, 0.0)
    ax = ax + beyond * np.cos(phi_end)
    az = az + beyond * np.sin(phi_end)
    moved = np.stack([ax - pz * np.sin(phi), py, az + pz * np.cos(phi)], axis=1)
    return surface.with_control_points(moved)
