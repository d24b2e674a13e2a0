# SPDX-License-Identifier: Apache-2.0
"""
The cell's geometry: one definition, read by the trajectory planner and the simulator.

Frame ``cell``: origin on the table top at the arm's base (in x and z; the base itself stands
``arm_base_y`` beside the insertion plane), x toward the plate and through the hole (insertion
direction), z up, y = z cross x (REP 103). The plate is a slab from ``hole_x``
(front face, where the object enters) to ``hole_x + plate_thickness``, with a rectangular
opening ``hole_width`` (y) by ``hole_height`` (z) centred at (hole_y, hole_z). Defaults live in
``config/cell_geometry.yaml`` of this package; :func:`load` reads it (or another file).
"""

from dataclasses import dataclass, fields, replace
import math
import os
from typing import Any, Mapping, Optional


@dataclass(frozen=True)
class CellGeometry:
    """
    Plate, hole and arm placement in frame cell, all in metres.

    The defaults equal ``config/cell_geometry.yaml``.
    """

    hole_x: float = 0.60
    hole_z: float = 0.35
    hole_y: float = 0.0
    hole_height: float = 0.014
    hole_width: float = 0.030
    plate_thickness: float = 0.005
    plate_height: float = 0.30
    plate_width: float = 0.30
    arm_base_x: float = 0.0
    arm_base_z: float = 0.0
    #: [m] y of the robot base: the Panda stands beside the insertion plane (y = hole_y) so the
    #: hand reaches across it; the planner works in the plane, the simulator places the arm here.
    arm_base_y: float = -0.4

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or value != value or abs(value) == float('inf'):
                raise ValueError(f'cell geometry {f.name} must be a finite number, got {value!r}')
        for name in ('hole_height', 'hole_width', 'plate_thickness'):
            if getattr(self, name) <= 0.0:
                raise ValueError(f'cell geometry {name} must be > 0 m, got {getattr(self, name)}')
        if self.hole_height >= self.plate_height or self.hole_width >= self.plate_width:
            raise ValueError('the hole must be smaller than the plate')

    @property
    def plate_back_x(self) -> float:
        """Return x of the plate's rear face [m], frame cell."""
        return self.hole_x + self.plate_thickness

    def with_overrides(self, values: Mapping[str, Any]) -> 'CellGeometry':
        """Return a copy with some fields replaced (unknown names raise ValueError)."""
        known = {f.name for f in fields(self)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f'unknown cell geometry fields {sorted(unknown)}; '
                             f'known: {sorted(known)}')
        return replace(self, **{k: float(v) for k, v in values.items()})


def pitch_quaternion(pitch: float) -> tuple:
    """
    Return the (x, y, z, w) quaternion of a gripper pitch [rad]: a rotation about -y of cell.

    The one definition of the pitch convention (pitch > 0 raises the tip). A closed form, not
    scipy's Rotation: a single-axis rotation, evaluated every physics step of the simulator,
    where a Rotation object costs some 40 times as much per call.
    """
    return (0.0, -math.sin(0.5 * pitch), 0.0, math.cos(0.5 * pitch))


def default_path() -> str:
    """Return the installed ``cell_geometry.yaml`` (or the source tree's, when not installed)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = os.path.join(get_package_share_directory('pegflex_common'), 'config',
                            'cell_geometry.yaml')
        if os.path.exists(path):
            return path
    except (ImportError, LookupError):
        pass
    return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'config',
                        'cell_geometry.yaml')


def load(path: Optional[str] = None) -> CellGeometry:
    """Read the ``cell_geometry`` mapping of a YAML file (default: the package's own)."""
    import yaml
    with open(path or default_path()) as f:
        data = yaml.safe_load(f) or {}
    if 'cell_geometry' not in data:
        raise ValueError(f"{path or default_path()} has no 'cell_geometry' mapping")
    return CellGeometry().with_overrides(data['cell_geometry'])
