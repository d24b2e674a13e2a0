# SPDX-License-Identifier: Apache-2.0
"""
Reference elastica by scipy.integrate.solve_bvp, for tests and the benchmark only.

The same boundary value problem as :mod:`pegflex_model.beam` in first-order form:
y = (theta, m, x, z), theta' = m / EI(s), m' = -Q(s) (t x g), x' = cos theta, z' = sin theta;
theta(0) = x(0) = z(0) = 0, m(L) = 0.
"""

import math

import numpy as np

from pegflex_model.constants import GRAVITY
from pegflex_model.material import Material
from pegflex_model.section import Section


def elastica_bvp(section: Section, material: Material, pitch: float = 0.0,
                 gravity: float = GRAVITY, tol: float = 1e-6, nodes: int = 11) -> float:
    """Return the tip deflection [m] (downward positive) of the elastica solved by solve_bvp."""
    from scipy.integrate import cumulative_trapezoid, solve_bvp
    s_fine = np.linspace(0.0, section.free_length, 2001)
    area, inertia = section.at(s_fine)
    mass = material.density * area
    q_tail = np.concatenate([[0.0], cumulative_trapezoid(mass[::-1], s_fine[::-1] * -1)])[::-1]
    g_x, g_z = -gravity * math.sin(pitch), -gravity * math.cos(pitch)
    ei = material.youngs_modulus * inertia

    def rhs(s, y):
        q = np.interp(s, s_fine, q_tail)
        c, sn = np.cos(y[0]), np.sin(y[0])
        return np.vstack([y[1] / np.interp(s, s_fine, ei), -q * (c * g_z - sn * g_x), c, sn])

    def bc(ya, yb):
        return np.array([ya[0], yb[1], ya[2], ya[3]])

    mesh = np.linspace(0.0, section.free_length, nodes)
    guess = np.zeros((4, mesh.size))
    guess[2] = mesh
    result = solve_bvp(rhs, bc, mesh, guess, tol=tol, max_nodes=100000)
    if not result.success:
        raise RuntimeError(f'solve_bvp failed: {result.message}')
    return float(-result.sol(section.free_length)[3])
