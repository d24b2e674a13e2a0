# SPDX-License-Identifier: Apache-2.0
"""The 3-D FEM truth: limits, a cantilever, scaling, symmetry, holes, cache, the fast solver."""

import dataclasses
import math

import numpy as np
from pegflex_lab.fem_truth import FemSettings, FemTruth
import pytest

# one thread: NGSolve's workers spin, so threads beyond the free cores slow everything down
COARSE = FemSettings(maxh=0.004, order=2, n_stations=21, clamp_offsets=(), ramp_step=0.5,
                     threads=1)
RHO, E, NU = 1150.0, 20e6, 0.45  # stiffer than silicone: fewer load steps, still nonlinear


def voxel_mesh(occupied: np.ndarray, edges_x, edges_y, edges_z):
    """Return (vertices, faces) of the outer surface of occupied cells of a rectilinear grid."""
    occ = np.pad(np.asarray(occupied, bool), 1)
    grid = [np.asarray(e, float) for e in (edges_x, edges_y, edges_z)]
    index, vertices, faces = {}, [], []

    def vid(i, j, k):
        if (i, j, k) not in index:
            index[(i, j, k)] = len(vertices)
            vertices.append((grid[0][i], grid[1][j], grid[2][k]))
        return index[(i, j, k)]

    for axis in range(3):
        step = np.zeros(3, int)
        step[axis] = 1
        u, v = [np.eye(3, dtype=int)[a] for a in range(3) if a != axis]
        for c in np.argwhere(occ):
            for sign in (1, -1):
                n = c + sign * step
                if occ[tuple(n)]:
                    continue
                base = c - 1 + (step if sign > 0 else 0)  # corner in unpadded vertex indices
                quad = [vid(*(base)), vid(*(base + u)), vid(*(base + u + v)), vid(*(base + v))]
                if (sign > 0) != (axis == 1):
                    quad = quad[::-1]
                faces += [(quad[0], quad[2], quad[1]), (quad[0], quad[3], quad[2])]
    vertices = np.array(vertices)
    faces = np.array(faces)
    tri = vertices[faces]
    volume = np.einsum('ij,ij->i', tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    return vertices, (faces if volume > 0 else faces[:, ::-1])


def strip(length, width, thickness):
    return voxel_mesh(np.ones((1, 1, 1)), [0, length], [-width / 2, width / 2],
                      [-thickness / 2, thickness / 2])


def test_zero_gravity_is_the_straight_line():
    truth = FemTruth(*strip(0.03, 0.01, 0.002), RHO, E, NU, 0.005, settings=COARSE)
    s, x, z = truth.shape(0.3, load_factor=0.0)
    assert s[0] == 0.0 and s[-1] == pytest.approx(0.025)
    np.testing.assert_allclose(x, s, atol=1e-9)
    np.testing.assert_allclose(z, 0.0, atol=2e-6)


def test_small_deflection_matches_the_euler_bernoulli_cantilever():
    length, width, thickness, depth, youngs = 0.035, 0.003, 0.002, 0.005, 60e6
    truth = FemTruth(*strip(length, width, thickness), RHO, youngs, 0.3, depth,
                     settings=FemSettings(maxh=0.002, order=3, n_stations=11, threads=1))
    free = length - depth
    w = RHO * 9.81 * width * thickness  # [N/m]
    inertia = width * thickness ** 3 / 12
    textbook = w * free ** 4 / (8 * youngs * inertia)
    assert truth.tip_deflection() == pytest.approx(textbook, rel=0.05)


def test_load_factor_two_equals_half_the_modulus():
    mesh = strip(0.05, 0.01, 0.002)
    a = FemTruth(*mesh, RHO, E, NU, 0.005, settings=COARSE).shape(0.2, load_factor=2.0)
    b = FemTruth(*mesh, RHO, E / 2, NU, 0.005, settings=COARSE).shape(0.2, load_factor=1.0)
    for u, v in zip(a, b):
        np.testing.assert_allclose(u, v, atol=1e-7)
    assert -a[2][-1] > 0.001  # a real, nonlinear deflection


def test_pointing_up_has_almost_no_lateral_deflection():
    truth = FemTruth(*strip(0.05, 0.01, 0.002), RHO, E, NU, 0.005, settings=COARSE)
    _, x, z = truth.shape(math.pi / 2)
    flat = truth.tip_deflection(0.0)
    assert abs(z[-1]) < 0.01 * flat
    assert x[-1] < 0.045  # shortened by its weight


def notched():
    # 40 mm strip with a 1 mm notch in its top face over x in [15, 20] mm
    ex = [0, 0.015, 0.02, 0.04]
    occ = np.ones((3, 1, 2))
    occ[1, 0, 1] = 0
    return voxel_mesh(occ, ex, [-0.005, 0.005], [-0.001, 0.0, 0.001])


def test_grasping_max_x_of_the_mirrored_strip_equals_min_x_of_the_original():
    vertices, faces = notched()
    mirrored = vertices * np.array([-1.0, 1.0, 1.0])
    a = FemTruth(vertices, faces, RHO, E, NU, 0.005, settings=COARSE).shape(0.1)
    b = FemTruth(mirrored, faces[:, ::-1], RHO, E, NU, 0.005, 'max_x',
                 settings=COARSE).shape(0.1)
    for u, v in zip(a, b):  # two netgen meshes of the same body: 1 % of the deflection
        np.testing.assert_allclose(u, v, atol=0.01 * abs(a[2][-1]))


def test_a_holed_strip_gives_a_finite_centre_line_that_sags_more():
    ex, ey = [0, 0.015, 0.025, 0.05], [-0.005, -0.002, 0.002, 0.005]
    occ = np.ones((3, 3, 1))
    occ[1, 1, 0] = 0
    holed = voxel_mesh(occ, ex, ey, [-0.001, 0.001])
    s, x, z = FemTruth(*holed, RHO, E, NU, 0.005, settings=COARSE).shape(0.0)
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(z))
    assert np.all(np.diff(x) > 0) and np.all(np.diff(z) < 0)
    full = FemTruth(*strip(0.05, 0.01, 0.002), RHO, E, NU, 0.005, settings=COARSE)
    assert abs(z[-1] - full.shape(0.0)[2][-1]) < 0.3 * abs(z[-1])


def test_the_table_interpolates_and_the_cache_returns_identical_arrays(tmp_path):
    truth = FemTruth(*strip(0.04, 0.01, 0.002), RHO, E, NU, 0.005, settings=COARSE)
    grid = ([0.0, 0.5], [0.8, 1.2], [-0.002, 0.0])
    first = truth.table(*grid, cache_dir=str(tmp_path))
    second = truth.table(*grid, cache_dir=str(tmp_path))
    for name in ('s', 'x', 'z'):
        assert np.array_equal(getattr(first, name), getattr(second, name))
    s, x, z = first.shape(0.0, 1.2, 0.0)
    np.testing.assert_allclose(z, truth.shape(0.0, 1.2)[2], atol=1e-7)
    mid = first.shape(0.25, 1.0, -0.001)[2][-1]
    corners = [first.z[o, p, f, -1] for o in range(2) for p in range(2) for f in range(2)]
    assert min(corners) <= mid <= max(corners)
    with pytest.raises(ValueError):
        first.shape(1.0)


def test_the_fast_linearisation_is_the_energys_own_at_a_consistent_strain():
    # at strain = E(u) the mixed gradient and Hessian are the displacement energy's (NGSolve's)
    truth = FemTruth(*notched(), RHO, E, NU, 0.005, settings=COARSE)
    truth._setup()
    f = truth._fem
    u = 1.3 * truth._ramp(0.3, 1.0, 0.001)  # deformed, not in equilibrium
    gvec = (-math.sin(0.3), -math.cos(0.3))
    f['gx'].Set(gvec[0])
    f['gz'].Set(gvec[1])
    f['clamp_x'].Set(1.0)  # [mm]
    f['jaws_part'].Assemble()
    gradient, _, _ = truth._linearise(u, truth._strain(u), gvec)
    x = f['gfu'].vec
    x.FV().NumPy()[:] = u
    own, jaws = x.CreateVector(), x.CreateVector()
    f['a'].Apply(x, own)
    jaws.data = f['jaws_part'].mat * x
    f['a'].AssembleLinearization(x)
    hessian = f['a'].mat.AsVector().FV().NumPy()
    np.testing.assert_allclose(gradient + jaws.FV().NumPy(), own.FV().NumPy(),
                               atol=1e-10 * np.abs(own.FV().NumPy()).max())
    np.testing.assert_allclose(f['strain_part'].mat.AsVector().FV().NumPy(), hessian,
                               atol=1e-10 * np.abs(hessian).max())


def test_the_fast_table_matches_version_1s_solver():
    mesh = notched()
    grid = ([-0.2, 0.8], [0.8, 1.3], [-0.002, 0.002])
    reference = dataclasses.replace(COARSE, reference=True)
    fast = FemTruth(*mesh, RHO, E / 4, NU, 0.005, settings=COARSE).table(*grid, cache_dir='')
    old = FemTruth(*mesh, RHO, E / 4, NU, 0.005, settings=reference).table(*grid, cache_dir='')
    assert -old.z[..., -1].min() > 0.002  # a large deflection
    for name in ('x', 'z'):  # the same discrete problem, both to the Newton tolerance
        np.testing.assert_allclose(getattr(fast, name), getattr(old, name), atol=1e-8)
    assert fast.info['iterations'] < old.info['iterations']
