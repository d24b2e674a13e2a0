# SPDX-License-Identifier: Apache-2.0
"""
Scans as scanners make them, from clean meshes: dense, noisy, one-sided, holed (ROS-free).

The tests and ``benchmarks/bench_scans.py`` measure the model on these; each takes and returns
(vertices (n, 3) [m], faces (m, 3)) so that any mesh source fits.
"""

import contextlib
import os
import sys
from typing import Tuple

import numpy as np

Mesh = Tuple[np.ndarray, np.ndarray]


def outer_surface(vertices: np.ndarray, faces: np.ndarray) -> Mesh:
    """
    Return the surface a scanner sees: the mesh's closed shells joined into one (no inner faces).

    The catalogue's and the shipped varying sections are unions of boxes touching on x faces;
    each shell is grown by 1e-5 of its length along x so that trimesh's manifold boolean
    joins them (about 1 um on a strip, far below any scanner's noise).
    """
    import trimesh
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces)
    parts = mesh.split(only_watertight=False)
    if len(parts) < 2:
        return np.asarray(mesh.vertices), np.asarray(mesh.faces)
    grown = []
    for part in parts:
        part = part.copy()
        centre = part.bounds.mean(axis=0)
        part.vertices = centre + (part.vertices - centre) * np.array([1.0 + 1e-5, 1.0, 1.0])
        grown.append(part)
    shape = trimesh.boolean.union(grown, engine='manifold')
    return np.asarray(shape.vertices), np.asarray(shape.faces)


def dense(vertices: np.ndarray, faces: np.ndarray, target_faces: int = 50000) -> Mesh:
    """
    Return the surface remeshed with uniform triangles, about ``target_faces`` of them.

    As a scanner's reconstruction gives them: near-equilateral triangles of one size over the
    whole surface (netgen's STL surface mesher, edge ``h = sqrt(4 A / (sqrt(3) N))`` for area A
    and N faces; within a few % of N on the shipped meshes), every vertex on the input surface
    and its sharp edges kept. Midpoint subdivision (trimesh's ``subdivide_to_size``, used
    before) can only multiply a face by 4^k: it landed the 40 mm strip at 19k faces and the
    stepped one at 29k for 50k, and kept the long thin triangles of a box (vertices 4x farther
    apart along a strip than across it). The mesh is taken to be in metres (netgen meshes
    the STL in mm), its outer surface (:func:`outer_surface`) closed. A remeshing takes ~7 s
    at 50k faces: the last ``_KEPT`` results are kept, by the input's bytes, and handed out
    as copies.
    """
    import hashlib
    import trimesh
    v, f = outer_surface(vertices, faces)
    v, f = np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)
    if not trimesh.Trimesh(vertices=v, faces=f, process=False).is_watertight:
        # netgen's STL mesher needs a closed surface (on open or inner faces it ran out of
        # 16 GB of memory)
        raise ValueError('dense() needs a closed surface; expected a watertight mesh (make '
                         'it one-sided or holed after remeshing)')
    key = hashlib.sha1(v.tobytes() + f.tobytes() + str((v.shape, f.shape, int(target_faces)))
                       .encode()).hexdigest()
    if key not in _REMESHED:
        _REMESHED[key] = _remeshed(v, f, int(target_faces))
        while len(_REMESHED) > _KEPT:
            _REMESHED.pop(next(iter(_REMESHED)))
    points, tri = _REMESHED[key]
    return points.copy(), tri.copy()


_KEPT = 16
_REMESHED: dict = {}


def _remeshed(vertices: np.ndarray, faces: np.ndarray, target_faces: int) -> Mesh:
    """Return netgen's uniform surface mesh of about ``target_faces`` (:func:`dense`)."""
    import tempfile
    import trimesh
    from netgen.meshing import MeshingStep, SetMessageImportance
    from netgen.stl import STLGeometry
    SetMessageImportance(0)
    mesh = trimesh.Trimesh(vertices=vertices * 1e3, faces=faces, process=False)
    edge = float(np.sqrt(4.0 * mesh.area / (np.sqrt(3.0) * target_faces)))
    with tempfile.TemporaryDirectory() as tmp, _quiet():
        path = os.path.join(tmp, 'surface.stl')
        mesh.export(path)
        ngmesh = STLGeometry(path).GenerateMesh(maxh=edge,
                                                perfstepsend=MeshingStep.MESHSURFACE)
    points = np.array([p.p for p in ngmesh.Points()], dtype=np.float64) * 1e-3
    tri = np.array([[v.nr - 1 for v in e.vertices] for e in ngmesh.Elements2D()],
                   dtype=np.int64).reshape(-1, 3)
    if tri.shape[0] < 0.5 * target_faces:
        raise ValueError(f'netgen meshed the surface into {tri.shape[0]} triangles; expected '
                         f'about {target_faces} (a closed surface in metres)')
    return points, tri


@contextlib.contextmanager
def _quiet():
    """Send what C++ code prints (netgen's notes on the slivers it mends) to /dev/null."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved + [null]:
            os.close(fd)


def noisy(vertices: np.ndarray, faces: np.ndarray, sigma: float, seed: int) -> Mesh:
    """Return the mesh with isotropic Gaussian noise of ``sigma`` [m] on every vertex."""
    rng = np.random.default_rng(seed)
    return np.asarray(vertices) + rng.normal(0.0, sigma, np.shape(vertices)), np.asarray(faces)


def one_sided(vertices: np.ndarray, faces: np.ndarray, down=(0.0, 0.0, -1.0)) -> Mesh:
    """Return the scan from above: the faces facing ``down`` (normal within 60 deg) deleted."""
    import trimesh
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces)
    normals = trimesh.triangles.normals(v[f])[0]
    return v, f[normals @ np.asarray(down, dtype=np.float64) <= 0.5]


def holed(vertices: np.ndarray, faces: np.ndarray, holes: int, radius: float,
          seed: int) -> Mesh:
    """Return the mesh with ``holes`` patches of faces deleted (centroids within ``radius``)."""
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces)
    rng = np.random.default_rng(seed)
    centroids = v[f].mean(axis=1)
    keep = np.ones(f.shape[0], dtype=bool)
    for centre in centroids[rng.choice(f.shape[0], size=holes, replace=False)]:
        keep &= np.linalg.norm(centroids - centre, axis=1) > radius
    return v, f[keep]


def bent(length: float, width: float, thickness: float, radius: float) -> Mesh:
    """Return a strip bent in its plane along an arc of ``radius`` [m] (a closed mesh)."""
    from pegflex_model.catalogue import make_strip_mesh
    mesh = make_strip_mesh(length, width, thickness, max_edge=min(width, length) / 8.0)
    x, y, z = mesh.vertices.T
    angle = x / radius
    v = np.stack([(radius + y) * np.sin(angle), radius - (radius + y) * np.cos(angle), z], axis=1)
    return v, np.asarray(mesh.faces)


def union(*boxes) -> Mesh:
    """Return boxes given as (extents, centre) [m] joined by trimesh's manifold boolean."""
    import trimesh
    parts = []
    for extents, centre in boxes:
        box = trimesh.creation.box(extents=extents)
        box.apply_translation(centre)
        parts.append(box)
    shape = trimesh.boolean.union(parts, engine='manifold')
    return np.asarray(shape.vertices), np.asarray(shape.faces)


def non_strips(thickness: float = 0.002) -> dict:
    """
    Return {name: mesh} of parts that are no cantilever strips, each 60 mm long.

    L thin (5 mm legs: 16 % of its box), L thick (a 60 x 15 strip, a 15 x 15 leg at one end:
    63 %), T branch (a 10 mm strip, an 8 x 12 mm side branch at mid-length), fork (two 5 mm
    tines, 35 mm long, from a 16 mm wide root) and bent (15 mm wide, on an arc of 100 mm
    radius: 4.5 mm of sagitta).
    """
    h = thickness
    return {
        'L thin': union(((0.06, 0.005, h), (0.03, 0.0025, 0)),
                        ((0.005, 0.06, h), (0.0025, 0.03, 0))),
        'L thick': union(((0.06, 0.015, h), (0.03, 0.0075, 0)),
                         ((0.015, 0.015, h), (0.0075, 0.0225, 0))),
        'T branch': union(((0.06, 0.010, h), (0.03, 0.0, 0)),
                          ((0.008, 0.012, h), (0.03, 0.011, 0))),
        'fork': union(((0.025, 0.016, h), (0.0125, 0.0, 0)),
                      ((0.036, 0.005, h), (0.042, 0.0055, 0)),
                      ((0.036, 0.005, h), (0.042, -0.0055, 0))),
        'bent': bent(0.06, 0.015, h, 0.1),
    }
