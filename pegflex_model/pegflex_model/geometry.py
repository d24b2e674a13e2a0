# SPDX-License-Identifier: Apache-2.0
"""
Geometry of a scanned object from its triangle mesh: validation, axes, cross-sections.

The object frame found here is frame gripper: x along the length (longest extent of the
oriented bounding box) from the clamp line toward the tip, z along the thickness (smallest
extent, the axis that bends under gravity when the object is held flat), y = z cross x across
the width. Its origin is the centroid of the clamp section (on the neutral axis).

Signs are fixed so the result does not depend on the mesh pose: the grasped end is an input
(``grasp_end``, :data:`GRASP_ENDS`): ``heavier`` (the default) holds the heavier half along x
(the volume centroid lies at x <= mid-length), ``min_x`` / ``max_x`` the end of the length
lying toward the mesh frame's -x / +x, ``point`` the end nearer a given point of the mesh
frame; z points so that the volume centroid lies at or below mid-thickness (a one-sided notch
is on top). Cross-sections are cut by planes x = const; the area A, first and second moments come
from Green's theorem over the oriented intersection segments, edge by edge, so holes and
several loops need no polygon assembly, and I(x) is taken about each section's centroid.

From trimesh: the face cross products and areas (``trimesh.triangles``). What trimesh does not
serve stays here, the reason in each docstring: the oriented box (:func:`_canonical_frame`,
:func:`_min_area_rectangle`), the volume integral (:func:`_volume_centroid`) and the slicer
with the section moments (:func:`slice_sections`).
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple

import numpy as np

from pegflex_model.constants import MESH_UNITS, TOL
from pegflex_model.section import Section


class MeshError(ValueError):
    """The mesh cannot describe a solid object (empty, non-finite, degenerate, flat)."""


@dataclass(frozen=True)
class SizeBounds:
    """
    The objects the cell can hold: a mesh outside these bounds is refused, not modelled.

    min_length, max_length : [m]; most meshes outside them are in another unit (CAD saves
        millimetres): the refusal names the unit that would put the length inside.
    min_fill : [-], the part's volume over its oriented bounding box's: a strip, tapered,
        notched or holed, fills most of its box (a round cable pi/4); an L-shaped or branched
        part, or a bent one, fills little of it and is no cantilever the beam models describe.
    """

    min_length: float = 0.005
    max_length: float = 0.5
    min_fill: float = 0.5

    def __post_init__(self) -> None:
        if not (0.0 < self.min_length < self.max_length) or not math.isfinite(self.max_length):
            raise ValueError(f'size bounds need 0 < min_length < max_length (finite) [m], got '
                             f'{self.min_length}, {self.max_length}')
        if not 0.0 <= self.min_fill < 1.0:
            raise ValueError(f'min_fill must be in [0, 1), got {self.min_fill}')


class SizeError(MeshError):
    """The object's length lies outside the cell's :class:`SizeBounds` (a unit error, mostly)."""


class NotAStrip(MeshError):
    """The part is not strip-like (it fills too little of its bounding box)."""


def check_size(length: float, bounds: SizeBounds) -> None:
    """
    Refuse a length [m] outside ``bounds``, naming the unit that would fit.

    :raises SizeError: the length is outside the bounds.
    """
    if bounds.min_length <= length <= bounds.max_length:
        return
    text = (f"the object is {length:.4g} m long, outside the cell's {bounds.min_length:g} .. "
            f'{bounds.max_length:g} m')
    fits = [(unit, length * scale) for unit, scale in MESH_UNITS.items() if unit != 'm'
            if bounds.min_length <= length * scale <= bounds.max_length]
    if fits:
        unit, metres = fits[0]
        text += (f': the mesh looks like it is in {unit} ({1e3 * metres:.4g} mm long if so); '
                 f"give its unit (the scanner's mesh_unit, or unit: {unit} in the mesh's "
                 'sidecar .yaml)')
    else:
        text += '; expected a mesh in metres of an object the gripper can hold'
    raise SizeError(text)


#: What ``grasp_end`` may say (see the module docstring); '' is ``heavier``.
GRASP_ENDS = ('heavier', 'min_x', 'max_x', 'point')


class GraspError(ValueError):
    """The grasp depth does not fit the object (< 0 or >= its length)."""


@dataclass(frozen=True)
class ObjectGeometry:
    """
    What the mesh says about the object, in frame gripper.

    length, width, thickness : float, [m] (width and thickness at the clamp section)
    grasp_depth, free_length : float, [m]; free_length = length - grasp_depth
    slenderness : float, [-], free_length / sqrt(I / A) at the clamp
    section : Section along the free length
    rotation : (3, 3) float, rows are the gripper x, y, z axes in the mesh frame
    origin : (3,) float, [m], gripper origin in the mesh frame
    bottom_points : (m, 3) float, [m], samples of the undeformed bottom surface, frame gripper
    bottom_u, bottom_v : (m,) float, their surface parameters (u = x / free_length, v across)
    grasp_end : str, the end held (:data:`GRASP_ENDS`, as asked for)
    """

    length: float
    width: float
    thickness: float
    grasp_depth: float
    free_length: float
    slenderness: float
    section: Section
    rotation: np.ndarray
    origin: np.ndarray
    bottom_points: np.ndarray
    bottom_u: np.ndarray
    bottom_v: np.ndarray
    grasp_end: str = 'heavier'

    def to_gripper(self, points: np.ndarray) -> np.ndarray:
        """Return mesh-frame points (n, 3) [m] expressed in frame gripper."""
        return (np.asarray(points, dtype=np.float64) - self.origin) @ self.rotation.T


def validate_mesh(vertices: np.ndarray, faces: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (vertices (n, 3) float64, faces (m, 3) int64) or raise MeshError saying what is wrong.

    Checks: at least 4 vertices and 4 faces, finite coordinates, indices in range, not all
    vertices in one plane, and no face of (near) zero area.
    """
    v, f, _ = _validate(vertices, faces)
    return v, f


def _validate(vertices: np.ndarray, faces: np.ndarray) -> Tuple[np.ndarray, ...]:
    """Validate; also return the face normals (b - a) x (c - b), (m, 3), mesh frame."""
    import trimesh
    try:
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
    except (TypeError, ValueError) as exc:
        raise MeshError(f'mesh arrays are not numeric: {exc}') from exc
    if v.size == 0 or f.size == 0:
        raise MeshError(f'the mesh is empty ({v.size // 3 if v.ndim else 0} vertices, '
                        f'{f.size // 3 if f.ndim else 0} triangles); expected a closed '
                        'triangle mesh of the object')
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(f'expected vertices (n, 3) and triangles (m, 3), got {v.shape} and '
                        f'{f.shape}')
    if v.shape[0] < 4 or f.shape[0] < 4:
        raise MeshError(f'a closed mesh needs >= 4 vertices and >= 4 triangles, got '
                        f'{v.shape[0]} and {f.shape[0]}')
    bad = ~np.all(np.isfinite(v), axis=1)
    if np.any(bad):
        raise MeshError(f'{int(bad.sum())} vertices have NaN or inf coordinates (first: vertex '
                        f'{int(np.nonzero(bad)[0][0])}); expected finite metres')
    if not np.issubdtype(f.dtype, np.integer):
        raise MeshError(f'triangle indices must be integers, got {f.dtype}')
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise MeshError(f'triangle indices must lie in [0, {v.shape[0] - 1}], got '
                        f'[{f.min()}, {f.max()}]')
    extent = float(np.max(np.ptp(v, axis=0)))
    if extent <= 0.0:
        raise MeshError('all vertices coincide; expected an object of non-zero size')
    centred = v - v.mean(axis=0)
    spread = np.linalg.eigvalsh(centred.T @ centred)      # ascending
    if spread[0] <= 1e-18 * spread[2]:
        raise MeshError('the mesh has zero thickness (all vertices lie in one plane); expected '
                        'a closed solid')
    normals = trimesh.triangles.cross(v[f])
    area = trimesh.triangles.area(crosses=normals)
    degenerate = area <= TOL.degenerate_area * extent ** 2
    if np.any(degenerate):
        raise MeshError(f'{int(degenerate.sum())} of {f.shape[0]} triangles are degenerate '
                        f'(zero area; first: triangle {int(np.nonzero(degenerate)[0][0])})')
    return v, f, normals


def _min_area_rectangle(points: np.ndarray) -> Tuple[float, np.ndarray]:
    """
    Return (area, unit axis (2,)) of the smallest rectangle around 2-D points (calipers).

    trimesh.bounds.oriented_bounds_2D finds the same rectangle but its axis sign differs (qhull
    simplex order, x/y swap): a symmetric object's frame, so the FEM truth's mesh, would flip.
    """
    from scipy.spatial import ConvexHull
    hull = points[ConvexHull(points).vertices]
    edges = np.roll(hull, -1, axis=0) - hull
    angles = np.arctan2(edges[:, 1], edges[:, 0])
    c, s = np.cos(angles), np.sin(angles)
    px = hull[None, :, 0] * c[:, None] + hull[None, :, 1] * s[:, None]
    py = -hull[None, :, 0] * s[:, None] + hull[None, :, 1] * c[:, None]
    area = np.ptp(px, axis=1) * np.ptp(py, axis=1)
    best = int(np.argmin(area))
    return float(area[best]), np.array([c[best], s[best]])


def _canonical_frame(v: np.ndarray, f: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (rotation rows l, w, t; box centre; extents sorted l >= w >= t) of the mesh.

    The minimum-volume box with one face on a face of the convex hull (O'Rourke's bound for
    hull-face boxes), from scipy's hull directly. trimesh.bounds.oriented_bounds (5.2.4) does
    not serve: it ranks the faces by a rectangle around one end of each silhouette edge, which
    misses hull vertices: on a noisy 217k-face scan it picked a box 0.04 % over the minimum.
    """
    from scipy.spatial import ConvexHull
    try:
        hull = ConvexHull(v)
    except Exception as exc:  # qhull on flat or degenerate input
        raise MeshError(f'cannot find the object axes (flat or degenerate mesh: {exc})') from exc
    points = v[hull.vertices]
    normals = hull.equations[:, :3]
    normals = normals * np.where(normals[:, [0]] < 0, -1.0, 1.0)
    candidates = normals[np.unique(np.round(normals, 6), axis=0, return_index=True)[1]]
    best = (np.inf, None)
    for n in candidates:
        n = n / np.linalg.norm(n)
        helper = np.eye(3)[int(np.argmin(np.abs(n)))]
        e1 = np.cross(n, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        flat = np.stack([points @ e1, points @ e2], axis=1)
        area, axis = _min_area_rectangle(flat)
        volume = area * float(np.ptp(points @ n))
        if volume < best[0] * (1.0 - 1e-9):
            a1 = axis[0] * e1 + axis[1] * e2
            best = (volume, np.stack([a1, np.cross(n, a1), n]))
    axes = best[1]
    local = points @ axes.T
    mid = (local.min(axis=0) + local.max(axis=0)) / 2.0
    extents = np.ptp(local, axis=0)
    order = np.argsort(-extents, kind='stable')
    rotation = axes[order].copy()
    rotation[1] = np.cross(rotation[2], rotation[0])   # proper rotation (det +1)
    return rotation, axes.T @ mid, extents[order]


def _volume_centroid(v: np.ndarray, f: np.ndarray,
                     normals: np.ndarray) -> Tuple[float, np.ndarray]:
    """
    Return (signed volume, volume centroid) from the faces' cross products.

    trimesh.triangles.mass_properties gives the same but always integrates the inertia too: 3x
    slower (27 vs 9 ms on 54k faces), model_mesh about +30 % CPU on such a mesh (measured).
    """
    tri = v[f]
    vol6 = np.einsum('ij,ij->i', tri[:, 0], normals)    # a . (b - a) x (c - b) = a . b x c
    volume = vol6.sum() / 6.0
    centroid = (vol6[:, None] * tri.sum(axis=1)).sum(axis=0) / (24.0 * volume) \
        if volume != 0.0 else np.zeros(3)
    return float(volume), centroid


def slice_sections(v: np.ndarray, f: np.ndarray, stations: np.ndarray,
                   normals: np.ndarray = None) -> dict:
    """
    Cut the mesh (already in the object frame, x = length) by planes x = stations.

    trimesh does not serve: ``intersections.mesh_multiplane`` loops over the planes in Python
    (measured ~150x slower on the catalogue meshes, 4x on 54k faces) and gives unoriented
    segments; ``Path2D.area`` and ``path.polygons.second_moments`` need shapely (not in the lock).

    :returns: dict of (k,) arrays over the stations: area, first moments sy, sz, second moment
        izz = int z^2 dA, extents ymin, ymax, zmin, zmax; and the bottom segments
        (station index, y1, z1, y2, z2) of faces whose normal points down.
    """
    tri = v[f]
    lx = tri[:, :, 0]
    lo = np.searchsorted(stations, lx.min(axis=1), side='right')
    hi = np.searchsorted(stations, lx.max(axis=1), side='right')   # min < station <= max
    counts = np.maximum(hi - lo, 0)
    face = np.repeat(np.arange(f.shape[0]), counts)
    start = np.repeat(lo, counts)
    offset = np.arange(face.size) - np.repeat(np.cumsum(counts) - counts, counts)
    station = start + offset
    p = tri[face]                                       # (P, 3, 3)
    d = p[:, :, 0] - stations[station][:, None]         # signed distance to the plane
    neg = d < 0.0                                       # a vertex on the plane counts as > 0
    a_idx = np.array([0, 1, 2])
    b_idx = np.array([1, 2, 0])
    crossing = neg[:, a_idx] != neg[:, b_idx]           # exactly two edges per pair
    rows, edges = np.nonzero(crossing)
    edges = edges.reshape(-1, 2)
    rows = rows.reshape(-1, 2)[:, 0]
    da, db = d[rows[:, None], a_idx[edges]], d[rows[:, None], b_idx[edges]]
    pa, pb = p[rows[:, None], a_idx[edges]], p[rows[:, None], b_idx[edges]]
    pts = pa + (pb - pa) * (da / (da - db))[:, :, None]  # (P, 2, 3)
    if normals is None:
        import trimesh
        normals = trimesh.triangles.cross(v[f])
    normal = normals[face]
    y1, z1, y2, z2 = pts[:, 0, 1], pts[:, 0, 2], pts[:, 1, 1], pts[:, 1, 2]
    swap = (y2 - y1) * (-normal[:, 2]) + (z2 - z1) * normal[:, 1] < 0.0
    y1, y2 = np.where(swap, y2, y1), np.where(swap, y1, y2)
    z1, z2 = np.where(swap, z2, z1), np.where(swap, z1, z2)
    c = y1 * z2 - y2 * z1
    k = stations.size
    out = {
        'area': np.bincount(station, 0.5 * c, k),
        'sy': np.bincount(station, (y1 + y2) * c / 6.0, k),
        'sz': np.bincount(station, (z1 + z2) * c / 6.0, k),
        'izz': np.bincount(station, (z1 * z1 + z1 * z2 + z2 * z2) * c / 12.0, k),
    }
    for name, values, fn, init in (('ymin', np.minimum(y1, y2), np.minimum, np.inf),
                                   ('ymax', np.maximum(y1, y2), np.maximum, -np.inf),
                                   ('zmin', np.minimum(z1, z2), np.minimum, np.inf),
                                   ('zmax', np.maximum(z1, z2), np.maximum, -np.inf)):
        arr = np.full(k, init)
        fn.at(arr, station, values)
        out[name] = arr
    unit = normal / np.linalg.norm(normal, axis=1, keepdims=True)
    down = unit[:, 2] < -0.5
    out['bottom'] = (station[down], y1[down], z1[down], y2[down], z2[down])
    return out


def analyse_mesh(vertices: np.ndarray, faces: np.ndarray, grasp_depth: float,
                 n_sections: int = 41, n_across: int = 9,
                 bounds: Optional[SizeBounds] = None, grasp_end: str = 'heavier',
                 grasp_point: Optional[np.ndarray] = None) -> ObjectGeometry:
    """
    Return the object's geometry in frame gripper.

    :param vertices: (n, 3) float, [m], any rigid frame.
    :param faces: (m, 3) int, triangles (either winding; inverted meshes are flipped).
    :param grasp_depth: [m] length held between the jaws, from the grasped end.
    :param n_sections: cross-sections along the free length (>= 4).
    :param n_across: bottom-surface samples across the width per section (>= 2).
    :param bounds: refuse a length outside these (None: any length).
    :param grasp_end: which end the jaws hold (:data:`GRASP_ENDS`; '' = heavier).
    :param grasp_point: (3,) [m], mesh frame: with ``grasp_end='point'``, the held end is the
        one nearer this point.
    :raises MeshError: invalid mesh, zero thickness, or a section with no material.
    :raises SizeError: the length lies outside ``bounds`` (the message names a likely unit).
    :raises NotAStrip: the part fills less than ``bounds.min_fill`` of its bounding box.
    :raises GraspError: grasp_depth < 0 or >= the length; an unknown ``grasp_end``, a
        ``point`` without a finite point, or an end the mesh axes cannot tell apart.
    """
    grasp_end = grasp_end or 'heavier'
    if grasp_end not in GRASP_ENDS:
        raise GraspError(f'grasp_end must be one of {", ".join(GRASP_ENDS)}, got {grasp_end!r}')
    v, f, normals = _validate(vertices, faces)
    rotation, centre, extents = _canonical_frame(v, f)
    length = float(extents[0])
    if bounds is not None:
        check_size(length, bounds)
    if extents[2] <= 1e-6 * length:
        raise MeshError(f'the mesh has zero thickness ({extents[2]:.3g} m across a '
                        f'{length:.3g} m object); expected a closed solid')
    volume, centroid = _volume_centroid(v - centre, f, normals)
    if abs(volume) <= 1e-9 * float(np.prod(extents)):
        raise MeshError('the mesh encloses no volume (open or flat surface); expected a '
                        'closed solid')
    if bounds is not None and abs(volume) < bounds.min_fill * float(np.prod(extents)):
        raise NotAStrip(f'the part fills {100 * abs(volume) / float(np.prod(extents)):.0f} % of '
                        f'its bounding box ({1e3 * extents[0]:.1f} x {1e3 * extents[1]:.1f} x '
                        f'{1e3 * extents[2]:.1f} mm); expected a strip-like part filling at '
                        f'least {100 * bounds.min_fill:.0f} % (an L-shaped, branched or bent part '
                        'is not a cantilever the beam models describe)')
    if volume < 0.0:                                     # inward normals: flip the winding
        f = f[:, ::-1]
        normals = -normals
    centroid = rotation @ centroid
    tol = 1e-9 * length
    if _flip_x(rotation[0], centroid[0], tol, grasp_end, grasp_point, centre):
        rotation[0] *= -1.0
    if centroid[2] > tol:
        rotation[2] *= -1.0
    rotation[1] = np.cross(rotation[2], rotation[0])
    local = (v - centre) @ rotation.T
    grasp_depth = float(grasp_depth)
    if not np.isfinite(grasp_depth) or grasp_depth < 0.0 or grasp_depth >= length:
        raise GraspError(f'grasp_depth must be in [0, length = {length:.6g} m), got '
                         f'{grasp_depth:.6g} m')
    x_min = float(local[:, 0].min())
    x_max = float(local[:, 0].max())
    clamp = x_min + grasp_depth
    free_length = x_max - clamp
    s = np.linspace(0.0, free_length, max(int(n_sections), 4))
    inset = TOL.slice_inset * length
    stations = np.clip(clamp + s, x_min + inset, x_max - inset)
    cut = slice_sections(local, f, stations, normals @ rotation.T)
    area = cut['area']
    if np.any(area <= 0.0):
        bad = int(np.nonzero(area <= 0.0)[0][0])
        raise MeshError(f'the cross-section at s = {s[bad]:.4g} m has no material (area '
                        f'{area[bad]:.3g} m^2); expected a closed solid along the whole length')
    zc = cut['sz'] / area
    inertia = cut['izz'] - area * zc ** 2
    if np.any(inertia <= 0.0):
        raise MeshError('a cross-section has zero second moment of area (zero thickness)')
    yc0 = float(cut['sy'][0] / area[0])
    zc0 = float(zc[0])
    width = float(cut['ymax'][0] - cut['ymin'][0])
    thickness = float(cut['zmax'][0] - cut['zmin'][0])
    section = Section(s=s, area=area, inertia=inertia, width=width, thickness=thickness)
    origin_local = np.array([clamp, yc0, zc0])
    origin = centre + rotation.T @ origin_local
    points, u, vv = _bottom_samples(cut, s, stations - clamp, yc0, zc0, max(int(n_across), 2))
    return ObjectGeometry(length=length, width=width, thickness=thickness,
                          grasp_depth=grasp_depth, free_length=free_length,
                          slenderness=section.slenderness, section=section, rotation=rotation,
                          origin=origin, bottom_points=points, bottom_u=u, bottom_v=vv,
                          grasp_end=grasp_end)


def _flip_x(axis: np.ndarray, centroid_x: float, tol: float, grasp_end: str,
            grasp_point: Optional[np.ndarray], centre: np.ndarray) -> bool:
    """Return whether the length axis must flip so that x runs from the held end to the tip."""
    if grasp_end == 'heavier':
        return centroid_x > tol
    if grasp_end == 'point':
        point = np.asarray(grasp_point if grasp_point is not None else [np.nan] * 3,
                           dtype=np.float64).reshape(-1)
        if point.size != 3 or not np.all(np.isfinite(point)):
            raise GraspError(f'grasp_end point needs a finite grasp_point (x, y, z) [m] in the '
                             f'mesh frame, got {grasp_point!r}')
        along = float((point - centre) @ axis)
        if abs(along) <= tol:
            raise GraspError('grasp_point lies at mid-length: it does not say which end is held')
        return along > 0.0
    along = float(axis[0])  # the length axis' component along the mesh frame's x
    if abs(along) < 0.1:
        off = float(np.degrees(np.arccos(min(abs(along), 1.0))))
        raise GraspError(f"grasp_end {grasp_end} needs the object lying along the mesh frame's "
                         f'x, but its length axis is {off:.0f} deg off it; use grasp_end point '
                         'with a grasp_point')
    return along < 0.0 if grasp_end == 'min_x' else along > 0.0


def _bottom_samples(cut: dict, s: np.ndarray, x: np.ndarray, yc0: float, zc0: float,
                    n_across: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample the downward-facing boundary on a (section, across) grid; gaps are dropped."""
    station, y1, z1, y2, z2 = cut['bottom']
    k = s.size
    v = np.linspace(0.0, 1.0, n_across)
    y_grid = cut['ymin'][:, None] + v[None, :] * (cut['ymax'] - cut['ymin'])[:, None]
    z = np.full((k, n_across), np.inf)
    ya, yb = np.minimum(y1, y2), np.maximum(y1, y2)
    yg = y_grid[station]                                 # (B, n_across)
    tol = 1e-9 * (cut['ymax'] - cut['ymin'])[station][:, None]
    frac = (yg - y1[:, None]) / np.where(np.abs(y2 - y1) > 0.0, y2 - y1, 1.0)[:, None]
    inside = (yg >= ya[:, None] - tol) & (yg <= yb[:, None] + tol)
    zg = z1[:, None] + np.clip(frac, 0.0, 1.0) * (z2 - z1)[:, None]
    rows, cols = np.nonzero(inside)
    np.minimum.at(z, (station[rows], cols), zg[rows, cols])
    ok = np.isfinite(z)
    kk, jj = np.nonzero(ok)
    points = np.stack([x[kk], y_grid[kk, jj] - yc0, z[kk, jj] - zc0], axis=1)
    return points, s[kk] / s[-1], v[jj]
