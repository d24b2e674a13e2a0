# SPDX-License-Identifier: Apache-2.0
"""
Scans as scanners make them, from clean meshes: dense, noisy, one-sided, holed (ROS-free).

The tests and ``benchmarks/bench_scans.py`` measure the model on these; each takes and returns
(vertices (n, 3) [m], faces (m, 3)) so that any mesh source fits.
"""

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
    """Return the mesh subdivided (trimesh ``subdivide_to_size``) to about ``target_faces``."""
    import trimesh
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    # a subdivided flat mesh has about 18 triangles per max_edge^2 of surface
    edge = float(np.sqrt(18.0 * mesh.area / target_faces))
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=edge)
    return np.asarray(v), np.asarray(f)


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
