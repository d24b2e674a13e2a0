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

What trimesh does not serve, or not fast enough, stays here, the reason in each docstring:
the face cross products and areas (:func:`_face_cross`, :func:`_checked`: trimesh's
formulas, their bits, faster), the oriented box (:func:`_canonical_frame` from the
:func:`_hull_candidates`, :func:`_min_area_rectangle`), the volume integral
(:func:`_volume_centroid`), the slicer with the section moments (:func:`slice_sections`; one
cut serves the sections and the strip check, :func:`_slice_many`) and the open edges with
the face angles (:func:`_inspect`). A dense (~50k-face) scan is modelled whole, nothing
decimated: every step is one numpy pass over the faces or the cut face-plane pairs
(``benchmarks/bench_dense.py``).
"""

from dataclasses import dataclass
import math
from typing import Callable, Optional, Tuple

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
    max_offset_width : [-], the section centroids may depart from their straight line across
        the part by at most this fraction of the median width, peak to peak (an L's leg, a
        side branch or an in-plane curve moves them; a taper, a notch or a centred hole does
        not; a 60 x 15 mm strip bent to 3 mm of sagitta is refused).
    max_offset_thickness : [-], the same through the thickness, in median thicknesses (a
        notch or a step moves the centroid by half its depth at most; a part bent out of its
        plane by its thickness is refused).
    A part whose section falls into separate pieces near an end (a fork, a branch) is refused
    too; see :func:`_check_strip`.
    """

    min_length: float = 0.005
    max_length: float = 0.5
    min_fill: float = 0.5
    max_offset_width: float = 0.2
    max_offset_thickness: float = 1.0

    def __post_init__(self) -> None:
        if not (0.0 < self.min_length < self.max_length) or not math.isfinite(self.max_length):
            raise ValueError(f'size bounds need 0 < min_length < max_length (finite) [m], got '
                             f'{self.min_length}, {self.max_length}')
        if not 0.0 <= self.min_fill < 1.0:
            raise ValueError(f'min_fill must be in [0, 1), got {self.min_fill}')


class SizeError(MeshError):
    """The object's length lies outside the cell's :class:`SizeBounds` (a unit error, mostly)."""


class NotAStrip(MeshError):
    """The part is not strip-like (too little fill, a centreline not straight, branches)."""


#: How the sections were found (:attr:`ScanQuality.method`): see :func:`analyse_mesh`.
SECTION_METHODS = ('slice', 'slice_closed', 'robust')


@dataclass(frozen=True)
class ScanQuality:
    """
    The verdict on one scan, published with its model (DeformationModel ``scan_*`` fields).

    watertight : bool, no open edge: every edge is shared by two or more triangles (a union
        of closed shells counts)
    open_edges : int, edges used by one triangle only (holes, an unseen underside)
    fill : float, [-], the part's volume over its bounding box's (for a noisy scan the box of
        its robust length and its widest and thickest section)
    section_variation : float, [-], std / mean of the section area along the free length
    noise : float, [m], the estimated vertex noise (sigma; 0 unless the method is robust)
    method : str, one of :data:`SECTION_METHODS`
    on_support : float or None, [-], the fraction of the free length's stations whose bottom
        is the support plane given with the scan (:func:`analyse_mesh`'s ``support``); None
        when no plane was given, 0 when one was given but not used (see ``support_note``)
    support_note : str, why a given plane was not used ('' otherwise)
    """

    watertight: bool
    open_edges: int
    fill: float
    section_variation: float
    noise: float
    method: str
    on_support: Optional[float] = None
    support_note: str = ''

    def summary(self) -> str:
        """Return the one-line verdict: what the scan is and how it was modelled."""
        shell = 'watertight' if self.watertight else f'open ({self.open_edges} open edges)'
        how = {'slice': 'exact slices',
               'slice_closed': 'slices with the open chains closed (unseen underside or holes '
                               'bridged)',
               'robust': f'robust sections (noise ~{1e3 * self.noise:.2f} mm)'}[self.method]
        text = (f'{shell}, fills {100 * self.fill:.0f} % of its box, section area varies '
                f'{100 * self.section_variation:.0f} %: {how}')
        if self.on_support is None:
            return text
        if self.on_support > 0.0:
            return text + f'; bottom on the support plane at {100 * self.on_support:.0f} % of ' \
                'the stations'
        return text + f'; the support plane given was not used: {self.support_note}'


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
    quality : ScanQuality or None, the verdict on the scan and the section method used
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
    quality: Optional[ScanQuality] = None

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
    return _checked(vertices, faces)[:3]


def _checked(vertices: np.ndarray, faces: np.ndarray) -> Tuple[np.ndarray, ...]:
    """
    Return :func:`_validate`'s (v, f, normals) and the normals' lengths (m,) (twice the areas).

    The lengths are ``trimesh.triangles.area``'s sqrt of the summed squares, its bits, from the
    normals' columns (its row sums are slower); the unit normals are normals / lengths.
    """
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
    if not np.isfinite(v).all():
        bad = ~np.all(np.isfinite(v), axis=1)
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
    normals = _face_cross(v, f)
    nx, ny, nz = (np.ascontiguousarray(normals[:, i]) for i in range(3))
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    area = norm / 2.0
    degenerate = area <= TOL.degenerate_area * extent ** 2
    if np.any(degenerate):
        raise MeshError(f'{int(degenerate.sum())} of {f.shape[0]} triangles are degenerate '
                        f'(zero area; first: triangle {int(np.nonzero(degenerate)[0][0])})')
    return v, f, normals, norm


def _referenced(v: np.ndarray, f: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (v, f) without the vertices no triangle uses, the triangles renumbered.

    A mesh whose faces were deleted (a scan's unseen underside, holes) may keep their vertices:
    they are no surface that was seen, so no frame, end or level may count them (and the
    smoothing of the normals would divide by their zero neighbours).
    """
    used = np.zeros(v.shape[0], dtype=bool)
    used[f.reshape(-1)] = True
    if used.all():
        return v, f
    return v[used], (np.cumsum(used) - 1)[f]


def _merged(v: np.ndarray, f: np.ndarray,
            open_mask: np.ndarray) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """
    Return (v, f) with the open edges' vertices of identical coordinates merged, or None.

    A triangle soup (every face its own three vertices, as an STL read without merging gives
    it) or a mesh split at seams is closed where its copies meet: unmerged, every such edge
    counts as open, the verdict says open, and a noisy soup has no neighbours to smooth its
    normals over (it was refused as filling 27 % of its box). Only exact copies are merged
    (an STL repeats a corner's bits); None if there are none.
    """
    ends = np.concatenate([f[open_mask], f[:, [1, 2, 0]][open_mask]])
    cand = np.unique(ends)
    key = np.ascontiguousarray(v[cand]).view(np.dtype((np.void, 24))).reshape(-1)
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    if first.size == cand.size:
        return None
    remap = np.arange(v.shape[0])
    remap[cand] = cand[first][inverse.reshape(-1)]
    return _referenced(v, remap[f])


def _face_cross(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """
    Return (b - a) x (c - b) of every face (m, 3): ``trimesh.triangles.cross(v[f])``, its bits.

    Written here: trimesh's takes the (m, 3, 3) corners and crosses strided edge views, and
    ``v[f]`` is a slow row gather; one ``np.take`` per coordinate and numpy's own cross
    formula on contiguous columns give the same products and differences, 5x faster.
    """
    x, y, z = (np.take(v[:, i], f) for i in range(3))   # (m, 3) each: the corners' coordinate
    ex, ey, ez = (c[:, 1] - c[:, 0] for c in (x, y, z))  # b - a
    gx, gy, gz = (c[:, 2] - c[:, 1] for c in (x, y, z))  # c - b
    out = np.empty((f.shape[0], 3))
    out[:, 0] = ey * gz - ez * gy
    out[:, 1] = ez * gx - ex * gz
    out[:, 2] = ex * gy - ey * gx
    return out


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


def _hull_candidates(v: np.ndarray, f: np.ndarray, unit: np.ndarray,
                     not_two: np.ndarray) -> np.ndarray:
    """
    Return the indices of the vertices that may be corners of the mesh's convex hull.

    Written here (no library has it): a vertex is dropped when every face around it has the
    same unit normal (to 1e-12 per component, the rounding of a flat face's normals) and each
    edge at it is used by exactly two faces: it then lies inside a flat patch of the surface,
    a mean of its neighbours, never a corner. A dense strip keeps only its box edges'
    vertices (992 of 25k): qhull's time goes with its input, most of it points on the facets.
    Unused vertices are kept (the hull is of all vertices, as before).
    """
    n = v.shape[0]
    owner = np.zeros(n, dtype=np.int64)                 # one face at each vertex
    owner[f.reshape(-1)] = np.repeat(np.arange(f.shape[0]), 3)
    ref = np.take(owner, f)                             # (m, 3) that face, per corner
    bent = not_two | not_two[:, [2, 0, 1]]              # corner i's edges: i and i - 1
    for i in range(3):
        u = unit[:, i]
        bent |= np.abs(np.take(u, ref) - u[:, None]) > 1e-12
    keep = np.ones(n, dtype=bool)
    keep[f.reshape(-1)] = False
    keep[f[bent]] = True
    return np.flatnonzero(keep)


def _canonical_frame(v: np.ndarray, f: np.ndarray,
                     candidates: Optional[np.ndarray] = None
                     ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (rotation rows l, w, t; box centre; extents sorted l >= w >= t) of the mesh.

    The minimum-volume box with one face on a face of the convex hull (O'Rourke's bound for
    hull-face boxes), from scipy's hull directly. trimesh.bounds.oriented_bounds (5.2.4) does
    not serve: it ranks the faces by a rectangle around one end of each silhouette edge, which
    misses hull vertices: on a noisy 217k-face scan it picked a box 0.04 % over the minimum.
    ``candidates``: the only vertices that can be hull corners (:func:`_hull_candidates`), the
    hull found from them alone (all the vertices if qhull fails on them).
    """
    from scipy.spatial import ConvexHull
    hull = None
    if candidates is not None and 4 <= candidates.size < v.shape[0]:
        try:
            hull = ConvexHull(v[candidates])
            corners = candidates[hull.vertices]
        except Exception:  # qhull on a degenerate subset: take all the vertices
            hull = None
    if hull is None:
        try:
            hull = ConvexHull(v)
        except Exception as exc:  # qhull on flat or degenerate input
            raise MeshError(f'cannot find the object axes (flat or degenerate mesh: {exc})') \
                from exc
        corners = hull.vertices
    points = v[corners]
    normals = hull.equations[:, :3]
    normals = normals * np.where(normals[:, [0]] < 0, -1.0, 1.0)
    planes = normals[np.unique(np.round(normals, 6), axis=0, return_index=True)[1]]
    best = (np.inf, None)
    for n in planes:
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
    tri = np.take(v, f, axis=0)                         # v[f], 4x faster
    vol6 = np.einsum('ij,ij->i', tri[:, 0], normals)    # a . (b - a) x (c - b) = a . b x c
    volume = vol6.sum() / 6.0
    corners = tri[:, 0] + tri[:, 1] + tri[:, 2]          # tri.sum(axis=1), its bits, faster
    centroid = (vol6[:, None] * corners).sum(axis=0) / (24.0 * volume) \
        if volume != 0.0 else np.zeros(3)
    return float(volume), centroid


#: A face's two edges the plane crosses, by which of its vertices lie below it (bit i: vertex
#: i; 0 and 7 never occur): the edges at the vertex alone on its side, in ascending order.
_CROSSING_EDGES = np.array([[0, 1], [0, 2], [0, 1], [1, 2], [1, 2], [0, 1], [0, 2], [0, 1]])


def slice_sections(v: np.ndarray, f: np.ndarray, stations: np.ndarray,
                   normals: np.ndarray = None, open_edges: np.ndarray = None,
                   extents: bool = True) -> dict:
    """
    Cut the mesh (already in the object frame, x = length) by planes x = stations.

    With ``open_edges`` ((m, 3) bool: edge i of a face, from its vertex i to i + 1, is used by
    no other face), an open mesh's section chains are closed: each chain end (where the plane
    crosses an open edge) is joined by a straight segment to the nearest chain start
    (scipy's ``linear_sum_assignment``). For a scan from above, whose underside was never seen,
    that segment is the chord between the walls' lower rims, on the support plane; across a
    small hole it bridges the gap. On a closed mesh nothing changes.

    trimesh does not serve: ``intersections.mesh_multiplane`` loops over the planes in Python
    (measured ~150x slower on the catalogue meshes, 4x on 54k faces) and gives unoriented
    segments; ``Path2D.area`` and ``path.polygons.second_moments`` need shapely (not in the lock).

    :returns: dict of (k,) arrays over the stations: area, first moments sy, sz, second moment
        izz = int z^2 dA, extents ymin, ymax, zmin, zmax; and the bottom segments
        (station index, y1, z1, y2, z2) of faces whose normal points down; with
        ``extents=False`` only the moments, ``open_ends`` and ``segments`` (less work: the
        profile, the robust bands and the strip check need no more).
    """
    x, y, z = (np.ascontiguousarray(v[:, i]) for i in range(3))
    # stations at or below each vertex: monotone in x, so a face's extremes are its vertices'
    # (one search over the vertices, not two over the faces)
    i0, i1, i2 = np.take(np.searchsorted(stations, x, side='right'), f.T)
    lo = np.minimum(np.minimum(i0, i1), i2)             # (an axis-1 min over 3 is slow)
    hi = np.maximum(np.maximum(i0, i1), i2)
    # a face is cut by the stations with min < station <= max
    counts = np.maximum(hi - lo, 0)
    face = np.repeat(np.arange(f.shape[0]), counts)
    start = np.repeat(lo, counts)
    offset = np.arange(face.size) - np.repeat(np.cumsum(counts) - counts, counts)
    station = start + offset
    # every gather below is np.take on flat indices: the same values as fancy indexing and
    # take_along_axis, 2-4x faster (a noisy scan's bands cut ~0.4 M face-plane pairs)
    fv = np.take(f, face, axis=0)                       # (P, 3) vertices of the cut faces
    d = np.take(x, fv) - np.take(stations, station)[:, None]  # signed distance to the plane
    neg = d < 0.0                                       # a vertex on the plane counts as > 0
    # the two crossing edges (from their vertex pattern; edge i runs from vertex i to i + 1)
    code = neg[:, 0] + 2 * neg[:, 1].astype(np.intp) + 4 * neg[:, 2]
    edges = np.take(_CROSSING_EDGES, code, axis=0)      # (P, 2) edge indices, ascending
    row = 3 * np.arange(face.size)[:, None]
    at_a, at_b = row + edges, row + (edges + 1) % 3     # flat (P, 3) index of each end
    da, db = np.take(d, at_a), np.take(d, at_b)
    va, vb = np.take(fv, at_a), np.take(fv, at_b)
    t = da / (da - db)
    py, pz = (ca + (cb - ca) * t for ca, cb in
              ((np.take(c, va), np.take(c, vb)) for c in (y, z)))  # (P, 2) the segments' ends
    if normals is None:
        normals = _face_cross(v, f)
    y1, z1, y2, z2 = py[:, 0], pz[:, 0], py[:, 1], pz[:, 1]
    swap = ((y2 - y1) * (-np.take(normals[:, 2], face))
            + (z2 - z1) * np.take(normals[:, 1], face) < 0.0)
    y1, y2 = np.where(swap, y2, y1), np.where(swap, y1, y2)
    z1, z2 = np.where(swap, z2, z1), np.where(swap, z1, z2)
    normal = np.take(normals, face, axis=0) if extents else None
    k = stations.size
    out_open = np.zeros(k, dtype=np.int64)
    if open_edges is not None:
        flags = np.take(open_edges, 3 * face[:, None] + edges)  # (P, 2): end on an open edge
        f1 = np.where(swap, flags[:, 1], flags[:, 0])
        f2 = np.where(swap, flags[:, 0], flags[:, 1])
        out_open = np.bincount(station, f1.astype(np.int64) + f2, k)
        closing = _closing_segments(station, y1, z1, y2, z2, f1, f2)
        if closing[0].size:
            station = np.concatenate([station, closing[0]])
            pairs = zip((y1, z1, y2, z2), closing[1:])
            y1, z1, y2, z2 = (np.concatenate([a, b]) for a, b in pairs)
            d = np.stack([closing[4] - closing[2], -(closing[3] - closing[1])], axis=1)
            extra = np.zeros((d.shape[0], 3))
            extra[:, 1:] = d                                # outward normal (dz, -dy)
            normal = np.concatenate([normal, extra]) if extents else None
    c = y1 * z2 - y2 * z1
    out = {
        'area': np.bincount(station, 0.5 * c, k),
        'sy': np.bincount(station, (y1 + y2) * c / 6.0, k),
        'sz': np.bincount(station, (z1 + z2) * c / 6.0, k),
        'izz': np.bincount(station, (z1 * z1 + z1 * z2 + z2 * z2) * c / 12.0, k),
    }
    out['open_ends'] = out_open
    out['segments'] = (station, y1, z1, y2, z2)
    if not extents:
        return out
    for name, values, fn, init in (('ymin', np.minimum(y1, y2), np.minimum, np.inf),
                                   ('ymax', np.maximum(y1, y2), np.maximum, -np.inf),
                                   ('zmin', np.minimum(z1, z2), np.minimum, np.inf),
                                   ('zmax', np.maximum(z1, z2), np.maximum, -np.inf)):
        arr = np.full(k, init)
        fn.at(arr, station, values)
        out[name] = arr
    nx, ny, nz = normal[:, 0], normal[:, 1], normal[:, 2]
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)         # np.linalg.norm's bits, no row sums
    down = nz / np.where(norm > 0.0, norm, 1.0) < -0.5
    out['bottom'] = (station[down], y1[down], z1[down], y2[down], z2[down])
    return out


def _slice_many(v: np.ndarray, f: np.ndarray, station_sets, normals: np.ndarray,
                open_edges: Optional[np.ndarray], extents: bool = True) -> list:
    """
    Return one :func:`slice_sections` dict per array of stations, from a single cut.

    Each dict is what ``slice_sections`` returns for that array alone, to the bit: a station's
    segments come in the same order (by face, its closing segments last) whatever other
    stations are cut with it, and every sum is per station. The per-face pass (the faces'
    extent along x, where they meet the stations) dominates a dense mesh's slicing and is done
    once (the sections and the strip check cut the same mesh).
    """
    sizes = [int(np.size(s)) for s in station_sets]
    joined = np.concatenate([np.asarray(s, dtype=np.float64).reshape(-1) for s in station_sets])
    order = np.argsort(joined, kind='stable')
    cut = slice_sections(v, f, joined[order], normals, open_edges, extents)
    position = np.empty_like(order)
    position[order] = np.arange(order.size)             # each given station's sorted index
    out, done = [], 0
    for size in sizes:
        pos = position[done:done + size]
        done += size
        part = {key: value[pos] for key, value in cut.items()
                if key not in ('segments', 'bottom')}
        renumber = np.full(order.size, -1, dtype=np.int64)
        renumber[pos] = np.arange(size)
        for key in ('segments', 'bottom'):
            if key in cut:
                station, *rest = cut[key]
                new = renumber[station]
                keep = new >= 0
                part[key] = (new[keep],) + tuple(r[keep] for r in rest)
        out.append(part)
    return out


def _closing_segments(station: np.ndarray, y1: np.ndarray, z1: np.ndarray, y2: np.ndarray,
                      z2: np.ndarray, f1: np.ndarray, f2: np.ndarray) -> Tuple[np.ndarray, ...]:
    """
    Return (station, y1, z1, y2, z2) of segments from each open chain end to a chain start.

    A chain starts at a segment's first point lying on an open edge (``f1``) and ends at a
    last point on one (``f2``); per station the ends are matched to the starts at the least
    total distance (scipy's ``linear_sum_assignment``), the segment runs end -> start so that
    the closed contour keeps the orientation of the rest.
    """
    from scipy.optimize import linear_sum_assignment
    parts = []
    for k in np.unique(station[f1 | f2]):
        ends = np.nonzero((station == k) & f2)[0]
        starts = np.nonzero((station == k) & f1)[0]
        if not ends.size or not starts.size:
            continue
        pe = np.stack([y2[ends], z2[ends]], axis=1)
        ps = np.stack([y1[starts], z1[starts]], axis=1)
        cost = np.linalg.norm(pe[:, None, :] - ps[None, :, :], axis=2)
        ie, js = linear_sum_assignment(cost)
        parts.append(np.stack([np.full(ie.size, k, dtype=np.float64), pe[ie, 0], pe[ie, 1],
                               ps[js, 0], ps[js, 1]], axis=1))
    if not parts:
        empty = np.zeros(0)
        return np.zeros(0, dtype=np.int64), empty, empty, empty, empty
    rows = np.concatenate(parts)
    return (rows[:, 0].astype(np.int64), rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4])


def analyse_mesh(vertices: np.ndarray, faces: np.ndarray, grasp_depth: float,
                 n_sections: int = 41, n_across: int = 9,
                 bounds: Optional[SizeBounds] = None, grasp_end: str = 'heavier',
                 grasp_point: Optional[np.ndarray] = None,
                 support: Optional[Tuple[np.ndarray, np.ndarray]] = None) -> ObjectGeometry:
    """
    Return the object's geometry in frame gripper, with the scan's :class:`ScanQuality`.

    The sections come from one of :data:`SECTION_METHODS`, chosen from the mesh: ``slice``
    (closed and smooth: exact, as it always was), ``slice_closed`` (open and smooth, e.g. a
    scan from above without its underside, or with small holes: the section chains closed by
    straight segments, see :func:`slice_sections`) or ``robust`` (a noisy scan: its frame
    along its faces' normals, its ends from its end faces' vertices, the thickness from the
    faces' pieces, the width from the outer walls', one solid width for load and stiffness;
    see :func:`_face_aligned`, :func:`_end_faces`, :func:`_robust_sections`).

    :param vertices: (n, 3) float, [m], any rigid frame.
    :param faces: (m, 3) int, triangles (either winding; inverted meshes are flipped).
    :param grasp_depth: [m] length held between the jaws, from the grasped end.
    :param n_sections: cross-sections along the free length (>= 4).
    :param n_across: bottom-surface samples across the width per section (>= 2).
    :param bounds: refuse a length outside these, and a part that is no strip (None: any).
    :param grasp_end: which end the jaws hold (:data:`GRASP_ENDS`; '' = heavier).
    :param grasp_point: (3,) [m], mesh frame: with ``grasp_end='point'``, the held end is the
        one nearer this point.
    :param support: (point (3,) [m], normal (3,)), mesh frame: the plane the object lies on
        (a conveyor the scanner knows), its normal pointing into the object; None: not known.
        A noisy scan's bottom is taken from it where the scan's own bottom agrees with it
        (:func:`_robust_sections`); the verdict says where (:attr:`ScanQuality.on_support`).
    :raises ValueError: a support plane that is not finite or has a zero normal.
    :raises MeshError: invalid mesh, zero thickness, or a section with no material.
    :raises SizeError: the length lies outside ``bounds`` (the message names a likely unit).
    :raises NotAStrip: the part fills less than ``bounds.min_fill`` of its bounding box, its
        centreline is not straight, or it branches (see :class:`SizeBounds`).
    :raises GraspError: grasp_depth < 0 or >= the length; an unknown ``grasp_end``, a
        ``point`` without a finite point, or an end the mesh axes cannot tell apart.
    """
    grasp_end = grasp_end or 'heavier'
    if grasp_end not in GRASP_ENDS:
        raise GraspError(f'grasp_end must be one of {", ".join(GRASP_ENDS)}, got {grasp_end!r}')
    plane = None if support is None else _support_plane(support)
    v, f, normals, norm = _checked(vertices, faces)
    v, f = _referenced(v, f)
    unit = normals / norm[:, None]
    open_mask, angle, not_two = _edges(v, f, normals, unit)
    if open_mask.any():     # a triangle soup, or an OBJ's seams: copies of one vertex?
        merged = _merged(v, f, open_mask)
        if merged is not None:
            v, f = merged
            open_mask, angle, not_two = _edges(v, f, normals, unit)
    n_open = int(open_mask.sum())
    rough = f.shape[0] >= TOL.rough_min_faces and angle > TOL.rough_angle
    method = 'robust' if rough else ('slice' if n_open == 0 else 'slice_closed')
    if rough:
        smoothed, neighbours = _smoothed_normals(v, f)
        rotation, centre, extents = _robust_frame(v)
        rotation = _face_aligned(rotation, smoothed)
    else:
        corners = _hull_candidates(v, f, unit, not_two)
        rotation, centre, extents = _canonical_frame(v, f, corners)
    length = float(extents[0])
    if bounds is not None:
        check_size(length, bounds)
    if extents[2] <= 1e-6 * length:
        raise MeshError(f'the mesh has zero thickness ({extents[2]:.3g} m across a '
                        f'{length:.3g} m object); expected a closed solid')
    x_ends = (0.0, 0.0)                                  # the exact path's: after the flip
    if method != 'slice':
        local = (v - centre) @ rotation.T
        x_ends = (float(local[:, 0].min()), float(local[:, 0].max()))
    noise = 0.0
    if method == 'slice':
        volume, centroid = _volume_centroid(v - centre, f, normals)
        if abs(volume) <= 1e-9 * float(np.prod(extents)):
            raise MeshError('the mesh encloses no volume (open or flat surface); expected a '
                            'closed solid')
        centroid = rotation @ centroid
        box = float(np.prod(extents))
    else:
        profile = _profile(local, f, normals @ rotation.T, open_mask, x_ends)
        volume = profile['volume']
        if abs(volume) <= 1e-9 * float(np.prod(extents)):
            raise MeshError('the mesh encloses no volume, even with its open section chains '
                            'closed (a bare surface?); expected a solid, or a scan from above '
                            'whose walls reach the support')
        if rough:
            noise = _noise_estimate(local, f, smoothed @ rotation[2])
            x_ends = _end_faces(local[:, 0], smoothed @ rotation[0],
                                _half_area_ends(profile, 3.0 * noise), noise)
            length = x_ends[1] - x_ends[0]
        centroid = (_moments(profile, x_ends)[1] if rough else profile['centroid']) - \
            np.array([0.5 * sum(x_ends), 0.0, 0.0])
        if rough:  # mid-thickness from robust quantiles (the PCA centre is the vertex mean)
            centroid[2] -= 0.5 * float(np.sum(np.quantile(local[:, 2], [0.01, 0.99])))
        box = length * float(extents[1] * extents[2])
    if bounds is not None and not rough and abs(volume) < bounds.min_fill * box:
        raise _not_filled(abs(volume) / box, length, extents, bounds)
    if volume < 0.0:                                     # inward normals: flip the winding
        f = f[:, ::-1]
        normals = -normals
        open_mask = open_mask[:, [1, 0, 2]]
    tol = 1e-9 * length
    # the heavier end: a clean mesh's volume centroid; a noisy scan's halves (_heavier_half)
    heavier = _heavier_half(profile, x_ends) if rough else centroid[0]
    if _flip_x(rotation[0], heavier, tol, grasp_end, grasp_point, centre):
        rotation[0] *= -1.0
        x_ends = (-x_ends[1], -x_ends[0])
    # up: a noisy scan seen from one side faces up (the principal axes' sign is arbitrary and
    # its closed-chain centroid lies mid-thickness, on the noise's side); else the centroid's
    facing = 0.5 * float(normals.sum(axis=0) @ rotation[2])   # [m^2]: 0 over a closed surface
    if rough and n_open and abs(facing) > TOL.one_sided_facing * length * float(extents[1]):
        if facing < 0.0:
            rotation[2] *= -1.0
    elif centroid[2] > tol:
        rotation[2] *= -1.0
    rotation[1] = np.cross(rotation[2], rotation[0])
    local = (v - centre) @ rotation.T
    normals_local = normals @ rotation.T
    grasp_depth = float(grasp_depth)
    if not np.isfinite(grasp_depth) or grasp_depth < 0.0 or grasp_depth >= length:
        raise GraspError(f'grasp_depth must be in [0, length = {length:.6g} m), got '
                         f'{grasp_depth:.6g} m')
    if not rough:
        x_ends = (float(local[:, 0].min()), float(local[:, 0].max()))
    x_min, x_max = x_ends
    clamp = x_min + grasp_depth
    free_length = x_max - clamp
    s = np.linspace(0.0, free_length, max(int(n_sections), 4))
    on_support, support_note = (None, '') if plane is None else \
        (0.0, "only a noisy scan's bottom is taken from it (this one is sliced as given)")
    if rough:
        local_plane = None if plane is None else (rotation @ (plane[0] - centre),
                                                  rotation @ plane[1])
        sec = _robust_sections(local, f, normals_local, open_mask, clamp + s, x_ends, noise,
                               smoothed @ rotation.T, neighbours,
                               _strip_stations(x_ends) if bounds is not None else None,
                               support=local_plane)
        cuts = [None, sec.pop('strip_cut')]
        if plane is not None:
            on_support, support_note = sec.pop('on_support'), sec.pop('support_note')
    else:
        inset = TOL.slice_inset * length
        stations = np.clip(clamp + s, x_min + inset, x_max - inset)
        sets = [stations] + ([_strip_stations(x_ends)] if bounds is not None else [])
        cuts = _slice_many(local, f, sets, normals_local, open_mask if n_open else None)
        cut = cuts[0]
        sec = _sliced_sections(cut, s)
    area, inertia = sec['area'], sec['inertia']
    # the real extents travel with the model where every section has them (> 0)
    known = all(np.all(np.isfinite(sec[k]) & (sec[k] > 0.0)) for k in ('width', 'thickness'))
    section = Section(s=s, area=area, inertia=inertia, width=float(sec['width'][0]),
                      thickness=float(sec['thickness'][0]),
                      widths=sec['width'] if known else None,
                      thicknesses=sec['thickness'] if known else None)
    yc0, zc0 = float(sec['yc'][0]), float(sec['zc'][0])
    origin_local = np.array([clamp, yc0, zc0])
    origin = centre + rotation.T @ origin_local
    n_across = max(int(n_across), 2)
    if rough:
        points, u, vv = _flat_bottom(sec, s, yc0, zc0, n_across)
    else:
        points, u, vv = _bottom_samples(cut, s, stations - clamp, yc0, zc0, n_across)
    fill = abs(volume) / box
    if rough:  # the robust box: the length between the ends, the widest and thickest section
        from scipy.ndimage import median_filter  # one noisy band does not make the box
        wide = float(np.max(median_filter(sec['width'], size=3, mode='nearest')))
        thick = float(np.max(median_filter(sec['thickness'], size=3, mode='nearest')))
        fill = abs(volume) / (length * wide * thick)
        if bounds is not None and fill < bounds.min_fill:
            raise _not_filled(fill, length, (length, wide, thick), bounds)
    if bounds is not None:
        _check_strip(local, f, normals_local, open_mask if n_open else None, x_ends, sec,
                     bounds, smooth=not rough, cut=cuts[1])
    quality = ScanQuality(watertight=n_open == 0, open_edges=n_open, fill=float(min(fill, 1.0)),
                          section_variation=float(np.std(area) / np.mean(area)),
                          noise=float(noise), method=method, on_support=on_support,
                          support_note=support_note)
    return ObjectGeometry(length=length, width=section.width, thickness=section.thickness,
                          grasp_depth=grasp_depth, free_length=free_length,
                          slenderness=section.slenderness, section=section, rotation=rotation,
                          origin=origin, bottom_points=points, bottom_u=u, bottom_v=vv,
                          grasp_end=grasp_end, quality=quality)


def _support_plane(support) -> Tuple[np.ndarray, np.ndarray]:
    """Return a support plane (point, normal) as arrays, the normal unit; raise ValueError."""
    try:
        point, normal = (np.asarray(support[k], dtype=np.float64).reshape(3) for k in (0, 1))
    except (TypeError, ValueError, IndexError):
        raise ValueError(f'support must be (point (3,), normal (3,)) [m], got {support!r}')
    length = float(np.linalg.norm(normal))
    if not (np.all(np.isfinite(point)) and math.isfinite(length) and length > 0.0):
        raise ValueError(f'the support plane needs a finite point and a finite non-zero normal '
                         f'(pointing into the object), got point {point.tolist()}, normal '
                         f'{normal.tolist()}')
    return point, normal / length


def _not_filled(fill: float, length: float, extents, bounds: SizeBounds) -> 'NotAStrip':
    """Return the NotAStrip refusal of a part filling ``fill`` of its box."""
    return NotAStrip(f'the part fills {100 * fill:.0f} % of its bounding box '
                     f'({1e3 * length:.1f} x {1e3 * extents[1]:.1f} x {1e3 * extents[2]:.1f} '
                     f'mm); expected a strip-like part filling at least '
                     f'{100 * bounds.min_fill:.0f} % (an L-shaped, branched or bent part is not '
                     'a cantilever the beam models describe)')


def _inspect(v: np.ndarray, f: np.ndarray, normals: np.ndarray) -> Tuple[np.ndarray, float]:
    """
    Return ((m, 3) bool open-edge mask, median angle between neighbouring faces [deg]).

    Edge i of face j runs from f[j, i] to f[j, (i + 1) % 3]; it is open when no other face
    uses it; the angles are between the unit normals of the two faces sharing an edge used
    exactly twice (what trimesh's ``edges_sorted``, ``group_rows`` and
    ``face_adjacency_angles`` give, to the bit: test_model_dense). Written here on one numpy
    sort of the edges as integer keys (:func:`_edges`, which the model calls): trimesh
    groups the edges twice (the open ones, then its adjacency) and builds its cache around
    them, about 0.1 s of a 54k-face model's 0.25 s (cProfile, measured on a loaded machine).
    The angle only tells a noisy scan from a clean one (``TOL.rough_angle``); below
    ``TOL.rough_min_faces`` faces it is not needed and 0 is returned.
    """
    mask, angle, _ = _edges(v, f, normals)
    return mask, angle


def _edges(v: np.ndarray, f: np.ndarray, normals: np.ndarray,
           unit: Optional[np.ndarray] = None) -> Tuple[np.ndarray, float, np.ndarray]:
    """
    Return :func:`_inspect`'s mask and angle, and the (m, 3) mask of edges not used twice.

    The edge keys are sorted with their positions packed into the low bits of one int64
    (numpy's ``sort`` of plain integers is ~2x its ``argsort``); the order within a group of
    equal keys (ascending position) does not change the mask, nor the angle (a dot product
    is symmetric to the bit). ``unit``: the unit normals, if known (normals / their lengths).
    """
    n = v.shape[0]
    start = f.astype(np.int64)
    end = start[:, [1, 2, 0]]                            # edge i's end vertex
    key = (np.minimum(start, end) * n + np.maximum(start, end)).reshape(-1)
    shift = int(f.size - 1).bit_length()
    if (n * n).bit_length() + shift <= 62:
        packed = (key << shift) | np.arange(f.size, dtype=np.int64)
        packed.sort()
        order = packed & ((1 << shift) - 1)
        ordered = packed >> shift
    else:
        order = np.argsort(key)
        ordered = key[order]
    first = np.flatnonzero(np.concatenate([[True], ordered[1:] != ordered[:-1]]))
    count = np.diff(np.append(first, ordered.size))
    mask = np.zeros(f.size, dtype=bool)
    mask[order[first[count == 1]]] = True
    other = np.zeros(f.size, dtype=bool)
    other[order] = np.repeat(count != 2, count)
    other = other.reshape(-1, 3)
    if f.shape[0] < TOL.rough_min_faces:
        return mask.reshape(-1, 3), 0.0, other
    two = first[count == 2]
    if unit is None:
        unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    cos = np.einsum('ij,ij->i', np.take(unit, order[two] // 3, axis=0),
                    np.take(unit, order[two + 1] // 3, axis=0))
    angles = np.arccos(np.clip(cos, -1.0, 1.0))
    angle = float(np.degrees(np.median(angles))) if angles.size else 0.0
    return mask.reshape(-1, 3), angle, other


def _robust_frame(v: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (rotation rows l, w, t; centre; extents) of a noisy scan from its vertices.

    Principal axes (numpy's ``eigh`` of the vertex covariance): isotropic noise adds sigma^2 to
    every eigenvalue and leaves the axes alone, whereas the convex hull the exact path boxes
    is made of the noise's outliers. Extents are the 0.5 .. 99.5 % quantiles (only a first
    guess for the size check: the ends are found from the section areas).
    """
    mean = v.mean(axis=0)
    spread, axes = np.linalg.eigh(np.cov((v - mean).T))
    rotation = axes[:, np.argsort(-spread)].T.copy()
    rotation[1] = np.cross(rotation[2], rotation[0])
    local = (v - mean) @ rotation.T
    lo, hi = np.quantile(local, [0.005, 0.995], axis=0)
    return rotation, mean + rotation.T @ ((lo + hi) / 2.0), hi - lo


def _face_aligned(rotation: np.ndarray, smoothed: np.ndarray) -> np.ndarray:
    """
    Return the rows l, w, t of a noisy strip's frame with t along its faces' normal.

    The principal axes tilt with the part's shape: a step or a notch on one face moves the
    vertex covariance, so the stepped mesh's length axis lay 0.62 deg off its faces (0.77 mm
    over its 70 mm), a ramp that the faces' constant pieces then cut into steps. Its faces'
    smoothed vertex normals within ``TOL.face_cone`` of t (either sign; 4 rounds, each about
    the last mean) point along the faces' normal: 0.07 deg off on the stepped mesh, 0.03 deg on
    the others, at 0.5 mm noise. l is the old one with its t part taken out.
    """
    t = rotation[2].copy()
    for _ in range(4):
        d = smoothed @ t
        sel = np.abs(d) > math.cos(math.radians(TOL.face_cone))
        if np.count_nonzero(sel) < 10:
            return rotation
        m = (smoothed[sel] * np.sign(d[sel])[:, None]).sum(axis=0)
        t = m / np.linalg.norm(m)
    ell = rotation[0] - (rotation[0] @ t) * t
    ell /= np.linalg.norm(ell)
    return np.array([ell, np.cross(t, ell), t])


def _profile(local: np.ndarray, f: np.ndarray, normals: np.ndarray, open_mask: np.ndarray,
             x_ends: Tuple[float, float]) -> dict:
    """Return the closed-chain section profile over the whole length: x, area, volume."""
    inset = TOL.slice_inset * (x_ends[1] - x_ends[0])
    x = np.linspace(x_ends[0] + inset, x_ends[1] - inset, TOL.profile_stations)
    cut = slice_sections(local, f, x, normals, open_mask if open_mask.any() else None,
                         extents=False)
    profile = {'x': x, 'area': cut['area'], 'cut': cut}
    profile['volume'], profile['centroid'] = _moments(profile)
    return profile


def _moments(profile: dict, within: Optional[Tuple[float, float]] = None) -> tuple:
    """
    Return (volume, centroid) of a section profile, over its stations ``within`` (x0, x1).

    A noisy scan's centroid is taken between its robust ends: the noise spikes beyond them
    weigh at the longest lever. (Its heavier end is not decided by the centroid: see
    :func:`_heavier_half`.)
    """
    x, area, cut = profile['x'], profile['area'], profile['cut']
    keep = np.ones(x.size, dtype=bool) if within is None else \
        (x >= within[0]) & (x <= within[1])
    x, area = x[keep], area[keep]
    volume = float(np.trapezoid(area, x))
    centroid = np.array([np.trapezoid(x * area, x), np.trapezoid(cut['sy'][keep], x),
                         np.trapezoid(cut['sz'][keep], x)]) / (volume if volume != 0.0 else 1.0)
    return volume, centroid


def _heavier_half(profile: dict, x_ends: Tuple[float, float]) -> float:
    """
    Return -1.0 if a noisy scan's half toward x_ends[0] holds more volume, else +1.0.

    The volume centroid's offset from mid-length, which decides the heavier end of a clean
    mesh, weighs a change in section by its lever arm: a notch near the middle moves it little
    (0.29 mm on pegflex_lab's notched_60, whose notch is 8 of 60 mm, 4 mm from the middle),
    and 0.5 mm noise moves the robust ends' midpoint 0.1-0.2 mm: that strip was held by its
    notched half in 3 of 40 draws (+19 to +32 % sag). The halves' volumes weigh the notch's
    120 mm^3 whole against twice the section times the midpoint's error (about 9 mm^3).
    """
    x, area = profile['x'], profile['area']
    mid = 0.5 * (x_ends[0] + x_ends[1])
    halves = []
    for a, b in ((x_ends[0], mid), (mid, x_ends[1])):   # the area interpolated at a, b
        xs = np.concatenate([[a], x[(x > a) & (x < b)], [b]])
        halves.append(abs(float(np.trapezoid(np.interp(xs, x, area), xs))))
    return -1.0 if halves[0] >= halves[1] else 1.0      # abs: an inverted winding


def _noise_estimate(local: np.ndarray, f: np.ndarray, up: np.ndarray) -> float:
    """
    Return the vertex noise sigma [m] of a noisy strip, from its faces' mesh edges.

    Over every edge whose two vertices lie on one face (``up``, their smoothed normals' t
    component, beyond 0.9 with one sign), the height difference is the two vertices' noise:
    1.4826 MAD / sqrt 2. A step or a notch moves the faces' heights, not the difference along
    an edge: the heights' own spread, taken before over the middle of the top face, read the
    stepped mesh at 0.5 mm as 0.62-0.70 mm. Fewer than 20 such edges: that spread (the middle
    half of the length and of the width, above the median height), 0 below 10 vertices.
    """
    a, b = f.reshape(-1), f[:, [1, 2, 0]].reshape(-1)
    same = (np.abs(up[a]) > 0.9) & (up[a] * up[b] > 0.81)
    if np.count_nonzero(same) >= 20:
        dz = local[a[same], 2] - local[b[same], 2]
        return float(1.4826 * np.median(np.abs(dz - np.median(dz))) / math.sqrt(2.0))
    x, y, z = local[:, 0], local[:, 1], local[:, 2]
    xq = np.quantile(x, [0.25, 0.75])
    yq = np.quantile(y, [0.25, 0.75])
    mid = (x > xq[0]) & (x < xq[1]) & (y > yq[0]) & (y < yq[1])
    zm = z[mid]
    top = zm[zm > np.median(zm)]
    if top.size < 10:
        return 0.0
    return float(1.4826 * np.median(np.abs(top - np.median(top))))


def _half_area_ends(profile: dict, margin: float) -> Tuple[float, float]:
    """
    Return (x_start, x_end): where the section area falls to half its value inside each end.

    Noise smears an end face symmetrically about its plane, so the area drops from its value
    just inside to zero over a few sigma, and passes half of it at the face. The reference is
    the median area over the 3 .. 10 % of the profile next to each end, past ``margin``.
    """
    x, area = profile['x'], profile['area']
    n = x.size
    ends = []
    for order in (np.arange(n), np.arange(n)[::-1]):
        xs, a = x[order], area[order]
        depth = np.abs(xs - xs[0])
        ref_band = (depth >= max(margin, 0.03 * depth[-1])) & (depth <= max(
            margin + 0.07 * depth[-1], 0.10 * depth[-1]))
        ref = float(np.median(a[ref_band])) if np.any(ref_band) else float(np.median(a))
        above = np.nonzero(a >= 0.5 * ref)[0]
        if not above.size or ref <= 0.0:
            raise MeshError('no section of the scan carries material (area <= 0 everywhere); '
                            'expected a solid strip')
        i = int(above[0])
        if i == 0:
            ends.append(float(xs[0]))
            continue
        a0, a1 = a[i - 1], a[i]
        t = (0.5 * ref - a0) / (a1 - a0) if a1 != a0 else 0.0
        ends.append(float(xs[i - 1] + t * (xs[i] - xs[i - 1])))
    return ends[0], ends[1]


def _sliced_sections(cut: dict, s: np.ndarray) -> dict:
    """Return the section arrays of an exact (or chain-closed) slice; refuse an empty one."""
    area = cut['area']
    if np.any(area <= 0.0):
        bad = int(np.nonzero(area <= 0.0)[0][0])
        raise MeshError(f'the cross-section at s = {s[bad]:.4g} m has no material (area '
                        f'{area[bad]:.3g} m^2); expected a closed solid along the whole length')
    zc = cut['sz'] / area
    inertia = cut['izz'] - area * zc ** 2
    if np.any(inertia <= 0.0):
        raise MeshError('a cross-section has zero second moment of area (zero thickness)')
    return {'area': area, 'inertia': inertia, 'yc': cut['sy'] / area, 'zc': zc,
            'width': cut['ymax'] - cut['ymin'], 'thickness': cut['zmax'] - cut['zmin']}


def _robust_sections(local: np.ndarray, f: np.ndarray, normals: np.ndarray,
                     open_mask: np.ndarray, stations: np.ndarray, x_ends: Tuple[float, float],
                     noise: float, smoothed: np.ndarray, neighbours,
                     strip: Optional[np.ndarray] = None,
                     support: Optional[Tuple[np.ndarray, np.ndarray]] = None) -> dict:
    """
    Return the sections of a noisy scan: band-averaged areas, thicknesses from the faces' pieces.

    Written here: no library gives a noise-tolerant section. Per station a band of the station
    spacing along x (at least 4 sigma wide; kept 3 sigma inside the ends, where noise smears
    the end faces) gives:

    - sliced area A_s and centroid: the mean of ``TOL.band_slices`` chain-closed slices over
      the band; an area is linear in the surface, so zero-mean noise leaves it unbiased;
    - thickness h: the height of the top face minus that of the bottom face at the station,
      each face's height a constant per piece of the length, pieces and steps found from all of
      the face's vertices, the held part's too (:func:`_step_fit`), less the slope both faces
      share (:func:`_common_slope`: what is left of the frame's tilt); a vertex counts for
      its piece by its position along x averaged with its mesh neighbours' (``neighbours``,
      the umbrella operator of :func:`_smoothed_normals`; :func:`_ring_mean`), so the
      vertices next to a step count too; a vertex is told to a
      face by its normal on the smoothed mesh (``smoothed``, :func:`_smoothed_normals`,
      in the strip's frame: walls, outer or a hole's, do not count); an open band with
      nothing below (seen from above) gives its open-edge vertices (the walls' rim on the
      support) to the bottom, and such a scan's top face keeps only the vertices farther than
      ``TOL.rim_wall_guard`` sigma inside its outer walls (the smoothing draws an open rim up
      its walls, whose upper vertices then face up); with a ``support`` plane (point, unit
      normal in the strip's frame: the conveyor the part lies on), a station's bottom is the
      plane's height there (at the section's centroid y, variance 0) when the face's own
      bottom lies within 4 of its standard errors of it (sigma / sqrt(n) of its piece: ~0.1
      mm from a 60 mm strip's rim at 0.5 mm noise), and the top face is fitted again with the
      plane's slope, so that a scan from above, whose bottom is its walls' rim of a few
      hundred vertices, takes its thickness from the top face alone (a wrong plane, or an
      underside step off the plane, is left to the rim; ``on_support``: the fraction of
      stations taken from the plane, ``support_note``: why none was);
    - width w: between the outer walls (smoothed normals sideways, outward), each wall's
      position a line (a taper) plus constant pieces from all of its vertices; else A_s / h;
    - solid width b = w x the fill A_s / (w h) in constant pieces (:func:`_station_levels`:
      1 on a strip, less at a slot or a hole through it); the load's area A = b h and
      I = b (h^3 - 3 h var h) / 12 (full-height material across the section: exact for a
      rectangle, a through-hole, a notch or step across the width, a taper), h^3 debiased by
      the variance of the levels (sigma^2 / n each). A and I share b, so a strip's width
      error leaves its sag (q / EI) alone; I itself is never sliced from the noisy surface:
      the noise enters it squared (+50 % at 0.5 mm on a 2 mm strip).

    With ``strip`` stations, the strip check's slices are cut with the bands' (one pass over the
    faces, :func:`_slice_many`) and returned as ``strip_cut`` (None without).
    """
    n = stations.size
    spacing = (stations[-1] - stations[0]) / max(n - 1, 1)
    half = max(spacing / 2.0, 2.0 * noise)
    lo_end, hi_end = x_ends[0] + 3.0 * noise + half, x_ends[1] - 3.0 * noise - half
    centres = np.clip(stations, lo_end, hi_end) if lo_end < hi_end else \
        np.full(n, 0.5 * (x_ends[0] + x_ends[1]))
    offsets = np.linspace(-half, half, TOL.band_slices + 2)[1:-1]
    sub = (centres[:, None] + offsets[None, :]).reshape(-1)
    order = np.argsort(sub)
    sets = [sub[order]] + ([strip] if strip is not None else [])
    cuts = _slice_many(local, f, sets, normals, open_mask if open_mask.any() else None,
                       extents=False)
    cut = cuts[0]
    back = np.empty_like(order)
    back[order] = np.arange(order.size)
    mean = {key: cut[key][back].reshape(n, -1).mean(axis=1) for key in ('area', 'sy', 'sz')}
    area = mean['area']
    if np.any(area <= 0.0):
        bad = int(np.nonzero(area <= 0.0)[0][0])
        raise MeshError(f'the noisy scan has no material at s = {stations[bad] - stations[0]:.4g}'
                        f' m (band-averaged area {area[bad]:.3g} m^2); expected a solid strip')
    rim = np.zeros(local.shape[0], dtype=bool)
    for i in range(3):
        rim[f[open_mask[:, i], i]] = True
        rim[f[open_mask[:, i], (i + 1) % 3]] = True
    up = smoothed[:, 2]
    sort = np.argsort(local[:, 0])
    xs = local[sort, 0]
    top_set = np.zeros(local.shape[0], dtype=bool)
    low_set = np.zeros(local.shape[0], dtype=bool)
    left_set = np.zeros(local.shape[0], dtype=bool)
    right_set = np.zeros(local.shape[0], dtype=bool)
    width = np.full(n, np.nan)      # the walls' fit below, where it can be made
    # the held part's bands too (its faces' vertices tell the pieces' heights and walls)
    first = float(np.min(centres)) - half
    held = first - half - 2.0 * half * np.arange(int(max(
        (first - x_ends[0] - 3.0 * noise) // (2.0 * half), 0)))
    for k in range(-held.size, n):
        centre = held[-k - 1] if k < 0 else centres[k]
        a, b = np.searchsorted(xs, [centre - half, centre + half])
        idx = sort[a:b]
        top, low = idx[up[idx] > 0.9], idx[up[idx] < -0.9]
        if k >= 0 and top.size < 10:
            raise MeshError(f'the noisy scan has {top.size} vertices on its top face at s = '
                            f'{stations[k] - stations[0]:.4g} m; expected a dense scan (10 or '
                            'more per section) to average its noise over')
        floor = idx[rim[idx]]
        if low.size < 0.3 * top.size and floor.size:
            low = floor                                 # seen from above: the walls' rim
        top_set[top] = True
        low_set[low] = True
        y = local[idx, 1]
        left, right = _outer_walls(idx, y, smoothed[idx, 1], noise)
        if left.size >= 5 and right.size >= 5:   # the outer walls' vertices
            left_set[left] = True
            right_set[right] = True
    if np.count_nonzero(low_set) < 10:   # the bottom is fitted over the length: 10 in all
        raise MeshError(f'the noisy scan has no underside ({np.count_nonzero(low_set)} vertices '
                        'facing down or on an open rim); expected a closed scan or one from '
                        'above whose walls reach the support')
    span = (x_ends[0] + 3.0 * noise, x_ends[1] - 3.0 * noise)
    walls = None
    if np.count_nonzero(left_set) >= 10 and np.count_nonzero(right_set) >= 10:
        # the outer walls' positions: a line (a taper) plus constant pieces (steps in width)
        walls = [_wall(local[m, 0], local[m, 1], span, noise) for m in (right_set, left_set)]
        if np.count_nonzero(low_set & rim) > 0.5 * np.count_nonzero(low_set):  # from above
            tx, ty = local[top_set, 0], local[top_set, 1]
            guard = TOL.rim_wall_guard * noise
            inside = (ty < walls[0](tx) - guard) & (ty > walls[1](tx) + guard)
            top_set[np.flatnonzero(top_set)[~inside]] = False
    # each face's heights: constant pieces, steps placed; at the stations themselves (the
    # bands next to the ends are held inside them: a taper's width or a step beyond counts)
    faces = [(local[m, 0], local[m, 2]) for m in (top_set, low_set)]
    slope = _common_slope(faces, span, noise)      # the frame's tilt left: a shear of z
    along, blur = _ring_mean(local[:, 0], neighbours, noise)
    t, var_t = _step_fit(faces[0][0], faces[0][1] - slope * faces[0][0], span, noise,
                         stations, (along[top_set], blur))
    bottom, var_b = _step_fit(faces[1][0], faces[1][1] - slope * faces[1][0], span, noise,
                              stations, (along[low_set], blur))
    thickness = t - bottom                          # the shear cancels (to the bit)
    bottom = bottom + slope * stations
    on_support, support_note = 0.0, ''
    if support is not None:
        plane, near, support_note = _on_support(
            support, stations, np.where(area > 0.0, mean['sy'] / area, 0.0), bottom, var_b)
        if near.any():      # the top again, sheared by the plane's slope (not the faces')
            k = -float(support[1][0] / support[1][2])
            top, var_top = _step_fit(faces[0][0], faces[0][1] - k * faces[0][0], span, noise,
                                     stations, (along[top_set], blur))
            thickness = np.where(near, top + k * stations - plane, thickness)
            var_t = np.where(near, var_top, var_t)
            var_b = np.where(near, 0.0, var_b)
            bottom = np.where(near, plane, bottom)
            on_support = float(np.count_nonzero(near)) / near.size
    if np.any(thickness <= 0.0):
        bad = int(np.nonzero(thickness <= 0.0)[0][0])
        raise MeshError(f'the noisy scan has its top face below its bottom at s = '
                        f'{stations[bad] - stations[0]:.4g} m; expected a solid strip')
    if walls is not None:   # at every station (a band without wall vertices lies on them too)
        width = walls[0](stations) - walls[1](stations)
    outer = np.where(width > 0.0, width, area / thickness)     # nan > 0 is False
    # the solid width: the outer one times the fill of the section's box, in constant pieces
    solid = outer * _station_levels(centres, area / (outer * thickness), 2.0 * half)
    h3 = np.maximum(thickness ** 3 - 3.0 * thickness * (var_t + var_b), 0.25 * thickness ** 3)
    inertia = solid * h3 / 12.0
    width = outer
    return {'area': solid * thickness, 'inertia': inertia, 'yc': mean['sy'] / area,
            'zc': mean['sz'] / area, 'width': width, 'thickness': thickness,
            'bottom': bottom, 'strip_cut': cuts[1] if strip is not None else None,
            'on_support': on_support, 'support_note': support_note}


def _wall(x: np.ndarray, y: np.ndarray, span: Tuple[float, float], noise: float) -> Callable:
    """Return an outer wall's position y(x): a line (:func:`_lean`) plus constant pieces."""
    lean = _lean(x, y, span, noise)
    bounds, level, _ = _step_pieces(x, y - lean * x, span, noise)

    def at(where: np.ndarray) -> np.ndarray:
        piece = np.clip(np.searchsorted(bounds, where, side='right') - 1, 0, level.size - 1)
        return level[piece] + lean * where
    return at


def _on_support(support: Tuple[np.ndarray, np.ndarray], stations: np.ndarray, yc: np.ndarray,
                bottom: np.ndarray, var_b: np.ndarray) -> Tuple[np.ndarray, np.ndarray, str]:
    """
    Return (the plane's height at the stations, the stations that take it, why none does).

    See :func:`_robust_sections`: a station takes the plane when its fitted bottom lies within
    4 standard errors of it, and none does when the plane is not under the bottom face.
    """
    point, normal = support
    none = np.zeros(stations.size, dtype=bool)
    if normal[2] < 0.9:         # the plane is not under the bottom face (within 25 deg)
        where = 'against the top face (the scan turned over)' if normal[2] <= -0.9 else \
            f'{math.degrees(math.acos(max(min(float(normal[2]), 1.0), -1.0))):.0f} deg from ' \
            'under the bottom face'
        return bottom, none, f'the plane lies {where}; expected it under the bottom face ' \
            '(within 25 deg): the part lies on it flat'
    plane = point[2] - (normal[0] * (stations - point[0]) + normal[1] * (yc - point[1])) \
        / normal[2]
    gap = np.abs(bottom - plane)
    bound = 4.0 * np.sqrt(var_b)
    near = gap <= bound
    if near.any():
        return plane, near, ''
    k = int(np.argmin(gap - bound))
    return plane, none, (f"the scan's own bottom lies {1e3 * gap[k]:.2f} mm from it (at least; 4 "
                         f'standard errors of the fit: {1e3 * bound[k]:.2f} mm): a wrong plane, '
                         'or the part does not rest on it')


def _ring_mean(values: np.ndarray, neighbours, noise: float) -> Tuple[np.ndarray, float]:
    """
    Return each vertex's value averaged with its mesh neighbours', and that mean's noise.

    Equal weights over the vertex and its d neighbours (``neighbours``: the mesh's umbrella
    operator, rows averaging the neighbours, as trimesh's ``laplacian_calculation`` gives it):
    the noise of an x falls from sigma to sigma / sqrt(d + 1) (0.38 sigma at d = 6; the
    value returned is its 90 % quantile over the vertices), while the neighbours of a uniform
    mesh lie around the vertex, so the mean keeps its place (a step's wall and corner keep
    theirs too: their neighbours lie on both sides). On an open rim (a scan from above) a
    vertex has fewer neighbours, on one side (trimesh builds the operator from the faces'
    directed edges): its mean is noisier than the value returned and shifted along the rim's
    normal by a fraction of the edge length (~0.06 mm on the one-sided dense strip_60); such a
    scan's bottom, its rim, is one piece on the catalogue's parts, where neither matters. A
    vertex's own z is not averaged: its face's height comes from its own noisy z, unbiased.
    """
    degree = np.diff(neighbours.indptr).astype(float)
    mean = (values + degree * (neighbours @ values)) / (degree + 1.0)
    return mean, noise * float(np.quantile(1.0 / np.sqrt(degree + 1.0), 0.9))


def _step_fit(x: np.ndarray, z: np.ndarray, span: Tuple[float, float], noise: float,
              at: np.ndarray, along: Optional[Tuple[np.ndarray, float]] = None
              ) -> Tuple[np.ndarray, np.ndarray]:
    """Return (height, variance) at ``at`` of a noisy face (:func:`_step_pieces`)."""
    bounds, level, n = _step_pieces(x, z, span, noise, along)
    piece = np.clip(np.searchsorted(bounds, at, side='right') - 1, 0, level.size - 1)
    return level[piece], noise ** 2 / np.maximum(n[piece], 1)


def _common_slope(faces, span: Tuple[float, float], noise: float,
                  slope: float = 0.0) -> float:
    """
    Return the slope dz/dx the faces ((x, z) each) share about their constant pieces.

    Least squares over every face's vertices farther than 2 sigma from its steps, x and z
    centred per piece: what :func:`_face_aligned` leaves of a tilt (0.07 deg on the stepped
    mesh, from its step's rounded edges: 0.09 mm over its length, +-1.5 % of its two
    thicknesses, as the one-piece bottom took the mean of the ramp).
    """
    for _ in range(2):
        sxz = sxx = 0.0
        for x, z in faces:
            z = z - slope * x
            bounds, _, _ = _step_pieces(x, z, span, noise)
            for t in range(len(bounds) - 1):
                a = bounds[t] + (2.0 * noise if t > 0 else 0.0)
                b = bounds[t + 1] - (2.0 * noise if t < len(bounds) - 2 else 0.0)
                sel = (x >= a) & (x <= b)
                if np.count_nonzero(sel) < 10:
                    continue
                dx = x[sel] - x[sel].mean()
                sxz += float(dx @ (z[sel] - z[sel].mean()))
                sxx += float(dx @ dx)
        slope += sxz / sxx if sxx > 0.0 else 0.0
    return slope


def _outer_walls(idx: np.ndarray, y: np.ndarray, ny: np.ndarray,
                 noise: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the vertices ``idx`` of a band on its outer walls: (facing -y, facing +y).

    A wall facing out whose vertices lie within 5 sigma of the outermost such wall's (its 95 %
    quantile): a hole's or a slot's walls face the same ways farther in (the band's median y
    put some of them on the 80 mm holed strip's outer walls, whose bars the mesh tessellates
    differently). 5 sigma below its 95 % quantile (+1.64 sigma) keeps all but 4e-4 of the outer
    wall's own vertices.
    """
    out = []
    for sign in (-1.0, 1.0):
        facing = sign * ny > 0.9
        if np.count_nonzero(facing) < 5:
            out.append(idx[:0])
            continue
        edge = float(np.quantile(sign * y[facing], 0.95))
        out.append(idx[facing & (sign * y > edge - 5.0 * noise)])
    return out[0], out[1]


def _lean(x: np.ndarray, y: np.ndarray, span: Tuple[float, float], noise: float) -> float:
    """
    Return a wall's slope dy/dx about its constant pieces, 0 where the data do not show one.

    Started from the wall's straight line (least squares over the span: the pieces of a taper
    would hold most of its slope, and :func:`_common_slope` from 0 took 5 rounds to find it);
    kept when that line's slope is significant (BIC: its t^2 above log n): a straight wall's
    slope from noise alone tilted the 80 mm notched strip's width by 0.14 mm end to end.
    """
    inside = (x >= span[0]) & (x <= span[1])
    if np.count_nonzero(inside) < 10:
        return 0.0
    xs, ys = x[inside], y[inside]
    dx = xs - xs.mean()
    spread = float(dx @ dx)
    if spread <= 0.0:
        return 0.0
    line = float(dx @ (ys - ys.mean())) / spread
    if line * line * spread / noise ** 2 <= math.log(xs.size):
        return 0.0
    return _common_slope([(x, y)], span, noise, line)


def _step_pieces(x: np.ndarray, z: np.ndarray, span: Tuple[float, float],
                 noise: float, along: Optional[Tuple[np.ndarray, float]] = None
                 ) -> Tuple[list, np.ndarray, np.ndarray]:
    """
    Return (bounds, level, n) of a noisy face: z(x) constant on pieces of the length.

    Written here: scipy has no change-point segmentation, and none that we know of (ruptures
    included) places a step blurred by a known noise along x. Three stages, all of the face's
    vertices (x, z) inside ``span``:

    1. pieces: optimal partitioning (dynamic programming over bins of sigma / 2) of z into
       constant pieces at least 4 sigma long, with the penalty 3 log n per piece against the
       residual over sigma^2 (sigma: the scan's noise, :func:`_noise_estimate`): the
       modified BIC of Zhang and Siegmund (2007), which counts a change's unknown place
       beside its level; with the BIC's 2 log n a flat face of a dense scan was cut by a
       step of a few hundredths of a millimetre in about 1 of 60 draws (strip_60's top
       face in draw 31, 0.043 mm: sag -2.9 %; the notched mesh's bottom in draw 328:
       -5.4 %), where pure Gaussian noise on a flat face is not cut by either;
    2. steps: the x noise blurs a step over a few sigma, where the partitioning puts a short
       piece of intermediate height; a piece shorter than 6 sigma whose height lies between its
       neighbours' is merged into one step, and every step is placed by a least-squares fit of
       the blurred step (normal CDF of width ``noise``) to the vertices within 3 sigma of it;
    3. heights: the mean z of each piece farther than 2 sigma from its steps (the blur),
       variance sigma^2 / n; with ``along`` = (x', sigma'), the vertices' x averaged with
       their mesh neighbours' and its noise (:func:`_ring_mean`), a vertex belongs to the
       piece its x' lies in, farther than 2 sigma' from its steps: a narrow notch's floor
       then keeps the vertices of the two bands next to its walls that the 2 sigma guard
       on the noisy x left out (docs/benchmarks/scans_notched.md; what is left out lies
       within about half a millimetre of the walls, where the normals do not tell the
       floor from the walls).

    A plain strip comes out as one piece (every top-face vertex in its thickness); a notch or a
    step keeps its edge within a fraction of sigma where band medians had blurred it.
    """
    from scipy.special import ndtr
    lo, hi = span
    noise = max(noise, 1e-4 * (hi - lo))
    inside = (x >= lo) & (x <= hi)
    x, z = x[inside], z[inside]
    if along is not None:   # inside the span by its own x: the end pieces keep it
        along = (np.clip(along[0][inside], lo, hi), along[1])
    if x.size < 10 or hi <= lo:
        raise MeshError(f'the noisy scan has {x.size} vertices on a face between its ends; '
                        'expected a dense scan to average its noise over')
    nb = int(min(max(np.ceil((hi - lo) / (0.5 * noise)), 1), 2000))
    w = (hi - lo) / nb
    k = np.clip(((x - lo) / w).astype(int), 0, nb - 1)
    count = np.bincount(k, minlength=nb).astype(float)
    total = np.bincount(k, z, minlength=nb)
    log_n = math.log(max(x.size, 2))
    cuts = _partition(count, total, np.bincount(k, z * z, minlength=nb), noise, 3.0 * log_n,
                      max(int(round(4.0 * noise / w)), 1))
    bounds = [lo + w * c for c in cuts]
    bounds[-1] = hi     # not lo + w nb, which may lie an ulp below: the x' clipped to hi count

    def heights(edges, guard):
        level, n = [], []
        for t in range(len(edges) - 1):
            a = edges[t] + (guard if t > 0 else 0.0)
            b = edges[t + 1] - (guard if t < len(edges) - 2 else 0.0)
            sel = (x >= a) & (x <= b) if b > a else (x >= edges[t]) & (x <= edges[t + 1])
            if not np.any(sel):
                sel = (x >= edges[t]) & (x <= edges[t + 1])
            level.append(float(np.mean(z[sel])) if np.any(sel) else np.nan)
            n.append(int(np.count_nonzero(sel)))
        return np.array(level), np.array(n)

    merged = True
    while merged:   # a short piece between its neighbours' heights is a blurred step
        merged = False
        level, _ = heights(bounds, 2.0 * noise)
        for t in range(1, len(bounds) - 2):
            short = bounds[t + 1] - bounds[t] < 6.0 * noise
            if short and (level[t - 1] - level[t]) * (level[t] - level[t + 1]) >= 0.0:
                bounds[t:t + 2] = [0.5 * (bounds[t] + bounds[t + 1])]
                merged = True
                break
    for t in range(1, len(bounds) - 1):   # each step where the blurred step fits best
        level, _ = heights(bounds, 2.0 * noise)
        near = np.abs(x - bounds[t]) <= 3.0 * noise
        if not np.all(np.isfinite(level[t - 1:t + 1])) or not np.any(near):
            continue                                    # a side without vertices: left as cut
        grid = np.linspace(max(bounds[t] - 2.0 * noise, 0.5 * (bounds[t - 1] + bounds[t])),
                           min(bounds[t] + 2.0 * noise, 0.5 * (bounds[t] + bounds[t + 1])), 101)
        step = ndtr((x[near][None, :] - grid[:, None]) / noise)
        fit = level[t - 1] + (level[t] - level[t - 1]) * step
        bounds[t] = float(grid[int(np.argmin(np.sum((z[near][None, :] - fit) ** 2, axis=1)))])
    if along is not None:
        x = along[0]
    level, n = heights(bounds, 2.0 * (noise if along is None else along[1]))
    if np.any(n == 0):   # a piece without vertices (a gap in the face) takes its neighbour's
        full = np.flatnonzero(n > 0)
        nearest = full[np.abs(np.arange(n.size)[:, None] - full[None, :]).argmin(axis=1)]
        level, n = level[nearest], n[nearest]
    level, n = _pooled_levels(level, n.astype(float), noise, log_n)
    return bounds, level, n


def _partition(count: np.ndarray, total: np.ndarray, square: np.ndarray, noise: float,
               penalty: float, shortest: int) -> list:
    """
    Return the bin edges (0 .. nb) of the optimal partition of binned samples into pieces.

    Each piece constant: least squares over ``noise`` ^ 2 plus ``penalty`` per piece, each piece
    at least ``shortest`` bins (dynamic programming, O(nb^2); the last piece too).

    ``count``, ``total``, ``square``: per bin, the number of samples, their sum and their sum of
    squares. Written here: scipy has no change-point segmentation (see :func:`_step_fit`).
    """
    nb = count.size
    cum_n, cum_z, cum_q = (np.concatenate([[0.0], np.cumsum(v)]) for v in (count, total, square))
    best = np.full(nb + 1, np.inf)
    best[0] = -penalty
    back = np.zeros(nb + 1, dtype=int)
    for j in range(shortest, nb + 1):
        if nb - shortest < j < nb:
            continue
        i = np.arange(0, j - shortest + 1)
        cnt = cum_n[j] - cum_n[i]
        s1 = cum_z[j] - cum_z[i]
        rss = cum_q[j] - cum_q[i] - np.where(cnt > 0, s1 * s1 / np.maximum(cnt, 1.0), 0.0)
        cost = best[i] + rss / noise ** 2 + penalty
        pick = int(np.argmin(cost))
        best[j], back[j] = cost[pick], i[pick]
    cuts = [nb]
    while cuts[-1] > 0:
        cuts.append(int(back[cuts[-1]]))
    return cuts[::-1]


def _pooled_levels(level: np.ndarray, n: np.ndarray, noise: float,
                   penalty: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (level, n) of pieces with the levels the data do not tell apart pooled.

    Greedy: the two pieces (adjacent or not) whose pooling adds least to the residual, in units
    of ``noise`` ^ 2, share their weighted mean level while that addition is below ``penalty``
    (the BIC of one level parameter). A notch's or a slot's two sides, at one height or width,
    then carry all of their samples: on the notched mesh at 0.5 mm noise the part beyond the
    notch had its own, 2-3x noisier, height. Pieces with n = 0 are not pooled.
    """
    group = np.arange(level.size)
    lv, cn = level.astype(float).copy(), n.astype(float).copy()
    while True:
        ids = np.unique(group)
        ids = ids[cn[ids] > 0]
        if ids.size < 2:
            break
        a, b = np.triu_indices(ids.size, 1)
        i, j = ids[a], ids[b]
        cost = cn[i] * cn[j] / (cn[i] + cn[j]) * (lv[i] - lv[j]) ** 2 / noise ** 2
        pick = int(np.argmin(cost))
        if cost[pick] >= penalty:
            break
        i, j = int(i[pick]), int(j[pick])
        lv[i] = (cn[i] * lv[i] + cn[j] * lv[j]) / (cn[i] + cn[j])
        cn[i] += cn[j]
        group[group == j] = i
    return lv[group], cn[group]


def _station_levels(at: np.ndarray, values: np.ndarray, band: float) -> np.ndarray:
    """
    Return ``values`` at stations ``at`` fitted by constant pieces (a strip's solid width).

    A band-averaged section's area carries the noise of the surface around its band (4-5 % per
    station on the 40 mm strip at 0.5 mm), which the load and the stiffness took station by
    station (a median over 5 stations kept most of it). Constant pieces (:func:`_partition`,
    then :func:`_pooled_levels`) keep a slot's change and average the rest. Stations sharing
    one band (clipped at the ends) count once. Neighbouring bands overlap (a band spans k
    stations), so the noise is taken from differences k stations apart (1.4826 MAD / sqrt 2)
    and counted sqrt(k) larger for the pieces (the variance of a mean of m correlated
    stations is about k sigma^2 / m); a piece's level leaves out the bands straddling its
    changes (a slot came out 5 % too solid with them); the penalty is 2 log(100 n) per
    piece, a false split about once in a hundred scans over n stations (with the BIC's
    2 log n, 1 of the 40 plain 40 mm strips got a -6 % step). Fewer than 4 k + 4 bands, or
    no spread: a median over 5 stations.
    """
    from scipy.ndimage import median_filter
    centres, back = np.unique(at, return_inverse=True)
    back = back.ravel()
    unique = np.bincount(back, values) / np.bincount(back)
    k = max(int(np.ceil(band / max(float(np.median(np.diff(centres))), 1e-12))), 1) \
        if centres.size > 1 else 1
    if unique.size >= 4 * k + 4:
        lag = unique[k:] - unique[:-k]
        noise = 1.4826 * float(np.median(np.abs(lag - np.median(lag)))) * math.sqrt(k / 2.0)
        if noise > 0.0:
            penalty = 2.0 * math.log(100.0 * unique.size)
            cuts = _partition(np.ones(unique.size), unique, unique * unique, noise, penalty, 1)
            level, count = [], []
            guard = (k + 1) // 2      # a band straddling a change is part of both pieces
            for a, b in zip(cuts[:-1], cuts[1:]):
                lo = a + (guard if a > 0 else 0)
                hi = b - (guard if b < unique.size else 0)
                inner = unique[lo:hi]
                inner = inner if inner.size else unique[a:b]
                level.append(float(inner.mean()))
                count.append(float(inner.size))
            level, _ = _pooled_levels(np.array(level), np.array(count), noise, 0.5 * penalty)
            return np.repeat(level, np.diff(cuts))[back]
    return median_filter(values, size=5, mode='nearest')


def _smoothed_normals(v: np.ndarray, f: np.ndarray, iterations: int = 30) -> tuple:
    """
    Return the mesh's smoothed unit vertex normals (n, 3) and its umbrella operator.

    The normals are those of the mesh smoothed (trimesh ``filter_laplacian``); the operator
    is the one it smoothed with (CSR, (n, n): each row the mean of a vertex's neighbours;
    :func:`_ring_mean`).

    The noisy normals point anywhere; after smoothing over a few millimetres, a top face's
    point up (z > 0.9 in the strip's frame), a bottom face's down, a wall's (an outer one or
    a hole's) sideways and an end face's along the length, so a vertex's own, noisy position
    is counted on the face it belongs to. The smoothing commutes with a rigid motion: the
    normals are found once, in the mesh's frame, and turned with the strip's axes. An open
    rim (a scan from above) is drawn up its wall by the smoothing, which tilts the wall's
    normals up over about a millimetre: :func:`_robust_sections` keeps such a scan's top
    face inside its outer walls (``TOL.rim_wall_guard``). Keeping the rim in place during the
    smoothing fixed the same (the notched mesh's notch 8 um deep too much, as closed, against
    18 um) but cut the tip's end of the bottom into a false step in some draws (+15 % sag).
    """
    import trimesh
    mesh = trimesh.Trimesh(vertices=v.copy(), faces=f, process=False, validate=False)
    # its operator as CSR: trimesh builds COO, whose product is ~2x slower per iteration
    operator = trimesh.smoothing.laplacian_calculation(mesh).tocsr()
    trimesh.smoothing.filter_laplacian(mesh, lamb=0.5, iterations=iterations,
                                       volume_constraint=False, laplacian_operator=operator)
    return np.asarray(mesh.vertex_normals), operator


def _end_faces(x: np.ndarray, nx: np.ndarray, guess: Tuple[float, float],
               noise: float) -> Tuple[float, float]:
    """
    Return (x_start, x_end) of a noisy strip: the mean x of each end face's own vertices.

    A vertex is on the end face at x_start (x_end) when its smoothed normal points out of
    that end (``nx`` below -0.9, above 0.9) and it lies within ``TOL.end_face_window`` sigma
    of ``guess`` (:func:`_half_area_ends`; a notch's or step's wall facing along x farther in
    does not count). Their mean is the face's position to sigma / sqrt(n), unbiased, where the
    half-area crossing of the sliced profile carries the noise of every face near the end (on
    the 40 mm strip at 0.5 mm: 0.04 against 0.12 mm in length, sd over 20 draws). An end
    with fewer than ``TOL.end_face_min`` such vertices (a rounded or pointed end) keeps the
    guess.
    """
    window = TOL.end_face_window * noise
    ends = []
    for guessed, sign in ((guess[0], -1.0), (guess[1], 1.0)):
        face = (sign * nx > 0.9) & (np.abs(x - guessed) <= window)
        ends.append(float(np.mean(x[face])) if np.count_nonzero(face) >= TOL.end_face_min
                    else guessed)
    return ends[0], ends[1]


def _flat_bottom(sec: dict, s: np.ndarray, yc0: float, zc0: float,
                 n_across: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return bottom samples of a noisy scan: its robust bottom, flat across each section."""
    v = np.linspace(0.0, 1.0, n_across)
    k = s.size
    x = np.repeat(s, n_across)
    y = (sec['yc'][:, None] + (v[None, :] - 0.5) * sec['width'][:, None]).reshape(-1) - yc0
    z = np.repeat(sec['bottom'], n_across) - zc0
    return np.stack([x, y, z], axis=1), np.repeat(s / s[-1], n_across), np.tile(v, k)


def _strip_stations(x_ends: Tuple[float, float]) -> np.ndarray:
    """Return the 41 stations of the strip check, 5 % in from each end."""
    length = x_ends[1] - x_ends[0]
    return np.linspace(x_ends[0] + 0.05 * length, x_ends[1] - 0.05 * length, 41)


def _check_strip(local: np.ndarray, f: np.ndarray, normals: np.ndarray,
                 open_mask: Optional[np.ndarray], x_ends: Tuple[float, float], sec: dict,
                 bounds: SizeBounds, smooth: bool, cut: Optional[dict] = None) -> None:
    """
    Refuse a part that is no cantilever-like strip (:class:`SizeBounds`' thresholds).

    Over the whole length (41 section centroids, 5 % in from each end): the peak-to-peak
    distance of the centroids from their straight line (numpy's least-squares ``polyfit``)
    across (y) against ``max_offset_width`` of the median width, and along the thickness (z)
    against ``max_offset_thickness`` of the median thickness; and, on a smooth mesh, the
    pieces a section falls into along its centroid's height (crossings of the contour with
    z = z_c, halved): more than one within 15 % of either end is a branch (a through-hole's
    two pieces rejoin on both sides). ``cut``: the slices at :func:`_strip_stations` when the
    caller cut them already (with its own, :func:`_slice_many`).
    """
    x = _strip_stations(x_ends)
    if cut is None:
        cut = slice_sections(local, f, x, normals, open_mask, extents=False)
    area = cut['area']
    keep = area > 0.0
    if np.count_nonzero(keep) < 4:
        return
    xk = x[keep]
    width = float(np.median(sec['width']))
    thickness = float(np.median(sec['thickness']))
    for axis, name, ref, limit, word in (
            ('sy', 'across', width, bounds.max_offset_width, 'width'),
            ('sz', 'through the thickness', thickness, bounds.max_offset_thickness,
             'thickness')):
        c = cut[axis][keep] / area[keep]
        if not smooth:  # one noisy slice is no bend
            from scipy.ndimage import median_filter
            c = median_filter(c, size=5, mode='nearest')
        residual = c - np.polyval(np.polyfit(xk, c, 1), xk)
        off = float(np.ptp(residual))
        if off > limit * ref:
            worst = int(np.argmax(np.abs(residual)))
            raise NotAStrip(f'the centreline is not straight: the section centroids depart '
                            f'from their straight line by {1e3 * off:.2f} mm {name} (peak to '
                            f'peak; farthest {1e3 * (xk[worst] - x_ends[0]):.1f} mm from an '
                            f'end), {100 * off / ref:.0f} % of the median {word} '
                            f'({1e3 * ref:.2f} mm); expected a straight strip (at most '
                            f'{100 * limit:.0f} %): an L-shaped, branched or curved part is not '
                            'a cantilever the beam models describe')
    if not smooth:
        return
    station, y1, z1, y2, z2 = cut['segments']
    zc = cut['sz'] / np.where(area != 0.0, area, 1.0)
    level = zc[station]
    crossing = (z1 - level) * (z2 - level) < 0.0
    pieces = np.bincount(station[crossing], minlength=x.size) // 2
    ends = np.concatenate([np.arange(0, 5), np.arange(x.size - 5, x.size)])
    worst = int(ends[np.argmax(pieces[ends])])
    if pieces[worst] > 1:
        raise NotAStrip(f'the part branches: its section {1e3 * (x[worst] - x_ends[0]):.1f} mm '
                        f'from an end falls into {pieces[worst]} separate pieces that do not '
                        'join again before that end; expected one strip (a hole through it is '
                        'fine): a forked or branched part is not a cantilever the beam models '
                        'describe')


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
