# SPDX-License-Identifier: Apache-2.0
"""
Named test objects as meshes: the paper's strips and a few that stress the model.

Meshes are in an object frame with the length along x, the width along y, the thickness along
z, centred on the bounding box; the grasped end is the heavier one (see
:mod:`pegflex_model.geometry`). Objects with a varying section are unions of boxes that touch
only on faces x = const (each box closed), which the slicer and the volume integrals handle
exactly.
"""

from dataclasses import dataclass
from typing import Dict, Iterable, Tuple

import numpy as np

from pegflex_model.constants import DEFAULT_GRASP_DEPTH
from pegflex_model.material import Material, SILICONE_SHORE_A60, SILICONE_SHORE_A65


@dataclass(frozen=True)
class CatalogueObject:
    """
    One named object: its mesh, material and the grasp it is held with.

    name : str
    mesh : trimesh.Trimesh, [m], object frame (length along x)
    material : Material
    grasp_depth : float, [m]
    description : str
    """

    name: str
    mesh: object
    material: Material
    grasp_depth: float
    description: str = ''


def make_strip_mesh(length: float, width: float, thickness: float, max_edge: float = 0.0):
    """
    Return a closed box mesh (trimesh.Trimesh) length x width x thickness [m], centred.

    :param max_edge: [m] if > 0, subdivide until no edge is longer (denser scans).
    """
    import trimesh
    for name, value in (('length', length), ('width', width), ('thickness', thickness)):
        if not np.isfinite(value) or value <= 0.0:
            raise ValueError(f'strip {name} must be > 0 m, got {value}')
    mesh = trimesh.creation.box(extents=(length, width, thickness))
    if max_edge > 0.0:
        mesh = mesh.subdivide_to_size(max_edge)
    return mesh


def _boxes(boxes: Iterable[Tuple[float, float, float, float, float, float]]):
    """Return the union of boxes (x0, x1, y0, y1, z0, z1) that touch only on x faces, centred."""
    import trimesh
    parts = []
    for x0, x1, y0, y1, z0, z1 in boxes:
        box = trimesh.creation.box(extents=(x1 - x0, y1 - y0, z1 - z0))
        box.apply_translation(((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2))
        parts.append(box)
    mesh = trimesh.util.concatenate(parts)
    # touching faces must share coordinates exactly (box centre +- half extent rounds apart)
    mesh.vertices = np.round(mesh.vertices, 12)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    return mesh


def make_notched_mesh(length: float, width: float, thickness: float, notch_start: float,
                      notch_length: float, notch_depth: float):
    """Return a strip with a notch cut into its top face over [notch_start, +notch_length]."""
    a, b = notch_start, notch_start + notch_length
    h = thickness
    return _boxes([(0.0, a, 0.0, width, 0.0, h), (a, b, 0.0, width, 0.0, h - notch_depth),
                   (b, length, 0.0, width, 0.0, h)])


def make_holed_mesh(length: float, width: float, thickness: float, hole_start: float,
                    hole_length: float, hole_width: float):
    """Return a strip with a centred rectangular through-hole over [hole_start, +hole_length]."""
    a, b = hole_start, hole_start + hole_length
    y0, y1 = (width - hole_width) / 2, (width + hole_width) / 2
    return _boxes([(0.0, a, 0.0, width, 0.0, thickness),
                   (a, b, 0.0, y0, 0.0, thickness), (a, b, y1, width, 0.0, thickness),
                   (b, length, 0.0, width, 0.0, thickness)])


def make_tapered_mesh(length: float, width_root: float, width_tip: float, thickness: float):
    """Return a strip whose width tapers linearly from width_root to width_tip (convex)."""
    import trimesh
    x = np.array([-length / 2, length / 2])
    points = []
    for xi, wi in zip(x, (width_root, width_tip)):
        for y in (-wi / 2, wi / 2):
            for z in (-thickness / 2, thickness / 2):
                points.append((xi, y, z))
    return trimesh.Trimesh(vertices=np.array(points)).convex_hull


def _catalogue() -> Dict[str, CatalogueObject]:
    gd = DEFAULT_GRASP_DEPTH
    a60, a65 = SILICONE_SHORE_A60, SILICONE_SHORE_A65
    h, b = 0.002, 0.015
    items = [
        CatalogueObject('strip_40', make_strip_mesh(0.040, b, h), a60, gd,
                        'paper strip, 40 x 15 x 2 mm silicone Shore A 60'),
        CatalogueObject('strip_60', make_strip_mesh(0.060, b, h), a60, gd,
                        'paper strip, 60 x 15 x 2 mm silicone Shore A 60'),
        CatalogueObject('strip_80', make_strip_mesh(0.080, b, h), a60, gd,
                        'paper strip, 80 x 15 x 2 mm silicone Shore A 60'),
        CatalogueObject('strip_50', make_strip_mesh(0.050, b, h), a60, gd,
                        '50 x 15 x 2 mm silicone Shore A 60'),
        CatalogueObject('strip_70', make_strip_mesh(0.070, b, h), a60, gd,
                        '70 x 15 x 2 mm silicone Shore A 60'),
        CatalogueObject('strip_100', make_strip_mesh(0.100, b, h), a60, gd,
                        '100 x 15 x 2 mm silicone Shore A 60 (very large sag)'),
        CatalogueObject('strip_80_thick', make_strip_mesh(0.080, b, 0.003), a60, gd,
                        '80 x 15 x 3 mm silicone Shore A 60'),
        CatalogueObject('strip_80_stiff', make_strip_mesh(0.080, b, h), a65, gd,
                        '80 x 15 x 2 mm silicone Shore A 65 (E = 4.4 MPa)'),
        CatalogueObject('strip_60_rigid', make_strip_mesh(0.060, b, h),
                        Material(density=1200.0, youngs_modulus=50e6, poisson_ratio=0.45), gd,
                        '60 x 15 x 2 mm stiff elastomer (E = 50 MPa), nearly straight'),
        CatalogueObject('strip_80_tapered', make_tapered_mesh(0.080, 0.020, 0.010, h), a60, gd,
                        '80 mm silicone strip, 2 mm thick, width 20 -> 10 mm'),
        CatalogueObject('strip_80_notched',
                        make_notched_mesh(0.080, b, h, 0.045, 0.010, 0.001), a60, gd,
                        '80 x 15 x 2 mm silicone strip with a 1 mm deep notch on top, 45-55 mm '
                        'from the grasped end'),
        CatalogueObject('strip_80_holed',
                        make_holed_mesh(0.080, b, h, 0.040, 0.020, 0.006), a60, gd,
                        '80 x 15 x 2 mm silicone strip with a 6 mm wide through-hole, 40-60 mm '
                        'from the grasped end'),
    ]
    return {item.name: item for item in items}


#: Every named object.
CATALOGUE: Dict[str, CatalogueObject] = _catalogue()
