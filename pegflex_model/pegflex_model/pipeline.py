# SPDX-License-Identifier: Apache-2.0
"""
The full core path: mesh + material + grasp -> geometry, section, beam, NURBS S_u and S_d.

:func:`model_mesh` is what the deformation node, the simulator and the trajectory node call;
:func:`pegflex_model.features.feature_vector` turns its result into the feature vector.
"""

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from pegflex_model.beam import BeamSolution, solve_beam
from pegflex_model.constants import DEFAULT_GRASP_DEPTH, GRAVITY, MODELS
from pegflex_model.geometry import analyse_mesh, ObjectGeometry, SizeBounds
from pegflex_model.material import Material
from pegflex_model.nurbs import deform_surface, fit_surface, NurbsSurface
from pegflex_model.section import Section


@dataclass(frozen=True)
class NurbsOptions:
    """Degree and control grid of the fitted bottom surface (u along, v across)."""

    degree_u: int = 3
    degree_v: int = 2
    count_u: int = 8
    count_v: int = 4

    def __post_init__(self) -> None:
        for name in ('u', 'v'):
            degree, count = getattr(self, 'degree_' + name), getattr(self, 'count_' + name)
            if not 1 <= degree <= 5 or not degree + 1 <= count <= 64:
                raise ValueError(f'NURBS degree_{name} must be in [1, 5] and count_{name} in '
                                 f'[degree + 1, 64], got {degree} and {count}')


@dataclass(frozen=True)
class Deformation:
    """
    The modelled sag of one grasped object (everything in frame gripper).

    geometry : ObjectGeometry (length, width, thickness, free length, slenderness, frame)
    section : Section along the free length
    solution : BeamSolution of the model actually used
    undeformed, deformed : NurbsSurface, bottom surfaces S_u and S_d (shared basis)
    centerline_x, centerline_z : (n,) float, [m], the deformed neutral axis, clamp to tip
    material : Material
    pitch : float, [rad] gripper pitch the model was computed for
    """

    geometry: ObjectGeometry
    section: Section
    solution: BeamSolution
    undeformed: NurbsSurface
    deformed: NurbsSurface
    centerline_x: np.ndarray
    centerline_z: np.ndarray
    material: Material
    pitch: float

    @property
    def free_length(self) -> float:
        """Return the cantilevered length [m] (the features' normaliser)."""
        return self.geometry.free_length


def deform(geometry: ObjectGeometry, material: Material, pitch: float = 0.0,
           model: str = 'auto', nurbs: NurbsOptions = NurbsOptions(),
           centerline_samples: int = 51, gravity: float = GRAVITY) -> Deformation:
    """Solve the beam for an analysed geometry and build S_u, S_d and the centerline."""
    if model not in MODELS + ('auto',):
        raise ValueError(f'unknown beam model {model!r}; expected one of '
                         f'{", ".join(MODELS + ("auto",))}')
    if centerline_samples < 2:
        raise ValueError(f'centerline_samples must be >= 2, got {centerline_samples}')
    solution = solve_beam(geometry.section, material, pitch, model, gravity)
    undeformed = fit_surface(geometry.bottom_points, geometry.bottom_u, geometry.bottom_v,
                             nurbs.degree_u, nurbs.degree_v, nurbs.count_u, nurbs.count_v)
    deformed = deform_surface(undeformed, solution.s, solution.x, solution.z,
                              solution.rotation)
    s = np.linspace(0.0, geometry.free_length, int(centerline_samples))
    cx = np.interp(s, solution.s, solution.x)
    cz = np.interp(s, solution.s, solution.z)
    return Deformation(geometry=geometry, section=geometry.section, solution=solution,
                       undeformed=undeformed, deformed=deformed, centerline_x=cx,
                       centerline_z=cz, material=material, pitch=float(pitch))


def model_mesh(vertices: np.ndarray, faces: np.ndarray, material: Material,
               grasp_depth: float = DEFAULT_GRASP_DEPTH, pitch: float = 0.0,
               model: str = 'auto', nurbs: NurbsOptions = NurbsOptions(),
               centerline_samples: int = 51, section_samples: int = 41,
               gravity: float = GRAVITY, bounds: Optional[SizeBounds] = SizeBounds(),
               grasp_end: str = 'heavier', grasp_point: Optional[np.ndarray] = None,
               support: Optional[Tuple[np.ndarray, np.ndarray]] = None) -> Deformation:
    """
    Model a scanned object held by the gripper.

    :param vertices: (n, 3) float, [m], mesh vertices in any rigid frame.
    :param faces: (m, 3) int, triangles.
    :param material: density, Young's modulus, Poisson's ratio.
    :param grasp_depth: [m] held between the jaws, from the grasped (heavier) end.
    :param pitch: [rad] gripper pitch (> 0 raises the tip).
    :param model: euler_bernoulli | elastica | timoshenko | auto.
    :param nurbs: degree and control grid of S_u / S_d.
    :param centerline_samples: samples of the returned centerline.
    :param section_samples: cross-sections cut along the free length.
    :param bounds: the lengths the cell can hold (None: any); a scan outside is refused.
    :param grasp_end: which end the jaws hold (pegflex_model.geometry.GRASP_ENDS).
    :param grasp_point: (3,) [m], mesh frame, with ``grasp_end='point'``.
    :param support: (point, normal) [m], mesh frame: the plane the object lies on (None: not
        known; pegflex_model.geometry.analyse_mesh).
    :raises pegflex_model.geometry.SizeError: the length lies outside ``bounds``.
    :raises pegflex_model.geometry.MeshError: invalid mesh.
    :raises pegflex_model.geometry.GraspError: grasp_depth outside [0, length).
    :raises ValueError: unknown model or non-finite pitch.
    :raises pegflex_model.beam.SolverError: the elastica did not converge.
    """
    geometry = analyse_mesh(vertices, faces, grasp_depth, n_sections=section_samples,
                            bounds=bounds, grasp_end=grasp_end, grasp_point=grasp_point,
                            support=support)
    return deform(geometry, material, pitch, model, nurbs, centerline_samples, gravity)
