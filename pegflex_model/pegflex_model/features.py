# SPDX-License-Identifier: Apache-2.0
"""
The feature vector of a deformation (paper eq. 7-8), length-normalised.

f_ij = || S_u(u_i, v_j) - S_d(u_i, v_j) || / L_free on the regular grid of
:func:`pegflex_model.nurbs.grid_parameters` (u_i = (i + 1) / grid_u, clamp excluded, tip
included; v_j = j / (grid_v - 1) edge to edge), row-major (u outer, v inner). What is
normalised: the displacement norms are divided by the free length L_free (the cantilevered
part, length - grasp_depth), and the grid is in the surface parameters, which run over the free
length and the width. So two objects whose deformed shapes are the same up to scale give the
same f (the similarity law: equal q L^3 / (E I), grasp_depth / L and cross-section aspect).
"""

import numpy as np

from pegflex_model.nurbs import basis_matrix, NurbsSurface

#: Largest grid size accepted per direction.
MAX_GRID = 64


def surface_features(undeformed: NurbsSurface, deformed: NurbsSurface, free_length: float,
                     grid_u: int = 5, grid_v: int = 3) -> np.ndarray:
    """
    Return f (grid_u * grid_v,) float, [-], from two surfaces sharing their basis.

    :raises ValueError: grid out of [1, MAX_GRID], surfaces not sharing a basis, or
        free_length not > 0.
    """
    if not (1 <= int(grid_u) <= MAX_GRID and 1 <= int(grid_v) <= MAX_GRID):
        raise ValueError(f'grid_u and grid_v must be in [1, {MAX_GRID}], got {grid_u} x '
                         f'{grid_v}')
    if not np.isfinite(free_length) or free_length <= 0.0:
        raise ValueError(f'free length must be > 0 m, got {free_length}')
    undeformed.check_shares_basis(deformed)
    r = basis_matrix(undeformed, int(grid_u), int(grid_v))
    delta = deformed.control_points.reshape(-1, 3) - undeformed.control_points.reshape(-1, 3)
    return np.linalg.norm(r @ delta, axis=1) / free_length


def feature_vector(deformation, grid_u: int = 5, grid_v: int = 3) -> np.ndarray:
    """
    Return the feature vector of a Deformation (anything with undeformed, deformed, free_length).

    :returns: (grid_u * grid_v,) float, [-], row-major (u outer, v inner).
    """
    return surface_features(deformation.undeformed, deformation.deformed,
                            deformation.free_length, grid_u, grid_v)
