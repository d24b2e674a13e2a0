# SPDX-License-Identifier: Apache-2.0
"""
Write the mesh files of the unseen objects with a varying section (pegflex_lab/data/meshes/).

They are none of the catalogue's shapes, so the transfer experiments load them from files the
way a scanner's output would arrive: ``python tools/make_meshes.py`` (after
``source install/setup.bash``) rewrites them; the files are committed.
"""

import os
import sys

from pegflex_model.catalogue import (_boxes, make_holed_mesh, make_notched_mesh,
                                     make_tapered_mesh)

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, '..', 'pegflex_lab', 'data', 'meshes')


def meshes() -> dict:
    """Return {file name: trimesh.Trimesh} [m]; the grasped (heavier) end is the wider/thicker."""
    b, h = 0.015, 0.002
    return {
        # width 22 -> 11 mm over 70 mm
        'tapered_70.stl': make_tapered_mesh(0.070, 0.022, 0.011, h),
        # 1 mm deep notch over 30..38 mm of a 60 mm strip
        'notched_60.stl': make_notched_mesh(0.060, b, h, 0.030, 0.008, 0.001),
        # a 7 mm wide through-hole over 35..55 mm of a 75 mm strip
        'holed_75.stl': make_holed_mesh(0.075, b, h, 0.035, 0.020, 0.007),
        # 3 mm thick over the first 30 mm, 2 mm over the remaining 40 mm
        'stepped_70.stl': _boxes([(0.0, 0.030, 0.0, b, 0.0, 0.003),
                                  (0.030, 0.070, 0.0, b, 0.0, h)]),
    }


def main() -> int:
    """Write every mesh; print what was written."""
    os.makedirs(OUT, exist_ok=True)
    for name, mesh in meshes().items():
        path = os.path.join(OUT, name)
        mesh.export(path)
        print(f'{os.path.relpath(path)}: {len(mesh.faces)} triangles, extents '
              f'{[round(float(e) * 1e3, 2) for e in mesh.extents]} mm')
    return 0


if __name__ == '__main__':
    sys.exit(main())
