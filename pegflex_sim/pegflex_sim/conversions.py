# SPDX-License-Identifier: Apache-2.0
"""The one module of pegflex_sim that converts messages to core types and back."""

from typing import Any, Sequence, Tuple

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
import numpy as np
from pegflex_msgs.msg import ScannedObject
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray


def object_from_msgs(obj: ScannedObject, model: Any) -> Tuple[str, Any, Any]:
    """
    Return (object_id, Section, Material) from a ScannedObject and its DeformationModel.

    The section comes from the model (section_s/area/inertia); the material from the model,
    or from the scan when the model's is unset. When the model carries no section, the scan's
    mesh is modelled with pegflex_model.

    :raises ValueError: no usable section or material (the message says which).
    """
    from pegflex_model.conversions import (material_from_msg, mesh_from_msg,
                                           section_from_model_msg)
    object_id = model.object_id or obj.object_id
    if not object_id:
        raise ValueError('the object has no object_id (expected a non-empty id)')
    source = model.material if model.material.density > 0.0 else obj.material
    material = material_from_msg(source)
    if len(model.section_s) >= 2:
        return object_id, section_from_model_msg(model), material
    if not obj.mesh.vertices:
        raise ValueError('neither the deformation model (no section_s) nor the scanned object '
                         '(empty mesh) describes the object')
    from pegflex_model.pipeline import model_mesh
    vertices, faces = mesh_from_msg(obj.mesh)
    return object_id, model_mesh(vertices, faces, material, obj.grasp_depth).section, material


def scanned_object_msg(object_id: str, vertices: np.ndarray, faces: np.ndarray, material: Any,
                       grasp_depth: float, stamp: Time, frame_id: str) -> ScannedObject:
    """Return the ScannedObject message of a scan."""
    from pegflex_model.conversions import material_to_msg, mesh_to_msg
    return ScannedObject(header=Header(stamp=stamp, frame_id=frame_id), object_id=object_id,
                         mesh=mesh_to_msg(vertices, faces), material=material_to_msg(material),
                         grasp_depth=float(grasp_depth))


def joint_state_msg(names: Sequence[str], positions: Sequence[float], stamp: Time
                    ) -> JointState:
    """Return a JointState of named positions [rad or m]."""
    return JointState(header=Header(stamp=stamp, frame_id=''), name=list(names),
                      position=[float(v) for v in positions])


def image_msg(rgb: np.ndarray, stamp: Time, frame_id: str) -> Image:
    """Return an rgb8 Image of an (h, w, 3) uint8 array."""
    h, w = rgb.shape[:2]
    return Image(header=Header(stamp=stamp, frame_id=frame_id), height=h, width=w,
                 encoding='rgb8', is_bigendian=0, step=3 * w, data=rgb.tobytes())


def _cube(header: Header, ns: str, ident: int, centre: Sequence[float],
          quat: Sequence[float], size: Sequence[float], color: Tuple[float, ...]) -> Marker:
    x, y, z, w = (float(v) for v in quat)
    return Marker(header=header, ns=ns, id=ident, type=Marker.CUBE, action=Marker.ADD,
                  pose=Pose(position=Point(x=float(centre[0]), y=float(centre[1]),
                                           z=float(centre[2])),
                            orientation=Quaternion(x=x, y=y, z=z, w=w)),
                  scale=Vector3(x=float(size[0]), y=float(size[1]), z=float(size[2])),
                  color=ColorRGBA(r=color[0], g=color[1], b=color[2], a=color[3]))


def markers_msg(geometry: Any, bodies: list, stamp: Time) -> MarkerArray:
    """
    Return the plate and the simulated object chain's bodies as markers in frame cell.

    The plate markers are the planner's own (one definition, namespace ``plate``); the chain
    is namespace ``sim_object`` so it never replaces the planner's ``object`` at P0.
    """
    from pegflex_executor.conversions import plate_markers
    header = Header(stamp=stamp, frame_id='cell')
    markers = plate_markers(geometry, header)
    for i, (centre, quat, size) in enumerate(bodies):
        markers.append(_cube(header, 'sim_object', i, centre, quat, size, (0.9, 0.3, 0.2, 1.0)))
    return MarkerArray(markers=markers)
