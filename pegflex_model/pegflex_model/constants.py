# SPDX-License-Identifier: Apache-2.0
"""Physical defaults and numerical tolerances of the model, in one place."""

from dataclasses import dataclass

#: Standard gravity [m/s^2].
GRAVITY = 9.81

#: Poisson's ratio assumed when a material gives none (rubber-like, nearly incompressible).
DEFAULT_POISSON_RATIO = 0.49

#: Length of the object held between the gripper jaws [m], from the grasped end.
#: The paper does not give it. 6.8 mm is a physical jaw depth for a small parallel gripper
#: (finger pads of 5-10 mm), calibrated on the 80 mm strip alone: the elastica then gives its
#: measured 29.25 mm; the 60 and 40 mm strips are predictions (``validate --calibrate``).
DEFAULT_GRASP_DEPTH = 0.0068

#: The beam model names, in the order ``validate`` prints them.
MODELS = ('euler_bernoulli', 'elastica', 'timoshenko')
#: A mesh unit's length in metres (the scanner's mesh_unit, a sidecar's unit, the size hint).
MESH_UNITS = {'m': 1.0, 'mm': 1e-3, 'inch': 0.0254}


@dataclass(frozen=True)
class Tolerances:
    """Numerical tolerances and thresholds used across the core."""

    #: Newton on the discretised elastica stops once an update is below this [rad] (the error
    #: left after it is about its square: quadratic convergence).
    elastica_step: float = 1e-7
    #: Newton iterations per load step before the load is split.
    elastica_iterations: int = 30
    #: Grid points of the elastica / beam solver along the free length.
    solver_points: int = 41
    #: ``auto`` switches to the elastica above this linear tip deflection / free length.
    large_deflection: float = 0.02
    #: ``auto`` switches to Timoshenko below this slenderness (Han et al. 1999, paper 3.1.2).
    slender: float = 100.0
    #: A face whose area is below this fraction of (largest extent)^2 is degenerate.
    degenerate_area: float = 1e-12
    #: Slicing planes stay this fraction of the length inside the end faces.
    slice_inset: float = 1e-4
    #: A mesh is treated as a noisy scan (section method ``robust``) when it has at least this
    #: many triangles (enough to average over: a coarse mesh has nothing to average) ...
    rough_min_faces: int = 2000
    #: ... and the median angle between neighbouring triangles exceeds this [deg]: on a clean
    #: mesh most neighbours are coplanar (0) or follow a smooth curvature (a few degrees); vertex
    #: noise of 0.05 mm on a 0.5 mm tessellation already gives about 20 deg.
    rough_angle: float = 10.0
    #: Stations of the whole-length profile that finds the ends, volume and centreline.
    profile_stations: int = 201
    #: Slices averaged per section of the robust method (evenly over its band along x).
    band_slices: int = 7
    #: An open noisy scan is seen from one side (that side up) when its faces' area vectors
    #: sum, along the thickness, to more than this fraction of its length x width (0.5 mm of
    #: noise: a scan from above 0.77-0.89, five 1 mm holes in a closed scan 0.001-0.007, a
    #: closed mesh 0; strip_40, strip_60 and holed_75).
    one_sided_facing: float = 0.5
    #: A noisy scan's end is the mean position of its end face's vertices (smoothed normal
    #: within 25 deg of the length axis, outward, within ``end_face_window`` sigma of where
    #: the section area falls to half) when it has at least ``end_face_min`` of them.
    end_face_min: int = 10
    end_face_window: float = 4.0
    #: A noisy scan's thickness axis: the mean of its smoothed vertex normals within this
    #: angle [deg] of it (its faces'; the principal axes tilt with a step or a notch).
    face_cone: float = 5.0
    #: A noisy scan seen from above: its top face's vertices count only farther than this
    #: [sigma] inside its outer walls (their fit), where the smoothing drew the open rim up
    #: the side walls and tilted their upper vertices' normals up (the notched mesh's notch
    #: came out 18 um deeper from above against 8 um closed, over 16 draws; 8 um with it).
    rim_wall_guard: float = 1.0
    #: Relative weight of the second-difference smoothing in the NURBS least squares.
    nurbs_smoothing: float = 1e-6


TOL = Tolerances()
