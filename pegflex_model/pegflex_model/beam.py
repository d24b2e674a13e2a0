# SPDX-License-Identifier: Apache-2.0
"""
Cantilever beam models under self-weight: Euler-Bernoulli, elastica and Timoshenko.

Every model clamps the beam at s = 0 (the clamp line, origin of frame gripper) with its axis
along +x and leaves the tip s = L free. The load is the object's own weight,
q(s) = rho g A(s), with gravity in frame gripper g * (-sin(pitch), 0, -cos(pitch)): pitch > 0
raises the tip, so the transverse component is g cos(pitch) and the axial one g sin(pitch).

- ``euler_bernoulli``: small deflection, transverse load only. Uniform section: the paper's
  eq. 6, w(x) = q x^2 (6 L^2 - 4 L x + x^2) / (24 E I). Varying section: the same boundary value
  problem integrated numerically, M(s) = int_s^L V, w'' = M / (E I).
- ``elastica``: the geometrically exact inextensible rod (Kirchhoff), arc-length parametrised,
  loaded by the full gravity vector. theta(s) is the slope of the axis, and
  E I theta' = m(s) = int_s^L Q(s') (t(s') x g) ds' with Q(s) = int_s^L rho A the mass beyond s
  and t = (cos theta, sin theta). The discretised fixed point theta = C0 (Ct (Q t x g) / EI) is
  solved by Newton on all grid angles at once (dense Jacobian, 4th-order integration weights).
- ``timoshenko``: Euler-Bernoulli bending plus shear deflection w_s' = V / (kappa G A), kappa
  from the section shape and Poisson's ratio (Cowper's 10 (1 + nu) / (12 + 11 nu) for a
  rectangle unless the section gives another).
- ``auto``: the elastica when the linear tip deflection exceeds TOL.large_deflection of the
  free length (there linear theory overestimates the drop), else Timoshenko when the slenderness
  is below TOL.slender, else Euler-Bernoulli.
"""

from dataclasses import dataclass
from functools import lru_cache
import math
from typing import Tuple

import numpy as np

from pegflex_model.constants import GRAVITY, MODELS, TOL
from pegflex_model.material import Material
from pegflex_model.section import Section


class SolverError(RuntimeError):
    """The beam solver did not converge."""


@dataclass(frozen=True)
class BeamSolution:
    """
    Deformed neutral axis of a cantilever in frame gripper (clamp at (0, 0)).

    model : str, the model actually used: euler_bernoulli | elastica | timoshenko
    s : (n,) float, [m], arc length from the clamp line
    x, z : (n,) float, [m], deformed neutral axis, frame gripper
    theta : (n,) float, [rad], slope of the axis in frame gripper (< 0 pointing down)
    tip_deflection : float, [m], downward displacement of the tip (-z[-1]), downward positive
    tip_angle : float, [rad], theta[-1]
    rotation : (n,) float, [rad], rotation of the cross-sections (= theta except for
        Timoshenko, where the shear strain is theta - rotation)
    iterations : int, Newton iterations (0 for closed-form and linear models)
    """

    model: str
    s: np.ndarray
    x: np.ndarray
    z: np.ndarray
    theta: np.ndarray
    tip_deflection: float
    tip_angle: float
    rotation: np.ndarray
    iterations: int = 0


@lru_cache(maxsize=32)
def _unit_weights(n: int) -> Tuple[np.ndarray, np.ndarray]:
    h = 1.0 / (n - 1)
    w = np.zeros((n - 1, n))
    rows = np.arange(1, n - 2)
    for offset, c in zip((-1, 0, 1, 2), (-1.0, 13.0, 13.0, -1.0)):
        w[rows, rows + offset] = c
    w[0, :4] = (9.0, 19.0, -5.0, 1.0)
    w[-1, -4:] = (1.0, -5.0, 19.0, 9.0)
    w *= h / 24.0
    c0 = np.vstack([np.zeros((1, n)), np.cumsum(w, axis=0)])
    ct = c0[-1][None, :] - c0
    c0.setflags(write=False)
    ct.setflags(write=False)
    return c0, ct


def integration_weights(n: int, length: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return 4th-order cumulative integration matrices on a uniform grid of ``n`` points.

    Returns (C0, Ct), both (n, n): (C0 @ f)[i] = int_0^{s_i} f and (Ct @ f)[i] = int_{s_i}^L f,
    from piecewise cubic interpolation (one-sided at the two end intervals). n >= 4.
    """
    if n < 4:
        raise ValueError(f'the integration grid needs >= 4 points, got {n}')
    c0, ct = _unit_weights(int(n))
    return c0 * length, ct * length


def _grid(section: Section, n: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = np.linspace(0.0, section.free_length, n)
    area, inertia = section.at(s)
    return s, area, inertia


def _is_uniform(section: Section) -> bool:
    return bool(np.ptp(section.area) <= 1e-12 * section.area[0] and
                np.ptp(section.inertia) <= 1e-12 * section.inertia[0])


def euler_bernoulli_analytic(s: np.ndarray, q: float, ei: float, length: float) -> np.ndarray:
    """Return the paper's eq. 6: w(s) = q s^2 (6 L^2 - 4 L s + s^2) / (24 E I) [m], downward."""
    s = np.asarray(s, dtype=np.float64)
    return q * s ** 2 * (6.0 * length ** 2 - 4.0 * length * s + s ** 2) / (24.0 * ei)


def euler_bernoulli_slope_analytic(s: np.ndarray, q: float, ei: float,
                                   length: float) -> np.ndarray:
    """Return dw/ds of eq. 6: q s (3 L^2 - 3 L s + s^2) / (6 E I) [-]."""
    s = np.asarray(s, dtype=np.float64)
    return q * s * (3.0 * length ** 2 - 3.0 * length * s + s ** 2) / (6.0 * ei)


def _linear(section: Section, material: Material, q_t: np.ndarray, s: np.ndarray,
            inertia: np.ndarray, c0: np.ndarray, ct: np.ndarray) -> Tuple[np.ndarray, ...]:
    """Return (w, w', V) of the linear cantilever for a transverse load q_t(s) [N/m]."""
    shear = ct @ q_t
    moment = ct @ shear
    slope = c0 @ (moment / (material.youngs_modulus * inertia))
    return c0 @ slope, slope, shear


def _solution(model: str, s: np.ndarray, x: np.ndarray, z: np.ndarray, theta: np.ndarray,
              rotation: np.ndarray, iterations: int = 0) -> BeamSolution:
    for a in (x, z, theta, rotation):
        a.setflags(write=False)
    s.setflags(write=False)
    return BeamSolution(model=model, s=s, x=x, z=z, theta=theta, tip_deflection=float(-z[-1]),
                        tip_angle=float(theta[-1]), rotation=rotation, iterations=iterations)


def shear_coefficient(section: Section, material: Material) -> float:
    """Return the Timoshenko shear coefficient: the section's own, else Cowper's rectangle."""
    if section.shear_coefficient > 0.0:
        return section.shear_coefficient
    nu = material.poisson_ratio
    return 10.0 * (1.0 + nu) / (12.0 + 11.0 * nu)


def linear_tip_deflection(section: Section, material: Material, pitch: float = 0.0,
                          gravity: float = GRAVITY) -> float:
    """Return the Euler-Bernoulli tip deflection [m] (cheap; used by ``auto``)."""
    return solve_beam(section, material, pitch, 'euler_bernoulli', gravity).tip_deflection


def choose_model(section: Section, material: Material, pitch: float = 0.0,
                 gravity: float = GRAVITY) -> str:
    """Return the model ``auto`` picks (see the module docstring)."""
    linear = abs(linear_tip_deflection(section, material, pitch, gravity))
    if linear > TOL.large_deflection * section.free_length:
        return 'elastica'
    if section.slenderness < TOL.slender:
        return 'timoshenko'
    return 'euler_bernoulli'


def solve_beam(section: Section, material: Material, pitch: float = 0.0, model: str = 'auto',
               gravity: float = GRAVITY, points: int = 0,
               closed_form: bool = True) -> BeamSolution:
    """
    Solve the clamped-free beam under self-weight.

    :param section: the section along the free length.
    :param material: density and Young's modulus (and Poisson's ratio for Timoshenko).
    :param pitch: [rad] gripper pitch, > 0 raises the tip.
    :param model: euler_bernoulli | elastica | timoshenko | auto.
    :param gravity: [m/s^2] magnitude of gravity (>= 0).
    :param points: solver grid points along the free length (0 = TOL.solver_points; the uniform
        Euler-Bernoulli closed form is evaluated on the same grid).
    :param closed_form: use eq. 6 for a uniform section under ``euler_bernoulli`` (False forces
        the numerical varying-section solution, for comparison).
    :returns: the deformed axis on a uniform grid over [0, free length].
    :raises ValueError: unknown model, non-finite pitch or negative gravity.
    :raises SolverError: the elastica did not converge.
    """
    if model not in MODELS + ('auto',):
        raise ValueError(f'unknown beam model {model!r}; expected one of '
                         f'{", ".join(MODELS + ("auto",))}')
    pitch = float(pitch)
    gravity = float(gravity)
    if not math.isfinite(pitch):
        raise ValueError(f'pitch must be finite, got {pitch}')
    if not math.isfinite(gravity) or gravity < 0.0:
        raise ValueError(f'gravity must be a finite number >= 0, got {gravity}')
    if model == 'auto':
        model = choose_model(section, material, pitch, gravity)
    n = int(points) if points else TOL.solver_points
    s, area, inertia = _grid(section, n)
    length = section.free_length
    c0, ct = integration_weights(n, length)
    g_t = gravity * math.cos(pitch)
    q_t = material.density * g_t * area
    if model == 'elastica':
        return _elastica(s, area, inertia, material, pitch, gravity, c0, ct)
    if model == 'euler_bernoulli' and _is_uniform(section) and closed_form:
        ei = material.youngs_modulus * float(inertia[0])
        w = euler_bernoulli_analytic(s, float(q_t[0]), ei, length)
        slope = euler_bernoulli_slope_analytic(s, float(q_t[0]), ei, length)
        theta = -np.arctan(slope)
        return _solution(model, s, s.copy(), -w, theta, theta.copy())
    w, slope, shear = _linear(section, material, q_t, s, inertia, c0, ct)
    if model == 'euler_bernoulli':
        theta = -np.arctan(slope)
        return _solution(model, s, s.copy(), -w, theta, theta.copy())
    kappa = shear_coefficient(section, material)
    gamma = shear / (kappa * material.shear_modulus * area)
    w_total = w + c0 @ gamma
    return _solution(model, s, s.copy(), -w_total, -np.arctan(slope + gamma),
                     -np.arctan(slope))


def _elastica(s: np.ndarray, area: np.ndarray, inertia: np.ndarray, material: Material,
              pitch: float, gravity: float, c0: np.ndarray, ct: np.ndarray) -> BeamSolution:
    n = s.size
    g_x = -gravity * math.sin(pitch)
    g_z = -gravity * math.cos(pitch)
    mass_beyond = ct @ (material.density * area)           # Q(s) [kg]
    ei = material.youngs_modulus * inertia
    kernel = c0 @ (ct / ei[:, None])                         # theta = kernel @ (Q * t x g)
    kernel = kernel[1:, :]
    kernel_free = np.ascontiguousarray(kernel[:, 1:])
    eye = np.eye(n - 1)
    theta = np.zeros(n)
    iterations = 0
    load = 0.0
    step = 1.0
    solve = np.linalg.solve
    while load < 1.0:
        target = min(1.0, load + step)
        trial = theta.copy()
        converged = False
        qg_x, qg_z = target * mass_beyond * g_x, target * mass_beyond * g_z
        for _ in range(TOL.elastica_iterations):
            iterations += 1
            c, sn = np.cos(trial), np.sin(trial)
            residual = trial[1:] - kernel @ (c * qg_z - sn * qg_x)
            delta = solve(eye - kernel_free * (-sn[1:] * qg_z[1:] - c[1:] * qg_x[1:]), residual)
            largest = np.abs(delta).max()
            if not largest < 1e3:       # NaN or a blown-up step
                break
            if largest > 0.5:
                delta *= 0.5 / largest
            trial[1:] -= delta
            if largest < TOL.elastica_step:
                converged = True
                break
        if converged:
            theta = trial
            load = target
            step = min(1.0, 2.0 * step)
        else:
            step *= 0.5
            if step < 1e-3:
                raise SolverError('the elastica did not converge (load step below 1e-3)')
    x = c0 @ np.cos(theta)
    z = c0 @ np.sin(theta)
    return _solution('elastica', s, x, z, theta, theta.copy(), iterations)
